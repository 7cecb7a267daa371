//! `hugs export dexgraspbench`: single-hand Shadow grasps as DexGraspBench's records, one `.npy`
//! dict per grasp, with each object as a DexGraspNet-style folder of its convex pieces.
//!
//! A record holds `obj_path` (the object's folder), `obj_scale`, `obj_pose` (x, y, z, qw, qx, qy,
//! qz of the object in the table frame), and `pregrasp_qpos`, `grasp_qpos`, `squeeze_qpos`: 29
//! values each, the hand's root (0.034 m below `rh_palm` along its z axis: DexGraspBench's Shadow
//! has its root at the wrist, whose joints are locked here) as x, y, z, qw, qx, qy, qz, then the 22
//! finger joints FFJ4 … THJ1 (`joint_names`). The row it came from is named by `hugs_scene_id`,
//! `hugs_attempt_index`, `hugs_mode` and `hugs_success`; its scene's `hugs_half_diagonal`,
//! `hugs_mass`, `hugs_pose_index` and `hugs_pose_probability` let `hugs import dexgraspbench`
//! restore the scene exactly.
//!
//! The object folder: `urdf/meshes/convex_piece_<k>.obj` (the pieces the lift test collides, at
//! scale 1; `obj_scale` scales them), `mesh/simplified.obj` (the object's mesh) and
//! `info/simplified.json` (`mass`, `density`, `scale`, from which DexGraspBench sets its own mass).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail, ensure};
use clap::{Args, Subcommand};
use hugs_dataset::{NpyValue, write_npy_dict};
use hugs_hand::{Hand, pose_from_xyzq};
use hugs_schemas::{GraspRow, HandPose, Real, SceneRow};
use nalgebra::{Isometry3, Translation3};

use crate::grasp_file::GraspInput;

/// `hugs export`'s formats.
#[derive(Subcommand, Debug)]
pub enum ExportCommand {
    /// Single-hand Shadow grasps as DexGraspBench records (one `.npy` dict per grasp) with the
    /// objects as DexGraspNet-style folders.
    Dexgraspbench(DexGraspBenchArgs),
}

/// Arguments of `hugs export dexgraspbench`.
#[derive(Args, Debug)]
pub struct DexGraspBenchArgs {
    #[command(flatten)]
    pub grasps: GraspInput,
    /// Output folder: `grasps/<object>/<pose>_<scale>/<attempt>.npy` and `objects/<object>/`.
    #[arg(long)]
    pub out: PathBuf,
    /// Only the rows that passed the lift test.
    #[arg(long)]
    pub validated_only: bool,
}

/// The distance from DexGraspBench's Shadow root (the wrist) to `rh_palm`, along the palm's z.
pub(crate) const PALM_OVER_ROOT: Real = 0.034;

/// Runs `hugs export`.
pub fn run(cmd: ExportCommand) -> anyhow::Result<()> {
    match cmd {
        ExportCommand::Dexgraspbench(args) => dexgraspbench(args),
    }
}

fn dexgraspbench(args: DexGraspBenchArgs) -> anyhow::Result<()> {
    let (_, loaded) = args.grasps.load()?;
    let hand = loaded.hands.single();
    ensure!(
        hand.name() == "shadow-right",
        "DexGraspBench's records are written for the right Shadow hand; the grasps are of `{}`",
        hand.name()
    );
    let palm = hand.model().link_index("rh_palm").context("the Shadow hand has no link rh_palm")?;
    let kept: Vec<usize> = (0..hand.model().dof()).filter(|j| !hand.locked_joints().contains(j)).collect();
    let names: Vec<String> = kept.iter().map(|&j| hand.model().joints()[j].name.clone()).collect();
    ensure!(names.len() == 22, "the Shadow hand has {} unlocked joints, DexGraspBench's 22", names.len());

    let objects_dir = std::path::absolute(args.out.join("objects"))?;
    let mut written_objects = BTreeSet::new();
    let mut left_out: BTreeMap<&str, usize> = BTreeMap::new();
    let mut written = 0;
    for row in &loaded.rows {
        let pose = match (&row.right, &row.left) {
            (Some(p), None) => p,
            (Some(_), Some(_)) => {
                *left_out.entry("bimanual (a record holds one hand)").or_default() += 1;
                continue;
            }
            _ => {
                *left_out.entry("left hand").or_default() += 1;
                continue;
            }
        };
        if args.validated_only && row.success != Some(true) {
            *left_out.entry("not validated (--validated-only)").or_default() += 1;
            continue;
        }
        let scene = loaded.scene(&row.scene_id)?;
        let object = objects_dir.join(&scene.object_id);
        if written_objects.insert(scene.object_id.clone()) {
            write_object(scene, &object)?;
        }
        let path = record_path(&args.out, row)?;
        write_npy_dict(&path, &record(row, scene, &object, pose, hand, palm, &kept, &names))
            .with_context(|| format!("writing {}", path.display()))?;
        written += 1;
    }
    let out: Vec<String> = left_out.iter().map(|(why, n)| format!("{n} {why}")).collect();
    println!(
        "{written} grasps of {} objects exported to {}{}",
        written_objects.len(),
        args.out.display(),
        if out.is_empty() { String::new() } else { format!("; left out: {}", out.join(", ")) }
    );
    Ok(())
}

