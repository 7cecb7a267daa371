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
use std::path::Path;
use std::sync::Arc;

use hugs_schemas::{GraspRow, GraspSchemaError, SceneRow, grasp_schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::{FileError, ROW_GROUP};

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

/// Writes `rows` with `meta` to `path` atomically.
pub fn write_grasps(path: &Path, rows: &[GraspRow], meta: &GraspFileMeta) -> Result<(), FileError> {
    let mut schema = grasp_schema();
    for (side, names) in &meta.joint_names {
        schema.metadata.insert(format!("joint_names_{side}"), json(names));
    }
    schema.metadata.insert("hugs.hands".to_string(), json(&meta.hands));
    schema.metadata.insert("hugs.scenes".to_string(), json(&meta.scenes));
    let schema = Arc::new(schema);
    let batches = rows.chunks(ROW_GROUP).map(|chunk| {
        GraspRow::to_batch(chunk)
            .with_schema(schema.clone())
            .map_err(|e| FileError::Schema { path: path.to_owned(), message: e.to_string() })
    });
    crate::write_parquet(path, schema.clone(), batches)
}

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> FileError + '_ {
    move |e| FileError::Parquet { path: path.to_owned(), message: e.to_string() }
}

/// Opens a grasp file for reading: readable Parquet, marked as a grasp table, and not of another
/// schema version when it names one.
fn open_grasp_file(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>, FileError> {
    let file = File::open(path).map_err(|source| FileError::Io { path: path.to_owned(), source })?;
    let schema_err = |message: String| FileError::Schema { path: path.to_owned(), message };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet_err(path))?;
    let md = builder.schema().metadata();
    if md.get("hugs.table").map(String::as_str) != Some("grasps") {
        return Err(schema_err("not a grasp file (the metadata key `hugs.table` is not `grasps`)".into()));
    }
    hugs_schemas::check_file_version(md.get("hugs.schema_version")).map_err(|e| schema_err(e.to_string()))?;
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
pub fn inspect_grasps(path: &Path) -> Result<ShardSummary, FileError> {
    let parquet = parquet_err(path);
    let schema_err = |message: String| FileError::Schema { path: path.to_owned(), message };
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
            batch.map_err(|e| FileError::Parquet { path: path.to_owned(), message: e.to_string() })?;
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
pub fn read_grasps(path: &Path) -> Result<(Vec<GraspRow>, GraspFileMeta), FileError> {
    let parquet = parquet_err(path);
    let schema_err = |message: String| FileError::Schema { path: path.to_owned(), message };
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
            batch.map_err(|e| FileError::Parquet { path: path.to_owned(), message: e.to_string() })?;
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

fn json<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("names, hand references and scene rows serialize")
}
