//! The coordinator as a real process serving real Zenoh sessions on loopback: claims in order,
//! commits checked against the shard on disk and recorded before the reply, garbage and other
//! versions refused while it keeps serving, a vanished worker's job requeued, and a SIGKILLed
//! coordinator resumed from its ledger (a changed shard is redone).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use hugs_control::{ControlClient, zenoh_config};
use hugs_dataset::{GraspFileMeta, RunDir, sha256_file, write_grasps};
use hugs_e2e::bin;
use hugs_schemas::{
    ClaimReply, CommitReply, CommitRequest, ContactMode, GraspRow, HandPose, HeartbeatReply, Job, LeaseId,
    PriorMethod, ReleaseReply, ReleaseRequest,
};
use zenoh::Wait;

/// The coordinator process; killed by PID when dropped.
struct Coordinator(Child);

impl Drop for Coordinator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

fn start(scenes: &Path, run: &Path, endpoint: &str) -> Coordinator {
    start_with_lease(scenes, run, endpoint, 600)
}

fn start_with_lease(scenes: &Path, run: &Path, endpoint: &str, lease_s: u64) -> Coordinator {
    let child = Command::new(bin("hugs"))
        .args(["coordinator", "--scenes"])
        .arg(scenes)
        .arg("--out")
        .arg(run)
        .args(["--listen", endpoint, "--run-id", "e2e", "--job-size", "3", "--max-scenes", "9"])
        .args(["--modes", "single-three", "--budget", "2", "--lease-s", &lease_s.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("coordinator starts");
    Coordinator(child)
}

fn client(endpoint: &str) -> ControlClient {
    let session =
        zenoh::open(zenoh_config(&[], &[endpoint.to_string()]).expect("config")).wait().expect("session");
    let c = ControlClient::new(session, "e2e", Duration::from_secs(2));
    let t0 = Instant::now();
    while c.status().is_err() {
        assert!(t0.elapsed() < Duration::from_secs(30), "the coordinator never answered");
        std::thread::sleep(Duration::from_millis(100));
    }
    c
}

fn row(job: &Job, scene: &str, attempt: u32, worker: &str) -> GraspRow {
    let pose = HandPose {
        pregrasp_wrist: [0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0],
        grasp_wrist: [0.0, 0.0, 0.09, 1.0, 0.0, 0.0, 0.0],
        squeeze_wrist: [0.0, 0.0, 0.09, 1.0, 0.0, 0.0, 0.0],
        pregrasp_qpos: vec![0.0; 24],
        grasp_qpos: vec![0.1; 24],
        squeeze_qpos: vec![0.2; 24],
    };
    GraspRow {
        right: Some(pose),
        ..GraspRow::new(
            &job.run_id,
            &job.job_id,
            worker,
            scene,
            attempt,
            1,
            "shadow",
            ContactMode::SingleThree,
            PriorMethod::HeurFix,
        )
    }
}

/// Writes the job's shard (one row per budgeted attempt) where worker `w1` stages it under
/// `lease_id` and returns its commit.
fn shard(run: &Path, job: &Job, lease_id: LeaseId) -> CommitRequest {
    shard_by(run, job, lease_id, "w1")
}

/// As [`shard`], by `worker`.
fn shard_by(run: &Path, job: &Job, lease_id: LeaseId, worker: &str) -> CommitRequest {
    shard_made(run, job, lease_id, worker, &|_| {}, None)
}

/// As [`shard_by`], each row changed by `edit`, and with `sink_cpu_s` in the footer as a worker's
/// sink writes it.
fn shard_made(
    run: &Path,
    job: &Job,
    lease_id: LeaseId,
    worker: &str,
    edit: &dyn Fn(&mut GraspRow),
    sink_cpu_s: Option<f64>,
) -> CommitRequest {
    let rows: Vec<GraspRow> = job
        .scene_ids
        .iter()
        .flat_map(|s| (0..job.budget_per_scene).map(move |a| (s, a)))
        .map(|(s, a)| {
            let mut r = row(job, s, a, worker);
            edit(&mut r);
            r
        })
        .collect();
    let rel = RunDir::staging_rel(&job.job_id, &lease_id);
    match sink_cpu_s {
        Some(v) => hugs_dataset::write_shard(&run.join(&rel), &rows, &GraspFileMeta::default(), || v),
        None => write_grasps(&run.join(&rel), &rows, &GraspFileMeta::default()),
    }
    .expect("shard written");
    CommitRequest {
        worker_id: worker.into(),
        job_id: job.job_id.clone(),
        lease_id,
        shard_path: rel.clone(),
        shard_sha256: sha256_file(&run.join(&rel)).expect("sha"),
        rows: rows.len() as u64,
    }
}

fn claim(c: &ControlClient, worker: &str) -> (Job, LeaseId) {
    match c.claim(worker).expect("claim") {
        ClaimReply::Job { job, lease_id, .. } => (job, lease_id),
        other => panic!("expected a job, got {other:?}"),
    }
}

fn refused(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes).into_owned();
    assert!(text.contains("\"refused\""), "not refused: {text}");
    text
}

fn catalog(dir: &Path) -> PathBuf {
    let scenes = dir.join("scenes.parquet");
    let out = Command::new(bin("hugs"))
        .args(["scenes", "build", "--objects", "builtin:2", "--out"])
        .arg(&scenes)
        .arg("--objects-dir")
        .arg(dir.join("objects"))
        .output()
        .expect("hugs runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    scenes
}

#[test]
fn a_lease_without_heartbeats_expires_while_others_keep_the_coordinator_busy() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenes = catalog(dir.path());
    let run = dir.path().join("run");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _coordinator = start_with_lease(&scenes, &run, &endpoint, 1);
    let c = client(&endpoint);
    let (stale, _) = claim(&c, "silent");
    // Keep the coordinator busy with status queries while the silent worker's lease runs out.
    let t0 = Instant::now();
    loop {
        let s = c.status().expect("status");
        if s.jobs_leased == 0 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "the lease never expired: {s:?}");
    }
    assert!(t0.elapsed() >= Duration::from_millis(900), "expired before its deadline");
    let (again, _) = claim(&c, "w1");
    assert_eq!(again.job_id, stale.job_id, "the expired job is handed out again first");
}

