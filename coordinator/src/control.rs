//! The control plane over Zenoh: the coordinator answers queries on `hugs/<run>/claim`,
//! `hugs/<run>/commit`, `hugs/<run>/heartbeat`, `hugs/<run>/release` and `hugs/<run>/status` from
//! its [`Ledger`], and
//! watches the workers' liveliness tokens `hugs/<run>/workers/<worker id>`; the workers' side is
//! `hugs_control::ControlClient`.
//!
//! Every message is a JSON [`Envelope`] with the schema version, at most
//! [`hugs_schemas::MAX_MESSAGE_BYTES`] long, whose fields are checked against their bounds. A
//! malformed message gets a `refused` reply (or, for `status` and `info`, an error reply) with
//! the reason; a query on a wildcard key gets none; nothing a peer sends stops the server.
//! Every request about a job must quote the lease and the worker that holds it, as the ledger
//! records them. A commit is answered only after the ledger recorded it, and only for a shard
//! that [`ShardCheck::verify`] accepted; the statistics recorded are computed from it.
//!
//! Who may reach these keys at all is Zenoh's business: with the configuration
//! `hugs secrets init` writes, only peers with a certificate of the run's CA connect, and its
//! access-control rules let the worker certificate only query these keys and hold a token.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use hugs_control::{ZenohError, encode, key, now_ms, workers_prefix};
use hugs_schemas::{
    ClaimReply, ClaimRequest, CommitReply, CommitRequest, HeartbeatReply, HeartbeatRequest, LeaseId,
    ReleaseReply, ReleaseRequest, RunInfo, StatusReply, WorkerStatus, check_id, decode_request,
};
use zenoh::Wait;
use zenoh::query::Query;
use zenoh::sample::SampleKind;

use crate::ledger::{Claim, CommitRecord, CommitRefused, Committed, Ledger, LedgerError};
pub use crate::verify::{ShardCheck, ShardRefusal};

