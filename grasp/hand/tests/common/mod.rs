//! Helpers shared by the integration tests.
#![allow(dead_code)]

use hugs_hand::KinematicModel;
use nalgebra::{Isometry3, UnitQuaternion};
use rand::Rng;

/// A random joint vector within limits (unlimited joints: [-pi, pi]).
pub fn random_q(model: &KinematicModel, rng: &mut impl Rng) -> Vec<f64> {
    model
        .joints()
        .iter()
        .map(|j| {
            let (lo, hi) = j.limits.unwrap_or((-std::f64::consts::PI, std::f64::consts::PI));
            if hi > lo { rng.random_range(lo..=hi) } else { lo }
        })
        .collect()
}

/// Rotation angle between two orientations (radians).
pub fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    // Robust for tiny angles: 2 * asin(|vector part of a^-1 b|).
    let d = a.inverse() * b;
    let v = d.quaternion().imag().norm();
    2.0 * v.min(1.0).asin()
}

/// Largest position and angle differences between two pose lists, matched by name.
pub fn max_pose_error(
    ours: &[(String, Isometry3<f64>)],
    theirs: &[(String, Isometry3<f64>)],
) -> (f64, f64, String) {
    assert_eq!(ours.len(), theirs.len(), "body counts differ");
    let mut worst = (0.0f64, 0.0f64, String::new());
    for (name, pose) in ours {
        let (_, other) = theirs
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("body {name} missing in the reference"));
        let dp = (pose.translation.vector - other.translation.vector).norm();
        let da = angle_between(&pose.rotation, &other.rotation);
        if dp > worst.0 || da > worst.1 {
            worst = (worst.0.max(dp), worst.1.max(da), name.clone());
        }
    }
    worst
}

/// Our link poses with names.
pub fn named_poses(model: &KinematicModel, q: &[f64]) -> Vec<(String, Isometry3<f64>)> {
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), q, &mut st);
    model.links().iter().zip(st.link_poses()).map(|(l, p)| (l.name.clone(), *p)).collect()
}
