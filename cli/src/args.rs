//! Arguments shared by `hugs coordinator` and `hugs run`, and the parsers of names on the command
//! line.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use hugs_coordinator::setup::{RunSettings, absolute};
use hugs_schemas::{ContactMode, PriorMethod};

/// What determines a run's dataset: shared by `hugs coordinator` and `hugs run`.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Run id (the Zenoh keys are `hugs/<run id>/…`).
    #[arg(long, default_value = "hugs")]
    pub run_id: String,
    /// Scenes per job.
    #[arg(long, default_value_t = 8)]
    pub job_size: usize,
    /// At most this many scenes of the catalog (in catalog order).
    #[arg(long)]
    pub max_scenes: Option<usize>,
    /// Hand family (`shadow`, `leap`) or a hand config file (.toml, single-hand modes).
    #[arg(long, default_value = "shadow")]
    pub hand: String,
    /// Contact modes, comma-separated.
    #[arg(long, default_value = "single-two,single-three,single-full,both-full", value_delimiter = ',')]
    pub modes: Vec<String>,
    /// Attempts per scene (B).
    #[arg(long, default_value_t = 40)]
    pub budget: u32,
    /// Run seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Prior that allots the budget: heur-multi (equal shares for the modes the scale rules
    /// keep, or for every mode without rules), heur-single (the rules' most frequent mode per
    /// scale bin; needs --prior-rules), heur-fix (Single-Full only), or the learned prior: hugs
    /// (modes and wrists from --prior-model), hugs-single (its most probable mode only) or
    /// hugs-modes (its modes' budget, the optimizer's own convex-hull wrists).
    #[arg(long, default_value = "heur-multi", value_parser = parse_prior)]
    pub prior: PriorMethod,
    /// Scale rules for heur-single / heur-multi, as written by `hugs prior fit` [default for
    /// heur-multi: every mode of --modes at every scale].
    #[arg(long)]
    pub prior_rules: Option<PathBuf>,
    /// Heur-Multi keeps the modes whose share in the scene's scale bin reaches this.
    #[arg(long, default_value_t = 0.1)]
    pub prior_threshold: f64,
    /// The trained prior of hugs / hugs-single / hugs-modes (a directory written by `hugs prior
    /// train`).
    #[arg(long)]
    pub prior_model: Option<PathBuf>,
    /// Optimizer settings (TOML; every key optional, see hugs-optim's `OptimConfig`).
    #[arg(long)]
    pub optim_config: Option<PathBuf>,
    /// Lift-test settings (TOML; every key optional, see hugs-sim's `SimConfig`).
    #[arg(long)]
    pub sim_config: Option<PathBuf>,
    /// Lease duration, seconds (heartbeats extend it).
    #[arg(long, default_value_t = 60)]
    pub lease_s: u64,
    /// A job leased this many times without a commit is given up (a job that takes down every
    /// worker that runs it must not take down the cluster); the run finishes without it and
    /// says so. A rerun with a higher value offers it again.
    #[arg(long, default_value_t = hugs_coordinator::ledger::DEFAULT_MAX_LEASES)]
    pub max_leases: u64,
}

/// Parses the name of a prior a run can plan with (every method but `external` and `distilled`,
/// which mark imported and sampled grasps).
pub fn parse_prior(s: &str) -> Result<PriorMethod, String> {
    match PriorMethod::from_name(s) {
        Some(m) if m.plans_runs() => Ok(m),
        _ => Err(format!(
            "unknown prior `{s}`; expected one of {}",
            PriorMethod::ALL
                .iter()
                .filter(|m| m.plans_runs())
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join(", ")
        )),
    }
}

fn read_text(p: &Option<PathBuf>) -> anyhow::Result<Option<String>> {
    p.as_ref()
        .map(|p| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display())))
        .transpose()
}

impl RunArgs {
    /// The run's settings with catalog `catalog` and run directory `out` (for a bucket run, its
    /// local directory; `RunSettings::store` is set by the caller).
    pub fn settings(&self, catalog: &Path, out: &Path) -> anyhow::Result<RunSettings> {
        let optim_config = read_text(&self.optim_config)?;
        if let Some(t) = &optim_config {
            toml::from_str::<hugs_optim::OptimConfig>(t).context("parsing --optim-config")?;
        }
        let sim_config = read_text(&self.sim_config)?;
        if let Some(t) = &sim_config {
            toml::from_str::<hugs_sim::SimConfig>(t).context("parsing --sim-config")?;
        }
        Ok(RunSettings {
            run_id: self.run_id.clone(),
            catalog: catalog.to_path_buf(),
            out: out.to_path_buf(),
            job_size: self.job_size,
            max_scenes: self.max_scenes,
            hand: self.hand.clone(),
            modes: parse_modes(&self.modes)?,
            budget: self.budget,
            seed: self.seed,
            prior: self.prior,
            prior_rules: read_text(&self.prior_rules)?,
            prior_threshold: self.prior_threshold,
            prior_model: self.prior_model.as_deref().map(absolute).transpose()?,
            optim_config,
            sim_config,
            ledger: None,
            store: None,
        })
    }
}

/// Parses a list of contact mode names.
pub fn parse_modes(names: &[String]) -> anyhow::Result<Vec<ContactMode>> {
    names.iter().map(|m| parse_mode(m).map_err(anyhow::Error::msg)).collect()
}

/// Parses a contact mode name.
pub fn parse_mode(s: &str) -> Result<ContactMode, String> {
    ContactMode::from_name(s).ok_or_else(|| {
        format!(
            "unknown mode `{s}`; expected one of {}",
            ContactMode::ALL.iter().map(|m| m.name()).collect::<Vec<_>>().join(", ")
        )
    })
}

/// Where `--out` puts a run: its local directory and, for `s3://bucket/prefix`, the bucket. A
/// bucket run's local directory (the ledger, the catalog built or read, the statistics before
/// they are uploaded) is `--state-dir`, by default
/// `$XDG_STATE_HOME/hugs/s3/<bucket>/<prefix>` (`~/.local/state/…`).
pub fn out_location(out: &str, state_dir: Option<&Path>) -> anyhow::Result<(PathBuf, Option<String>)> {
    match hugs_dataset::Location::parse(out)? {
        hugs_dataset::Location::Dir(dir) => {
            anyhow::ensure!(state_dir.is_none(), "--state-dir is for a run in a bucket (--out s3://…)");
            Ok((dir, None))
        }
        hugs_dataset::Location::Bucket(url) => {
            let local = match state_dir {
                Some(d) => d.to_path_buf(),
                None => {
                    let base = match std::env::var_os("XDG_STATE_HOME").filter(|v| !v.is_empty()) {
                        Some(d) => PathBuf::from(d),
                        None => PathBuf::from(std::env::var_os("HOME").context(
                            "neither XDG_STATE_HOME nor HOME is set: give --state-dir for the run's ledger",
                        )?)
                        .join(".local/state"),
                    };
                    base.join("hugs/s3").join(url.trim_start_matches("s3://"))
                }
            };
            Ok((local, Some(url)))
        }
    }
}
