use std::collections::HashMap;
use std::sync::Arc;

use arrow_array::builder::Float64Builder;
use arrow_array::{Array, ArrayRef, FixedSizeListArray, Float64Array, RecordBatch, StringArray, UInt32Array};
use arrow_schema::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use crate::{Real, SCHEMA_VERSION};

/// The 12 target half-diagonals of docs/design.md §3, in metres.
pub const SCALE_HALF_DIAGONALS: [Real; 12] =
    [0.02, 0.03, 0.04, 0.06, 0.08, 0.11, 0.13, 0.16, 0.19, 0.23, 0.26, 0.30];

/// One scene of the catalog: an object, resting on the table z = 0 in one stable pose, at one scale.
///
/// A world point is `R(quat) · (scale_factor · x_mesh) + position` for a point `x_mesh` of the mesh
/// file as written at `mesh_path`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRow {
    /// Stable text id, `<object>/poseNNN/scaleSSS` (SSS = half-diagonal in millimetres).
    pub scene_id: String,
    /// Object id, unique in the catalog.
    pub object_id: String,
    /// Mesh file of the object (absolute path) in its own frame.
    pub mesh_path: String,
    /// Index of the stable pose among the object's kept poses (0 = most probable).
    pub pose_index: u32,
    /// Probability of the object coming to rest in this pose.
    pub pose_probability: Real,
    /// Translation of the pose, metres.
    pub position: [Real; 3],
    /// Rotation of the pose, unit quaternion `[w, x, y, z]`.
    pub quaternion: [Real; 4],
    /// Half-diagonal of the posed object's axis-aligned bounding box after scaling, metres.
    pub half_diagonal: Real,
    /// Uniform scale applied to the mesh file.
    pub scale_factor: Real,
    /// Mass from the density rule d(s) = 700 (s/0.06)^-2 kg/m³, capped at 0.5 kg.
    pub mass: Real,
    /// The object's solid: its convex pieces and how faithful they are to the mesh.
    #[serde(default)]
    pub solid: SolidInfo,
}

/// How an object's solid (the convex pieces the optimizer and the lift test both use) was made and
/// how far it is from the mesh. Empty in catalogs written before pieces were recorded.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SolidInfo {
    /// `hull` (a convex mesh), `parts` (the file's own convex parts), `given` (pieces shipped beside
    /// the mesh), `coacd` (CoACD's decomposition), `remeshed` (CoACD's after remeshing an open or
    /// non-manifold surface into a solid).
    pub source: String,
    /// Number of convex pieces, written as `<mesh stem>.pieces/piece_NNN.obj` beside the mesh.
    pub pieces: u32,
    /// The pieces' volume over the mesh's; null where the mesh encloses no volume (remeshed).
    pub volume_ratio: Option<Real>,
    /// Symmetric Hausdorff distance between the pieces' outer surface and the mesh, metres at this
    /// scene's scale (estimated on surface samples).
    pub hausdorff_m: Option<Real>,
}

/// Error reading a scene catalog batch.
#[derive(Debug, thiserror::Error)]
pub enum SceneSchemaError {
    /// A column is missing or has another type than [`scene_schema`] says.
    #[error(
        "scene catalog column `{0}` is missing or has the wrong type (expected the layout of hugs-schemas v{SCHEMA_VERSION}; rebuild the catalog with `hugs scenes build`)"
    )]
    Column(&'static str),
    /// A value that may not be null is null.
    #[error("scene catalog column `{column}` is null in row {row}")]
    Null {
        /// Column name.
        column: &'static str,
        /// Row index in the batch.
        row: usize,
    },
}

fn vec_field(name: &str, n: i32) -> Field {
    Field::new(
        name,
        DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float64, false)), n),
        false,
    )
}

