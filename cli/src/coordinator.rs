//! `hugs coordinator`: shards a scene catalog into jobs, keeps them in the run's ledger and serves
//! the control plane over Zenoh until stopped.

use std::path::PathBuf;

use clap::Args;
use hugs_coordinator::control::Server;
use hugs_coordinator::setup::prepare;

use crate::args::RunArgs;
use crate::report::report_opened;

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

/// Runs `hugs coordinator` until the process is stopped.
pub fn run(args: CoordinatorArgs) -> anyhow::Result<()> {
    let settings = args.run.settings(&args.scenes, &args.out)?;
    let mut prepared = prepare(&settings)?;
    prepared.ledger.set_max_leases(args.run.max_leases);
    report_opened(&prepared, &settings.run_id, settings.job_size);
    let (_session, server) = Server::listen(&args.listen, prepared, &settings, args.run.lease_s * 1000)?;
    eprintln!("coordinator of run {} listening on {}", settings.run_id, args.listen.join(", "));
    server.join()?;
    Ok(())
}
