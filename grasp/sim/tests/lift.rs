//! The lift test against the protocol: real MuJoCo, real hand descriptions, grasps made by the
//! optimizer on built-in objects.

mod common;

use common::{Fixture, fixture, shadow};
use hugs_hand::{Hand, HandSet, Hands, pose_from_xyzq};

use hugs_mujoco::mujoco_rs::prelude::MjtObjBase;
use hugs_schemas::{ContactMode, FailureReason, GraspRow, SceneRow};
use hugs_sim::{Filter, LiftScene, PieceSource, Protocol, SimConfig};
use nalgebra::Vector3;

/// The first optimizer attempt (seed 7) on the 90×60×30 mm box at 6 cm that meets the optimizer's
/// thresholds, Shadow right hand, Single-Three.
fn box_grasp(hand: &Hand) -> (Fixture, GraspRow) {
    let f = fixture("box_90x60x30mm", 0, 0.06);
    let rows = f.optimize(Hands::Single(hand), ContactMode::SingleThree, 7, 8);
    let row = rows.into_iter().find(|(_, converged)| *converged).expect("one of 8 attempts converges").0;
    (f, row)
}

#[test]
fn an_optimized_box_grasp_lifts_and_fails_with_the_hand_opened() {
    let (r, _) = shadow();
    let (f, row) = box_grasp(&r);
    let lift = f.lift(Hands::Single(&r));
    let mut data = lift.new_data();
    let o = lift.run(&mut data, &row);
    assert!(o.success, "the optimized grasp fails the lift test: {o:?}");
    let lifted = o.lift_height_m.expect("lift height");
    assert!(lifted > 0.09, "the object rose {lifted} m of 0.1");
    assert!(o.position_deviation_m.expect("deviation") < 0.01, "{o:?}");

    let mut opened = row.clone();
    let pose = opened.right.as_mut().expect("right hand");
    for q in [&mut pose.pregrasp_qpos, &mut pose.grasp_qpos, &mut pose.squeeze_qpos] {
        q.copy_from_slice(r.open_qpos());
    }
    // An open hand does not touch the box at its grasp keyframe: refused before the test runs.
    let o = lift.run(&mut data, &opened);
    assert_eq!((o.success, o.failure, o.steps), (false, Some(FailureReason::NoContact), 0), "{o:?}");
    // Without that check the test runs, and the box stays on the table.
    let c = SimConfig { grasp_check: false, ..SimConfig::default() };
    let unchecked = LiftScene::build(Hands::Single(&r), &f.scene, &f.pieces, &c).expect("lift scene");
    let o = unchecked.run(&mut unchecked.new_data(), &opened);
    assert!(!o.success, "an open hand lifted the box: {o:?}");
    assert_eq!(o.failure, Some(FailureReason::Dropped), "{o:?}");

    // The test ended once the box had rested on the table, untouched, for `drop_exit_s` of the
    // lift; run to its end, it gives the same verdict.
    let whole = ((c.close_s + c.squeeze_s + c.lift_s + c.hold_s) / c.timestep).round() as u32;
    let before_lift = ((c.close_s + c.squeeze_s) / c.timestep).round() as u32;
    assert!(o.steps < whole && o.steps > before_lift, "{} steps of {whole}", o.steps);
    let to_end = LiftScene::build(
        Hands::Single(&r),
        &f.scene,
        &f.pieces,
        &SimConfig { drop_exit_s: 0.0, ..c.clone() },
    )
    .expect("lift scene");
    let e = to_end.run(&mut to_end.new_data(), &opened);
    assert_eq!((e.success, e.failure, e.steps), (false, Some(FailureReason::Dropped), whole), "{e:?}");
}

#[test]
fn the_same_grasp_filtered_twice_gives_the_same_outcome() {
    let (r, _) = shadow();
    let (f, row) = box_grasp(&r);
    let a = f.lift(Hands::Single(&r));
    let b = f.lift(Hands::Single(&r));
    let mut da = a.new_data();
    let mut db = b.new_data();
    let first = a.run(&mut da, &row);
    // Another grasp in between: nothing of it may leak into the next run on the same data.
    let mut other = row.clone();
    other.right.as_mut().expect("right").squeeze_qpos.copy_from_slice(r.open_qpos());
    let _ = a.run(&mut da, &other);
    let again = a.run(&mut da, &row);
    let fresh = b.run(&mut db, &row);
    assert_eq!(first, again, "one scene, one data, the same grasp twice");
    assert_eq!(first, fresh, "a second scene build gives the same outcome");
}

