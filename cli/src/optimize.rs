//! `hugs optimize`: heuristic initialization + force-closure optimization of one scene.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use hugs_dataset::{GraspFileMeta, write_grasps};
use hugs_hand::{Hand, Hands, Side};

use crate::args::parse_mode;
use hugs_optim::{AttemptKey, Energy, OptimConfig, SceneGeometry, optimize_attempt};
use hugs_scene::{CatalogOptions, ObjectSource, PreparedObject};
use hugs_schemas::{ContactMode, SceneRow};
use nalgebra::{Quaternion, UnitQuaternion};
use rayon::prelude::*;

/// Which hand of a single-hand mode.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum SideArg {
    /// The right hand.
    Right,
    /// The left hand.
    Left,
}

/// Arguments of `hugs optimize`.
#[derive(Args, Debug)]
pub struct OptimizeArgs {
    /// Objects: `builtin`, `builtin:N`, a directory of meshes, or `dgn2k:<DIR>`.
    #[arg(long, default_value = "builtin")]
    pub objects: ObjectSource,
    /// Object id (as in the catalog's `object_id`).
    #[arg(long)]
    pub object: String,
    /// Stable pose index of the object.
    #[arg(long, default_value_t = 0)]
    pub pose: u32,
    /// Half-diagonal of the object, metres.
    #[arg(long, default_value_t = 0.06)]
    pub scale: f64,
    /// Hand family (`shadow`, `leap`) or a hand config file (.toml) for single-hand modes.
    #[arg(long, default_value = "shadow")]
    pub hand: String,
    /// Contact mode: single-two, single-three, single-full, both-three, both-full.
    #[arg(long, default_value = "single-three", value_parser = parse_mode)]
    pub mode: ContactMode,
    /// Hand of a single-hand mode: for a family, right unless given; a config file's own side,
    /// which this must match when given.
    #[arg(long, value_enum)]
    pub side: Option<SideArg>,
    /// Number of attempts.
    #[arg(long, default_value_t = 8)]
    pub attempts: u32,
    /// Run seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output Parquet file of grasp rows.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the rows as JSON lines on stdout.
    #[arg(long)]
    pub json: bool,
    /// Optimizer settings (TOML; every key optional, see hugs-optim's `OptimConfig`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Where built-in objects are written as OBJ files [default: `out/objects`].
    #[arg(long, default_value = "out/objects")]
    pub objects_dir: PathBuf,
}

/// Loads a hand family (`shadow`, `leap`) on `side` (right when `None`), or a hand config file
/// (.toml), which must describe a hand on `side` when one is given.
fn load_hand(spec: &str, side: Option<SideArg>) -> anyhow::Result<Hand> {
    match side {
        None if spec.ends_with(".toml") => {
            Hand::from_config_file(Path::new(spec)).with_context(|| format!("loading hand {spec}"))
        }
        None => Hand::for_side(spec, Side::Right).with_context(|| format!("loading hand {spec}")),
        Some(s) => {
            let side = if s == SideArg::Left { Side::Left } else { Side::Right };
            Hand::for_side(spec, side)
                .with_context(|| format!("loading hand {spec} (--side asks for the {} one)", side.name()))
        }
    }
}

