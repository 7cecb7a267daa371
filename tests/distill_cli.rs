//! `hugs distill` on a real run: train a generator on one object's validated grasps, evaluate it on
//! the held-out other object (availability labels against DuckDB's reading of the run, sampled
//! grasps lift-tested, written as a grasp file that pyarrow and `hugs filter` read), sample one
//! scene; and the refusals.

use std::path::Path;
use std::process::{Command, Output};

use hugs_e2e::{bin, python_check};

fn hugs(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut c = Command::new(bin("hugs"));
    c.args(args);
    for (flag, p) in paths {
        c.arg(flag).arg(p);
    }
    c.output().expect("hugs runs")
}

fn ok(o: Output, what: &str) -> String {
    assert!(o.status.success(), "{what} failed:\n{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn refused(o: Output, words: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "expected a refusal, got success:\n{err}");
    for w in words {
        assert!(err.contains(w), "the error does not say `{w}`:\n{err}");
    }
}

/// The checks of a finished evaluation, in Python: the labels of availability.csv against the
/// run's validated (scene, mode) pairs read by DuckDB, the sampled grasp file read by pyarrow,
/// eval.json's figures recomputed. Prints a JSON summary.
const CHECK_EVAL: &str = r#"
import sys, json, csv, hashlib, duckdb, pyarrow.parquet as pq
import xml.etree.ElementTree as ET
run, model, ev, held = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
side = json.load(open(model + '/distill.json'))
assert side['weights_sha256'] == hashlib.sha256(open(model + '/distill.safetensors', 'rb').read()).hexdigest()
valid = set(duckdb.sql(f"""
  select distinct g.scene_id, g.mode from read_parquet('{run}/grasps/*.parquet') g
  join read_parquet('{run}/scenes.parquet') s using (scene_id)
  where g.success and s.object_id = '{held}'""").fetchall())
scenes = set(r[0] for r in duckdb.sql(
  f"select scene_id from read_parquet('{run}/scenes.parquet') where object_id = '{held}'").fetchall())
rows = list(csv.DictReader(open(ev + '/availability.csv')))
assert set(r['scene_id'] for r in rows) == scenes, 'every held-out scene is scored'
labels = set((r['scene_id'], r['mode']) for r in rows if r['available'] == 'true')
assert labels == valid, (sorted(labels ^ valid))[:5]
assert len(rows) == 4 * len(scenes)
scored = [(float(r['score']), r['available'] == 'true') for r in rows]
t = pq.read_table(ev + '/samples.parquet')
d = t.to_pylist()
assert set(r['prior_method'] for r in d) == {'distilled'}
assert all(r['success'] is not None for r in d), 'every sample was lift-tested'
hands = {r['mode']: r['hand'] for r in d}
assert hands.get('both-full', 'shadow-right+shadow-left') == 'shadow-right+shadow-left'
assert all(h == 'shadow-right' for m, h in hands.items() if m != 'both-full')
assert all((r['left_grasp_wrist'] is not None) == (r['mode'] == 'both-full') for r in d)
md = t.schema.metadata
assert json.loads(md[b'hugs.hands'])['right'] == 'shadow-right'
e = json.load(open(ev + '/eval.json'))
assert e['lift_test']['tested'] == len(d)
assert e['lift_test']['validated'] == sum(1 for r in d if r['success'])
tp = sum(1 for s, a in scored if s >= e['threshold'] and a)
pred = sum(1 for s, a in scored if s >= e['threshold'])
assert e['availability']['predicted'] == pred
assert abs(e['availability']['precision'] - (tp / pred if pred else 1.0)) < 1e-9
pr = list(csv.DictReader(open(ev + '/pr.csv')))
assert len(pr) == 101
for name in ['pr.svg', 'success.svg']:
    root = ET.parse(ev + '/' + name).getroot()
    assert root.tag.endswith('svg') and len(list(root.iter())) > 20, name
import struct, zlib
png = open(ev + '/pr.png', 'rb').read()
assert png[:8] == bytes([137, 80, 78, 71, 13, 10, 26, 10])
pos, chunks = 8, {}
while pos < len(png):
    n, kind = struct.unpack('>I4s', png[pos:pos + 8])
    data = png[pos + 8:pos + 8 + n]
    assert struct.unpack('>I', png[pos + 8 + n:pos + 12 + n])[0] == zlib.crc32(kind + data), kind
    chunks[kind] = chunks.get(kind, b'') + data
    pos += 12 + n
w, h, depth, color = struct.unpack('>IIBB', chunks[b'IHDR'][:10])
assert (w, h, depth, color) == (640, 520, 8, 2)
raw = zlib.decompress(chunks[b'IDAT'])
rows = [raw[r * (3 * w + 1) + 1:(r + 1) * (3 * w + 1)] for r in range(h)]
assert all(raw[r * (3 * w + 1)] == 0 for r in range(h))
px = [bytes(row[i:i + 3]) for row in rows for i in range(0, 3 * w, 3)]
ink = sum(1 for p in px if p != b'\xff\xff\xff')
assert ink > 0.01 * w * h and len(set(px)) >= 6, (ink, len(set(px)))
print(json.dumps({'samples': len(d), 'validated': e['lift_test']['validated'],
                  'scenes': sorted(scenes), 'labels': len(labels)}))
"#;

#[test]
fn a_generator_trained_on_a_run_is_evaluated_on_a_held_out_object() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    ok(
        hugs(
            &["run", "--objects", "builtin:2", "--max-poses", "1", "--budget", "4", "--job-size", "4"],
            &[("--workers", Path::new("2")), ("--prior", Path::new("heur-multi")), ("--out", &run)],
        ),
        "hugs run",
    );
    let objects = python_check(
        "import sys, pyarrow.parquet as pq; print(' '.join(sorted(set(pq.read_table(sys.argv[1] + '/scenes.parquet')['object_id'].to_pylist()))))",
        &[&run],
    );
    let objects: Vec<&str> = objects.split_whitespace().collect();
    assert_eq!(objects.len(), 2, "{objects:?}");
    let (trained, held) = (objects[0], objects[1]);
    let split = tmp.path().join("held-out.txt");
    std::fs::write(&split, format!("# held out\n{held}\n")).expect("split");
    let data = format!("run:{}", run.display());
    let model = tmp.path().join("model");

    // Training: the held-out object's scenes are not seen, and the loss falls.
    ok(
        hugs(
            &["distill", "train", "--data", &data, "--iterations", "60", "--scenes", "8", "--batch", "32"],
            &[("--split", &split), ("--out", &model)],
        ),
        "distill train",
    );
    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("distill.json")).expect("sidecar"))
            .expect("json");
    assert_eq!(side["train_objects"], serde_json::json!([trained]));
    assert_eq!(side["held_out"], serde_json::json!([held]));
    assert_eq!(side["counts"][0], 12, "one object's 12 scenes");
    assert_eq!(side["hands"]["right"], "shadow-right");
    let loss = std::fs::read_to_string(model.join("loss.csv")).expect("loss.csv");
    let totals: Vec<f64> =
        loss.lines().skip(1).map(|l| l.split(',').nth(1).expect("total").parse().expect("number")).collect();
    assert_eq!(totals.len(), 60);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&totals[54..]) < 0.5 * mean(&totals[..6]),
        "loss {} → {}",
        mean(&totals[..6]),
        mean(&totals[54..])
    );

    // Evaluation at threshold 0: every mode of every held-out scene sampled and lift-tested.
    let ev = tmp.path().join("eval");
    let o = hugs(
        &["distill", "eval", "--data", &data, "--threshold", "0", "--samples", "8", "--keep", "2"],
        &[("--model", &model), ("--split", &split), ("--out", &ev)],
    );
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    ok(o, "distill eval");
    assert!(stderr.contains("12 held-out scenes of 1 objects"), "{stderr}");
    let summary: serde_json::Value =
        serde_json::from_str(&python_check(CHECK_EVAL, &[&run, &model, &ev, Path::new(held)]))
            .expect("check json");
    assert_eq!(summary["samples"], 12 * 4 * 2, "{summary}");
    let md = std::fs::read_to_string(ev.join("eval.md")).expect("eval.md");
    for part in [
        "## Contact-mode availability",
        "## Lift test of the sampled grasps",
        "Failure causes",
        "| **all** |",
    ] {
        assert!(md.contains(part), "eval.md lacks {part}:\n{md}");
    }

    // The data's own validated grasps of the held-out scenes, carried through the generator's
    // representation and back to rows, hold again: the conversion loses nothing the test sees.
    let replay = tmp.path().join("replay");
    ok(
        hugs(
            &["distill", "eval", "--data", &data, "--replay"],
            &[("--model", &model), ("--split", &split), ("--out", &replay)],
        ),
        "distill eval --replay",
    );
    let counts = python_check(
        &format!(
            "import sys, json, duckdb\nn = duckdb.sql(\"select count(*) from read_parquet('{run}/grasps/*.parquet') g join read_parquet('{run}/scenes.parquet') s using (scene_id) where g.success and s.object_id = '{held}' and g.mode != 'both-three'\").fetchall()[0][0]\ne = json.load(open(sys.argv[1] + '/eval.json'))['lift_test']\nprint(n, e['tested'], e['validated'])",
            run = run.display()
        ),
        &[&replay],
    );
    let c: Vec<usize> = counts.split_whitespace().map(|v| v.parse().expect("count")).collect();
    assert_eq!(c[0], c[1], "every validated grasp of the held-out object is replayed: {counts}");
    assert!(c[1] > 0 && 10 * c[2] >= 9 * c[1], "replayed grasps hold again: {counts}");

    // A run with a shard missing (interrupted): its scenes have no labels and are not scored.
    let partial = tmp.path().join("partial");
    ok(Command::new("cp").arg("-r").arg(&run).arg(&partial).output().expect("cp"), "cp -r");
    let removed = python_check(
        "import sys, glob, os, pyarrow.parquet as pq\nfor f in sorted(glob.glob(sys.argv[1] + '/grasps/*.parquet')):\n    ids = set(pq.read_table(f)['scene_id'].to_pylist())\n    if any(i.startswith(sys.argv[2] + '/') for i in ids):\n        os.remove(f); print(len(ids)); break",
        &[&partial, Path::new(held)],
    );
    let removed: usize = removed.parse().expect("scenes of the removed shard");
    let part_eval = tmp.path().join("partial-eval");
    ok(
        hugs(
            &["distill", "eval", "--data", &format!("run:{}", partial.display()), "--threshold", "2"],
            &[("--model", &model), ("--split", &split), ("--out", &part_eval)],
        ),
        "distill eval of a partial run",
    );
    let scored = std::fs::read_to_string(part_eval.join("availability.csv")).expect("availability.csv");
    assert!(removed > 0 && scored.lines().count() == 1 + 4 * (12 - removed), "{removed} removed:\n{scored}");

    // The sampled file is a grasp file like any other: `hugs filter` re-tests it to the same verdicts.
    // (eval tests generated grasps without the factory's grasp-keyframe check: so does this.)
    let refiltered = tmp.path().join("refiltered.parquet");
    let unchecked = tmp.path().join("unchecked.toml");
    std::fs::write(&unchecked, "grasp_check = false\n").expect("sim config");
    ok(
        hugs(
            &["filter"],
            &[("--in", &ev.join("samples.parquet")), ("--out", &refiltered), ("--config", &unchecked)],
        ),
        "hugs filter",
    );
    let same = python_check(
        "import sys, pyarrow.parquet as pq\na, b = (pq.read_table(p).sort_by([('scene_id', 'ascending'), ('attempt_index', 'ascending')]) for p in sys.argv[1:])\nprint(a['success'].equals(b['success']) and a['failure_reason'].equals(b['failure_reason']), a.num_rows)",
        &[&ev.join("samples.parquet"), &refiltered],
    );
    assert_eq!(same, "True 96");

    // One scene by `hugs distill sample`: the availability and the grasps eval drew for it.
    let scene = summary["scenes"][5].as_str().expect("scene id").to_string();
    let out = ok(
        hugs(
            &[
                "distill",
                "sample",
                "--scene",
                &scene,
                "--threshold",
                "0",
                "--samples",
                "8",
                "--keep",
                "2",
                "--json",
            ],
            &[("--model", &model), ("--scenes", &run)],
        ),
        "distill sample",
    );
    let v: serde_json::Value = serde_json::from_str(&out).expect("sample json");
    assert_eq!(v["scene_id"], scene.as_str());
    assert_eq!(v["availability"].as_object().expect("scores").len(), 4);
    let grasps = v["grasps"].as_array().expect("grasps");
    assert_eq!(grasps.len(), 8);
    let want = python_check(
        "import sys, json, pyarrow.parquet as pq\nt = [r for r in pq.read_table(sys.argv[1]).to_pylist() if r['scene_id'] == sys.argv[2]]\nt.sort(key=lambda r: r['attempt_index'])\nprint(json.dumps([r['right_grasp_wrist'] for r in t]))",
        &[&ev.join("samples.parquet"), Path::new(&scene)],
    );
    let want: Vec<Vec<f64>> = serde_json::from_str(&want).expect("wrists");
    assert_eq!(want.len(), 8);
    for (g, w) in grasps.iter().zip(&want) {
        let got: Vec<f64> = serde_json::from_value(g["right"]["grasp_wrist"].clone()).expect("wrist");
        assert!(got.iter().zip(w).all(|(a, b)| (a - b).abs() < 1e-6), "{got:?} vs {w:?}");
    }

    // Refusals, each naming what is wrong.
    refused(
        hugs(
            &["distill", "sample", "--scene", "nope/pose000/scale020"],
            &[("--model", &model), ("--scenes", &run)],
        ),
        &["nope/pose000/scale020", "scenes.parquet"],
    );
    let trained_split = tmp.path().join("trained.txt");
    std::fs::write(&trained_split, format!("{trained}\n")).expect("split");
    refused(
        hugs(
            &["distill", "eval", "--data", &data],
            &[("--model", &model), ("--split", &trained_split), ("--out", &ev)],
        ),
        &[trained, "trained on it"],
    );
    let absent = tmp.path().join("absent.txt");
    std::fs::write(&absent, "no_such_object\n").expect("split");
    refused(
        hugs(
            &["distill", "eval", "--data", &data],
            &[("--model", &model), ("--split", &absent), ("--out", &ev)],
        ),
        &["none of the 1 objects", "absent.txt"],
    );
    refused(
        hugs(&["distill", "train", "--data", "runs/x"], &[("--out", &tmp.path().join("m2"))]),
        &["runs/x", "expected run:<factory run directory>"],
    );
    std::fs::write(model.join("distill.safetensors"), b"not weights").expect("spoil");
    refused(
        hugs(&["distill", "sample", "--scene", &scene], &[("--model", &model), ("--scenes", &run)]),
        &["distill.safetensors", "sha256"],
    );
}
