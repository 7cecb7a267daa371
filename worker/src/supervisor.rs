//! The worker supervisor (`hugs-worker --connect …`): joins the run over Zenoh (a liveliness
//! token, claims, heartbeats, commits), starts the stage processes and restarts any that dies,
//! hands jobs to the stages as tickets and commits each shard the sink reports.

use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use hugs_control::{
    ClientError, ControlClient, TlsCheck, check_worker_tls, load_config, now_ms, worker_token,
};
use hugs_dataset::sha256_file;
use hugs_schemas::{
    ClaimReply, CommitReply, CommitRequest, HeartbeatReply, Job, JobDone, JobTicket, LeaseId, ReleaseReply,
    ReleaseRequest, RunInfo, StageReady, TicketKind,
};
use iceoryx2::node::NodeView;
use zenoh::Wait;

use crate::bucket::Cache;
use crate::context::RunContext;
use crate::ipc::{Doorbell, Inbox, Names, Outbox, node};
use crate::stages::StageKind;

/// Settings of one worker.
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    /// Zenoh endpoints of the coordinator (or a router), e.g. `tcp/10.0.0.1:7447`; they replace
    /// those of the configuration file.
    pub connect: Vec<String>,
    /// Zenoh configuration file (None: `ZENOH_CONFIG`, else plain TCP to `connect`).
    pub zenoh_config: Option<PathBuf>,
    /// Run id.
    pub run_id: String,
    /// Worker id (unique among the run's workers; see `hugs_schemas::check_id`).
    pub worker_id: String,
    /// Optimizer stage processes.
    pub optimizers: u32,
    /// The run directory as this host sees it (default: the coordinator's path).
    pub out: Option<PathBuf>,
    /// The run's bucket (`s3://bucket/prefix`), when the worker is told it before it reaches the
    /// coordinator (default: the bucket the coordinator names, for a run in one).
    pub bucket: Option<String>,
    /// The root of the local cache of a bucket run's files [default: `~/.cache/hugs`].
    pub cache: Option<PathBuf>,
    /// Jobs held at once (two keep the stages busy across job boundaries).
    pub max_jobs: usize,
    /// Exit when the process that started this worker exits (local mode).
    pub exit_with_parent: bool,
    /// Give up when the coordinator has not answered for this long (None: never).
    pub give_up_after: Option<Duration>,
}

struct Stage {
    kind: StageKind,
    index: u32,
    child: Child,
    ready: bool,
    restarts: u32,
}

struct Held {
    job: Job,
    lease_id: LeaseId,
    deadline_ms: u64,
    lease_ms: u64,
    ticket: JobTicket,
    /// In the stages now (false: held back until the job in flight is done, after a crash).
    dispatched: bool,
    /// Stage crashes while this job was the only one in the stages.
    solo_crashes: u32,
    /// Whether a stage crashed while this job was in the stages at all.
    suspect: bool,
}

/// The worker's Zenoh session, its liveliness token and its client of the control plane.
struct Link {
    client: ControlClient,
    _token: zenoh::liveliness::LivelinessToken,
    opened: Instant,
}

impl Link {
    fn open(config: &zenoh::Config, cfg: &WorkerConfig) -> anyhow::Result<Link> {
        let session = zenoh::open(config.clone()).wait().map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let token = session
            .liveliness()
            .declare_token(worker_token(&cfg.run_id, &cfg.worker_id))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh liveliness: {e}"))?;
        let client = ControlClient::new(session, &cfg.run_id, Duration::from_secs(10));
        Ok(Link { client, _token: token, opened: Instant::now() })
    }
}

/// Silence from the coordinator after which the worker opens a new Zenoh session: three of its
/// Zenoh leases (`transport/link/tx/lease`, 10 s by default).
fn reopen_after(config: &zenoh::Config) -> Duration {
    let lease_ms = config.get_json("transport/link/tx/lease").ok().and_then(|t| t.parse::<u64>().ok());
    Duration::from_millis(3 * lease_ms.unwrap_or(10_000).max(1000))
}

/// A job in the stages alone while a stage crashed this many times is poison: the worker gives it
/// back to the coordinator (charged to the job's lease limit) and goes on with other jobs.
const MAX_SOLO_CRASHES: u32 = 3;

