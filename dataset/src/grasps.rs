//! Grasp files (Parquet): zstd, row groups of 65,536, written under a temporary name, fsynced
//! and renamed into place. The file metadata makes a file self-describing, so that the filter
//! and the exporter need nothing but the file:
//!
//! | key | value |
//! | --- | --- |
//! | `joint_names_right`, `joint_names_left` | JSON array of the hand's joint names (qpos order) |
//! | `hugs.hands` | JSON object `{"right": <hand>, "left": <hand>}`: a shipped hand name or a config path |
//! | `hugs.scenes` | JSON array of the scene rows the grasps refer to (mesh path, pose, scale, mass) |
//! | `hugs.sink_cpu_s` | the CPU seconds the worker's sink spent making the shard (shards only, v7) |

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{
    Array, BooleanArray, FixedSizeListArray, Float64Array, ListArray, StringArray, UInt32Array,
};
use hugs_schemas::{CPU_COLUMNS, ContactMode, GraspRow, GraspSchemaError, Real, SceneRow, grasp_schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::reader::ChunkReader;

use crate::{FileError, ROW_GROUP};

/// What a grasp file says about its rows besides the rows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraspFileMeta {
    /// Joint names per side (`right`, `left`).
    pub joint_names: BTreeMap<String, Vec<String>>,
    /// Hand per side: a shipped hand name (`shadow-right`) or a hand config path.
    pub hands: BTreeMap<String, String>,
    /// Per side, the hand's locked joints (Shadow's WRJ2 and WRJ1): the optimizer leaves them at
    /// their open value and the lift test removes them from the hand (or pins them there), so
    /// their qpos columns hold that value.
    pub locked_joints: BTreeMap<String, Vec<String>>,
    /// The scenes the rows refer to.
    pub scenes: Vec<SceneRow>,
}

/// Writes `rows` with `meta` to `path` atomically.
pub fn write_grasps(path: &Path, rows: &[GraspRow], meta: &GraspFileMeta) -> Result<(), FileError> {
    write_grasps_then(path, rows, meta, Vec::new)
}

fn write_grasps_then(
    path: &Path,
    rows: &[GraspRow],
    meta: &GraspFileMeta,
    footer: impl FnOnce() -> Vec<(String, String)>,
) -> Result<(), FileError> {
    let mut schema = grasp_schema();
    for (side, names) in &meta.joint_names {
        schema.metadata.insert(format!("joint_names_{side}"), json(names));
    }
    schema.metadata.insert("hugs.hands".to_string(), json(&meta.hands));
    schema.metadata.insert("hugs.locked_joints".to_string(), json(&meta.locked_joints));
    let scenes: Vec<SceneRow> = meta
        .scenes
        .iter()
        .map(|sc| SceneRow {
            mesh_path: crate::catalog::portable_mesh_path(path, &sc.mesh_path),
            ..sc.clone()
        })
        .collect();
    schema.metadata.insert("hugs.scenes".to_string(), json(&scenes));
    let schema = Arc::new(schema);
    let batches = rows.chunks(ROW_GROUP).map(|chunk| {
        GraspRow::to_batch(chunk)
            .with_schema(schema.clone())
            .map_err(|e| FileError::Schema { path: path.to_owned(), message: e.to_string() })
    });
    crate::write_parquet_then(path, schema.clone(), batches, footer)
}

/// The footer key of a shard's sink CPU seconds.
const SINK_CPU: &str = "hugs.sink_cpu_s";

/// Writes a worker's shard as [`write_grasps`] does, with the CPU seconds the sink spent on it:
/// `cost`, read once the rows are encoded, in the footer (`hugs.sink_cpu_s`).
pub fn write_shard(
    path: &Path,
    rows: &[GraspRow],
    meta: &GraspFileMeta,
    cost: impl FnOnce() -> Real,
) -> Result<(), FileError> {
    write_grasps_then(path, rows, meta, || vec![(SINK_CPU.to_string(), format!("{}", cost()))])
}

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> FileError + '_ {
    move |e| FileError::Parquet { path: path.to_owned(), message: e.to_string() }
}

