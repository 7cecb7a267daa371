//! The README's "Adding a hand" example (tests/data/tri: one URDF plus one TOML) loads and
//! works: FK, contacts per mode, Jacobians, self collision.

use std::path::Path;

use hugs_hand::nalgebra::Isometry3;
use hugs_hand::{ContactFrames, ContactMode, Hand};

#[test]
fn readme_example_hand_loads_and_runs() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tri/tri.toml");
    let hand = Hand::from_config_file(&path).expect("example hand");
    let model = hand.model();
    assert_eq!(model.dof(), 6);
    assert!(hand.description().is_absolute());
    assert_eq!(hand.open_qpos()[model.joint_index("thumb_cmc").expect("joint")], 0.3);
    let tips: Vec<_> =
        hand.mode_contacts(ContactMode::SingleTwo).iter().map(|&k| hand.fingertips()[k].clone()).collect();
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), hand.open_qpos(), &mut st);
    let mut frames = ContactFrames::new(tips.len(), model.dof());
    model.contact_frames(&st, &tips, &mut frames);
    // Open hand: the index tip is at palm height 0.085 + 0.045 + 0.02 and its normal points to
    // the palm side; the thumb (flexed by 0.3 rad towards +y) faces the fingers.
    let index = frames.points[1];
    assert!((index.z - 0.15).abs() < 1e-12 && (index.y + 0.008).abs() < 1e-12, "{index:?}");
    assert!(frames.normals[1].y < -0.99);
    assert!(frames.normals[0].y > 0.9);
    // Flexing the index MCP moves the tip towards -y.
    let j = model.joint_index("index_mcp").expect("joint");
    assert!(frames.point_jacobians[1][(1, j)] < 0.0);
    assert_eq!(model.self_collision(&mut st).penetration, 0.0);
}
