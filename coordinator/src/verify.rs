//! What the coordinator checks before a commit reaches the ledger: the shard is a file inside the
//! run directory with the bytes the commit names, and every row of it is one of the job's attempts,
//! each exactly once. The job's statistics are computed here, from the rows just checked; the only
//! word of the worker's in them is what its stages cost in CPU seconds (the rows' CPU columns, the
//! shard's `hugs.sink_cpu_s`), which nothing can check, and which is refused when it is not a
//! plausible number of seconds.
//!
//! Refusals name the shard by the relative path the commit gave, never by the host's path.

use std::collections::{HashMap, HashSet};
use std::io::Read as _;
use std::os::fd::AsRawFd as _;
use std::os::unix::fs::OpenOptionsExt as _;
use std::path::{Component, Path, PathBuf};

use hugs_dataset::RunDir;
use hugs_schemas::{CommitRequest, Job, Real};

use crate::ledger::CommitRecord;

/// `O_NONBLOCK` of Linux (x86-64 and AArch64 alike).
const O_NONBLOCK: i32 = 0o4000;

/// The largest shard the check reads (a job's rows are a few KiB each).
pub const MAX_SHARD_BYTES: u64 = 512 << 20;

/// The most CPU seconds a stage may say it spent on one attempt or one shard (eleven days).
pub const MAX_CPU_S: Real = 1e6;

fn plausible_cpu_s(v: Real) -> bool {
    v.is_finite() && (0.0..=MAX_CPU_S).contains(&v)
}

/// Why a commit's shard is refused.
#[derive(Debug, thiserror::Error)]
pub enum ShardRefusal {
    /// The commit names a job this run does not have.
    #[error("no job `{0}` in this run")]
    UnknownJob(String),
    /// The path is absolute, or climbs out (`..`).
    #[error("shard path `{0}` must be relative to the run directory, without `..`")]
    Path(String),
    /// The shard is not where the lease's holder writes it.
    #[error("shard {shard}: a commit under this lease names {staged}")]
    NotStaged {
        /// The shard, as the commit names it.
        shard: String,
        /// Where the lease's shard is written.
        staged: String,
    },
    /// The shard cannot be opened or read.
    #[error("shard {shard}: {cause}")]
    Missing {
        /// The shard, as the commit names it.
        shard: String,
        /// The cause.
        cause: String,
    },
    /// The shard resolves (through a link) outside the run directory.
    #[error("shard {0} lies outside the run directory")]
    Outside(String),
    /// The shard's bytes are not the ones the commit names.
    #[error("shard {shard} has sha256 {found}, the commit names {named}")]
    Sha256 {
        /// The shard.
        shard: String,
        /// Its sha256.
        found: String,
        /// The commit's.
        named: String,
    },
    /// The shard is not a readable grasp file of this schema.
    #[error("shard {shard}: {cause}")]
    Unreadable {
        /// The shard.
        shard: String,
        /// What is wrong with it.
        cause: String,
    },
    /// The shard holds another number of rows than the commit names or the job's budget gives.
    #[error(
        "shard {shard} holds {found} rows; the commit names {named} and job {job} has {expected} attempts"
    )]
    Rows {
        /// The shard.
        shard: String,
        /// Its rows.
        found: u64,
        /// The commit's.
        named: u64,
        /// The job.
        job: String,
        /// The job's attempts: scenes × budget per scene.
        expected: u64,
    },
    /// A row of the shard is not one of the job's attempts.
    #[error("shard {shard}, row {row}: {problem}")]
    Row {
        /// The shard.
        shard: String,
        /// The row's index in the shard.
        row: usize,
        /// What is wrong with it.
        problem: String,
    },
}

/// At most 64 characters of a value read from a shard, for a refusal.
fn short(s: &str) -> String {
    if s.chars().count() <= 64 {
        s.to_string()
    } else {
        format!("{}…", s.chars().take(64).collect::<String>())
    }
}

/// The run's jobs and what their statistics need, shared by the threads that check commits.
#[derive(Debug)]
pub struct ShardCheck {
    out_dir: PathBuf,
    /// `out_dir` with every link resolved: a shard must resolve inside it.
    root: PathBuf,
    jobs: HashMap<String, Job>,
    /// Half-diagonal of each scene of the run (its scale bin).
    scale: HashMap<String, Real>,
    thresholds: hugs_optim::Thresholds,
    /// The bucket of a run whose files live in object storage: shards are read and put in place
    /// there.
    store: Option<hugs_dataset::Store>,
}