/// Opens a grasp file for reading: readable Parquet, marked as a grasp table, and not of another
/// schema version when it names one.
fn open_grasp_file(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>, FileError> {
    let file = File::open(path).map_err(|source| FileError::Io { path: path.to_owned(), source })?;
    open_grasps(file, path)
}

/// [`open_grasp_file`] of a grasp file's contents, read from `reader` (`path` names it in errors).
fn open_grasps<R: ChunkReader + 'static>(
    reader: R,
    path: &Path,
) -> Result<ParquetRecordBatchReaderBuilder<R>, FileError> {
    let schema_err = |message: String| FileError::Schema { path: path.to_owned(), message };
    let builder = ParquetRecordBatchReaderBuilder::try_new(reader).map_err(parquet_err(path))?;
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
    check_columns(&builder, path)?;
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
            .downcast_ref::<arrow_array::StringArray>()
            .ok_or_else(|| schema_err("column `job_id` is not text".into()))?;
        seen += arrow_array::Array::len(col) as u64;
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

/// A grasp row as the coordinator checks and counts it: the attempt's keys, its outcome and the
/// pose the diversity measure uses. [`read_attempts`] decodes only these columns, a third of a
/// row's.
#[derive(Clone, Debug, PartialEq)]
pub struct Attempt {
    /// Run id.
    pub run_id: String,
    /// Job id.
    pub job_id: String,
    /// Worker that ran the attempt.
    pub worker_id: String,
    /// Scene id.
    pub scene_id: String,
    /// Attempt index within the scene.
    pub attempt_index: u32,
    /// Hand family.
    pub hand: String,
    /// Contact mode.
    pub mode: ContactMode,
    /// Lift-test outcome (None: not simulated).
    pub success: Option<bool>,
    /// Force-closure residual of the optimized grasp.
    pub fc_residual: Real,
    /// Largest penetration, metres.
    pub max_penetration_m: Real,
    /// Largest contact distance, metres.
    pub max_contact_distance_m: Real,
    /// Per hand used (right, then left), the grasp wrist pose and the grasp joints.
    pub pose: Vec<Real>,
    /// CPU seconds of the attempt in the prior, the optimizer and the lift test (0 in files
    /// written before schema v7).
    pub cpu_s: [Real; 3],
}

/// A shard's attempts and what its sink spent on it.
#[derive(Clone, Debug, PartialEq)]
pub struct ShardAttempts {
    /// Every row's [`Attempt`].
    pub attempts: Vec<Attempt>,
    /// The footer's `hugs.sink_cpu_s`: `Some(text)` as written (the coordinator checks it), None
    /// when the shard has none (written before schema v7).
    pub sink_cpu_s: Option<String>,
}

impl From<&GraspRow> for Attempt {
    fn from(r: &GraspRow) -> Self {
        let mut pose = Vec::new();
        for hand in [&r.right, &r.left].into_iter().flatten() {
            pose.extend_from_slice(&hand.grasp_wrist);
            pose.extend_from_slice(&hand.grasp_qpos);
        }
        Attempt {
            run_id: r.run_id.clone(),
            job_id: r.job_id.clone(),
            worker_id: r.worker_id.clone(),
            scene_id: r.scene_id.clone(),
            attempt_index: r.attempt_index,
            hand: r.hand.clone(),
            mode: r.mode,
            success: r.success,
            fc_residual: r.fc_residual,
            max_penetration_m: r.max_penetration_m,
            max_contact_distance_m: r.max_contact_distance_m,
            pose,
            cpu_s: [r.prior_cpu_s, r.optimize_cpu_s, r.filter_cpu_s],
        }
    }
}

/// The columns [`Attempt`] holds.
const ATTEMPT_COLUMNS: [&str; 15] = [
    "run_id",
    "job_id",
    "worker_id",
    "scene_id",
    "attempt_index",
    "hand",
    "mode",
    "success",
    "fc_residual",
    "max_penetration_m",
    "max_contact_distance_m",
    "right_grasp_wrist",
    "right_grasp_qpos",
    "left_grasp_wrist",
    "left_grasp_qpos",
];

/// The [`Attempt`] of every row of a grasp file's bytes, in memory (`path` names the file in
/// errors), and its sink's cost: the file is checked as [`inspect_grasps`] checks it (every column
/// of the grasp schema, with its type), and only the attempts' columns are decoded.
pub fn read_attempts(bytes: Vec<u8>, path: &Path) -> Result<ShardAttempts, FileError> {
    let parquet = parquet_err(path);
    let schema_err = |message: String| FileError::Schema { path: path.to_owned(), message };
    let builder = open_grasps(bytes::Bytes::from(bytes), path)?;
    check_columns(&builder, path)?;
    let sink_cpu_s = builder.schema().metadata().get(SINK_CPU).cloned();
    let with_cpu = CPU_COLUMNS.iter().all(|c| builder.schema().index_of(c).is_ok());
    let indices: Vec<usize> = ATTEMPT_COLUMNS
        .iter()
        .chain(if with_cpu { &CPU_COLUMNS[..] } else { &[] })
        .map(|c| builder.schema().index_of(c).map_err(|e| schema_err(e.to_string())))
        .collect::<Result<_, _>>()?;
    let mask = parquet::arrow::ProjectionMask::roots(builder.parquet_schema(), indices);
    let rows = builder.metadata().file_metadata().num_rows().clamp(1, 8192) as usize;
    let reader = builder.with_projection(mask).with_batch_size(rows).build().map_err(&parquet)?;
    let mut out = Vec::new();
    for batch in reader {
        let batch =
            batch.map_err(|e| FileError::Parquet { path: path.to_owned(), message: e.to_string() })?;
        let offset = out.len();
        let col = |name: &str| {
            batch.column_by_name(name).ok_or_else(|| schema_err(format!("column `{name}` is missing")))
        };
        fn typed<'a, T: 'static>(a: &'a arrow_array::ArrayRef, name: &str) -> Result<&'a T, String> {
            a.as_any().downcast_ref::<T>().ok_or_else(|| format!("column `{name}` has another type"))
        }
        let text = |name: &str| -> Result<&StringArray, FileError> {
            let a: &StringArray = typed(col(name)?, name).map_err(schema_err)?;
            match (0..a.len()).find(|&i| a.is_null(i)) {
                Some(i) => Err(schema_err(format!("column `{name}`, row {}: null", offset + i))),
                None => Ok(a),
            }
        };
        let float =
            |name: &str| -> Result<&Float64Array, FileError> { typed(col(name)?, name).map_err(schema_err) };
        let (run_id, job_id, worker_id, scene_id, hand, mode) = (
            text("run_id")?,
            text("job_id")?,
            text("worker_id")?,
            text("scene_id")?,
            text("hand")?,
            text("mode")?,
        );
        let attempt: &UInt32Array = typed(col("attempt_index")?, "attempt_index").map_err(schema_err)?;
        let success: &BooleanArray = typed(col("success")?, "success").map_err(schema_err)?;
        let (fc, pen, dist) =
            (float("fc_residual")?, float("max_penetration_m")?, float("max_contact_distance_m")?);
        let cpu: Vec<&Float64Array> = if with_cpu {
            CPU_COLUMNS.iter().map(|c| float(c)).collect::<Result<_, _>>()?
        } else {
            Vec::new()
        };
        let mut hands = Vec::new();
        for side in ["right", "left"] {
            let wrist: &FixedSizeListArray =
                typed(col(&format!("{side}_grasp_wrist"))?, "grasp_wrist").map_err(schema_err)?;
            let qpos: &ListArray =
                typed(col(&format!("{side}_grasp_qpos"))?, "grasp_qpos").map_err(schema_err)?;
            hands.push((wrist, qpos));
        }
        for i in 0..batch.num_rows() {
            let bad = |column: &str, message: String| {
                schema_err(format!("column `{column}`, row {}: {message}", offset + i))
            };
            let mut pose = Vec::new();
            for (wrist, qpos) in &hands {
                if wrist.is_null(i) || qpos.is_null(i) {
                    continue;
                }
                for values in [wrist.value(i), qpos.value(i)] {
                    let v: &Float64Array = typed(&values, "grasp pose").map_err(|m| bad("grasp pose", m))?;
                    pose.extend_from_slice(v.values());
                }
            }
            if attempt.is_null(i) || fc.is_null(i) || pen.is_null(i) || dist.is_null(i) {
                return Err(bad("attempt_index / fc_residual / max_*", "null".into()));
            }
            let mut cpu_s = [0.0; 3];
            for (k, a) in cpu.iter().enumerate() {
                if a.is_null(i) {
                    return Err(bad(CPU_COLUMNS[k], "null".into()));
                }
                cpu_s[k] = a.value(i);
            }
            out.push(Attempt {
                run_id: run_id.value(i).into(),
                job_id: job_id.value(i).into(),
                worker_id: worker_id.value(i).into(),
                scene_id: scene_id.value(i).into(),
                attempt_index: attempt.value(i),
                hand: hand.value(i).into(),
                mode: ContactMode::from_name(mode.value(i))
                    .ok_or_else(|| bad("mode", format!("unknown contact mode `{}`", mode.value(i))))?,
                success: (!success.is_null(i)).then(|| success.value(i)),
                fc_residual: fc.value(i),
                max_penetration_m: pen.value(i),
                max_contact_distance_m: dist.value(i),
                pose,
                cpu_s,
            });
        }
    }
    Ok(ShardAttempts { attempts: out, sink_cpu_s })
}

/// Checks that a grasp file was written with a schema version and has every column of the grasp
/// schema, with its type.
fn check_columns<R: ChunkReader + 'static>(
    builder: &ParquetRecordBatchReaderBuilder<R>,
    path: &Path,
) -> Result<(), FileError> {
    let schema_err = |message: String| FileError::Schema { path: path.to_owned(), message };
    if !builder.schema().metadata().contains_key("hugs.schema_version") {
        return Err(schema_err(format!("not written with grasp schema v{}", hugs_schemas::SCHEMA_VERSION)));
    }
    let expected = grasp_schema();
    // Files before schema v7 have no CPU columns.
    let version = builder.schema().metadata().get("hugs.schema_version").and_then(|v| v.parse::<u32>().ok());
    let before_cpu = version.is_some_and(|v| v < 7);
    for field in expected.fields() {
        if before_cpu && CPU_COLUMNS.contains(&field.name().as_str()) {
            continue;
        }
        match builder.schema().field_with_name(field.name()) {
            Ok(f) if f.data_type() == field.data_type() => {}
            _ => return Err(schema_err(format!("column `{}` is missing or has another type", field.name()))),
        }
    }
    Ok(())
}

/// Reads a grasp file: every row and the metadata (its scenes' mesh paths absolute: the file
/// names them relative to its folder where they lie in the run directory).
pub fn read_grasps(path: &Path) -> Result<(Vec<GraspRow>, GraspFileMeta), FileError> {
    let (rows, mut meta) = read_from(open_grasp_file(path)?, path)?;
    for sc in &mut meta.scenes {
        sc.mesh_path = crate::catalog::resolve_mesh_path(path, &sc.mesh_path);
    }
    Ok((rows, meta))
}

fn read_from<R: ChunkReader + 'static>(
    builder: ParquetRecordBatchReaderBuilder<R>,
    path: &Path,
) -> Result<(Vec<GraspRow>, GraspFileMeta), FileError> {
    let parquet = parquet_err(path);
    let schema_err = |message: String| FileError::Schema { path: path.to_owned(), message };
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
    if let Some(v) = md.get("hugs.locked_joints") {
        meta.locked_joints =
            serde_json::from_str(v).map_err(|e| schema_err(format!("metadata hugs.locked_joints: {e}")))?;
    }
    if let Some(v) = md.get("hugs.scenes") {
        meta.scenes =
            serde_json::from_str(v).map_err(|e| schema_err(format!("metadata hugs.scenes: {e}")))?;
    }
    // Batches no larger than the file: every column's buffers are allocated at the batch size.
    let batch = builder.metadata().file_metadata().num_rows().clamp(1, 8192) as usize;
    let reader = builder.with_batch_size(batch).build().map_err(parquet)?;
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
