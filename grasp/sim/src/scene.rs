//! Scene assembly (MuJoCo model editing), the lift-test protocol, and the MJCF export.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use hugs_hand::{Hand, Side};
use hugs_schemas::{FailureReason, GraspRow, HandPose, SceneRow};
use mujoco_rs::mujoco_c::{mjNEQDATA, mjNPOLY};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_editing::{MjsBody, MjtLimited, PositionConfig};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::object::ConvexPieces;
use crate::{Real, SimConfig, SimError};

/// The hand(s) of a scene: one, or a right and a left hand.
#[derive(Clone, Copy)]
pub enum SimHands<'a> {
    /// One hand (right or left).
    Single(&'a Hand),
    /// A right and a left hand.
    Both(&'a Hand, &'a Hand),
}

impl<'a> SimHands<'a> {
    fn list(&self) -> Vec<&'a Hand> {
        match *self {
            SimHands::Single(h) => vec![h],
            SimHands::Both(r, l) => vec![r, l],
        }
    }
}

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
    split: hugs_hand::SplitStep,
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

const BASE_JOINTS: [(&str, bool, [Real; 3]); 6] = [
    ("x", true, [1.0, 0.0, 0.0]),
    ("y", true, [0.0, 1.0, 0.0]),
    ("z", true, [0.0, 0.0, 1.0]),
    ("yaw", false, [0.0, 0.0, 1.0]),
    ("pitch", false, [0.0, 1.0, 0.0]),
    ("roll", false, [1.0, 0.0, 0.0]),
];

fn side_name(side: Side) -> &'static str {
    match side {
        Side::Right => "right",
        Side::Left => "left",
    }
}

/// The name prefix of a hand's elements: none when the hand is alone; `rh_`/`lh_` where two
/// hands share a scene (their descriptions may name meshes, materials and classes alike).
fn hand_prefix(hand: &Hand, two_hands: bool) -> &'static str {
    match (two_hands, hand.side()) {
        (false, _) => "",
        (true, Side::Right) => "rh_",
        (true, Side::Left) => "lh_",
    }
}

fn poly(first: Real) -> [Real; mjNPOLY as usize + 1] {
    let mut a = [0.0; mjNPOLY as usize + 1];
    a[0] = first;
    a
}

fn mujoco_err(scene: &str) -> impl Fn(MjEditError) -> SimError + '_ {
    move |e| SimError::Mujoco { scene: scene.to_owned(), message: e.to_string() }
}

/// Base joint name (before any prefix).
fn base_joint(axis: &str) -> String {
    format!("hugs_base_{axis}")
}

