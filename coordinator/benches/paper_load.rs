//! The control plane at the paper's size: `hugs coordinator` (the release binary, its own
//! process) serving a 157K-scene catalog cut into 19,625 jobs of 8 scenes × 40 attempts, a real
//! SQLite ledger on disk, and 64 simulated workers — each its own Zenoh session on loopback — that
//! claim a job, write its shard (8 × 40 = 320 rows, where the lease stages it) and commit it, until
//! the run is finished. Every commit is checked by the coordinator as in a real run (sha256, every
//! row against the job, statistics recomputed) and its shard put in place.
//!
//! Reports claim-and-commit cycles per second, p50/p99 claim latency, the coordinator's CPU time
//! per cycle and peak memory (VmHWM), and the time from the last commit to the finished statistics
//! (`stats/summary.parquet` written, the coordinator exited).
//!
//! `cargo build --release --bins && cargo bench --workspace --bench paper_load [-- JOBS [WORKERS]]`
//! (default 19,625 jobs, 64 workers; e.g. `-- 2000 16` for a quick look).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hugs_control::{ControlClient, zenoh_config};
use hugs_dataset::{GraspFileMeta, RunDir, sha256_file, write_grasps};
use hugs_scene::{CatalogOptions, ObjectSource};
use hugs_schemas::{ClaimReply, CommitReply, CommitRequest, GraspRow, HandPose, Job, PriorMethod};
use zenoh::Wait;

const SCENES_PER_JOB: usize = 8;
const BUDGET: u32 = 40;

fn proc_field(pid: u32, key: &str) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find(|l| l.starts_with(key))?.split_whitespace().nth(1)?.parse().ok()
}

/// User + system CPU seconds of a process.
fn cpu_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the command: state is field 3, utime 14 and stime 15 (1-based over the whole line).
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 / 100.0)
}

fn pose() -> HandPose {
    HandPose {
        pregrasp_wrist: [0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0],
        grasp_wrist: [0.0, 0.0, 0.09, 1.0, 0.0, 0.0, 0.0],
        squeeze_wrist: [0.0, 0.0, 0.09, 1.0, 0.0, 0.0, 0.0],
        pregrasp_qpos: vec![0.0; 24],
        grasp_qpos: vec![0.1; 24],
        squeeze_qpos: vec![0.2; 24],
    }
}

/// Writes the job's 320 rows where `lease` stages them and returns the commit (what a worker's
/// sink and supervisor do).
fn stage(run: &Path, worker: &str, job: &Job, lease: hugs_schemas::LeaseId) -> anyhow::Result<CommitRequest> {
    let mode = job.modes[0];
    let rows: Vec<GraspRow> = job
        .scene_ids
        .iter()
        .flat_map(|s| (0..job.budget_per_scene).map(move |a| (s, a)))
        .map(|(s, a)| GraspRow {
            right: Some(pose()),
            ..GraspRow::new(&job.run_id, &job.job_id, worker, s, a, 1, "shadow", mode, PriorMethod::HeurMulti)
        })
        .collect();
    let rel = RunDir::staging_rel(&job.job_id, &lease);
    let path = run.join(&rel);
    write_grasps(&path, &rows, &GraspFileMeta::default())?;
    Ok(CommitRequest {
        worker_id: worker.into(),
        job_id: job.job_id.clone(),
        lease_id: lease,
        shard_path: rel,
        shard_sha256: sha256_file(&path)?,
        rows: rows.len() as u64,
    })
}

#[derive(Default)]
struct Tally {
    claim_ms: Vec<f64>,
    cycles: u64,
    refused: u64,
    last_commit: Option<Instant>,
}

