use serde::{Deserialize, Serialize};

use crate::{ContactMode, PriorMethod, SCHEMA_VERSION, StatsRow};

/// The most bytes a control message may have; anything longer is refused before it is parsed.
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024;

/// The most characters of a worker id or a job id.
pub const MAX_ID_CHARS: usize = 128;

/// The most bytes of a shard path.
pub const MAX_PATH_BYTES: usize = 256;

/// The most bytes of a release's reason.
pub const MAX_REASON_BYTES: usize = 1024;

/// Every control-plane message travels in an envelope that names its schema version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Envelope<T> {
    /// [`SCHEMA_VERSION`] of the sender.
    pub schema_version: u32,
    /// The message.
    pub body: T,
}

impl<T> Envelope<T> {
    /// Wraps a message with this build's schema version.
    pub fn new(body: T) -> Self {
        Envelope { schema_version: SCHEMA_VERSION, body }
    }
}

/// Why a control message was refused.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The bytes are not a JSON envelope of the expected message.
    #[error("malformed {what} message: {source}")]
    Malformed {
        /// Which message was expected.
        what: &'static str,
        /// The JSON error.
        source: serde_json::Error,
    },
    /// The peer speaks another schema version.
    #[error(
        "schema version mismatch in {what} message: peer sent v{peer}, this build speaks v{ours}; run the same hugs release on every host"
    )]
    Version {
        /// Which message.
        what: &'static str,
        /// The peer's version.
        peer: u32,
        /// This build's version.
        ours: u32,
    },
    /// The message is longer than [`MAX_MESSAGE_BYTES`].
    #[error("{what} message of {bytes} bytes refused: the limit is {MAX_MESSAGE_BYTES}")]
    TooLarge {
        /// Which message.
        what: &'static str,
        /// Its length.
        bytes: usize,
    },
    /// A field of the message is out of bounds.
    #[error("{what} message: {source}")]
    Field {
        /// Which message.
        what: &'static str,
        /// What is wrong with which field.
        source: FieldError,
    },
}

/// A field of a control message that is out of bounds (too long, characters it may not hold).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("field `{field}` {problem}")]
pub struct FieldError {
    /// The field.
    pub field: &'static str,
    /// What is wrong, without echoing the value.
    pub problem: String,
}

/// Checks an id (worker id, job id): 1 to [`MAX_ID_CHARS`] characters of ASCII letters, digits,
/// `-`, `_` and `.`.
pub fn check_id(field: &'static str, id: &str) -> Result<(), FieldError> {
    let problem = if id.is_empty() {
        "is empty".to_string()
    } else if id.len() > MAX_ID_CHARS {
        format!("has {} bytes, more than {MAX_ID_CHARS}", id.len())
    } else if let Some(c) = id.chars().find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        format!("holds {c:?}; ids are ASCII letters, digits, `-`, `_` and `.`")
    } else {
        return Ok(());
    };
    Err(FieldError { field, problem })
}

fn check_text(field: &'static str, text: &str, max: usize) -> Result<(), FieldError> {
    let problem = if text.len() > max {
        format!("has {} bytes, more than {max}", text.len())
    } else if text.chars().any(char::is_control) {
        "holds control characters".to_string()
    } else {
        return Ok(());
    };
    Err(FieldError { field, problem })
}

fn check_sha256(field: &'static str, hex: &str) -> Result<(), FieldError> {
    if hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
        Ok(())
    } else {
        Err(FieldError { field, problem: "is not 64 lowercase hex digits".into() })
    }
}

/// A request of the control plane: decoded by [`decode_request`], which checks its fields.
pub trait Request: for<'de> Deserialize<'de> {
    /// Checks every field against its bounds.
    fn check(&self) -> Result<(), FieldError>;
}

/// `status` and `info` carry no body.
impl Request for () {
    fn check(&self) -> Result<(), FieldError> {
        Ok(())
    }
}

/// Decodes a request as [`decode_envelope`] does, after refusing one longer than
/// [`MAX_MESSAGE_BYTES`], and checks its fields ([`Request::check`]).
pub fn decode_request<T: Request>(bytes: &[u8], what: &'static str) -> Result<T, ControlError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(ControlError::TooLarge { what, bytes: bytes.len() });
    }
    let req: T = decode_envelope(bytes, what)?;
    req.check().map_err(|source| ControlError::Field { what, source })?;
    Ok(req)
}

/// A lease: 128 random bits, written as 32 lowercase hex digits. Only the coordinator makes them
/// (they cannot be guessed); a worker quotes its lease in every request about the job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct LeaseId(pub [u8; 16]);

