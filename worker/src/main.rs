//! `hugs-worker`: joins a HUGS run (`--connect` to its coordinator) and generates grasps until the
//! run is finished. `hugs-worker stage …` is how the worker starts its own stage processes.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use hugs_schemas::RunInfo;
use hugs_worker::context::RunContext;
use hugs_worker::stages::{StageKind, run_stage};
use hugs_worker::supervisor::{WorkerConfig, run_worker};

// See the `hugs` binary: mimalloc keeps the learned prior's tensors' pages in the process.
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser, Debug)]
#[command(name = "hugs-worker", version, about = "A worker of the HUGS grasp factory")]
struct Cli {
    #[command(subcommand)]
    stage: Option<StageCmd>,
    /// Zenoh endpoint of the coordinator, e.g. `tcp/10.0.0.1:7447` or `tls/coord01:7447`
    /// (repeatable; replaces the endpoints of the configuration file).
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh configuration file, e.g. the `worker.json5` of `hugs secrets init` [default: the file
    /// `ZENOH_CONFIG` names, else plain TCP].
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Run id.
    #[arg(long, default_value = "hugs")]
    run_id: String,
    /// Worker id, unique in the run [default: <host>-<pid>].
    #[arg(long)]
    worker_id: Option<String>,
    /// Optimizer stage processes [default: one per core].
    #[arg(long)]
    optimizers: Option<u32>,
    /// The run directory as this host mounts it [default: the coordinator's path], or the run's
    /// bucket, `s3://bucket/prefix` (read with the `AWS_*` environment) [default: the bucket the
    /// coordinator names]. Either lets a worker started after the run finished see so and exit.
    #[arg(long)]
    out: Option<String>,
    /// Cache of a bucket run's catalog, meshes and prior on this host [default:
    /// $XDG_CACHE_HOME/hugs, i.e. ~/.cache/hugs].
    #[arg(long, value_name = "DIR")]
    cache: Option<PathBuf>,
    /// Jobs held at once.
    #[arg(long, default_value_t = 2)]
    max_jobs: usize,
    /// Exit when the parent process exits (used by `hugs run`).
    #[arg(long, hide = true)]
    exit_with_parent: bool,
    /// Give up after this many seconds without an answer from the coordinator [default: never].
    #[arg(long)]
    give_up_s: Option<u64>,
}

#[derive(Subcommand, Debug)]
enum StageCmd {
    /// Runs one stage process (started by the worker itself).
    #[command(hide = true)]
    Stage {
        /// Stage kind.
        #[arg(value_enum)]
        kind: StageKind,
        /// Index among stages of this kind.
        #[arg(long, default_value_t = 0)]
        index: u32,
        /// Optimizer stages of the worker.
        #[arg(long)]
        optimizers: u32,
        /// Worker id.
        #[arg(long)]
        worker_id: String,
        /// The run's description (JSON).
        #[arg(long)]
        run_info: String,
        /// The run directory as this host mounts it.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| {
            s.trim().chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect()
        })
        .unwrap_or_else(|_| "host".into())
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
            tracing_subscriber::EnvFilter::new("info,zenoh=error,iceoryx2_bb_loggers=error")
        }))
        .with_writer(std::io::stderr)
        // Colours only on a terminal: a Slurm or systemd log is a file.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    match cli.stage {
        Some(StageCmd::Stage { kind, index, optimizers, worker_id, run_info, out }) => {
            let info: RunInfo = serde_json::from_str(&run_info).context("parsing --run-info")?;
            let ctx = RunContext::load(info, &worker_id, out.as_deref())?;
            run_stage(&ctx, kind, index, optimizers)
                .with_context(|| format!("stage {} {index} of worker {worker_id}", kind.name()))
        }
        None => {
            let cores = std::thread::available_parallelism().map(|n| n.get() as u32).unwrap_or(1);
            let (out, bucket) = match cli.out.as_deref().map(hugs_dataset::Location::parse).transpose()? {
                Some(hugs_dataset::Location::Dir(d)) => (Some(d), None),
                Some(hugs_dataset::Location::Bucket(url)) => (None, Some(url)),
                None => (None, None),
            };
            run_worker(WorkerConfig {
                connect: cli.connect,
                zenoh_config: cli.zenoh_config,
                run_id: cli.run_id,
                worker_id: cli.worker_id.unwrap_or_else(|| format!("{}-{}", host_name(), std::process::id())),
                optimizers: cli.optimizers.unwrap_or(cores),
                out,
                bucket,
                cache: cli.cache,
                max_jobs: cli.max_jobs.max(1),
                exit_with_parent: cli.exit_with_parent,
                give_up_after: cli.give_up_s.map(Duration::from_secs),
            })
        }
    }
}
