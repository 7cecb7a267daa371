//! `hugs filter` and `hugs sim export` as a user runs them: optimize → filter → read the
//! simulation columns with pyarrow and DuckDB; export a row and load it with MuJoCo; truncated or
//! foreign input files give errors that name the file, and leave no output behind.

use std::path::Path;
use std::process::Command;

use hugs_e2e::{bin, python};

fn hugs(args: &[&str], extra: &[&Path]) -> std::process::Output {
    let mut c = Command::new(bin("hugs"));
    c.args(args);
    for p in extra {
        c.arg(p);
    }
    c.output().expect("hugs runs")
}

fn optimize(dir: &Path) -> std::path::PathBuf {
    let out = dir.join("grasps.parquet");
    let res = Command::new(bin("hugs"))
        .args(["optimize", "--object", "box_90x60x30mm", "--scale", "0.06", "--hand", "shadow"])
        .args(["--mode", "single-three", "--attempts", "6", "--seed", "7", "--objects-dir"])
        .arg(dir.join("objects"))
        .arg("--out")
        .arg(&out)
        .output()
        .expect("hugs runs");
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    out
}

#[test]
fn filter_fills_the_simulation_columns_and_export_replays_a_row() {
    let dir = tempfile::tempdir().expect("tempdir");
    let grasps = optimize(dir.path());
    let validated = dir.path().join("validated.parquet");
    let res = Command::new(bin("hugs"))
        .args(["filter", "--in"])
        .arg(&grasps)
        .arg("--out")
        .arg(&validated)
        .output()
        .expect("hugs runs");
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "{stderr}");
    assert!(stderr.contains("6 lift tests"), "{stderr}");
    assert!(!String::from_utf8_lossy(&res.stdout).contains("WARNING"), "MuJoCo messages go to the log");

    let script = r#"
import sys, pyarrow.parquet as pq, duckdb
before, after = sys.argv[1], sys.argv[2]
a = pq.read_table(before).to_pylist(); b = pq.read_table(after).to_pylist()
assert len(a) == len(b) == 6
reasons = {"initial-penetration", "self-collision", "dropped", "slipped", "rotated", "unstable", "invalid-input", "no-contact"}
for x, y in zip(a, b):
    assert x["right_grasp_qpos"] == y["right_grasp_qpos"] and x["energy_total"] == y["energy_total"]
    assert y["simulated"] is True and y["success"] in (True, False)
    assert y["sim_time_s"] is not None
    if y["success"]:
        assert y["failure_reason"] is None and y["lift_height_m"] > 0.05
        assert y["position_deviation_m"] < 0.05 and y["rotation_deviation_deg"] < 15
    else:
        assert y["failure_reason"] in reasons, y["failure_reason"]
assert pq.read_table(after).schema.metadata[b"hugs.scenes"].startswith(b"[")
con = duckdb.connect()
print(con.execute(f"select count(*) filter (where success), count(*) from '{after}'").fetchone())
"#;
    let py =
        Command::new(python()).arg("-c").arg(script).arg(&grasps).arg(&validated).output().expect("python");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let counts = String::from_utf8_lossy(&py.stdout);
    assert!(!counts.starts_with("(0,"), "no grasp of 6 passed: {counts}");

    // DexGraspBench's force-closure test of the same grasps; a protocol it does not know is refused.
    let fc = dir.path().join("fc.parquet");
    let res = hugs(&["filter", "--protocol", "fc", "--out"], &[&fc, Path::new("--in"), &grasps]);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success() && stderr.contains("6 force-closure tests"), "{stderr}");
    let res = hugs(&["filter", "--protocol", "shake", "--out"], &[&fc, Path::new("--in"), &grasps]);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && stderr.contains("unknown protocol `shake`"), "{stderr}");

    // DexGraspBench's records of the validated grasps: NumPy reads them, the objects are folders of
    // their convex pieces, and the root pose and joints put MuJoCo's hand where ours is.
    let dgb = dir.path().join("dgb");
    let res = hugs(
        &["export", "dexgraspbench", "--validated-only", "--out"],
        &[&dgb, Path::new("--in"), &validated],
    );
    let said = String::from_utf8_lossy(&res.stdout);
    assert!(
        res.status.success() && said.contains("exported to"),
        "{said}{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let first = std::fs::read_dir(dgb.join("grasps/box_90x60x30mm/pose000_scale060"))
        .expect("records")
        .map(|e| e.expect("entry").path())
        .min()
        .expect("a record");
    let scene = dir.path().join("dgb-scene");
    let check = r#"
import sys, json, os, numpy as np, pyarrow.parquet as pq
record, validated, hugs, scene = sys.argv[1:5]
d = np.load(record, allow_pickle=True).item()
for k in ["pregrasp_qpos", "grasp_qpos", "squeeze_qpos"]:
    assert d[k].dtype == np.float64 and d[k].shape == (29,), (k, d[k].shape)
assert d["obj_pose"].shape == (7,) and len(d["joint_names"]) == 22 and d["hugs_success"] is True
assert os.path.isfile(os.path.join(d["obj_path"], "urdf/meshes/convex_piece_0.obj"))
info = json.load(open(os.path.join(d["obj_path"], "info/simplified.json")))
assert info["mass"] > 0 and info["scale"] == 1.0
rows = pq.read_table(validated).column("attempt_index").to_pylist()
row = rows.index(d["hugs_attempt_index"])
import subprocess, mujoco
subprocess.run([hugs, "sim", "export", "--in", validated, "--row", str(row), "--out", scene], check=True, capture_output=True)
m = mujoco.MjModel.from_xml_path(os.path.join(scene, "scene.xml")); data = mujoco.MjData(m)
mujoco.mj_resetDataKeyframe(m, data, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "grasp")); mujoco.mj_forward(m, data)
wrist = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "rh_wrist")
dp = np.linalg.norm(data.xpos[wrist] - d["grasp_qpos"][:3])
dq = 1 - abs(np.dot(data.xquat[wrist], d["grasp_qpos"][3:7]))
dj = max(abs(data.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]] - v)
         for n, v in zip(d["joint_names"], d["grasp_qpos"][7:]))
