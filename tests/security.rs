//! The control plane against hostile peers, as a cluster runs it: `hugs secrets init` credentials,
//! `hugs coordinator --zenoh-config coordinator.json5` on TLS, real Zenoh sessions on loopback.
//!
//! - Without the run's worker certificate (plain TCP, TLS without a client certificate, or the
//!   coordinator's own certificate, which the access-control rules do not let query) no key
//!   answers.
//! - With the worker certificate but as an impostor, every forged request is refused with its
//!   reason and leaves the ledger as it was, row for row; a real worker then finishes the run
//!   with the dataset of an undisturbed run. A bounded fuzz of random and mutated messages (on
//!   plain TCP) does not change the ledger either, and the coordinator keeps serving.
//! - A worker with wrong credentials fails at start-up and says which file is wrong.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hugs_control::{ClientError, ControlClient, load_config, zenoh_config};
use hugs_dataset::{GraspFileMeta, RunDir, sha256_file, write_grasps};
use hugs_e2e::{Proc, bin};
use hugs_schemas::{
    ClaimReply, CommitReply, CommitRequest, ContactMode, Envelope, GraspRow, HeartbeatReply, LeaseId,
    PriorMethod, ReleaseReply, ReleaseRequest,
};
use zenoh::Wait;

const RUN: &str = "sec";

/// Attempts per scene.
const BUDGET: u32 = 4;

/// Settings shared by the coordinator and the undisturbed baseline: 3 scenes, one job each,
/// 4 attempts per scene (one per mode).
const RUN_SETTINGS: &[&str] =
    &["--run-id", RUN, "--max-scenes", "3", "--budget", "4", "--job-size", "1", "--lease-s", "60"];

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

