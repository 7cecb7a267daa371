//! Grasp rows to Parquet: zstd, row groups of 65,536, joint names in the file metadata, written
//! under a temporary name and renamed into place.

use std::path::Path;
use std::sync::Arc;

use hugs_schemas::{GraspRow, grasp_schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

/// Writes `rows` to `path` atomically. `joint_names` are (`right`|`left`, names) pairs stored as
/// JSON arrays under the metadata keys `joint_names_right` / `joint_names_left`.
pub fn write_grasps(
    path: &Path,
    rows: &[GraspRow],
    joint_names: &[(&str, Vec<String>)],
) -> std::io::Result<()> {
    let io = |e: parquet::errors::ParquetError| std::io::Error::other(format!("{}: {e}", path.display()));
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    let mut schema = grasp_schema();
    for (side, names) in joint_names {
        schema.metadata.insert(
            format!("joint_names_{side}"),
            serde_json::to_string(names).map_err(std::io::Error::other)?,
        );
    }
    let schema = Arc::new(schema);
    let tmp = path.with_extension("parquet.tmp");
    let file = std::fs::File::create(&tmp)?;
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
    std::fs::rename(&tmp, path)
}
