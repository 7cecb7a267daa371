//! The lift-test scene: assembled ([`assembly`]) and compiled once per scene and hand set, run per
//! grasp row ([`protocol`]), exported for a viewer ([`export`]).

use std::path::Path;
use std::sync::Arc;

use hugs_hand::{Hands, Side};
use hugs_mujoco::mujoco_rs::prelude::*;
use hugs_schemas::{ContactMode, FailureReason, GraspRow, SceneRow};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::object::ConvexPieces;
use crate::{Real, SimConfig, SimError};

mod assembly;
mod export;
mod protocol;

use assembly::{base_joint, build_spec, mujoco_err};
pub use export::export_scene;

/// MuJoCo data of a [`LiftScene`]; one per thread.
pub type SimData = MjData<Arc<MjModel>>;

/// The verdict of one lift test.
#[derive(Clone, Debug, PartialEq)]
pub struct SimOutcome {
    /// Whether the grasp held the object through the lift.
    pub success: bool,
    /// Why it failed.
    pub failure: Option<FailureReason>,
    /// Height the object rose, m.
    pub lift_height_m: Option<Real>,
    /// Position change of the object relative to the (right) palm, m.
    pub position_deviation_m: Option<Real>,
    /// Rotation of the object relative to the (right) palm, degrees.
    pub rotation_deviation_deg: Option<Real>,
    /// Largest hand–object or hand–hand penetration at the pregrasp or grasp configuration, m.
    pub initial_penetration_m: Option<Real>,
    /// Simulated time, s.
    pub sim_time_s: Real,
    /// Simulation steps taken.
    pub steps: u32,
}

impl SimOutcome {
    fn failed(reason: FailureReason) -> Self {
        Self {
            success: false,
            failure: Some(reason),
            lift_height_m: None,
            position_deviation_m: None,
            rotation_deviation_deg: None,
            initial_penetration_m: None,
            sim_time_s: 0.0,
            steps: 0,
        }
    }

    /// Writes the outcome into the simulation columns of `row`.
    pub fn apply(&self, row: &mut GraspRow) {
        row.simulated = true;
        row.success = Some(self.success);
        row.failure_reason = self.failure;
        row.lift_height_m = self.lift_height_m;
        row.position_deviation_m = self.position_deviation_m;
        row.rotation_deviation_deg = self.rotation_deviation_deg;
        row.initial_penetration_m = self.initial_penetration_m;
        row.sim_time_s = Some(self.sim_time_s);
    }
}

/// Where the assembled spec takes the hand meshes from.
enum MeshFiles<'a> {
    /// The description's own files, by absolute path.
    InPlace,
    /// Copies under `<dir>/meshes/`, referenced relative to `<dir>`.
    CopyInto(&'a Path),
}

/// Indices of one hand in the compiled model.
#[derive(Clone, Debug)]
struct Slot {
    side: Side,
    /// qpos (= qvel, all scalar joints) address of the six base joints.
    base_qpos: usize,
    /// ctrl index of the six base actuators.
    base_ctrl: usize,
    /// Per hand joint: qpos address, None for a locked joint that was removed.
    joint_qpos: Vec<Option<usize>>,
    /// Per hand joint: ctrl index.
    joint_ctrl: Vec<Option<usize>>,
    /// Palm body id.
    palm: usize,
    /// Hand joint count (the joint vector's length).
    dof: usize,
    /// Per contact mode (`ContactMode as usize`): the bodies of the hand's active fingertips.
    tips: Vec<Vec<i32>>,
    /// Pose of the root body in the base (wrist) frame: the description's own offset, which the
    /// base joints follow.
    root_offset: Isometry3<Real>,
}

/// One phase of the protocol: targets at its start, at its end, duration (s).
type Phase<'a> = (&'a [Vec<Real>], &'a [Vec<Real>], Real);

/// The contacts of one state, summarized.
#[derive(Default)]
struct ContactSummary {
    /// Largest hand–object or hand–hand penetration, m.
    cross: Real,
    /// Largest penetration between links of one hand, m.
    own: Real,
    /// Some hand touches the object.
    object_held: bool,
    /// The object touches the table.
    object_on_table: bool,
}

/// How near a hand geom must come to the object to count as touching it, metres: MuJoCo's
/// contacts need the geoms to overlap, and a grasp's pads rest on the surface.
pub const TOUCH_DISTANCE: Real = 0.001;

/// What of one hand touches the object ([`LiftScene::touches`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Touch {
    /// The hand's bodies with a collision geom within [`TOUCH_DISTANCE`] of the object or in it.
    pub bodies: usize,
    /// Of those, the bodies of the mode's active fingertips.
    pub tips: usize,
    /// The mode's active fingertips of this hand.
    pub active: usize,
    /// The deepest penetration of a hand geom into the object, metres (0 when none penetrates).
    pub penetration: Real,
}

impl Touch {
    /// At least `min_tips` of the hand's active fingertips touch (all of them, when the mode has
    /// fewer): the grasp check's test ([`SimConfig::min_grasp_tips`]).
    pub fn fingertips_touch(&self, min_tips: u32) -> bool {
        self.tips >= (min_tips as usize).min(self.active)
    }
}

/// Who a body belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Owner {
    World,
    Object,
    Hand(usize),
}

/// A compiled lift-test scene: one hand set, one object in one pose at one scale. Build once per
/// scene, then [`LiftScene::run`] every grasp of the scene with a [`SimData`] per thread.
pub struct LiftScene {
    model: Arc<MjModel>,
    /// The model's step with the main solver warm-started from its own last solution.
    split: hugs_mujoco::SplitStep,
    scene_id: String,
    slots: Vec<Slot>,
    object_body: usize,
    object_qpos: usize,
    object_pose: Isometry3<Real>,
    /// Owner of every geom.
    geom_owner: Vec<Owner>,
    config: SimConfig,
    object_mass: Real,
}

