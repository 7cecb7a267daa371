//! The whole factory as real processes on loopback: `hugs run` (the coordinator) with two
//! `hugs-worker` processes, each with its prior, optimizer, filter and sink stage processes joined
//! by iceoryx2 shared memory. A small run finishes with exactly one row per budgeted attempt and
//! statistics that equal a recount; SIGKILL of a worker, of a stage process, or of the coordinator
//! (then resumed) and a truncated shard all end in the dataset of the uninterrupted run; a job
//! whose stage crashes every time is given up and a rerun with a higher lease limit finishes it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime};

use hugs_e2e::{bin, python_check};

/// Scenes 6, one job each, 4 attempts per scene (one per mode): a run of a few seconds.
const RUN_ARGS: &[&str] = &[
    "run",
    "--objects",
    "builtin:2",
    "--max-poses",
    "1",
    "--max-scenes",
    "6",
    "--budget",
    "4",
    "--job-size",
    "1",
    "--workers",
    "2",
    "--optimizers",
    "1",
    "--lease-s",
    "30",
];

/// A `hugs run` process; SIGKILLed when dropped (its workers and their stages exit with it).
struct Run(Option<Child>);

impl Run {
    fn pid(&self) -> u32 {
        self.0.as_ref().map(Child::id).expect("running")
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn start(out: &Path) -> Run {
    let child = Command::new(bin("hugs"))
        .args(RUN_ARGS)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("hugs run starts");
    Run(Some(child))
}

fn finish(mut run: Run) -> Output {
    let child = run.0.take().expect("running");
    let out = child.wait_with_output().expect("hugs run ends");
    assert!(
        out.status.success(),
        "hugs run failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn run_to_end(out: &Path) -> Output {
    finish(start(out))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// (pid, command line) of the processes whose parent is `pid`.
fn children(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else { return out };
    for e in dir.flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else { continue };
        // The command name is in parentheses and may hold spaces: the parent pid follows the
        // last ')' and the state.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { continue };
        let ppid: Option<u32> = rest.split_whitespace().nth(1).and_then(|s| s.parse().ok());
        if ppid == Some(pid) {
            let cmd = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            out.push((p, cmd));
        }
    }
    out
}

fn kill9(pid: u32) {
    let ok = Command::new("kill").args(["-9", &pid.to_string()]).status().expect("kill runs").success();
    assert!(ok, "kill -9 {pid} failed");
}

fn shards(out: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(out.join("grasps"))
        .map(|d| {
            d.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "parquet")).collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Waits until the run has written its first shard (so that the kill lands mid-run).
fn wait_first_shard(out: &Path) {
    let t0 = Instant::now();
    while shards(out).is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(300), "no shard appeared");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The uninterrupted run of [`RUN_ARGS`] that the tests compare with or read (none writes to
/// it): made once per test binary, by the first test that asks, afresh under cargo's
/// `CARGO_TARGET_TMPDIR`.
fn reference_run() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("factory-reference-run");
        match std::fs::remove_dir_all(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => panic!("removing the last reference run {}: {e}", dir.display()),
        }
        run_to_end(&dir);
        dir
    })
}

fn assert_same_dataset(a: &Path, b: &Path) {
    hugs_e2e::assert_same_dataset(a, b, 24);
}

#[test]
fn two_workers_finish_a_run_and_a_rerun_says_it_is_finished() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let o = run_to_end(&out);
    let text = String::from_utf8_lossy(&o.stdout);
    for mode in ["single-two", "single-three", "single-full", "both-full"] {
        assert!(text.contains(mode), "the per-mode table names {mode}:\n{text}");
    }
    assert_eq!(shards(&out).len(), 6);
    for f in ["run.toml", "report.md", "stats/jobs.parquet", "stats/summary.parquet", "scenes.parquet"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // One row per budgeted attempt, each (scene, attempt) once; statistics equal a recount.
    let check = python_check(
        r#"
import sys, duckdb
d = sys.argv[1]
g = f"read_parquet('{d}/grasps/*.parquet')"
s = f"read_parquet('{d}/scenes.parquet')"
rows, keys, scenes = duckdb.sql(f"select count(*), count(distinct (scene_id, attempt_index)), count(distinct scene_id) from {g}").fetchall()[0]
assert (rows, keys, scenes) == (24, 24, 6), (rows, keys, scenes)
per_scene = duckdb.sql(f"select min(c), max(c) from (select count(*) c from {g} group by scene_id)").fetchall()[0]
assert per_scene == (4, 4), per_scene
# The hand column names the side; a bimanual row names both hands, right first. The statistics
# group by it.
hands = duckdb.sql(f"select distinct mode, hand from {g} order by all").fetchall()
assert hands == [("both-full", "shadow-right+shadow-left"), ("single-full", "shadow-right"),
                 ("single-three", "shadow-right"), ("single-two", "shadow-right")], hands
assert duckdb.sql(f"select distinct hand from read_parquet('{d}/stats/summary.parquet') where mode = 'single-two'").fetchall() == [("shadow-right",)]
recount = duckdb.sql(f"""
  select mode, round(half_diagonal_m, 6) bin, count(*) attempts, sum(case when success then 1 else 0 end) validated
  from {g} join {s} using (scene_id) group by all order by all""").fetchall()
stats = duckdb.sql(f"""
  select mode, round(scale_bin_m, 6), attempts, validated from read_parquet('{d}/stats/summary.parquet')
  order by all""").fetchall()
assert recount == stats, (recount, stats)
jobs = duckdb.sql(f"select sum(attempts), sum(validated) from read_parquet('{d}/stats/jobs.parquet')").fetchall()[0]
assert jobs == (24, sum(r[3] for r in recount)), jobs
# CPU seconds: every attempt's optimization and lift test cost some; the statistics are the rows'
# sums per mode, and every shard's sink cost is in them.
cpu = duckdb.sql(f"""
  select min(optimize_cpu_s), min(filter_cpu_s), min(prior_cpu_s), max(optimize_cpu_s) from {g}""").fetchall()[0]
assert cpu[0] > 0 and cpu[1] > 0 and cpu[2] >= 0 and cpu[3] < 600, cpu
rows = duckdb.sql(f"select mode, sum(prior_cpu_s), sum(optimize_cpu_s), sum(filter_cpu_s) from {g} group by all order by all").fetchall()
summed = duckdb.sql(f"""
  select mode, sum(prior_cpu_s), sum(optimize_cpu_s), sum(filter_cpu_s) from read_parquet('{d}/stats/summary.parquet')
  group by all order by all""").fetchall()
assert all(a[0] == b[0] and all(abs(x - y) < 1e-9 for x, y in zip(a[1:], b[1:])) for a, b in zip(rows, summed)), (rows, summed)
sink = duckdb.sql(f"select min(sink_cpu_s), sum(sink_cpu_s) from read_parquet('{d}/stats/jobs.parquet')").fetchall()[0]
assert sink[0] > 0 and sink[1] < 60, sink
print('ok')
"#,
        &[&out],
    );
    assert_eq!(check, "ok");
    let report = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(report.contains("per grasp") && report.contains("core-hours"), "{report}");
    assert!(text.contains("CPU: ") && text.contains("per validated grasp"), "{text}");
    // run.toml reads in Python and writes out every optimizer and lift-test setting the run used.
    let settings = python_check(
        r#"
import sys, tomllib
d = tomllib.load(open(sys.argv[1] + '/run.toml', 'rb'))
print(d['run']['budget'], 'solver_tolerance' in d['sim'], 'iterations' in d['optim'], 'grid' in d['optim'])
"#,
        &[&out],
    );
    assert_eq!(settings, "4 True True True");
    // Every validated grasp of the run touches the object where MuJoCo sees it: at the grasp
    // keyframe two or more of each hand's active fingertips (all, when fewer) are within 1 mm of
    // the object's convex pieces and no hand geom is more than 2 mm inside them (MuJoCo's geom
    // distance, `hugs sim touches` on the run directory, computed apart from the lift test).
    let touches = Command::new(bin("hugs"))
        .args(["sim", "touches", "--json", "--in"])
        .arg(&out)
        .output()
        .expect("hugs sim touches runs");
    assert!(touches.status.success(), "{}", stderr(&touches));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&touches.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert!(!lines.is_empty(), "the run validated no grasp:\n{text}");
    for l in &lines {
        for hand in l["grasp"].as_array().expect("per hand") {
            let (tips, active) =
                (hand["tips"].as_u64().expect("tips"), hand["active_tips"].as_u64().expect("n"));
            assert!(active >= 2 && tips >= 2, "a hand does not touch: {l}");
            assert!(hand["penetration_m"].as_f64().expect("depth") <= 0.002, "too deep: {l}");
        }
    }
    // Rerun: nothing to do, nothing rewritten.
    let before: BTreeMap<PathBuf, SystemTime> = shards(&out)
        .into_iter()
        .map(|p| (p.clone(), p.metadata().and_then(|m| m.modified()).expect("mtime")))
        .collect();
    let again = run_to_end(&out);
    assert!(stderr(&again).contains("already finished"), "{}", stderr(&again));
    assert!(out.join("finished").is_file() && !out.join("staging").exists());
    // A worker that arrives after the coordinator has left reads that the run is finished and
    // exits 0, instead of waiting for a coordinator that will not come back.
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let late = Command::new(bin("hugs-worker"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--worker-id", "late", "--give-up-s", "60"])
        .arg("--out")
        .arg(&out)
        .output()
        .expect("worker runs");
    assert!(late.status.success(), "{}", stderr(&late));
    assert!(stderr(&late).contains("the run is finished"), "{}", stderr(&late));
    for (p, t) in before {
        assert_eq!(
            p.metadata().and_then(|m| m.modified()).expect("mtime"),
            t,
            "{} was rewritten",
            p.display()
        );
    }
}

#[test]
fn crashes_and_a_truncated_shard_leave_the_dataset_of_an_uninterrupted_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    let baseline = reference_run();

    // kill -9 of a worker mid-run: its jobs go to the other worker (and its replacement).
    let out = dir.path().join("kill-worker");
    let run = start(&out);
    wait_first_shard(&out);
    let workers: Vec<(u32, String)> =
        children(run.pid()).into_iter().filter(|(_, c)| c.contains("hugs-worker")).collect();
    assert_eq!(workers.len(), 2, "{workers:?}");
    kill9(workers[0].0);
    let o = finish(run);
    assert!(stderr(&o).contains("starting another"), "{}", stderr(&o));
    assert_same_dataset(baseline, &out);

    // kill -9 of a stage process (the MuJoCo filter of one worker): restarted, job finished.
    let out = dir.path().join("kill-stage");
    let run = start(&out);
    wait_first_shard(&out);
    let worker =
        children(run.pid()).into_iter().find(|(_, c)| c.contains("hugs-worker")).expect("a worker").0;
    let filter =
        children(worker).into_iter().find(|(_, c)| c.contains("stage filter")).expect("a filter stage");
    kill9(filter.0);
    let o = finish(run);
    assert!(stderr(&o).contains("restarting"), "the worker restarts its stage:\n{}", stderr(&o));
    assert_same_dataset(baseline, &out);

    // kill -9 of the coordinator: the rerun resumes without redoing committed jobs.
    let out = dir.path().join("kill-coordinator");
    let run = start(&out);
    wait_first_shard(&out);
    // ... and until the ledger holds a commit.
    python_check(
        r#"
import sys, sqlite3, time
t0 = time.time()
while time.time() - t0 < 300:
    try:
        c = sqlite3.connect(sys.argv[1] + '/ledger.sqlite', timeout=5)
        if c.execute("select count(*) from jobs where state = 'committed'").fetchone()[0] > 0:
            break
    except sqlite3.Error:
        pass
    time.sleep(0.05)
"#,
        &[&out],
    );
    kill9(run.pid());
    drop(run);
    // Its workers notice and exit.
    std::thread::sleep(Duration::from_millis(500));
    let committed = python_check(
        r#"
import sys, sqlite3
c = sqlite3.connect(sys.argv[1] + '/ledger.sqlite')
print('\n'.join(r[0] for r in c.execute("select shard from jobs where state = 'committed'")))
"#,
        &[&out],
    );
    let committed: Vec<PathBuf> = committed.lines().filter(|l| !l.is_empty()).map(|l| out.join(l)).collect();
    assert!(!committed.is_empty() && committed.len() < 6, "killed mid-run: {committed:?}");
    // The coordinator records a commit in the ledger, then renames the shard into place: a kill
    // between the two leaves a committed job without its shard, which the rerun must redo. Every
    // shard in place must be left as it is.
    let (placed, unplaced): (Vec<PathBuf>, Vec<PathBuf>) = committed.into_iter().partition(|p| p.exists());
    assert!(!placed.is_empty(), "the first shard was in place before the kill");
    let mtimes: Vec<SystemTime> =
        placed.iter().map(|p| p.metadata().and_then(|m| m.modified()).expect("mtime")).collect();
    let o = run_to_end(&out);
    assert!(stderr(&o).contains("resumed"), "{}", stderr(&o));
    if !unplaced.is_empty() {
        assert!(stderr(&o).contains("missing or changed"), "{unplaced:?} are redone:\n{}", stderr(&o));
    }
    for (p, t) in placed.iter().zip(mtimes) {
        assert_eq!(p.metadata().and_then(|m| m.modified()).expect("mtime"), t, "{} was redone", p.display());
    }
    assert_same_dataset(baseline, &out);

    // A truncated shard is detected on the rerun and its job redone.
    let victim = shards(&out)[2].clone();
    let len = victim.metadata().expect("shard").len();
    std::fs::OpenOptions::new().write(true).open(&victim).and_then(|f| f.set_len(len / 2)).expect("truncate");
    let o = run_to_end(&out);
    assert!(stderr(&o).contains("missing or changed"), "{}", stderr(&o));
    assert_same_dataset(baseline, &out);
}

/// The cluster path as `deploy/README.md` describes it, on loopback: `hugs coordinator` and a
/// `hugs-worker --connect` started separately; the coordinator is SIGKILLed mid-run and started
/// again, and the worker, which kept retrying, finishes the run.
#[test]
fn a_worker_started_by_hand_outlives_a_coordinator_restart() {
    let dir = tempfile::tempdir().expect("tempdir");
    let baseline = reference_run();
    let out = dir.path().join("cluster");
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let coordinator = |out: &Path| {
        let child = Command::new(bin("hugs"))
            .arg("coordinator")
            .arg("--scenes")
            .arg(baseline.join("scenes.parquet"))
            .arg("--out")
            .arg(out)
            .args([
                "--listen",
                &endpoint,
                "--max-scenes",
                "6",
                "--budget",
                "4",
                "--job-size",
                "1",
                "--lease-s",
                "30",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("coordinator starts");
        Run(Some(child))
    };
    let first = coordinator(&out);
    let worker = Command::new(bin("hugs-worker"))
        .args(["--connect", &endpoint, "--worker-id", "by-hand", "--optimizers", "2", "--give-up-s", "120"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("worker starts");
    let worker = Run(Some(worker));
    wait_first_shard(&out);
    std::thread::sleep(Duration::from_millis(300));
    kill9(first.pid());
    drop(first);
    std::thread::sleep(Duration::from_secs(1));
    let _second = coordinator(&out);
    let o = finish(worker);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_same_dataset(baseline, &out);
}

/// A mesh that turns unreadable after the catalog was built: the run still finishes, every
/// attempt of that object is recorded as `invalid-input`, the others are untouched, and the
/// worker's log names the file.
#[test]
fn a_corrupt_mesh_fails_its_attempts_and_the_run_finishes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let st = Command::new(bin("hugs"))
        .args(["scenes", "build", "--objects", "builtin:2", "--max-poses", "1", "--out"])
        .arg(out.join("scenes.parquet"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("hugs runs");
    assert!(st.success());
    let mut objs: Vec<PathBuf> = std::fs::read_dir(out.join("objects"))
        .expect("objects")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "obj"))
        .collect();
    objs.sort();
    assert_eq!(objs.len(), 2);
    // What the optimizer and the lift test read is the object's solid: corrupt one of its pieces.
    let piece = objs[0].with_extension("pieces").join("piece_000.obj");
    std::fs::write(&piece, "v 0 0 nonsense\nf 1 2\n").expect("corrupt the piece");
    let o = Command::new(bin("hugs"))
        .args(["run", "--objects", "builtin:2", "--max-poses", "1", "--modes", "single-two", "--budget", "1"])
        .args(["--job-size", "4", "--workers", "2", "--optimizers", "1", "--out"])
        .arg(&out)
        .output()
        .expect("hugs run ends");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains(&piece.display().to_string()), "the log names the file:\n{}", stderr(&o));
    let bad = objs[0].file_stem().expect("stem").to_string_lossy().into_owned();
    let check = python_check(
        r#"
import sys, duckdb
d, bad = sys.argv[1], sys.argv[2]
rows = duckdb.sql(f"""select object_id = '{bad}', failure_reason, count(*) from read_parquet('{d}/grasps/*.parquet')
  join read_parquet('{d}/scenes.parquet') using (scene_id) group by all""").fetchall()
invalid = sum(n for is_bad, f, n in rows if is_bad and f == 'invalid-input')
others = sum(n for is_bad, f, n in rows if not is_bad)
assert invalid == 12 and others == 12, rows
assert not any(f == 'invalid-input' for is_bad, f, n in rows if not is_bad), rows
print('ok')
"#,
        &[&out, Path::new(&bad)],
    );
    assert_eq!(check, "ok");
}

/// The scale-rule baselines end to end: rules fitted from a run's validated grasps
/// (`hugs prior fit`), then a Heur-Single run spends each scene's whole budget on its bin's most
/// frequent mode, as `hugs prior sample` says.
#[test]
fn heur_single_from_fitted_rules_spends_each_scene_on_its_bins_mode() {
    let dir = tempfile::tempdir().expect("tempdir");
    let first = reference_run();
    let rules = dir.path().join("rules.json");
    let fit = Command::new(bin("hugs"))
        .args(["prior", "fit", "--data"])
        .arg(format!("run:{}", first.display()))
        .arg("--out")
        .arg(&rules)
        .output()
        .expect("hugs prior fit runs");
    assert!(fit.status.success(), "{}", stderr(&fit));
    let out = dir.path().join("single");
    let o = Command::new(bin("hugs"))
        .args(RUN_ARGS)
        .args(["--prior", "heur-single", "--prior-rules"])
        .arg(&rules)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("hugs run ends");
    assert!(o.status.success(), "{}", stderr(&o));
    // What `hugs prior sample` says for each scene is what the run did.
    let scenes = python_check(
        r#"
import sys, duckdb
print("\n".join(r[0] for r in duckdb.sql(f"select distinct scene_id from read_parquet('{sys.argv[1]}/grasps/*.parquet') order by 1").fetchall()))
"#,
        &[&out],
    );
    let mut expected = BTreeMap::new();
    for scene in scenes.lines() {
        let s = Command::new(bin("hugs"))
            .args(["prior", "sample", "--prior", "heur-single", "--budget", "4", "--json", "--rules"])
            .arg(&rules)
            .arg("--scenes")
            .arg(out.join("scenes.parquet"))
            .args(["--scene", scene])
            .output()
            .expect("hugs prior sample runs");
        assert!(s.status.success(), "{}", stderr(&s));
        let v: serde_json::Value = serde_json::from_slice(&s.stdout).expect("json");
        let budget = v["budget"].as_object().expect("budget");
        let (mode, n) = budget.iter().find(|(_, n)| n.as_u64() > Some(0)).expect("one mode");
        assert_eq!(n.as_u64(), Some(4), "{v}");
        expected.insert(scene.to_string(), mode.clone());
    }
    let got = python_check(
        r#"
import sys, duckdb
for s, m, n in duckdb.sql(f"select scene_id, mode, count(*) from read_parquet('{sys.argv[1]}/grasps/*.parquet') group by all order by 1").fetchall():
    print(s, m, n)
"#,
        &[&out],
    );
    let got: Vec<(String, String, u64)> = got
        .lines()
        .map(|l| {
            let v: Vec<&str> = l.split_whitespace().collect();
            (v[0].to_string(), v[1].to_string(), v[2].parse().expect("count"))
        })
        .collect();
    assert_eq!(got.len(), expected.len(), "one mode per scene: {got:?}");
    for (scene, mode, n) in got {
        assert_eq!((mode.as_str(), n), (expected[&scene].as_str(), 4), "{scene}");
    }
}

#[test]
fn a_prior_trained_on_a_run_plans_the_next_run_deterministically() {
    let dir = tempfile::tempdir().expect("tempdir");
    let first = reference_run();
    let prior = dir.path().join("prior");
    let train = Command::new(bin("hugs"))
        .args(["prior", "train", "--data"])
        .arg(format!("run:{}", first.display()))
        .args(["--mode-iterations", "10", "--pose-iterations", "20", "--batch", "16", "--out"])
        .arg(&prior)
        .output()
        .expect("hugs prior train runs");
    assert!(train.status.success(), "{}", stderr(&train));
    assert!(prior.join("prior.safetensors").exists() && prior.join("loss.csv").exists());
    // The learned prior needs its model, and only it takes one.
    let o = Command::new(bin("hugs"))
        .args(RUN_ARGS)
        .args(["--prior", "hugs", "--out"])
        .arg(dir.path().join("no-model"))
        .output()
        .expect("hugs run ends");
    assert!(!o.status.success() && stderr(&o).contains("--prior-model"), "{}", stderr(&o));
    let guided = |name: &str| {
        let out = dir.path().join(name);
        let o = Command::new(bin("hugs"))
            .args(RUN_ARGS)
            .args(["--prior", "hugs", "--prior-model"])
            .arg(&prior)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("hugs run ends");
        assert!(o.status.success(), "{}", stderr(&o));
        out
    };
    let (a, b) = (guided("hugs-a"), guided("hugs-b"));
    // The prior travelled with the run; both runs planned the same attempts and made the same
    // grasps from them.
    assert!(a.join("prior/prior.safetensors").exists());
    assert_same_dataset(&a, &b);
    // Each scene's attempts per mode are what `hugs prior sample` plans for it.
    let got = python_check(
        r#"
import sys, duckdb
for s, m, n, p in duckdb.sql(f"select scene_id, mode, count(*), min(prior_method) from read_parquet('{sys.argv[1]}/grasps/*.parquet') group by all order by 1, 2").fetchall():
    print(s, m, n, p)
"#,
        &[&a],
    );
    let mut planned: BTreeMap<String, BTreeMap<String, u64>> = BTreeMap::new();
    for l in got.lines() {
        let v: Vec<&str> = l.split_whitespace().collect();
        assert_eq!(v[3], "hugs", "{l}");
        planned.entry(v[0].to_string()).or_default().insert(v[1].to_string(), v[2].parse().expect("count"));
    }
    assert_eq!(planned.len(), 6, "{got}");
    for (scene, modes) in &planned {
        let s = Command::new(bin("hugs"))
            .args(["prior", "sample", "--prior"])
            .arg(&prior)
            .args(["--budget", "4", "--json", "--scenes"])
            .arg(a.join("scenes.parquet"))
            .args(["--scene", scene])
            .output()
            .expect("hugs prior sample runs");
        assert!(s.status.success(), "{}", stderr(&s));
        let v: serde_json::Value = serde_json::from_slice(&s.stdout).expect("json");
        let want: BTreeMap<String, u64> = v["budget"]
            .as_object()
            .expect("budget")
            .iter()
            .filter_map(|(m, n)| n.as_u64().filter(|n| *n > 0).map(|n| (m.clone(), n)))
            .collect();
        assert_eq!(&want, modes, "{scene}: {v}");
        assert_eq!(v["attempts"].as_array().map(Vec::len), Some(4), "{v}");
    }
}

/// A poison job for real: the optimizer stage aborts (SIGABRT, through the worker's
/// `HUGS_FAILPOINT_ABORT_SCENE` failpoint) on every attempt of one scene. The worker holding it
/// restarts the stage, runs the job alone, and after three crashes with nothing else in the
/// stages gives it back (a charged release); with `--max-leases 1` the coordinator gives it up,
/// and the run finishes with the other five jobs (none of them charged for sharing the worker
/// with it) and names it. A rerun without the failpoint and with a higher limit offers the job
/// again and ends in the dataset of an uninterrupted run.
#[test]
fn a_job_that_crashes_its_stage_every_time_is_given_up_and_a_rerun_finishes_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let baseline = reference_run();
    let poison = python_check(
        r#"
import sys, pyarrow.parquet as pq
print(sorted(pq.read_table(sys.argv[1] + '/grasps').column('scene_id').unique().to_pylist())[2])
"#,
        &[baseline],
    );
    let out = dir.path().join("run");
    let o = Command::new(bin("hugs"))
        .args(RUN_ARGS)
        .args(["--max-leases", "1", "--out"])
        .arg(&out)
        .env("HUGS_FAILPOINT_ABORT_SCENE", &poison)
        .output()
        .expect("hugs run ends");
    let log = stderr(&o);
    assert!(o.status.success(), "hugs run failed:\n{log}");
    assert!(log.contains("aborting"), "the failpoint fired:\n{log}");
    assert!(log.contains("1 job(s) given up after 1 leases"), "the run names the given-up job:\n{log}");
    let check = python_check(
        r#"
import sys, duckdb
d, poison = sys.argv[1], sys.argv[2]
rows, scenes, bad = duckdb.sql(f"""select count(*), count(distinct scene_id), count(*) filter (where scene_id = '{poison}')
  from read_parquet('{d}/grasps/*.parquet')""").fetchall()[0]
assert (rows, scenes, bad) == (20, 5, 0), (rows, scenes, bad)
stats = duckdb.sql(f"select sum(attempts) from read_parquet('{d}/stats/summary.parquet')").fetchall()[0][0]
assert stats == 20, stats
import sqlite3
print(sqlite3.connect(d + '/ledger.sqlite').execute("select state, leases from jobs where state <> 'committed'").fetchall())
"#,
        &[&out, Path::new(&poison)],
    );
    assert_eq!(check, "[('pending', 1)]", "the job is left pending with its one lease");
    assert_eq!(shards(&out).len(), 5);
    // The same limit: still given up, nothing to run. A higher limit and no failpoint: the job
    // runs, and the dataset is the uninterrupted one.
    let rerun = |max_leases: &str| {
        let o = Command::new(bin("hugs"))
            .args(RUN_ARGS)
            .args(["--max-leases", max_leases, "--out"])
            .arg(&out)
            .output()
            .expect("hugs run ends");
        assert!(o.status.success(), "{}", stderr(&o));
        o
    };
    assert!(stderr(&rerun("1")).contains("given up"));
    assert_eq!(shards(&out).len(), 5);
    rerun("2");
    assert_eq!(shards(&out).len(), 6);
    assert_same_dataset(baseline, &out);
}
