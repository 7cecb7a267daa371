//! Poses as grasp rows, scene files and the CLI's JSON hold them: `[x, y, z, qw, qx, qy, qz]`.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::Real;

/// The pose of `[x, y, z, qw, qx, qy, qz]`, the quaternion normalized: the inverse of
/// [`pose_to_xyzq`].
pub fn pose_from_xyzq(w: &[Real; 7]) -> Isometry3<Real> {
    Isometry3::from_parts(
        Translation3::new(w[0], w[1], w[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(w[3], w[4], w[5], w[6])),
    )
}

/// `[x, y, z, qw, qx, qy, qz]` of a pose.
pub fn pose_to_xyzq(p: &Isometry3<Real>) -> [Real; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pose_survives_the_round_trip_and_the_quaternion_is_normalized() {
        let p = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0),
        );
        let back = pose_from_xyzq(&pose_to_xyzq(&p));
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-15);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-12);
        let scaled = pose_from_xyzq(&[1.0, 2.0, 3.0, 2.0, 0.0, 0.0, 0.0]);
        assert_eq!(pose_to_xyzq(&scaled), [1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0]);
    }
}