impl std::fmt::Display for LeaseId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.iter().try_for_each(|b| write!(f, "{b:02x}"))
    }
}

impl From<LeaseId> for String {
    fn from(id: LeaseId) -> String {
        id.to_string()
    }
}

impl TryFrom<String> for LeaseId {
    type Error = FieldError;
    fn try_from(hex: String) -> Result<Self, FieldError> {
        hex.parse()
    }
}

impl std::str::FromStr for LeaseId {
    type Err = FieldError;
    fn from_str(hex: &str) -> Result<Self, FieldError> {
        let bad = || FieldError { field: "lease_id", problem: "is not 32 lowercase hex digits".into() };
        if hex.len() != 32 || !hex.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
            return Err(bad());
        }
        let mut out = [0u8; 16];
        for (i, byte) in out.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
        }
        Ok(LeaseId(out))
    }
}

/// Decodes a control message, checking the schema version before the body so that a peer of
/// another version gets a version error, not a parse error.
pub fn decode_envelope<T: for<'de> Deserialize<'de>>(
    bytes: &[u8],
    what: &'static str,
) -> Result<T, ControlError> {
    #[derive(Deserialize)]
    struct VersionOnly {
        schema_version: u32,
    }
    let v: VersionOnly =
        serde_json::from_slice(bytes).map_err(|source| ControlError::Malformed { what, source })?;
    if v.schema_version != SCHEMA_VERSION {
        return Err(ControlError::Version { what, peer: v.schema_version, ours: SCHEMA_VERSION });
    }
    let env: Envelope<T> =
        serde_json::from_slice(bytes).map_err(|source| ControlError::Malformed { what, source })?;
    Ok(env.body)
}

/// A unit of work: a contiguous group of scenes of one run, with the attempt budget per scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    /// Run id.
    pub run_id: String,
    /// Stable job id within the run, e.g. `job-000042`.
    pub job_id: String,
    /// Scene ids of the catalog, in catalog order.
    pub scene_ids: Vec<String>,
    /// Hand family.
    pub hand: String,
    /// Modes the run synthesizes.
    pub modes: Vec<ContactMode>,
    /// Attempts per scene (B).
    pub budget_per_scene: u32,
    /// Run seed; each attempt's seed derives from (run seed, scene id, attempt index).
    pub run_seed: u64,
}

/// Coordinator → anyone: what a run is and where its files are (the `info` key). Workers read it
/// once at start; paths are as the coordinator's host sees them (a cluster shares the run directory
/// at the same path on every host, or the worker is told another with `--out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunInfo {
    /// Run id.
    pub run_id: String,
    /// Run directory (absolute): shards go to `<out_dir>/grasps/`.
    pub out_dir: String,
    /// Scene catalog (absolute path of `scenes.parquet`); job scene ids refer to it.
    pub catalog: String,
    /// Hand family (`shadow`, `leap`) or the absolute path of a hand config file.
    pub hand: String,
    /// Modes the run synthesizes.
    pub modes: Vec<ContactMode>,
    /// Attempts per scene (B).
    pub budget_per_scene: u32,
    /// Run seed.
    pub run_seed: u64,
    /// Prior method that allots the budget and initializes the wrists.
    pub prior: PriorMethod,
    /// Scale rules of Heur-Single / Heur-Multi (JSON of `hugs-prior`'s `ScaleRules`; None:
    /// Heur-Multi spreads over every mode of the run).
    pub prior_rules: Option<String>,
    /// Heur-Multi keeps the modes whose share in the scene's bin reaches this.
    pub prior_threshold: f64,
    /// The learned prior of `hugs` / `hugs-single` / `hugs-modes`: its directory as the coordinator sees it
    /// (`<out_dir>/prior`, a copy of what `hugs prior train` wrote).
    pub prior_model: Option<String>,
    /// SHA-256 of that prior's weights file.
    pub prior_model_sha256: Option<String>,
    /// Optimizer settings as TOML text (None: the defaults).
    pub optim_config: Option<String>,
    /// Lift-test settings as TOML text (None: the defaults).
    pub sim_config: Option<String>,
}

/// Worker → coordinator: give me a job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimRequest {
    /// Worker id (unique per worker process; see [`check_id`]).
    pub worker_id: String,
}

impl Request for ClaimRequest {
    fn check(&self) -> Result<(), FieldError> {
        check_id("worker_id", &self.worker_id)
    }
}