fn main() -> anyhow::Result<()> {
    if std::env::args().any(|a| a == "--test" || a == "--list") {
        return Ok(());
    }
    let nums: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let jobs = nums.first().copied().unwrap_or(19_625);
    let workers = nums.get(1).copied().unwrap_or(64);
    let scenes_n = jobs * SCENES_PER_JOB;
    let exe = std::env::current_exe()?;
    let hugs: PathBuf = exe.parent().and_then(|d| d.parent()).map(|d| d.join("hugs")).expect("target dir");
    anyhow::ensure!(hugs.is_file(), "{} missing: cargo build --release --bins", hugs.display());
    let dir = tempfile::tempdir()?;
    let built = hugs_scene::build_catalog(
        &"builtin".parse::<ObjectSource>().map_err(anyhow::Error::msg)?,
        &CatalogOptions::new(dir.path().join("objects")),
    )?;
    let base = built.scenes;
    let scenes: Vec<_> = (0..scenes_n)
        .map(|i| {
            let mut s = base[i % base.len()].clone();
            s.scene_id = format!("{}-r{}", s.scene_id, i / base.len());
            s
        })
        .collect();
    let catalog = dir.path().join("scenes.parquet");
    hugs_dataset::write_catalog(&scenes, &catalog)?;
    let run = dir.path().join("run");
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let t0 = Instant::now();
    let mut child = Command::new(&hugs)
        .arg("coordinator")
        .arg("--scenes")
        .arg(&catalog)
        .arg("--out")
        .arg(&run)
        .args(["--listen", &endpoint, "--job-size", &SCENES_PER_JOB.to_string()])
        .args(["--budget", &BUDGET.to_string(), "--modes", "single-three", "--linger-s", "5"])
        .args(["--progress-s", "0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let pid = child.id();
    let probe = ControlClient::new(
        zenoh::open(zenoh_config(&[], std::slice::from_ref(&endpoint))?)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?,
        "hugs",
        Duration::from_secs(5),
    );
    let status = loop {
        if let Ok(s) = probe.status() {
            break s;
        }
        anyhow::ensure!(t0.elapsed() < Duration::from_secs(600), "the coordinator never answered");
        std::thread::sleep(Duration::from_millis(200));
    };
    let ready_s = t0.elapsed().as_secs_f64();
    anyhow::ensure!(status.jobs_total as usize == jobs, "{} jobs, expected {jobs}", status.jobs_total);
    drop(probe);
    let cpu0 = cpu_s(pid).unwrap_or(0.0);
    let tally = Arc::new(Mutex::new(Tally::default()));
    let start = Instant::now();
    let threads: Vec<_> = (0..workers)
        .map(|k| {
            let (endpoint, run, tally) = (endpoint.clone(), run.clone(), tally.clone());
            std::thread::spawn(move || -> anyhow::Result<()> {
                let worker = format!("sim-{k:02}");
                let session = zenoh::open(zenoh_config(&[], &[endpoint])?)
                    .wait()
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                let client = ControlClient::new(session, "hugs", Duration::from_secs(30));
                let deadline = Instant::now() + Duration::from_secs(3600);
                while Instant::now() < deadline {
                    let t = Instant::now();
                    let reply = match client.claim(&worker) {
                        Ok(r) => r,
                        Err(_) => continue, // the session is still finding the coordinator
                    };
                    let claim_ms = t.elapsed().as_secs_f64() * 1000.0;
                    match reply {
                        ClaimReply::Job { job, lease_id, .. } => {
                            let req = stage(&run, &worker, &job, lease_id)?;
                            let committed = matches!(client.commit(req)?, CommitReply::Committed);
                            let mut t = tally.lock().expect("tally");
                            t.claim_ms.push(claim_ms);
                            if committed {
                                t.cycles += 1;
                                t.last_commit = Some(Instant::now());
                            } else {
                                t.refused += 1;
                            }
                        }
                        ClaimReply::NoneYet => std::thread::sleep(Duration::from_millis(100)),
                        ClaimReply::Finished => return Ok(()),
                        ClaimReply::Refused { reason } => anyhow::bail!("claim refused: {reason}"),
                    }
                }
                anyhow::bail!("{worker}: the run did not finish within an hour")
            })
        })
        .collect();
    let mut hwm = 0;
    let mut cpu1 = cpu0;
    while threads.iter().any(|t| !t.is_finished()) {
        hwm = hwm.max(proc_field(pid, "VmHWM:").unwrap_or(0));
        cpu1 = cpu_s(pid).unwrap_or(cpu1);
        std::thread::sleep(Duration::from_millis(200));
    }
    for t in threads {
        t.join().map_err(|_| anyhow::anyhow!("a worker thread panicked"))??;
    }
    let wall = start.elapsed().as_secs_f64();
    let summary = run.join("stats/summary.parquet");
    let (stats_s, exit_s) = loop {
        hwm = hwm.max(proc_field(pid, "VmHWM:").unwrap_or(0));
        cpu1 = cpu_s(pid).unwrap_or(cpu1);
        if let Some(st) = child.try_wait()? {
            anyhow::ensure!(st.success(), "the coordinator failed: {st}");
            let last = tally.lock().expect("tally").last_commit.expect("commits");
            let written = std::fs::metadata(&summary)?.modified()?;
            let since = std::time::SystemTime::now().duration_since(written).unwrap_or_default();
            break ((last.elapsed().saturating_sub(since)).as_secs_f64(), last.elapsed().as_secs_f64());
        }
        anyhow::ensure!(start.elapsed() < Duration::from_secs(4000), "the coordinator did not exit");
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut t = tally.lock().expect("tally");
    t.claim_ms.sort_by(f64::total_cmp);
    let q = |p: f64| t.claim_ms[((t.claim_ms.len() - 1) as f64 * p).round() as usize];
    println!(
        "paper-scale load: {scenes_n} scenes, {jobs} jobs of {SCENES_PER_JOB} × {BUDGET} attempts, {workers} simulated workers (own Zenoh sessions, loopback TCP), coordinator ready in {ready_s:.1} s"
    );
    println!(
        "  {} cycles in {wall:.1} s = {:.0} claim-and-commit cycles/s ({:.0} attempts/s); {} refused",
        t.cycles,
        t.cycles as f64 / wall,
        t.cycles as f64 * f64::from(BUDGET) * SCENES_PER_JOB as f64 / wall,
        t.refused
    );
    println!("  claim latency p50 {:.1} ms, p99 {:.1} ms", q(0.5), q(0.99));
    println!(
        "  coordinator: {:.2} ms CPU per cycle ({:.0} cycles/s per coordinator core), peak RSS {:.1} MiB",
        1000.0 * (cpu1 - cpu0) / t.cycles.max(1) as f64,
        t.cycles as f64 / (cpu1 - cpu0).max(1e-9),
        hwm as f64 / 1024.0
    );
    println!(
        "  last commit → stats/summary.parquet written {stats_s:.2} s, → coordinator exited {exit_s:.2} s"
    );
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read as _;
        let _ = e.read_to_string(&mut err);
    }
    if t.refused > 0 {
        eprintln!("coordinator said:\n{err}");
    }
    Ok(())
}