#[test]
fn an_open_hand_beside_the_object_touches_nothing_and_drops_it() {
    let (r, _) = shadow();
    let (f, row) = box_grasp(&r);
    let mut beside = row.clone();
    let pose = beside.right.as_mut().expect("right");
    for w in [&mut pose.pregrasp_wrist, &mut pose.grasp_wrist, &mut pose.squeeze_wrist] {
        w[0] += 0.25;
    }
    for q in [&mut pose.pregrasp_qpos, &mut pose.grasp_qpos, &mut pose.squeeze_qpos] {
        q.copy_from_slice(r.open_qpos());
    }
    let lift = f.lift(Hands::Single(&r));
    let o = lift.run(&mut lift.new_data(), &beside);
    assert_eq!(o.failure, Some(FailureReason::NoContact), "{o:?}");
    let c = SimConfig { grasp_check: false, ..SimConfig::default() };
    let unchecked = LiftScene::build(Hands::Single(&r), &f.scene, &f.pieces, &c).expect("lift scene");
    let o = unchecked.run(&mut unchecked.new_data(), &beside);
    assert_eq!(o.failure, Some(FailureReason::Dropped), "{o:?}");
    assert!(o.lift_height_m.expect("lift").abs() < 0.005, "the untouched box moved: {o:?}");
    assert!(o.initial_penetration_m.expect("penetration") < 1e-3, "{o:?}");
}

#[test]
fn a_hand_pushed_2cm_into_the_object_is_rejected() {
    let (r, _) = shadow();
    let (f, row) = box_grasp(&r);
    let lift = f.lift(Hands::Single(&r));
    let mut data = lift.new_data();
    // Push the hand 2 cm along the thumb pad's inward normal: the thumb ends 2 cm deep in the box.
    let pose = row.right.as_ref().expect("right");
    let model = r.model();
    let mut state = model.new_state();
    model.forward(&pose_from_xyzq(&pose.grasp_wrist), &pose.grasp_qpos, &mut state);
    let thumb = &r.fingertips()[0];
    let towards = state.link_pose(thumb.link).rotation * thumb.normal.into_inner() * 0.02;
    let mut pushed = row.clone();
    let pose = pushed.right.as_mut().expect("right");
    for w in [&mut pose.pregrasp_wrist, &mut pose.grasp_wrist, &mut pose.squeeze_wrist] {
        for k in 0..3 {
            w[k] += towards[k];
        }
    }
    let o = lift.run(&mut data, &pushed);
    assert_eq!(o.failure, Some(FailureReason::InitialPenetration), "{o:?}");
    let depth = o.initial_penetration_m.expect("depth");
    assert!(depth > 0.01, "penetration {depth} m");

    // 4 mm in is within the 1 cm allowed at the start of the test, but a grasp keyframe that deep
    // in the object is not a grasp: the grasp check refuses it (MuJoCo's geom distance).
    let mut pushed = row.clone();
    let pose = pushed.right.as_mut().expect("right");
    for k in 0..3 {
        pose.grasp_wrist[k] += towards[k] * 0.2;
    }
    let o = lift.run(&mut data, &pushed);
    assert_eq!(o.failure, Some(FailureReason::InitialPenetration), "{o:?}");
    let depth = o.initial_penetration_m.expect("depth");
    assert!((0.002..0.01).contains(&depth), "penetration {depth} m");
    let unchecked = LiftScene::build(
        Hands::Single(&r),
        &f.scene,
        &f.pieces,
        &SimConfig { grasp_check: false, ..SimConfig::default() },
    )
    .expect("lift scene");
    let o = unchecked.run(&mut unchecked.new_data(), &pushed);
    assert_ne!(o.failure, Some(FailureReason::InitialPenetration), "{o:?}");
}

#[test]
fn non_finite_or_misshapen_input_is_invalid_input() {
    let (r, _) = shadow();
    let (f, row) = box_grasp(&r);
    let lift = f.lift(Hands::Single(&r));
    let mut data = lift.new_data();
    let mut nan = row.clone();
    nan.right.as_mut().expect("right").grasp_qpos[3] = f64::NAN;
    let mut inf = row.clone();
    inf.right.as_mut().expect("right").squeeze_wrist[1] = f64::INFINITY;
    let mut short = row.clone();
    short.right.as_mut().expect("right").pregrasp_qpos.pop();
    let mut zero_quat = row.clone();
    zero_quat.right.as_mut().expect("right").grasp_wrist[3..].copy_from_slice(&[0.0; 4]);
    let mut no_hand = row.clone();
    no_hand.right = None;
    for (what, bad) in [
        ("NaN joint", nan),
        ("infinite wrist", inf),
        ("short joints", short),
        ("zero quaternion", zero_quat),
        ("no hand", no_hand),
    ] {
        let o = lift.run(&mut data, &bad);
        assert_eq!(o.failure, Some(FailureReason::InvalidInput), "{what}: {o:?}");
        assert!(!o.success);
    }
    // The data is still usable afterwards.
    assert!(lift.run(&mut data, &row).success);
}

