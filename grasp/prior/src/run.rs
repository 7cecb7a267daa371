//! Demonstrations from files: a factory run's validated grasps ([`load_run`]) and a list of
//! sources as the command line names them ([`load_data`]).

use std::collections::HashMap;
use std::path::Path;

use hugs_dataset::RunDir;
use hugs_hand::{Hand, pose_from_xyzq};
use hugs_schemas::{ContactMode, Real};

use crate::PriorError;
use crate::data::{Dataset, GraspSample, PosedObject, Skipped, load_hugs_human, pack_pose};

/// The demonstrations `specs` name (`hugs-human:<dir>`, `run:<factory run directory>`),
/// merged, with the HUGS-Human files that were skipped and why.
pub fn load_data(specs: &[String]) -> Result<(Dataset, Vec<Skipped>), PriorError> {
    let mut all = Dataset { source: specs.join(" "), ..Dataset::default() };
    let mut skipped = Vec::new();
    for d in specs {
        let part = if let Some(dir) = d.strip_prefix("hugs-human:") {
            let (ds, skip) = load_hugs_human(Path::new(dir), hugs_scene::POINT_CLOUD_SIZE)?;
            skipped.extend(skip);
            ds
        } else if let Some(dir) = d.strip_prefix("run:") {
            load_run(Path::new(dir))?
        } else {
            return Err(PriorError::Demonstrations {
                origin: d.clone(),
                message: "expected hugs-human:<dir> or run:<factory run directory>".into(),
            });
        };
        let base = all.objects.len();
        all.objects.extend(part.objects);
        all.grasps.extend(part.grasps.into_iter().map(|g| GraspSample { object: g.object + base, ..g }));
    }
    if all.grasps.is_empty() {
        return Err(PriorError::Demonstrations {
            origin: specs.join(", "),
            message: "no demonstration".into(),
        });
    }
    Ok((all, skipped))
}

/// The (half-diagonal, mode) of every validated grasp of a factory run, the demonstrations of
/// scale rules: the half-diagonal from the run's catalog.
pub fn validated_modes(dir: &Path) -> Result<Vec<(Real, ContactMode)>, PriorError> {
    let run = RunDir::new(dir);
    let catalog = run.catalog();
    let scale: HashMap<String, Real> =
        hugs_dataset::read_catalog(&catalog)?.into_iter().map(|s| (s.scene_id, s.half_diagonal)).collect();
    let mut demos = Vec::new();
    for shard in run.shards()? {
        let (rows, _) = hugs_dataset::read_grasps(&shard)?;
        for r in rows.iter().filter(|r| r.success == Some(true)) {
            let s = scale.get(&r.scene_id).ok_or_else(|| PriorError::Demonstrations {
                origin: shard.display().to_string(),
                message: format!("scene {} is not in {}", r.scene_id, catalog.display()),
            })?;
            demos.push((*s, r.mode));
        }
    }
    Ok(demos)
}

/// A factory run's validated grasps as demonstrations: per scene, the prior's cloud of the
/// scene (the factory's seed) divided by the hand's scale ratio, and each validated grasp's
/// index-MCP frame(s) through the hand's transfer (base · index_mcp).
pub fn load_run(dir: &Path) -> Result<Dataset, PriorError> {
    let shards = RunDir::new(dir).shards()?;
    let mut ds = Dataset { source: format!("run:{}", dir.display()), ..Dataset::default() };
    let mut hands: HashMap<String, Hand> = HashMap::new();
    let mut objects: HashMap<String, (usize, nalgebra::Vector3<f64>, f64)> = HashMap::new();
    let mut meshes: HashMap<String, hugs_scene::Solid> = HashMap::new();
    for shard in shards {
        let bad =
            |message: String| PriorError::Demonstrations { origin: shard.display().to_string(), message };
        let (rows, meta) = hugs_dataset::read_grasps(&shard)?;
        for side in ["right", "left"] {
            if let Some(spec) = meta.hands.get(side)
                && !hands.contains_key(spec)
            {
                hands.insert(spec.clone(), Hand::from_reference(spec)?);
            }
        }
        let right_spec =
            meta.hands.get("right").ok_or_else(|| bad("no right hand in the metadata".into()))?;
        let ratio = hands[right_spec].scale_ratio();
        for r in rows.iter().filter(|r| r.success == Some(true)) {
            let scene = meta
                .scenes
                .iter()
                .find(|s| s.scene_id == r.scene_id)
                .ok_or_else(|| bad(format!("scene {} is not in its metadata", r.scene_id)))?;
            if !objects.contains_key(&scene.scene_id) {
                if !meshes.contains_key(&scene.mesh_path) {
                    let m = hugs_scene::load_scene_solid(scene)
                        .map_err(|e| bad(format!("solid of scene {}: {e}", scene.scene_id)))?;
                    meshes.insert(scene.mesh_path.clone(), m);
                }
                let mut pts = crate::plan::scene_cloud(scene, &meshes[&scene.mesh_path]);
                let c = hugs_scene::centre(&mut pts);
                ds.objects.push(PosedObject {
                    id: scene.scene_id.clone(),
                    object: scene.object_id.clone(),
                    half_diagonal: (scene.half_diagonal / ratio) as f32,
                    points: pts.iter().map(|p| (p / ratio).map(|v| v as f32).into()).collect(),
                    centroid: c.map(|v| v as f32).into(),
                    modes: None,
                });
                objects.insert(scene.scene_id.clone(), (ds.objects.len() - 1, c, ratio));
            }
            let (object, c, ratio) = objects[&scene.scene_id];
            let mcp = |pose: &hugs_schemas::HandPose, spec: &str| {
                let m = pose_from_xyzq(&pose.grasp_wrist) * hands[spec].index_mcp();
                (m.rotation.to_rotation_matrix().into_inner(), (m.translation.vector - c) / ratio)
            };
            let right = r
                .right
                .as_ref()
                .ok_or_else(|| bad(format!("a row of scene {} has no right hand", r.scene_id)))?;
            let rr = mcp(right, right_spec);
            let left = match (&r.left, meta.hands.get("left")) {
                (Some(l), Some(spec)) => Some(mcp(l, spec)),
                _ => None,
            };
            let pose = pack_pose((&rr.0, &rr.1), left.as_ref().map(|l| (&l.0, &l.1)));
            ds.grasps.push(GraspSample { object, mode: r.mode, pose });
        }
    }
    Ok(ds.finish())
}
