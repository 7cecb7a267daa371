//! `hugs filter` (MuJoCo lift test of every row of a grasp file) and `hugs sim export` (one row as
//! a standalone MJCF scene).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use hugs_hand::Hand;
use hugs_optim::{GraspFileMeta, read_grasps, write_grasps};
use hugs_schemas::{GraspRow, SceneRow};
use hugs_sim::{ConvexPieces, LiftScene, SimConfig, SimHands, scene_pieces};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::optimize_cmd::load_hand_reference;

/// The grasp file a simulation command reads, and how to read it.
#[derive(Args, Debug)]
pub struct GraspInput {
    /// Grasp file written by `hugs optimize` (or a factory shard).
    #[arg(long = "in")]
    pub input: PathBuf,
    /// Scene catalog to look scenes up in when the grasp file's metadata does not describe them.
    #[arg(long)]
    pub scenes: Option<PathBuf>,
    /// Lift-test settings (TOML; every key optional, see hugs-sim's `SimConfig`).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl GraspInput {
    /// The lift-test settings and the file with its hands and scenes.
    fn load(&self) -> anyhow::Result<(SimConfig, Loaded)> {
        Ok((sim_config(self.config.as_deref())?, load(&self.input, self.scenes.as_deref())?))
    }
}

/// Arguments of `hugs filter`.
#[derive(Args, Debug)]
pub struct FilterArgs {
    #[command(flatten)]
    pub grasps: GraspInput,
    /// Output grasp file with the simulation columns filled.
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `hugs sim export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    #[command(flatten)]
    pub grasps: GraspInput,
    /// Row index (0-based) of the grasp to export.
    #[arg(long)]
    pub row: usize,
    /// Output folder: `scene.xml` and `meshes/`.
    #[arg(long)]
    pub out: PathBuf,
}

fn sim_config(path: Option<&Path>) -> anyhow::Result<SimConfig> {
    match path {
        Some(p) => {
            toml::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("parsing lift-test config {}", p.display()))
        }
        None => Ok(SimConfig::default()),
    }
}

/// A grasp file with everything needed to simulate its rows.
struct Loaded {
    rows: Vec<GraspRow>,
    meta: GraspFileMeta,
    scenes: HashMap<String, SceneRow>,
    hands: BTreeMap<String, Hand>,
}

fn load(input: &Path, catalog: Option<&Path>) -> anyhow::Result<Loaded> {
    let (rows, meta) =
        read_grasps(input).with_context(|| format!("reading grasp file {}", input.display()))?;
    let mut scenes: HashMap<String, SceneRow> =
        meta.scenes.iter().map(|s| (s.scene_id.clone(), s.clone())).collect();
    if let Some(c) = catalog {
        let rows = hugs_scene::read_catalog(c).with_context(|| format!("reading catalog {}", c.display()))?;
        scenes.extend(rows.into_iter().map(|s| (s.scene_id.clone(), s)));
    }
    let mut hands = BTreeMap::new();
    for row in &rows {
        for (side, present) in [("right", row.right.is_some()), ("left", row.left.is_some())] {
            if !present || hands.contains_key(side) {
                continue;
            }
            let reference = meta.hands.get(side).cloned().unwrap_or_else(|| format!("{}-{side}", row.hand));
            hands.insert(side.to_string(), load_hand_reference(&reference)?);
        }
    }
    for (side, hand) in &hands {
        if let Some(names) = meta.joint_names.get(side) {
            let ours: Vec<&str> = hand.model().joints().iter().map(|j| j.name.as_str()).collect();
            if names.iter().map(String::as_str).ne(ours.iter().copied()) {
                bail!(
                    "{}: the {side} hand's joint names in the file do not match hand {}: file {names:?}, hand {ours:?}",
                    input.display(),
                    hand.name()
                );
            }
        }
    }
    Ok(Loaded { rows, meta, scenes, hands })
}

impl Loaded {
    fn scene(&self, id: &str) -> anyhow::Result<&SceneRow> {
        self.scenes.get(id).with_context(|| {
            format!(
                "scene {id} is not described in the grasp file's metadata; pass the catalog with --scenes"
            )
        })
    }

    fn sim_hands(&self, row: &GraspRow) -> anyhow::Result<SimHands<'_>> {
        let get = |side: &str| self.hands.get(side).with_context(|| format!("no {side} hand loaded"));
        Ok(match (row.right.is_some(), row.left.is_some()) {
            (true, true) => SimHands::Both(get("right")?, get("left")?),
            (true, false) => SimHands::Single(get("right")?),
            (false, true) => SimHands::Single(get("left")?),
            (false, false) => {
                bail!("row of scene {} attempt {} has no hand", row.scene_id, row.attempt_index)
            }
        })
    }
}

/// Runs `hugs filter`.
pub fn filter(args: FilterArgs) -> anyhow::Result<()> {
    let (config, loaded) = args.grasps.load()?;
    let t0 = Instant::now();
    // Group rows by scene and hand set; one compiled scene per group.
    let mut groups: BTreeMap<(String, bool, bool), Vec<usize>> = BTreeMap::new();
    for (i, r) in loaded.rows.iter().enumerate() {
        groups.entry((r.scene_id.clone(), r.right.is_some(), r.left.is_some())).or_default().push(i);
    }
    // Every scene and mesh is checked before anything is simulated.
    let mut pieces: HashMap<String, Arc<ConvexPieces>> = HashMap::new();
    for (scene_id, _, _) in groups.keys() {
        let scene = loaded.scene(scene_id)?;
        if !pieces.contains_key(&scene.mesh_path) {
            pieces.insert(scene.mesh_path.clone(), Arc::new(scene_pieces(scene)?));
        }
    }
    let bar = ProgressBar::new(loaded.rows.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} lift tests, {per_sec}, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix("filter");
    let mut out = loaded.rows.clone();
    for ((scene_id, _, _), members) in &groups {
        let scene = loaded.scene(scene_id)?;
        let hands = loaded.sim_hands(&loaded.rows[members[0]])?;
        let lift = LiftScene::build(hands, scene, &pieces[&scene.mesh_path], &config)
            .with_context(|| format!("assembling the lift test of {scene_id}"))?;
        let outcomes: Vec<_> = members
            .par_iter()
            .map_init(
                || lift.new_data(),
                |data, &i| {
                    let o = lift.run(data, &loaded.rows[i]);
                    bar.inc(1);
                    (i, o)
                },
            )
            .collect();
        for (i, o) in outcomes {
            o.apply(&mut out[i]);
        }
    }
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    write_grasps(&args.out, &out, &loaded.meta).with_context(|| format!("writing {}", args.out.display()))?;
    let ok = out.iter().filter(|r| r.success == Some(true)).count();
    let mut reasons: BTreeMap<&str, usize> = BTreeMap::new();
    for r in &out {
        if let Some(f) = r.failure_reason {
            *reasons.entry(f.name()).or_default() += 1;
        }
    }
    let reasons: Vec<String> = reasons.iter().map(|(k, v)| format!("{k} {v}")).collect();
    eprintln!(
        "{}: {} lift tests, {} succeeded ({:.1} %){}, {:.2} s",
        args.out.display(),
        out.len(),
        ok,
        100.0 * ok as f64 / out.len().max(1) as f64,
        if reasons.is_empty() { String::new() } else { format!("; failed: {}", reasons.join(", ")) },
        secs
    );
    Ok(())
}

/// Runs `hugs sim export`.
pub fn export(args: ExportArgs) -> anyhow::Result<()> {
    let (config, loaded) = args.grasps.load()?;
    let Some(row) = loaded.rows.get(args.row) else {
        bail!(
            "{} has {} rows; --row {} is out of range",
            args.grasps.input.display(),
            loaded.rows.len(),
            args.row
        );
    };
    let scene = loaded.scene(&row.scene_id)?;
    let pieces = scene_pieces(scene)?;
    let hands = loaded.sim_hands(row)?;
    let path = hugs_sim::export_scene(hands, scene, &pieces, &config, row, &args.out)
        .with_context(|| format!("exporting row {} to {}", args.row, args.out.display()))?;
    println!("{}", path.display());
    eprintln!(
        "open it with: python -m mujoco.viewer --mjcf {}  (keyframes: pregrasp, grasp, squeeze)",
        path.display()
    );
    Ok(())
}
