//! The coordinator's ledger: every job's state in an embedded, crash-safe store (SQLite in WAL
//! mode, `synchronous = FULL`: a call that returns has reached the disk).
//!
//! A job is `pending`, `leased` (worker, lease, deadline) or `committed` (shard path, sha256,
//! row count, statistics). A lease is 128 random bits bound to the worker it was given to: only
//! that worker, quoting it, may extend, release or commit it. Opening the ledger of a run again resumes it: committed jobs stay,
//! leased ones go back to pending (their workers are gone with the coordinator that leased them),
//! and a run whose id or configuration hash differs is refused.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hugs_schemas::{Job, LeaseId, StatsRow};
use rusqlite::{Connection, OpenFlags, OptionalExtension, TransactionBehavior, params};

/// A pending job still offered: leased fewer than `max_leases` (`?1`) times.
macro_rules! offered {
    () => {
        "(state = 'pending' AND leases < ?1)"
    };
}

/// A pending job given up: leased `max_leases` (`?1`) times without a commit.
macro_rules! given_up {
    () => {
        "(state = 'pending' AND leases >= ?1)"
    };
}

/// The statement that puts jobs back in the queue (pending, held by no one), followed by `$rest`:
/// further columns to set (after a comma) and the WHERE clause. One definition for every path that
/// requeues (start-up, expiry, a lost worker, a release).
macro_rules! requeue {
    ($rest:literal) => {
        concat!(
            "UPDATE jobs SET state = 'pending', worker = NULL, lease_id = NULL, deadline_ms = NULL",
            $rest
        )
    };
}

/// Prefix of the `meta` keys that hold the settings recorded with a run.
const SETTING_PREFIX: &str = "setting:";

/// What can go wrong with the ledger.
#[derive(Debug, thiserror::Error)]
pub enum LedgerError {
    /// SQLite failed (I/O, corruption, locking).
    #[error("ledger {path}: {source}")]
    Sqlite {
        /// The ledger file.
        path: PathBuf,
        /// The cause.
        source: rusqlite::Error,
    },
    /// There is no run's ledger at the path ([`Ledger::open_existing`]).
    #[error("ledger {path}: {why}")]
    NotARun {
        /// The path.
        path: PathBuf,
        /// What is there instead.
        why: &'static str,
    },
    /// The ledger belongs to another run or another configuration.
    #[error(
        "ledger {path} belongs to run `{found_run}` (config {found_hash}), not `{run}` (config {hash}); use another output directory or the same configuration"
    )]
    OtherRun {
        /// The ledger file.
        path: PathBuf,
        /// Run id asked for.
        run: String,
        /// Config hash asked for.
        hash: String,
        /// Run id in the ledger.
        found_run: String,
        /// Config hash in the ledger.
        found_hash: String,
    },
    /// A stored value does not decode (the file was edited or written by another version).
    #[error("ledger {path}: job {job}: {message}")]
    Corrupt {
        /// The ledger file.
        path: PathBuf,
        /// The job.
        job: String,
        /// What was wrong.
        message: String,
    },
}

type Result<T> = std::result::Result<T, LedgerError>;

/// How [`Ledger::open`] found the run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Opened {
    /// A new ledger with every job pending.
    Fresh {
        /// Jobs recorded.
        jobs: u64,
    },
    /// An existing ledger of the same run and configuration.
    Resumed {
        /// Jobs already committed.
        committed: u64,
        /// Leased jobs put back in the queue.
        requeued: u64,
    },
}

/// A leased job.
#[derive(Debug, Clone, PartialEq)]
pub struct Lease {
    /// The job.
    pub job: Job,
    /// The lease (random: it cannot be guessed, and a resumed ledger never repeats one).
    pub lease_id: LeaseId,
    /// Deadline, Unix milliseconds.
    pub deadline_ms: u64,
}

/// The answer to a claim.
#[derive(Debug, Clone, PartialEq)]
pub enum Claim {
    /// A job, leased to the caller.
    Leased(Lease),
    /// Every unfinished job is leased; ask again later.
    NoneYet,
    /// Every job is committed.
    Finished,
}

/// A job's result, as a worker reports it and the coordinator has checked it.
#[derive(Debug, Clone, PartialEq)]
pub struct CommitRecord {
    /// Shard path, relative to the run's output location.
    pub shard_path: String,
    /// sha256 of the shard, hex.
    pub shard_sha256: String,
    /// Rows in the shard.
    pub rows: u64,
    /// Statistics of the job.
    pub stats: Vec<StatsRow>,
}

