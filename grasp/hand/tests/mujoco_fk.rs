//! FK equals MuJoCo's own `mj_kinematics` for all four shipped hands on 1,000 random joint
//! vectors within limits: every body within 1e-9 m and 1e-9 rad.

mod common;

use hugs_hand::{Hand, MujocoKinematics, check_mujoco_version, shipped_hand_names};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn linked_mujoco_is_3_17_0() {
    check_mujoco_version().expect("MuJoCo 3.17.0");
}

fn check_hand(name: &str) {
    let hand = Hand::shipped(name).expect("shipped hand loads");
    let model = hand.model();
    let reference = MujocoKinematics::load(hand.description()).expect("MuJoCo compiles the hand");
    assert_eq!(reference.nq(), model.dof(), "{name}: MuJoCo's nq without the free joint");
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed ^ name.len() as u64);
    let mut worst = (0.0f64, 0.0f64, String::new());
    for _ in 0..1000 {
        let q = common::random_q(model, &mut rng);
        let ours = common::named_poses(model, &q);
        let theirs = reference.body_poses(&q).expect("mj_kinematics");
        let (dp, da, body) = common::max_pose_error(&ours, &theirs);
        assert!(dp < 1e-9 && da < 1e-9, "{name}: body {body}: {dp:e} m, {da:e} rad at q = {q:?}");
        worst = (worst.0.max(dp), worst.1.max(da), body);
    }
    println!("{name}: worst {:e} m, {:e} rad", worst.0, worst.1);
}

#[test]
fn fk_matches_mujoco_shadow_right() {
    check_hand("shadow-right");
}

#[test]
fn fk_matches_mujoco_shadow_left() {
    check_hand("shadow-left");
}

#[test]
fn fk_matches_mujoco_leap_right() {
    check_hand("leap-right");
}

#[test]
fn fk_matches_mujoco_leap_left() {
    check_hand("leap-left");
}

#[test]
fn four_hands_are_shipped() {
    assert_eq!(shipped_hand_names(), ["shadow-right", "shadow-left", "leap-right", "leap-left"]);
}
