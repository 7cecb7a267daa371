//! The control plane's transport: how the coordinator and the workers of a run talk over Zenoh.
//!
//! Every message is a JSON [`Envelope`] of a type in `hugs-schemas`, with the schema version,
//! sent as a Zenoh query on `hugs/<run>/<kind>` ([`key`]); the coordinator answers each query
//! with one reply. The kinds are `claim`, `commit`, `heartbeat`, `release`, `status` and `info`;
//! workers also hold a liveliness token on `hugs/<run>/workers/<worker id>`. [`ControlClient`]
//! is the workers' side; the coordinator's server is `hugs_coordinator::control::Server`.
//!
//! A session's Zenoh configuration is a file ([`load_config`]: `--zenoh-config`, or
//! `ZENOH_CONFIG`), or plain TCP on loopback in local mode ([`zenoh_config`]). [`secrets::init`]
//! writes a run's credentials and the files that use them: mutual TLS with the run's own CA and
//! access-control rules for the worker certificate; [`check_worker_tls`] checks a worker's
//! credentials against the coordinator before it joins.

pub mod secrets;
mod tls;

pub use tls::{CONFIG_ENV, TlsCheck, TlsError, all_tls, check_worker_tls, endpoints, load_config};

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use hugs_schemas::{
    ClaimReply, ClaimRequest, CommitReply, CommitRequest, ControlError, Envelope, HeartbeatReply,
    HeartbeatRequest, LeaseId, ReleaseReply, ReleaseRequest, RunInfo, StatusReply, decode_envelope,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use zenoh::Wait;

/// A Zenoh configuration could not be made or a session could not be opened.
#[derive(Debug, thiserror::Error)]
#[error("zenoh: {message}")]
pub struct ZenohError {
    /// Zenoh's message.
    pub message: String,
}

impl ZenohError {
    /// The error of a Zenoh call.
    pub fn of(e: impl std::fmt::Display) -> Self {
        Self { message: e.to_string() }
    }
}

/// What can go wrong in one request of a [`ControlClient`]; every variant names the key asked.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// Zenoh refused the query or answered with an error.
    #[error("{key}: zenoh: {message}")]
    Zenoh {
        /// The key.
        key: String,
        /// Zenoh's message.
        message: String,
    },
    /// The reply did not decode (another schema version, not JSON, a refusal of the request).
    #[error("{key}: {source}")]
    Reply {
        /// The key.
        key: String,
        /// What was wrong with it.
        source: ControlError,
    },
    /// The coordinator answered with an error: it refused the request (another schema version,
    /// a malformed message).
    #[error("{key}: refused by the coordinator: {reason}")]
    Refused {
        /// The key.
        key: String,
        /// The coordinator's reason.
        reason: String,
    },
    /// No coordinator answered.
    #[error("no reply on {key} within {timeout:?}: is the coordinator running and reachable?")]
    NoReply {
        /// The key.
        key: String,
        /// How long the query waited.
        timeout: Duration,
    },
}

/// A Zenoh configuration for the factory: peer mode, the given endpoints, multicast and gossip
/// scouting off (explicit endpoints only).
pub fn zenoh_config(listen: &[String], connect: &[String]) -> Result<zenoh::Config, ZenohError> {
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
    c.insert_json5("mode", r#""peer""#).map_err(ZenohError::of)?;
    c.insert_json5("listen/endpoints", &json(listen)).map_err(ZenohError::of)?;
    c.insert_json5("connect/endpoints", &json(connect)).map_err(ZenohError::of)?;
    c.insert_json5("scouting/multicast/enabled", "false").map_err(ZenohError::of)?;
    c.insert_json5("scouting/gossip/enabled", "false").map_err(ZenohError::of)?;
    Ok(c)
}

/// Checks a run id: it becomes a key chunk (`hugs/<run>/…`), so it is 1 to 64 ASCII letters,
/// digits, `-`, `_` and `.`.
pub fn check_run_id(run: &str) -> Result<(), String> {
    let ok = !run.is_empty()
        && run.len() <= 64
        && run.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(format!("run id `{run}` must be 1 to 64 ASCII letters, digits, `-`, `_` or `.`"))
    }
}

