//! Grasp files (Parquet): zstd, row groups of 65,536, written under a temporary name, fsynced
//! and renamed into place. The file metadata makes a file self-describing, so that the filter
//! and the exporter need nothing but the file:
//!
//! | key | value |
//! | --- | --- |
//! | `joint_names_right`, `joint_names_left` | JSON array of the hand's joint names (qpos order) |
//! | `hugs.hands` | JSON object `{"right": <hand>, "left": <hand>}`: a shipped hand name or a config path |
//! | `hugs.scenes` | JSON array of the scene rows the grasps refer to (mesh path, pose, scale, mass) |

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use hugs_schemas::{GraspRow, GraspSchemaError, SceneRow, grasp_schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

/// What a grasp file says about its rows besides the rows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraspFileMeta {
    /// Joint names per side (`right`, `left`).
    pub joint_names: BTreeMap<String, Vec<String>>,
    /// Hand per side: a shipped hand name (`shadow-right`) or a hand config path.
    pub hands: BTreeMap<String, String>,
    /// The scenes the rows refer to.
    pub scenes: Vec<SceneRow>,
}

/// Error reading a grasp file.
#[derive(Debug, thiserror::Error)]
pub enum GraspFileError {
    /// The file cannot be opened.
    #[error("{path}: {source}")]
    Io {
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
    /// The file is Parquet but not a grasp file of this schema.
    #[error("{path}: {message}")]
    Schema {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
}

/// Writes `rows` with `meta` to `path` atomically.
pub fn write_grasps(path: &Path, rows: &[GraspRow], meta: &GraspFileMeta) -> std::io::Result<()> {
    let io = |e: parquet::errors::ParquetError| std::io::Error::other(format!("{}: {e}", path.display()));
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    let mut schema = grasp_schema();
    for (side, names) in &meta.joint_names {
        schema.metadata.insert(format!("joint_names_{side}"), json(names)?);
    }
    schema.metadata.insert("hugs.hands".to_string(), json(&meta.hands)?);
    schema.metadata.insert("hugs.scenes".to_string(), json(&meta.scenes)?);
    let schema = Arc::new(schema);
    // A hidden name of this process's own: two writers of one job (a re-leased job on a shared
    // file system) never write into each other's file, and readers of the directory never see a
    // half-written one; the rename is the atomic step.
    let tmp = hugs_schemas::temporary_path(path);
    let file = File::create(&tmp)?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_max_row_group_row_count(Some(65_536))
        .build();
    let mut w = ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(io)?;
    for chunk in rows.chunks(65_536) {
        let batch = GraspRow::to_batch(chunk);
        let batch = batch.with_schema(schema.clone()).map_err(|e| std::io::Error::other(e.to_string()))?;
        w.write(&batch).map_err(io)?;
    }
    let file = w.into_inner().map_err(io)?;
    file.sync_all()?;
    std::fs::rename(&tmp, path)?;
    // The rename itself is durable only once the directory is.
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        File::open(parent)?.sync_all()?;
    }
    Ok(())
}

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> GraspFileError + '_ {
    move |e| GraspFileError::Parquet { path: path.to_owned(), message: e.to_string() }
}

/// Opens a grasp file for reading: readable Parquet, marked as a grasp table, and not of another
/// schema version when it names one.
fn open_grasp_file(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>, GraspFileError> {
    let file = File::open(path).map_err(|source| GraspFileError::Io { path: path.to_owned(), source })?;
    let schema_err = |message: String| GraspFileError::Schema { path: path.to_owned(), message };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet_err(path))?;
    let md = builder.schema().metadata();
    if md.get("hugs.table").map(String::as_str) != Some("grasps") {
        return Err(schema_err("not a grasp file (the metadata key `hugs.table` is not `grasps`)".into()));
    }
    hugs_schemas::check_file_version(md.get("hugs.schema_version")).map_err(schema_err)?;
    Ok(builder)
}

/// What a shard holds, as checked without decoding its rows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShardSummary {
    /// Rows in the file.
    pub rows: u64,
    /// The distinct job ids of its rows.
    pub job_ids: std::collections::BTreeSet<String>,
}

