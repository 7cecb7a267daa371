//! Setting a run up: scenes → jobs → ledger, the check of committed shards on resume, and the run
//! description workers fetch. Shared by `hugs coordinator` and `hugs run`.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use hugs_schemas::{ContactMode, Job, PriorMethod, RunInfo};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::control::sha256_file;
use crate::ledger::{Ledger, Opened};

/// Everything that determines a run's dataset (written to `<out>/run.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    /// Run id.
    pub run_id: String,
    /// Scene catalog.
    pub catalog: PathBuf,
    /// Run directory.
    pub out: PathBuf,
    /// Scenes per job.
    pub job_size: usize,
    /// At most this many scenes of the catalog (in catalog order).
    pub max_scenes: Option<usize>,
    /// Hand family or hand config file.
    pub hand: String,
    /// Contact modes.
    pub modes: Vec<ContactMode>,
    /// Attempts per scene.
    pub budget: u32,
    /// Run seed.
    pub seed: u64,
    /// Prior method.
    pub prior: PriorMethod,
    /// Scale rules for Heur-Single / Heur-Multi (JSON text of `hugs prior fit`).
    pub prior_rules: Option<String>,
    /// Heur-Multi's share threshold.
    pub prior_threshold: f64,
    /// The trained prior of `hugs` / `hugs-single` (a directory written by `hugs prior train`).
    #[serde(default)]
    pub prior_model: Option<PathBuf>,
    /// Optimizer settings (TOML text).
    pub optim_config: Option<String>,
    /// Lift-test settings (TOML text).
    pub sim_config: Option<String>,
}

/// A run ready to serve.
pub struct PreparedRun {
    /// The ledger.
    pub ledger: Ledger,
    /// How it was opened.
    pub opened: Opened,
    /// What workers are told.
    pub info: RunInfo,
    /// Jobs of the run.
    pub jobs: Vec<Job>,
    /// Committed jobs whose shard was missing or changed and that go back in the queue.
    pub redone: Vec<String>,
}

/// Parses a comma-separated mode list.
pub fn parse_modes(names: &[String]) -> anyhow::Result<Vec<ContactMode>> {
    names
        .iter()
        .map(|m| {
            ContactMode::from_name(m).with_context(|| {
                format!(
                    "unknown mode `{m}`; expected one of {}",
                    ContactMode::ALL.iter().map(|m| m.name()).collect::<Vec<_>>().join(", ")
                )
            })
        })
        .collect()
}

/// The canonical absolute path of an existing file or directory.
pub fn absolute(p: &Path) -> anyhow::Result<PathBuf> {
    std::fs::canonicalize(p).with_context(|| format!("{} does not exist", p.display()))
}

