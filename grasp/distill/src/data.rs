//! Factory runs as the generator's training and evaluation data. Every scene of a run's catalog with
//! committed attempts is a [`SceneSample`]: its camera cloud (table frame) and which of the
//! [`AVAILABILITY_MODES`] have a validated grasp in the run (a scene without any is a negative of
//! every mode). Every
//! validated grasp is a [`GraspTarget`]: the squeeze's wrist pose (the diffusion's target), the
//! pregrasp and grasp wrists and the three joint vectors (the regression's), wrists as index-MCP
//! frames (near the fingers, as the prior's) relative to the scene's cloud centroid.
//!
//! [`AVAILABILITY_MODES`]: crate::AVAILABILITY_MODES

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use hugs_dataset::RunDir;
use hugs_hand::{Hand, pose_from_xyzq};
use hugs_prior::data::pack_pose;
use hugs_prior::net::POSE_DIM;
use hugs_schemas::{ContactMode, GraspRow, HandPose, Real, SceneRow};
use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;
use sha2::{Digest, Sha256};

use crate::model::{HandSample, Sampled, frames};
use crate::{AVAILABILITY_MODES, DistillError, availability_index, camera_cloud};

/// One scene as the generator sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSample {
    /// The catalog's row (mesh path absolute).
    pub scene: SceneRow,
    /// The camera cloud, table frame.
    pub cloud: Vec<[f32; 3]>,
    /// The cloud's centroid (the wrists are relative to it).
    pub centroid: Vector3<Real>,
    /// Which of the availability modes have a validated grasp in this scene.
    pub available: [bool; 4],
}

/// The targets of one validated grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspTarget {
    /// Index into [`DistillSet::scenes`].
    pub scene: usize,
    /// Its mode.
    pub mode: ContactMode,
    /// The squeeze's index-MCP frames, [R_r, p_r, R_l, p_l] (the prior's packing; a one-hand
    /// grasp's left is the prior's placeholder), relative to the centroid.
    pub squeeze: [f32; POSE_DIM],
    /// The pregrasp's, packed alike.
    pub pregrasp: [f32; POSE_DIM],
    /// The grasp's, packed alike.
    pub grasp: [f32; POSE_DIM],
    /// Joints: pregrasp, grasp, squeeze, each the right hand's then the left's (zeros for a
    /// one-hand grasp).
    pub joints: Vec<f32>,
}

impl GraspTarget {
    /// The grasp as a generator would return it for its scene (the centroid the targets are
    /// relative to): a sample that reproduces a validated grasp.
    pub fn as_sample(&self, centroid: &Vector3<Real>, joint_counts: [usize; 2]) -> Sampled {
        let hands = if self.mode.is_bimanual() { 2 } else { 1 };
        let [sq, pre, gr] = [&self.squeeze, &self.pregrasp, &self.grasp].map(|v| frames(v, hands, centroid));
        let [nr, nl] = joint_counts;
        let q = |stage: usize, h: usize| -> Vec<Real> {
            let o = stage * (nr + nl) + if h == 0 { 0 } else { nr };
            self.joints[o..o + if h == 0 { nr } else { nl }].iter().map(|v| Real::from(*v)).collect()
        };
        let hand = |h: usize| HandSample {
            pregrasp: pre[h],
            grasp: gr[h],
            squeeze: sq[h],
            qpos: [q(0, h), q(1, h), q(2, h)],
        };
        Sampled { score: 0.0, right: hand(0), left: (hands == 2).then(|| hand(1)) }
    }
}

/// Training or evaluation data from one or more runs of the same hands.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DistillSet {
    /// What it was read from (`run:<dir>`, comma-separated).
    pub source: String,
    /// Hand per side as the runs' files name them (`right`, and `left` when bimanual).
    pub hands: BTreeMap<String, String>,
    /// Joints of the right and the left hand (0 without a left hand).
    pub joint_counts: [usize; 2],
    /// Scenes.
    pub scenes: Vec<SceneSample>,
    /// Validated grasps.
    pub grasps: Vec<GraspTarget>,
    /// The objects of the runs that the loading's selection left out.
    pub left_out: BTreeSet<String>,
}

impl DistillSet {
    /// Joints a [`GraspTarget::joints`] holds.
    pub fn joint_width(&self) -> usize {
        3 * (self.joint_counts[0] + self.joint_counts[1])
    }

    /// The object ids, sorted.
    pub fn objects(&self) -> Vec<String> {
        self.scenes.iter().map(|s| s.scene.object_id.clone()).collect::<BTreeSet<_>>().into_iter().collect()
    }

