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

/// Python: quaternions `[w, x, y, z]` multiplied, and a vector rotated.
const QUATERNIONS: &str = r#"
import numpy as np
def qmul(a, b):
    w1, x1, y1, z1 = a; w2, x2, y2, z2 = b
    return np.array([w1*w2 - x1*x2 - y1*y2 - z1*z2, w1*x2 + x1*w2 + y1*z2 - z1*y2,
                     w1*y2 - x1*z2 + y1*w2 + z1*x2, w1*z2 + x1*y2 - y1*x2 + z1*w2])
def rot(q, v):
    return qmul(qmul(q, np.r_[0, v]), q * [1, -1, -1, -1])[1:]
"#;

/// Export → import → filter gives the lift test's verdicts back; DexGraspBench-style records of
/// floating objects (NumPy's own pickles, other keys, the scene moved off the table) are put back
/// on it by the orientation rule, the grasp kept relative to the object.
#[test]
fn dexgraspbench_records_come_back_and_floating_ones_are_put_on_the_table() {
    let dir = tempfile::tempdir().expect("tempdir");
    let grasps = dir.path().join("grasps.parquet");
    let res = Command::new(bin("hugs"))
        .args(["optimize", "--object", "box_90x60x30mm", "--scale", "0.06", "--hand", "shadow"])
        .args(["--mode", "single-full", "--attempts", "12", "--seed", "3", "--objects-dir"])
        .arg(dir.path().join("objects"))
        .arg("--out")
        .arg(&grasps)
        .output()
        .expect("hugs runs");
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let judged = dir.path().join("judged.parquet");
    let res = hugs(&["filter", "--out"], &[&judged, Path::new("--in"), &grasps]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));

    let dgb = dir.path().join("dgb");
    let res = hugs(&["export", "dexgraspbench", "--out"], &[&dgb, Path::new("--in"), &judged]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let back = dir.path().join("back.parquet");
    // A link back up the tree is not followed (the walk would never end).
    std::os::unix::fs::symlink(&dgb, dgb.join("grasps").join("loop")).expect("symlink");
    let res = hugs(&["import", "dexgraspbench", "--out"], &[&back, &dgb]);
    let said = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(
        said.contains("12 grasps imported")
            && said.contains("1 scenes of 1 objects")
            && said.contains("0 turned"),
        "{said}"
    );
    let refiltered = dir.path().join("refiltered.parquet");
    let res = hugs(&["filter", "--out"], &[&refiltered, Path::new("--in"), &back]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));

    // The same scene, wrists to rounding, joints exactly, and the same verdicts.
    let same = r#"
import sys, json, math, pyarrow.parquet as pq
a_path, b_path = sys.argv[1:3]
def rows(p):
    return {(r["scene_id"], r["attempt_index"]): r for r in pq.read_table(p).to_pylist()}
def scenes(p):
    return json.loads(pq.read_schema(p).metadata[b"hugs.scenes"])
a, b = rows(a_path), rows(b_path)
assert a.keys() == b.keys() and len(a) == 12, (a.keys(), b.keys())
[sa], [sb] = scenes(a_path), scenes(b_path)
for k in ["scene_id", "position", "quaternion", "scale_factor", "half_diagonal", "mass", "pose_index", "pose_probability"]:
    assert sa[k] == sb[k], (k, sa[k], sb[k])
assert sb["mesh_path"].endswith("dgb/objects/box_90x60x30mm/mesh/simplified.obj"), sb["mesh_path"]
wrist = 0.0
for k, x in a.items():
    y = b[k]
    assert y["prior_method"] == "external" and math.isnan(y["energy_total"]), y
    for phase in ["pregrasp", "grasp", "squeeze"]:
        assert x[f"right_{phase}_qpos"] == y[f"right_{phase}_qpos"], phase
        wrist = max(wrist, max(abs(p - q) for p, q in zip(x[f"right_{phase}_wrist"], y[f"right_{phase}_wrist"])))
    assert (x["success"], x["failure_reason"]) == (y["success"], y["failure_reason"]), (k, x["failure_reason"], y["failure_reason"])
