//! Scene catalogs (`scenes.parquet`): one row per (object, stable pose, half-diagonal), zstd,
//! written under a temporary name and renamed into place. A mesh inside the catalog's folder is
//! named relative to that folder, so a run directory can be mounted anywhere (or moved) and its
//! catalog still finds its meshes; readers get absolute paths back.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use hugs_schemas::{SceneRow, scene_schema, scenes_from_batch, scenes_to_batch};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::{FileError, ROW_GROUP};

/// Writes a catalog's scenes as Parquet (zstd), atomically.
pub fn write_catalog(scenes: &[SceneRow], path: &Path) -> Result<(), FileError> {
    write_catalog_noting(scenes, &[], path)
}

/// [`write_catalog`], recording the objects the build left out (file or id, and why) in the
/// file's metadata (`hugs.skipped`, JSON), so that its summary can say what is missing.
pub fn write_catalog_noting(
    scenes: &[SceneRow],
    skipped: &[(String, String)],
    path: &Path,
) -> Result<(), FileError> {
    let dir = folder(path);
    let _ = std::fs::create_dir_all(&dir);
    let dir = std::fs::canonicalize(&dir).unwrap_or(dir);
    let relative: Vec<SceneRow> =
        scenes.iter().map(|s| SceneRow { mesh_path: relative_to(&dir, &s.mesh_path), ..s.clone() }).collect();
    let mut schema = scene_schema();
    if !skipped.is_empty() {
        let noted = serde_json::to_string(skipped).expect("strings serialize");
        schema.metadata.insert("hugs.skipped".to_string(), noted);
    }
    let schema = Arc::new(schema);
    crate::write_parquet(
        path,
        schema.clone(),
        relative.chunks(ROW_GROUP).map(|c| {
            scenes_to_batch(c)
                .with_schema(schema.clone())
                .map_err(|e| FileError::Parquet { path: path.to_owned(), message: e.to_string() })
        }),
    )
}

/// The objects a catalog's build left out, as [`write_catalog_noting`] recorded them.
pub fn read_catalog_skipped(path: &Path) -> Result<Vec<(String, String)>, FileError> {
    let parquet = |message: String| FileError::Parquet { path: path.to_owned(), message };
    let file = std::fs::File::open(path).map_err(|source| FileError::Io { path: path.to_owned(), source })?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| parquet(e.to_string()))?;
    match builder.schema().metadata().get("hugs.skipped") {
        None => Ok(Vec::new()),
        Some(text) => {
            serde_json::from_str(text).map_err(|e| parquet(format!("metadata `hugs.skipped`: {e}")))
        }
    }
}

/// The folder of `path` as an absolute path.
fn folder(path: &Path) -> PathBuf {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::path::absolute(dir).unwrap_or_else(|_| dir.to_owned())
}

/// `mesh` relative to `dir` when the file lies inside it, else as it is.
fn relative_to(dir: &Path, mesh: &str) -> String {
    let Ok(abs) = std::fs::canonicalize(mesh) else { return mesh.to_string() };
    abs.strip_prefix(dir).map(|rel| rel.display().to_string()).unwrap_or_else(|_| mesh.to_string())
}

/// How a file at `file` names `mesh`: relative to the file's folder when the mesh lies in that
/// folder or in the one above it (a grasp shard in `grasps/` or `staging/` names
/// `../objects/<id>.obj`), so that the run directory can move; else as it is.
pub(crate) fn portable_mesh_path(file: &Path, mesh: &str) -> String {
    let dir = folder(file);
    let dir = std::fs::canonicalize(&dir).unwrap_or(dir);
    let Ok(abs) = std::fs::canonicalize(mesh) else { return mesh.to_string() };
    if let Ok(rel) = abs.strip_prefix(&dir) {
        return rel.display().to_string();
    }
    match dir.parent().and_then(|up| abs.strip_prefix(up).ok()) {
        Some(rel) => Path::new("..").join(rel).display().to_string(),
        None => mesh.to_string(),
    }
}

/// The absolute path of a mesh that a file at `file` names as `mesh` (relative names are
/// relative to the file's folder; `..` is resolved).
pub(crate) fn resolve_mesh_path(file: &Path, mesh: &str) -> String {
    if Path::new(mesh).is_absolute() {
        return mesh.to_string();
    }
    let mut out = folder(file);
    for c in Path::new(mesh).components() {
        match c {
            std::path::Component::ParentDir => {
                out.pop();
            }
            std::path::Component::CurDir => {}
            other => out.push(other),
        }
    }
    out.display().to_string()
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
    let dir = folder(path);
    let mut out = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| parquet(e.to_string()))?;
        out.extend(scenes_from_batch(&batch).map_err(|e| schema(e.to_string()))?.into_iter().map(|mut s| {
            if Path::new(&s.mesh_path).is_relative() {
                s.mesh_path = dir.join(&s.mesh_path).display().to_string();
            }
            s
        }));
    }
    Ok(out)
}