/// Arrow schema of `scenes.parquet`.
pub fn scene_schema() -> Schema {
    Schema::new(vec![
        Field::new("scene_id", DataType::Utf8, false),
        Field::new("object_id", DataType::Utf8, false),
        Field::new("mesh_path", DataType::Utf8, false),
        Field::new("pose_index", DataType::UInt32, false),
        Field::new("pose_probability", DataType::Float64, false),
        vec_field("position", 3),
        vec_field("quaternion_wxyz", 4),
        Field::new("half_diagonal_m", DataType::Float64, false),
        Field::new("scale_factor", DataType::Float64, false),
        Field::new("mass_kg", DataType::Float64, false),
        Field::new("pieces_source", DataType::Utf8, false),
        Field::new("pieces", DataType::UInt32, false),
        Field::new("pieces_volume_ratio", DataType::Float64, true),
        Field::new("pieces_hausdorff_m", DataType::Float64, true),
    ])
    .with_metadata(HashMap::from([
        ("hugs.schema_version".to_string(), SCHEMA_VERSION.to_string()),
        ("hugs.table".to_string(), "scenes".to_string()),
    ]))
}

pub(crate) fn fixed_list<const N: usize>(rows: impl Iterator<Item = [Real; N]>) -> ArrayRef {
    let mut values = Float64Builder::new();
    for r in rows {
        values.append_slice(&r);
    }
    let values = values.finish();
    Arc::new(FixedSizeListArray::new(
        Arc::new(Field::new("item", DataType::Float64, false)),
        N as i32,
        Arc::new(values),
        None,
    ))
}

/// Converts scene rows to one record batch of [`scene_schema`].
pub fn scenes_to_batch(rows: &[SceneRow]) -> RecordBatch {
    let s = |f: fn(&SceneRow) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    let x = |f: fn(&SceneRow) -> Real| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        s(|r| &r.scene_id),
        s(|r| &r.object_id),
        s(|r| &r.mesh_path),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.pose_index))),
        x(|r| r.pose_probability),
        fixed_list(rows.iter().map(|r| r.position)),
        fixed_list(rows.iter().map(|r| r.quaternion)),
        x(|r| r.half_diagonal),
        x(|r| r.scale_factor),
        x(|r| r.mass),
        s(|r| &r.solid.source),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.solid.pieces))),
        Arc::new(Float64Array::from_iter(rows.iter().map(|r| r.solid.volume_ratio))),
        Arc::new(Float64Array::from_iter(rows.iter().map(|r| r.solid.hausdorff_m))),
    ];
    RecordBatch::try_new(Arc::new(scene_schema()), columns).expect("columns are built to match scene_schema")
}

fn col<'a, T: 'static>(batch: &'a RecordBatch, name: &'static str) -> Result<&'a T, SceneSchemaError> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or(SceneSchemaError::Column(name))
}

fn fixed<const N: usize>(
    batch: &RecordBatch,
    name: &'static str,
) -> Result<Vec<[Real; N]>, SceneSchemaError> {
    let list: &FixedSizeListArray = col(batch, name)?;
    if list.value_length() != N as i32 {
        return Err(SceneSchemaError::Column(name));
    }
    let values =
        list.values().as_any().downcast_ref::<Float64Array>().ok_or(SceneSchemaError::Column(name))?;
    (0..list.len())
        .map(|i| {
            if list.is_null(i) {
                return Err(SceneSchemaError::Null { column: name, row: i });
            }
            let mut out = [0.0; N];
            for (k, o) in out.iter_mut().enumerate() {
                *o = values.value(i * N + k);
            }
            Ok(out)
        })
        .collect()
}