/// A hand's description prepared for the scene: free joint, keyframes and own actuators removed,
/// locked joints removed (or pinned), mesh files resolved, every body gravity-compensated, the six
/// base joints on the root body, and the position actuators of the base and of every finger
/// joint. Names are the description's own; attaching adds a prefix to all of them.
fn hand_spec(
    hand: &Hand,
    config: &SimConfig,
    meshes: &MeshFiles<'_>,
    err: &dyn Fn(MjEditError) -> SimError,
) -> Result<MjSpec, SimError> {
    let (mut hs, pinned) = hugs_hand::simulation_spec(hand)?;
    set_options(&mut hs, config);
    let degrees = hs.compiler().degree();
    let desc_dir = hand.description().parent().map(Path::to_path_buf).unwrap_or_default();
    let meshdir = desc_dir.join(hs.compiler().meshdir());
    hs.compiler_mut().set_meshdir("");
    if let MeshFiles::CopyInto(dir) = meshes {
        hs.set_modelfiledir(&format!("{}/", dir.display()));
    }
    for mesh in hs.mesh_iter_mut() {
        let file = mesh.file().to_owned();
        if file.is_empty() {
            continue;
        }
        let source = if Path::new(&file).is_absolute() { PathBuf::from(&file) } else { meshdir.join(&file) };
        let target = match meshes {
            MeshFiles::InPlace => source.display().to_string(),
            MeshFiles::CopyInto(dir) => {
                let rel = PathBuf::from("meshes").join(format!("{}_{}", hand.name(), source_name(&source)));
                std::fs::create_dir_all(dir.join("meshes"))
                    .and_then(|()| std::fs::copy(&source, dir.join(&rel)).map(|_| ()))
                    .map_err(|source| SimError::Io { path: dir.join(&rel), source })?;
                rel.display().to_string()
            }
        };
        mesh.set_file(&target);
    }
    gravity_compensate(hs.world_body_mut());
    let roots = hs.world_body_mut().body_iter_mut().count();
    if roots != 1 {
        return Err(SimError::Input(format!(
            "hand {}: the description has {roots} root bodies; the lift test needs exactly one",
            hand.name()
        )));
    }
    let root = hs.world_body_mut().body_iter_mut().next().expect("one root body");
    for (name, slide, axis) in BASE_JOINTS {
        root.add_joint()
            .with_name(&base_joint(name))
            .with_type(if slide { MjtJoint::mjJNT_SLIDE } else { MjtJoint::mjJNT_HINGE })
            .with_axis(axis)
            .with_damping(poly(if slide { config.base_damping_slide } else { config.base_damping_hinge }))
            .with_armature(0.01)
            .with_frictionloss(0.0);
    }
    // The base joints must come first in the root body (qpos order = body order, then joint
    // order); the root body had no joint left once its free joint was removed.
    for (joint, value) in pinned {
        let eq = hs.add_equality().with_name(&format!("lock_{joint}"));
        eq.set_type(MjtEq::mjEQ_JOINT);
        eq.set_objtype(MjtObjBase::mjOBJ_JOINT);
        eq.set_name1(&joint);
        let mut data = [0.0; mjNEQDATA as usize];
        data[0] = value;
        eq.with_data(data);
    }
    for [a, b] in &hand.config().exclude_contacts {
        hs.add_exclude().with_bodyname1(a).with_bodyname2(b);
    }
    for (name, slide, _) in BASE_JOINTS {
        let kp = if slide { config.base_kp_slide } else { config.base_kp_hinge };
        let act = hs.add_actuator().with_name(&base_joint(name));
        act.set_trntype(MjtTrn::mjTRN_JOINT);
        act.set_target(&base_joint(name));
        // kv explicit: an actuator added to the hand's spec would otherwise take the
        // description's default position class (LEAP's sets kv 5.6).
        act.set_to_position(PositionConfig { kp, kv: Some(0.0), ..Default::default() }).map_err(err)?;
    }
    let (kp, force) = (hand.finger_kp(), hand.finger_force_range());
    for (j, joint) in hand.model().joints().iter().enumerate() {
        if hand.locked_joints().contains(&j) {
            continue;
        }
        let act = hs.add_actuator().with_name(&format!("A_{}", joint.name));
        act.set_trntype(MjtTrn::mjTRN_JOINT);
        act.set_target(&joint.name);
        act.set_to_position(PositionConfig { kp, kv: Some(config.finger_kv), ..Default::default() })
            .map_err(err)?;
        if let Some((lo, hi)) = joint.limits {
            // The spec holds angles in the description's unit; the compiler converts them.
            let unit = if degrees && joint.kind == hugs_hand::JointKind::Hinge {
                180.0 / std::f64::consts::PI
            } else {
                1.0
            };
            act.set_ctrllimited(MjtLimited::mjLIMITED_TRUE);
            act.with_ctrlrange([lo * unit, hi * unit]);
        }
        act.set_forcelimited(MjtLimited::mjLIMITED_TRUE);
        act.with_forcerange(force);
    }
    Ok(hs)
}

fn set_options(spec: &mut MjSpec, config: &SimConfig) {
    let opt = spec.option_mut();
    opt.timestep = config.timestep;
    opt.integrator = MjtIntegrator::mjINT_IMPLICITFAST as i32;
    opt.cone = MjtCone::mjCONE_ELLIPTIC as i32;
    opt.noslip_iterations = config.noslip_iterations;
    opt.impratio = config.impratio;
    opt.tolerance = config.solver_tolerance;
    opt.iterations = config.solver_iterations;
    opt.ccd_tolerance = config.ccd_tolerance;
}

