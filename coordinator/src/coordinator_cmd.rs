//! `hugs coordinator`: shards a scene catalog into jobs, keeps them in the run's ledger and serves
//! the control plane over Zenoh until stopped.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use hugs_coordinator::control::{Server, ServerConfig, zenoh_config};
use hugs_coordinator::ledger::Opened;
use hugs_coordinator::setup::{PreparedRun, RunSettings, absolute, parse_modes, prepare};
use hugs_schemas::PriorMethod;
use zenoh::Wait;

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

/// Parses a prior method name.
pub fn parse_prior(s: &str) -> Result<PriorMethod, String> {
    PriorMethod::from_name(s).ok_or_else(|| {
        format!(
            "unknown prior `{s}`; expected one of {}",
            PriorMethod::ALL.iter().map(|m| m.name()).collect::<Vec<_>>().join(", ")
        )
    })
}

fn read_text(p: &Option<PathBuf>) -> anyhow::Result<Option<String>> {
    p.as_ref()
        .map(|p| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display())))
        .transpose()
}

impl RunArgs {
    /// The run's settings with catalog `catalog` and run directory `out`.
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
        })
    }
}

/// Arguments of `hugs coordinator`.
#[derive(Args, Debug)]
pub struct CoordinatorArgs {
    /// Scene catalog (`hugs scenes build`).
    #[arg(long)]
    pub scenes: PathBuf,
    /// Run directory: the ledger (`ledger.sqlite`) and the workers' shards live here.
    #[arg(long)]
    pub out: PathBuf,
    /// Zenoh endpoint to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long, required = true)]
    pub listen: Vec<String>,
    #[command(flatten)]
    pub run: RunArgs,
}

/// Reports how a run was opened.
pub fn report_opened(run: &PreparedRun, run_id: &str, job_size: usize) {
    match run.opened {
        Opened::Fresh { jobs } => eprintln!("run {run_id}: {jobs} jobs of up to {job_size} scenes"),
        Opened::Resumed { committed, requeued } => {
            eprintln!("run {run_id}: resumed, {committed} jobs committed, {requeued} leases requeued")
        }
    }
    for note in &run.notes {
        eprintln!("run {run_id}: {note}");
    }
    for job in &run.redone {
        eprintln!("job {job}: its shard is missing or changed; the job goes back in the queue");
    }
    report_given_up(&run.ledger);
}

/// Says which jobs are given up (leased `--max-leases` times without a commit), if any.
pub fn report_given_up(ledger: &hugs_coordinator::ledger::Ledger) {
    let given_up = match ledger.given_up() {
        Ok(g) => g,
        Err(e) => {
            eprintln!("could not list the given-up jobs: {e}");
            return;
        }
    };
    if given_up.is_empty() {
        return;
    }
    let names: Vec<String> = given_up.iter().take(10).map(|(j, n)| format!("{j} ({n} leases)")).collect();
    eprintln!(
        "{} job(s) given up after {} leases without a commit, their scenes left out: {}{}; \
         their stages kept crashing on the workers that ran them (see their logs); rerun with a higher --max-leases to try again",
        given_up.len(),
        ledger.max_leases(),
        names.join(", "),
        if given_up.len() > 10 { ", …" } else { "" }
    );
}

/// Opens a Zenoh session listening on `listen` and serves the prepared run on it.
pub fn serve(
    listen: &[String],
    prepared: PreparedRun,
    settings: &RunSettings,
    lease_s: u64,
) -> anyhow::Result<(zenoh::Session, Server)> {
    let session =
        zenoh::open(zenoh_config(listen, &[])?).wait().map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let server = Server::start(
        &session,
        prepared.ledger,
        ServerConfig {
            run_id: settings.run_id.clone(),
            out_dir: settings.out.clone(),
            lease_ms: lease_s * 1000,
            info: prepared.info,
        },
    )?;
    Ok((session, server))
}

/// Runs `hugs coordinator` until the process is stopped.
pub fn run(args: CoordinatorArgs) -> anyhow::Result<()> {
    let settings = args.run.settings(&args.scenes, &args.out)?;
    let mut prepared = prepare(&settings)?;
    prepared.ledger.set_max_leases(args.run.max_leases);
    report_opened(&prepared, &settings.run_id, settings.job_size);
    let (_session, server) = serve(&args.listen, prepared, &settings, args.run.lease_s)?;
    eprintln!("coordinator of run {} listening on {}", settings.run_id, args.listen.join(", "));
    server.join()?;
    Ok(())
}
