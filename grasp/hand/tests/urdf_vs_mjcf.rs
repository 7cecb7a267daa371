//! A URDF hand written here (a palm with two 3-joint fingers) loads, runs FK, and gives the same
//! link poses as the same hand written as MJCF and compiled by MuJoCo.

mod common;

use hugs_hand::{MujocoKinematics, load_urdf};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// (name, parent, xyz, rpy, axis, lower, upper)
type JointSpec = (&'static str, &'static str, [f64; 3], [f64; 3], [f64; 3], f64, f64);

const FINGERS: [(&str, JointSpec); 6] = [
    ("f1_prox", ("f1_j1", "palm", [0.03, 0.01, 0.08], [0.1, -0.2, 0.3], [1.0, 0.0, 0.0], -0.5, 1.6)),
    ("f1_mid", ("f1_j2", "f1_prox", [0.0, 0.0, 0.04], [0.0, 0.0, 0.0], [1.0, 0.2, 0.0], 0.0, 1.6)),
    ("f1_dist", ("f1_j3", "f1_mid", [0.0, 0.002, 0.03], [0.0, 0.4, 0.0], [0.0, 1.0, 0.3], -0.2, 1.4)),
    ("f2_prox", ("f2_j1", "palm", [-0.03, -0.02, 0.05], [-0.6, 0.2, 1.2], [0.0, 0.0, 1.0], -1.0, 1.0)),
    ("f2_mid", ("f2_j2", "f2_prox", [0.01, 0.0, 0.035], [0.0, 0.0, -0.5], [1.0, 1.0, 1.0], 0.0, 2.0)),
    ("f2_dist", ("f2_j3", "f2_mid", [0.0, 0.0, 0.025], [0.3, 0.0, 0.0], [-1.0, 0.0, 0.0], -0.3, 1.2)),
];

fn v(a: [f64; 3]) -> String {
    format!("{} {} {}", a[0], a[1], a[2])
}

fn urdf() -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n<robot name=\"twofinger\">\n  <link name=\"palm\">\n    <collision><origin xyz=\"0 0 0.03\" rpy=\"0 0 0\"/><geometry><box size=\"0.08 0.02 0.06\"/></geometry></collision>\n  </link>\n",
    );
    for (link, _) in FINGERS {
        s += &format!(
            "  <link name=\"{link}\">\n    <collision><origin xyz=\"0 0 0.012\" rpy=\"0 0 0\"/><geometry><capsule radius=\"0.008\" length=\"0.02\"/></geometry></collision>\n  </link>\n"
        );
    }
    for (link, (joint, parent, xyz, rpy, axis, lo, hi)) in FINGERS {
        s += &format!(
            "  <joint name=\"{joint}\" type=\"revolute\">\n    <parent link=\"{parent}\"/>\n    <child link=\"{link}\"/>\n    <origin xyz=\"{}\" rpy=\"{}\"/>\n    <axis xyz=\"{}\"/>\n    <limit lower=\"{lo}\" upper=\"{hi}\" effort=\"1\" velocity=\"1\"/>\n  </joint>\n",
            v(xyz),
            v(rpy),
            v(axis)
        );
    }
    s + "</robot>\n"
}

/// The same hand in MJCF: URDF's rpy is a fixed-axis x-y-z rotation (MuJoCo `eulerseq="XYZ"`).
fn mjcf() -> String {
    fn body(parent: &str, indent: usize) -> String {
        let mut s = String::new();
        for (link, (joint, p, xyz, rpy, axis, lo, hi)) in FINGERS {
            if p != parent {
                continue;
            }
            let pad = " ".repeat(indent);
            s += &format!(
                "{pad}<body name=\"{link}\" pos=\"{}\" euler=\"{}\">\n{pad}  <joint name=\"{joint}\" type=\"hinge\" axis=\"{}\" range=\"{lo} {hi}\" limited=\"true\"/>\n{pad}  <geom type=\"capsule\" size=\"0.008 0.01\" pos=\"0 0 0.012\"/>\n",
                v(xyz),
                v(rpy),
                v(axis)
            );
            s += &body(link, indent + 2);
            s += &format!("{pad}</body>\n");
        }
        s
    }
    format!(
        "<mujoco model=\"twofinger\">\n  <compiler angle=\"radian\" eulerseq=\"XYZ\"/>\n  <worldbody>\n    <body name=\"palm\">\n      <freejoint/>\n      <geom type=\"box\" size=\"0.04 0.01 0.03\" pos=\"0 0 0.03\"/>\n{}    </body>\n  </worldbody>\n</mujoco>\n",
        body("palm", 6)
    )
}

#[test]
fn urdf_hand_equals_mjcf_hand_compiled_by_mujoco() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("twofinger.urdf");
    std::fs::write(&path, urdf()).expect("write urdf");
    let model = load_urdf(&path).expect("URDF loads");
    assert_eq!(model.dof(), 6);
    assert_eq!(model.links().len(), 7);
    let reference = MujocoKinematics::from_xml_string(&mjcf()).expect("MJCF compiles");
    assert_eq!(reference.nq(), 6);

    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for trial in 0..200 {
        let q = common::random_q(&model, &mut rng);
        // MuJoCo's qpos order is its depth-first body order, which equals ours here; check names.
        let ours = common::named_poses(&model, &q);
        let theirs = reference.body_poses(&q).expect("mj_kinematics");
        let (dp, da, body) = common::max_pose_error(&ours, &theirs);
        assert!(dp < 1e-9 && da < 1e-9, "trial {trial}: {body}: {dp:e} m {da:e} rad");
    }
    // Collision geometry arrived (a box and six capsules) and has proxy spheres.
    assert_eq!(model.geoms().len(), 7);
    assert!(model.spheres().len() >= 7);
}
