//! The run directory's files of the HUGS factory, and reading a run back.
//!
//! A run directory holds `scenes.parquet` (the catalog, [`write_catalog`] / [`read_catalog`]),
//! `grasps/part-<job>.parquet` (one shard per job, [`write_grasps`] / [`read_grasps`], checked
//! cheaply with [`inspect_grasps`]; a worker writes it under `staging/`, named by its lease, and
//! the coordinator puts it in place once the commit is recorded: [`RunDir::promote`]) and
//! `stats/{jobs,summary}.parquet` ([`write_stats`], from [`job_stats`] and [`aggregate`]). Every file is written under a hidden temporary name, fsynced
//! and renamed into place, so a reader never sees half a file. [`RunDir`] names the paths of a
//! run directory and lists its shards.
//!
//! ```no_run
//! # fn main() -> Result<(), hugs_dataset::FileError> {
//! let run = hugs_dataset::RunDir::new("out/run");
//! let scenes = hugs_dataset::read_catalog(&run.catalog())?;
//! for shard in run.shards()? {
//!     let (rows, _meta) = hugs_dataset::read_grasps(&shard)?;
//!     println!("{}: {} rows", shard.display(), rows.len());
//! }
//! # let _ = scenes; Ok(()) }
//! ```

use std::path::{Path, PathBuf};

mod catalog;
mod grasps;
mod npy;
mod pickle;
mod stats;
pub mod store;

pub use catalog::{read_catalog, read_catalog_skipped, write_catalog, write_catalog_noting};
pub use grasps::{
    Attempt, GraspFileMeta, ShardAttempts, ShardSummary, inspect_grasps, read_attempts, read_grasps,
    write_grasps, write_shard,
};
pub use npy::{NpyValue, read_npy_dict, write_npy_dict};
pub use stats::{aggregate, bin_um, first_component_ratio, job_stats, write_stats};
pub use store::{Location, Store, StoreError};

