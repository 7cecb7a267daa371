//! Every type that crosses a process or file boundary in the HUGS factory: scenes, jobs, grasp and
//! stats rows, control messages, shared-memory payloads, and their Arrow schemas.
//!
//! This crate holds no science and no I/O. A change to any type here is a change to a file format or
//! a wire protocol: the Arrow schemas are pinned by snapshot tests (`schemas/snapshots/`), and the
//! control plane carries [`SCHEMA_VERSION`].

mod control;
mod grasp;
mod mode;
mod scene;
mod shm;
mod stats;

pub use control::{
    ClaimReply, ClaimRequest, CommitReply, CommitRequest, ControlError, Envelope, FieldError, HeartbeatReply,
    HeartbeatRequest, Job, LeaseId, MAX_ID_CHARS, MAX_MESSAGE_BYTES, MAX_PATH_BYTES, MAX_REASON_BYTES,
    ReleaseReply, ReleaseRequest, Request, RunInfo, StatusReply, WorkerStatus, check_id, decode_envelope,
    decode_request,
};
pub use grasp::{
    CPU_COLUMNS, FailureReason, GraspRow, GraspSchemaError, HandPose, grasp_schema, hand_column,
};
pub use mode::{ContactMode, PriorMethod};
pub use scene::{
    SCALE_HALF_DIAGONALS, SceneRow, SceneSchemaError, SolidInfo, scene_schema, scenes_from_batch,
    scenes_to_batch,
};
pub use shm::{
    AttemptSeed, GraspPayload, JobDone, JobTicket, MAX_ATTEMPTS_PER_BATCH, MAX_JOB_ID, MAX_JOINTS,
    MAX_SCENES_PER_JOB, PayloadError, ShmBatch, StageReady, TicketKind,
};
pub use stats::{StatsRow, stats_schema, stats_to_batch};

/// Version of every file layout and wire message defined here. Bump it on any incompatible change;
/// peers with another version are refused with both versions named.
pub const SCHEMA_VERSION: u32 = 8;

/// Versions whose files (grasps, scene catalogs) this build reads: the file layouts did not
/// change from v2 to v5, and v6 only added columns that readers take as empty when missing (v3 added the learned prior to the control plane's `RunInfo`; v4 made
/// lease ids random and left the statistics out of commits; v5 added the run's progress to the
/// status reply and lets a catalog name its meshes relative to its own folder; v6 added the object's
/// solid to the catalog: its convex pieces' source, count, volume ratio and Hausdorff distance; v7
/// added each attempt's CPU seconds per stage to the grasp rows and the statistics, 0 when missing;
/// v8 names the hand with its side in the grasp rows' and statistics' `hand`, `shadow-right` where
/// earlier files say `shadow`).
pub const READABLE_FILE_VERSIONS: [u32; 7] = [2, 3, 4, 5, 6, 7, 8];

/// Checks the value of the `hugs.schema_version` key of a file's Arrow metadata, if it has one,
/// against [`READABLE_FILE_VERSIONS`]; the error says both versions.
pub fn check_file_version(version: Option<&String>) -> Result<(), FileVersionError> {
    match version {
        Some(v) if !READABLE_FILE_VERSIONS.iter().any(|r| v == &r.to_string()) => {
            Err(FileVersionError { found: v.clone() })
        }
        _ => Ok(()),
    }
}

/// A file written with a schema version this build does not read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("written with schema version {found}; this build reads versions {READABLE_FILE_VERSIONS:?}")]
pub struct FileVersionError {
    /// The version the file names.
    pub found: String,
}

/// Floating-point type of all geometry, poses and energies.
pub type Real = f64;

/// CPU seconds the calling thread has run so far (`CLOCK_THREAD_CPUTIME_ID`): the clock each stage
/// reads the CPU cost it records in a grasp row from (`prior_cpu_s`, `optimize_cpu_s`,
/// `filter_cpu_s`) and the sink the cost of a shard.
pub fn thread_cpu_seconds() -> Real {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as Real + t.tv_nsec as Real * 1e-9
}

/// Renders an Arrow schema as stable text, one field per line (used by the snapshot tests and
/// handy for humans comparing files).
pub fn schema_to_text(schema: &arrow_schema::Schema) -> String {
    let mut out = String::new();
    for f in schema.fields() {
        out.push_str(&format!(
            "{}: {}{}\n",
            f.name(),
            f.data_type(),
            if f.is_nullable() { " (nullable)" } else { "" }
        ));
    }
    let mut meta: Vec<_> = schema.metadata().iter().collect();
    meta.sort();
    for (k, v) in meta {
        out.push_str(&format!("# {k} = {v}\n"));
    }
    out
}

/// The name an output file is written under before the rename that publishes it: beside
/// `path`, hidden (a leading `.`, which pyarrow's dataset reader skips and a DuckDB glob
/// `*.parquet` does not match, so a writer killed half-way leaves nothing a reader picks up),
/// and unique to this process and moment (two writers of one job never share a file).
pub fn temporary_path(path: &std::path::Path) -> std::path::PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}-{nanos}", std::process::id()))
}

/// Whether a file name is one [`temporary_path`] makes (or an older build made:
/// `<name>.parquet.tmp-<pid>[-<nanos>]`).
pub fn is_temporary_name(name: &str) -> bool {
    (name.starts_with('.') && name.contains(".tmp-")) || name.contains(".parquet.tmp-")
}
