//! `hugs prior train` and `hugs prior eval` on a HUGS-Human tree numpy writes: training with a
//! split records the held-out objects, evaluation prints the Table-1 metrics for the learned
//! prior and scale rules, refuses a split whose objects the prior was trained on, and training
//! refuses a malformed tree with the reason.

use std::path::Path;
use std::process::Command;

use hugs_e2e::{bin, python};

fn cube_obj(path: &Path, a: f64, b: f64, c: f64) {
    let mut s = String::new();
    for (x, y, z) in [
        (-1., -1., -1.),
        (1., -1., -1.),
        (1., 1., -1.),
        (-1., 1., -1.),
        (-1., -1., 1.),
        (1., -1., 1.),
        (1., 1., 1.),
        (-1., 1., 1.),
    ] {
        s += &format!("v {} {} {}\n", x * a / 2.0, y * b / 2.0, z * c / 2.0);
    }
    for f in [
        [1, 3, 2],
        [1, 4, 3],
        [5, 6, 7],
        [5, 7, 8],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 4, 8],
        [3, 8, 7],
        [4, 1, 5],
        [4, 5, 8],
    ] {
        s += &format!("f {} {} {}\n", f[0], f[1], f[2]);
    }
    std::fs::write(path, s).expect("obj");
}

#[test]
fn train_then_eval_on_held_out_objects_of_a_hugs_human_tree() {
    let dir = tempfile::tempdir().expect("tmp");
    let root = dir.path().join("human");
    std::fs::create_dir_all(root.join("object")).expect("mkdir");
    // Ten objects: cubes grasped with the full hand, rods with two hands.
    for k in 0..10 {
        let name = format!("{}_{k}", if k % 2 == 0 { "cube" } else { "rod" });
        let s = 0.05 + 0.005 * k as f64;
        if k % 2 == 0 {
            cube_obj(&root.join(format!("object/{name}.obj")), s, s, s)
        } else {
            cube_obj(&root.join(format!("object/{name}.obj")), 4.0 * s, s / 2.0, s / 2.0)
        }
        std::fs::create_dir_all(root.join(format!("grasp/{name}"))).expect("mkdir");
    }
    let script = format!(
        r#"
import numpy as np
root = "{root}"
def hand(contacts, trans):
    return {{"contacts": np.array(contacts, dtype=bool), "trans": np.array(trans), "rot": np.zeros(3), "mano_pose": np.zeros(45)}}
for k in range(10):
    name = ("cube" if k % 2 == 0 else "rod") + f"_{{k}}"
    for j in range(6):
        if k % 2 == 0:
            d = {{"hand": {{"right": hand([1, 1, 1, 1, 1], [0.0, 0.0, 0.1 + 0.01 * j]), "left": None}}}}
        else:
            d = {{"hand": {{"right": hand([1, 1, 1, 1, 0], [0.1, 0.0, 0.05]), "left": hand([1, 1, 1, 1, 1], [-0.1, 0.0, 0.05])}}}}
        np.save(f"{{root}}/grasp/{{name}}/{{j:03d}}.npy", d, allow_pickle=True)
"#,
        root = root.display()
    );
    let py = Command::new(python()).arg("-c").arg(&script).output().expect("python runs");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let data = format!("hugs-human:{}", root.display());
    let prior = dir.path().join("prior");
    let train = Command::new(bin("hugs"))
        .args(["prior", "train", "--data", &data, "--split", "seed:3"])
        .args(["--mode-iterations", "40", "--pose-iterations", "5", "--batch", "16", "--out"])
        .arg(&prior)
        .output()
        .expect("hugs prior train runs");
    let text = String::from_utf8_lossy(&train.stdout);
    assert!(train.status.success(), "{text}{}", String::from_utf8_lossy(&train.stderr));
    assert!(text.contains("holding out 2 of 10 objects"), "{text}");
    let log = std::fs::read_to_string(prior.join("loss.csv")).expect("loss log");
    assert_eq!(log.lines().count(), 1 + 40 + 5, "one line per iteration");
    assert_eq!(log.lines().next(), Some("head,iteration,loss,lr,clouds"));
    let sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(prior.join("prior.json")).expect("sidecar"))
            .expect("json");
    assert_eq!(sidecar["train_objects"].as_array().map(Vec::len), Some(8), "{sidecar}");
    assert_eq!(sidecar["data_sha256"].as_str().map(str::len), Some(64));
    let eval = Command::new(bin("hugs"))
        .args(["prior", "eval", "--prior"])
        .arg(&prior)
        .args(["--data", &data, "--split", "seed:3", "--json"])
        .output()
        .expect("hugs prior eval runs");
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).expect("json");
    assert_eq!(v["test_objects"], 2, "{v}");
    for method in ["learned", "scale_rules"] {
        for m in ["kl", "soft_precision", "soft_recall"] {
            let x = v[method][m].as_f64().unwrap_or(f64::NAN);
            assert!(x.is_finite() && x >= 0.0, "{method}.{m} = {x}: {v}");
        }
        assert!(v[method]["soft_precision"].as_f64() <= Some(1.0 + 1e-9));
    }
    // The pose head: per mode with demonstrations, on held-out and on training objects, how
    // near the retained wrists come to the demonstrations.
    for set in ["wrists", "wrists_train"] {
        let modes = v[set].as_object().unwrap_or_else(|| panic!("{set}: {v}"));
        assert!(!modes.is_empty(), "{set}: {v}");
        for (mode, w) in modes {
            for dir in ["wrist_to_demo", "demo_to_wrist"] {
                let w = &w[dir];
                assert!(w["count"].as_u64() > Some(0), "{set}.{mode}.{dir}: {w}");
                for key in ["median_distance_m", "median_angle_rad"] {
                    let x = w[key].as_f64().unwrap_or(f64::NAN);
                    assert!(x.is_finite() && x >= 0.0, "{set}.{mode}.{dir}.{key} = {x}");
                }
                assert!(w["median_angle_rad"].as_f64() <= Some(std::f64::consts::PI + 1e-9), "{w}");
                let share = w["share_close"].as_f64().unwrap_or(f64::NAN);
                assert!((0.0..=1.0).contains(&share), "{set}.{mode}.{dir}: share {share}");
            }
        }
    }
    // Evaluating on objects the prior was trained on is refused.
    let other = Command::new(bin("hugs"))
        .args(["prior", "eval", "--prior"])
        .arg(&prior)
        .args(["--data", &data, "--split", "seed:4"])
        .output()
        .expect("hugs prior eval runs");
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success() && err.contains("was trained on held-out object"), "{err}");
    // A tree without grasp/ is refused with what was expected.
    let bad = Command::new(bin("hugs"))
        .args(["prior", "train", "--data"])
        .arg(format!("hugs-human:{}", dir.path().join("nothing").display()))
        .arg("--out")
        .arg(dir.path().join("p2"))
        .output()
        .expect("hugs prior train runs");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && err.contains("grasp/<obj>/*.npy"), "{err}");
}
