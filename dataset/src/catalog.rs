//! Scene catalogs (`scenes.parquet`): one row per (object, stable pose, half-diagonal), zstd,
//! written under a temporary name and renamed into place.

use std::path::Path;
use std::sync::Arc;

use hugs_schemas::{SceneRow, scene_schema, scenes_from_batch, scenes_to_batch};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::{FileError, ROW_GROUP};

/// Writes a catalog's scenes as Parquet (zstd), atomically.
pub fn write_catalog(scenes: &[SceneRow], path: &Path) -> Result<(), FileError> {
    crate::write_parquet(
        path,
        Arc::new(scene_schema()),
        scenes.chunks(ROW_GROUP).map(|c| Ok(scenes_to_batch(c))),
    )
}

/// Reads a catalog written by [`write_catalog`]: a readable Parquet file marked as a scene
/// table (or unmarked), of this schema version.
pub fn read_catalog(path: &Path) -> Result<Vec<SceneRow>, FileError> {
    let parquet = |message: String| FileError::Parquet { path: path.to_owned(), message };
    let schema = |message: String| FileError::Schema { path: path.to_owned(), message };
    let file = std::fs::File::open(path).map_err(|source| FileError::Io { path: path.to_owned(), source })?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| parquet(e.to_string()))?;
    let md = builder.schema().metadata();
    if let Some(table) = md.get("hugs.table")
        && table != "scenes"
    {
        return Err(schema(format!("not a scene catalog: its metadata key `hugs.table` is `{table}`")));
    }
    hugs_schemas::check_file_version(md.get("hugs.schema_version")).map_err(|e| schema(e.to_string()))?;
    let reader = builder.build().map_err(|e| parquet(e.to_string()))?;
    let mut out = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| parquet(e.to_string()))?;
        out.extend(scenes_from_batch(&batch).map_err(|e| schema(e.to_string()))?);
    }
    Ok(out)
}
