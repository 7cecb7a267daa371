//! `hugs optimize` as a user runs it: grasp rows in Parquet that pyarrow and DuckDB read, with
//! joint names in the metadata; bad arguments give errors that say what was wrong.

use std::process::Command;

use hugs_e2e::{bin, python};

#[test]
fn optimize_writes_grasp_rows_that_pyarrow_and_duckdb_read() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("grasps.parquet");
    let res = Command::new(bin("hugs"))
        .args(["optimize", "--object", "sphere_r30mm", "--scale", "0.04", "--hand", "shadow"])
        .args(["--mode", "both-full", "--attempts", "3", "--seed", "5", "--objects-dir"])
        .arg(dir.path().join("objects"))
        .arg("--out")
        .arg(&out)
        .output()
        .expect("hugs runs");
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let script = r#"
import sys, json, pyarrow.parquet as pq, duckdb
path = sys.argv[1]
t = pq.read_table(path)
md = t.schema.metadata
right = json.loads(md[b"joint_names_right"]); left = json.loads(md[b"joint_names_left"])
assert len(right) == 24 and right[2] == "rh_FFJ4", right
assert len(left) == 24 and left[2] == "lh_FFJ4", left
rows = t.to_pylist()
assert len(rows) == 3
for r in rows:
    assert r["mode"] == "both-full" and r["hand"] == "shadow-right+shadow-left"
    assert r["scene_id"] == "sphere_r30mm/pose000/scale040"
    for side in ("right", "left"):
        for phase in ("pregrasp", "grasp", "squeeze"):
            w = r[f"{side}_{phase}_wrist"]
            assert len(w) == 7 and abs(sum(x * x for x in w[3:]) - 1) < 1e-9, w
            assert len(r[f"{side}_{phase}_qpos"]) == 24
        assert r[f"{side}_squeeze_wrist"] == r[f"{side}_grasp_wrist"]
    assert r["iterations"] > 0 and r["simulated"] is False and r["success"] is None
print(duckdb.connect().execute(f"select count(distinct attempt_index) from '{path}'").fetchone()[0])
"#;
    let py = Command::new(python()).arg("-c").arg(script).arg(&out).output().expect("python runs");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    assert_eq!(String::from_utf8_lossy(&py.stdout).trim(), "3");
}

#[test]
fn optimize_rejects_unknown_objects_modes_and_scales() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = |args: &[&str]| {
        let res = Command::new(bin("hugs"))
            .arg("optimize")
            .args(args)
            .arg("--objects-dir")
            .arg(dir.path().join("objects"))
            .output()
            .expect("hugs runs");
        assert!(!res.status.success(), "{args:?} should fail");
        String::from_utf8_lossy(&res.stderr).into_owned()
    };
    let e = run(&["--object", "no_such_object"]);
    assert!(e.contains("no object `no_such_object`") && e.contains("sphere_r30mm"), "{e}");
    let e = run(&["--object", "sphere_r30mm", "--mode", "single-seven"]);
    assert!(e.contains("unknown mode `single-seven`") && e.contains("single-two"), "{e}");
    let e = run(&["--object", "sphere_r30mm", "--scale=-1"]);
    assert!(e.contains("--scale must be a positive number"), "{e}");
    let e = run(&["--object", "sphere_r30mm", "--pose", "40"]);
    assert!(e.contains("has no stable pose 40"), "{e}");
    // A hand config file is a hand on its own side: `--side` must agree with it.
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let text =
        std::fs::read_to_string(root.join("grasp/hand/hands/shadow-left.toml")).expect("shipped config");
    let description = root.join(".deps/hands/shadow/left_hand.xml");
    assert!(description.exists(), "{} missing: run scripts/setup.sh", description.display());
    let text = text.replace(
        "description = \"shadow/left_hand.xml\"",
        &format!("description = {:?}", description.display().to_string()),
    );
    let config = dir.path().join("my-left.toml");
    std::fs::write(&config, text).expect("config");
    let config = config.display().to_string();
    let e = run(&["--object", "sphere_r30mm", "--hand", &config, "--side", "right", "--attempts", "1"]);
    assert!(e.contains("describes a left hand") && e.contains("--side asks for the right one"), "{e}");
    // Without --side it is the left hand it describes.
    let res = Command::new(bin("hugs"))
        .args(["optimize", "--object", "sphere_r30mm", "--scale", "0.04", "--mode", "single-two"])
        .args(["--hand", &config, "--attempts", "1", "--json", "--objects-dir"])
        .arg(dir.path().join("objects"))
        .output()
        .expect("hugs runs");
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let row: serde_json::Value =
        serde_json::from_slice(res.stdout.split(|b| *b == b'\n').next().unwrap_or_default())
            .expect("json row");
    assert!(row["left"].is_object() && row["right"].is_null(), "{row}");
}