/// What stops the coordinator's server.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// Zenoh failed (a declaration, the server thread).
    #[error(transparent)]
    Zenoh(#[from] ZenohError),
    /// The ledger failed.
    #[error(transparent)]
    Ledger(#[from] LedgerError),
}

fn zerr(e: impl std::fmt::Display) -> ServerError {
    ServerError::Zenoh(ZenohError::of(e))
}

/// The leases this server gave out, each with the worker it gave it to. A commit that quotes a
/// lease it never gave that worker is refused before its shard is read (whether the lease is still
/// held is the ledger's to say).
type Issued = Arc<Mutex<HashMap<LeaseId, String>>>;

/// Settings of the coordinator's server.
#[derive(Clone, Debug)]
pub struct ServerConfig {
    /// Run id.
    pub run_id: String,
    /// What commits are checked against: the run directory and the run's jobs.
    pub check: Arc<ShardCheck>,
    /// Lease duration, ms (heartbeats extend it).
    pub lease_ms: u64,
    /// What the `info` key answers: the run's settings and paths.
    pub info: RunInfo,
}

enum Event {
    Claim(Query),
    /// A commit whose message decoded and whose shard checked out (see `Server::start`), with
    /// what the ledger is to record.
    Commit(Query, CommitRequest, CommitRecord),
    Heartbeat(Query),
    Release(Query),
    Status(Query),
    /// The status reply, for this process (`Server::status`).
    Snapshot(mpsc::Sender<StatusReply>),
    WorkerJoined(String),
    WorkerGone(String),
    Stop,
}

/// A running coordinator: its queryables and liveliness subscriber feed one thread that owns the
/// ledger. Dropping it (or [`Server::stop`]) ends the thread.
pub struct Server {
    tx: mpsc::Sender<Event>,
    thread: Option<std::thread::JoinHandle<Result<Ledger, ServerError>>>,
    _queryables: Vec<zenoh::query::Queryable<()>>,
    _liveliness: zenoh::pubsub::Subscriber<()>,
}

impl Server {
    /// Opens a Zenoh session with `config` and serves the prepared run on it, leases lasting
    /// `lease_ms`.
    pub fn listen(
        config: zenoh::Config,
        prepared: crate::setup::PreparedRun,
        settings: &crate::setup::RunSettings,
        lease_ms: u64,
    ) -> Result<(zenoh::Session, Server), ServerError> {
        let session = zenoh::open(config).wait().map_err(zerr)?;
        let server = Server::start(
            &session,
            prepared.ledger,
            ServerConfig {
                run_id: settings.run_id.clone(),
                check: prepared.check,
                lease_ms,
                info: prepared.info,
            },
        )?;
        Ok((session, server))
    }

    /// Serves `ledger` on `session` until stopped.
    pub fn start(
        session: &zenoh::Session,
        ledger: Ledger,
        config: ServerConfig,
    ) -> Result<Server, ServerError> {
        let (tx, rx) = mpsc::channel::<Event>();
        let mut queryables = Vec::new();
        // Commits are decoded and their shards checked (sha256, every row, the statistics) in
        // Zenoh's callback threads, in parallel; only checked commits reach the ledger thread.
        let tx_commit = tx.clone();
        let check = config.check.clone();
        let issued: Issued = Arc::default();
        let issued_here = issued.clone();
        let commit_key = key(&config.run_id, "commit");
        queryables.push(
            session
                .declare_queryable(commit_key.clone())
                .callback(move |query| {
                    if !addressed(&query, &commit_key) {
                        return;
                    }
                    let given = |req: &CommitRequest| {
                        let given =
                            issued_here.lock().is_ok_and(|m| m.get(&req.lease_id) == Some(&req.worker_id));
                        if given {
                            Ok(())
                        } else {
                            Err(CommitRefused::NotHeld {
                                job: req.job_id.clone(),
                                worker: req.worker_id.clone(),
                                lease: req.lease_id,
                            }
                            .to_string())
                        }
                    };
                    let checked = decode_request::<CommitRequest>(&payload(&query), "commit")
                        .map_err(|e| e.to_string())
                        .and_then(|req| given(&req).map(|()| req))
                        .and_then(|req| check.verify(&req).map(|rec| (req, rec)).map_err(|e| e.to_string()));
                    match checked {
                        Ok((req, record)) => {
                            let _ = tx_commit.send(Event::Commit(query, req, record));
                        }
                        Err(reason) => reply(&query, encode(CommitReply::Refused { reason })),
                    }
                })
                .wait()
                .map_err(zerr)?,
        );
        let info = encode(config.info.clone());
        let info_key = key(&config.run_id, "info");
        queryables.push(
            session
                .declare_queryable(info_key.clone())
                .callback(move |query| {
                    if addressed(&query, &info_key) {
                        match decode_request::<()>(&payload(&query), "info") {
                            Ok(()) => reply(&query, info.clone()),
                            Err(e) => reply_err(&query, &e.to_string()),
                        }
                    }
                })
                .wait()
                .map_err(zerr)?,
        );
        for (kind, make) in [
            ("claim", Event::Claim as fn(Query) -> Event),
            ("heartbeat", Event::Heartbeat as fn(Query) -> Event),
            ("release", Event::Release as fn(Query) -> Event),
            ("status", Event::Status as fn(Query) -> Event),
        ] {
            let tx = tx.clone();
            let own = key(&config.run_id, kind);
            let q = session
                .declare_queryable(own.clone())
                .callback(move |query| {
                    if addressed(&query, &own) {
                        let _ = tx.send(make(query));
                    }
                })
                .wait()
                .map_err(zerr)?;
            queryables.push(q);
        }
        let tx_live = tx.clone();
        let prefix = workers_prefix(&config.run_id);
        let liveliness = session
            .liveliness()
            .declare_subscriber(format!("{prefix}*"))
            .history(true)
            .callback(move |sample| {
                let worker = sample.key_expr().as_str().trim_start_matches(&prefix);
                if check_id("worker_id", worker).is_ok() {
                    let event = match sample.kind() {
                        SampleKind::Delete => Event::WorkerGone(worker.to_string()),
                        SampleKind::Put => Event::WorkerJoined(worker.to_string()),
                    };
                    let _ = tx_live.send(event);
                }
            })
            .wait()
            .map_err(zerr)?;
        let thread = std::thread::Builder::new()
            .name("hugs-coordinator".into())
            .spawn(move || serve(ledger, &config, &rx, &issued))
            .map_err(|e| zerr(format!("cannot start the server thread: {e}")))?;
        Ok(Server { tx, thread: Some(thread), _queryables: queryables, _liveliness: liveliness })
    }

    /// Waits until the server thread ends (it ends on its own only on a ledger error) and returns
    /// what ended it.
    pub fn join(mut self) -> Result<(), ServerError> {
        self.wait().map(|_| ())
    }

    /// The run's progress, as the `status` key answers it.
    pub fn status(&self) -> Result<StatusReply, ServerError> {
        let (tx, rx) = mpsc::channel();
        self.tx.send(Event::Snapshot(tx)).map_err(|_| zerr("the server thread has ended"))?;
        rx.recv_timeout(Duration::from_secs(30)).map_err(|_| zerr("the server thread did not answer"))
    }

    /// Whether the server thread still runs (it ends on its own only on a ledger error; then
    /// [`Server::join`] says what ended it).
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the server and hands the ledger back (with every commit recorded so far).
    pub fn stop(mut self) -> Result<Ledger, ServerError> {
        let _ = self.tx.send(Event::Stop);
        self.wait()
    }

    fn wait(&mut self) -> Result<Ledger, ServerError> {
        match self.thread.take().map(std::thread::JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(zerr("the server thread panicked")),
            None => Err(zerr("the server was already stopped")),
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.tx.send(Event::Stop);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn reply(query: &Query, bytes: Vec<u8>) {
    if let Err(e) = query.reply(query.key_expr().clone(), bytes).wait() {
        tracing::warn!(key = %query.key_expr(), "reply failed: {e}");
    }
}

fn reply_err(query: &Query, reason: &str) {
    if let Err(e) = query.reply_err(reason.to_string()).wait() {
        tracing::warn!(key = %query.key_expr(), "error reply failed: {e}");
    }
}

/// Whether a query names `key` itself: one on a wildcard (`hugs/*/info`) is not answered.
fn addressed(query: &Query, key: &str) -> bool {
    query.key_expr().as_str() == key
}

fn payload(query: &Query) -> Vec<u8> {
    query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default()
}

/// The committed jobs' statistics merged per (hand, mode, scale bin), kept up to date in memory
/// so that a status query costs neither a ledger scan nor a pass over every job.
struct Progress {
    run_id: String,
    merged: Vec<hugs_schemas::StatsRow>,
}

impl Progress {
    fn add(&mut self, job: &[hugs_schemas::StatsRow]) {
        self.merged = hugs_dataset::aggregate(&self.run_id, self.merged.iter().chain(job));
    }
}

impl Progress {
    fn attempts(&self) -> u64 {
        self.merged.iter().map(|s| s.attempts).sum()
    }
}

/// The window over which the status reply's rate of attempts is measured.
const RATE_WINDOW_MS: u64 = 5 * 60 * 1000;

/// Workers remembered for the status reply; one gone, holding nothing and silent for this long
/// is forgotten.
const FORGET_WORKER_MS: u64 = 10 * 60 * 1000;

/// At most this many workers are remembered (the oldest silent ones are forgotten first).
const MAX_WORKERS_SEEN: usize = 4096;

/// What the status reply tells beyond the ledger's counts: the workers this coordinator sees and
/// when it last heard from each, and the recent rate of committed attempts.
struct Watch {
    since_ms: u64,
    budgeted: u64,
    workers: HashMap<String, Seen>,
    /// (time, attempts committed by then): the first at or before the window's start.
    samples: std::collections::VecDeque<(u64, u64)>,
}

#[derive(Default)]
struct Seen {
    alive: bool,
    last_ms: u64,
}

impl Watch {
    fn new(budgeted: u64, attempts: u64) -> Self {
        let now = now_ms();
        Watch { since_ms: now, budgeted, workers: HashMap::new(), samples: [(now, attempts)].into() }
    }

    fn worker(&mut self, id: &str) -> &mut Seen {
        if !self.workers.contains_key(id) && self.workers.len() >= MAX_WORKERS_SEEN {
            let oldest = self.workers.iter().filter(|(_, w)| !w.alive).min_by_key(|(_, w)| w.last_ms);
            if let Some(k) = oldest.map(|(k, _)| k.clone()) {
                self.workers.remove(&k);
            }
        }
        self.workers.entry(id.to_string()).or_default()
    }

    fn heard(&mut self, id: &str) {
        self.worker(id).last_ms = now_ms();
    }

    fn committed(&mut self, attempts: u64) {
        let now = now_ms();
        self.samples.push_back((now, attempts));
        while self.samples.len() > 2 && self.samples[1].0 <= now.saturating_sub(RATE_WINDOW_MS) {
            self.samples.pop_front();
        }
    }

    /// Attempts per second since the oldest sample, and that window in seconds.
    fn rate(&self, attempts: u64) -> (f64, f64) {
        let now = now_ms();
        let (t0, a0) = self.samples.front().copied().unwrap_or((now, attempts));
        let window = now.saturating_sub(t0.max(now.saturating_sub(RATE_WINDOW_MS))) as f64 / 1000.0;
        if window < 1.0 { (0.0, window) } else { (attempts.saturating_sub(a0) as f64 / window, window) }
    }

    fn workers(&mut self, holders: Vec<(String, u64)>) -> Vec<WorkerStatus> {
        let now = now_ms();
        let held: HashMap<String, u64> = holders.into_iter().collect();
        for id in held.keys() {
            self.worker(id);
        }
        self.workers.retain(|id, w| {
            w.alive || held.contains_key(id) || now.saturating_sub(w.last_ms) < FORGET_WORKER_MS
        });
        let mut out: Vec<WorkerStatus> = self
            .workers
            .iter()
            .map(|(id, w)| WorkerStatus {
                worker_id: id.clone(),
                alive: w.alive,
                jobs_held: held.get(id).copied().unwrap_or(0),
                last_seen_unix_ms: w.last_ms,
            })
            .collect();
        out.sort_by(|a, b| a.worker_id.cmp(&b.worker_id));
        out
    }
}

fn serve(
    mut ledger: Ledger,
    config: &ServerConfig,
    rx: &mpsc::Receiver<Event>,
    issued: &Issued,
) -> Result<Ledger, ServerError> {
    let jobs = ledger.committed()?;
    let merged = hugs_dataset::aggregate(&config.run_id, jobs.iter().flat_map(|j| &j.record.stats));
    let mut progress = Progress { run_id: config.run_id.clone(), merged };
    let mut watch = Watch::new(config.check.attempts_budgeted(), progress.attempts());
    let mut last_expiry = std::time::Instant::now();
    loop {
        // Expired leases go back at least every 250 ms, busy or not.
        if last_expiry.elapsed() >= Duration::from_millis(250) {
            last_expiry = std::time::Instant::now();
            let n = ledger.expire(now_ms())?;
            if n > 0 {
                tracing::info!(expired = n, "leases expired; jobs back in the queue");
            }
        }
        let first = match rx.recv_timeout(Duration::from_millis(250)) {
            Ok(e) => e,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(ledger),
        };
        // Everything queued behind it too: the commits of one batch share one disk wait (group
        // commit), and each is answered only after that transaction is on disk.
        let mut events = vec![first];
        while let Ok(e) = rx.try_recv() {
            events.push(e);
        }
        // Claims too share one transaction; they are answered after the batch's releases and
        // departures, which may have put jobs back.
        let mut commits = Vec::new();
        let mut claims = Vec::new();
        let mut stop = false;
        for event in events {
            match event {
                Event::Commit(q, req, record) => commits.push((q, req, record)),
                Event::Claim(q) => claims.push(q),
                Event::Stop => stop = true,
                other => handle(&mut ledger, config, &progress, &mut watch, other)?,
            }
        }
        answer_claims(&mut ledger, config, issued, &mut watch, claims)?;
        if !commits.is_empty() {
            answer_commits(&mut ledger, &config.check, &mut progress, &mut watch, commits)?;
            watch.committed(progress.attempts());
        }
        if stop {
            return Ok(ledger);
        }
    }
}

fn answer_claims(
    ledger: &mut Ledger,
    config: &ServerConfig,
    issued: &Issued,
    watch: &mut Watch,
    claims: Vec<Query>,
) -> Result<(), ServerError> {
    let mut valid = Vec::with_capacity(claims.len());
    for q in claims {
        match decode_request::<ClaimRequest>(&payload(&q), "claim") {
            Err(e) => reply(&q, encode(ClaimReply::Refused { reason: e.to_string() })),
            Ok(req) => {
                watch.heard(&req.worker_id);
                valid.push((q, req));
            }
        }
    }
    if valid.is_empty() {
        return Ok(());
    }
    let workers: Vec<&str> = valid.iter().map(|(_, r)| r.worker_id.as_str()).collect();
    let answers = ledger.claim_many(&workers, now_ms(), config.lease_ms)?;
    for ((q, req), claim) in valid.iter().zip(answers) {
        let answer = match claim {
            Claim::Leased(l) => {
                if let Ok(mut m) = issued.lock() {
                    m.insert(l.lease_id, req.worker_id.clone());
                }
                ClaimReply::Job { job: l.job, lease_id: l.lease_id, deadline_unix_ms: l.deadline_ms }
            }
            Claim::NoneYet => ClaimReply::NoneYet,
            Claim::Finished => ClaimReply::Finished,
        };
        reply(q, encode(answer));
    }
    Ok(())
}

fn answer_commits(
    ledger: &mut Ledger,
    check: &ShardCheck,
    progress: &mut Progress,
    watch: &mut Watch,
    commits: Vec<(Query, CommitRequest, CommitRecord)>,
) -> Result<(), ServerError> {
    for (_, req, _) in &commits {
        watch.heard(&req.worker_id);
    }
    let batch: Vec<_> = commits
        .iter()
        .map(|(_, r, rec)| (r.worker_id.as_str(), r.job_id.as_str(), &r.lease_id, rec))
        .collect();
    let answers = ledger.commit_many(&batch)?;
    // Recorded shards are put in place, then one fsync of the folder makes every rename of the
    // batch durable before any of them is answered.
    let mut bodies = Vec::with_capacity(commits.len());
    let mut placed = Vec::new();
    for (i, ((_, req, record), answer)) in commits.iter().zip(answers).enumerate() {
        bodies.push(match answer {
            Ok(Committed::AlreadyRecorded) => CommitReply::Committed,
            Ok(Committed::Recorded) => match check.promote(req, record) {
                Ok(()) => {
                    placed.push(i);
                    CommitReply::Committed
                }
                Err(e) => unplaced(ledger, req, &e)?,
            },
            Err(refused) => {
                tracing::warn!(worker = req.worker_id, job = req.job_id, "commit refused: {refused}");
                CommitReply::Refused { reason: refused.to_string() }
            }
        });
    }
    if !placed.is_empty() {
        match check.sync_placed() {
            Ok(()) => placed.iter().for_each(|&i| progress.add(&commits[i].2.stats)),
            // Not durably in place, so not committed: those jobs go back in the queue.
            Err(e) => {
                for &i in &placed {
                    bodies[i] = unplaced(ledger, &commits[i].1, &e)?;
                }
            }
        }
    }
    for ((q, _, _), body) in commits.iter().zip(bodies) {
        reply(q, encode(body));
    }
    Ok(())
}

/// A recorded commit whose shard could not be put in place: reopened (the job is redone), and
/// the refusal that says so.
fn unplaced(
    ledger: &mut Ledger,
    req: &CommitRequest,
    e: &std::io::Error,
) -> Result<CommitReply, ServerError> {
    tracing::error!(job = req.job_id, "cannot put the shard in place: {e}; the job is redone");
    ledger.reopen(&req.job_id)?;
    Ok(CommitReply::Refused { reason: format!("the coordinator could not put the shard in place: {e}") })
}

/// Handles one event other than a claim, a commit or `Stop`.
fn handle(
    ledger: &mut Ledger,
    config: &ServerConfig,
    progress: &Progress,
    watch: &mut Watch,
    event: Event,
) -> Result<(), ServerError> {
    match event {
        Event::Stop | Event::Commit(..) | Event::Claim(..) => {}
        Event::WorkerJoined(worker) => {
            watch.worker(&worker).alive = true;
            tracing::debug!(worker, "worker joined");
        }
        Event::WorkerGone(worker) => {
            watch.worker(&worker).alive = false;
            let n = ledger.release_worker(&worker)?;
            if n > 0 {
                tracing::info!(
                    worker,
                    requeued = n,
                    "worker's liveliness token is gone; its jobs are back in the queue"
                );
            } else {
                tracing::debug!(worker, "worker left");
            }
        }
        Event::Heartbeat(q) => {
            let answer = match decode_request::<HeartbeatRequest>(&payload(&q), "heartbeat") {
                Err(e) => HeartbeatReply::Refused { reason: e.to_string() },
                Ok(req) => {
                    watch.heard(&req.worker_id);
                    let now = now_ms();
                    if ledger.heartbeat(&req.worker_id, &req.lease_id, now, config.lease_ms)? {
                        HeartbeatReply::Held { deadline_unix_ms: now + config.lease_ms }
                    } else {
                        HeartbeatReply::Lost
                    }
                }
            };
            reply(&q, encode(answer));
        }
        Event::Release(q) => {
            let answer = match decode_request::<ReleaseRequest>(&payload(&q), "release") {
                Err(e) => ReleaseReply::Refused { reason: e.to_string() },
                Ok(req) => {
                    watch.heard(&req.worker_id);
                    if ledger.release(&req.worker_id, &req.job_id, &req.lease_id, req.charged)? {
                        tracing::warn!(
                            worker = req.worker_id,
                            job = req.job_id,
                            charged = req.charged,
                            "job released by its worker: {}",
                            req.reason
                        );
                        ReleaseReply::Released
                    } else {
                        ReleaseReply::NotHeld
                    }
                }
            };
            reply(&q, encode(answer));
        }
        Event::Status(q) => {
            if let Err(e) = decode_request::<()>(&payload(&q), "status") {
                reply_err(&q, &e.to_string());
                return Ok(());
            }
            reply(&q, encode(status(ledger, config, progress, watch)?));
        }
        Event::Snapshot(tx) => {
            let _ = tx.send(status(ledger, config, progress, watch)?);
        }
    }
    Ok(())
}

/// The run's progress: the ledger's counts, the committed statistics, the recent rate and the
/// workers.
fn status(
    ledger: &Ledger,
    config: &ServerConfig,
    progress: &Progress,
    watch: &mut Watch,
) -> Result<StatusReply, ServerError> {
    let c = ledger.counts()?;
    let (attempts_per_s, rate_window_s) = watch.rate(progress.attempts());
    Ok(StatusReply {
        run_id: config.run_id.clone(),
        jobs_total: c.total(),
        jobs_pending: c.pending,
        jobs_leased: c.leased,
        jobs_committed: c.committed,
        jobs_given_up: c.given_up,
        stats: progress.merged.clone(),
        attempts_budgeted: watch.budgeted,
        attempts_per_s,
        rate_window_s,
        serving_since_unix_ms: watch.since_ms,
        workers: watch.workers(ledger.holders()?),
    })
}