/// Assembles the scene spec. Returns it with the name prefix of each hand. A single hand's spec
/// becomes the scene (its names stay as they are); two hands are attached to a fresh spec with the
/// prefixes `rh_` and `lh_`.
fn build_spec(
    hands: SimHands<'_>,
    scene: &SceneRow,
    pieces: &ConvexPieces,
    config: &SimConfig,
    meshes: &MeshFiles<'_>,
) -> Result<(MjSpec, Vec<&'static str>), SimError> {
    let err = mujoco_err(&scene.scene_id);
    let list = hands.list();
    let two = list.len() == 2;
    if two && list[0].side() == list[1].side() {
        return Err(SimError::Input("a bimanual scene needs a right and a left hand".into()));
    }
    let mut prefixes = Vec::new();
    let mut spec = if two {
        let mut spec = MjSpec::new();
        spec.compiler_mut().set_autolimits(true);
        set_options(&mut spec, config);
        if let MeshFiles::CopyInto(dir) = meshes {
            spec.set_modelfiledir(&format!("{}/", dir.display()));
        }
        for hand in &list {
            let prefix = hand_prefix(hand, true);
            let mut hs = hand_spec(hand, config, meshes, &err)?;
            spec.world_body_mut().attach_by_deep_copy(&mut hs, prefix, "").map_err(&err)?;
            prefixes.push(prefix);
        }
        spec
    } else {
        prefixes.push("");
        hand_spec(list[0], config, meshes, &err)?
    };
    spec.set_modelname(&format!("hugs lift test: {}", scene.scene_id));

    // Every contact parameter of the table and the object is set: in a single-hand scene they
    // live in the hand's spec and would otherwise take its default geom class (LEAP's sets
    // solref 0.0001 and solimp 0.999, under which its pinches squirt the object out).
    let world = spec.world_body_mut();
    world
        .add_geom()
        .with_name("table")
        .with_type(MjtGeomBase::mjGEOM_PLANE)
        .with_size([1.0, 1.0, 0.05])
        .with_friction(config.friction)
        .with_condim(config.condim)
        .with_solref(config.solref)
        .with_solimp(config.solimp)
        .with_priority(1)
        .with_rgba([0.55, 0.5, 0.45, 1.0]);
    let total_volume: Real = pieces.volumes.iter().sum();
    let object = world.add_body().with_name("object").with_pos(scene.position).with_quat(scene.quaternion);
    object.add_free_joint().with_name("object_free");
    for (k, volume) in pieces.volumes.iter().enumerate() {
        object
            .add_geom()
            .with_name(&format!("object_piece{k}"))
            .with_type(MjtGeomBase::mjGEOM_MESH)
            .with_meshname(&format!("object_piece{k}"))
            .with_friction(config.friction)
            .with_condim(config.condim)
            .with_solref(config.solref)
            .with_solimp(config.solimp)
            .with_priority(1)
            .with_mass(scene.mass * volume / total_volume)
            .with_rgba([0.85, 0.45, 0.2, 1.0]);
    }
    for (k, piece) in pieces.pieces.iter().enumerate() {
        let f = scene.scale_factor;
        let verts: Vec<f32> =
            piece.vertices.iter().flat_map(|v| [v.x * f, v.y * f, v.z * f]).map(|x| x as f32).collect();
        let faces: Vec<i32> = piece.faces.iter().flat_map(|t| t.map(|i| i as i32)).collect();
        let mesh = spec.add_mesh().with_name(&format!("object_piece{k}"));
        mesh.set_uservert(&verts);
        mesh.set_userface(&faces);
    }
    Ok((spec, prefixes))
}

