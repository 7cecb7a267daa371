//! `hugs secrets init`: a run's private CA, the coordinator's and the workers' certificates, and
//! the Zenoh configuration files (`coordinator.json5`, `worker.json5`) that use them.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use hugs_control::secrets::{SecretsSpec, init};

/// `hugs secrets …`.
#[derive(Subcommand, Debug)]
pub enum SecretsCommand {
    /// Write a new CA, certificates and Zenoh configurations for one run into a folder.
    Init(InitArgs),
}

/// Arguments of `hugs secrets init`.
#[derive(Args, Debug)]
pub struct InitArgs {
    /// Folder to write into (created; keep it where every host reads it, as the run directory).
    #[arg(long)]
    pub out: PathBuf,
    /// Run id the access-control rules allow (the coordinator's and the workers' --run-id).
    #[arg(long, default_value = "hugs")]
    pub run_id: String,
    /// Host name or address the workers reach the coordinator by (repeatable): the coordinator's
    /// certificate names them, and the first is the endpoint in worker.json5.
    #[arg(long = "host", required = true)]
    pub hosts: Vec<String>,
    /// Port the coordinator listens on.
    #[arg(long, default_value_t = 7447)]
    pub port: u16,
}

/// Runs `hugs secrets …`.
pub fn run(cmd: SecretsCommand) -> anyhow::Result<()> {
    match cmd {
        SecretsCommand::Init(a) => {
            let spec = SecretsSpec { run_id: a.run_id, hosts: a.hosts, port: a.port };
            let written = init(&a.out, &spec)?;
            for f in &written.files {
                println!("{}", f.display());
            }
            eprintln!(
                "credentials of run {} written; start the coordinator with `hugs coordinator --zenoh-config {}` and each worker with `hugs-worker --run-id {} --zenoh-config {}`",
                spec.run_id,
                written.coordinator.display(),
                spec.run_id,
                written.worker.display()
            );
            Ok(())
        }
    }
}