fn hugs(args: &[&str], extra: &[&Path]) -> std::process::Output {
    let out = Command::new(bin("hugs")).args(args).args(extra).output().expect("hugs runs");
    assert!(out.status.success(), "hugs {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    out
}

/// Writes the run's credentials for a coordinator on 127.0.0.1:`port` into `dir`.
fn secrets(dir: &Path, port: u16) {
    hugs(
        &["secrets", "init", "--run-id", RUN, "--host", "127.0.0.1", "--port", &port.to_string(), "--out"],
        &[dir],
    );
}

/// The objects of the run: `hugs run` builds the same catalog from them as `hugs scenes build`.
const OBJECTS: &[&str] = &["--objects", "builtin:2", "--max-poses", "1"];

struct Cluster {
    dir: tempfile::TempDir,
    scenes: PathBuf,
    secrets: PathBuf,
    run: PathBuf,
    port: u16,
    coordinator: Proc,
}

/// A coordinator on TLS with fresh credentials, serving the catalog `scenes` (built here when
/// None).
fn start_cluster(dir: tempfile::TempDir, scenes: Option<PathBuf>) -> Cluster {
    let scenes = scenes.unwrap_or_else(|| {
        let scenes = dir.path().join("scenes.parquet");
        hugs(&[&["scenes", "build"], OBJECTS, &["--out"]].concat(), &[&scenes]);
        scenes
    });
    let port = free_port();
    let secrets_dir = dir.path().join("secrets");
    secrets(&secrets_dir, port);
    let run = dir.path().join("run");
    let config = secrets_dir.join("coordinator.json5");
    let coordinator = coordinator(&scenes, &run, &["--zenoh-config".as_ref(), config.as_os_str()]);
    Cluster { dir, scenes, secrets: secrets_dir, run, port, coordinator }
}

/// `hugs coordinator` of the run's settings on `scenes` into `run`, with `transport` (its Zenoh
/// configuration or endpoint flags).
fn coordinator(scenes: &Path, run: &Path, transport: &[&std::ffi::OsStr]) -> Proc {
    let child = Command::new(bin("hugs"))
        .arg("coordinator")
        .args(transport)
        .arg("--scenes")
        .arg(scenes)
        .arg("--out")
        .arg(run)
        .args(RUN_SETTINGS)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("coordinator starts");
    Proc(Some(child))
}

/// `client`, once the coordinator answers it.
fn answered(client: ControlClient) -> ControlClient {
    let t0 = Instant::now();
    while client.status().is_err() {
        assert!(t0.elapsed() < Duration::from_secs(60), "the coordinator never answered");
        std::thread::sleep(Duration::from_millis(100));
    }
    client
}

fn session(config: zenoh::Config) -> ControlClient {
    let s = zenoh::open(config).wait().expect("session");
    ControlClient::new(s, RUN, Duration::from_secs(3))
}

/// A client with the run's worker certificate, once the coordinator answers.
fn worker_client(c: &Cluster) -> ControlClient {
    answered(session(load_config(Some(&c.secrets.join("worker.json5")), &[], &[]).expect("config")))
}

/// The ledger, row for row: every job's every column and the run's metadata.
fn ledger_dump(run: &Path) -> String {
    let path = run.join("ledger.sqlite");
    let out = Command::new(hugs_e2e::python())
        .arg("-c")
        .arg(
            "import sqlite3, sys\n\
             c = sqlite3.connect('file:' + sys.argv[1] + '?mode=ro', uri=True)\n\
             for t in ('meta', 'jobs'):\n\
             \x20   for r in c.execute('SELECT * FROM ' + t + ' ORDER BY 1'): print(t, r)\n",
        )
        .arg(&path)
        .output()
        .expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Writes a forged shard for job `job_id` of scene `scene` (`copies` rows per budgeted attempt,
/// made by `worker` in run `run_id`) where the holder of `lease_id` stages it, and returns a
/// commit of it.
fn forged(
    run: &Path,
    job_id: &str,
    scene: &str,
    worker: &str,
    run_id: &str,
    copies: u32,
    lease_id: LeaseId,
) -> CommitRequest {
    let rows: Vec<GraspRow> = (0..BUDGET * copies)
        .map(|a| {
            GraspRow::new(
                run_id,
                job_id,
                worker,
                scene,
                a % BUDGET,
                1,
                "shadow",
                ContactMode::SingleThree,
                PriorMethod::HeurFix,
            )
        })
        .collect();
    let rel = RunDir::staging_rel(job_id, &lease_id);
    let _ = std::fs::remove_file(run.join(&rel));
    write_grasps(&run.join(&rel), &rows, &GraspFileMeta::default()).expect("shard written");
    CommitRequest {
        worker_id: worker.into(),
        job_id: job_id.into(),
        lease_id,
        shard_path: rel.clone(),
        shard_sha256: sha256_file(&run.join(&rel)).expect("sha"),
        rows: rows.len() as u64,
    }
}

fn refused_commit(c: &ControlClient, req: CommitRequest) -> String {
    match c.commit(req).expect("a reply") {
        CommitReply::Refused { reason } => reason,
        CommitReply::Committed => panic!("a forged commit was recorded"),
    }
}

#[test]
fn no_key_answers_a_peer_without_the_worker_certificate() {
    let c = start_cluster(tempfile::tempdir().expect("tempdir"), None);
    // The coordinator is up and answers a worker.
    let _worker = worker_client(&c);
    let endpoint = format!("tls/127.0.0.1:{}", c.port);
    let plain = session(zenoh_config(&[], &[format!("tcp/127.0.0.1:{}", c.port)]).expect("config"));
    let mut no_cert = load_config(Some(&c.secrets.join("worker.json5")), &[], &[]).expect("config");
    no_cert.insert_json5("transport/link/tls/connect_certificate", "null").expect("unset");
    no_cert.insert_json5("transport/link/tls/connect_private_key", "null").expect("unset");
    let no_cert = session(no_cert);
    // The coordinator's own certificate is signed by the run's CA, but the access-control rules
    // give its common name nothing.
    let mut other_cn = load_config(Some(&c.secrets.join("worker.json5")), &[], &[endpoint]).expect("config");
    let quoted =
        |name: &str| serde_json::to_string(&c.secrets.join(name).display().to_string()).expect("json");
    other_cn.insert_json5("transport/link/tls/connect_certificate", &quoted("coordinator.pem")).expect("set");
    other_cn.insert_json5("transport/link/tls/connect_private_key", &quoted("coordinator.key")).expect("set");
    let other_cn = session(other_cn);
    std::thread::sleep(Duration::from_secs(2)); // time to connect, were they let in
    for (who, client) in
        [("plain TCP", &plain), ("TLS without a certificate", &no_cert), ("another CN", &other_cn)]
    {
        for kind in ["claim", "commit", "heartbeat", "release", "status", "info"] {
            match client.raw(kind, hugs_control::encode(())) {
                Err(ClientError::NoReply { .. }) => {}
                other => panic!("{who} got an answer on {kind}: {other:?}"),
            }
        }
        let replies = client.session().get("hugs/**").timeout(Duration::from_secs(1)).wait().expect("get");
        assert!(replies.recv().is_err(), "{who} got an answer on hugs/**");
    }
    assert_eq!(ledger_dump(&c.run).matches("'pending'").count(), 3, "nothing was claimed");
}

/// Starts `hugs-worker` with the configuration `config` and returns its error message (it must
/// fail, and soon).
fn worker_error(config: &Path) -> String {
    let out = Command::new(bin("hugs-worker"))
        .arg("--zenoh-config")
        .arg(config)
        .args(["--run-id", RUN, "--give-up-s", "20"])
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("worker runs");
    assert!(!out.status.success(), "a worker with wrong credentials ran");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_worker_with_wrong_credentials_fails_at_start_up_saying_which() {
    let c = start_cluster(tempfile::tempdir().expect("tempdir"), None);
    let _worker = worker_client(&c);
    // Another run's credentials, for the same address.
    let other = c.dir.path().join("other");
    secrets(&other, c.port);
    // The other run's worker.json5 trusting the CA file `ca` instead of its own (written beside
    // it: the file names it holds are relative to its folder).
    let edited = |name: &str, ca: &Path| {
        let text = std::fs::read_to_string(other.join("worker.json5")).expect("worker.json5");
        let path = other.join(name);
        let quoted = serde_json::to_string(&ca.display().to_string()).expect("json");
        std::fs::write(&path, text.replace("\"ca.pem\"", &quoted)).expect("write");
        path
    };
    // The other run's CA does not know the coordinator.
    let e = worker_error(&other.join("worker.json5"));
    assert!(
        e.contains("the coordinator at tls/127.0.0.1") && e.contains("not valid under this worker's CA"),
        "{e}"
    );
    // The run's CA, but the other run's certificate: the worker sees it before it connects.
    let mixed = edited("mixed.json5", &c.secrets.join("ca.pem"));
    let e = worker_error(&mixed);
    assert!(e.contains("this worker's certificate") && e.contains("other/worker.pem"), "{e}");
    // Both CAs trusted, the other run's certificate: the coordinator refuses it.
    let both = c.dir.path().join("both.pem");
    let cas =
        [c.secrets.join("ca.pem"), other.join("ca.pem")].map(|p| std::fs::read_to_string(p).expect("ca"));
    std::fs::write(&both, cas.concat()).expect("bundle");
    let bundled = edited("bundled.json5", &both);
    let e = worker_error(&bundled);
    assert!(e.contains("refused this worker's certificate") && e.contains("other/worker.pem"), "{e}");
    // Something that listens but speaks no TLS (as a coordinator without the configuration).
    let silent = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = silent.local_addr().expect("addr").port();
    let text = std::fs::read_to_string(c.secrets.join("worker.json5")).expect("worker.json5");
    let plain = c.secrets.join("plain.json5");
    std::fs::write(&plain, text.replace(&format!(":{}\"", c.port), &format!(":{port}\""))).expect("write");
    let e = worker_error(&plain);
    assert!(e.contains("TLS handshake") && e.contains(&format!("127.0.0.1:{port}")), "{e}");
}

#[test]
fn an_impostor_changes_nothing_and_a_real_worker_then_finishes_the_run() {
    // The undisturbed run first: the same settings in local mode.
    let dir = tempfile::tempdir().expect("tempdir");
    let baseline = dir.path().join("baseline");
    let args = [&["run"], OBJECTS, RUN_SETTINGS, &["--workers", "1", "--optimizers", "1", "--out"]].concat();
    hugs(&args, &[&baseline]);
    let c = start_cluster(dir, Some(baseline.join("scenes.parquet")));
    let client = worker_client(&c);
    // A wildcard query is not answered: the run's description is for those who ask by name.
    let replies = client.session().get("hugs/*/info").timeout(Duration::from_secs(1)).wait().expect("get");
    assert!(replies.recv().is_err(), "a wildcard info query was answered");
    let info = client.info().expect("info by name");
    assert_eq!(info.run_id, RUN);

    // The victim holds job-000000.
    let (victim_job, victim_lease) = match client.claim("victim").expect("claim") {
        ClaimReply::Job { job, lease_id, .. } => (job, lease_id),
        other => panic!("{other:?}"),
    };
    assert_eq!(victim_job.job_id, "job-000000");
    let before = ledger_dump(&c.run);
    let guess = LeaseId([7; 16]);
    let catalog = hugs_dataset::read_catalog(&c.scenes).expect("catalog");
    let (victim_id, victim_scene) = (victim_job.job_id.as_str(), victim_job.scene_ids[0].as_str());
    // Each forged shard is written just before its commit: those of the victim's lease share
    // the one name that lease stages under.
    let staged = c.run.join(RunDir::staging_rel(victim_id, &victim_lease));
    let fifo = || {
        let req = forged(&c.run, victim_id, victim_scene, "victim", RUN, 1, victim_lease);
        std::fs::remove_file(&staged).expect("remove the staged shard");
        let made = Command::new("mkfifo").arg(&staged).status().expect("mkfifo runs");
        assert!(made.success(), "mkfifo failed");
        req
    };
    type Forge<'a> = Box<dyn Fn() -> CommitRequest + 'a>;
    let cases: Vec<(&str, Forge, &str)> = vec![
        (
            "a job never leased",
            Box::new(|| forged(&c.run, "job-000001", &catalog[1].scene_id, "mallory", RUN, 1, guess)),
            "not leased to worker `mallory`",
        ),
        (
            "another worker's lease",
            Box::new(|| forged(&c.run, victim_id, victim_scene, "mallory", RUN, 1, victim_lease)),
            "not leased to worker `mallory`",
        ),
        (
            "a shard of another run",
            Box::new(|| forged(&c.run, victim_id, victim_scene, "victim", "other-run", 1, victim_lease)),
            "belongs to run `other-run`",
        ),
        (
            "twice the job's rows",
            Box::new(|| forged(&c.run, victim_id, victim_scene, "victim", RUN, 2, victim_lease)),
            "has 4 attempts",
        ),
        ("a FIFO, which would block whoever opens it", Box::new(fifo), "not a regular file"),
        (
            "a shard outside the run directory",
            Box::new(|| CommitRequest {
                shard_path: "../baseline/grasps/part-job-000000.parquet".into(),
                ..forged(&c.run, victim_id, victim_scene, "victim", RUN, 1, victim_lease)
            }),
            "without `..`",
        ),
        (
            "a file elsewhere in the run directory (the place of the committed shards)",
            Box::new(|| CommitRequest {
                shard_path: RunDir::shard_rel(victim_id),
                ..forged(&c.run, victim_id, victim_scene, "victim", RUN, 1, victim_lease)
            }),
            "a commit under this lease names staging/",
        ),
    ];
    for (what, forge, needle) in cases {
        let reason = refused_commit(&client, forge());
        assert!(reason.contains(needle), "{what}: {reason}");
        assert!(
            !reason.contains(&c.run.display().to_string()),
            "{what}: the reply shows a server path: {reason}"
        );
        assert_eq!(ledger_dump(&c.run), before, "{what} changed the ledger");
    }
    // Statistics are not the client's to give: a commit that carries some is malformed.
    let honest = forged(&c.run, victim_id, victim_scene, "victim", RUN, 1, victim_lease);
    let mut with_stats = serde_json::to_value(Envelope::new(honest)).expect("json");
    with_stats["body"]["stats"] = serde_json::json!([{ "attempts": 1_000_000 }]);
    let text = String::from_utf8(
        client.raw("commit", serde_json::to_vec(&with_stats).expect("json")).expect("reply"),
    )
    .expect("utf-8");
    assert!(text.contains("refused") && text.contains("stats"), "{text}");
    // Someone else's lease cannot be released, charged or not, nor extended.
    for charged in [true, false] {
        let release = ReleaseRequest {
            worker_id: "mallory".into(),
            job_id: victim_id.into(),
            lease_id: victim_lease,
            charged,
            reason: "hostile".into(),
        };
        assert_eq!(client.release(release).expect("release"), ReleaseReply::NotHeld);
    }
    assert_eq!(client.heartbeat("mallory", victim_lease).expect("heartbeat"), HeartbeatReply::Lost);
    // A 1 MiB worker id is refused, saying why.
    match client.claim(&"m".repeat(1 << 20)).expect("a reply") {
        ClaimReply::Refused { reason } => assert!(reason.contains("bytes"), "{reason}"),
        other => panic!("a 1 MiB worker id got {other:?}"),
    }
    assert_eq!(ledger_dump(&c.run), before, "the impostor changed the ledger");

    assert_eq!(client.status().expect("the coordinator still serves").jobs_leased, 1);

    // The victim gives its job back; a real worker finishes the run, over the forged shards.
    let back = ReleaseRequest {
        worker_id: "victim".into(),
        job_id: victim_id.into(),
        lease_id: victim_lease,
        charged: false,
        reason: "test".into(),
    };
    assert_eq!(client.release(back).expect("release"), ReleaseReply::Released);
    // Its configuration comes from ZENOH_CONFIG, as Zenoh's own tools take it.
    let worker = Command::new(bin("hugs-worker"))
        .env(hugs_control::CONFIG_ENV, c.secrets.join("worker.json5"))
        .args(["--run-id", RUN, "--worker-id", "real", "--optimizers", "1", "--give-up-s", "120"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("worker starts");
    let out = worker.wait_with_output().expect("worker ends");
    assert!(out.status.success(), "the worker failed: {}", String::from_utf8_lossy(&out.stderr));
    // The coordinator finishes the run on its own: statistics, report, staging cleared.
    let mut coordinator = c.coordinator;
    let t0 = Instant::now();
    let status = loop {
        if let Some(status) = coordinator.0.as_mut().and_then(|p| p.try_wait().expect("wait")) {
            break status;
        }
        assert!(t0.elapsed() < Duration::from_secs(90), "the coordinator did not finish the run");
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(status.success(), "the coordinator failed: {status}");
    let attempts = hugs_e2e::python_check(
        "import sys, pyarrow.parquet as pq\n\
         t = pq.read_table(sys.argv[1] + '/stats/summary.parquet')\n\
         print(sum(t.column('attempts').to_pylist()))",
        &[&c.run],
    );
    assert_eq!(attempts, "12", "the statistics recount the rows");
    assert!(c.run.join("report.md").is_file() && !c.run.join("staging").exists());
    hugs_e2e::assert_same_dataset(&baseline, &c.run, 12);
    drop(c.dir);
}

/// A bounded fuzz, on plain TCP: zenoh-link-tls drives one rustls stream from its read and its
/// write task at once (eclipse-zenoh/zenoh#2557), which under thousands of back-to-back queries
/// now and then drops or crashes the client's link; what is fuzzed here is the coordinator's
/// handling of messages, the same on every transport.
#[test]
fn a_bounded_fuzz_leaves_the_coordinator_serving_and_the_ledger_as_it_was() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenes = dir.path().join("scenes.parquet");
    hugs(&[&["scenes", "build"], OBJECTS, &["--out"]].concat(), &[&scenes]);
    let run = dir.path().join("run");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _coordinator = coordinator(&scenes, &run, &["--listen".as_ref(), endpoint.as_ref()]);
    let client = answered(session(zenoh_config(&[], std::slice::from_ref(&endpoint)).expect("config")));
    let job_id = match client.claim("victim").expect("claim") {
        ClaimReply::Job { job, .. } => job.job_id,
        other => panic!("{other:?}"),
    };
    let before = ledger_dump(&run);
    fuzz(&client, &job_id, 2_000);
    assert_eq!(ledger_dump(&run), before, "the fuzz changed the ledger");
    assert_eq!(client.status().expect("the coordinator still serves").jobs_leased, 1);
}

/// Sends `n` hostile messages: random bytes and valid messages with a byte or a field changed,
/// on every key, each answered (a refusal or an error reply) without a change to the run.
fn fuzz(client: &ControlClient, job_id: &str, n: usize) {
    let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let guess = LeaseId([9; 16]);
    let valid: Vec<(&str, Vec<u8>)> = vec![
        (
            "commit",
            hugs_control::encode(CommitRequest {
                worker_id: "fuzz".into(),
                job_id: job_id.into(),
                lease_id: guess,
                shard_path: RunDir::staging_rel(job_id, &guess),
                shard_sha256: "0".repeat(64),
                rows: 4,
            }),
        ),
        (
            "heartbeat",
            hugs_control::encode(hugs_schemas::HeartbeatRequest {
                worker_id: "fuzz".into(),
                lease_id: guess,
            }),
        ),
        (
            "release",
            hugs_control::encode(ReleaseRequest {
                worker_id: "fuzz".into(),
                job_id: job_id.into(),
                lease_id: guess,
                charged: true,
                reason: "fuzz".into(),
            }),
        ),
        ("status", hugs_control::encode(())),
        ("info", hugs_control::encode(())),
    ];
    let kinds = ["claim", "commit", "heartbeat", "release", "status", "info"];
    let t0 = Instant::now();
    for i in 0..n {
        assert!(t0.elapsed() < Duration::from_secs(240), "the fuzz took too long ({i} messages sent)");
        let (kind, bytes) = if i % 2 == 0 {
            let len = (next() % 300) as usize;
            (
                kinds[(next() % kinds.len() as u64) as usize],
                (0..len).map(|_| next() as u8).collect::<Vec<u8>>(),
            )
        } else {
            let (kind, v) = &valid[(next() % valid.len() as u64) as usize];
            let mut v = v.clone();
            let at = (next() % v.len() as u64) as usize;
            v[at] = next() as u8;
            (*kind, v)
        };
        match client.raw(kind, bytes) {
            Ok(_) | Err(ClientError::Refused { .. }) => {}
            Err(e) => panic!("message {i} on {kind}: {e}"),
        }
    }
}
