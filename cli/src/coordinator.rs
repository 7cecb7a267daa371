//! `hugs coordinator`: shards a scene catalog into jobs, keeps them in the run's ledger and serves
//! the control plane over Zenoh until every job is committed or given up; then, once its workers
//! have seen that the run is finished, writes the run's statistics and report and exits.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use hugs_coordinator::control::Server;
use hugs_coordinator::setup::prepare;

use crate::args::{RunArgs, out_location};
use crate::report::{committed_stats, finish, report_given_up, report_opened, unfinish};

/// Arguments of `hugs coordinator`.
#[derive(Args, Debug)]
pub struct CoordinatorArgs {
    /// Scene catalog (`hugs scenes build`).
    #[arg(long)]
    pub scenes: PathBuf,
    /// Where the run lives: a run directory every worker mounts (the ledger, `ledger.sqlite`, and
    /// the workers' shards live there), or a bucket, `s3://bucket/prefix` (configured by the
    /// `AWS_*` environment; the ledger stays on this host, see --state-dir).
    #[arg(long)]
    pub out: String,
    /// For a run in a bucket: this host's directory for its ledger and statistics [default:
    /// $XDG_STATE_HOME/hugs/s3/<bucket>/<prefix>, i.e. ~/.local/state/…].
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    /// Zenoh endpoint to listen on, e.g. `tls/0.0.0.0:7447` (repeatable; replaces the endpoints
    /// of the configuration file).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh configuration file, e.g. the `coordinator.json5` of `hugs secrets init` [default: the
    /// file `ZENOH_CONFIG` names, else plain TCP on --listen].
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// The ledger [default: <out>/ledger.sqlite, or <state dir>/ledger.sqlite for a bucket]: e.g.
    /// on a disk of the coordinator's own when the run directory is on a network file system
    /// (SQLite's locking is not for those). The run directory records where it is; a resume must
    /// give the same path.
    #[arg(long, value_name = "FILE")]
    pub ledger: Option<PathBuf>,
    /// Once the run is finished, serve "finished" for at most this long while workers are still
    /// connected, so that they exit on their own.
    #[arg(long, default_value_t = 60)]
    pub linger_s: u64,
    /// Print a progress line this often (seconds; 0: never).
    #[arg(long, default_value_t = 30)]
    pub progress_s: u64,
    #[command(flatten)]
    pub run: RunArgs,
}

/// Runs `hugs coordinator` until the run is finished.
pub fn run(args: CoordinatorArgs) -> anyhow::Result<()> {
    let config = hugs_control::load_config(args.zenoh_config.as_deref(), &args.listen, &[])?;
    let listen = hugs_control::endpoints(&config, "listen");
    anyhow::ensure!(
        !listen.is_empty(),
        "nothing to listen on: give --listen <endpoint> (e.g. tls/0.0.0.0:7447) or a --zenoh-config that names one"
    );
    let (out, bucket) = out_location(&args.out, args.state_dir.as_deref())?;
    let mut settings = args.run.settings(&args.scenes, &out)?;
    settings.ledger = args.ledger.clone();
    settings.store = bucket;
    let mut prepared = prepare(&settings)?;
    let store = prepared.check.store().cloned();
    prepared.ledger.set_max_leases(args.run.max_leases);
    report_opened(&prepared, &settings.run_id, settings.job_size);
    if prepared.ledger.counts()?.done() {
        eprintln!("run {} is already finished; nothing to do", settings.run_id);
        let jobs = committed_stats(&prepared.ledger)?;
        let bucket = store.as_ref().map(|s| (s, &prepared.ledger));
        return finish(&out, &settings.run_id, &jobs, bucket);
    }
    unfinish(&out, store.as_ref())?;
    let secured = hugs_control::all_tls(&config);
    let (_session, server) = Server::listen(config, prepared, &settings, args.run.lease_s * 1000)?;
    eprintln!("coordinator of run {} listening on {}", settings.run_id, listen.join(", "));
    if !secured {
        eprintln!(
            "warning: the control plane is not all TLS: anyone who reaches {} can claim and commit jobs; `hugs secrets init` writes a configuration with mutual TLS and access control",
            listen.join(", ")
        );
    }
    let started = Instant::now();
    let mut last_line = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(500));
        if !server.is_running() {
            // The server ended on its own: a ledger error, which join() names.
            server.join()?;
            anyhow::bail!("the coordinator's server stopped");
        }
        let st = server.status()?;
        if st.finished() {
            break;
        }
        if args.progress_s > 0 && last_line.elapsed() >= Duration::from_secs(args.progress_s) {
            last_line = Instant::now();
            eprintln!("run {}: {}", settings.run_id, crate::status::summary(&st));
        }
    }
    // Workers learn that the run is finished from their next claim, and leave.
    let linger = Instant::now() + Duration::from_secs(args.linger_s);
    while Instant::now() < linger && server.status()?.workers.iter().any(|w| w.alive) {
        std::thread::sleep(Duration::from_millis(200));
    }
    let ledger = server.stop()?;
    report_given_up(&ledger);
    let jobs = committed_stats(&ledger)?;
    let attempts: u64 = jobs.iter().map(|s| s.attempts).sum();
    eprintln!(
        "run {} finished: {} jobs, {attempts} attempts in {:.1} s",
        settings.run_id,
        ledger.counts()?.total(),
        started.elapsed().as_secs_f64()
    );
    finish(&out, &settings.run_id, &jobs, store.as_ref().map(|s| (s, &ledger)))
}
