//! The `hugs` command: thin glue that parses arguments, sets up logging and calls the libraries.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod args;
mod coordinator;
mod distill;
mod export;
mod filter;
mod grasp_file;
mod hand;
mod import;
mod optimize;
mod prior;
mod report;
mod run;
mod scenes;
mod secrets;
mod sim;
mod status;

// The learned prior's tensors are large and short-lived: glibc returns them to the system on
// every free, and the page faults and TLB shootdowns cost more than the arithmetic (prior_bench:
// 0.58 → 0.35 s per pose-head iteration with mimalloc).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// HUGS dataset factory: dexterous grasps across contact modes and object scales.
#[derive(Parser, Debug)]
#[command(name = "hugs", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Scene catalogs: objects × stable poses × scales.
    #[command(subcommand)]
    Scenes(ScenesCommand),
    /// Hand models: dof, joints, fingertips, contact modes, forward kinematics.
    Hand(hand::HandArgs),
    /// Optimize force-closure grasps of one scene (heuristic initialization).
    Optimize(optimize::OptimizeArgs),
    /// MuJoCo lift test of every grasp in a grasp file; writes the file with the simulation
    /// columns filled.
    Filter(filter::FilterArgs),
    /// Run the factory on this machine: the coordinator and N workers (local mode). Running it
    /// again on the same --out resumes.
    Run(run::LocalRunArgs),
    /// Serve a run's jobs to workers over Zenoh (the factory's coordinator) until the run is
    /// finished, then write its statistics and report.
    Coordinator(coordinator::CoordinatorArgs),
    /// A run's progress, asked of its coordinator: jobs, attempts and validated grasps per mode,
    /// rate, ETA and workers.
    Status(status::StatusArgs),
    /// A run's figures (the paper's Fig. 3, outcomes, convergence, throughput) as plots in an
    /// HTML page, with their numbers as tables; several runs side by side with --compare.
    Report(report::page::ReportArgs),
    /// Priors: fit scale rules, train the learned prior, sample a prior for a scene, evaluate
    /// mode prediction on held-out objects.
    #[command(subcommand)]
    Prior(prior::PriorCommand),
    /// The distilled grasp generator: train it on runs, evaluate it on held-out objects, sample
    /// a scene.
    #[command(subcommand)]
    Distill(distill::DistillCommand),
    /// Simulation utilities.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Grasps in other projects' formats: DexGraspBench's per-grasp records.
    #[command(subcommand)]
    Export(export::ExportCommand),
    /// Grasps from other projects' formats, with their scenes, for `hugs filter` to judge:
    /// DexGraspBench's per-grasp records.
    #[command(subcommand)]
    Import(import::ImportCommand),
    /// A run's credentials for a cluster: its CA, certificates and Zenoh configuration files.
    #[command(subcommand)]
    Secrets(secrets::SecretsCommand),
}

#[derive(Subcommand, Debug)]
enum SimCommand {
    /// Write one grasp as a standalone MJCF scene with pregrasp/grasp/squeeze keyframes.
    Export(sim::ExportArgs),
    /// Hand–object contacts and penetration MuJoCo finds at each grasp's keyframes.
    Touches(sim::TouchesArgs),
}

#[derive(Subcommand, Debug)]
enum ScenesCommand {
    /// Build the scene catalog of a set of objects and write it as Parquet.
    Build(scenes::BuildArgs),
    /// Print the summary of an existing catalog.
    Summary {
        /// Catalog file written by `hugs scenes build`.
        catalog: PathBuf,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
            tracing_subscriber::EnvFilter::new("info,zenoh=error,iceoryx2_bb_loggers=error")
        }))
        .with_writer(std::io::stderr)
        // Colours only on a terminal: a Slurm or systemd log is a file.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    // Before any thread touches MuJoCo: its messages go to the log, not to stdout.
    hugs_mujoco::route_log_to_tracing();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Scenes(ScenesCommand::Build(args)) => scenes::build(args),
        Command::Scenes(ScenesCommand::Summary { catalog }) => scenes::print_summary(&catalog),
        Command::Hand(args) => hand::run(args),
        Command::Optimize(args) => optimize::run(args),
        Command::Filter(args) => filter::run(args),
        Command::Coordinator(args) => coordinator::run(args),
        Command::Run(args) => run::run(args),
        Command::Status(args) => status::run(args),
        Command::Report(args) => report::page::run(args),
        Command::Prior(cmd) => prior::run(cmd),
        Command::Distill(cmd) => distill::run(cmd),
        Command::Sim(SimCommand::Export(args)) => sim::export(args),
        Command::Sim(SimCommand::Touches(args)) => sim::touches(args),
        Command::Secrets(cmd) => secrets::run(cmd),
        Command::Export(cmd) => export::run(cmd),
        Command::Import(cmd) => import::run(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