/// Sets `gravcomp = 1` on every body below `body`.
fn gravity_compensate(body: &mut MjsBody) {
    for child in body.body_iter_mut() {
        child.set_gravcomp(1.0);
        gravity_compensate(child);
    }
}

fn source_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "mesh".into())
}

impl LiftScene {
    /// Assembles and compiles the lift-test scene of `hands` around `scene`'s object.
    pub fn build(
        hands: SimHands<'_>,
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
        hands: SimHands<'_>,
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
            split: hugs_hand::SplitStep::new(model.clone()),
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

    /// The hand poses of `row` for this scene's slots, checked: present, of the right length,
    /// finite, with unit-normalizable quaternions.
    fn poses<'r>(&self, row: &'r GraspRow) -> Result<Vec<&'r HandPose>, String> {
        let mut out = Vec::new();
        for slot in &self.slots {
            let pose = match slot.side {
                Side::Right => row.right.as_ref(),
                Side::Left => row.left.as_ref(),
            }
            .ok_or_else(|| format!("the row has no {} hand", side_name(slot.side)))?;
            for (what, q) in [
                ("pregrasp", &pose.pregrasp_qpos),
                ("grasp", &pose.grasp_qpos),
                ("squeeze", &pose.squeeze_qpos),
            ] {
                if q.len() != slot.dof {
                    return Err(format!("{what} joints: {} values for a hand of {}", q.len(), slot.dof));
                }
                if q.iter().any(|v| !v.is_finite()) {
                    return Err(format!("{what} joints are not finite"));
                }
            }
            for (what, w) in [
                ("pregrasp", &pose.pregrasp_wrist),
                ("grasp", &pose.grasp_wrist),
                ("squeeze", &pose.squeeze_wrist),
            ] {
                let qn = (w[3] * w[3] + w[4] * w[4] + w[5] * w[5] + w[6] * w[6]).sqrt();
                if w.iter().any(|v| !v.is_finite()) || !(0.5..=2.0).contains(&qn) {
                    return Err(format!("{what} wrist pose {w:?} is not a pose"));
                }
            }
            out.push(pose);
        }
        let expect_left = self.slots.iter().any(|s| s.side == Side::Left);
        let expect_right = self.slots.iter().any(|s| s.side == Side::Right);
        if (row.left.is_some() && !expect_left) || (row.right.is_some() && !expect_right) {
            return Err("the row has a hand this scene does not".into());
        }
        Ok(out)
    }

    /// Sets qpos (and ctrl) of the hands to a phase's wrist poses and joints, the object at its
    /// scene pose, velocities zero; runs `mj_forward`.
    fn set_state(
        &self,
        data: &mut SimData,
        wrists: &[[Real; 7]],
        joints: &[&[Real]],
        reference: Option<&[[Real; 6]]>,
    ) {
        data.reset();
        let qpos = data.qpos_mut();
        let p = self.object_pose.translation.vector;
        let q = self.object_pose.rotation.quaternion();
        qpos[self.object_qpos..self.object_qpos + 7].copy_from_slice(&[p.x, p.y, p.z, q.w, q.i, q.j, q.k]);
        let mut ctrl_values = Vec::new();
        for (k, slot) in self.slots.iter().enumerate() {
            let base = base_coordinates(&wrists[k], &slot.root_offset, reference.map(|r| &r[k]));
            qpos[slot.base_qpos..slot.base_qpos + 6].copy_from_slice(&base);
            for (j, adr) in slot.joint_qpos.iter().enumerate() {
                if let Some(a) = adr {
                    qpos[*a] = joints[k][j];
                }
            }
            ctrl_values.push(base);
        }
        let ctrl = data.ctrl_mut();
        for (k, slot) in self.slots.iter().enumerate() {
            ctrl[slot.base_ctrl..slot.base_ctrl + 6].copy_from_slice(&ctrl_values[k]);
            for (j, c) in slot.joint_ctrl.iter().enumerate() {
                if let Some(c) = c {
                    ctrl[*c] = joints[k][j];
                }
            }
        }
        data.forward();
    }

    /// Contacts of the current state: (largest hand–object or hand–hand penetration, largest
    /// penetration between links of one hand).
    fn penetrations(&self, data: &SimData) -> (Real, Real) {
        let s = self.contacts(data);
        (s.cross, s.own)
    }

    /// What the contacts of the current state say.
    fn contacts(&self, data: &SimData) -> ContactSummary {
        let mut s = ContactSummary::default();
        for c in data.contact() {
            let a = self.geom_owner[c.geom[0] as usize];
            let b = self.geom_owner[c.geom[1] as usize];
            match (a, b) {
                (Owner::Hand(_), Owner::Object) | (Owner::Object, Owner::Hand(_)) => s.object_held = true,
                (Owner::World, Owner::Object) | (Owner::Object, Owner::World) => s.object_on_table = true,
                _ => {}
            }
            let depth = -c.dist;
            if depth <= 0.0 {
                continue;
            }
            match (a, b) {
                (Owner::Hand(i), Owner::Hand(j)) if i == j => s.own = s.own.max(depth),
                (Owner::Hand(_), Owner::Hand(_))
                | (Owner::Hand(_), Owner::Object)
                | (Owner::Object, Owner::Hand(_)) => s.cross = s.cross.max(depth),
                _ => {}
            }
        }
        s
    }

    fn pose_of(&self, data: &SimData, body: usize) -> Isometry3<Real> {
        let p = data.xpos()[body];
        let q = data.xquat()[body];
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
        )
    }

    /// Sets the ctrl of every hand to `a + t (b − a)` (base and joints).
    fn set_ctrl(&self, data: &mut SimData, a: &[Vec<Real>], b: &[Vec<Real>], t: Real) {
        let ctrl = data.ctrl_mut();
        for (k, slot) in self.slots.iter().enumerate() {
            for i in 0..6 {
                ctrl[slot.base_ctrl + i] = a[k][i] + t * (b[k][i] - a[k][i]);
            }
            for (j, c) in slot.joint_ctrl.iter().enumerate() {
                if let Some(c) = c {
                    ctrl[*c] = a[k][6 + j] + t * (b[k][6 + j] - a[k][6 + j]);
                }
            }
        }
    }

    /// Runs the lift test of one grasp row (DESIGN.md §7):
    ///
    /// 1. invalid input (missing hand, wrong joint count, non-finite values) → `invalid-input`;
    /// 2. at the grasp and at the pregrasp configuration, hand–object or hand–hand penetration
    ///    over `max_initial_penetration` → `initial-penetration`; links of one hand penetrating
    ///    each other over `self_collision_depth` → `self-collision`;
    /// 3. from the pregrasp state the position targets move to the grasp (`close_s`), to the
    ///    squeeze (`squeeze_s`), then the bases rise by `lift_height` (`lift_s`) and hold
    ///    (`hold_s`); self collision at any step ends the test (`self-collision`), and a non-finite
    ///    or exploding state or a MuJoCo warning ends it as `unstable`; once the lift has begun,
    ///    an object that has rested on the table untouched by any hand for `drop_exit_s` ends it
    ///    as `dropped` (the metrics are those of that step);
    /// 4. the object must have risen at least `min_lift_fraction · lift_height` (else `dropped`),
    ///    and its pose relative to the (right) palm may differ from the one at the grasp
    ///    configuration by less than `max_position_deviation` (else `slipped`) and
    ///    `max_rotation_deviation_deg` (else `rotated`).
    ///
    /// `data` comes from this scene's [`LiftScene::new_data`] (with `solver_own_warm_start`,
    /// another scene's data panics).
    pub fn run(&self, data: &mut SimData, row: &GraspRow) -> SimOutcome {
        self.run_observed(data, row, &mut |_, _| {})
    }

    /// [`LiftScene::run`], calling `observe(phase, data)` at the end of each simulated phase
    /// (0 close, 1 squeeze, 2 lift, 3 hold) and at the step that ends the test early: for
    /// diagnostics and recordings.
    pub fn run_observed(
        &self,
        data: &mut SimData,
        row: &GraspRow,
        observe: &mut dyn FnMut(usize, &SimData),
    ) -> SimOutcome {
        let c = &self.config;
        let poses = match self.poses(row) {
            Ok(p) => p,
            Err(why) => {
                tracing::debug!(scene = self.scene_id, attempt = row.attempt_index, "invalid input: {why}");
                return SimOutcome::failed(FailureReason::InvalidInput);
            }
        };
        let wrists =
            |f: fn(&HandPose) -> [Real; 7]| -> Vec<[Real; 7]> { poses.iter().map(|p| f(p)).collect() };
        let pre_w = wrists(|p| p.pregrasp_wrist);
        let grasp_w = wrists(|p| p.grasp_wrist);
        let squeeze_w = wrists(|p| p.squeeze_wrist);
        let pre_q: Vec<&[Real]> = poses.iter().map(|p| p.pregrasp_qpos.as_slice()).collect();
        let grasp_q: Vec<&[Real]> = poses.iter().map(|p| p.grasp_qpos.as_slice()).collect();
        let squeeze_q: Vec<&[Real]> = poses.iter().map(|p| p.squeeze_qpos.as_slice()).collect();

        // Targets per phase: [base(6), joints..] per hand; Euler angles unwrapped against the
        // pregrasp's so that interpolation takes the short way.
        let pre_base: Vec<[Real; 6]> =
            pre_w.iter().zip(&self.slots).map(|(w, s)| base_coordinates(w, &s.root_offset, None)).collect();
        let target = |w: &[[Real; 7]], q: &[&[Real]], lift: Real| -> Vec<Vec<Real>> {
            w.iter()
                .zip(q)
                .zip(pre_base.iter().zip(&self.slots))
                .map(|((w, q), (r, slot))| {
                    let mut lifted = *w;
                    lifted[2] += lift;
                    let mut b = base_coordinates(&lifted, &slot.root_offset, Some(r)).to_vec();
                    b.extend_from_slice(q);
                    b
                })
                .collect()
        };
        let t_pre = target(&pre_w, &pre_q, 0.0);
        let t_grasp = target(&grasp_w, &grasp_q, 0.0);
        let t_squeeze = target(&squeeze_w, &squeeze_q, 0.0);
        let t_lift = target(&squeeze_w, &squeeze_q, c.lift_height);

        // Initial checks at the grasp, then at the pregrasp configuration.
        self.set_state(data, &grasp_w, &grasp_q, Some(&pre_base));
        let (cross_g, own_g) = self.penetrations(data);
        let palm0 = self.pose_of(data, self.slots[0].palm);
        let object0 = self.pose_of(data, self.object_body);
        let relative0 = palm0.inverse() * object0;
        self.set_state(data, &pre_w, &pre_q, None);
        let (cross_p, own_p) = self.penetrations(data);
        let initial = cross_g.max(cross_p);
        let mut outcome = SimOutcome::failed(FailureReason::InitialPenetration);
        outcome.initial_penetration_m = Some(initial);
        if initial > c.max_initial_penetration {
            return outcome;
        }
        if own_g.max(own_p) > c.self_collision_depth {
            outcome.failure = Some(FailureReason::SelfCollision);
            return outcome;
        }
        let z0 = data.xpos()[self.object_body][2];

        let phases: [Phase<'_>; 4] = [
            (&t_pre, &t_grasp, c.close_s),
            (&t_grasp, &t_squeeze, c.squeeze_s),
            (&t_squeeze, &t_lift, c.lift_s),
            (&t_lift, &t_lift, c.hold_s),
        ];
        let mut steps = 0u32;
        // The last Newton solution (before noslip), the next step's warm start.
        let mut newton_qacc = Vec::new();
        // Steps since the object last touched a hand or left the table, during the lift and hold.
        let mut resting = 0u32;
        let mut rested = false;
        let rest_limit = (c.drop_exit_s / c.timestep).round() as u32;
        'phases: for (phase, (a, b, duration)) in phases.into_iter().enumerate() {
            let n = (duration / c.timestep).round().max(1.0) as u32;
            for i in 1..=n {
                self.set_ctrl(data, a, b, Real::from(i) / Real::from(n));
                self.step(data, &mut newton_qacc);
                steps += 1;
                let contacts = self.contacts(data);
                if let Some(reason) = self.check_step(data, &contacts) {
                    observe(phase, data);
                    outcome.failure = Some(reason);
                    outcome.sim_time_s = data.time();
                    outcome.steps = steps;
                    return outcome;
                }
                if phase >= 2 && rest_limit > 0 {
                    resting = if contacts.object_on_table && !contacts.object_held { resting + 1 } else { 0 };
                    if resting >= rest_limit {
                        // Dropped: the hand only rises and holds from here on.
                        rested = true;
                        observe(phase, data);
                        break 'phases;
                    }
                }
            }
            observe(phase, data);
        }
        outcome.sim_time_s = data.time();
        outcome.steps = steps;
        let palm = self.pose_of(data, self.slots[0].palm);
        let object = self.pose_of(data, self.object_body);
        let relative = palm.inverse() * object;
        let lift = object.translation.vector.z - z0;
        let dp = (relative.translation.vector - relative0.translation.vector).norm();
        let dr = relative0.rotation.angle_to(&relative.rotation).to_degrees();
        outcome.lift_height_m = Some(lift);
        outcome.position_deviation_m = Some(dp);
        outcome.rotation_deviation_deg = Some(dr);
        outcome.failure = if rested || lift < c.min_lift_fraction * c.lift_height {
            Some(FailureReason::Dropped)
        } else if dp >= c.max_position_deviation {
            Some(FailureReason::Slipped)
        } else if dr >= c.max_rotation_deviation_deg {
            Some(FailureReason::Rotated)
        } else {
            None
        };
        outcome.success = outcome.failure.is_none();
        outcome
    }

    /// One simulation step as the protocol takes it: with `solver_own_warm_start`, the main
    /// solver warm-started from `newton_qacc`, its last solution before the noslip pass
    /// ([`hugs_hand::SplitStep`]; empty after the state was set anew), else `mj_step`. Returns the
    /// main solver's iterations.
    pub fn step(&self, data: &mut SimData, newton_qacc: &mut Vec<Real>) -> u32 {
        if self.config.solver_own_warm_start {
            self.split.step(data, newton_qacc)
        } else {
            data.step();
            hugs_hand::solver_iterations(data.ffi())
        }
    }

    /// Per-step checks: diverged state or MuJoCo warning → unstable; self collision.
    fn check_step(&self, data: &SimData, contacts: &ContactSummary) -> Option<FailureReason> {
        let warned = data.warning().iter().any(|w| w.number > 0);
        if warned {
            return Some(FailureReason::Unstable);
        }
        let max_speed = self.config.max_speed;
        if data.qpos().iter().any(|v| !v.is_finite())
            || data.qvel().iter().any(|v| v.is_nan() || v.abs() > max_speed)
        {
            return Some(FailureReason::Unstable);
        }
        (contacts.own > self.config.self_collision_depth).then_some(FailureReason::SelfCollision)
    }

    /// Puts `data` in phase `phase` (0 pregrasp, 1 grasp, 2 squeeze) of `row`: hands at that
    /// phase's wrist poses and joints (targets equal), the object at its scene pose, at rest,
    /// after `mj_forward`.
    pub fn set_phase(&self, data: &mut SimData, row: &GraspRow, phase: usize) -> Result<(), SimError> {
        let poses = self.poses(row).map_err(SimError::Input)?;
        let phase = phase.min(2);
        let wrists: Vec<[Real; 7]> =
            poses.iter().map(|p| [p.pregrasp_wrist, p.grasp_wrist, p.squeeze_wrist][phase]).collect();
        let joints: Vec<&[Real]> = poses
            .iter()
            .map(|p| [&p.pregrasp_qpos, &p.grasp_qpos, &p.squeeze_qpos][phase].as_slice())
            .collect();
        self.set_state(data, &wrists, &joints, None);
        Ok(())
    }

    /// Hand–object contacts of the current state: (hand body name, penetration depth).
    pub fn object_contacts(&self, data: &SimData) -> Vec<(String, Real)> {
        let mut out = Vec::new();
        for c in data.contact() {
            let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
            let hand_geom = match (self.geom_owner[a], self.geom_owner[b]) {
                (Owner::Hand(_), Owner::Object) => a,
                (Owner::Object, Owner::Hand(_)) => b,
                _ => continue,
            };
            let body = self.model.geom_bodyid()[hand_geom] as usize;
            let name = self.model.id_to_name(MjtObjBase::mjOBJ_BODY, body).unwrap_or("?").to_string();
            out.push((name, -c.dist));
        }
        out
    }

    /// Contacts between links of one hand in the current state: (body, body, penetration depth).
    pub fn self_contacts(&self, data: &SimData) -> Vec<(String, String, Real)> {
        let name = |g: usize| {
            let body = self.model.geom_bodyid()[g] as usize;
            self.model.id_to_name(MjtObjBase::mjOBJ_BODY, body).unwrap_or("?").to_string()
        };
        data.contact()
            .iter()
            .filter_map(|c| {
                let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
                match (self.geom_owner[a], self.geom_owner[b]) {
                    (Owner::Hand(i), Owner::Hand(j)) if i == j => Some((name(a), name(b), -c.dist)),
                    _ => None,
                }
            })
            .collect()
    }

    /// World pose of the body named `name` in `data` (after `mj_forward` or a step).
    pub fn body_pose(&self, data: &SimData, name: &str) -> Option<Isometry3<Real>> {
        let id = self.model.name_to_id(MjtObjBase::mjOBJ_BODY, name)?;
        Some(self.pose_of(data, id))
    }

    /// The qpos and ctrl of a phase of `row`, for keyframes.
    fn key_state(&self, row: &GraspRow, phase: usize) -> Result<(Vec<Real>, Vec<Real>), SimError> {
        let mut data = self.new_data();
        self.set_phase(&mut data, row, phase)?;
        Ok((data.qpos().to_vec(), data.ctrl().to_vec()))
    }
}