/// Gives the lease `lease_id` of `job_id` back to the coordinator (best effort: if the release is
/// lost the lease runs out).
fn release(
    client: &ControlClient,
    cfg: &WorkerConfig,
    job_id: &str,
    lease_id: LeaseId,
    charged: bool,
    reason: &str,
) {
    let req = ReleaseRequest {
        worker_id: cfg.worker_id.clone(),
        job_id: job_id.to_string(),
        lease_id,
        charged,
        reason: reason.to_string(),
    };
    match client.release(req) {
        Ok(ReleaseReply::Released) => tracing::warn!(job = job_id, charged, "job given back: {reason}"),
        Ok(other) => tracing::warn!(job = job_id, "release not taken: {other:?}"),
        Err(e) => tracing::warn!(job = job_id, "release failed ({e}); the lease will run out"),
    }
}

fn spawn_stage(cfg: &WorkerConfig, info_json: &str, kind: StageKind, index: u32) -> anyhow::Result<Child> {
    let exe = std::env::current_exe().context("locating the hugs-worker executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg("stage")
        .arg(kind.name())
        .arg("--index")
        .arg(index.to_string())
        .arg("--optimizers")
        .arg(cfg.optimizers.to_string())
        .arg("--worker-id")
        .arg(&cfg.worker_id)
        .arg("--run-info")
        .arg(info_json);
    if let Some(o) = &cfg.out {
        cmd.arg("--out").arg(o);
    }
    if kind == StageKind::Prior {
        // The learned prior's networks run on one thread: the optimizers have the cores, and a
        // fixed thread count keeps the matrix products, so the planned wrists, reproducible.
        cmd.env("RAYON_NUM_THREADS", "1");
    }
    cmd.spawn().with_context(|| format!("starting the {} stage", kind.name()))
}

/// Whether the run directory or bucket this worker was given (`--out`) says the run is finished.
fn finished_here(cfg: &WorkerConfig) -> bool {
    if let Some(url) = &cfg.bucket {
        return hugs_dataset::Store::open(url).is_ok_and(|s| crate::bucket::finished_in(&s));
    }
    cfg.out.as_ref().is_some_and(|o| hugs_dataset::RunDir::new(o).finished_marker().exists())
}

/// Waits for the run's description from the coordinator; None when, meanwhile, the run directory
/// says the run is finished (a worker started after its coordinator left).
fn fetch_info(client: &ControlClient, cfg: &WorkerConfig) -> anyhow::Result<Option<RunInfo>> {
    let start = Instant::now();
    loop {
        match client.info() {
            Ok(info) => return Ok(Some(info)),
            Err(ClientError::Reply { source: e, .. }) => {
                bail!("the coordinator's run description is unreadable: {e}")
            }
            Err(e @ ClientError::Refused { .. }) => bail!("{e}"),
            Err(e) => {
                if finished_here(cfg) {
                    return Ok(None);
                }
                if cfg.give_up_after.is_some_and(|g| start.elapsed() > g) {
                    bail!("no coordinator of run {} answered: {e}", cfg.run_id);
                }
                tracing::info!("waiting for the coordinator of run {}: {e}", cfg.run_id);
                std::thread::sleep(Duration::from_millis(500));
            }
        }
    }
}

/// On TLS, checks the worker's credentials against the coordinator before joining (waiting, as
/// [`fetch_info`] does, for a coordinator to listen): wrong ones fail here, saying which.
fn wait_for_tls(config: &zenoh::Config, cfg: &WorkerConfig) -> anyhow::Result<()> {
    let start = Instant::now();
    loop {
        match check_worker_tls(config)? {
            TlsCheck::NotTls => return Ok(()),
            TlsCheck::Accepted => {
                tracing::info!("the coordinator accepted this worker's TLS certificate");
                return Ok(());
            }
            TlsCheck::Unreachable(_) if finished_here(cfg) => return Ok(()),
            TlsCheck::Unreachable(why) => {
                if cfg.give_up_after.is_some_and(|g| start.elapsed() > g) {
                    bail!("no coordinator of run {} listens: {why}", cfg.run_id);
                }
                tracing::info!("waiting for the coordinator of run {}: {why}", cfg.run_id);
                std::thread::sleep(Duration::from_millis(500));
            }
        }
    }
}

/// Runs a worker until the run is finished (or, in local mode, its parent is gone).
pub fn run_worker(cfg: WorkerConfig) -> anyhow::Result<()> {
    anyhow::ensure!(cfg.optimizers >= 1, "--optimizers must be at least 1");
    hugs_schemas::check_id("worker id", &cfg.worker_id).context("--worker-id")?;
    hugs_control::check_run_id(&cfg.run_id).map_err(anyhow::Error::msg)?;
    let parent = std::os::unix::process::parent_id();
    let config = load_config(cfg.zenoh_config.as_deref(), &[], &cfg.connect)?;
    anyhow::ensure!(
        !hugs_control::endpoints(&config, "connect").is_empty(),
        "no coordinator to connect to: give --connect <endpoint> (e.g. tcp/10.0.0.1:7447) or a --zenoh-config that names one"
    );
    wait_for_tls(&config, &cfg)?;
    let mut link = Link::open(&config, &cfg)?;
    let reopen_after = reopen_after(&config);
    let Some(info) = fetch_info(&link.client, &cfg)? else {
        tracing::info!(worker = cfg.worker_id, "the run is finished (its run directory says so)");
        return Ok(());
    };
    // A run in a bucket: its files are fetched into a local cache, which the stages read as
    // the run directory.
    let url = cfg
        .bucket
        .clone()
        .or_else(|| hugs_dataset::store::is_bucket(&info.out_dir).then(|| info.out_dir.clone()));
    let cache = match url {
        Some(url) => Some(Cache::open(&url, &info, cfg.cache.as_deref())?),
        None => None,
    };
    let cfg = WorkerConfig { out: cache.as_ref().map(|c| c.dir.clone()).or(cfg.out), ..cfg };
    // Check here what every stage will load, so that a bad setting fails once, with its reason.
    let ctx = RunContext::load(info.clone(), &cfg.worker_id, cfg.out.as_deref())?;
    let info_json = serde_json::to_string(&info)?;
    tracing::info!(worker = cfg.worker_id, run = info.run_id, scenes = ctx.scenes.len(), "joined the run");

    let names = Names::new(&cfg.worker_id);
    let node_name = format!("{}-supervisor", cfg.worker_id);
    let mut twin = false;
    iceoryx2::prelude::Node::<crate::ipc::Svc>::list(iceoryx2::prelude::Config::global_config(), |state| {
        if let iceoryx2::prelude::NodeState::Alive(view) = &state
            && view.details().as_ref().is_some_and(|d| d.name().as_str() == node_name)
        {
            twin = true;
        }
        iceoryx2::prelude::CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("iceoryx2: listing nodes: {e:?}"))?;
    if twin {
        bail!(
            "another worker with id `{}` runs on this host; give each worker its own --worker-id",
            cfg.worker_id
        );
    }
    let node = node(&node_name)?;
    let cleaned = node.try_cleanup_dead_nodes();
    if cleaned.cleanups > 0 {
        tracing::info!(nodes = cleaned.cleanups, "removed shared memory of dead processes");
    }
    let bell = Doorbell::open(&node, &names.bell("supervisor"))?;
    let ready: Inbox<StageReady> = Inbox::open(&node, &names.ready())?;
    let done: Inbox<JobDone> = Inbox::open(&node, &names.done())?;
    let tickets: Outbox<JobTicket> =
        Outbox::open(&node, &names.tickets(), &[names.bell("prior"), names.bell("sink")])?;

    let mut kinds = vec![(StageKind::Sink, 0), (StageKind::Filter, 0)];
    kinds.extend((0..cfg.optimizers).map(|k| (StageKind::Optimize, k)));
    kinds.push((StageKind::Prior, 0));
    let mut stages: Vec<Stage> = kinds
        .into_iter()
        .map(|(kind, index)| {
            Ok(Stage {
                kind,
                index,
                child: spawn_stage(&cfg, &info_json, kind, index)?,
                ready: false,
                restarts: 0,
            })
        })
        .collect::<anyhow::Result<_>>()?;

    let mut held: BTreeMap<u64, Held> = BTreeMap::new();
    let mut next_seq: u64 = 1;
    let mut finished = false;
    let mut next_claim = Instant::now();
    let mut last_contact = Instant::now();
    let mut redispatch = false;
    // Jobs whose stages crashed here MAX_SOLO_CRASHES times: given back at once if offered again.
    let mut poisoned: HashSet<String> = HashSet::new();
    let result = loop {
        if cfg.exit_with_parent && std::os::unix::process::parent_id() != parent {
            break Err(anyhow::anyhow!("the process that started this worker is gone"));
        }
        // Stages that died are restarted; their unfinished work is redone. More than 20 restarts
        // without a commit in between end the worker. Each crash is held against the jobs in the
        // stages; with several there, only the oldest goes on and the others wait (below), so a
        // job that crashes its stage every time is found alone and given back.
        let mut crashed = false;
        for s in stages.iter_mut() {
            if let Some(status) = s.child.try_wait()? {
                s.restarts += 1;
                tracing::warn!(stage = s.kind.name(), index = s.index, %status, restarts = s.restarts, "stage exited; restarting it");
                if s.restarts > 20 {
                    break;
                }
                node.try_cleanup_dead_nodes();
                s.child = spawn_stage(&cfg, &info_json, s.kind, s.index)?;
                s.ready = false;
                redispatch = true;
                crashed = true;
            }
        }
        if crashed {
            let in_flight = held.values().filter(|h| h.dispatched).count();
            for h in held.values_mut().filter(|h| h.dispatched) {
                h.suspect = true;
                if in_flight == 1 {
                    h.solo_crashes += 1;
                }
            }
        }
        if let Some(s) = stages.iter().find(|s| s.restarts > 20) {
            // Not the jobs' fault as far as this worker can tell: give them back uncharged.
            for h in held.values() {
                release(
                    &link.client,
                    &cfg,
                    &h.job.job_id,
                    h.lease_id,
                    false,
                    "the worker's stages keep dying; it gives up",
                );
            }
            break Err(anyhow::anyhow!(
                "stage {} {} keeps dying; the worker gives up",
                s.kind.name(),
                s.index
            ));
        }
        ready.drain(|r| {
            if let Some(s) = stages.iter_mut().find(|s| s.kind.code() == r.kind && s.index == r.index) {
                s.ready = true;
            }
        })?;
        let all_ready = stages.iter().all(|s| s.ready);
        if all_ready && redispatch {
            redispatch = false;
            let in_flight: Vec<u64> = held.iter().filter(|(_, h)| h.dispatched).map(|(s, _)| *s).collect();
            // The oldest goes on alone; the others are cancelled and wait for it.
            for seq in in_flight.iter().skip(1) {
                tickets.send(JobTicket::new(TicketKind::Cancel, *seq))?;
                if let Some(h) = held.get_mut(seq) {
                    h.dispatched = false;
                    tracing::info!(job = h.job.job_id, "job held back until the one before it is done");
                }
            }
            if let Some(&seq) = in_flight.first() {
                let poison = held.get(&seq).is_some_and(|h| h.solo_crashes >= MAX_SOLO_CRASHES);
                if poison {
                    tickets.send(JobTicket::new(TicketKind::Cancel, seq))?;
                    if let Some(h) = held.remove(&seq) {
                        let reason = format!(
                            "a stage crashed {} times while this job was the only one in the stages",
                            h.solo_crashes
                        );
                        tracing::error!(job = h.job.job_id, "poison job: {reason}; giving it back");
                        release(&link.client, &cfg, &h.job.job_id, h.lease_id, true, &reason);
                        poisoned.insert(h.job.job_id.clone());
                    }
                } else if let Some(h) = held.get_mut(&seq) {
                    h.ticket.generation += 1;
                    tickets.send(h.ticket)?;
                    tracing::info!(
                        job = h.job.job_id,
                        generation = h.ticket.generation,
                        "job dispatched again after a stage restart"
                    );
                }
            }
        }
        // Held-back jobs go in one at a time once nothing else is in the stages, under a new
        // number (the stages have closed the old one).
        if all_ready
            && !redispatch
            && !held.values().any(|h| h.dispatched)
            && let Some(seq) = held.keys().next().copied()
            && let Some(mut h) = held.remove(&seq)
        {
            let fresh = next_seq;
            next_seq += 1;
            h.ticket = ticket_for(&ctx, &h.job, h.lease_id, fresh)?;
            h.dispatched = true;
            tickets.send(h.ticket)?;
            tracing::info!(job = h.job.job_id, "held-back job dispatched");
            held.insert(fresh, h);
        }
        // Shards the sink wrote: commit them.
        let mut reports = Vec::new();
        done.drain(|d| reports.push(*d))?;
        for d in reports {
            let Some(h) = held.remove(&d.job_seq) else { continue };
            if let Some(e) = d.error() {
                tracing::error!(
                    job = h.job.job_id,
                    "the sink could not write the shard: {e}; the job goes back to the coordinator when its lease ends"
                );
                continue;
            }
            match commit(&link.client, &ctx, cache.as_ref(), &h, d.rows) {
                Ok(()) => {
                    last_contact = Instant::now();
                    // Progress: only stages that keep dying without any give up the worker.
                    stages.iter_mut().for_each(|s| s.restarts = 0);
                }
                Err(e) => tracing::warn!(job = h.job.job_id, "commit failed: {e:#}; the job will be redone"),
            }
        }
        // Heartbeats: renew each lease once a third of it has passed.
        let now = now_ms();
        let mut lost = Vec::new();
        for (seq, h) in held.iter_mut() {
            if h.deadline_ms.saturating_sub(now) < h.lease_ms / 3 * 2 {
                match link.client.heartbeat(&cfg.worker_id, h.lease_id) {
                    Ok(HeartbeatReply::Held { deadline_unix_ms }) => {
                        h.deadline_ms = deadline_unix_ms;
                        last_contact = Instant::now();
                    }
                    Ok(HeartbeatReply::Lost) => lost.push(*seq),
                    Ok(HeartbeatReply::Refused { reason }) => tracing::warn!("heartbeat refused: {reason}"),
                    Err(e) => tracing::warn!("heartbeat failed: {e}"),
                }
            }
        }
        for seq in lost {
            if let Some(h) = held.remove(&seq) {
                tracing::warn!(job = h.job.job_id, "lease lost; dropping the job");
                tickets.send(JobTicket::new(TicketKind::Cancel, seq))?;
            }
        }
        // Claim while there is room and no crash is being traced to its job.
        if all_ready
            && !finished
            && held.len() < cfg.max_jobs
            && !held.values().any(|h| h.suspect)
            && Instant::now() >= next_claim
        {
            match link.client.claim(&cfg.worker_id) {
                Ok(ClaimReply::Job { job, lease_id, .. }) if poisoned.contains(&job.job_id) => {
                    last_contact = Instant::now();
                    let reason = "its stages crashed on this job on this worker before";
                    release(&link.client, &cfg, &job.job_id, lease_id, true, reason);
                    // Let another worker take it first.
                    next_claim = Instant::now() + Duration::from_secs(2);
                }
                Ok(ClaimReply::Job { job, lease_id, deadline_unix_ms }) => {
                    last_contact = Instant::now();
                    let seq = next_seq;
                    next_seq += 1;
                    let ticket = ticket_for(&ctx, &job, lease_id, seq).and_then(|t| {
                        if let Some(c) = &cache {
                            c.fetch_for(&ctx, &job)?;
                        }
                        Ok(t)
                    });
                    match ticket {
                        Ok(ticket) => {
                            tickets.send(ticket)?;
                            tracing::info!(job = job.job_id, scenes = job.scene_ids.len(), "claimed");
                            let lease_ms = deadline_unix_ms.saturating_sub(now_ms()).max(1000);
                            held.insert(
                                seq,
                                Held {
                                    job,
                                    lease_id,
                                    deadline_ms: deadline_unix_ms,
                                    lease_ms,
                                    ticket,
                                    dispatched: true,
                                    solo_crashes: 0,
                                    suspect: false,
                                },
                            );
                        }
                        Err(e) => {
                            // The job cannot run here; its lease runs out and another worker (or
                            // an operator who fixes the catalog) takes it.
                            tracing::error!(job = job.job_id, "cannot run the job: {e:#}");
                            next_claim = Instant::now() + Duration::from_secs(5);
                        }
                    }
                }
                Ok(ClaimReply::NoneYet) => {
                    last_contact = Instant::now();
                    next_claim = Instant::now() + Duration::from_millis(500);
                }
                Ok(ClaimReply::Finished) => {
                    last_contact = Instant::now();
                    finished = true;
                }
                Ok(ClaimReply::Refused { reason }) => {
                    break Err(anyhow::anyhow!("the coordinator refused this worker: {reason}"));
                }
                Err(e) => {
                    tracing::warn!("claim failed: {e}");
                    next_claim = Instant::now() + Duration::from_secs(1);
                }
            }
        }
        if finished && held.is_empty() {
            tracing::info!(worker = cfg.worker_id, "the run is finished");
            break Ok(());
        }
        if let Some(g) = cfg.give_up_after
            && last_contact.elapsed() > g
        {
            break Err(anyhow::anyhow!("the coordinator has not answered for {:?}", g));
        }
        let finished_there = || match &cache {
            Some(c) => c.finished(),
            None => ctx.run_dir().finished_marker().exists(),
        };
        if last_contact.elapsed() > reopen_after && finished_there() {
            // The coordinator finished the run and left while this worker could not reach it.
            tracing::info!(worker = cfg.worker_id, "the run is finished (its run directory says so)");
            break Ok(());
        }
        // A Zenoh session can stay split from the coordinator after a network fault (one side's
        // lease expired, the other's not, and the reconnection merged into the stale transport):
        // after long silence a fresh session (a new transport) is opened.
        if last_contact.elapsed() > reopen_after && link.opened.elapsed() > reopen_after {
            tracing::warn!(
                "no answer from the coordinator for {} s: opening a new Zenoh session",
                last_contact.elapsed().as_secs()
            );
            match Link::open(&config, &cfg) {
                Ok(fresh) => link = fresh,
                Err(e) => tracing::warn!("cannot open a new Zenoh session: {e:#}"),
            }
        }
        bell.wait(Duration::from_millis(100))?;
    };
    // Stop the stages: the prior and the sink read a shutdown ticket; the optimizers and the
    // filter hold nothing that outlives a job and are stopped at once; a kill for any that lingers.
    let _ = tickets.send(JobTicket::new(TicketKind::Shutdown, 0));
    let deadline = Instant::now() + Duration::from_secs(3);
    for s in stages.iter_mut() {
        let reads_tickets = matches!(s.kind, StageKind::Prior | StageKind::Sink);
        while reads_tickets && Instant::now() < deadline && matches!(s.child.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(20));
        }
        if matches!(s.child.try_wait(), Ok(None)) {
            let _ = s.child.kill();
            let _ = s.child.wait();
        }
    }
    result
}

fn ticket_for(ctx: &RunContext, job: &Job, lease: LeaseId, seq: u64) -> anyhow::Result<JobTicket> {
    anyhow::ensure!(
        job.run_id == ctx.info.run_id,
        "job of run {} offered to run {}",
        job.run_id,
        ctx.info.run_id
    );
    let mut t = JobTicket::new(TicketKind::Start, seq);
    t.set_job_id(&job.job_id)?;
    t.lease = lease.0;
    let idx: Vec<u32> = job
        .scene_ids
        .iter()
        .map(|id| {
            ctx.index.get(id).copied().with_context(|| format!("scene {id} is not in the run's catalog"))
        })
        .collect::<anyhow::Result<_>>()?;
    t.set_scenes(&idx)?;
    t.set_modes(&job.modes);
    t.budget_per_scene = job.budget_per_scene;
    t.prior_id = u32::from(ctx.info.prior.id());
    Ok(t)
}

/// Commits the shard the sink wrote under the job's lease (the coordinator reads it, checks it
/// against the job, computes its statistics and, once the ledger recorded it, puts it in place).
/// For a run in a bucket the shard is put there first.
fn commit(
    client: &ControlClient,
    ctx: &RunContext,
    cache: Option<&Cache>,
    h: &Held,
    rows: u64,
) -> anyhow::Result<()> {
    let rel = hugs_dataset::RunDir::staging_rel(&h.job.job_id, &h.lease_id);
    let path = ctx.out_dir.join(&rel);
    let shard_sha256 = match cache {
        Some(c) => c.put_shard(&rel)?,
        None => sha256_file(&path).with_context(|| format!("reading back {}", path.display()))?,
    };
    let req = CommitRequest {
        worker_id: ctx.worker_id.clone(),
        job_id: h.job.job_id.clone(),
        lease_id: h.lease_id,
        shard_path: rel,
        shard_sha256,
        rows,
    };
    for attempt in 0..3 {
        match client.commit(req.clone()) {
            Ok(CommitReply::Committed) => {
                tracing::info!(job = h.job.job_id, rows, "committed");
                return Ok(());
            }
            Ok(CommitReply::Refused { reason }) => bail!("refused: {reason}"),
            Err(e) if attempt < 2 => tracing::warn!("commit of {} failed ({e}); retrying", h.job.job_id),
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}