/// Coordinator → worker: the answer to a claim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ClaimReply {
    /// A leased job.
    Job {
        /// The job.
        job: Job,
        /// Lease to quote in every request about the job.
        lease_id: LeaseId,
        /// Lease deadline, Unix milliseconds; heartbeats extend it.
        deadline_unix_ms: u64,
    },
    /// Nothing to do right now (all pending jobs are leased); ask again later.
    NoneYet,
    /// The run is complete.
    Finished,
    /// The request was refused.
    Refused {
        /// Why.
        reason: String,
    },
}

/// Worker → coordinator: a job's shard is on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommitRequest {
    /// Worker id.
    pub worker_id: String,
    /// Job id.
    pub job_id: String,
    /// Lease from the claim.
    pub lease_id: LeaseId,
    /// Shard path, relative to the run's output location.
    pub shard_path: String,
    /// sha256 of the shard file, hex.
    pub shard_sha256: String,
    /// Rows in the shard.
    pub rows: u64,
}

impl Request for CommitRequest {
    fn check(&self) -> Result<(), FieldError> {
        check_id("worker_id", &self.worker_id)?;
        check_id("job_id", &self.job_id)?;
        check_text("shard_path", &self.shard_path, MAX_PATH_BYTES)?;
        check_sha256("shard_sha256", &self.shard_sha256)
    }
}

/// Coordinator → worker: the commit's outcome (sent only after the ledger recorded it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum CommitReply {
    /// Recorded (or already recorded: commits are idempotent).
    Committed,
    /// Refused; the job stays or goes back in the queue.
    Refused {
        /// Why.
        reason: String,
    },
}

/// Worker → coordinator: I am still working on this lease.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatRequest {
    /// Worker id.
    pub worker_id: String,
    /// Lease from the claim.
    pub lease_id: LeaseId,
}

impl Request for HeartbeatRequest {
    fn check(&self) -> Result<(), FieldError> {
        check_id("worker_id", &self.worker_id)
    }
}

/// Worker → coordinator: I give this lease back; the job goes back in the queue now instead of
/// when the lease would run out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReleaseRequest {
    /// Worker id.
    pub worker_id: String,
    /// Job id.
    pub job_id: String,
    /// Lease from the claim.
    pub lease_id: LeaseId,
    /// Whether the job itself is to blame (its stages kept crashing on it here): the lease
    /// counts toward the job's lease limit. Otherwise (the worker gives up for its own reasons)
    /// the lease is not counted.
    pub charged: bool,
    /// Why, for the coordinator's log.
    pub reason: String,
}

impl Request for ReleaseRequest {
    fn check(&self) -> Result<(), FieldError> {
        check_id("worker_id", &self.worker_id)?;
        check_id("job_id", &self.job_id)?;
        check_text("reason", &self.reason, MAX_REASON_BYTES)
    }
}

/// Coordinator → worker: the answer to a release.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ReleaseReply {
    /// The job is back in the queue.
    Released,
    /// This worker does not hold that lease of that job (expired, re-leased, committed, or never
    /// its own): nothing changed.
    NotHeld,
    /// The request was malformed.
    Refused {
        /// Why.
        reason: String,
    },
}

/// Coordinator → worker: the answer to a heartbeat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum HeartbeatReply {
    /// The lease is held until the new deadline.
    Held {
        /// New deadline, Unix milliseconds.
        deadline_unix_ms: u64,
    },
    /// The lease is gone (expired and handed out again, or the job is committed): stop working
    /// on it.
    Lost,
    /// The request was refused.
    Refused {
        /// Why.
        reason: String,
    },
}

/// Coordinator → anyone: progress of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusReply {
    /// Run id.
    pub run_id: String,
    /// Jobs in the run.
    pub jobs_total: u64,
    /// Jobs pending.
    pub jobs_pending: u64,
    /// Jobs leased.
    pub jobs_leased: u64,
    /// Jobs committed.
    pub jobs_committed: u64,
    /// Jobs given up: leased the coordinator's maximum number of times without a commit.
    #[serde(default)]
    pub jobs_given_up: u64,
    /// Aggregated statistics per (hand, mode, scale bin).
    pub stats: Vec<StatsRow>,
    /// Attempts the whole run budgets (every job's scenes × budget per scene).
    pub attempts_budgeted: u64,
    /// Attempts committed per second over the last [`StatusReply::rate_window_s`] seconds (0
    /// before the second commit this coordinator saw).
    pub attempts_per_s: f64,
    /// The window of `attempts_per_s`, seconds (shorter while the coordinator is young).
    pub rate_window_s: f64,
    /// When this coordinator process started serving, Unix milliseconds.
    pub serving_since_unix_ms: u64,
    /// The workers whose liveliness token the coordinator sees, and any that hold a lease.
    pub workers: Vec<WorkerStatus>,
}