#[test]
fn the_simulated_hand_stands_where_the_optimizer_put_it() {
    let (r, _) = shadow();
    let (f, row) = box_grasp(&r);
    let lift = f.lift(Hands::Single(&r));
    let mut data = lift.new_data();
    let pose = row.right.as_ref().expect("right");
    for (phase, wrist, q) in
        [(0, &pose.pregrasp_wrist, &pose.pregrasp_qpos), (1, &pose.grasp_wrist, &pose.grasp_qpos)]
    {
        lift.set_phase(&mut data, &row, phase).expect("phase");
        let model = r.model();
        let mut state = model.new_state();
        model.forward(&pose_from_xyzq(wrist), q, &mut state);
        for name in ["rh_palm", "rh_thdistal", "rh_ffdistal", "rh_mfdistal", "rh_lfdistal"] {
            let link = model.link_index(name).expect("link");
            let ours = state.link_pose(link);
            let sim = lift.body_pose(&data, name).expect("body");
            let dp = (ours.translation.vector - sim.translation.vector).norm();
            let dr = ours.rotation.angle_to(&sim.rotation);
            assert!(dp < 1e-6 && dr < 1e-6, "phase {phase} {name}: {dp} m, {dr} rad apart");
        }
    }
}

#[test]
fn object_masses_follow_the_density_rule() {
    let (r, _) = shadow();
    for object in ["box_90x60x30mm", "sphere_r30mm", "mug_r35_h80mm", "torus_R50_r15mm"] {
        for s in [0.02, 0.06, 0.30] {
            let f = fixture(object, 0, s);
            let lift = f.lift(Hands::Single(&r));
            let volume = f.pieces.mesh_volume * f.scene.scale_factor.powi(3);
            let rule = (700.0 * (s / 0.06f64).powi(-2) * volume).min(0.5);
            let mass = lift.object_mass();
            assert!(
                (mass - rule).abs() <= 1e-6 * rule,
                "{object} at {s} m: simulated {mass} kg, rule {rule} kg"
            );
        }
    }
    // The rule's medians of docs/design.md §7, on a 2:1:1 box: about 0.032 / 0.096 kg, capped at 0.5.
    let m = |s: f64| fixture("box_120x40x40mm", 0, s).lift(Hands::Single(&r)).object_mass();
    assert!(m(0.06) > 3.0 * m(0.02) * 0.9 && m(0.30) <= 0.5 + 1e-12);
}

#[test]
fn non_convex_objects_are_decomposed_and_convex_ones_are_their_hull() {
    let convex = fixture("box_90x60x30mm", 0, 0.06);
    assert_eq!(convex.pieces.source, Some(PieceSource::Hull));
    assert_eq!(convex.pieces.pieces.len(), 1);
    for object in ["mug_r35_h80mm", "torus_R50_r15mm"] {
        let f = fixture(object, 0, 0.06);
        assert_eq!(f.pieces.source, Some(PieceSource::Coacd), "{object}");
        assert!(f.pieces.pieces.len() >= 3, "{object}: {} pieces", f.pieces.pieces.len());
        let total: f64 = f.pieces.volumes.iter().sum();
        let mesh_volume = f.mesh.mass_properties().volume;
        let ratio = total / mesh_volume;
        assert!((0.95..1.12).contains(&ratio), "{object}: pieces hold {ratio} of the mesh volume");
    }
}

#[test]
fn bimanual_and_leap_scenes_run() {
    let (r, l) = shadow();
    let f = fixture("box_120x40x40mm", 0, 0.20);
    let lift = f.lift(Hands::Both(&r, &l));
    // Two hands sharing a scene are prefixed; the object keeps its name.
    assert!(lift.body_pose(&lift.new_data(), "rh_rh_palm").is_some());
    assert!(lift.body_pose(&lift.new_data(), "lh_lh_palm").is_some());
    let rows = f.optimize(Hands::Both(&r, &l), ContactMode::BothFull, 3, 2);
    let mut data = lift.new_data();
    for (row, _) in &rows {
        let o = lift.run(&mut data, row);
        assert!(o.failure != Some(FailureReason::InvalidInput), "{o:?}");
        // A test that ran, or a grasp keyframe refused before it.
        let refused = matches!(o.failure, Some(FailureReason::InitialPenetration | FailureReason::NoContact));
        assert!(o.steps > 0 || refused, "{o:?}");
    }
    let leap = Hand::shipped("leap-right").expect("hand");
    let f = fixture("box_90x60x30mm", 0, 0.08);
    let lift =
        LiftScene::build(Hands::Single(&leap), &f.scene, &f.pieces, &Default::default()).expect("leap");
    let rows = f.optimize(Hands::Single(&leap), ContactMode::SingleThree, 3, 2);
    let mut data = lift.new_data();
    for (row, _) in &rows {
        let o = lift.run(&mut data, row);
        assert!(
            o.failure != Some(FailureReason::InvalidInput) && o.failure != Some(FailureReason::Unstable),
            "{o:?}"
        );
    }
    let _ = Vector3::<f64>::zeros();
}