/// The key of a control message kind in run `run`.
pub fn key(run: &str, kind: &str) -> String {
    format!("hugs/{run}/{kind}")
}

/// The key prefix of the workers' liveliness tokens in run `run` (a worker's token is the prefix
/// followed by its id, [`worker_token`]).
pub fn workers_prefix(run: &str) -> String {
    format!("hugs/{run}/workers/")
}

/// The key of worker `worker`'s liveliness token in run `run`.
pub fn worker_token(run: &str, worker: &str) -> String {
    format!("{}{worker}", workers_prefix(run))
}

/// Unix time, milliseconds.
pub fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

/// A message in its [`Envelope`], as bytes on the wire.
pub fn encode<T: Serialize>(body: T) -> Vec<u8> {
    serde_json::to_vec(&Envelope::new(body)).expect("control messages serialize")
}

/// The workers' side of the control plane.
pub struct ControlClient {
    session: zenoh::Session,
    run_id: String,
    timeout: Duration,
}

impl ControlClient {
    /// A client of run `run_id` on `session`; queries wait up to `timeout` for the coordinator.
    pub fn new(session: zenoh::Session, run_id: &str, timeout: Duration) -> Self {
        Self { session, run_id: run_id.into(), timeout }
    }

    /// The session (for liveliness tokens).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Sends raw bytes to `kind` and returns the raw reply (for tests of bad input).
    pub fn raw(&self, kind: &str, bytes: Vec<u8>) -> Result<Vec<u8>, ClientError> {
        let key = key(&self.run_id, kind);
        let zenoh = |message: String| ClientError::Zenoh { key: key.clone(), message };
        let replies = self
            .session
            .get(&key)
            .payload(bytes)
            .timeout(self.timeout)
            .wait()
            .map_err(|e| zenoh(e.to_string()))?;
        match replies.recv() {
            Ok(reply) => match reply.result() {
                Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
                Err(e) => Err(ClientError::Refused {
                    key,
                    reason: e
                        .payload()
                        .try_to_string()
                        .map(|s| s.into_owned())
                        .unwrap_or_else(|_| "(not text)".into()),
                }),
            },
            Err(_) => Err(ClientError::NoReply { key, timeout: self.timeout }),
        }
    }

    fn call<Req: Serialize, Rep: DeserializeOwned>(
        &self,
        kind: &'static str,
        req: Req,
    ) -> Result<Rep, ClientError> {
        let bytes = self.raw(kind, encode(req))?;
        decode_envelope(&bytes, kind)
            .map_err(|source| ClientError::Reply { key: key(&self.run_id, kind), source })
    }

    /// Asks for a job.
    pub fn claim(&self, worker_id: &str) -> Result<ClaimReply, ClientError> {
        self.call("claim", ClaimRequest { worker_id: worker_id.into() })
    }

    /// Reports a job's shard; returns after the coordinator recorded (or refused) it.
    pub fn commit(&self, req: CommitRequest) -> Result<CommitReply, ClientError> {
        self.call("commit", req)
    }

    /// Extends a lease.
    pub fn heartbeat(&self, worker_id: &str, lease_id: LeaseId) -> Result<HeartbeatReply, ClientError> {
        self.call("heartbeat", HeartbeatRequest { worker_id: worker_id.into(), lease_id })
    }

    /// Gives a lease back (see [`ReleaseRequest`]).
    pub fn release(&self, req: ReleaseRequest) -> Result<ReleaseReply, ClientError> {
        self.call("release", req)
    }

    /// The run's settings and paths.
    pub fn info(&self) -> Result<RunInfo, ClientError> {
        self.call("info", ())
    }

    /// The run's progress.
    pub fn status(&self) -> Result<StatusReply, ClientError> {
        self.call("status", ())
    }
}
