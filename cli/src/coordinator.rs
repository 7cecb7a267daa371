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
    /// Zenoh endpoint to listen on, e.g. `tls/0.0.0.0:7447` (repeatable; replaces the endpoints
    /// of the configuration file).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh configuration file, e.g. the `coordinator.json5` of `hugs secrets init` [default: the
    /// file `ZENOH_CONFIG` names, else plain TCP on --listen].
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    #[command(flatten)]
    pub run: RunArgs,
}

/// Runs `hugs coordinator` until the process is stopped.
pub fn run(args: CoordinatorArgs) -> anyhow::Result<()> {
    let config = hugs_control::load_config(args.zenoh_config.as_deref(), &args.listen, &[])?;
    let listen = hugs_control::endpoints(&config, "listen");
    anyhow::ensure!(
        !listen.is_empty(),
        "nothing to listen on: give --listen <endpoint> (e.g. tls/0.0.0.0:7447) or a --zenoh-config that names one"
    );
    let settings = args.run.settings(&args.scenes, &args.out)?;
    let mut prepared = prepare(&settings)?;
    prepared.ledger.set_max_leases(args.run.max_leases);
    report_opened(&prepared, &settings.run_id, settings.job_size);
    let secured = hugs_control::all_tls(&config);
    let (_session, server) = Server::listen(config, prepared, &settings, args.run.lease_s * 1000)?;
    eprintln!("coordinator of run {} listening on {}", settings.run_id, listen.join(", "));
    if !secured {
        eprintln!(
            "warning: the control plane is not all TLS: anyone who reaches {} can claim and commit jobs; `hugs secrets init` writes a configuration with mutual TLS and access control",
            listen.join(", ")
        );
    }
    server.join()?;
    Ok(())
}
