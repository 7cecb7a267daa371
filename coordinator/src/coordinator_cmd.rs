//! `hugs coordinator`: shards a scene catalog into jobs, keeps them in the run's ledger and serves
//! the control plane over Zenoh until stopped.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use hugs_coordinator::control::{Server, ServerConfig, sha256_file, zenoh_config};
use hugs_coordinator::ledger::{Ledger, Opened};
use hugs_schemas::{ContactMode, Job};
use sha2::{Digest, Sha256};
use zenoh::Wait;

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
    /// Run id (the Zenoh keys are `hugs/<run id>/…`).
    #[arg(long, default_value = "hugs")]
    pub run_id: String,
    /// Scenes per job.
    #[arg(long, default_value_t = 8)]
    pub job_size: usize,
    /// At most this many scenes of the catalog (in catalog order).
    #[arg(long)]
    pub max_scenes: Option<usize>,
    /// Hand family.
    #[arg(long, default_value = "shadow")]
    pub hand: String,
    /// Contact modes, comma-separated.
    #[arg(long, default_value = "single-two,single-three,single-full,both-full", value_delimiter = ',')]
    pub modes: Vec<String>,
    /// Attempts per scene.
    #[arg(long, default_value_t = 40)]
    pub budget: u32,
    /// Run seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Lease duration, seconds (heartbeats extend it).
    #[arg(long, default_value_t = 60)]
    pub lease_s: u64,
}

/// Runs `hugs coordinator` until the process is stopped.
pub fn run(args: CoordinatorArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.job_size > 0, "--job-size must be at least 1");
    let modes: Vec<ContactMode> = args
        .modes
        .iter()
        .map(|m| ContactMode::from_name(m).with_context(|| format!("unknown mode `{m}`")))
        .collect::<anyhow::Result<_>>()?;
    let mut scenes = hugs_scene::read_catalog(&args.scenes)
        .with_context(|| format!("reading catalog {}", args.scenes.display()))?;
    if let Some(n) = args.max_scenes {
        scenes.truncate(n);
    }
    if scenes.is_empty() {
        bail!("{} has no scenes", args.scenes.display());
    }
    let jobs: Vec<Job> = scenes
        .chunks(args.job_size)
        .enumerate()
        .map(|(i, chunk)| Job {
            run_id: args.run_id.clone(),
            job_id: format!("job-{i:06}"),
            scene_ids: chunk.iter().map(|s| s.scene_id.clone()).collect(),
            hand: args.hand.clone(),
            modes: modes.clone(),
            budget_per_scene: args.budget,
            run_seed: args.seed,
        })
        .collect();
    let mut h = Sha256::new();
    h.update(serde_json::to_vec(&jobs)?);
    let config_hash: String = h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect();
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let (mut ledger, opened) =
        Ledger::open(&args.out.join("ledger.sqlite"), &args.run_id, &config_hash, &jobs)?;
    match opened {
        Opened::Fresh { jobs } => {
            eprintln!("run {}: {jobs} jobs of up to {} scenes", args.run_id, args.job_size)
        }
        Opened::Resumed { committed, requeued } => {
            eprintln!("run {}: resumed, {committed} jobs committed, {requeued} leases requeued", args.run_id)
        }
    }
    // Committed shards must still be there and unchanged; a job whose shard is not is redone.
    for job in ledger.committed()? {
        let path = args.out.join(&job.record.shard_path);
        let ok = sha256_file(&path).is_ok_and(|sha| sha == job.record.shard_sha256)
            && hugs_optim::inspect_grasps(&path).is_ok_and(|s| s.rows == job.record.rows);
        if !ok {
            eprintln!(
                "job {}: shard {} is missing or changed; the job goes back in the queue",
                job.job_id,
                path.display()
            );
            ledger.reopen(&job.job_id)?;
        }
    }
    let session =
        zenoh::open(zenoh_config(&args.listen, &[])?).wait().map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let server = Server::start(
        &session,
        ledger,
        ServerConfig {
            run_id: args.run_id.clone(),
            out_dir: args.out.clone(),
            lease_ms: args.lease_s * 1000,
        },
    )?;
    eprintln!("coordinator of run {} listening on {}", args.run_id, args.listen.join(", "));
    server.join()?;
    Ok(())
}