assert wrist < 1e-12, wrist
print(sum(1 for x in a.values() if x["success"]), f"{wrist:.1e}")
"#;
    let out = hugs_e2e::python_check(same, &[&judged, &refiltered]);
    eprintln!("round trip: validated, largest wrist difference: {out}");

    // DexGraspBench's own kind of record: written by NumPy, no hugs_* keys, joint names without
    // the side prefix, an array of another shape beside, and the whole scene lifted, turned about
    // a vertical axis (a quarter turn: the box's bounding box, so its half-diagonal, stays) and
    // tilted off its resting face.
    let floating = dir.path().join("floating/graspdata/box/tilted");
    let float = QUATERNIONS.to_string()
        + r#"
import sys, os, glob
src, dst = sys.argv[1:3]
os.makedirs(dst)
def axis(a, deg):
    h = np.radians(deg) / 2; return np.r_[np.cos(h), np.sin(h) * np.array(a, float)]
g = qmul(axis([1, 0, 0], 12), axis([0, 0, 1], 90)); shift = np.array([0.3, -0.2, 0.5])
move = lambda p: np.r_[rot(g, p[:3]) + shift, qmul(g, p[3:7])]
for f in sorted(glob.glob(os.path.join(src, "**/*.npy"), recursive=True)):
    d = np.load(f, allow_pickle=True).item()
    r = {"obj_path": d["obj_path"], "obj_scale": np.float64(d["obj_scale"]), "obj_pose": move(d["obj_pose"]),
         "joint_names": [n.removeprefix("rh_") for n in d["joint_names"]],
         "contact_points": np.zeros((5, 3), np.float32)}
    for k in ["pregrasp_qpos", "grasp_qpos", "squeeze_qpos"]:
        r[k] = np.r_[move(d[k][:7]), d[k][7:]]
    np.save(os.path.join(dst, f"{d['hugs_attempt_index']}.npy"), r)
print(len(os.listdir(dst)))
"#;
    let n = hugs_e2e::python_check(&float, &[&dgb, &floating]);
    assert_eq!(n, "12");
    let stable = dir.path().join("stable.parquet");
    let res = hugs(&["import", "dexgraspbench", "--out"], &[&stable, &dir.path().join("floating")]);
    let said = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(said.contains("1 scenes of 1 objects") && said.contains("1 turned (up to 12.0°)"), "{said}");
    let record = dir.path().join("record.parquet");
    let res = hugs(
        &["import", "dexgraspbench", "--orientation", "record", "--out"],
        &[&record, &dir.path().join("floating")],
    );
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let restable = dir.path().join("restable.parquet");
    let res = hugs(&["filter", "--out"], &[&restable, Path::new("--in"), &stable]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));

    // Stable: the object rests as it did, turned 90° about the vertical; the grasp is where it was
    // on the object; mass and half-diagonal follow the catalog's rules. Record: the tilt is kept and
    // the lowest point of the pieces touches the table.
    let placed = QUATERNIONS.to_string()
        + r#"
import sys, json, glob, os, pyarrow.parquet as pq
judged, stable, record, restable = sys.argv[1:5]
def inv(p):
    c = p[3:] * [1, -1, -1, -1]; return np.r_[-rot(c, p[:3]), c]
def mul(a, b):
    return np.r_[rot(a[3:], b[:3]) + a[:3], qmul(a[3:], b[3:])]
def pose(s):
    return np.r_[s["position"], s["quaternion"]]
def scene(p):
    [s] = json.loads(pq.read_schema(p).metadata[b"hugs.scenes"]); return s
def same_q(a, b):
    return 1 - abs(np.dot(a, b)) < 1e-12
