use serde::{Deserialize, Serialize};

use crate::{ContactMode, PriorMethod, SCHEMA_VERSION, StatsRow};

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
    /// Worker id (unique per worker process).
    pub worker_id: String,
}

/// Coordinator → worker: the answer to a claim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ClaimReply {
    /// A leased job.
    Job {
        /// The job.
        job: Job,
        /// Lease id to quote in the commit.
        lease_id: u64,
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
    /// Lease id from the claim.
    pub lease_id: u64,
    /// Shard path, relative to the run's output location.
    pub shard_path: String,
    /// sha256 of the shard file, hex.
    pub shard_sha256: String,
    /// Rows in the shard.
    pub rows: u64,
    /// Per (mode, scale bin) statistics of the job.
    pub stats: Vec<StatsRow>,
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
    /// Lease id from the claim.
    pub lease_id: u64,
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
    /// Lease id from the claim.
    pub lease_id: u64,
    /// Whether the job itself is to blame (its stages kept crashing on it here): the lease
    /// counts toward the job's lease limit. Otherwise (the worker gives up for its own reasons)
    /// the lease is not counted.
    pub charged: bool,
    /// Why, for the coordinator's log.
    pub reason: String,
}

/// Coordinator → worker: the answer to a release.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ReleaseReply {
    /// The job is back in the queue.
    Released,
    /// This worker did not hold that lease (expired, re-leased or committed): nothing changed.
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