#[test]
fn an_export_loads_in_mujoco_with_its_keyframes() {
    use hugs_mujoco::mujoco_rs::prelude::*;
    let (r, _) = shadow();
    let (f, row) = box_grasp(&r);
    let dir = tempfile::tempdir().expect("tempdir");
    let path =
        hugs_sim::export_scene(Hands::Single(&r), &f.scene, &f.pieces, &Default::default(), &row, dir.path())
            .expect("export");
    // Load it from another working directory, as a user would.
    let mut spec = MjSpec::from_xml(&path).expect("scene.xml parses");
    let model = spec.compile().expect("scene.xml compiles");
    let names: Vec<_> = (0..model.ffi().nkey as usize)
        .map(|k| model.id_to_name(MjtObjBase::mjOBJ_KEY, k).unwrap_or("").to_string())
        .collect();
    assert_eq!(names, ["pregrasp", "grasp", "squeeze"]);
    let object = model.name_to_id(MjtObjBase::mjOBJ_BODY, "object").expect("body `object`");
    assert!(model.name_to_id(MjtObjBase::mjOBJ_BODY, "rh_palm").is_some(), "hand bodies keep their names");
    // The grasp keyframe puts the palm where the optimizer put it.
    let mut data = MjData::new(&model);
    data.reset_keyframe(1).expect("grasp key");
    data.forward();
    let palm = model.name_to_id(MjtObjBase::mjOBJ_BODY, "rh_palm").expect("palm");
    let mut state = r.model().new_state();
    let pose = row.right.as_ref().expect("right");
    r.model().forward(&pose_from_xyzq(&pose.grasp_wrist), &pose.grasp_qpos, &mut state);
    let ours = state.link_pose(r.model().link_index("rh_palm").expect("palm link")).translation.vector;
    let sim = data.xpos()[palm];
    assert!((ours - Vector3::from(sim)).norm() < 1e-5, "palm {ours:?} vs {sim:?}");
    assert!(model.body_mass()[object] > 0.0);
}

#[test]
fn a_custom_urdf_hand_runs_in_the_lift_test() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../hand/tests/data/tri/tri.toml");
    let tri = Hand::from_config_file(&path).expect("tri hand");
    let f = fixture("box_60x60x60mm", 0, 0.04);
    let lift =
        LiftScene::build(Hands::Single(&tri), &f.scene, &f.pieces, &Default::default()).expect("tri scene");
    let rows = f.optimize(Hands::Single(&tri), ContactMode::SingleThree, 1, 3);
    let mut data = lift.new_data();
    for (row, _) in &rows {
        let o = lift.run(&mut data, row);
        assert!(
            o.failure != Some(FailureReason::InvalidInput) && o.failure != Some(FailureReason::Unstable),
            "{o:?}"
        );
    }
    // Its kinematics in MuJoCo (loaded from the URDF) equal the optimizer's.
    let row = &rows[0].0;
    lift.set_phase(&mut data, row, 1).expect("phase");
    let pose = row.right.as_ref().expect("right");
    let mut state = tri.model().new_state();
    tri.model().forward(&pose_from_xyzq(&pose.grasp_wrist), &pose.grasp_qpos, &mut state);
    let link = tri.model().link_index("thumb_tip").expect("link");
    let sim = lift.body_pose(&data, "thumb_tip").expect("body");
    assert!((state.link_pose(link).translation.vector - sim.translation.vector).norm() < 1e-6);
}