a, s, r = scene(judged), scene(stable), scene(record)
yaw = np.r_[np.cos(np.radians(45)), 0, 0, np.sin(np.radians(45))]
assert same_q(s["quaternion"], qmul(yaw, a["quaternion"])), (s["quaternion"], a["quaternion"])
assert abs(s["position"][2] - a["position"][2]) < 1e-9, (s["position"], a["position"])
for k in ["mass", "half_diagonal"]:
    assert abs(s[k] / a[k] - 1) < 1e-9, (k, s[k], a[k])
# The resting face is the same; its index may differ where faces tie in probability.
assert abs(s["pose_probability"] - a["pose_probability"]) < 1e-9, (s["pose_probability"], a["pose_probability"])
assert s["scene_id"] == "box_90x60x30mm/tilted", s["scene_id"]
ta = {x["attempt_index"]: x for x in pq.read_table(judged).to_pylist()}
worst = 0.0
for x in pq.read_table(stable).to_pylist():
    y = ta[x["attempt_index"]]
    for phase in ["pregrasp", "grasp", "squeeze"]:
        rel_x = mul(inv(pose(s)), np.array(x[f"right_{phase}_wrist"]))
        rel_y = mul(inv(pose(a)), np.array(y[f"right_{phase}_wrist"]))
        worst = max(worst, np.abs(rel_x[:3] - rel_y[:3]).max(), 1 - abs(np.dot(rel_x[3:], rel_y[3:])))
assert worst < 1e-9, worst
tilt = np.r_[np.cos(np.radians(6)), np.sin(np.radians(6)), 0, 0]
assert same_q(r["quaternion"], qmul(qmul(tilt, yaw), a["quaternion"])), r["quaternion"]
assert r["pose_probability"] == 0.0
lowest = min(rot(np.array(r["quaternion"]), np.array(v) * r["scale_factor"])[2] + r["position"][2]
             for f in glob.glob(os.path.join(os.path.dirname(record), os.path.dirname(os.path.dirname(r["mesh_path"])), "urdf/meshes/*.obj"))
             for v in ([float(t) for t in l.split()[1:4]] for l in open(f) if l.startswith("v ")))
assert abs(lowest) < 1e-9, lowest
va = {k: x["success"] for k, x in ta.items()}
vb = {x["attempt_index"]: x["success"] for x in pq.read_table(restable).to_pylist()}
print(sum(va[k] == vb[k] for k in va), f"{worst:.1e}")
"#;
    let out = hugs_e2e::python_check(&placed, &[&judged, &stable, &record, &restable]);
    eprintln!("floating records put back: same verdicts of 12, largest grasp difference: {out}");
    // The same grasp of the same resting object, a quarter turn and a shift away on the table.
    assert!(out.starts_with("12 "), "the lift test's verdicts changed with the placement: {out}");

    // A record without its grasp, or of another hand's joints, is refused with the file named.
    let broken = dir.path().join("broken");
    let script = r#"
import sys, os, numpy as np
src, dst = sys.argv[1:3]
d = np.load(src, allow_pickle=True).item()
os.makedirs(os.path.join(dst, "a")); os.makedirs(os.path.join(dst, "b"))
np.save(os.path.join(dst, "a/0.npy"), {k: v for k, v in d.items() if k != "grasp_qpos"})
d["joint_names"] = d["joint_names"][::-1]
np.save(os.path.join(dst, "b/0.npy"), d)
"#;
    let first = floating.join("0.npy");
    hugs_e2e::python_check(script, &[&first, &broken]);
    let res =
        hugs(&["import", "dexgraspbench", "--out"], &[&dir.path().join("x.parquet"), &broken.join("a")]);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && stderr.contains("a/0.npy: the record has no `grasp_qpos`"), "{stderr}");
    let res =
        hugs(&["import", "dexgraspbench", "--out"], &[&dir.path().join("x.parquet"), &broken.join("b")]);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && stderr.contains("b/0.npy: joint_names"), "{stderr}");
    assert!(!dir.path().join("x.parquet").exists(), "nothing is written for a bad record");
}
