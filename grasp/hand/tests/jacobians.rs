//! Jacobians of contact points, contact normals and link rotations match central finite
//! differences (relative error < 1e-6), for the shipped hands and the bimanual composite.

mod common;

use hugs_hand::{Bimanual, ContactFrames, ContactPoint, Hand, KinematicModel};
use nalgebra::{Isometry3, Matrix3xX, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const H: f64 = 1e-6;

fn rel_err(a: &Matrix3xX<f64>, b: &Matrix3xX<f64>) -> f64 {
    (a - b).norm() / a.norm().max(b.norm()).max(1e-12)
}

fn check(model: &KinematicModel, base: &Isometry3<f64>, contacts: &[ContactPoint], q: &[f64]) -> f64 {
    let n = model.dof();
    let mut st = model.new_state();
    let mut frames = ContactFrames::new(contacts.len(), n);
    model.forward(base, q, &mut st);
    model.contact_frames(&st, contacts, &mut frames);
    let mut rot = vec![Matrix3xX::zeros(n); contacts.len()];
    for (k, c) in contacts.iter().enumerate() {
        model.rotation_jacobian(&st, c.link, &mut rot[k]);
    }
    let mut fd_p = vec![Matrix3xX::zeros(n); contacts.len()];
    let mut fd_n = vec![Matrix3xX::zeros(n); contacts.len()];
    let mut fd_w = vec![Matrix3xX::zeros(n); contacts.len()];
    let mut plus = ContactFrames::new(contacts.len(), n);
    let mut minus = ContactFrames::new(contacts.len(), n);
    let mut st2 = model.new_state();
    let mut st3 = model.new_state();
    let mut qq = q.to_vec();
    for j in 0..n {
        qq[j] = q[j] + H;
        model.forward(base, &qq, &mut st2);
        model.contact_frames(&st2, contacts, &mut plus);
        qq[j] = q[j] - H;
        model.forward(base, &qq, &mut st3);
        model.contact_frames(&st3, contacts, &mut minus);
        qq[j] = q[j];
        for (k, c) in contacts.iter().enumerate() {
            fd_p[k].set_column(j, &((plus.points[k] - minus.points[k]) / (2.0 * H)));
            fd_n[k].set_column(j, &((plus.normals[k] - minus.normals[k]) / (2.0 * H)));
            // Angular velocity from the rotation difference: R+ R-^T = exp([w] 2h).
            let r_plus = st2.link_pose(c.link).rotation;
            let r_minus = st3.link_pose(c.link).rotation;
            let w: Vector3<f64> = (r_plus * r_minus.inverse()).scaled_axis() / (2.0 * H);
            fd_w[k].set_column(j, &w);
        }
    }
    let mut worst = 0.0f64;
    for k in 0..contacts.len() {
        for (ours, fd, what) in [
            (&frames.point_jacobians[k], &fd_p[k], "point"),
            (&frames.normal_jacobians[k], &fd_n[k], "normal"),
            (&rot[k], &fd_w[k], "rotation"),
        ] {
            let e = rel_err(ours, fd);
            assert!(e < 1e-6, "{} {what} Jacobian: relative error {e:e}", contacts[k].name);
            worst = worst.max(e);
        }
    }
    worst
}

#[test]
fn contact_jacobians_match_finite_differences_all_hands() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for name in ["shadow-right", "shadow-left", "leap-right", "leap-left"] {
        let hand = Hand::shipped(name).expect("hand");
        let base = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.3, -0.7, 1.1),
        );
        let mut worst = 0.0f64;
        for _ in 0..20 {
            let q = common::random_q(hand.model(), &mut rng);
            worst = worst.max(check(hand.model(), &base, hand.fingertips(), &q));
        }
        println!("{name}: worst relative error {worst:e}");
    }
}

#[test]
fn bimanual_jacobians_match_finite_differences() {
    let right = Hand::shipped("shadow-right").expect("right");
    let left = Hand::shipped("shadow-left").expect("left");
    let bi = Bimanual::new(right, left).expect("composite");
    let model = bi.model();
    assert_eq!(model.dof(), 6 + 24 + 6 + 24);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..10 {
        let mut q = common::random_q(model, &mut rng);
        // Base translations within a metre.
        for b in [0, 30] {
            for v in &mut q[b..b + 3] {
                *v *= 0.3;
            }
        }
        check(model, &Isometry3::identity(), bi.contacts(), &q);
    }
}

#[test]
fn reused_frames_equal_fresh_ones_when_the_contacts_change() {
    // ContactFrames skips clearing columns while a slot's link stays the same; a slot that moves
    // to another link must not keep the old link's columns.
    let hand = Hand::shipped("shadow-right").expect("hand");
    let model = hand.model();
    let tips = hand.fingertips();
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), hand.open_qpos(), &mut st);
    let mut reused = ContactFrames::new(2, model.dof());
    model.contact_frames(&st, &tips[0..2], &mut reused);
    model.contact_frames(&st, &tips[3..5], &mut reused);
    let mut fresh = ContactFrames::new(2, model.dof());
    model.contact_frames(&st, &tips[3..5], &mut fresh);
    assert_eq!(reused.point_jacobians, fresh.point_jacobians);
    assert_eq!(reused.normal_jacobians, fresh.normal_jacobians);
}