#[test]
fn pieces_that_come_with_a_mesh_are_used() {
    use hugs_scene::Mesh;
    let dir = tempfile::tempdir().expect("tempdir");
    let cube = |lo: [f64; 3], hi: [f64; 3]| {
        let v = |x: usize, y: usize, z: usize| {
            nalgebra::Vector3::new([lo[0], hi[0]][x], [lo[1], hi[1]][y], [lo[2], hi[2]][z])
        };
        let vertices = vec![
            v(0, 0, 0),
            v(1, 0, 0),
            v(1, 1, 0),
            v(0, 1, 0),
            v(0, 0, 1),
            v(1, 0, 1),
            v(1, 1, 1),
            v(0, 1, 1),
        ];
        let faces = vec![
            [0, 2, 1],
            [0, 3, 2],
            [4, 5, 6],
            [4, 6, 7],
            [0, 1, 5],
            [0, 5, 4],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 0, 4],
            [3, 4, 7],
        ];
        Mesh { vertices, faces }
    };
    // An L of two boxes: the union mesh, and its two pieces in `<stem>.pieces/`.
    let a = cube([0.0, 0.0, 0.0], [0.04, 0.01, 0.01]);
    let b = cube([0.0, 0.01, 0.0], [0.01, 0.04, 0.01]);
    let mesh_path = dir.path().join("ell.obj");
    let mut union = a.clone();
    union.vertices.extend(b.vertices.iter().copied());
    union.faces.extend(b.faces.iter().map(|f| f.map(|i| i + 8)));
    union.write_obj(&mesh_path, "two boxes").expect("write");
    std::fs::create_dir_all(dir.path().join("ell.pieces")).expect("dir");
    a.write_obj(&dir.path().join("ell.pieces/a.obj"), "a").expect("write");
    b.write_obj(&dir.path().join("ell.pieces/b.obj"), "b").expect("write");
    let pieces = hugs_scene::given_pieces(&mesh_path).expect("readable").expect("given");
    assert_eq!(pieces.pieces().len(), 2);
    let total: f64 = pieces.volumes().iter().sum();
    assert!((total - (4e-6 + 3e-6)).abs() < 1e-12, "{total}");
    // The DGN_2k layout: <obj>/mesh/simplified.obj with <obj>/urdf/meshes/convex_piece_*.obj.
    let obj = dir.path().join("dgn_obj");
    std::fs::create_dir_all(obj.join("mesh")).expect("dir");
    std::fs::create_dir_all(obj.join("urdf/meshes")).expect("dir");
    union.write_obj(&obj.join("mesh/simplified.obj"), "union").expect("write");
    a.write_obj(&obj.join("urdf/meshes/convex_piece_0.obj"), "a").expect("write");
    b.write_obj(&obj.join("urdf/meshes/convex_piece_1.obj"), "b").expect("write");
    let dgn = hugs_scene::given_pieces(&obj.join("mesh/simplified.obj")).expect("ok").expect("given");
    assert_eq!(dgn.pieces().len(), 2);
    // No pieces: None; a broken piece file: an error naming it.
    assert!(hugs_scene::given_pieces(&dir.path().join("other.obj")).expect("ok").is_none());
    std::fs::write(dir.path().join("ell.pieces/c.obj"), "v 0 0 0\nf 1 2 3\n").expect("write");
    let err = hugs_scene::given_pieces(&mesh_path).expect_err("broken piece");
    assert!(err.to_string().contains("c.obj"), "{err}");
}

/// The object and the table are added to the hand's own spec when one hand is simulated, so
/// they would take the description's default geom class (LEAP's sets solref 0.0001 and solimp
/// 0.999, which made every LEAP pinch squirt out). Their contact parameters must be the lift-test
/// settings whatever the hand file says; so must the base actuators' and joints'.
#[test]
fn object_and_table_contacts_use_the_lift_settings_not_the_hand_files_defaults() {
    use hugs_mujoco::mujoco_rs::prelude::*;
    let (r, l) = shadow();
    let leap = Hand::shipped("leap-right").expect("hand");
    let f = fixture("box_90x60x30mm", 0, 0.06);
    let config = hugs_sim::SimConfig::default();
    for hands in [Hands::Single(&r), Hands::Single(&leap), Hands::Both(&r, &l)] {
        let lift = LiftScene::build(hands, &f.scene, &f.pieces, &config).expect("scene");
        let m = lift.model();
        let object = m.name_to_id(MjtObjBase::mjOBJ_BODY, "object").expect("object");
        let table = m.name_to_id(MjtObjBase::mjOBJ_GEOM, "table").expect("table");
        let geoms: Vec<usize> = (0..m.ffi().ngeom as usize)
            .filter(|&g| g == table || m.geom_bodyid()[g] as usize == object)
            .collect();
        assert!(geoms.len() >= 2, "table and at least one object piece");
        for g in geoms {
            assert_eq!(m.geom_solref()[g], config.solref, "geom {g} solref");
            assert_eq!(m.geom_solimp()[g], config.solimp, "geom {g} solimp");
            assert_eq!(m.geom_friction()[g], config.friction, "geom {g} friction");
            assert_eq!(m.geom_condim()[g], config.condim, "geom {g} condim");
            assert_eq!(m.geom_priority()[g], 1, "geom {g} priority over the hand's geoms");
        }
        // The base: joint damping only, no actuator damping or joint friction from the file.
        for a in 0..m.ffi().nu as usize {
            let name = m.id_to_name(MjtObjBase::mjOBJ_ACTUATOR, a).unwrap_or("");
            if name.contains("hugs_base_") {
                assert_eq!(m.actuator_biasprm()[a][2], 0.0, "{name} kv");
                let j = m.actuator_trnid()[a][0] as usize;
                assert_eq!(m.dof_frictionloss()[m.jnt_dofadr()[j] as usize], 0.0, "{name} frictionloss");
            }
        }
    }
}