/// Base joint coordinates `[x, y, z, yaw, pitch, roll]` that put the base (wrist) frame at `w`
/// (`[x, y, z, qw, qx, qy, qz]`). The joints sit in the root body after its description offset
/// O, so they must realize M = O⁻¹ W O: translation M.t, rotation Rz(yaw) Ry(pitch) Rx(roll) (the
/// order of the hinges). Angles are shifted by whole turns towards `reference`, when given.
fn base_coordinates(w: &[Real; 7], offset: &Isometry3<Real>, reference: Option<&[Real; 6]>) -> [Real; 6] {
    let m = offset.inverse() * hugs_hand::pose_from_xyzq(w) * offset;
    let (roll, pitch, yaw) = m.rotation.euler_angles();
    let t = m.translation.vector;
    let mut out = [t.x, t.y, t.z, yaw, pitch, roll];
    if let Some(r) = reference {
        for i in 3..6 {
            let turns = ((r[i] - out[i]) / std::f64::consts::TAU).round();
            out[i] += turns * std::f64::consts::TAU;
        }
    }
    out
}

/// Writes `<dir>/scene.xml`: the lift-test scene of `row` (hands, object, table, actuators) with
/// keyframes `pregrasp`, `grasp` and `squeeze`, the hand meshes copied to `<dir>/meshes/` and the
/// object's convex pieces inline, so that `python -m mujoco.viewer --mjcf <dir>/scene.xml` shows
/// the grasp. Returns the path of `scene.xml`.
pub fn export_scene(
    hands: SimHands<'_>,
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