/// The scene of `object` in stable pose `pose` at half-diagonal `scale`, from the catalog of
/// `source` (objects written to `objects_dir`).
pub fn find_scene(
    source: &ObjectSource,
    objects_dir: &Path,
    object: &str,
    pose: u32,
    scale: f64,
) -> anyhow::Result<(SceneRow, PreparedObject)> {
    anyhow::ensure!(
        scale.is_finite() && scale > 0.0,
        "--scale must be a positive number of metres, got {scale}"
    );
    let catalog = hugs_scene::build_catalog(source, &CatalogOptions::new(objects_dir))
        .context("building the scene catalog")?;
    let Some(row) = catalog.scenes.iter().find(|r| r.object_id == object && r.pose_index == pose) else {
        if let Some(s) = catalog.skipped.iter().find(|s| s.object == object) {
            bail!("object {object} was skipped: {}", s.reason);
        }
        let mut ids: Vec<&str> = catalog.objects.iter().map(|o| o.id.as_str()).collect();
        ids.dedup();
        if ids.contains(&object) {
            bail!("object {object} has no stable pose {pose}");
        }
        bail!("no object `{object}` in {source:?}; objects: {}", ids.join(", "));
    };
    let prepared = PreparedObject::load(object, Path::new(&row.mesh_path), 64)
        .with_context(|| format!("loading {}", row.mesh_path))?;
    let [w, x, y, z] = row.quaternion;
    let rot = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    let scene = prepared.scene(pose, row.pose_probability, &rot, scale);
    Ok((scene, prepared))
}

/// Runs `hugs optimize`.
pub fn run(args: OptimizeArgs) -> anyhow::Result<()> {
    let config: OptimConfig = match &args.config {
        Some(p) => {
            toml::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("parsing optimizer config {}", p.display()))?
        }
        None => OptimConfig::default(),
    };
    let (scene, prepared) =
        find_scene(&args.objects, &args.objects_dir, &args.object, args.pose, args.scale)?;
    let geo = SceneGeometry::from_solid(&scene, &prepared.solid, &config.grid)?;
    let (right, left);
    let hands = if args.mode.is_bimanual() {
        anyhow::ensure!(!args.hand.ends_with(".toml"), "bimanual modes take a hand family (shadow, leap)");
        right = load_hand(&args.hand, Some(SideArg::Right))?;
        left = load_hand(&args.hand, Some(SideArg::Left))?;
        Hands::Both(&right, &left)
    } else {
        right = load_hand(&args.hand, args.side)?;
        Hands::Single(&right)
    };
    let t0 = Instant::now();
    let attempts: Vec<_> = (0..args.attempts)
        .into_par_iter()
        .map_init(
            || Energy::new(&config),
            |energy, i| {
                let key = AttemptKey { run_seed: args.seed, scene_id: scene.scene_id.clone(), attempt: i };
                optimize_attempt(hands, args.mode, &geo, &config, &key, energy)
            },
        )
        .collect::<Result<_, _>>()?;
    let secs = t0.elapsed().as_secs_f64();
    let converged = attempts.iter().filter(|a| a.converged).count();
    tracing::info!(
        scene = scene.scene_id,
        mode = %args.mode,
        attempts = attempts.len(),
        converged,
        seconds = format!("{secs:.2}"),
        "optimized"
    );
    let rows: Vec<_> = attempts.iter().map(|a| a.row.clone()).collect();
    if args.json {
        for r in &rows {
            println!("{}", serde_json::to_string(r)?);
        }
    }
    if let Some(out) = &args.out {
        let mut meta = GraspFileMeta { scenes: vec![scene.clone()], ..Default::default() };
        for (side, h) in match hands {
            Hands::Single(h) => vec![(if h.side() == Side::Left { "left" } else { "right" }, h)],
            Hands::Both(r, l) => vec![("right", r), ("left", l)],
        } {
            meta.joint_names.insert(side.into(), h.model().joints().iter().map(|j| j.name.clone()).collect());
            meta.hands.insert(side.into(), h.reference(&args.hand));
            meta.locked_joints.insert(side.into(), h.locked_joint_names());
        }
        write_grasps(out, &rows, &meta).with_context(|| format!("writing {}", out.display()))?;
        eprintln!(
            "{}: {} attempts, {} converged (Φ ≤ {}, penetration ≤ {} m, contact distance ≤ {} m), {:.2} s",
            out.display(),
            rows.len(),
            converged,
            config.thresholds.force_closure,
            config.thresholds.penetration,
            config.thresholds.contact_distance,
            secs
        );
    }
    Ok(())
}
