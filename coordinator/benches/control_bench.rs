//! Control-plane throughput: a real coordinator (Zenoh peer on loopback, SQLite ledger with
//! `synchronous = FULL`, every commit's shard checked against its job: path, sha256, every row,
//! the statistics recomputed) and several client sessions that claim a job and commit its
//! (pre-written) shard as fast as they can; once on plain TCP and once as a cluster runs it, with
//! the configuration `hugs secrets init` writes (mutual TLS, access control).
//!
//! `cargo bench -p hugs-coordinator --bench control_bench [-- quick] [-- N clients]`. Target
//! (issues 6 and 23): ≥ 2,000 claim-and-commit cycles/s on loopback with several concurrent
//! clients, with authentication on.

use std::time::{Duration, Instant};

use hugs_control::secrets::{SecretsSpec, init};
use hugs_control::{ControlClient, load_config, zenoh_config};
use hugs_coordinator::control::{Server, ServerConfig, ShardCheck};
use hugs_coordinator::ledger::Ledger;
use hugs_dataset::{GraspFileMeta, RunDir, sha256_file, write_grasps};
use hugs_schemas::{
    ClaimReply, CommitReply, CommitRequest, ContactMode, GraspRow, HandPose, Job, PriorMethod, RunInfo,
};
use zenoh::Wait;

// The allocator of the `hugs` binary, which runs the coordinator (for C libraries too: zstd's
// per-column decompression contexts are allocated and freed on every commit check).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn row(job: &str, scene: &str) -> GraspRow {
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
            scene,
            0,
            0,
            "shadow",
            ContactMode::SingleThree,
            PriorMethod::HeurFix,
        )
    }
}

/// The run: `n` one-scene jobs with one attempt each, their shards written, and the commit of each.
struct Bench {
    dir: tempfile::TempDir,
    jobs: Vec<Job>,
    commits: std::collections::HashMap<String, (String, String)>,
}

fn prepare(n_jobs: usize) -> Bench {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = dir.path().join("run");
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
        let rel = format!("written/part-{}.parquet", j.job_id);
        write_grasps(&run.join(&rel), &[row(&j.job_id, &j.scene_ids[0])], &GraspFileMeta::default())
            .expect("shard");
        let sha = sha256_file(&run.join(&rel)).expect("sha");
        commits.insert(j.job_id.clone(), (rel, sha));
    }
    Bench { dir, jobs, commits }
}

fn check(b: &Bench) -> ShardCheck {
    let scale = b.jobs.iter().map(|j| (j.scene_ids[0].clone(), 0.05)).collect();
    ShardCheck::new(&b.dir.path().join("run"), &b.jobs, scale, hugs_optim::Thresholds::default())
        .expect("run dir")
}

fn info(b: &Bench) -> RunInfo {
    RunInfo {
        run_id: "bench".into(),
        out_dir: b.dir.path().join("run").display().to_string(),
        catalog: String::new(),
        hand: "shadow".into(),
        modes: vec![ContactMode::SingleThree],
        budget_per_scene: 1,
        run_seed: 0,
        prior: PriorMethod::HeurMulti,
        prior_rules: None,
        prior_threshold: 0.1,
        optim_config: None,
        sim_config: None,
        prior_model: None,
        prior_model_sha256: None,
    }
}

/// The commit of `job` under `lease_id`, its shard staged where that lease's holder writes it (a
/// hard link to the shard written once per job: a worker's sink renames its file there).
fn commit_of(b: &Bench, job: &Job, lease_id: hugs_schemas::LeaseId) -> CommitRequest {
    let (rel, sha) = &b.commits[&job.job_id];
    let run = b.dir.path().join("run");
    let staged = RunDir::staging_rel(&job.job_id, &lease_id);
    std::fs::create_dir_all(run.join("staging")).expect("staging/");
    std::fs::hard_link(run.join(rel), run.join(&staged)).expect("staged");
    CommitRequest {
        worker_id: "w".into(),
        job_id: job.job_id.clone(),
        lease_id,
        shard_path: staged,
        shard_sha256: sha.clone(),
        rows: 1,
    }
}