/// Reads the catalog, cuts it into jobs, opens (or resumes) the ledger in `<out>/ledger.sqlite`
/// and requeues committed jobs whose shard is missing or no longer what was committed.
pub fn prepare(s: &RunSettings) -> anyhow::Result<PreparedRun> {
    anyhow::ensure!(s.job_size > 0, "--job-size must be at least 1");
    anyhow::ensure!(
        s.job_size <= hugs_schemas::MAX_SCENES_PER_JOB,
        "--job-size {} is larger than a worker takes ({})",
        s.job_size,
        hugs_schemas::MAX_SCENES_PER_JOB
    );
    anyhow::ensure!(s.budget > 0, "--budget must be at least 1");
    anyhow::ensure!(!s.modes.is_empty(), "--modes names no mode");
    // A prior this build cannot run, or rules that do not parse, fail here, not on the workers.
    hugs_prior::Baseline::for_run(
        s.prior,
        s.prior_rules.as_deref(),
        "--prior-rules",
        s.prior_threshold,
        &s.modes,
    )?;
    let learned = match (&s.prior_model, s.prior.is_learned()) {
        (Some(dir), true) => {
            let p = hugs_prior::learned::LearnedPrior::load(dir)
                .with_context(|| format!("--prior-model {}", dir.display()))?;
            Some((dir.clone(), p.sidecar.weights_sha256))
        }
        (None, true) => bail!(
            "--prior {} needs --prior-model <dir> (a prior trained by `hugs prior train`)",
            s.prior.name()
        ),
        (Some(_), false) => bail!("--prior-model is for --prior hugs or hugs-single, not {}", s.prior.name()),
        (None, false) => None,
    };
    let mut scenes = hugs_scene::read_catalog(&s.catalog)
        .with_context(|| format!("reading catalog {}", s.catalog.display()))?;
    if let Some(n) = s.max_scenes {
        scenes.truncate(n);
    }
    if scenes.is_empty() {
        bail!("{} has no scenes", s.catalog.display());
    }
    let jobs: Vec<Job> = scenes
        .chunks(s.job_size)
        .enumerate()
        .map(|(i, chunk)| Job {
            run_id: s.run_id.clone(),
            job_id: format!("job-{i:06}"),
            scene_ids: chunk.iter().map(|sc| sc.scene_id.clone()).collect(),
            hand: s.hand.clone(),
            modes: s.modes.clone(),
            budget_per_scene: s.budget,
            run_seed: s.seed,
        })
        .collect();
    let mut h = Sha256::new();
    h.update(serde_json::to_vec(&jobs)?);
    h.update(s.prior.name());
    h.update(s.prior_rules.as_deref().unwrap_or(""));
    h.update(s.prior_threshold.to_le_bytes());
    h.update(s.optim_config.as_deref().unwrap_or(""));
    h.update([0]);
    h.update(s.sim_config.as_deref().unwrap_or(""));
    if let Some((_, sha)) = &learned {
        h.update([0]);
        h.update(sha.as_bytes());
    }
    let config_hash: String = h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect();
    std::fs::create_dir_all(&s.out).with_context(|| format!("creating {}", s.out.display()))?;
    let (mut ledger, opened) = Ledger::open(&s.out.join("ledger.sqlite"), &s.run_id, &config_hash, &jobs)?;
    let mut redone = Vec::new();
    for job in ledger.committed()? {
        let path = s.out.join(&job.record.shard_path);
        let ok = sha256_file(&path).is_ok_and(|sha| sha == job.record.shard_sha256)
            && hugs_optim::inspect_grasps(&path).is_ok_and(|sum| sum.rows == job.record.rows);
        if !ok {
            ledger.reopen(&job.job_id)?;
            redone.push(job.job_id);
        }
    }
    // The prior travels with the run directory, as the catalog does (after the ledger accepted
    // the settings: a refused rerun leaves the run's copy alone).
    let prior_model = match &learned {
        Some((src, sha)) => Some((copy_prior(src, &s.out.join("prior"), sha)?, sha.clone())),
        None => None,
    };
    let hand = if s.hand.ends_with(".toml") {
        absolute(Path::new(&s.hand))?.display().to_string()
    } else {
        s.hand.clone()
    };
    let info = RunInfo {
        run_id: s.run_id.clone(),
        out_dir: absolute(&s.out)?.display().to_string(),
        catalog: absolute(&s.catalog)?.display().to_string(),
        hand,
        modes: s.modes.clone(),
        budget_per_scene: s.budget,
        run_seed: s.seed,
        prior: s.prior,
        prior_rules: s.prior_rules.clone(),
        prior_threshold: s.prior_threshold,
        optim_config: s.optim_config.clone(),
        sim_config: s.sim_config.clone(),
        prior_model: prior_model.as_ref().map(|(p, _)| p.display().to_string()),
        prior_model_sha256: prior_model.map(|(_, sha)| sha),
    };
    Ok(PreparedRun { ledger, opened, info, jobs, redone })
}

/// Copies a trained prior (weights and sidecar) into the run directory unless the copy there
/// already has weights `sha`; returns the copy's absolute path.
fn copy_prior(src: &Path, dest: &Path, sha: &str) -> anyhow::Result<PathBuf> {
    use hugs_prior::learned::{SIDECAR_FILE, WEIGHTS_FILE};
    let have = hugs_prior::learned::LearnedPrior::load(dest).ok().map(|p| p.sidecar.weights_sha256);
    if have.as_deref() != Some(sha) {
        std::fs::create_dir_all(dest).with_context(|| format!("creating {}", dest.display()))?;
        for f in [WEIGHTS_FILE, SIDECAR_FILE] {
            let tmp = dest.join(format!("{f}.tmp"));
            std::fs::copy(src.join(f), &tmp)
                .with_context(|| format!("copying {} to {}", src.join(f).display(), tmp.display()))?;
            std::fs::rename(&tmp, dest.join(f))?;
        }
    }
    absolute(dest)
}