#[test]
fn the_coordinator_serves_checks_commits_refuses_garbage_and_resumes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenes = catalog(dir.path());
    let run: PathBuf = dir.path().join("run");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let coordinator = start(&scenes, &run, &endpoint);
    let c = client(&endpoint);
    let s = c.status().expect("status");
    assert_eq!((s.jobs_total, s.jobs_pending), (3, 3));

    // Jobs in order; heartbeats hold the lease; a checked commit is recorded, twice is fine.
    let (j0, l0) = claim(&c, "w1");
    assert_eq!(j0.job_id, "job-000000");
    assert_eq!(j0.scene_ids.len(), 3);
    assert!(matches!(c.heartbeat("w1", l0).expect("heartbeat"), HeartbeatReply::Held { .. }));
    let commit = shard(&run, &j0, l0);
    assert_eq!(c.commit(commit.clone()).expect("commit"), CommitReply::Committed);
    // The coordinator put the staged shard in place.
    let placed = sha256_file(&run.join(RunDir::shard_rel(&j0.job_id))).expect("the shard is in place");
    assert_eq!(placed, commit.shard_sha256);
    assert_eq!(c.commit(commit.clone()).expect("again"), CommitReply::Committed);
    assert_eq!(c.heartbeat("w1", l0).expect("heartbeat"), HeartbeatReply::Lost);
    // A committed job cannot be released.
    let release = |job: &str, lease_id: LeaseId| ReleaseRequest {
        worker_id: "w1".into(),
        job_id: job.into(),
        lease_id,
        charged: false,
        reason: "test".into(),
    };
    assert_eq!(c.release(release(&j0.job_id, l0)).expect("release"), ReleaseReply::NotHeld);

    // A released lease puts its job back at once: the next claim gets it again.
    let (j1, l1) = claim(&c, "w1");
    assert_eq!(c.release(release(&j1.job_id, l1)).expect("release"), ReleaseReply::Released);
    assert_eq!(c.heartbeat("w1", l1).expect("heartbeat"), HeartbeatReply::Lost);
    // Bad commits: path traversal, wrong sha256, wrong row count, a shard of another job.
    let (j1, l1) = claim(&c, "w1");
    assert_eq!(j1.job_id, "job-000001");
    let good = shard(&run, &j1, l1);
    for (what, bad, needle) in [
        ("traversal", CommitRequest { shard_path: "../../etc/passwd".into(), ..good.clone() }, ".."),
        ("sha", CommitRequest { shard_sha256: "00".into(), ..good.clone() }, "sha256"),
        ("rows", CommitRequest { rows: good.rows + 1, ..good.clone() }, "rows"),
        (
            "other job",
            CommitRequest {
                shard_path: commit.shard_path.clone(),
                shard_sha256: commit.shard_sha256.clone(),
                rows: commit.rows,
                ..good.clone()
            },
            "job",
        ),
    ] {
        match c.commit(bad).expect("reply") {
            CommitReply::Refused { reason } => assert!(reason.contains(needle), "{what}: {reason}"),
            CommitReply::Committed => panic!("{what}: a bad commit was recorded"),
        }
    }
    // What the stages cost is the worker's word, but only as a plausible number of CPU seconds:
    // a row's NaN or negative seconds, or a sink's, would corrupt the run's statistics.
    let nan: &dyn Fn(&mut GraspRow) = &|r| r.optimize_cpu_s = f64::NAN;
    let negative: &dyn Fn(&mut GraspRow) = &|r| r.filter_cpu_s = -1.0;
    let keep: &dyn Fn(&mut GraspRow) = &|_| {};
    for (what, edit, sink, needle) in [
        ("NaN optimizer seconds", nan, Some(0.1), "optimize_cpu_s = NaN"),
        ("negative lift-test seconds", negative, Some(0.1), "filter_cpu_s = -1"),
        ("negative sink seconds", keep, Some(-5.0), "hugs.sink_cpu_s"),
        ("infinite sink seconds", keep, Some(f64::INFINITY), "hugs.sink_cpu_s"),
    ] {
        let bad = shard_made(&run, &j1, l1, "w1", edit, sink);
        match c.commit(bad).expect("reply") {
            CommitReply::Refused { reason } => {
                assert!(reason.contains(needle) && reason.contains("CPU seconds"), "{what}: {reason}")
            }
            CommitReply::Committed => panic!("{what}: a shard with implausible CPU seconds was recorded"),
        }
    }
    // Garbage and another version on every key: refused, and the coordinator keeps serving.
    for kind in ["claim", "commit", "heartbeat", "release"] {
        refused(&c.raw(kind, b"\xff\xfe not json".to_vec()).expect("reply"));
        let nonsense =
            format!(r#"{{"schema_version":{},"body":{{"nonsense":true}}}}"#, hugs_schemas::SCHEMA_VERSION);
        refused(&c.raw(kind, nonsense.into_bytes()).expect("reply"));
        let text = refused(&c.raw(kind, br#"{"schema_version":99,"body":{}}"#.to_vec()).expect("reply"));
        assert!(
            text.contains("v99") && text.contains(&format!("v{}", hugs_schemas::SCHEMA_VERSION)),
            "{text}"
        );
    }
    assert_eq!(c.status().expect("status").jobs_committed, 1);

    // A worker whose session (and liveliness token) goes away gets its job taken back.
    {
        let w2 = client(&endpoint);
        let _token = w2.session().liveliness().declare_token("hugs/e2e/workers/w2").wait().expect("token");
        let (j2, _) = claim(&w2, "w2");
        assert_eq!(j2.job_id, "job-000002");
        w2.session().close().wait().expect("close");
    }
    let t0 = Instant::now();
    loop {
        let s = c.status().expect("status");
        if s.jobs_leased == 1 {
            break; // only w1's job-000001 is still leased
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "w2's lease was never released: {s:?}");
        std::thread::sleep(Duration::from_millis(100));
    }

    // SIGKILL the coordinator; the rerun resumes: job-000000 stays committed, leases come back.
    drop(coordinator);
    // Meanwhile job-000000's shard is damaged: the resumed coordinator must redo that job.
    let damaged = run.join(RunDir::shard_rel(&commit.job_id));
    let bytes = std::fs::read(&damaged).expect("read");
    std::fs::write(&damaged, &bytes[..bytes.len() / 2]).expect("truncate");
    let _coordinator = start(&scenes, &run, &endpoint);
    let c = client(&endpoint);
    // A worker's token: the coordinator, once the run is finished, waits for it to leave.
    let _token = c.session().liveliness().declare_token("hugs/e2e/workers/w1").wait().expect("token");
    let s = c.status().expect("status");
    assert_eq!((s.jobs_committed, s.jobs_leased, s.jobs_pending), (0, 0, 3), "{s:?}");
    // Finish the run.
    for expected in ["job-000000", "job-000001", "job-000002"] {
        let (job, lease) = claim(&c, "w1");
        assert_eq!(job.job_id, expected);
        // `./` is no climb out of the run directory.
        let commit = shard(&run, &job, lease);
        let commit = CommitRequest { shard_path: format!("./{}", commit.shard_path), ..commit };
        assert_eq!(c.commit(commit).expect("commit"), CommitReply::Committed);
    }
    assert_eq!(c.claim("w1").expect("claim"), ClaimReply::Finished);
    assert_eq!(c.status().expect("status").jobs_committed, 3);
}

#[test]
fn a_late_commit_after_a_lost_lease_never_replaces_the_committed_shard_and_status_shows_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenes = catalog(dir.path());
    let run: PathBuf = dir.path().join("run");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _coordinator = start(&scenes, &run, &endpoint);
    let w1 = client(&endpoint);
    let _t1 = w1.session().liveliness().declare_token("hugs/e2e/workers/w1").wait().expect("token");
    // w2 holds job-000000 and stages its shard; then its link goes (its session closes).
    let (job, l2, late) = {
        let w2 = client(&endpoint);
        let _t2 = w2.session().liveliness().declare_token("hugs/e2e/workers/w2").wait().expect("token");
        let (job, l2) = claim(&w2, "w2");
        let late = shard_by(&run, &job, l2, "w2");
        w2.session().close().wait().expect("close");
        (job, l2, late)
    };
    let t0 = Instant::now();
    while w1.status().expect("status").jobs_leased > 0 {
        assert!(t0.elapsed() < Duration::from_secs(20), "w2's lease was never taken back");
        std::thread::sleep(Duration::from_millis(50));
    }
    // Its link is back: the late commit is refused, nothing is put in place.
    let back = client(&endpoint);
    let refusal = |c: &ControlClient, req: CommitRequest| match c.commit(req).expect("reply") {
        CommitReply::Refused { reason } => reason,
        CommitReply::Committed => panic!("a commit under a lost lease was recorded"),
    };
    let reason = refusal(&back, late.clone());
    assert!(reason.contains("not leased to worker `w2`"), "{reason}");
    let placed = run.join(RunDir::shard_rel(&job.job_id));
    assert!(!placed.exists(), "a refused commit's shard was put in place");
    // w1 takes the job and commits it; w2's late commit again, and the shard stays w1's.
    let (again, l1) = claim(&w1, "w1");
    assert_eq!(again.job_id, job.job_id);
    let good = shard(&run, &again, l1);
    assert_eq!(w1.commit(good.clone()).expect("commit"), CommitReply::Committed);
    let reason = refusal(&back, late.clone());
    assert!(reason.contains("already committed") || reason.contains("not leased"), "{reason}");
    assert_eq!(sha256_file(&placed).expect("in place"), good.shard_sha256);
    assert_ne!(late.shard_sha256, good.shard_sha256, "the two workers' shards differ (worker_id)");
    assert_ne!(l2, l1, "a new lease for the new holder");
    // The status tells the workers apart and knows the run's size and rate.
    let st = w1.status().expect("status");
    assert_eq!((st.jobs_committed, st.jobs_total, st.attempts_budgeted), (1, 3, 18), "{st:?}");
    let seen =
        |id: &str| st.workers.iter().find(|w| w.worker_id == id).unwrap_or_else(|| panic!("{id}: {st:?}"));
    assert!(seen("w1").alive && seen("w1").last_seen_unix_ms > 0, "{st:?}");
    assert!(!seen("w2").alive && seen("w2").jobs_held == 0, "{st:?}");
    assert!(st.eta_s().is_some() || st.rate_window_s < 1.0, "{st:?}");
    // `hugs status` says the same, as text and as JSON.
    let status = |extra: &[&str]| {
        let out = Command::new(bin("hugs"))
            .args(["status", "--connect", &endpoint, "--run-id", "e2e"])
            .args(extra)
            .output()
            .expect("hugs status runs");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let text = status(&[]);
    assert!(text.contains("3 total: 1 committed"), "{text}");
    assert!(text.lines().any(|l| l.contains("w1") && l.contains("alive")), "{text}");
    assert!(text.lines().any(|l| l.contains("w2") && l.contains("gone")), "{text}");
    let json: hugs_schemas::StatusReply = serde_json::from_str(status(&["--json"]).trim()).expect("json");
    assert_eq!(json.jobs_committed, 1);
    // A run id nobody serves: a clear error, not a hang.
    let out = Command::new(bin("hugs"))
        .args(["status", "--connect", &endpoint, "--run-id", "nobody", "--timeout-s", "2"])
        .output()
        .expect("hugs status runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no status from the coordinator of run nobody"));
}