    /// SHA-256 of what training sees (recorded with a model).
    pub fn hash(&self) -> String {
        let mut h = Sha256::new();
        for s in &self.scenes {
            h.update(s.scene.scene_id.as_bytes());
            s.available.iter().for_each(|a| h.update([u8::from(*a)]));
            s.cloud.iter().flatten().for_each(|v| h.update(v.to_le_bytes()));
        }
        for g in &self.grasps {
            h.update((g.scene as u64).to_le_bytes());
            h.update([g.mode.id()]);
            for v in g.squeeze.iter().chain(&g.pregrasp).chain(&g.grasp).chain(&g.joints) {
                h.update(v.to_le_bytes());
            }
        }
        format!("{:x}", h.finalize())
    }
}

/// The objects listed in a split file (one id a line, `#` comments).
pub fn read_split(path: &Path) -> Result<BTreeSet<String>, DistillError> {
    hugs_prior::data::read_object_list(path)
        .map_err(|e| DistillError::File { path: path.display().to_string(), message: e.to_string() })
}

/// The runs `specs` name (`run:<dir>` each), merged: a scene of two runs is two samples. Only the
/// scenes of objects `keep` accepts are read (their clouds are the loading's cost).
pub fn load_runs(specs: &[String], keep: &dyn Fn(&str) -> bool) -> Result<DistillSet, DistillError> {
    let mut all: Option<DistillSet> = None;
    for spec in specs {
        let dir = spec.strip_prefix("run:").ok_or_else(|| DistillError::Data {
            origin: spec.clone(),
            message: "expected run:<factory run directory>".into(),
        })?;
        let part = load_run(Path::new(dir), keep)?;
        all = Some(match all {
            None => part,
            Some(mut a) => {
                if a.hands != part.hands {
                    return Err(DistillError::Data {
                        origin: spec.clone(),
                        message: format!("its hands {:?} are not the other runs' {:?}", part.hands, a.hands),
                    });
                }
                let base = a.scenes.len();
                a.scenes.extend(part.scenes);
                a.grasps.extend(part.grasps.into_iter().map(|g| GraspTarget { scene: g.scene + base, ..g }));
                a.source = format!("{},{}", a.source, part.source);
                a.left_out.extend(part.left_out);
                a
            }
        });
    }
    all.ok_or_else(|| DistillError::Config("no data: name at least one run:<dir>".into()))
}