/// Reads scene rows back from a record batch of [`scene_schema`].
pub fn scenes_from_batch(batch: &RecordBatch) -> Result<Vec<SceneRow>, SceneSchemaError> {
    let scene_id: &StringArray = col(batch, "scene_id")?;
    let object_id: &StringArray = col(batch, "object_id")?;
    let mesh_path: &StringArray = col(batch, "mesh_path")?;
    let pose_index: &UInt32Array = col(batch, "pose_index")?;
    let pose_probability: &Float64Array = col(batch, "pose_probability")?;
    let half: &Float64Array = col(batch, "half_diagonal_m")?;
    let factor: &Float64Array = col(batch, "scale_factor")?;
    let mass: &Float64Array = col(batch, "mass_kg")?;
    let position = fixed::<3>(batch, "position")?;
    let quaternion = fixed::<4>(batch, "quaternion_wxyz")?;
    let columns: [(&'static str, &dyn Array); 8] = [
        ("scene_id", scene_id),
        ("object_id", object_id),
        ("mesh_path", mesh_path),
        ("pose_index", pose_index),
        ("pose_probability", pose_probability),
        ("half_diagonal_m", half),
        ("scale_factor", factor),
        ("mass_kg", mass),
    ];
    for (name, c) in columns {
        if let Some(row) = (0..c.len()).find(|&i| c.is_null(i)) {
            return Err(SceneSchemaError::Null { column: name, row });
        }
    }
    // The solid's columns came later: a catalog without them reads with an empty `SolidInfo`.
    let optional = |name| batch.column_by_name(name).map(|c| c.as_any());
    let source = optional("pieces_source").and_then(|c| c.downcast_ref::<StringArray>());
    let pieces = optional("pieces").and_then(|c| c.downcast_ref::<UInt32Array>());
    let ratio = optional("pieces_volume_ratio").and_then(|c| c.downcast_ref::<Float64Array>());
    let hausdorff = optional("pieces_hausdorff_m").and_then(|c| c.downcast_ref::<Float64Array>());
    let value = |c: Option<&Float64Array>, i: usize| c.filter(|c| c.is_valid(i)).map(|c| c.value(i));
    Ok((0..batch.num_rows())
        .map(|i| SceneRow {
            solid: SolidInfo {
                source: source.filter(|c| c.is_valid(i)).map(|c| c.value(i).to_string()).unwrap_or_default(),
                pieces: pieces.filter(|c| c.is_valid(i)).map(|c| c.value(i)).unwrap_or(0),
                volume_ratio: value(ratio, i),
                hausdorff_m: value(hausdorff, i),
            },
            scene_id: scene_id.value(i).to_string(),
            object_id: object_id.value(i).to_string(),
            mesh_path: mesh_path.value(i).to_string(),
            pose_index: pose_index.value(i),
            pose_probability: pose_probability.value(i),
            position: position[i],
            quaternion: quaternion[i],
            half_diagonal: half.value(i),
            scale_factor: factor.value(i),
            mass: mass.value(i),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_rows_round_trip_through_a_batch() {
        let rows = vec![
            SceneRow {
                scene_id: "box/pose000/scale020".into(),
                object_id: "box".into(),
                mesh_path: "/tmp/box.obj".into(),
                pose_index: 0,
                pose_probability: 0.4,
                position: [0.0, 0.0, 0.01],
                quaternion: [1.0, 0.0, 0.0, 0.0],
                half_diagonal: 0.02,
                scale_factor: 0.5,
                mass: 0.03,
                solid: SolidInfo {
                    source: "coacd".into(),
                    pieces: 3,
                    volume_ratio: Some(1.02),
                    hausdorff_m: Some(0.001),
                },
            },
            SceneRow {
                scene_id: "box/pose001/scale300".into(),
                pose_index: 1,
                quaternion: [0.0, 1.0, 0.0, 0.0],
                ..SceneRow {
                    scene_id: String::new(),
                    object_id: "box".into(),
                    mesh_path: "/tmp/box.obj".into(),
                    pose_index: 0,
                    pose_probability: 0.1,
                    position: [0.1, -0.2, 0.3],
                    quaternion: [1.0, 0.0, 0.0, 0.0],
                    half_diagonal: 0.3,
                    scale_factor: 7.5,
                    mass: 0.5,
                    solid: SolidInfo::default(),
                }
            },
        ];
        let batch = scenes_to_batch(&rows);
        assert_eq!(batch.num_rows(), 2);
        assert_eq!(scenes_from_batch(&batch).expect("read back"), rows);
    }

    #[test]
    fn a_batch_with_a_missing_column_names_it() {
        let batch = scenes_to_batch(&[]);
        let projected = batch.project(&[0, 1, 2, 3, 4, 5, 6, 7, 8]).expect("project");
        let err = scenes_from_batch(&projected).expect_err("mass column removed");
        assert!(err.to_string().contains("mass_kg"), "{err}");
    }
}