/// `<out>/grasps/<object>/<pose>_<scale>/<attempt>.npy` of a row (the scene id's parts).
fn record_path(out: &Path, row: &GraspRow) -> anyhow::Result<PathBuf> {
    let parts: Vec<&str> = row.scene_id.split('/').collect();
    if parts.iter().any(|p| p.is_empty() || *p == "." || *p == ".." || p.contains('\\')) {
        bail!("scene id `{}` cannot name a folder", row.scene_id);
    }
    let (object, rest) = parts.split_first().context("an empty scene id")?;
    let leaf = if rest.is_empty() { "scene".to_string() } else { rest.join("_") };
    Ok(out.join("grasps").join(object).join(leaf).join(format!("{:04}.npy", row.attempt_index)))
}

/// The root pose (x, y, z, qw, qx, qy, qz) and the kept joints of one phase.
fn qpos29(hand: &Hand, palm: usize, kept: &[usize], wrist: &[Real; 7], q: &[Real]) -> Vec<Real> {
    let model = hand.model();
    let mut state = model.new_state();
    model.forward(&pose_from_xyzq(wrist), q, &mut state);
    let root: Isometry3<Real> = state.link_pose(palm) * Translation3::new(0.0, 0.0, -PALM_OVER_ROOT);
    let mut out = hugs_hand::pose_to_xyzq(&root).to_vec();
    out.extend(kept.iter().map(|&j| q[j]));
    out
}

#[allow(clippy::too_many_arguments)]
fn record(
    row: &GraspRow,
    scene: &SceneRow,
    object: &Path,
    pose: &HandPose,
    hand: &Hand,
    palm: usize,
    kept: &[usize],
    names: &[String],
) -> Vec<(&'static str, NpyValue)> {
    let [w, x, y, z] = scene.quaternion;
    let [px, py, pz] = scene.position;
    let q = |wrist: &[Real; 7], joints: &[Real]| NpyValue::Array(qpos29(hand, palm, kept, wrist, joints));
    vec![
        ("obj_path", NpyValue::Str(object.display().to_string())),
        ("obj_scale", NpyValue::Float(scene.scale_factor)),
        ("obj_pose", NpyValue::Array(vec![px, py, pz, w, x, y, z])),
        ("pregrasp_qpos", q(&pose.pregrasp_wrist, &pose.pregrasp_qpos)),
        ("grasp_qpos", q(&pose.grasp_wrist, &pose.grasp_qpos)),
        ("squeeze_qpos", q(&pose.squeeze_wrist, &pose.squeeze_qpos)),
        ("joint_names", NpyValue::Strs(names.to_vec())),
        ("hugs_scene_id", NpyValue::Str(row.scene_id.clone())),
        ("hugs_attempt_index", NpyValue::Int(i64::from(row.attempt_index))),
        ("hugs_mode", NpyValue::Str(row.mode.name().to_string())),
        ("hugs_success", NpyValue::Bool(row.success)),
        ("hugs_half_diagonal", NpyValue::Float(scene.half_diagonal)),
        ("hugs_mass", NpyValue::Float(scene.mass)),
        ("hugs_pose_index", NpyValue::Int(i64::from(scene.pose_index))),
        ("hugs_pose_probability", NpyValue::Float(scene.pose_probability)),
    ]
}

/// The DexGraspNet-style folder of `scene`'s object: its convex pieces, its mesh and the mass
/// information DexGraspBench reads.
fn write_object(scene: &SceneRow, dir: &Path) -> anyhow::Result<()> {
    let pieces = hugs_sim::scene_pieces(scene)
        .with_context(|| format!("the convex pieces of {} ({})", scene.object_id, scene.mesh_path))?;
    let meshes = dir.join("urdf/meshes");
    std::fs::create_dir_all(&meshes).with_context(|| format!("creating {}", meshes.display()))?;
    for (k, piece) in pieces.pieces.iter().enumerate() {
        let path = meshes.join(format!("convex_piece_{k}.obj"));
        piece
            .write_obj(
                &path,
                &format!("{}: convex piece {k} of the HUGS lift test, scale 1", scene.object_id),
            )
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let mesh_dir = dir.join("mesh");
    std::fs::create_dir_all(&mesh_dir).with_context(|| format!("creating {}", mesh_dir.display()))?;
    let mesh = hugs_scene::Mesh::load(Path::new(&scene.mesh_path))
        .with_context(|| format!("reading the mesh of {} ({})", scene.object_id, scene.mesh_path))?;
    let simplified = mesh_dir.join("simplified.obj");
    mesh.write_obj(&simplified, &format!("{}: the object's mesh, scale 1", scene.object_id))
        .with_context(|| format!("writing {}", simplified.display()))?;
    let info = dir.join("info");
    std::fs::create_dir_all(&info).with_context(|| format!("creating {}", info.display()))?;
    // DexGraspBench takes mass / (density · scale³) as the volume at scale 1.
    let density = 1000.0;
    let volume: Real = pieces.volumes.iter().sum();
    let json = serde_json::json!({ "mass": density * volume, "density": density, "scale": 1.0 });
    std::fs::write(info.join("simplified.json"), serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", info.display()))?;
    Ok(())
}
