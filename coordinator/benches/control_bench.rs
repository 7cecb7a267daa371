//! Control-plane throughput: a real coordinator (Zenoh peer on loopback, SQLite ledger with
//! `synchronous = FULL`, every commit's shard checked: path, sha256, Parquet, rows) and several
//! client sessions that claim a job and commit its (pre-written) shard as fast as they can.
//!
//! `cargo bench -p hugs-coordinator --bench control_bench [-- quick]`. Target (issue 6): ≥ 2,000
//! claim-and-commit cycles/s on loopback with several concurrent clients.

use std::time::{Duration, Instant};

use hugs_control::{ControlClient, zenoh_config};
use hugs_coordinator::control::{Server, ServerConfig};
use hugs_coordinator::ledger::Ledger;
use hugs_dataset::{GraspFileMeta, sha256_file, write_grasps};
use hugs_schemas::{
    ClaimReply, CommitReply, CommitRequest, ContactMode, GraspRow, HandPose, Job, PriorMethod,
};
use zenoh::Wait;

fn row(job: &str) -> GraspRow {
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
            "bench",
            job,
            "w",
            "s",
            0,
            0,
            "shadow",
            ContactMode::SingleThree,
            PriorMethod::HeurFix,
        )
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    let n_jobs = if quick { 400 } else { 2000 };
    let dir = tempfile::tempdir().expect("tempdir");
    let run = dir.path().to_path_buf();
    let jobs: Vec<Job> = (0..n_jobs)
        .map(|i| Job {
            run_id: "bench".into(),
            job_id: format!("job-{i:06}"),
            scene_ids: vec![format!("s{i}")],
            hand: "shadow".into(),
            modes: vec![ContactMode::SingleThree],
            budget_per_scene: 1,
            run_seed: 0,
        })
        .collect();
    let mut commits = std::collections::HashMap::new();
    for j in &jobs {
        let rel = format!("grasps/part-{}.parquet", j.job_id);
        write_grasps(&run.join(&rel), &[row(&j.job_id)], &GraspFileMeta::default()).expect("shard");
        let sha = sha256_file(&run.join(&rel)).expect("sha");
        commits.insert(j.job_id.clone(), (rel, sha));
    }
    // The commit check alone (sha256 + Parquet read of the shard), one thread.
    let t = Instant::now();
    let sample = jobs.len().min(200);
    for j in &jobs[..sample] {
        let (rel, sha) = &commits[&j.job_id];
        let req = CommitRequest {
            worker_id: "w".into(),
            job_id: j.job_id.clone(),
            lease_id: 0,
            shard_path: rel.clone(),
            shard_sha256: sha.clone(),
            rows: 1,
            stats: Vec::new(),
        };
        hugs_coordinator::control::check_shard(&run, &req).expect("valid shard");
    }
    let check_ms = 1e3 * t.elapsed().as_secs_f64() / sample as f64;
    let (ledger, _) = Ledger::open(&run.join("ledger.sqlite"), "bench", "h", &jobs).expect("ledger");
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let server_session = zenoh::open(zenoh_config(std::slice::from_ref(&endpoint), &[]).expect("config"))
        .wait()
        .expect("session");
    let server = Server::start(
        &server_session,
        ledger,
        ServerConfig {
            run_id: "bench".into(),
            out_dir: run.clone(),
            lease_ms: 60_000,
            info: hugs_schemas::RunInfo {
                run_id: "bench".into(),
                out_dir: run.display().to_string(),
                catalog: String::new(),
                hand: "shadow".into(),
                modes: vec![hugs_schemas::ContactMode::SingleTwo],
                budget_per_scene: 1,
                run_seed: 0,
                prior: hugs_schemas::PriorMethod::HeurMulti,
                prior_rules: None,
                prior_threshold: 0.1,
                optim_config: None,
                sim_config: None,
                prior_model: None,
                prior_model_sha256: None,
            },
        },
    )
    .expect("server");
    // Client sessions: `cargo bench -p hugs-coordinator --bench control_bench -- 8` for 8.
    let clients: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(4);
    let commits = std::sync::Arc::new(commits);
    let sessions: Vec<ControlClient> = (0..clients)
        .map(|_| {
            let s = zenoh::open(zenoh_config(&[], std::slice::from_ref(&endpoint)).expect("config"))
                .wait()
                .expect("session");
            let c = ControlClient::new(s, "bench", Duration::from_secs(5));
            while c.status().is_err() {
                std::thread::sleep(Duration::from_millis(50));
            }
            c
        })
        .collect();
    let t0 = Instant::now();
    let done: usize = std::thread::scope(|scope| {
        let handles: Vec<_> = sessions
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let commits = commits.clone();
                scope.spawn(move || {
                    let worker = format!("w{k}");
                    let mut n = 0;
                    loop {
                        match c.claim(&worker).expect("claim") {
                            ClaimReply::Job { job, lease_id, .. } => {
                                let (rel, sha) = &commits[&job.job_id];
                                let reply = c
                                    .commit(CommitRequest {
                                        worker_id: worker.clone(),
                                        job_id: job.job_id.clone(),
                                        lease_id,
                                        shard_path: rel.clone(),
                                        shard_sha256: sha.clone(),
                                        rows: 1,
                                        stats: Vec::new(),
                                    })
                                    .expect("commit");
                                assert_eq!(reply, CommitReply::Committed);
                                n += 1;
                            }
                            ClaimReply::Finished => return n,
                            // The last jobs are leased by other clients until they commit.
                            ClaimReply::NoneYet => std::thread::sleep(Duration::from_millis(1)),
                            other => panic!("{other:?}"),
                        }
                    }
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("client")).sum()
    });
    let secs = t0.elapsed().as_secs_f64();
    assert_eq!(done, n_jobs);
    println!(
        "{done} claim + commit cycles by {clients} client sessions in {secs:.2} s: {:.0} cycles/s ({:.2} ms per cycle); the shard check alone takes {check_ms:.2} ms per commit on one thread",
        done as f64 / secs,
        1e3 * secs / done as f64
    );
    server.stop().expect("server");
}
