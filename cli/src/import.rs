//! `hugs import dexgraspbench`: DexGraspBench's per-grasp records (its own, or what `hugs export
//! dexgraspbench` wrote) as a grasp file with its scenes, for `hugs filter` to judge.
//!
//! A record's hand is the right Shadow hand as DexGraspBench lays it out (29 values per phase:
//! the root, 0.034 m below `rh_palm` along its z, as x, y, z, qw, qx, qy, qz, then the 22 finger
//! joints FFJ4 … THJ1); its object is `obj_path`, a DexGraspNet-style folder whose
//! `urdf/meshes/convex_piece_<k>.obj` are the solid the lift test collides and whose
//! `mesh/simplified.obj` is the surface, at `obj_scale` and `obj_pose`.
//!
//! DexGraspBench's objects float; the lift test's rest on a table (z = 0). Each record's scene,
//! object and hand together, is moved onto it by one rigid motion: with `--orientation stable`
//! (the default) it is turned about the object's centre of mass by the smallest rotation that
//! brings the object into the resting pose of the catalog's whose down direction is nearest its
//! own, then raised or lowered until the object's lowest point touches the table; with `record`
//! only raised or lowered. A scene already resting (within 1e-9 rad and 1 µm) is not moved.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail, ensure};
use clap::{Args, Subcommand, ValueEnum};
use hugs_dataset::{GraspFileMeta, NpyValue, read_npy_dict, write_grasps};
use hugs_hand::{Hand, pose_to_xyzq};
use hugs_scene::PreparedObject;
use hugs_schemas::{ContactMode, GraspRow, HandPose, PriorMethod, Real, SceneRow, SolidInfo};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::export::PALM_OVER_ROOT;

/// `hugs import`'s formats.
#[derive(Subcommand, Debug)]
pub enum ImportCommand {
    /// DexGraspBench's per-grasp records (right Shadow hand) as a grasp file with its scenes.
    Dexgraspbench(DexGraspBenchArgs),
}

/// How a record's floating object is turned before it is put on the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Orientation {
    /// Into the object's resting pose nearest the record's (the smallest turn, about its centre
    /// of mass, that puts the down direction of one of the catalog's stable poses down).
    Stable,
    /// As the record has it (only raised or lowered onto the table): a pose the object may not
    /// rest in.
    Record,
}

/// Arguments of `hugs import dexgraspbench`.
#[derive(Args, Debug)]
pub struct DexGraspBenchArgs {
    /// Folder of records: every `*.npy` below it (DexGraspBench's `graspdata/`, or the folder
    /// `hugs export dexgraspbench` wrote).
    pub dir: PathBuf,
    /// Grasp file to write (Parquet, the scenes in its metadata).
    #[arg(long)]
    pub out: PathBuf,
    /// How the objects are turned before they are put on the table.
    #[arg(long, value_enum, default_value_t = Orientation::Stable)]
    pub orientation: Orientation,
    /// Contact mode of records that do not name theirs (`hugs_mode`).
    #[arg(long, default_value = "single-full", value_parser = crate::args::parse_mode)]
    pub mode: ContactMode,
    /// Stable poses of each object to choose from (as `hugs scenes build --max-poses`).
    #[arg(long, default_value_t = 8)]
    pub max_poses: usize,
}

/// A scene already resting is left where it is when it is turned by less than this (rad)…
const TURN_TOLERANCE: Real = 1e-9;
/// …and its lowest point is this close to the table (m).
const REST_TOLERANCE: Real = 1e-6;

/// Runs `hugs import`.
pub fn run(cmd: ImportCommand) -> anyhow::Result<()> {
    match cmd {
        ImportCommand::Dexgraspbench(args) => dexgraspbench(args),
    }
}

/// One record, read and checked.
struct Record {
    object_dir: PathBuf,
    scale: Real,
    object: Isometry3<Real>,
    /// Per phase (pregrasp, grasp, squeeze): the root pose and the 22 joints.
    phases: [(Isometry3<Real>, Vec<Real>); 3],
    scene_id: Option<String>,
    attempt: Option<u32>,
    mode: Option<ContactMode>,
    /// The scene as HUGS exported it (`hugs_half_diagonal`, `hugs_mass`, `hugs_pose_index`,
    /// `hugs_pose_probability`), restored where the record is not moved.
    exported: Option<Exported>,
}