impl ShardCheck {
    /// A check of commits to the run in `out_dir` (which must exist) with these jobs, the
    /// half-diagonals of their scenes and the optimizer thresholds that call a row converged
    /// (those the workers run with).
    pub fn new(
        out_dir: &Path,
        jobs: &[Job],
        scale: HashMap<String, Real>,
        thresholds: hugs_optim::Thresholds,
    ) -> std::io::Result<Self> {
        Ok(Self {
            out_dir: out_dir.to_owned(),
            root: std::fs::canonicalize(out_dir)?,
            jobs: jobs.iter().map(|j| (j.job_id.clone(), j.clone())).collect(),
            scale,
            thresholds,
            store: None,
        })
    }

    /// The same check for a run whose shards live in `store` (none: in the run directory).
    pub fn with_store(mut self, store: Option<hugs_dataset::Store>) -> Self {
        self.store = store;
        self
    }

    /// The run's bucket, if its files live in one.
    pub fn store(&self) -> Option<&hugs_dataset::Store> {
        self.store.as_ref()
    }

    /// Attempts the run budgets: every job's scenes × its budget per scene.
    pub fn attempts_budgeted(&self) -> u64 {
        self.jobs.values().map(|j| j.scene_ids.len() as u64 * u64::from(j.budget_per_scene)).sum()
    }

    /// Puts a recorded commit's staged shard in place (see [`RunDir::promote`]); durable after
    /// [`ShardCheck::sync_placed`].
    /// In a bucket, the staged object is copied (S3 makes a copy durable before it answers).
    pub fn promote(&self, req: &CommitRequest, record: &CommitRecord) -> std::io::Result<()> {
        match &self.store {
            Some(store) => store
                .copy(&RunDir::staging_rel(&req.job_id, &req.lease_id), &record.shard_path)
                .map_err(std::io::Error::other),
            None => RunDir::new(&self.out_dir).promote(&req.shard_path, &record.shard_path),
        }
    }

    /// Makes the shards put in place so far durable (one fsync of `grasps/`; nothing to do in a
    /// bucket).
    pub fn sync_placed(&self) -> std::io::Result<()> {
        match &self.store {
            Some(_) => Ok(()),
            None => RunDir::new(&self.out_dir).sync_grasps(),
        }
    }

    /// The bytes of the staged file `rel` in the run directory, read once from the descriptor
    /// whose real place was checked to lie inside it.
    fn read_staged(&self, rel: &Path, shard: &str) -> Result<Vec<u8>, ShardRefusal> {
        let missing =
            |e: std::io::Error| ShardRefusal::Missing { shard: shard.to_string(), cause: e.to_string() };
        // The file opened is the file checked and read: where it really lies is asked of the
        // open descriptor, and its bytes are read once, for the sha256 and the rows alike.
        // Non-blocking: opening a FIFO someone put there must not stall the check.
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(O_NONBLOCK)
            .open(self.out_dir.join(rel))
            .map_err(missing)?;
        let real = std::fs::read_link(format!("/proc/self/fd/{}", file.as_raw_fd())).map_err(missing)?;
        if !real.starts_with(&self.root) {
            return Err(ShardRefusal::Outside(shard.to_string()));
        }
        let meta = file.metadata().map_err(missing)?;
        if !meta.is_file() || meta.len() > MAX_SHARD_BYTES {
            return Err(ShardRefusal::Missing {
                shard: shard.to_string(),
                cause: format!("not a regular file of at most {MAX_SHARD_BYTES} bytes"),
            });
        }
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(missing)?;
        Ok(bytes)
    }