/// Checks a grasp file cheaply: it is Parquet, a grasp file of this schema version with the
/// grasp columns, and returns its row count and the job ids of its rows (only that column is
/// decoded). A truncated or corrupt file is an error.
pub fn inspect_grasps(path: &Path) -> Result<ShardSummary, GraspFileError> {
    let parquet = parquet_err(path);
    let schema_err = |message: String| GraspFileError::Schema { path: path.to_owned(), message };
    let builder = open_grasp_file(path)?;
    if !builder.schema().metadata().contains_key("hugs.schema_version") {
        return Err(schema_err(format!("not written with grasp schema v{}", hugs_schemas::SCHEMA_VERSION)));
    }
    let expected = grasp_schema();
    for field in expected.fields() {
        match builder.schema().field_with_name(field.name()) {
            Ok(f) if f.data_type() == field.data_type() => {}
            _ => return Err(schema_err(format!("column `{}` is missing or has another type", field.name()))),
        }
    }
    let rows = builder.metadata().file_metadata().num_rows() as u64;
    let index = builder.schema().index_of("job_id").map_err(|e| schema_err(e.to_string()))?;
    let mask = parquet::arrow::ProjectionMask::roots(builder.parquet_schema(), [index]);
    let reader = builder.with_projection(mask).with_batch_size(65_536).build().map_err(parquet)?;
    let mut job_ids = std::collections::BTreeSet::new();
    let mut seen = 0u64;
    for batch in reader {
        let batch =
            batch.map_err(|e| GraspFileError::Parquet { path: path.to_owned(), message: e.to_string() })?;
        let col = batch
            .column(0)
            .as_any()
            .downcast_ref::<arrow::array::StringArray>()
            .ok_or_else(|| schema_err("column `job_id` is not text".into()))?;
        seen += arrow::array::Array::len(col) as u64;
        for v in col.iter().flatten() {
            if !job_ids.contains(v) {
                job_ids.insert(v.to_string());
            }
        }
    }
    if seen != rows {
        return Err(schema_err(format!("the footer says {rows} rows, the file holds {seen}")));
    }
    Ok(ShardSummary { rows, job_ids })
}

/// Reads a grasp file: every row and the metadata.
pub fn read_grasps(path: &Path) -> Result<(Vec<GraspRow>, GraspFileMeta), GraspFileError> {
    let parquet = parquet_err(path);
    let schema_err = |message: String| GraspFileError::Schema { path: path.to_owned(), message };
    let builder = open_grasp_file(path)?;
    let md = builder.schema().metadata().clone();
    let mut meta = GraspFileMeta::default();
    for side in ["right", "left"] {
        if let Some(v) = md.get(&format!("joint_names_{side}")) {
            let names = serde_json::from_str(v).map_err(|e| {
                schema_err(format!("metadata joint_names_{side} is not a JSON list of names: {e}"))
            })?;
            meta.joint_names.insert(side.to_string(), names);
        }
    }
    if let Some(v) = md.get("hugs.hands") {
        meta.hands = serde_json::from_str(v).map_err(|e| schema_err(format!("metadata hugs.hands: {e}")))?;
    }
    if let Some(v) = md.get("hugs.scenes") {
        meta.scenes =
            serde_json::from_str(v).map_err(|e| schema_err(format!("metadata hugs.scenes: {e}")))?;
    }
    let reader = builder.with_batch_size(8192).build().map_err(parquet)?;
    let mut rows = Vec::new();
    for batch in reader {
        let batch =
            batch.map_err(|e| GraspFileError::Parquet { path: path.to_owned(), message: e.to_string() })?;
        let offset = rows.len();
        let part = GraspRow::from_batch(&batch).map_err(|e| match e {
            GraspSchemaError::Value { column, row, message } => {
                schema_err(format!("column `{column}`, row {}: {message}", offset + row))
            }
            other => schema_err(other.to_string()),
        })?;
        rows.extend(part);
    }
    Ok((rows, meta))
}

fn json<T: serde::Serialize>(value: &T) -> std::io::Result<String> {
    serde_json::to_string(value).map_err(std::io::Error::other)
}
