//! The standalone MJCF export of one grasp, with keyframes.

use std::path::{Path, PathBuf};

use hugs_hand::Hands;
use hugs_mujoco::mujoco_rs::prelude::*;
use hugs_schemas::{GraspRow, SceneRow};

use crate::object::ConvexPieces;
use crate::{SimConfig, SimError};

use super::assembly::{build_spec, mujoco_err};
use super::{LiftScene, MeshFiles};

/// Writes `<dir>/scene.xml`: the lift-test scene of `row` (hands, object, table, actuators) with
/// keyframes `pregrasp`, `grasp` and `squeeze`, the hand meshes copied to `<dir>/meshes/` and the
/// object's convex pieces inline, so that `python -m mujoco.viewer --mjcf <dir>/scene.xml` shows
/// the grasp. Returns the path of `scene.xml`.
pub fn export_scene(
    hands: Hands<'_>,
    scene: &SceneRow,
    pieces: &ConvexPieces,
    config: &SimConfig,
    row: &GraspRow,
    dir: &Path,
) -> Result<PathBuf, SimError> {
    crate::check_mujoco()?;
    std::fs::create_dir_all(dir).map_err(|source| SimError::Io { path: dir.to_owned(), source })?;
    let dir = std::fs::canonicalize(dir).map_err(|source| SimError::Io { path: dir.to_owned(), source })?;
    let err = mujoco_err(&scene.scene_id);
    let (mut spec, prefixes) = build_spec(hands, scene, pieces, config, &MeshFiles::CopyInto(&dir))?;
    let model = spec.compile().map_err(&err)?;
    let lift = LiftScene::from_model(model, hands, &prefixes, scene, config)?;
    for (phase, name) in ["pregrasp", "grasp", "squeeze"].into_iter().enumerate() {
        let (qpos, ctrl) = lift.key_state(row, phase)?;
        let key = spec.add_key().with_name(name);
        key.set_qpos(&qpos);
        key.set_ctrl(&ctrl);
    }
    spec.compile().map_err(&err)?;
    let path = dir.join("scene.xml");
    spec.save_xml(&path).map_err(&err)?;
    Ok(path)
}