struct Exported {
    half_diagonal: Real,
    mass: Real,
    pose_index: u32,
    pose_probability: Real,
}

fn dexgraspbench(args: DexGraspBenchArgs) -> anyhow::Result<()> {
    ensure!(args.max_poses >= 1, "--max-poses must be at least 1");
    let hand = Hand::shipped("shadow-right")?;
    let model = hand.model();
    let palm = model.link_index("rh_palm").context("the Shadow hand has no link rh_palm")?;
    let kept: Vec<usize> = (0..model.dof()).filter(|j| !hand.locked_joints().contains(j)).collect();
    let names: Vec<String> = kept.iter().map(|&j| model.joints()[j].name.clone()).collect();

    let files = npy_files(&args.dir)?;
    ensure!(!files.is_empty(), "{}: no .npy records below it", args.dir.display());
    let mut objects: HashMap<PathBuf, PreparedObject> = HashMap::new();
    let mut ids: HashMap<String, PathBuf> = HashMap::new();
    let mut scenes: BTreeMap<String, (SceneRow, PathBuf)> = BTreeMap::new();
    let mut rows = Vec::with_capacity(files.len());
    let mut next_attempt: HashMap<String, u32> = HashMap::new();
    let (mut turned, mut moved, mut largest_turn, mut largest_shift) = (0usize, 0usize, 0.0f64, 0.0f64);
    for path in &files {
        let record = read_record(path, &args.dir, &names)?;
        let id = object_id(&record.object_dir)?;
        if !objects.contains_key(&record.object_dir) {
            let mesh = record.object_dir.join("mesh/simplified.obj");
            let prepared = PreparedObject::load(&id, &mesh, args.max_poses)
                .with_context(|| format!("{}: its object {}", path.display(), record.object_dir.display()))?;
            ensure!(
                prepared.source == hugs_scene::PieceSource::Given,
                "{}: the object {} has no urdf/meshes/convex_piece_*.obj beside its mesh",
                path.display(),
                record.object_dir.display()
            );
            objects.insert(record.object_dir.clone(), prepared);
        }
        if let Some(other) =
            ids.insert(id.clone(), record.object_dir.clone()).filter(|o| *o != record.object_dir)
        {
            bail!(
                "{}: objects {} and {} are both named {id}; the import names an object by its folder",
                path.display(),
                other.display(),
                record.object_dir.display()
            );
        }
        let object = &objects[&record.object_dir];
        let Placement { motion, turn, lift } = placement(object, &record, args.orientation);
        let scene = scene_row(object, &record, &motion, &id, path, &args.dir)?;
        match scenes.get(&scene.scene_id) {
            None => {
                if turn > 0.0 {
                    turned += 1;
                    largest_turn = largest_turn.max(turn);
                }
                if lift != 0.0 {
                    moved += 1;
                    largest_shift = largest_shift.max(lift.abs());
                }
                scenes.insert(scene.scene_id.clone(), (scene.clone(), path.clone()));
            }
            Some((other, first)) => ensure!(
                same_scene(other, &scene),
                "{} and {} are both scene {} but place their objects differently (object, scale or pose)",
                first.display(),
                path.display(),
                scene.scene_id
            ),
        }
        let attempt = match record.attempt {
            Some(a) => a,
            None => {
                let n = next_attempt.entry(scene.scene_id.clone()).or_default();
                *n += 1;
                *n - 1
            }
        };
        let mode = record.mode.unwrap_or(args.mode);
        let pose = hand_pose(&hand, palm, &kept, &record, &motion);
        rows.push(GraspRow {
            right: Some(pose),
            ..GraspRow::new(
                "import",
                "dexgraspbench",
                "",
                &scene.scene_id,
                attempt,
                0,
                hand.name(),
                mode,
                PriorMethod::External,
            )
            .without_energies()
        });
    }
    let mut seen = HashMap::new();
    for (row, path) in rows.iter().zip(&files) {
        if let Some(first) = seen.insert((row.scene_id.clone(), row.attempt_index), path) {
            bail!(
                "{} and {} are both attempt {} of scene {}",
                first.display(),
                path.display(),
                row.attempt_index,
                row.scene_id
            );
        }
    }
    let mut meta =
        GraspFileMeta { scenes: scenes.into_values().map(|(s, _)| s).collect(), ..Default::default() };
    meta.joint_names.insert("right".into(), model.joints().iter().map(|j| j.name.clone()).collect());
    meta.hands.insert("right".into(), hand.name().to_string());
    meta.locked_joints.insert("right".into(), hand.locked_joint_names());
    write_grasps(&args.out, &rows, &meta).with_context(|| format!("writing {}", args.out.display()))?;
    let rule = match args.orientation {
        Orientation::Stable => "stable",
        Orientation::Record => "record",
    };
    println!(
        "{} grasps imported to {}: {} scenes of {} objects, put on the table by the {rule} rule: {turned} turned (up to {:.1}°), {moved} raised or lowered (up to {:.1} mm)",
        rows.len(),
        args.out.display(),
        meta.scenes.len(),
        objects.len(),
        largest_turn.to_degrees(),
        largest_shift * 1000.0
    );
    Ok(())
}