/// LEAP grasps of the optimizer lift too (all of them dropped while the object inherited LEAP's
/// contact defaults).
#[test]
fn optimized_leap_box_grasps_lift() {
    let leap = Hand::shipped("leap-right").expect("hand");
    let f = fixture("box_90x60x30mm", 0, 0.06);
    let lift = f.lift(Hands::Single(&leap));
    let rows = f.optimize(Hands::Single(&leap), ContactMode::SingleTwo, 0, 8);
    let mut data = lift.new_data();
    let outcomes: Vec<_> = rows.iter().map(|(row, _)| lift.run(&mut data, row)).collect();
    let lifted = outcomes.iter().filter(|o| o.success).count();
    assert!(lifted >= 3, "{lifted} of 8 LEAP Single-Two grasps lift: {outcomes:?}");
}

/// The largest `|a_i − b_i|`.
fn largest_gap(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn the_split_step_is_mj_steps_physics_with_the_solvers_own_warm_start() {
    use std::sync::Arc;

    use hugs_mujoco::SplitStep;
    use hugs_mujoco::mujoco_rs::prelude::MjData;

    let (r, _) = shadow();
    let (f, row) = box_grasp(&r);
    // Tight solver tolerance: both ways converge to the same optimum, so what remains of the
    // difference is the stages' order and content.
    let tight = SimConfig { solver_tolerance: 1e-10, ..SimConfig::default() };
    let lift = LiftScene::build(Hands::Single(&r), &f.scene, &f.pieces, &tight).expect("lift scene");
    let model = Arc::new(lift.model().clone());
    let split = SplitStep::new(model.clone(), hugs_mujoco::NoslipPass::Mujoco);
    assert!(split.splits(), "the lift-test model (noslip, implicitfast) is stepped split");

    let mut data = MjData::new(model.clone());
    lift.set_phase(&mut data, &row, 1).expect("grasp phase");
    for _ in 0..40 {
        data.step();
    }
    assert!(data.ffi().ncon > 0, "the grasp touches the box");

    // A second of closing on the box: the split step follows `mj_step`.
    let (mut plain, mut own) = (data.clone(), data.clone());
    let mut newton_qacc = Vec::new();
    for _ in 0..250 {
        plain.step();
        split.step(&mut own, &mut newton_qacc);
    }
    let gap = largest_gap(plain.qpos(), own.qpos());
    // Both solve each step to 1e-10, not bitwise alike: over 250 steps of contact that leaves up
    // to about 1e-7 m (seen on grasps of this box); a missing or reordered stage moves it by far
    // more.
    assert!(gap < 1e-6, "the split step left mj_step's trajectory by {gap}");
    assert!(plain.ffi().ncon > 0 && own.time() == plain.time());

    // And a whole lift test gives the same verdict and, to the solver tolerance, the same metrics.
    let mj_step = SimConfig { solver_own_warm_start: false, ..tight.clone() };
    let other = LiftScene::build(Hands::Single(&r), &f.scene, &f.pieces, &mj_step).expect("lift scene");
    let s = lift.run(&mut lift.new_data(), &row);
    let p = other.run(&mut other.new_data(), &row);
    assert_eq!((s.success, s.failure, s.steps), (p.success, p.failure, p.steps), "{s:?} {p:?}");
    let close =
        |x: Option<f64>, y: Option<f64>, tol: f64| (x.expect("metric") - y.expect("metric")).abs() < tol;
    assert!(close(s.lift_height_m, p.lift_height_m, 1e-5), "{s:?} {p:?}");
    assert!(close(s.position_deviation_m, p.position_deviation_m, 1e-5), "{s:?} {p:?}");
    assert!(close(s.rotation_deviation_deg, p.rotation_deviation_deg, 0.01), "{s:?} {p:?}");
}

/// Steps `row` in `lift` from its squeeze keyframe, held, and from each state takes one step with
/// MuJoCo's noslip pass and one with the own pass: the constraint forces (in joint space) and
/// velocities agree to rounding. Returns the largest force gap relative to the largest force, and
/// the most constraint rows seen. `islands`: MuJoCo's constraint islands on (its default) or off.
fn own_noslip_gap(lift: &LiftScene, row: &GraspRow, steps: usize, islands: bool) -> (f64, usize) {
    use std::sync::Arc;

    use hugs_mujoco::mujoco_rs::prelude::MjData;
    use hugs_mujoco::{NoslipPass, SplitStep};

    let mut model = lift.model().clone();
    if !islands {
        model.opt_mut().disableflags |= hugs_mujoco::mujoco_rs::mujoco_c::mjtDisableBit::mjDSBL_ISLAND as i32;
    }
    let model = Arc::new(model);
    let theirs = SplitStep::new(model.clone(), NoslipPass::Mujoco);
    let own = SplitStep::new(model.clone(), NoslipPass::Own);
    assert!(own.own_noslip() && !theirs.own_noslip());
    let mut data = MjData::new(model.clone());
    lift.set_phase(&mut data, row, 2).expect("squeeze phase");
    let (mut newton_qacc, mut worst, mut rows) = (Vec::new(), 0.0f64, 0);
    for _ in 0..steps {
        let mut other = data.clone();
        let mut other_qacc = newton_qacc.clone();
        own.step(&mut other, &mut other_qacc);
        theirs.step(&mut data, &mut newton_qacc);
        let d = data.ffi();
        assert_eq!(d.nefc, other.ffi().nefc);
        rows = rows.max((d.nefc - d.ne) as usize);
        let (a, b) = (data.qfrc_constraint(), other.qfrc_constraint());
        let scale = a.iter().fold(1e-9f64, |m, f| m.max(f.abs()));
        let gap = largest_gap(a, b);
        worst = worst.max(gap / scale);
        let v = largest_gap(data.qvel(), other.qvel());
        assert!(v < 1e-8, "the velocities differ by {v} after one step");
        assert_eq!(data.qpos().len(), other.qpos().len());
    }
    assert!(data.ffi().ncon > 0, "the grasp touches the object");
    assert_eq!(data.ffi().nisland > 0, islands, "islands {islands}: {} found", data.ffi().nisland);
    (worst, rows)
}

#[test]
fn the_own_noslip_pass_is_mujocos_to_rounding() {
    let (r, l) = shadow();
    // Dense Jacobian (one hand, 34 dofs) and sparse (two hands, 66 dofs).
    let (f, row) = box_grasp(&r);
    let lift = f.lift(Hands::Single(&r));
    for islands in [true, false] {
        let (gap, rows) = own_noslip_gap(&lift, &row, 120, islands);
        println!("single hand, islands {islands}: relative force gap {gap:e} over {rows} rows");
        assert!(gap < 1e-9, "{gap}");
    }
    let pair = fixture("box_120x40x40mm", 0, 0.20);
    let both = pair.optimize(Hands::Both(&r, &l), ContactMode::BothFull, 3, 1).remove(0).0;
    let lift = pair.lift(Hands::Both(&r, &l));
    let (gap, rows) = own_noslip_gap(&lift, &both, 120, true);
    println!("two hands: relative force gap {gap:e} over {rows} rows");
    assert!(gap < 1e-9, "{gap}");
}

#[test]
fn a_settings_file_without_the_warm_start_key_means_the_default() {
    assert!(SimConfig::default().solver_own_warm_start, "on by default");
    let partial: SimConfig = toml::from_str("noslip_iterations = 2").expect("settings");
    assert_eq!(partial, SimConfig::default(), "a missing key means its default");
    // A run recorded before the key existed ran with `mj_step`: that is what its recorded
    // settings are completed with when it resumes.
    assert_eq!(
        SimConfig::ADDED_KEYS,
        &[("solver_own_warm_start", "false"), ("grasp_check", "false"), ("own_noslip", "false")]
    );
    assert!(SimConfig::default().own_noslip, "the own noslip pass is the default");
}

#[test]
fn the_filter_service_gives_each_row_the_outcome_of_its_own_scene_and_hands() {
    let (r, l) = shadow();
    let (single, row) = box_grasp(&r);
    let pair = fixture("box_120x40x40mm", 0, 0.20);
    let both = pair.optimize(Hands::Both(&r, &l), ContactMode::BothFull, 3, 1).remove(0).0;
    // The filter loads each scene's mesh as the catalog wrote it.
    let dir = tempfile::tempdir().expect("tempdir");
    let on_disk = |f: &Fixture| {
        let path = dir.path().join(format!("{}.obj", f.scene.object_id));
        f.mesh.write_obj(&path, "test").expect("write mesh");
        SceneRow { mesh_path: path.display().to_string(), ..f.scene.clone() }
    };
    let (single_scene, pair_scene) = (on_disk(&single), on_disk(&pair));
    let alone = |hands: Hands<'_>, scene: &SceneRow, row: &GraspRow| {
        let pieces = hugs_sim::scene_pieces(scene).expect("pieces");
        let lift = LiftScene::build(hands, scene, &pieces, &SimConfig::default()).expect("lift scene");
        lift.run(&mut lift.new_data(), row)
    };
    let want_single = alone(Hands::Single(&r), &single_scene, &row);
    let want_both = alone(Hands::Both(&r, &l), &pair_scene, &both);
    let hands = HandSet::new(r.clone(), Some(l.clone()));
    let mut filter = Filter::new(&hands, SimConfig::default());
    // Rows of two scenes and both hand sets, interleaved: each as its own scene gives it.
    for _ in 0..2 {
        assert_eq!(filter.test(&single_scene, &row).expect("single"), want_single);
        assert_eq!(filter.test(&pair_scene, &both).expect("bimanual"), want_both);
    }
    // A row it cannot test is an error, and `apply` records it as invalid input.
    let mut handless = row.clone();
    handless.right = None;
    let e = filter.test(&single_scene, &handless).expect_err("no hand");
    assert!(e.to_string().contains("no hand pose"), "{e}");
    assert!(filter.apply(&single_scene, &mut handless).is_some());
    assert_eq!(handless.failure_reason, Some(FailureReason::InvalidInput));
    // Without the left hand, a bimanual row cannot be tested; a missing mesh is the scene's error.
    let right_only = HandSet::new(r.clone(), None);
    let e =
        Filter::new(&right_only, SimConfig::default()).test(&pair_scene, &both).expect_err("no left hand");
    assert!(matches!(e, hugs_sim::SimError::NoLeftHand { .. }), "{e}");
    let e = filter.test(&single.scene, &row).expect_err("no mesh file");
    assert!(e.to_string().contains("box_90x60x30mm"), "{e}");
}

