//! What every process of a worker knows about the run: the coordinator's [`RunInfo`], the scene
//! catalog, the hands and the optimizer and lift-test settings.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use hugs_dataset::GraspFileMeta;
use hugs_hand::{Hand, HandSet, Hands};
use hugs_optim::OptimConfig;
use hugs_schemas::{ContactMode, RunInfo, SceneRow};
use hugs_sim::SimConfig;

/// The run as one worker process sees it.
pub struct RunContext {
    /// The coordinator's description of the run.
    pub info: RunInfo,
    /// This worker's id.
    pub worker_id: String,
    /// Run directory as this host sees it.
    pub out_dir: PathBuf,
    /// The catalog, in catalog order (scene index = position).
    pub scenes: Vec<SceneRow>,
    /// Scene id → catalog index.
    pub index: HashMap<String, u32>,
    /// Optimizer settings.
    pub optim: OptimConfig,
    /// Lift-test settings.
    pub sim: SimConfig,
    /// The run's hands: its single hand (every mode uses it) and, when the run has a bimanual
    /// mode, the left hand.
    pub hands: HandSet,
    /// The prior that spreads each scene's budget over the modes.
    pub baseline: hugs_prior::Baseline,
}

/// The run directory and catalog as this host sees them: `out` replaces the coordinator's run
/// directory, and a catalog inside that directory moves with it.
pub fn local_paths(info: &RunInfo, out: Option<&Path>) -> (PathBuf, PathBuf) {
    let theirs = PathBuf::from(&info.out_dir);
    let catalog = PathBuf::from(&info.catalog);
    match out {
        None => (theirs, catalog),
        Some(o) => {
            let cat = catalog.strip_prefix(&theirs).map(|rel| o.join(rel)).unwrap_or(catalog.clone());
            (o.to_path_buf(), cat)
        }
    }
}

/// A path of the run (`path`, as the coordinator sees it) as this host sees it: inside the run
/// directory it moves with `out`.
fn moved(path: &str, info: &RunInfo, out: Option<&Path>) -> PathBuf {
    let p = PathBuf::from(path);
    match out {
        Some(o) => p.strip_prefix(&info.out_dir).map(|rel| o.join(rel)).unwrap_or(p.clone()),
        None => p,
    }
}

impl RunContext {
    /// Loads the catalog, hands and settings the run names.
    pub fn load(info: RunInfo, worker_id: &str, out: Option<&Path>) -> anyhow::Result<RunContext> {
        let baseline = hugs_prior::Baseline::for_run(
            info.prior,
            info.prior_rules.as_deref(),
            "the run's scale rules",
            info.prior_threshold,
            &info.modes,
        )?;
        let (out_dir, catalog) = local_paths(&info, out);
        let scenes = hugs_dataset::read_catalog(&catalog)
            .with_context(|| format!("reading the run's catalog {}", catalog.display()))?;
        let index = scenes.iter().enumerate().map(|(i, s)| (s.scene_id.clone(), i as u32)).collect();
        let optim: OptimConfig = match &info.optim_config {
            Some(t) => toml::from_str(t).context("parsing the run's optimizer settings")?,
            None => OptimConfig::default(),
        };
        let sim: SimConfig = match &info.sim_config {
            Some(t) => toml::from_str(t).context("parsing the run's lift-test settings")?,
            None => SimConfig::default(),
        };
        let bimanual = info.modes.iter().any(|m| m.is_bimanual());
        let hands = HandSet::load(&info.hand, bimanual)
            .with_context(|| format!("loading the run's hand {}", info.hand))?;
        Ok(RunContext {
            info,
            worker_id: worker_id.to_string(),
            out_dir,
            scenes,
            index,
            optim,
            sim,
            hands,
            baseline,
        })
    }

    /// The run directory as this host sees it.
    pub fn run_dir(&self) -> hugs_dataset::RunDir {
        hugs_dataset::RunDir::new(&self.out_dir)
    }

    /// The learned prior's directory as this host sees it.
    pub fn prior_dir(&self) -> anyhow::Result<PathBuf> {
        let p = self.info.prior_model.as_deref().with_context(|| {
            format!("prior `{}` needs a trained prior (--prior-model)", self.info.prior.name())
        })?;
        Ok(moved(p, &self.info, Some(&self.out_dir)))
    }

    /// The names of the run's right and left hand (empty where it has none), from which a grasp
    /// row's `hand` is made.
    pub fn hand_names(&self) -> [&str; 2] {
        let single = self.hands.single();
        match (single.side(), self.hands.left()) {
            (hugs_hand::Side::Right, left) => [single.name(), left.map_or("", |l| l.name())],
            (hugs_hand::Side::Left, _) => ["", single.name()],
        }
    }

    /// The hands of a mode.
    pub fn hands(&self, mode: ContactMode) -> anyhow::Result<Hands<'_>> {
        self.hands.for_mode(mode).with_context(|| format!("mode {mode} needs a left hand"))
    }

    /// The metadata of a shard holding `scenes`.
    pub fn shard_meta(&self, scenes: Vec<SceneRow>) -> GraspFileMeta {
        let mut meta = GraspFileMeta { scenes, ..Default::default() };
        let reference = |h: &Hand| {
            if self.info.hand.ends_with(".toml") { self.info.hand.clone() } else { h.name().to_string() }
        };
        for (side, h) in [("right", Some(self.hands.single())), ("left", self.hands.left())] {
            let Some(h) = h else { continue };
            meta.joint_names.insert(side.into(), h.model().joints().iter().map(|j| j.name.clone()).collect());
            meta.hands.insert(side.into(), reference(h));
            meta.locked_joints.insert(side.into(), h.locked_joint_names());
        }
        meta
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hugs_schemas::PriorMethod;

    #[test]
    fn a_local_run_directory_moves_the_catalog_with_it() {
        let info = RunInfo {
            run_id: "r".into(),
            out_dir: "/srv/runs/r".into(),
            catalog: "/srv/runs/r/scenes.parquet".into(),
            hand: "shadow".into(),
            modes: vec![],
            budget_per_scene: 1,
            run_seed: 0,
            prior: PriorMethod::HeurMulti,
            prior_rules: None,
            prior_threshold: 0.1,
            optim_config: None,
            sim_config: None,
            prior_model: Some("/srv/runs/r/prior".into()),
            prior_model_sha256: None,
        };
        let ctx_dir = moved(&info.prior_model.clone().expect("set"), &info, Some(Path::new("/mnt/r")));
        assert_eq!(ctx_dir, PathBuf::from("/mnt/r/prior"));
        let (o, c) = local_paths(&info, Some(Path::new("/mnt/r")));
        assert_eq!((o, c), (PathBuf::from("/mnt/r"), PathBuf::from("/mnt/r/scenes.parquet")));
        let (o, c) = local_paths(&info, None);
        assert_eq!(o, PathBuf::from("/srv/runs/r"));
        assert_eq!(c, PathBuf::from("/srv/runs/r/scenes.parquet"));
    }
}