/// Every `*.npy` file below `dir`, sorted.
fn npy_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for entry in std::fs::read_dir(&d).with_context(|| format!("listing {}", d.display()))? {
            let entry = entry.with_context(|| format!("listing {}", d.display()))?;
            let p = entry.path();
            // A linked folder is not followed: a link to a parent would never end.
            if entry.file_type().with_context(|| format!("listing {}", d.display()))?.is_dir() {
                todo.push(p);
            } else if p.extension().is_some_and(|e| e == "npy") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

fn object_id(dir: &Path) -> anyhow::Result<String> {
    let name = dir.file_name().with_context(|| format!("the object folder {} has no name", dir.display()))?;
    Ok(hugs_scene::sanitize(&name.to_string_lossy()))
}

fn read_record(path: &Path, root: &Path, names: &[String]) -> anyhow::Result<Record> {
    let d = read_npy_dict(path)?;
    let field = |k: &str| d.get(k).with_context(|| format!("{}: the record has no `{k}`", path.display()));
    let wrong = |k: &str, want: &str, v: &NpyValue| {
        anyhow::anyhow!("{}: `{k}` is {}, not {want}", path.display(), v.kind())
    };
    let number = |k: &str| -> anyhow::Result<Real> {
        match field(k)? {
            NpyValue::Float(v) => Ok(*v),
            NpyValue::Int(v) => Ok(*v as Real),
            NpyValue::Array(v) if v.len() == 1 => Ok(v[0]),
            v => Err(wrong(k, "a number", v)),
        }
    };
    let values = |k: &str, n: usize| -> anyhow::Result<Vec<Real>> {
        match field(k)? {
            NpyValue::Array(v) if v.len() == n => {
                ensure!(
                    v.iter().all(|x| x.is_finite()),
                    "{}: `{k}` holds a value that is not finite",
                    path.display()
                );
                Ok(v.clone())
            }
            v => Err(wrong(k, &format!("an array of {n} numbers"), v)),
        }
    };
    let text = |k: &str| -> anyhow::Result<Option<String>> {
        match d.get(k) {
            None => Ok(None),
            Some(NpyValue::Str(s)) => Ok(Some(s.clone())),
            Some(v) => Err(wrong(k, "a str", v)),
        }
    };

    if let Some(v) = d.get("joint_names") {
        let NpyValue::Strs(theirs) = v else { return Err(wrong("joint_names", "a list of str", v)) };
        let bare = |n: &str| n.strip_prefix("rh_").unwrap_or(n).to_string();
        ensure!(
            theirs.len() == names.len() && theirs.iter().zip(names).all(|(a, b)| bare(a) == bare(b)),
            "{}: joint_names {theirs:?} are not the Shadow hand's 22 finger joints in order {names:?}",
            path.display()
        );
    }
    let object_dir = {
        let given =
            text("obj_path")?.with_context(|| format!("{}: the record has no `obj_path`", path.display()))?;
        let p = PathBuf::from(&given);
        let found = if p.is_absolute() {
            Some(p.clone())
        } else {
            [p.clone(), root.join(&p)].into_iter().find(|c| c.is_dir())
        };
        // One folder reached by two spellings is one object.
        found.filter(|c| c.is_dir()).and_then(|c| c.canonicalize().ok()).with_context(|| {
            format!(
                "{}: obj_path `{given}` is not a folder (relative paths are tried from here and from {})",
                path.display(),
                root.display()
            )
        })?
    };
    let scale = number("obj_scale")?;
    ensure!(
        scale.is_finite() && scale > 0.0,
        "{}: obj_scale {scale} is not a positive number",
        path.display()
    );
    let object = pose7(&values("obj_pose", 7)?).with_context(|| format!("{}: obj_pose", path.display()))?;
    let phase = |k: &str| -> anyhow::Result<(Isometry3<Real>, Vec<Real>)> {
        let v = values(k, 7 + names.len())?;
        let root = pose7(&v[..7]).with_context(|| format!("{}: the root pose of `{k}`", path.display()))?;
        Ok((root, v[7..].to_vec()))
    };
    let phases = [phase("pregrasp_qpos")?, phase("grasp_qpos")?, phase("squeeze_qpos")?];
    let attempt = match d.get("hugs_attempt_index") {
        Some(NpyValue::Int(a)) => {
            Some(u32::try_from(*a).with_context(|| format!("{}: hugs_attempt_index {a}", path.display()))?)
        }
        Some(v) => return Err(wrong("hugs_attempt_index", "an int", v)),
        None => path.file_stem().and_then(|s| s.to_str()).and_then(|s| s.parse().ok()),
    };
    let mode = match text("hugs_mode")? {
        Some(m) => Some(
            ContactMode::from_name(&m)
                .with_context(|| format!("{}: hugs_mode `{m}` is no contact mode", path.display()))?,
        ),
        None => None,
    };
    let exported = if d.contains_key("hugs_half_diagonal") {
        let index = number("hugs_pose_index")?;
        Some(Exported {
            half_diagonal: number("hugs_half_diagonal")?,
            mass: number("hugs_mass")?,
            pose_index: u32::try_from(index as i64)
                .with_context(|| format!("{}: hugs_pose_index {index}", path.display()))?,
            pose_probability: number("hugs_pose_probability")?,
        })
    } else {
        None
    };
    Ok(Record {
        object_dir,
        scale,
        object,
        phases,
        scene_id: text("hugs_scene_id")?,
        attempt,
        mode,
        exported,
    })
}

/// x, y, z, qw, qx, qy, qz as a pose; the quaternion must be of unit length (to 1e-6).
fn pose7(v: &[Real]) -> anyhow::Result<Isometry3<Real>> {
    let q = Quaternion::new(v[3], v[4], v[5], v[6]);
    ensure!((q.norm() - 1.0).abs() < 1e-6, "the quaternion {:?} is not of unit length", &v[3..7]);
    Ok(Isometry3::from_parts(Translation3::new(v[0], v[1], v[2]), UnitQuaternion::from_quaternion(q)))
}

/// The stable pose, and the facet normal of it, nearest to resting the object in `rotation`: the
/// facet whose outward normal is nearest the object's down direction.
fn nearest_pose(object: &PreparedObject, rotation: &UnitQuaternion<Real>) -> (usize, Vector3<Real>) {
    let down = rotation.inverse() * -Vector3::z();
    object
        .poses
        .iter()
        .enumerate()
        .flat_map(|(i, p)| p.normals.iter().map(move |n| (i, *n)))
        .max_by(|a, b| a.1.dot(&down).total_cmp(&b.1.dot(&down)))
        .expect("a prepared object has a stable pose")
}

/// A rotation's angle, accurate near zero (where `acos` of the real part is not).
fn angle(q: &UnitQuaternion<Real>) -> Real {
    2.0 * q.imag().norm().atan2(q.w.abs())
}

/// How a record's scene is put on the table (module doc).
struct Placement {
    /// The rigid motion of the object and the hand.
    motion: Isometry3<Real>,
    /// Its turn about the object's centre of mass, rad.
    turn: Real,
    /// Then its vertical shift, m.
    lift: Real,
}

fn placement(object: &PreparedObject, record: &Record, rule: Orientation) -> Placement {
    let pose = &record.object;
    let mut turn = UnitQuaternion::identity();
    if rule == Orientation::Stable {
        let (_, nearest) = nearest_pose(object, &pose.rotation);
        let t = hugs_scene::rotation_to_down(&(pose.rotation * nearest));
        if angle(&t) > TURN_TOLERANCE {
            turn = t;
        }
    }
    let com = pose * nalgebra::Point3::from(object.com * record.scale);
    let about_com = Translation3::from(com.coords) * turn * Translation3::from(-com.coords);
    let turned = about_com * pose;
    let lowest = object
        .hull
        .vertices
        .iter()
        .map(|v| (turned * nalgebra::Point3::from(v * record.scale)).z)
        .fold(Real::INFINITY, Real::min);
    let lift = if lowest.abs() > REST_TOLERANCE { -lowest } else { 0.0 };
    Placement { motion: Translation3::new(0.0, 0.0, lift) * about_com, turn: angle(&turn), lift }
}

fn scene_row(
    object: &PreparedObject,
    record: &Record,
    motion: &Isometry3<Real>,
    id: &str,
    path: &Path,
    root: &Path,
) -> anyhow::Result<SceneRow> {
    let f = record.scale;
    let placed = motion * record.object;
    let posed: Vec<Vector3<Real>> = object.hull.vertices.iter().map(|v| placed.rotation * v).collect();
    let (lo, hi) = hugs_scene::bounds(&posed);
    let half_diagonal = 0.5 * (hi - lo).norm() * f;
    let (nearest, normal) = nearest_pose(object, &placed.rotation);
    let down = placed.rotation.inverse() * -Vector3::z();
    let resting = normal.dot(&down) > (1.0 - 1e-9);
    let pose = &object.poses[nearest];
    let mut scene = SceneRow {
        scene_id: match &record.scene_id {
            Some(s) => s.clone(),
            None => {
                let folder = path.parent().unwrap_or(root);
                let name = folder
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "scene".into());
                format!("{id}/{}", hugs_scene::sanitize(&name))
            }
        },
        object_id: id.to_string(),
        mesh_path: std::path::absolute(&object.mesh_path)?.display().to_string(),
        pose_index: nearest as u32,
        pose_probability: if resting { pose.probability } else { 0.0 },
        position: placed.translation.vector.into(),
        quaternion: {
            let q = placed.rotation.quaternion();
            [q.w, q.i, q.j, q.k]
        },
        half_diagonal,
        scale_factor: f,
        mass: hugs_scene::object_mass(half_diagonal, object.volume * f.powi(3)),
        solid: SolidInfo {
            source: object.source.as_str().into(),
            pieces: object.solid.pieces().len() as u32,
            volume_ratio: object.volume_ratio,
            hausdorff_m: Some(object.hausdorff * f),
        },
    };
    if let (Some(e), true) = (&record.exported, *motion == Isometry3::identity()) {
        scene.half_diagonal = e.half_diagonal;
        scene.mass = e.mass;
        scene.pose_index = e.pose_index;
        scene.pose_probability = e.pose_probability;
    }
    Ok(scene)
}