/// One run: every scene of its catalog that has committed attempts and whose object `keep`
/// accepts, every validated grasp of those scenes in its committed shards.
pub fn load_run(dir: &Path, keep: &dyn Fn(&str) -> bool) -> Result<DistillSet, DistillError> {
    let run = RunDir::new(dir);
    let origin = format!("run:{}", dir.display());
    let bad = |message: String| DistillError::Data { origin: origin.clone(), message };
    let catalog = hugs_dataset::read_catalog(&run.catalog())?;
    let shards = run.shards()?;
    if shards.is_empty() {
        return Err(bad("no committed shard in grasps/ (is the run started?)".into()));
    }
    let mut hands: Option<BTreeMap<String, String>> = None;
    let mut rows: Vec<GraspRow> = Vec::new();
    let mut attempted: BTreeSet<String> = BTreeSet::new();
    for shard in &shards {
        let (r, meta) = hugs_dataset::read_grasps(shard)?;
        match &hands {
            None => hands = Some(meta.hands.clone()),
            Some(h) if *h != meta.hands => {
                return Err(bad(format!(
                    "{} names hands {:?}, the run's other shards {h:?}",
                    shard.display(),
                    meta.hands
                )));
            }
            Some(_) => {}
        }
        attempted.extend(r.iter().map(|r| r.scene_id.clone()));
        rows.extend(r.into_iter().filter(|r| r.success == Some(true)));
    }
    let known: BTreeSet<String> = catalog.iter().map(|s| s.scene_id.clone()).collect();
    // Only scenes with committed attempts have labels (a running or interrupted run has others).
    let (catalog, dropped): (Vec<SceneRow>, Vec<SceneRow>) =
        catalog.into_iter().filter(|s| attempted.contains(&s.scene_id)).partition(|s| keep(&s.object_id));
    let left_out: BTreeSet<String> = dropped.into_iter().map(|s| s.object_id).collect();
    let hands = hands.unwrap_or_default();
    let right_spec = hands.get("right").ok_or_else(|| bad("the run has no right hand".into()))?;
    let right = Hand::from_reference(right_spec)?;
    let left = hands.get("left").map(|s| Hand::from_reference(s)).transpose()?;
    let joint_counts = [right.model().joints().len(), left.as_ref().map_or(0, |l| l.model().joints().len())];

    // The scenes' clouds, one solid per mesh.
    let mut solids: HashMap<String, hugs_scene::Solid> = HashMap::new();
    for s in &catalog {
        if !solids.contains_key(&s.mesh_path) {
            let solid = hugs_scene::load_scene_solid(s)
                .map_err(|e| bad(format!("the solid of scene {}: {e}", s.scene_id)))?;
            solids.insert(s.mesh_path.clone(), solid);
        }
    }
    let mut scenes: Vec<SceneSample> = catalog
        .par_iter()
        .map(|s| {
            let placed = hugs_scene::place_solid(s, &solids[&s.mesh_path]);
            let cloud = camera_cloud(&placed, &s.scene_id);
            if cloud.is_empty() {
                return Err(bad(format!("no camera ray meets the object of scene {}", s.scene_id)));
            }
            let centroid = cloud.iter().sum::<Vector3<Real>>() / cloud.len() as Real;
            Ok(SceneSample {
                scene: s.clone(),
                cloud: cloud.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect(),
                centroid,
                available: [false; 4],
            })
        })
        .collect::<Result<_, _>>()?;
    let index: HashMap<&str, usize> =
        catalog.iter().enumerate().map(|(i, s)| (s.scene_id.as_str(), i)).collect();

    let mut grasps = Vec::new();
    for r in &rows {
        let Some(&scene) = index.get(r.scene_id.as_str()) else {
            if known.contains(&r.scene_id) {
                continue; // an object left out
            }
            return Err(bad(format!("a validated grasp's scene {} is not in the catalog", r.scene_id)));
        };
        let c = scenes[scene].centroid;
        let where_ = || format!("scene {} attempt {}", r.scene_id, r.attempt_index);
        let rp = r.right.as_ref().ok_or_else(|| {
            bad(format!("{}: no right hand (runs of a left hand alone are not read)", where_()))
        })?;
        let lp = if r.mode.is_bimanual() {
            let l = r
                .left
                .as_ref()
                .ok_or_else(|| bad(format!("{}: a bimanual grasp without a left hand", where_())))?;
            let lh = left
                .as_ref()
                .ok_or_else(|| bad(format!("{}: bimanual, but the run has no left hand", where_())))?;
            Some((l, lh))
        } else {
            None
        };
        let joints_ok = |p: &HandPose, n: usize| {
            [&p.pregrasp_qpos, &p.grasp_qpos, &p.squeeze_qpos].iter().all(|q| q.len() == n)
        };
        if !joints_ok(rp, joint_counts[0]) || lp.is_some_and(|(l, _)| !joints_ok(l, joint_counts[1])) {
            return Err(bad(format!("{}: joint vectors of the wrong length for the run's hands", where_())));
        }
        let pack = |wrist: fn(&HandPose) -> &[Real; 7]| {
            let (rr, pr) = mcp(&right, wrist(rp), &c);
            let l = lp.map(|(l, lh)| mcp(lh, wrist(l), &c));
            pack_pose((&rr, &pr), l.as_ref().map(|(r, p)| (r, p)))
        };
        let mut joints = Vec::with_capacity(3 * (joint_counts[0] + joint_counts[1]));
        let stages: [fn(&HandPose) -> &Vec<Real>; 3] =
            [|p| &p.pregrasp_qpos, |p| &p.grasp_qpos, |p| &p.squeeze_qpos];
        for stage in stages {
            joints.extend(stage(rp).iter().map(|v| *v as f32));
            match lp {
                Some((l, _)) => joints.extend(stage(l).iter().map(|v| *v as f32)),
                None => joints.extend(std::iter::repeat_n(0.0, joint_counts[1])),
            }
        }
        if let Some(k) = availability_index(r.mode) {
            scenes[scene].available[k] = true;
        }
        grasps.push(GraspTarget {
            scene,
            mode: r.mode,
            squeeze: pack(|p| &p.squeeze_wrist),
            pregrasp: pack(|p| &p.pregrasp_wrist),
            grasp: pack(|p| &p.grasp_wrist),
            joints,
        });
    }
    // Modes the generator does not score (Both-Three) are not trained on.
    grasps.retain(|g| AVAILABILITY_MODES.contains(&g.mode));
    Ok(DistillSet { source: origin, hands, joint_counts, scenes, grasps, left_out })
}

/// A hand's index-MCP frame for a row's wrist (the base pose), relative to `c`.
fn mcp(hand: &Hand, wrist: &[Real; 7], c: &Vector3<Real>) -> (nalgebra::Matrix3<Real>, Vector3<Real>) {
    let m: Isometry3<Real> = pose_from_xyzq(wrist) * hand.index_mcp();
    (m.rotation.to_rotation_matrix().into_inner(), m.translation.vector - c)
}