print(f"{dp:.2e} {dq:.2e} {dj:.2e}")
"#;
    let py = Command::new(python())
        .arg("-c")
        .arg(check)
        .arg(&first)
        .arg(&validated)
        .arg(bin("hugs"))
        .arg(&scene)
        .output()
        .expect("python");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let diffs: Vec<f64> = String::from_utf8_lossy(&py.stdout)
        .split_whitespace()
        .map(|v| v.parse().expect("a number"))
        .collect();
    assert!(
        diffs[0] < 1e-5 && diffs[1] < 1e-9 && diffs[2] < 1e-5,
        "root and joints against MuJoCo's: {diffs:?}"
    );

    let export = dir.path().join("replay");
    let res = hugs(&["sim", "export", "--row", "0", "--in"], &[&validated]);
    assert!(!res.status.success(), "--out is required");
    let res = Command::new(bin("hugs"))
        .args(["sim", "export", "--row", "0", "--in"])
        .arg(&validated)
        .arg("--out")
        .arg(&export)
        .output()
        .expect("hugs runs");
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let xml = std::fs::read_to_string(export.join("scene.xml")).expect("scene.xml");
    for key in
        ["name=\"pregrasp\"", "name=\"grasp\"", "name=\"squeeze\"", "name=\"object\"", "name=\"rh_palm\""]
    {
        assert!(xml.contains(key), "scene.xml lacks {key}");
    }
    assert!(export.join("meshes").read_dir().expect("meshes").count() > 5);
    let res = Command::new(bin("hugs"))
        .args(["sim", "export", "--row", "99", "--in"])
        .arg(&validated)
        .arg("--out")
        .arg(dir.path().join("nope"))
        .output()
        .expect("hugs runs");
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && stderr.contains("has 6 rows"), "{stderr}");

    // What MuJoCo sees at the keyframes of each validated grasp: one line per row, every hand
    // touching the object (it held the object up, so it must).
    let res = hugs(&["sim", "touches", "--json", "--in"], &[&validated]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&res.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    let passed: usize =
        counts.trim_start_matches('(').split(',').next().and_then(|n| n.trim().parse().ok()).expect("count");
    assert_eq!(lines.len(), passed, "one line per validated row");
    for l in &lines {
        for phase in ["grasp", "squeeze"] {
            assert_eq!(l[phase].as_array().expect("per hand").len(), 1, "{l}");
        }
        // The squeeze keyframe is the fingers' targets, pressed into the object by design; the
        // grasp keyframe is where the fingers meet it.
        let squeeze = &l["squeeze"][0];
        assert!(squeeze["bodies"].as_u64().expect("bodies") >= 2, "{l}");
        assert!(!l["squeeze_contacts"].as_array().expect("MuJoCo's contacts").is_empty(), "{l}");
        let grasp = &l["grasp"][0];
        assert!(grasp["tips"].as_u64().expect("tips") >= 2, "{l}");
        assert!(grasp["penetration_m"].as_f64().expect("depth") <= 0.002, "{l}");
    }
    let res = hugs(&["sim", "touches", "--all", "--in"], &[&validated]);
    let summary = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success() && summary.starts_with("rows: 6\n"), "{summary}");
}

#[test]
fn filter_rejects_truncated_and_foreign_files_and_writes_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let grasps = optimize(dir.path());
    let bytes = std::fs::read(&grasps).expect("read");
    let truncated = dir.path().join("truncated.parquet");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).expect("write");
    let out = dir.path().join("out.parquet");
    let res = hugs(&["filter", "--in"], &[&truncated, Path::new("--out"), &out]);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success(), "a truncated file was filtered");
    assert!(stderr.contains("truncated.parquet") && stderr.contains("truncated or corrupt"), "{stderr}");
    assert!(!out.exists(), "nothing may be written for a bad input");

    // A Parquet file that is not a grasp file: the scene catalog.
    let catalog = dir.path().join("scenes.parquet");
    let res = Command::new(bin("hugs"))
        .args(["scenes", "build", "--objects", "builtin:2", "--out"])
        .arg(&catalog)
        .arg("--objects-dir")
        .arg(dir.path().join("objects"))
        .output()
        .expect("hugs runs");
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let res = hugs(&["filter", "--in"], &[&catalog, Path::new("--out"), &out]);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && stderr.contains("not a grasp file"), "{stderr}");
    assert!(!out.exists());
}