/// Whether two records' scenes are the same (up to rounding).
fn same_scene(a: &SceneRow, b: &SceneRow) -> bool {
    let close = |x: &[Real], y: &[Real]| x.iter().zip(y).all(|(p, q)| (p - q).abs() <= 1e-9);
    a.mesh_path == b.mesh_path
        && close(&a.position, &b.position)
        && close(&a.quaternion, &b.quaternion)
        && close(&[a.scale_factor], &[b.scale_factor])
}

/// The row's hand: each phase's wrist (the hand file's world frame) from the record's root,
/// moved with the scene, and the joints with the locked ones at their preshape value.
fn hand_pose(
    hand: &Hand,
    palm: usize,
    kept: &[usize],
    record: &Record,
    motion: &Isometry3<Real>,
) -> HandPose {
    let model = hand.model();
    let mut state = model.new_state();
    let phase = |(root, joints): &(Isometry3<Real>, Vec<Real>), state: &mut hugs_hand::KinematicState| {
        let mut q = hand.preshape_qpos().to_vec();
        for (&j, &v) in kept.iter().zip(joints) {
            q[j] = v;
        }
        model.forward(&Isometry3::identity(), &q, state);
        // root = wrist · palm(q) · (0, 0, −0.034), so wrist = root · (0, 0, 0.034) · palm(q)⁻¹.
        let palm_in_hand = *state.link_pose(palm);
        let wrist = motion * root * Translation3::new(0.0, 0.0, PALM_OVER_ROOT) * palm_in_hand.inverse();
        (pose_to_xyzq(&wrist), q)
    };
    let (pregrasp_wrist, pregrasp_qpos) = phase(&record.phases[0], &mut state);
    let (grasp_wrist, grasp_qpos) = phase(&record.phases[1], &mut state);
    let (squeeze_wrist, squeeze_qpos) = phase(&record.phases[2], &mut state);
    HandPose { pregrasp_wrist, grasp_wrist, squeeze_wrist, pregrasp_qpos, grasp_qpos, squeeze_qpos }
}