impl LiftScene {
    /// Assembles and compiles the lift-test scene of `hands` around `scene`'s object.
    pub fn build(
        hands: Hands<'_>,
        scene: &SceneRow,
        pieces: &ConvexPieces,
        config: &SimConfig,
    ) -> Result<LiftScene, SimError> {
        crate::check_mujoco()?;
        let (mut spec, prefixes) = build_spec(hands, scene, pieces, config, &MeshFiles::InPlace)?;
        let model = spec.compile().map_err(mujoco_err(&scene.scene_id))?;
        Self::from_model(model, hands, &prefixes, scene, config)
    }

    fn from_model(
        model: MjModel,
        hands: Hands<'_>,
        prefixes: &[&str],
        scene: &SceneRow,
        config: &SimConfig,
    ) -> Result<LiftScene, SimError> {
        let missing = |what: String| SimError::Mujoco {
            scene: scene.scene_id.clone(),
            message: format!("the compiled scene has no {what}"),
        };
        let id = |kind: MjtObjBase, name: &str| model.name_to_id(kind, name);
        let mut slots = Vec::new();
        for (hand, prefix) in hands.list().into_iter().zip(prefixes) {
            let base = format!("{prefix}{}", base_joint("x"));
            let base_joint =
                id(MjtObjBase::mjOBJ_JOINT, &base).ok_or_else(|| missing(format!("joint {base}")))?;
            let base_ctrl =
                id(MjtObjBase::mjOBJ_ACTUATOR, &base).ok_or_else(|| missing(format!("actuator {base}")))?;
            let mut joint_qpos = Vec::new();
            let mut joint_ctrl = Vec::new();
            for joint in hand.model().joints() {
                let j = id(MjtObjBase::mjOBJ_JOINT, &format!("{prefix}{}", joint.name));
                joint_qpos.push(j.map(|j| model.jnt_qposadr()[j] as usize));
                joint_ctrl.push(id(MjtObjBase::mjOBJ_ACTUATOR, &format!("{prefix}A_{}", joint.name)));
            }
            let palm_name = format!("{prefix}{}", hand.config().palm_link);
            let palm =
                id(MjtObjBase::mjOBJ_BODY, &palm_name).ok_or_else(|| missing(format!("body {palm_name}")))?;
            let mut tips = Vec::new();
            for mode in ContactMode::ALL {
                let mut bodies = Vec::new();
                for &k in hand.mode_contacts(mode) {
                    let link = &hand.model().links()[hand.fingertips()[k].link].name;
                    let name = format!("{prefix}{link}");
                    bodies.push(
                        id(MjtObjBase::mjOBJ_BODY, &name).ok_or_else(|| missing(format!("body {name}")))?
                            as i32,
                    );
                }
                tips.push(bodies);
            }
            let root = hand.model().links().iter().position(|l| l.parent.is_none()).unwrap_or(0);
            slots.push(Slot {
                root_offset: hand.model().links()[root].offset,
                side: hand.side(),
                base_qpos: model.jnt_qposadr()[base_joint] as usize,
                base_ctrl,
                joint_qpos,
                joint_ctrl,
                palm,
                dof: hand.model().dof(),
                tips,
            });
        }
        let object_body =
            id(MjtObjBase::mjOBJ_BODY, "object").ok_or_else(|| missing("object body".into()))?;
        let free =
            id(MjtObjBase::mjOBJ_JOINT, "object_free").ok_or_else(|| missing("object joint".into()))?;
        let object_qpos = model.jnt_qposadr()[free] as usize;
        let roots = model.body_rootid();
        let root_of_slot: Vec<usize> = slots.iter().map(|s| roots[s.palm] as usize).collect();
        let mut body_owner = vec![Owner::World; model.ffi().nbody as usize];
        for (b, owner) in body_owner.iter_mut().enumerate() {
            let root = roots[b] as usize;
            if root == object_body {
                *owner = Owner::Object;
            } else if let Some(k) = root_of_slot.iter().position(|&r| r == root && r != 0) {
                *owner = Owner::Hand(k);
            }
        }
        let geom_owner = model.geom_bodyid().iter().map(|&b| body_owner[b as usize]).collect();
        let [w, x, y, z] = scene.quaternion;
        let object_pose = Isometry3::from_parts(
            Translation3::from(Vector3::from(scene.position)),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        );
        let object_mass = model.body_mass()[object_body];
        let model = Arc::new(model);
        Ok(LiftScene {
            split: hugs_mujoco::SplitStep::new(
                model.clone(),
                if config.own_noslip {
                    hugs_mujoco::NoslipPass::Own
                } else {
                    hugs_mujoco::NoslipPass::Mujoco
                },
            ),
            model,
            scene_id: scene.scene_id.clone(),
            slots,
            object_body,
            object_qpos,
            object_pose,
            geom_owner,
            config: config.clone(),
            object_mass,
        })
    }

    /// A fresh MuJoCo data for this scene.
    pub fn new_data(&self) -> SimData {
        MjData::new(self.model.clone())
    }

    /// The compiled model.
    pub fn model(&self) -> &MjModel {
        &self.model
    }

    /// Simulated mass of the object, kg.
    pub fn object_mass(&self) -> Real {
        self.object_mass
    }

    /// The scene id.
    pub fn scene_id(&self) -> &str {
        &self.scene_id
    }
}