/// What can go wrong with a file of a run directory; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file (or the folder) cannot be opened or listed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file cannot be written, synced or renamed into place.
    #[error("{path}: cannot write: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not (or no longer) valid Parquet: truncated, overwritten, not Parquet.
    #[error("{path}: not a readable Parquet file (truncated or corrupt?): {message}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The reader's message.
        message: String,
    },
    /// The file is not a NumPy record (an `.npy` file holding one dict) this reader takes.
    #[error("{path}: not a NumPy dict record: {message}")]
    Record {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The file is Parquet but not a file of this kind and schema version.
    #[error("{path}: {message}")]
    Schema {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
}

impl FileError {
    /// What is wrong, without the file's path (for a peer that must not learn the host's paths).
    pub fn cause(&self) -> String {
        match self {
            FileError::Io { source, .. } => source.to_string(),
            FileError::Write { source, .. } => format!("cannot write: {source}"),
            FileError::Parquet { message, .. } => {
                format!("not a readable Parquet file (truncated or corrupt?): {message}")
            }
            FileError::Schema { message, .. } | FileError::Record { message, .. } => message.clone(),
        }
    }
}

/// The paths of a run directory.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run directory at `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The directory itself.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `scenes.parquet`, the run's catalog.
    pub fn catalog(&self) -> PathBuf {
        self.root.join("scenes.parquet")
    }

    /// `grasps/`, the shards' folder.
    pub fn grasps_dir(&self) -> PathBuf {
        self.root.join("grasps")
    }

    /// `stats/`, the statistics' folder.
    pub fn stats_dir(&self) -> PathBuf {
        self.root.join("stats")
    }

    /// A job's shard, relative to the run directory: `grasps/part-<job>.parquet`.
    pub fn shard_rel(job_id: &str) -> String {
        format!("grasps/part-{job_id}.parquet")
    }

    /// `staging/`, where workers write shards before they commit them.
    pub fn staging_dir(&self) -> PathBuf {
        self.root.join("staging")
    }

    /// Where the holder of `lease` writes the job's shard, relative to the run directory:
    /// `staging/part-<job>.<lease>.parquet`. Only the coordinator puts a shard under `grasps/`
    /// ([`RunDir::promote`]), and only one whose commit the ledger recorded, so a worker that
    /// lost its lease (its link cut, then back) can never replace a committed shard.
    pub fn staging_rel(job_id: &str, lease: &hugs_schemas::LeaseId) -> String {
        format!("staging/part-{job_id}.{lease}.parquet")
    }

    /// Puts the staged shard `staging_rel` in place as `shard_rel` (both relative to the run
    /// directory), replacing what is there, atomically: a hard link (a copy where the file system
    /// has none) under a hidden temporary name, renamed into place. Durable once the folder is
    /// fsynced ([`RunDir::sync_grasps`], once for a batch of them). The staged name stays until
    /// [`RunDir::clear_staging`], so a retried commit of the same lease finds its file again.
    pub fn promote(&self, staging_rel: &str, shard_rel: &str) -> std::io::Result<()> {
        let (from, to) = (self.root.join(staging_rel), self.root.join(shard_rel));
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let tmp = hugs_schemas::temporary_path(&to);
        if std::fs::hard_link(&from, &tmp).is_err() {
            std::fs::copy(&from, &tmp)?;
            std::fs::File::open(&tmp)?.sync_all()?;
        }
        if let Err(e) = std::fs::rename(&tmp, &to) {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
        Ok(())
    }

    /// Makes the renames into `grasps/` durable: fsyncs the folder.
    pub fn sync_grasps(&self) -> std::io::Result<()> {
        std::fs::File::open(self.grasps_dir())?.sync_all()
    }

    /// `finished`: written when the run is finished (every job committed or given up, the
    /// statistics written); a worker that cannot reach the coordinator any more reads it and
    /// leaves.
    pub fn finished_marker(&self) -> PathBuf {
        self.root.join(FINISHED)
    }

    /// Writes or removes [`RunDir::finished_marker`].
    pub fn set_finished(&self, finished: bool) -> std::io::Result<()> {
        let path = self.finished_marker();
        if finished {
            std::fs::write(&path, b"finished\n")
        } else {
            match std::fs::remove_file(&path) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
                _ => Ok(()),
            }
        }
    }

    /// Removes `staging/` (at the end of a run: every commit is recorded, every late shard
    /// refused).
    pub fn clear_staging(&self) -> std::io::Result<()> {
        match std::fs::remove_dir_all(self.staging_dir()) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }

    /// The finished grasp shards (`grasps/*.parquet`; hidden temporaries are not listed),
    /// sorted by name.
    pub fn shards(&self) -> Result<Vec<PathBuf>, FileError> {
        let dir = self.grasps_dir();
        let entries =
            std::fs::read_dir(&dir).map_err(|source| FileError::Io { path: dir.clone(), source })?;
        let mut shards = Vec::new();
        for entry in entries {
            let path = entry.map_err(|source| FileError::Io { path: dir.clone(), source })?.path();
            let hidden = path.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.'));
            if !hidden && path.extension().is_some_and(|x| x == "parquet") {
                shards.push(path);
            }
        }
        shards.sort();
        Ok(shards)
    }
}

/// The name of the marker of a finished run ([`RunDir::finished_marker`]; the object of that name
/// below a bucket run's prefix).
pub const FINISHED: &str = "finished";

/// Rows per row group of every file written here.
pub(crate) const ROW_GROUP: usize = 65_536;

/// Writes `batches` of `schema` to `path` atomically: zstd, row groups of at most [`ROW_GROUP`]
/// rows, under a hidden name of this process's own ([`hugs_schemas::temporary_path`]: two
/// writers of one job, a re-leased job on a shared file system, never write into each other's
/// file, and readers of the folder never see a half-written one), fsynced, renamed into place,
/// and the folder fsynced (the rename is durable only once the folder is).
pub(crate) fn write_parquet(
    path: &Path,
    schema: std::sync::Arc<arrow_schema::Schema>,
    batches: impl IntoIterator<Item = Result<arrow_array::RecordBatch, FileError>>,
) -> Result<(), FileError> {
    write_parquet_then(path, schema, batches, Vec::new)
}