/// Claim-and-commit cycles per second of `clients` sessions against a coordinator with these
/// Zenoh configurations.
fn cycles_per_s(
    b: &Bench,
    server_config: zenoh::Config,
    client_config: &zenoh::Config,
    clients: usize,
) -> f64 {
    let name = format!("ledger-{}.sqlite", hugs_control::now_ms());
    let (ledger, _) = Ledger::open(&b.dir.path().join(name), "bench", "h", &b.jobs).expect("ledger");
    let server_session = zenoh::open(server_config).wait().expect("session");
    let server = Server::start(
        &server_session,
        ledger,
        ServerConfig {
            run_id: "bench".into(),
            check: std::sync::Arc::new(check(b)),
            lease_ms: 60_000,
            info: info(b),
        },
    )
    .expect("server");
    let sessions: Vec<ControlClient> = (0..clients)
        .map(|_| {
            let s = zenoh::open(client_config.clone()).wait().expect("session");
            let c = ControlClient::new(s, "bench", Duration::from_secs(5));
            let t0 = Instant::now();
            while c.status().is_err() {
                assert!(t0.elapsed() < Duration::from_secs(30), "the coordinator never answered");
                std::thread::sleep(Duration::from_millis(50));
            }
            c
        })
        .collect();
    let t0 = Instant::now();
    let done: usize = std::thread::scope(|scope| {
        let handles: Vec<_> = sessions
            .iter()
            .map(|c| {
                scope.spawn(move || {
                    let mut n = 0;
                    loop {
                        match c.claim("w").expect("claim") {
                            ClaimReply::Job { job, lease_id, .. } => {
                                let reply = c.commit(commit_of(b, &job, lease_id)).expect("commit");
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
    assert_eq!(done, b.jobs.len());
    server.stop().expect("server");
    for c in sessions {
        let _ = c.session().close().wait();
    }
    let _ = server_session.close().wait();
    done as f64 / secs
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

fn main() {
    if std::env::args().any(|a| a == "--test" || a == "--list") {
        return;
    }
    let quick = std::env::args().any(|a| a == "quick");
    let n_jobs = if quick { 400 } else { 2000 };
    let b = prepare(n_jobs);
    // The commit check alone (sha256, Parquet read, rows against the job, statistics), one thread.
    let c = check(&b);
    let t = Instant::now();
    let sample = b.jobs.len().min(200);
    for j in &b.jobs[..sample] {
        c.verify(&commit_of(&b, j, hugs_schemas::LeaseId([0; 16]))).expect("valid shard");
    }
    let check_ms = 1e3 * t.elapsed().as_secs_f64() / sample as f64;
    // Client sessions: `cargo bench -p hugs-coordinator --bench control_bench -- 8` for 8.
    let clients: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(4);

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let plain = cycles_per_s(
        &b,
        zenoh_config(std::slice::from_ref(&endpoint), &[]).expect("config"),
        &zenoh_config(&[], std::slice::from_ref(&endpoint)).expect("config"),
        clients,
    );
    let port = free_port();
    let secrets = b.dir.path().join("secrets");
    let spec = SecretsSpec { run_id: "bench".into(), hosts: vec!["127.0.0.1".into()], port };
    let written = init(&secrets, &spec).expect("secrets");
    let listen = [format!("tls/127.0.0.1:{port}")];
    let tls = cycles_per_s(
        &b,
        load_config(Some(&written.coordinator), &listen, &[]).expect("coordinator config"),
        &load_config(Some(&written.worker), &[], &[]).expect("worker config"),
        clients,
    );
    println!(
        "{n_jobs} claim + commit cycles by {clients} client sessions: {plain:.0} cycles/s on plain TCP, {tls:.0} cycles/s with mutual TLS and access control; the commit check alone takes {check_ms:.2} ms per commit on one thread"
    );
}