/// What a commit did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Committed {
    /// Recorded now.
    Recorded,
    /// The same shard was recorded before (commits are idempotent).
    AlreadyRecorded,
}

/// Why a commit was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommitRefused {
    /// No such job in this run.
    #[error("no job `{0}` in this run")]
    UnknownJob(String),
    /// The job is not leased to this worker under this lease (the lease expired, the job went to
    /// another worker, or the lease was never this worker's).
    #[error("job `{job}` is not leased to worker `{worker}` under lease {lease}")]
    NotHeld {
        /// The job.
        job: String,
        /// The worker that committed.
        worker: String,
        /// The lease it quoted.
        lease: LeaseId,
    },
    /// The job is committed with another shard.
    #[error(
        "job `{job}` is already committed with shard {shard} (sha256 {sha256}); this commit names {other}"
    )]
    Conflict {
        /// The job.
        job: String,
        /// The recorded shard.
        shard: String,
        /// Its sha256.
        sha256: String,
        /// The refused commit's shard and sha256.
        other: String,
    },
}

/// Job counts by state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    /// Pending (and still to be offered).
    pub pending: u64,
    /// Leased.
    pub leased: u64,
    /// Committed.
    pub committed: u64,
    /// Given up: pending, but leased [`Ledger::max_leases`] times without a commit (a job that
    /// takes down every worker that runs it); no longer offered.
    pub given_up: u64,
    /// Rows in committed shards.
    pub rows: u64,
}

impl Counts {
    /// All jobs.
    pub fn total(&self) -> u64 {
        self.pending + self.leased + self.committed + self.given_up
    }

    /// Whether nothing more will happen: every job committed or given up.
    pub fn done(&self) -> bool {
        self.pending == 0 && self.leased == 0
    }
}

/// How many leases a job gets without a commit before it is given up, unless set otherwise.
pub const DEFAULT_MAX_LEASES: u64 = 5;

/// A committed job as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct CommittedJob {
    /// Job id.
    pub job_id: String,
    /// The record.
    pub record: CommitRecord,
    /// When the commit was recorded, milliseconds since the Unix epoch by this host's clock (None
    /// in ledgers written before commit times were recorded).
    pub committed_ms: Option<u64>,
}

/// Maps SQLite errors to [`LedgerError::Sqlite`] for the ledger at `path` (owning the path, so
/// that it can be used while a transaction borrows the connection).
fn sqlite_err(path: PathBuf) -> impl Fn(rusqlite::Error) -> LedgerError {
    move |source| LedgerError::Sqlite { path: path.clone(), source }
}

/// (state, worker, lease, shard, sha256) of a job row.
type StateRow = (String, Option<String>, Option<Vec<u8>>, Option<String>, Option<String>);

/// The ledger of one run.
pub struct Ledger {
    conn: Connection,
    path: PathBuf,
    max_leases: u64,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    job_id TEXT PRIMARY KEY,
    ord INTEGER NOT NULL UNIQUE,
    job TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('pending', 'leased', 'committed')),
    worker TEXT,
    lease_id BLOB,
    deadline_ms INTEGER,
    leases INTEGER NOT NULL DEFAULT 0,
    shard TEXT,
    sha256 TEXT,
    rows INTEGER,
    stats TEXT,
    committed_ms INTEGER
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs (state, ord);
";

impl Ledger {
    /// Opens (or creates) the ledger at `path` for run `run_id` whose configuration hashes to
    /// `config_hash`, with `jobs` as the run's jobs when it is new. Resuming: leased jobs go back
    /// to pending. Refuses a ledger of another run or configuration.
    pub fn open(path: &Path, run_id: &str, config_hash: &str, jobs: &[Job]) -> Result<(Ledger, Opened)> {
        Self::open_with_settings(path, run_id, config_hash, jobs, &[])
    }

