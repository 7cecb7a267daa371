//! Scene assembly with MuJoCo's model-editing API: the table, the object's convex pieces, the hand(s)
//! on position-controlled bases, the solver options (for the force-closure test: no gravity, no
//! table, the test's object mass and friction).

use std::path::{Path, PathBuf};

use hugs_hand::{Hand, Hands, Side};
use hugs_mujoco::mujoco_rs::mujoco_c::{mjNEQDATA, mjNPOLY};
use hugs_mujoco::mujoco_rs::prelude::*;
use hugs_mujoco::mujoco_rs::wrappers::mj_editing::{MjsBody, MjtLimited, PositionConfig};
use hugs_schemas::SceneRow;

use crate::object::ConvexPieces;
use crate::{Protocol, Real, SimConfig, SimError};

use super::MeshFiles;

pub(super) const BASE_JOINTS: [(&str, bool, [Real; 3]); 6] = [
    ("x", true, [1.0, 0.0, 0.0]),
    ("y", true, [0.0, 1.0, 0.0]),
    ("z", true, [0.0, 0.0, 1.0]),
    ("yaw", false, [0.0, 0.0, 1.0]),
    ("pitch", false, [0.0, 1.0, 0.0]),
    ("roll", false, [1.0, 0.0, 0.0]),
];

pub(super) fn side_name(side: Side) -> &'static str {
    match side {
        Side::Right => "right",
        Side::Left => "left",
    }
}

/// The name prefix of a hand's elements: none when the hand is alone; `rh_`/`lh_` where two
/// hands share a scene (their descriptions may name meshes, materials and classes alike).
pub(super) fn hand_prefix(hand: &Hand, two_hands: bool) -> &'static str {
    match (two_hands, hand.side()) {
        (false, _) => "",
        (true, Side::Right) => "rh_",
        (true, Side::Left) => "lh_",
    }
}

pub(super) fn poly(first: Real) -> [Real; mjNPOLY as usize + 1] {
    let mut a = [0.0; mjNPOLY as usize + 1];
    a[0] = first;
    a
}

pub(super) fn mujoco_err(scene: &str) -> impl Fn(MjEditError) -> SimError + '_ {
    move |e| SimError::Mujoco { scene: scene.to_owned(), message: e.to_string() }
}

/// Base joint name (before any prefix).
pub(super) fn base_joint(axis: &str) -> String {
    format!("hugs_base_{axis}")
}

/// A hand's description prepared for the scene: free joint, keyframes and own actuators removed,
/// locked joints removed (or pinned), mesh files resolved, every body gravity-compensated, the six
/// base joints on the root body, and the position actuators of the base and of every finger
/// joint. Names are the description's own; attaching adds a prefix to all of them.
pub(super) fn hand_spec(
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
        return Err(SimError::Hands {
            hand: hand.name().to_string(),
            message: format!("the description has {roots} root bodies; the lift test needs exactly one"),
        });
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

pub(super) fn set_options(spec: &mut MjSpec, config: &SimConfig) {
    let opt = spec.option_mut();
    opt.timestep = config.timestep;
    opt.integrator = MjtIntegrator::mjINT_IMPLICITFAST as i32;
    opt.cone = MjtCone::mjCONE_ELLIPTIC as i32;
    opt.noslip_iterations = config.noslip_iterations;
    opt.impratio = config.impratio;
    opt.tolerance = config.solver_tolerance;
    opt.iterations = config.solver_iterations;
    opt.ccd_tolerance = config.ccd_tolerance;
    if config.protocol == Protocol::ForceClosure {
        opt.gravity = [0.0; 3];
    }
}

/// Assembles the scene spec. Returns it with the name prefix of each hand. A single hand's spec
/// becomes the scene (its names stay as they are); two hands are attached to a fresh spec with the
/// prefixes `rh_` and `lh_`.
pub(super) fn build_spec(
    hands: Hands<'_>,
    scene: &SceneRow,
    pieces: &ConvexPieces,
    config: &SimConfig,
    meshes: &MeshFiles<'_>,
) -> Result<(MjSpec, Vec<&'static str>), SimError> {
    let err = mujoco_err(&scene.scene_id);
    let list = hands.list();
    let two = list.len() == 2;
    if two && list[0].side() == list[1].side() {
        return Err(SimError::Hands {
            hand: list[0].name().to_string(),
            message: format!(
                "a bimanual scene needs a right and a left hand; {} is on the same side",
                list[1].name()
            ),
        });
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
    // The force-closure test floats the object: no table, its own mass and friction.
    let fc = config.protocol == Protocol::ForceClosure;
    let (friction, mass) =
        if fc { (config.fc.friction, config.fc.object_mass) } else { (config.friction, scene.mass) };
    let world = spec.world_body_mut();
    if !fc {
        add_table(world, config);
    }
    let total_volume: Real = pieces.volumes.iter().sum();
    let object = world.add_body().with_name("object").with_pos(scene.position).with_quat(scene.quaternion);
    object.add_free_joint().with_name("object_free");
    for (k, volume) in pieces.volumes.iter().enumerate() {
        object
            .add_geom()
            .with_name(&format!("object_piece{k}"))
            .with_type(MjtGeomBase::mjGEOM_MESH)
            .with_meshname(&format!("object_piece{k}"))
            .with_friction(friction)
            .with_condim(config.condim)
            .with_solref(config.solref)
            .with_solimp(config.solimp)
            .with_priority(1)
            .with_mass(mass * volume / total_volume)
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

/// The table: a plane at z = 0 with the object's contact parameters.
fn add_table(world: &mut MjsBody, config: &SimConfig) {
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
}

/// Sets `gravcomp = 1` on every body below `body`.
pub(super) fn gravity_compensate(body: &mut MjsBody) {
    for child in body.body_iter_mut() {
        child.set_gravcomp(1.0);
        gravity_compensate(child);
    }
}

pub(super) fn source_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "mesh".into())
}