impl StatusReply {
    /// Whether every job is committed or given up.
    pub fn finished(&self) -> bool {
        self.jobs_committed + self.jobs_given_up >= self.jobs_total
    }

    /// Seconds until the budgeted attempts are done at the recent rate (None without a rate).
    pub fn eta_s(&self) -> Option<f64> {
        let done: u64 = self.stats.iter().map(|s| s.attempts).sum();
        let left = self.attempts_budgeted.saturating_sub(done);
        (self.attempts_per_s > 0.0).then(|| left as f64 / self.attempts_per_s)
    }
}

/// One worker as the coordinator sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkerStatus {
    /// Worker id.
    pub worker_id: String,
    /// Whether its liveliness token is present (its Zenoh session is up).
    pub alive: bool,
    /// Jobs it holds a lease on.
    pub jobs_held: u64,
    /// Its last claim, heartbeat or commit this coordinator answered, Unix milliseconds (0: none
    /// since this coordinator started).
    pub last_seen_unix_ms: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelopes_round_trip() {
        let msg = Envelope::new(ClaimRequest { worker_id: "w1".into() });
        let bytes = serde_json::to_vec(&msg).expect("serialize");
        let back: ClaimRequest = decode_envelope(&bytes, "claim").expect("decode");
        assert_eq!(back.worker_id, "w1");
        let reply = Envelope::new(ClaimReply::NoneYet);
        let text = serde_json::to_string(&reply).expect("serialize");
        assert_eq!(text, format!(r#"{{"schema_version":{SCHEMA_VERSION},"body":{{"kind":"none-yet"}}}}"#));
    }

    #[test]
    fn another_version_is_refused_with_both_versions_named() {
        let bytes = br#"{"schema_version":99,"body":{"worker_id":"w"}}"#;
        let err = decode_envelope::<ClaimRequest>(bytes, "claim").expect_err("v99");
        let text = err.to_string();
        assert!(text.contains("v99") && text.contains(&format!("v{SCHEMA_VERSION}")), "{text}");
    }

    #[test]
    fn lease_ids_round_trip_as_32_hex_digits_and_nothing_else_decodes() {
        let id = LeaseId([0xab; 16]);
        let text = serde_json::to_string(&id).expect("serialize");
        assert_eq!(text, format!("\"{}\"", "ab".repeat(16)));
        assert_eq!(serde_json::from_str::<LeaseId>(&text).expect("decode"), id);
        for bad in
            ["\"ab\"", "1", "\"ABABABABABABABABABABABABABABABAB\"", "\"zzabababababababababababababababab\""]
        {
            assert!(serde_json::from_str::<LeaseId>(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn out_of_bounds_fields_and_long_messages_are_refused_by_name() {
        let v = SCHEMA_VERSION;
        let long = "w".repeat(MAX_ID_CHARS + 1);
        for (id, problem) in
            [("", "empty"), (long.as_str(), "more than"), ("w 1", "holds ' '"), ("w\n", "holds")]
        {
            let bytes =
                serde_json::to_vec(&Envelope::new(ClaimRequest { worker_id: id.into() })).expect("json");
            let err = decode_request::<ClaimRequest>(&bytes, "claim").expect_err(id).to_string();
            assert!(err.contains("worker_id") && err.contains(problem), "{err}");
        }
        let huge =
            format!(r#"{{"schema_version":{v},"body":{{"worker_id":"{}"}}}}"#, "w".repeat(MAX_MESSAGE_BYTES));
        let err = decode_request::<ClaimRequest>(huge.as_bytes(), "claim").expect_err("huge");
        assert!(matches!(err, ControlError::TooLarge { .. }), "{err}");
        assert!(
            decode_request::<()>(format!(r#"{{"schema_version":{v},"body":null}}"#).as_bytes(), "info")
                .is_ok()
        );
    }

    #[test]
    fn garbage_and_unknown_fields_are_malformed() {
        let v = SCHEMA_VERSION;
        for bytes in [
            b"\xff\x00garbage".to_vec(),
            format!(r#"{{"schema_version":{v}}}"#).into_bytes(),
            format!(r#"{{"schema_version":{v},"body":{{"worker_id":"w","extra":1}}}}"#).into_bytes(),
        ] {
            let err = decode_envelope::<ClaimRequest>(&bytes, "claim").expect_err("bad input");
            assert!(matches!(err, ControlError::Malformed { .. }), "{err}");
        }
    }
}