    /// [`Ledger::open`], recording `settings` (name, text) with a new run, in the transaction that
    /// records its jobs; [`Ledger::recorded_settings`] reads them back. On resume they are not
    /// compared (the configuration hash is).
    pub fn open_with_settings(
        path: &Path,
        run_id: &str,
        config_hash: &str,
        jobs: &[Job],
        settings: &[(&str, &str)],
    ) -> Result<(Ledger, Opened)> {
        let err = sqlite_err(path.to_owned());
        let conn = Connection::open(path).map_err(&err)?;
        conn.pragma_update(None, "journal_mode", "WAL").map_err(&err)?;
        conn.pragma_update(None, "synchronous", "FULL").map_err(&err)?;
        conn.busy_timeout(std::time::Duration::from_secs(10)).map_err(&err)?;
        conn.execute_batch(SCHEMA).map_err(&err)?;
        add_commit_times(&conn).map_err(&err)?;
        let mut ledger = Ledger { conn, path: path.to_owned(), max_leases: DEFAULT_MAX_LEASES };
        let opened = ledger.init(run_id, config_hash, jobs, settings)?;
        Ok((ledger, opened))
    }

    /// Writes a consistent copy of the ledger to `dest` (SQLite's `VACUUM INTO`: one file, no
    /// write-ahead log, readable while this ledger goes on), replacing what `dest` held.
    pub fn snapshot(&self, dest: &Path) -> Result<()> {
        let err = sqlite_err(dest.to_owned());
        // VACUUM INTO writes only a new file: a copy left by an earlier snapshot goes first (one
        // that cannot be removed makes VACUUM INTO fail, naming it).
        let _ = std::fs::remove_file(dest);
        self.conn.execute("VACUUM INTO ?1", [dest.display().to_string()]).map_err(err)?;
        Ok(())
    }

    /// The settings recorded with the run whose ledger is at `path` (see
    /// [`Ledger::open_with_settings`]): `None` where there is no ledger yet, an empty map for a
    /// ledger that recorded none (written by a version of hugs before settings were recorded).
    /// Creates nothing.
    pub fn recorded_settings(path: &Path) -> Result<Option<BTreeMap<String, String>>> {
        if !path.exists() {
            return Ok(None);
        }
        let err = sqlite_err(path.to_owned());
        let conn = open_file(path).map_err(&err)?;
        if !has_tables(&conn, &["meta"]).map_err(&err)? {
            return Ok(None);
        }
        let run: Option<String> = conn
            .query_row("SELECT value FROM meta WHERE key = 'run_id'", [], |r| r.get(0))
            .optional()
            .map_err(&err)?;
        if run.is_none() {
            return Ok(None);
        }
        let mut stmt = conn
            .prepare(
                "SELECT substr(key, length(?1) + 1), value FROM meta WHERE substr(key, 1, length(?1)) = ?1",
            )
            .map_err(&err)?;
        let rows = stmt
            .query_map([SETTING_PREFIX], |r| Ok((r.get(0)?, r.get(1)?)))
            .map_err(&err)?
            .collect::<std::result::Result<BTreeMap<String, String>, _>>()
            .map_err(&err)?;
        Ok(Some(rows))
    }

    /// Leases a job gets without a commit before it is given up ([`DEFAULT_MAX_LEASES`] unless
    /// set). Not stored: a rerun with a higher limit offers the given-up jobs again.
    pub fn set_max_leases(&mut self, max_leases: u64) {
        self.max_leases = max_leases.max(1);
    }

    /// See [`Ledger::set_max_leases`].
    pub fn max_leases(&self) -> u64 {
        self.max_leases
    }

    fn err(&self) -> impl Fn(rusqlite::Error) -> LedgerError {
        sqlite_err(self.path.clone())
    }

