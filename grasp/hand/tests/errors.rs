//! Error cases: a fingertip link that does not exist lists the links that do; a description
//! file that does not parse names the file and line; inverted or non-finite joint limits are
//! rejected; config typos are caught.

use std::path::Path;

use hugs_hand::{Hand, HandError, hands_dir, load_description, shipped_config_text};

fn shadow_config_with(from: &str, to: &str) -> String {
    let text = shipped_config_text("shadow-right").expect("shipped");
    assert!(text.contains(from), "config has {from}");
    text.replacen(from, to, 1)
}

fn load(text: &str) -> Result<Hand, HandError> {
    Hand::from_config_str(text, Path::new("test.toml"), &hands_dir())
}

#[test]
fn unknown_fingertip_link_lists_existing_links() {
    let text = shadow_config_with("link = \"rh_ffdistal\"", "link = \"rh_ffdistall\"");
    let err = load(&text).expect_err("must fail");
    match &err {
        HandError::UnknownLink { link, available, .. } => {
            assert_eq!(link, "rh_ffdistall");
            assert!(available.iter().any(|l| l == "rh_ffdistal"));
            assert_eq!(available.len(), 25);
        }
        other => panic!("wrong error: {other}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("rh_ffdistall") && msg.contains("rh_ffdistal,") && msg.contains("rh_palm"), "{msg}");
}

#[test]
fn broken_mjcf_names_file_and_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("broken.xml");
    std::fs::write(
        &path,
        "<mujoco>\n  <worldbody>\n    <body name=\"a\">\n      <geom size=\"0.1\"/>\n      <geom size=0.1/>\n    </body>\n  </worldbody>\n</mujoco>\n",
    )
    .expect("write");
    let err = load_description(&path).expect_err("must fail");
    match &err {
        HandError::DescriptionParse { path: p, line, .. } => {
            assert_eq!(p, &path);
            assert_eq!(*line, Some(5), "{err}");
        }
        other => panic!("wrong error: {other}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("broken.xml") && msg.contains("line 5"), "{msg}");
}

#[test]
fn broken_urdf_names_file_and_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("broken.urdf");
    std::fs::write(&path, "<robot name=\"r\">\n  <link name=\"a\"/>\n  <link name=\"b\">\n</robot>\n")
        .expect("write");
    let err = load_description(&path).expect_err("must fail");
    let msg = err.to_string();
    match &err {
        HandError::DescriptionParse { path: p, line, .. } => {
            assert_eq!(p, &path);
            assert_eq!(*line, Some(4), "{msg}");
        }
        other => panic!("wrong error: {other}"),
    }
    assert!(msg.contains("broken.urdf") && msg.contains("line"), "{msg}");
}

#[test]
fn inverted_limits_in_config_are_rejected() {
    let text = shadow_config_with("[open_qpos]", "[joint_limits]\nrh_FFJ3 = [1.0, -1.0]\n\n[open_qpos]");
    match load(&text) {
        Err(HandError::InvalidLimits { joint, lower, upper }) => {
            assert_eq!(joint, "rh_FFJ3");
            assert_eq!((lower, upper), (1.0, -1.0));
        }
        other => panic!("wrong result: {other:?}"),
    }
}

#[test]
fn non_finite_limits_in_config_are_rejected() {
    let text = shadow_config_with("[open_qpos]", "[joint_limits]\nrh_FFJ3 = [0.0, nan]\n\n[open_qpos]");
    assert!(matches!(load(&text), Err(HandError::InvalidLimits { .. })));
    let text = shadow_config_with("[open_qpos]", "[joint_limits]\nrh_FFJ3 = [-inf, 1.0]\n\n[open_qpos]");
    assert!(matches!(load(&text), Err(HandError::InvalidLimits { .. })));
}

#[test]
fn inverted_limits_in_urdf_are_rejected() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("inverted.urdf");
    std::fs::write(
        &path,
        r#"<robot name="r">
  <link name="a"/>
  <link name="b"/>
  <joint name="j" type="revolute">
    <parent link="a"/><child link="b"/>
    <axis xyz="0 0 1"/>
    <limit lower="1.0" upper="-1.0" effort="1" velocity="1"/>
  </joint>
</robot>
"#,
    )
    .expect("write");
    match load_description(&path) {
        Err(HandError::InvalidLimits { joint, .. }) => assert_eq!(joint, "j"),
        other => panic!("wrong result: {other:?}"),
    }
}

#[test]
fn unknown_config_field_is_rejected_with_line() {
    let text = shadow_config_with("scale_ratio = 1.0", "scale_ratio = 1.0\nscale_ration = 2.0");
    match load(&text) {
        Err(HandError::ConfigParse { path, message }) => {
            assert_eq!(path, Path::new("test.toml"));
            assert!(message.contains("scale_ration") && message.contains("line"), "{message}");
        }
        other => panic!("wrong result: {other:?}"),
    }
}

#[test]
fn mode_naming_unknown_fingertip_is_rejected() {
    let text =
        shadow_config_with("single_two = [\"thumb\", \"index\"]", "single_two = [\"thumb\", \"pointer\"]");
    match load(&text) {
        Err(HandError::InvalidConfig { message, .. }) => assert!(message.contains("pointer"), "{message}"),
        other => panic!("wrong result: {other:?}"),
    }
}

#[test]
fn unknown_shipped_hand_lists_names() {
    match Hand::shipped("allegro-right") {
        Err(e @ HandError::UnknownHand { .. }) => assert!(e.to_string().contains("leap-left")),
        other => panic!("wrong result: {other:?}"),
    }
}

#[test]
fn a_hand_set_is_a_family_or_one_config_file_on_its_own_side() {
    let tri = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tri/tri.toml");
    let tri = tri.to_str().expect("utf-8 path");
    // A family: the right hand, and the left one for bimanual modes.
    let family = hugs_hand::HandSet::load("shadow", true).expect("shadow");
    assert_eq!(family.single().name(), "shadow-right");
    assert_eq!(family.left().map(Hand::name), Some("shadow-left"));
    assert!(family.for_mode(hugs_hand::ContactMode::BothFull).is_some_and(|h| h.is_bimanual()));
    let one = hugs_hand::HandSet::load("leap", false).expect("leap");
    assert!(one.left().is_none() && one.for_mode(hugs_hand::ContactMode::BothFull).is_none());
    // A config file is one hand: bimanual modes are refused, and so is the other side.
    let file = hugs_hand::HandSet::load(tri, false).expect("tri");
    assert_eq!(file.single().name(), "tri-right");
    let e = hugs_hand::HandSet::load(tri, true).expect_err("a file is no family");
    assert!(matches!(e, HandError::NotAFamily { .. }) && e.to_string().contains("hand family"), "{e}");
    let e = Hand::for_side(tri, hugs_hand::Side::Left).expect_err("the file is a right hand");
    assert!(e.to_string().contains("describes a right hand"), "{e}");
    // How a grasp file names a hand, and loading it back.
    let shipped = Hand::shipped("leap-left").expect("leap-left");
    assert_eq!(Hand::from_reference(&shipped.reference("leap")).expect("back").name(), "leap-left");
    let custom = Hand::from_reference(&file.single().reference(tri)).expect("back");
    assert_eq!(custom.name(), "tri-right");
}