    /// Checks a commit's shard against its job and returns what the ledger records: the shard's
    /// place under `grasps/`, its rows and the statistics computed from them. The shard must be
    /// the lease's staged file (`staging/part-<job>.<lease>.parquet`) inside the run directory,
    /// hold the bytes of the named sha256, read as a grasp file and hold each of the job's attempts
    /// (scene × attempt index) exactly once, all of this run, this job and the committing worker.
    pub fn verify(&self, req: &CommitRequest) -> Result<CommitRecord, ShardRefusal> {
        let job = self.jobs.get(&req.job_id).ok_or_else(|| ShardRefusal::UnknownJob(req.job_id.clone()))?;
        let shard = req.shard_path.clone();
        let rel = Path::new(&req.shard_path);
        if rel.is_absolute()
            || !rel.components().any(|c| matches!(c, Component::Normal(_)))
            || rel.components().any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
        {
            return Err(ShardRefusal::Path(shard));
        }
        let staged = RunDir::staging_rel(&job.job_id, &req.lease_id);
        let named: PathBuf = rel.components().filter(|c| !matches!(c, Component::CurDir)).collect();
        if named != Path::new(&staged) {
            return Err(ShardRefusal::NotStaged { shard, staged });
        }
        let bytes = match &self.store {
            Some(store) => match store.get(&staged, MAX_SHARD_BYTES) {
                Ok(Some(bytes)) => bytes.to_vec(),
                Ok(None) => {
                    return Err(ShardRefusal::Missing {
                        shard,
                        cause: "no such object in the run's bucket".into(),
                    });
                }
                Err(hugs_dataset::StoreError::TooLarge { size, .. }) => {
                    return Err(ShardRefusal::Missing {
                        shard,
                        cause: format!("{size} bytes, more than the {MAX_SHARD_BYTES} a shard may have"),
                    });
                }
                Err(e) => {
                    // Not the worker's fault, and not to be told to it in full: the store's
                    // answer is logged here.
                    tracing::warn!("reading a staged shard: {e}");
                    return Err(ShardRefusal::Missing {
                        shard,
                        cause: "the run's bucket did not answer".into(),
                    });
                }
            },
            None => self.read_staged(rel, &shard)?,
        };
        let sha = hugs_dataset::sha256_bytes(&bytes);
        if sha != req.shard_sha256 {
            return Err(ShardRefusal::Sha256 { shard, found: sha, named: req.shard_sha256.clone() });
        }
        let hugs_dataset::ShardAttempts { attempts: rows, sink_cpu_s } =
            hugs_dataset::read_attempts(bytes, rel)
                .map_err(|e| ShardRefusal::Unreadable { shard: shard.clone(), cause: e.cause() })?;
        // What a worker says its stages cost only feeds the statistics, but a value that is not a
        // plausible number of seconds would corrupt every sum it joins.
        let sink_cpu_s = match sink_cpu_s {
            None => 0.0,
            Some(text) => match text.parse::<f64>() {
                Ok(v) if plausible_cpu_s(v) => v,
                _ => {
                    return Err(ShardRefusal::Unreadable {
                        shard,
                        cause: format!(
                            "footer `hugs.sink_cpu_s` is `{}`, not a number of CPU seconds in [0, {MAX_CPU_S}]",
                            short(&text)
                        ),
                    });
                }
            },
        };
        let budget = u64::from(job.budget_per_scene);
        let expected = job.scene_ids.len() as u64 * budget;
        if rows.len() as u64 != req.rows || req.rows != expected {
            return Err(ShardRefusal::Rows {
                shard,
                found: rows.len() as u64,
                named: req.rows,
                job: job.job_id.clone(),
                expected,
            });
        }
        let scenes: HashSet<&str> = job.scene_ids.iter().map(String::as_str).collect();
        let mut seen = HashSet::with_capacity(rows.len());
        for (i, r) in rows.iter().enumerate() {
            let problem = if r.run_id != job.run_id {
                format!("belongs to run `{}`, not `{}`", short(&r.run_id), job.run_id)
            } else if r.job_id != job.job_id {
                format!("belongs to job `{}`, not `{}`", short(&r.job_id), job.job_id)
            } else if r.worker_id != req.worker_id {
                format!("was made by worker `{}`, not `{}`", short(&r.worker_id), req.worker_id)
            } else if !scenes.contains(r.scene_id.as_str()) {
                format!("is of scene `{}`, which is not in job {}", short(&r.scene_id), job.job_id)
            } else if u64::from(r.attempt_index) >= budget {
                format!("is attempt {} of a job with {budget} attempts per scene", r.attempt_index)
            } else if !job.modes.contains(&r.mode) {
                format!("is of mode {}, which run `{}` does not synthesize", r.mode.name(), job.run_id)
            } else if !seen.insert((r.scene_id.as_str(), r.attempt_index)) {
                format!("repeats attempt {} of scene `{}`", r.attempt_index, r.scene_id)
            } else if let Some((k, v)) = r.cpu_s.iter().enumerate().find(|(_, v)| !plausible_cpu_s(**v)) {
                format!(
                    "has {} = {v}, not a number of CPU seconds in [0, {MAX_CPU_S}]",
                    hugs_schemas::CPU_COLUMNS[k]
                )
            } else {
                continue;
            };
            return Err(ShardRefusal::Row { shard, row: i, problem });
        }
        let stats = hugs_dataset::job_stats(
            &job.run_id,
            Some(&job.job_id),
            &rows,
            sink_cpu_s,
            |s| self.scale.get(s).copied(),
            |r| self.thresholds.met(r.fc_residual, r.max_penetration_m, r.max_contact_distance_m),
        );
        Ok(CommitRecord {
            shard_path: RunDir::shard_rel(&job.job_id),
            shard_sha256: req.shard_sha256.clone(),
            rows: req.rows,
            stats,
        })
    }
}