    fn init(
        &mut self,
        run_id: &str,
        config_hash: &str,
        jobs: &[Job],
        settings: &[(&str, &str)],
    ) -> Result<Opened> {
        let err = sqlite_err(self.path.clone());
        let tx = self.conn.transaction_with_behavior(TransactionBehavior::Immediate).map_err(&err)?;
        let get = |key: &str| -> std::result::Result<Option<String>, rusqlite::Error> {
            tx.query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0)).optional()
        };
        let found_run = get("run_id").map_err(&err)?;
        let opened = match found_run {
            Some(found_run) => {
                let found_hash = get("config_hash").map_err(&err)?.unwrap_or_default();
                if found_run != run_id || found_hash != config_hash {
                    return Err(LedgerError::OtherRun {
                        path: self.path.clone(),
                        run: run_id.into(),
                        hash: config_hash.into(),
                        found_run,
                        found_hash,
                    });
                }
                let requeued = tx.execute(requeue!(" WHERE state = 'leased'"), []).map_err(&err)? as u64;
                let committed: u64 = tx
                    .query_row("SELECT COUNT(*) FROM jobs WHERE state = 'committed'", [], |r| r.get(0))
                    .map_err(&err)?;
                Opened::Resumed { committed, requeued }
            }
            None => {
                tx.execute("INSERT INTO meta (key, value) VALUES ('run_id', ?1)", [run_id]).map_err(&err)?;
                tx.execute("INSERT INTO meta (key, value) VALUES ('config_hash', ?1)", [config_hash])
                    .map_err(&err)?;
                tx.execute(
                    "INSERT INTO meta (key, value) VALUES ('created_ms', ?1)",
                    [wall_ms().to_string()],
                )
                .map_err(&err)?;
                for (name, text) in settings {
                    tx.execute(
                        "INSERT INTO meta (key, value) VALUES (?1 || ?2, ?3)",
                        params![SETTING_PREFIX, name, text],
                    )
                    .map_err(&err)?;
                }
                {
                    let mut ins = tx
                        .prepare("INSERT INTO jobs (job_id, ord, job, state) VALUES (?1, ?2, ?3, 'pending')")
                        .map_err(&err)?;
                    for (i, job) in jobs.iter().enumerate() {
                        let text = serde_json::to_string(job).expect("a job serializes");
                        ins.execute(params![job.job_id, i as i64, text]).map_err(&err)?;
                    }
                }
                Opened::Fresh { jobs: jobs.len() as u64 }
            }
        };
        tx.commit().map_err(&err)?;
        Ok(opened)
    }

    /// Leases the first pending job (in job order) to `worker` until `now_ms + lease_ms`.
    ///
    /// A claim is written without waiting for the disk (`synchronous = NORMAL` for this
    /// transaction): losing the last claims in a crash is harmless, because reopening the ledger
    /// puts every lease back in the queue (and leases are random, so none comes back). Commits
    /// do wait.
    pub fn claim(&mut self, worker: &str, now_ms: u64, lease_ms: u64) -> Result<Claim> {
        Ok(self.claim_many(&[worker], now_ms, lease_ms)?.pop().expect("one answer per claim"))
    }

    /// [`Ledger::claim`] for each of `workers` in turn, in one transaction: the claims that
    /// queued up behind each other share its cost. One answer per worker, in order.
    pub fn claim_many(&mut self, workers: &[&str], now_ms: u64, lease_ms: u64) -> Result<Vec<Claim>> {
        self.conn.pragma_update(None, "synchronous", "NORMAL").map_err(self.err())?;
        let claimed = self.claim_inner(workers, now_ms, lease_ms);
        self.conn.pragma_update(None, "synchronous", "FULL").map_err(self.err())?;
        claimed
    }

    fn claim_inner(&mut self, workers: &[&str], now_ms: u64, lease_ms: u64) -> Result<Vec<Claim>> {
        let err = sqlite_err(self.path.clone());
        let tx = self.conn.transaction_with_behavior(TransactionBehavior::Immediate).map_err(&err)?;
        let max = self.max_leases as i64;
        let mut out = Vec::with_capacity(workers.len());
        for &worker in workers {
            let next: Option<(String, String)> = tx
                .prepare_cached(concat!(
                    "SELECT job_id, job FROM jobs WHERE ",
                    offered!(),
                    " ORDER BY ord LIMIT 1"
                ))
                .and_then(|mut s| s.query_row([max], |r| Ok((r.get(0)?, r.get(1)?))))
                .optional()
                .map_err(&err)?;
            let Some((job_id, text)) = next else {
                // Open: leased, or pending and still offered. Given-up jobs do not hold the run.
                let open: u64 = tx
                    .prepare_cached(concat!(
                        "SELECT COUNT(*) FROM jobs WHERE state = 'leased' OR ",
                        offered!()
                    ))
                    .and_then(|mut s| s.query_row([max], |r| r.get(0)))
                    .map_err(&err)?;
                out.push(if open == 0 { Claim::Finished } else { Claim::NoneYet });
                continue;
            };
            let job: Job = serde_json::from_str(&text).map_err(|e| LedgerError::Corrupt {
                path: self.path.clone(),
                job: job_id.clone(),
                message: format!("stored job does not decode: {e}"),
            })?;
            let lease_id = LeaseId(rand::random());
            let deadline_ms = now_ms.saturating_add(lease_ms);
            tx.prepare_cached(
                "UPDATE jobs SET state = 'leased', worker = ?2, lease_id = ?3, deadline_ms = ?4, leases = leases + 1
                 WHERE job_id = ?1",
            )
            .and_then(|mut s| s.execute(params![job_id, worker, &lease_id.0[..], deadline_ms as i64]))
            .map_err(&err)?;
            out.push(Claim::Leased(Lease { job, lease_id, deadline_ms }));
        }
        tx.commit().map_err(&err)?;
        Ok(out)
    }

    /// Extends `worker`'s lease `lease_id` to `now_ms + lease_ms`. False when `worker` does not
    /// hold it (expired and re-leased, the job committed, or never its lease).
    pub fn heartbeat(
        &mut self,
        worker: &str,
        lease_id: &LeaseId,
        now_ms: u64,
        lease_ms: u64,
    ) -> Result<bool> {
        let n = self
            .conn
            .prepare_cached(
                "UPDATE jobs SET deadline_ms = ?2 WHERE state = 'leased' AND lease_id = ?1 AND worker = ?3",
            )
            .and_then(|mut s| {
                s.execute(params![&lease_id.0[..], now_ms.saturating_add(lease_ms) as i64, worker])
            })
            .map_err(self.err())?;
        Ok(n == 1)
    }

    /// Puts the job `worker` holds under `lease_id` back in the queue at once. `charged`: the lease
    /// counts toward the job's lease limit (the job crashed the worker's stages); otherwise it
    /// is taken back, as if the job had not been leased. False when `worker` does not hold that
    /// lease of that job.
    pub fn release(&mut self, worker: &str, job_id: &str, lease_id: &LeaseId, charged: bool) -> Result<bool> {
        let n = self
            .conn
            .execute(
                requeue!(
                    ", leases = CASE WHEN ?4 THEN leases ELSE MAX(leases - 1, 0) END
                     WHERE state = 'leased' AND lease_id = ?1 AND worker = ?2 AND job_id = ?3"
                ),
                params![&lease_id.0[..], worker, job_id, charged],
            )
            .map_err(self.err())?;
        Ok(n == 1)
    }

    /// Puts every lease whose deadline passed back in the queue. Returns how many.
    pub fn expire(&mut self, now_ms: u64) -> Result<u64> {
        let n = self
            .conn
            .prepare_cached(requeue!(" WHERE state = 'leased' AND deadline_ms < ?1"))
            .and_then(|mut s| s.execute([now_ms as i64]))
            .map_err(self.err())?;
        Ok(n as u64)
    }

    /// Puts every job leased to `worker` back in the queue (its liveliness token is gone).
    pub fn release_worker(&mut self, worker: &str) -> Result<u64> {
        let n = self
            .conn
            .execute(requeue!(" WHERE state = 'leased' AND worker = ?1"), [worker])
            .map_err(self.err())?;
        Ok(n as u64)
    }

    /// Records the commit of `job_id` by `worker` under `lease_id` (the caller has checked the
    /// shard against the job). Only the lease's holder may commit; idempotent for the same shard
    /// (a retry after a lost reply); a different shard for a committed job is refused.
    pub fn commit(
        &mut self,
        worker: &str,
        job_id: &str,
        lease_id: &LeaseId,
        record: &CommitRecord,
    ) -> Result<std::result::Result<Committed, CommitRefused>> {
        let mut out = self.commit_many(&[(worker, job_id, lease_id, record)])?;
        Ok(out.pop().expect("one answer per commit"))
    }

    /// Records several commits in one transaction (one wait for the disk for all of them), with
    /// one answer per commit, in order; as [`Ledger::commit`] for each.
    pub fn commit_many(
        &mut self,
        commits: &[(&str, &str, &LeaseId, &CommitRecord)],
    ) -> Result<Vec<std::result::Result<Committed, CommitRefused>>> {
        let err = sqlite_err(self.path.clone());
        let tx = self.conn.transaction_with_behavior(TransactionBehavior::Immediate).map_err(&err)?;
        let now_ms = wall_ms() as i64;
        let mut answers = Vec::with_capacity(commits.len());
        for &(worker, job_id, lease_id, record) in commits {
            let row: Option<StateRow> = tx
                .prepare_cached("SELECT state, worker, lease_id, shard, sha256 FROM jobs WHERE job_id = ?1")
                .and_then(|mut s| {
                    s.query_row([job_id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)))
                })
                .optional()
                .map_err(&err)?;
            let Some((state, holder, held, shard, sha)) = row else {
                answers.push(Err(CommitRefused::UnknownJob(job_id.into())));
                continue;
            };
            if state == "committed" {
                let (shard, sha) = (shard.unwrap_or_default(), sha.unwrap_or_default());
                answers.push(if shard == record.shard_path && sha == record.shard_sha256 {
                    Ok(Committed::AlreadyRecorded)
                } else {
                    Err(CommitRefused::Conflict {
                        job: job_id.into(),
                        shard,
                        sha256: sha,
                        other: format!("{} (sha256 {})", record.shard_path, record.shard_sha256),
                    })
                });
                continue;
            }
            let holds = state == "leased"
                && holder.as_deref() == Some(worker)
                && held.as_deref() == Some(&lease_id.0[..]);
            if !holds {
                answers.push(Err(CommitRefused::NotHeld {
                    job: job_id.into(),
                    worker: worker.into(),
                    lease: *lease_id,
                }));
                continue;
            }
            let stats = serde_json::to_string(&record.stats).expect("stats serialize");
            tx.prepare_cached(
                "UPDATE jobs SET state = 'committed', worker = NULL, lease_id = NULL, deadline_ms = NULL,
                     shard = ?2, sha256 = ?3, rows = ?4, stats = ?5, committed_ms = ?6 WHERE job_id = ?1",
            )
            .and_then(|mut s| {
                s.execute(params![
                    job_id,
                    record.shard_path,
                    record.shard_sha256,
                    record.rows as i64,
                    stats,
                    now_ms
                ])
            })
            .map_err(&err)?;
            answers.push(Ok(Committed::Recorded));
        }
        tx.commit().map_err(&err)?;
        Ok(answers)
    }

    /// Puts a committed job back in the queue (its shard is missing or does not match).
    pub fn reopen(&mut self, job_id: &str) -> Result<bool> {
        let n = self
            .conn
            .execute(
                "UPDATE jobs SET state = 'pending', shard = NULL, sha256 = NULL, rows = NULL, stats = NULL,
                     committed_ms = NULL
                 WHERE job_id = ?1 AND state = 'committed'",
                [job_id],
            )
            .map_err(self.err())?;
        Ok(n == 1)
    }

    /// The workers that hold leases, with how many jobs each holds.
    pub fn holders(&self) -> Result<Vec<(String, u64)>> {
        let mut q = self
            .conn
            .prepare_cached(
                "SELECT worker, COUNT(*) FROM jobs WHERE state = 'leased' AND worker IS NOT NULL GROUP BY worker",
            )
            .map_err(self.err())?;
        let rows = q.query_map([], |r| Ok((r.get(0)?, r.get(1)?))).map_err(self.err())?;
        rows.collect::<rusqlite::Result<_>>().map_err(self.err())
    }

    /// Job counts by state and the rows committed.
    pub fn counts(&self) -> Result<Counts> {
        let mut c = Counts::default();
        let mut q = self
            .conn
            .prepare_cached(concat!(
                "SELECT CASE WHEN ",
                given_up!(),
                " THEN 'given_up' ELSE state END AS s, COUNT(*), COALESCE(SUM(rows), 0)
                     FROM jobs GROUP BY s"
            ))
            .map_err(self.err())?;
        let rows = q
            .query_map([self.max_leases as i64], |r| {
                Ok((r.get::<_, String>(0)?, r.get::<_, u64>(1)?, r.get::<_, u64>(2)?))
            })
            .map_err(self.err())?;
        for row in rows {
            let (state, n, rows) = row.map_err(self.err())?;
            match state.as_str() {
                "pending" => c.pending = n,
                "leased" => c.leased = n,
                "given_up" => c.given_up = n,
                _ => {
                    c.committed = n;
                    c.rows = rows;
                }
            }
        }
        Ok(c)
    }

    /// The given-up jobs (see [`Counts::given_up`]) with their lease counts, in job order.
    pub fn given_up(&self) -> Result<Vec<(String, u64)>> {
        let mut q = self
            .conn
            .prepare(concat!("SELECT job_id, leases FROM jobs WHERE ", given_up!(), " ORDER BY ord"))
            .map_err(self.err())?;
        let rows = q
            .query_map([self.max_leases as i64], |r| Ok((r.get::<_, String>(0)?, r.get::<_, u64>(1)?)))
            .map_err(self.err())?;
        rows.collect::<std::result::Result<Vec<_>, _>>().map_err(self.err())
    }

    /// Every committed job, in job order.
    pub fn committed(&self) -> Result<Vec<CommittedJob>> {
        let mut q = self
            .conn
            .prepare(
                "SELECT job_id, shard, sha256, rows, stats, committed_ms FROM jobs
                 WHERE state = 'committed' ORDER BY ord",
            )
            .map_err(self.err())?;
        let rows = q
            .query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                    r.get::<_, u64>(3)?,
                    r.get::<_, String>(4)?,
                    r.get::<_, Option<u64>>(5)?,
                ))
            })
            .map_err(self.err())?;
        let mut out = Vec::new();
        for row in rows {
            let (job_id, shard_path, shard_sha256, rows, stats, committed_ms) = row.map_err(self.err())?;
            let stats = serde_json::from_str(&stats).map_err(|e| LedgerError::Corrupt {
                path: self.path.clone(),
                job: job_id.clone(),
                message: format!("stored statistics do not decode: {e}"),
            })?;
            out.push(CommittedJob {
                job_id,
                record: CommitRecord { shard_path, shard_sha256, rows, stats },
                committed_ms,
            });
        }
        Ok(out)
    }

    /// The run's id.
    pub fn run_id(&self) -> Result<String> {
        Ok(self.meta("run_id")?.unwrap_or_default())
    }

    /// When the run was created, milliseconds since the Unix epoch (None in ledgers written before
    /// it was recorded).
    pub fn created_ms(&self) -> Result<Option<u64>> {
        Ok(self.meta("created_ms")?.and_then(|t| t.parse().ok()))
    }

    fn meta(&self, key: &str) -> Result<Option<String>> {
        self.conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0))
            .optional()
            .map_err(self.err())
    }

    /// Opens the ledger of an existing run at `path` to read it (`hugs report`), whatever its run
    /// id and configuration: refuses a file that is not a run's ledger. Changes no job (a ledger
    /// written before commit times were recorded gains their empty column).
    pub fn open_existing(path: &Path) -> Result<Ledger> {
        let err = sqlite_err(path.to_owned());
        if !path.is_file() {
            return Err(LedgerError::NotARun { path: path.to_owned(), why: "no such file" });
        }
        let conn = open_file(path).map_err(&err)?;
        if !has_tables(&conn, &["meta", "jobs"]).map_err(&err)? {
            return Err(LedgerError::NotARun {
                path: path.to_owned(),
                why: "no `meta` and `jobs` tables in it",
            });
        }
        add_commit_times(&conn).map_err(&err)?;
        Ok(Ledger { conn, path: path.to_owned(), max_leases: DEFAULT_MAX_LEASES })
    }
}

/// Opens the existing ledger file at `path` (creating nothing), waiting up to 10 s for a lock.
fn open_file(path: &Path) -> rusqlite::Result<Connection> {
    let conn = Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_WRITE)?;
    conn.busy_timeout(std::time::Duration::from_secs(10))?;
    Ok(conn)
}

/// Whether the database has every table of `names`.
fn has_tables(conn: &Connection, names: &[&str]) -> rusqlite::Result<bool> {
    let mut q = conn.prepare("SELECT COUNT(*) > 0 FROM sqlite_master WHERE type = 'table' AND name = ?1")?;
    for name in names {
        if !q.query_row([name], |r| r.get::<_, bool>(0))? {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Adds the `committed_ms` column to a ledger written before commit times were recorded.
fn add_commit_times(conn: &Connection) -> rusqlite::Result<()> {
    let has: bool = conn.query_row(
        "SELECT COUNT(*) > 0 FROM pragma_table_info('jobs') WHERE name = 'committed_ms'",
        [],
        |r| r.get(0),
    )?;
    if !has {
        conn.execute_batch("ALTER TABLE jobs ADD COLUMN committed_ms INTEGER")?;
    }
    Ok(())
}

/// This host's clock, milliseconds since the Unix epoch.
fn wall_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}