/// [`write_parquet`], with footer metadata `footer` computes once every batch is written (what the
/// writing cost, say).
pub(crate) fn write_parquet_then(
    path: &Path,
    schema: std::sync::Arc<arrow_schema::Schema>,
    batches: impl IntoIterator<Item = Result<arrow_array::RecordBatch, FileError>>,
    footer: impl FnOnce() -> Vec<(String, String)>,
) -> Result<(), FileError> {
    use parquet::arrow::ArrowWriter;
    use parquet::basic::{Compression, ZstdLevel};
    use parquet::file::properties::WriterProperties;
    let write = |source: std::io::Error| FileError::Write { path: path.to_owned(), source };
    let parquet = |e: parquet::errors::ParquetError| FileError::Parquet {
        path: path.to_owned(),
        message: e.to_string(),
    };
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(write)?;
    }
    let tmp = hugs_schemas::temporary_path(path);
    let file = std::fs::File::create(&tmp).map_err(write)?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_max_row_group_row_count(Some(ROW_GROUP))
        .build();
    let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(parquet)?;
    for batch in batches {
        w.write(&batch?).map_err(parquet)?;
    }
    // The last row group encoded first (as closing would), so that the footer's figures see it.
    w.flush().map_err(parquet)?;
    for (key, value) in footer() {
        w.append_key_value_metadata(parquet::file::metadata::KeyValue::new(key, value));
    }
    w.into_inner().map_err(parquet)?.sync_all().map_err(write)?;
    std::fs::rename(&tmp, path).map_err(write)?;
    sync_parent(path).map_err(write)
}

/// sha256 of a file, hex.
pub fn sha256_file(path: &Path) -> std::io::Result<String> {
    use sha2::{Digest, Sha256};
    let mut f = std::fs::File::open(path)?;
    let mut h = Sha256::new();
    std::io::copy(&mut f, &mut h)?;
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// sha256 of bytes in memory, lowercase hex (as [`sha256_file`] of a file holding them).
pub fn sha256_bytes(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Makes a rename into `path`'s folder durable: fsyncs the folder.
pub(crate) fn sync_parent(path: &Path) -> std::io::Result<()> {
    match path.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(parent) => std::fs::File::open(parent)?.sync_all(),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hugs_schemas::{ContactMode, GraspRow, PriorMethod};

    #[test]
    fn a_run_directory_lists_its_finished_shards_and_reads_them_back() {
        let dir = tempfile::tempdir().expect("tempdir");
        let run = RunDir::new(dir.path());
        let rows: Vec<GraspRow> = (0..3)
            .map(|a| {
                GraspRow::new(
                    "r",
                    "job-1",
                    "w",
                    "s",
                    a,
                    7,
                    "shadow",
                    ContactMode::SingleTwo,
                    PriorMethod::HeurMulti,
                )
            })
            .collect();
        let mut rows = rows;
        rows[1].right = Some(hugs_schemas::HandPose {
            pregrasp_wrist: [0.0; 7],
            grasp_wrist: [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0],
            squeeze_wrist: [0.0; 7],
            pregrasp_qpos: vec![0.0; 2],
            grasp_qpos: vec![0.5, 0.6],
            squeeze_qpos: vec![0.0; 2],
        });
        rows[1].success = Some(true);
        let shard = run.grasps_dir().join("part-job-1.parquet");
        write_grasps(&shard, &rows, &GraspFileMeta::default()).expect("write");
        // A writer killed before its rename leaves a hidden file; readers do not see it.
        std::fs::write(run.grasps_dir().join(".part-job-2.parquet.tmp-1-2"), b"half").expect("tmp");
        assert_eq!(run.shards().expect("shards"), vec![shard.clone()]);
        let summary = inspect_grasps(&shard).expect("inspect");
        assert_eq!(summary.rows, 3);
        assert_eq!(summary.job_ids.into_iter().collect::<Vec<_>>(), vec!["job-1".to_string()]);
        let (back, _) = read_grasps(&shard).expect("read");
        assert_eq!(back, rows);
        // The attempts' columns alone decode to what the full rows say.
        let attempts =
            read_attempts(std::fs::read(&shard).expect("bytes"), &shard).expect("attempts").attempts;
        assert_eq!(attempts, rows.iter().map(Attempt::from).collect::<Vec<_>>());
        assert_eq!(attempts[1].pose, [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 0.5, 0.6]);
        // A file that is not a grasp shard says so, naming the file.
        let e = read_catalog(&shard).expect_err("not a catalog");
        assert!(matches!(e, FileError::Schema { .. }) && e.to_string().contains("part-job-1.parquet"), "{e}");
        let e = RunDir::new(dir.path().join("missing")).shards().expect_err("no grasps/");
        assert!(e.to_string().contains("missing"), "{e}");
    }
}
