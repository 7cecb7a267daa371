//! The grasp file that `hugs filter` and `hugs sim export` read, with its hands and scenes.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use hugs_dataset::{GraspFileMeta, read_grasps};
use hugs_hand::{Hand, HandSet};
use hugs_schemas::{GraspRow, SceneRow};
use hugs_sim::SimConfig;

/// The grasp file a simulation command reads, and how to read it.
#[derive(Args, Debug)]
pub struct GraspInput {
    /// Grasp file written by `hugs optimize` (or a factory shard), or a run directory (every
    /// shard in its grasps/).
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
    pub fn load(&self) -> anyhow::Result<(SimConfig, Loaded)> {
        Ok((sim_config(self.config.as_deref())?, load(&self.input, self.scenes.as_deref())?))
    }
}

/// The lift-test settings of a TOML file (every key optional), or the defaults.
pub fn sim_config(path: Option<&Path>) -> anyhow::Result<SimConfig> {
    match path {
        Some(p) => {
            toml::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("parsing lift-test config {}", p.display()))
        }
        None => Ok(SimConfig::default()),
    }
}

/// A grasp file with everything needed to simulate its rows.
pub struct Loaded {
    /// The rows.
    pub rows: Vec<GraspRow>,
    /// The file's metadata.
    pub meta: GraspFileMeta,
    /// The scenes the rows refer to, by id.
    pub scenes: HashMap<String, SceneRow>,
    /// The hands of the rows.
    pub hands: HandSet,
}

/// The rows and metadata of a grasp file, or of every shard of a run directory (the first
/// shard's metadata, with every shard's scenes).
fn read_input(input: &Path) -> anyhow::Result<(Vec<GraspRow>, GraspFileMeta)> {
    if !input.is_dir() {
        return read_grasps(input).with_context(|| format!("reading grasp file {}", input.display()));
    }
    let run = hugs_dataset::RunDir::new(input);
    let shards = run.shards().with_context(|| format!("{} is a directory but not a run", input.display()))?;
    let mut all: Option<(Vec<GraspRow>, GraspFileMeta)> = None;
    for shard in &shards {
        let (rows, meta) =
            read_grasps(shard).with_context(|| format!("reading grasp shard {}", shard.display()))?;
        match &mut all {
            None => all = Some((rows, meta)),
            Some((r, m)) => {
                r.extend(rows);
                m.scenes.extend(meta.scenes);
            }
        }
    }
    all.with_context(|| format!("run {} has no grasp shards in grasps/", input.display()))
}

/// A grasp file (or a run directory's shards) with its hands and scenes (`catalog` for files
/// whose metadata does not describe them).
pub fn load(input: &Path, catalog: Option<&Path>) -> anyhow::Result<Loaded> {
    let (rows, meta) = read_input(input)?;
    let mut scenes: HashMap<String, SceneRow> =
        meta.scenes.iter().map(|s| (s.scene_id.clone(), s.clone())).collect();
    if let Some(c) = catalog {
        let rows =
            hugs_dataset::read_catalog(c).with_context(|| format!("reading catalog {}", c.display()))?;
        scenes.extend(rows.into_iter().map(|s| (s.scene_id.clone(), s)));
    }
    let mut hands = BTreeMap::new();
    for row in &rows {
        for (side, present) in [("right", row.right.is_some()), ("left", row.left.is_some())] {
            if !present || hands.contains_key(side) {
                continue;
            }
            // Files without `hugs.hands` name the hand in the rows: with its side (`shadow-right`,
            // joined by `+` for two) or, before schema v8, by family (`shadow`).
            let reference = meta.hands.get(side).cloned().unwrap_or_else(|| {
                let named = row.hand.split('+').find(|n| n.ends_with(&format!("-{side}")));
                named.map_or_else(|| format!("{}-{side}", row.hand), str::to_string)
            });
            let hand =
                Hand::from_reference(&reference).with_context(|| format!("loading hand {reference}"))?;
            hands.insert(side.to_string(), hand);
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
    // The single hand is the right one when there is one; a left hand joins it for bimanual rows.
    let (right, left) = (hands.remove("right"), hands.remove("left"));
    let hands = match (right, left) {
        (Some(r), l) => HandSet::new(r, l),
        (None, Some(l)) => HandSet::new(l, None),
        (None, None) => bail!("{}: no row has a hand pose", input.display()),
    };
    Ok(Loaded { rows, meta, scenes, hands })
}

impl Loaded {
    /// The scene of id `id`.
    pub fn scene(&self, id: &str) -> anyhow::Result<&SceneRow> {
        self.scenes.get(id).with_context(|| {
            format!(
                "scene {id} is not described in the grasp file's metadata; pass the catalog with --scenes"
            )
        })
    }
}