#[test]
fn the_force_closure_test_floats_the_object_and_pushes_it_six_ways() {
    let (r, _) = shadow();
    let f = fixture("box_90x60x30mm", 0, 0.06);
    let fc = SimConfig { protocol: Protocol::ForceClosure, ..SimConfig::default() };
    let scene = LiftScene::build(Hands::Single(&r), &f.scene, &f.pieces, &fc).expect("force-closure scene");
    assert!(scene.model().name_to_id(MjtObjBase::mjOBJ_GEOM, "table").is_none(), "no table");
    assert_eq!(scene.model().opt().gravity, [0.0; 3], "no gravity");
    assert!((scene.object_mass() - 0.1).abs() < 1e-9, "the test's 0.1 kg: {}", scene.object_mass());
    let lift = f.lift(Hands::Single(&r));
    let mut data = scene.new_data();

    // Grasps the optimizer made: each verdict is the same twice, a held one ran the six pushes of
    // 2.8 s each, and most of those that lift also hold against the pushes.
    let rows = f.optimize(Hands::Single(&r), ContactMode::SingleThree, 7, 8);
    let (mut lifted, mut both) = (0, 0);
    for (row, _) in &rows {
        let o = scene.run(&mut data, row);
        assert_eq!(o, scene.run(&mut data, row), "deterministic");
        assert!(o.lift_height_m.is_none(), "nothing is lifted: {o:?}");
        if o.success {
            assert!((o.sim_time_s - 6.0 * 2.8).abs() < 1e-6, "{o:?}");
            assert!(o.position_deviation_m.expect("deviation") < 0.05, "{o:?}");
        }
        let l = lift.run(&mut lift.new_data(), row);
        lifted += usize::from(l.success);
        both += usize::from(l.success && o.success);
    }
    assert!(
        lifted > 0 && 2 * both >= lifted,
        "{both} of the {lifted} grasps that lift hold under the pushes"
    );

    // An open hand holds nothing: 1 N on 0.1 kg carries the box off by the first check, 0.2 s into
    // the first push (after the 0.4 s close and 0.4 s squeeze).
    let mut opened = rows[0].0.clone();
    let pose = opened.right.as_mut().expect("right hand");
    for q in [&mut pose.pregrasp_qpos, &mut pose.grasp_qpos, &mut pose.squeeze_qpos] {
        q.copy_from_slice(r.open_qpos());
    }
    let unchecked = SimConfig { grasp_check: false, ..fc };
    let scene = LiftScene::build(Hands::Single(&r), &f.scene, &f.pieces, &unchecked).expect("scene");
    let o = scene.run(&mut scene.new_data(), &opened);
    assert_eq!((o.success, o.failure, o.steps), (false, Some(FailureReason::Slipped), 250), "{o:?}");
    assert!(o.position_deviation_m.expect("deviation") >= 0.05, "{o:?}");
}
