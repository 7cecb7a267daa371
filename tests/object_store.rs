//! A run in object storage, against a real S3 API server on loopback (moto's, from the test
//! venv, with IAM checking every request's signature): `hugs run --out s3://…` gives the rows of a
//! run into a directory, and pyarrow and DuckDB read them from the bucket; shards truncated,
//! replaced by another job's or deleted in the bucket are redone on resume; wrong credentials and
//! an endpoint that does not answer fail at start-up, saying so; kill -9 of a worker in the middle
//! of its upload and of the coordinator, then a resume, give the identical dataset with no
//! half-written object.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, mpsc};
use std::time::{Duration, Instant};

use hugs_e2e::{Proc, assert_same_dataset, bin, python, python_check};

/// Scenes 6, one job each, 4 attempts per scene (one per mode).
const RUN_SETTINGS: &[&str] =
    &["--max-scenes", "6", "--budget", "4", "--job-size", "1", "--lease-s", "20", "--run-id", "s3run"];

/// `hugs run` on the first two built-in objects, one pose each, two workers.
const RUN: &[&str] =
    &["run", "--objects", "builtin:2", "--max-poses", "1", "--workers", "2", "--optimizers", "1"];

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

/// A moto S3 server on loopback whose first seven requests (the set-up below) need no signature:
/// an IAM user with a key for everything, a bucket `hugs`, and a worker user whose key may read
/// the bucket and put objects only below `*/staging/`; every later request must be signed with a key
/// whose policy allows it.
struct S3 {
    _server: Proc,
    endpoint: String,
    key: String,
    secret: String,
    /// The workers' key and secret.
    worker: (String, String),
}

const SETUP: &str = r#"
import sys, json, boto3
kw = dict(endpoint_url=sys.argv[1], region_name='us-east-1', aws_access_key_id='setup', aws_secret_access_key='setup')
iam = boto3.client('iam', **kw)
iam.create_user(UserName='hugs')
iam.put_user_policy(UserName='hugs', PolicyName='all', PolicyDocument=json.dumps(
    {'Version': '2012-10-17', 'Statement': [{'Effect': 'Allow', 'Action': '*', 'Resource': '*'}]}))
k = iam.create_access_key(UserName='hugs')['AccessKey']
boto3.client('s3', **kw).create_bucket(Bucket='hugs')
# The workers' own key: read the bucket, write only below <prefix>/staging/.
iam.create_user(UserName='worker')
iam.put_user_policy(UserName='worker', PolicyName='staging', PolicyDocument=json.dumps({'Version': '2012-10-17', 'Statement': [
    {'Effect': 'Allow', 'Action': ['s3:GetObject', 's3:ListBucket'], 'Resource': ['arn:aws:s3:::hugs', 'arn:aws:s3:::hugs/*']},
    {'Effect': 'Allow', 'Action': ['s3:PutObject'], 'Resource': ['arn:aws:s3:::hugs/*/staging/*']}]}))
w = iam.create_access_key(UserName='worker')['AccessKey']
print(k['AccessKeyId'], k['SecretAccessKey'], w['AccessKeyId'], w['SecretAccessKey'])
"#;

impl S3 {
    fn start(dir: &Path) -> S3 {
        let port = free_port();
        let moto = python().with_file_name("moto_server");
        let log = std::fs::File::create(dir.join("moto.log")).expect("moto.log");
        let server = Command::new(&moto)
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .env("INITIAL_NO_AUTH_ACTION_COUNT", "7")
            .stdout(log.try_clone().expect("log"))
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("{}: {e} (scripts/setup.sh installs moto)", moto.display()));
        let server = Proc(Some(server));
        let deadline = Instant::now() + Duration::from_secs(30);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(Instant::now() < deadline, "moto did not listen on {port} in 30 s");
            std::thread::sleep(Duration::from_millis(100));
        }
        let endpoint = format!("http://127.0.0.1:{port}");
        let keys = python_check(SETUP, &[Path::new(&endpoint)]);
        let keys: Vec<String> = keys.split_whitespace().map(str::to_string).collect();
        let [key, secret, wkey, wsecret] = <[String; 4]>::try_from(keys).expect("two keys and secrets");
        S3 { _server: server, endpoint, key, secret, worker: (wkey, wsecret) }
    }

    /// The environment of a client of this server (to `endpoint`, e.g. a proxy in front of it)
    /// with the full key and `secret`.
    fn env(&self, cmd: &mut Command, endpoint: &str, secret: &str) {
        self.env_key(cmd, endpoint, &self.key, secret);
    }

    fn env_key(&self, cmd: &mut Command, endpoint: &str, key: &str, secret: &str) {
        cmd.env("AWS_ENDPOINT_URL", endpoint)
            .env("AWS_ACCESS_KEY_ID", key)
            .env("AWS_SECRET_ACCESS_KEY", secret)
            .env("AWS_REGION", "us-east-1")
            .env("AWS_ALLOW_HTTP", "true");
    }

    fn command(&self, exe: &str) -> Command {
        let mut cmd = Command::new(bin(exe));
        self.env(&mut cmd, &self.endpoint.clone(), &self.secret.clone());
        cmd
    }

    /// Runs a Python script with boto3 (`s3`, a client of this server) and pyarrow's S3
    /// filesystem (`fs`) defined; its stdout.
    fn python(&self, script: &str) -> String {
        let prelude = format!(
            "import boto3, pyarrow.fs, pyarrow.parquet as pq\n\
             s3 = boto3.client('s3', endpoint_url='{e}', region_name='us-east-1', aws_access_key_id='{k}', aws_secret_access_key='{s}')\n\
             fs = pyarrow.fs.S3FileSystem(endpoint_override='{e}', scheme='http', region='us-east-1', access_key='{k}', secret_key='{s}')\n",
            e = self.endpoint,
            k = self.key,
            s = self.secret
        );
        python_check(&format!("{prelude}{script}"), &[])
    }

    /// The keys below `prefix` in the bucket, one per line.
    fn keys(&self, prefix: &str) -> Vec<String> {
        let out = self.python(&format!(
            "r = s3.list_objects_v2(Bucket='hugs', Prefix='{prefix}')\nprint('\\n'.join(o['Key'] for o in r.get('Contents', [])))"
        ));
        out.lines().map(str::to_string).filter(|l| !l.is_empty()).collect()
    }
}

/// A `hugs run` into a local directory: the dataset the bucket runs must give. Made once for the
/// tests of this file (the first to ask waits for it, the other reuses it).
fn baseline() -> &'static Path {
    static BASELINE: OnceLock<PathBuf> = OnceLock::new();
    BASELINE.get_or_init(|| {
        let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("object-store-baseline");
        let _ = std::fs::remove_dir_all(&out);
        let o = Command::new(bin("hugs"))
            .args(RUN)
            .args(RUN_SETTINGS)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("hugs run");
        assert!(o.status.success(), "baseline: {}", String::from_utf8_lossy(&o.stderr));
        out
    })
}

/// Downloads the bucket run's grasps to `dest/grasps` (for [`assert_same_dataset`]).
fn download(s3: &S3, prefix: &str, dest: &Path) {
    std::fs::create_dir_all(dest.join("grasps")).expect("mkdir");
    s3.python(&format!(
        "import pyarrow.fs as pafs\npafs.copy_files('hugs/{prefix}/grasps', '{}', source_filesystem=fs)",
        dest.join("grasps").display()
    ));
}

#[test]
fn a_run_in_a_bucket_gives_the_rows_of_a_run_in_a_directory_and_redoes_damaged_shards() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s3 = S3::start(dir.path());
    let local = baseline();

    // Wrong credentials and an endpoint that does not answer: said at start-up, not a hang.
    let state = dir.path().join("state");
    for (endpoint, secret, says) in [
        (s3.endpoint.clone(), "wrong".to_string(), "SignatureDoesNotMatch"),
        (format!("http://127.0.0.1:{}", free_port()), s3.secret.clone(), "Connection refused"),
    ] {
        let started = Instant::now();
        let mut cmd = Command::new(bin("hugs"));
        s3.env(&mut cmd, &endpoint, &secret);
        let o = cmd
            .args([
                "run",
                "--objects",
                "builtin:2",
                "--max-poses",
                "1",
                "--out",
                "s3://hugs/r1",
                "--state-dir",
            ])
            .arg(&state)
            .args(RUN_SETTINGS)
            .output()
            .expect("hugs run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{err}");
        assert!(err.contains("checking the run's bucket") && err.contains(says), "{says}: {err}");
        assert!(started.elapsed() < Duration::from_secs(30), "took {:?}", started.elapsed());
    }
    assert!(s3.keys("r1/").is_empty(), "a refused start wrote {:?}", s3.keys("r1/"));

    let run = |what: &str| {
        let o = s3
            .command("hugs")
            .args([
                "run",
                "--objects",
                "builtin:2",
                "--max-poses",
                "1",
                "--workers",
                "2",
                "--optimizers",
                "1",
            ])
            .args(RUN_SETTINGS)
            .args(["--out", "s3://hugs/r1", "--state-dir"])
            .arg(&state)
            .output()
            .expect("hugs run");
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(o.status.success(), "{what}: {err}");
        err
    };
    run("the first run");
    let keys = s3.keys("r1/");
    for k in ["r1/scenes.parquet", "r1/run.toml", "r1/stats/summary.parquet", "r1/report.md", "r1/finished"] {
        assert!(keys.contains(&k.to_string()), "{k} missing: {keys:?}");
    }
    assert!(
        keys.contains(&"r1/ledger.sqlite".to_string()) && keys.contains(&"r1/ledger.location".to_string())
    );
    assert_eq!(keys.iter().filter(|k| k.starts_with("r1/grasps/")).count(), 6, "{keys:?}");
    assert!(!keys.iter().any(|k| k.contains("staging/")), "staged shards left: {keys:?}");
    assert!(keys.iter().any(|k| k.starts_with("r1/objects/")), "no meshes: {keys:?}");
    let uploads = s3.python("print(len(s3.list_multipart_uploads(Bucket='hugs').get('Uploads', [])))");
    assert_eq!(uploads, "0");
    let copy = dir.path().join("copy");
    download(&s3, "r1", &copy);
    assert_same_dataset(local, &copy, 24);

    // Read straight from the bucket: pyarrow's S3 filesystem, and DuckDB through fsspec (s3fs).
    let counts = s3.python(&format!(
        "import duckdb, s3fs\n\
         t = pq.read_table('hugs/r1/grasps', filesystem=fs)\n\
         con = duckdb.connect()\n\
         con.register_filesystem(s3fs.S3FileSystem(key='{k}', secret='{s}', endpoint_url='{e}', client_kwargs={{'region_name': 'us-east-1'}}))\n\
         n = con.sql(\"SELECT count(*) FROM read_parquet('s3://hugs/r1/grasps/*.parquet')\").fetchall()[0][0]\n\
         v = con.sql(\"SELECT sum(validated) FROM read_parquet('s3://hugs/r1/stats/summary.parquet')\").fetchall()[0][0]\n\
         print(t.num_rows, n, v)",
        k = s3.key,
        s = s3.secret,
        e = s3.endpoint,
    ));
    let local_validated = python_check(
        "import sys, pyarrow.parquet as pq; print(sum(pq.read_table(sys.argv[1])['validated'].to_pylist()))",
        &[&local.join("stats/summary.parquet")],
    );
    let parts: Vec<&str> = counts.split_whitespace().collect();
    assert_eq!(&parts[..2], ["24", "24"], "{counts}");
    assert_eq!(parts[2], local_validated, "validated in the bucket's summary vs the directory run's");

    // Damage in the bucket: one shard truncated, one replaced by another job's shard, one
    // deleted. A resume finds all three (size or sha256 against the ledger) and redoes them.
    s3.python(
        "g = 'r1/grasps/part-job-{:06}.parquet'\n\
         body = lambda j: s3.get_object(Bucket='hugs', Key=g.format(j))['Body'].read()\n\
         s3.put_object(Bucket='hugs', Key=g.format(1), Body=body(1)[:100])\n\
         s3.put_object(Bucket='hugs', Key=g.format(3), Body=body(2))\n\
         s3.delete_object(Bucket='hugs', Key=g.format(4))\n\
         print('ok')",
    );
    let err = run("the resume");
    for job in ["job-000001", "job-000003", "job-000004"] {
        assert!(err.contains(&format!("job {job}: its shard is missing or changed")), "{job}: {err}");
    }
    assert_eq!(err.matches("its shard is missing or changed").count(), 3, "{err}");
    let again = dir.path().join("again");
    download(&s3, "r1", &again);
    assert_same_dataset(local, &again, 24);
}

/// A TCP proxy to `upstream` that, once armed, stalls the first request whose line starts with
/// `PUT <path>` of a staged shard (`/staging/part-`): it forwards the request line and part of its body, then
/// nothing more, and sends the request line on `stalled`.
fn stalling_proxy(upstream: String, armed: Arc<AtomicBool>, stalled: mpsc::Sender<String>) -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = listener.local_addr().expect("addr").port();
    let stalled = Arc::new(Mutex::new(Some(stalled)));
    std::thread::spawn(move || {
        for client in listener.incoming() {
            let Ok(client) = client else { return };
            let Ok(server) = TcpStream::connect(upstream.trim_start_matches("http://")) else { continue };
            let (mut c_read, mut s_write) =
                (client.try_clone().expect("clone"), server.try_clone().expect("clone"));
            let (mut s_read, mut c_write) = (server, client);
            std::thread::spawn(move || {
                let _ = std::io::copy(&mut s_read, &mut c_write);
                let _ = c_write.shutdown(std::net::Shutdown::Both);
            });
            let (armed, stalled) = (armed.clone(), stalled.clone());
            std::thread::spawn(move || {
                let mut buf = vec![0u8; 64 << 10];
                loop {
                    let n = match c_read.read(&mut buf) {
                        Ok(0) | Err(_) => break,
                        Ok(n) => n,
                    };
                    let chunk = &buf[..n];
                    let text = String::from_utf8_lossy(chunk);
                    if armed.load(Ordering::SeqCst)
                        && let Some(at) = text.find("PUT /")
                        && text[at..].lines().next().is_some_and(|l| l.contains("/staging/part-"))
                        && let Some(tx) = stalled.lock().expect("lock").take()
                    {
                        let line = text[at..].lines().next().unwrap_or_default().to_string();
                        // The head and 200 bytes of the body reach the server; the rest never does.
                        let head = text[at..].find("\r\n\r\n").map_or(n, |h| at + h + 4);
                        let _ = s_write.write_all(&chunk[..(head + 200).min(n)]);
                        let _ = tx.send(line);
                        // Hold the connection until the worker is killed.
                        while c_read.read(&mut buf).is_ok_and(|n| n > 0) {}
                        break;
                    }
                    if s_write.write_all(chunk).is_err() {
                        break;
                    }
                }
                let _ = s_write.shutdown(std::net::Shutdown::Both);
            });
        }
    });
    port
}

#[test]
fn kill_9_of_a_worker_mid_upload_and_of_the_coordinator_then_resume_gives_the_identical_dataset() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s3 = S3::start(dir.path());
    let local = baseline();
    let state = dir.path().join("state");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let log = |name: &str| std::fs::File::create(dir.path().join(name)).expect("log file");
    let coordinator = |name: &str| {
        let mut c = s3.command("hugs");
        c.args(["coordinator", "--listen", &endpoint, "--linger-s", "5", "--progress-s", "0", "--scenes"])
            .arg(local.join("scenes.parquet"))
            .args(["--out", "s3://hugs/k1", "--state-dir"])
            .arg(&state)
            .args(RUN_SETTINGS)
            .stdout(Stdio::null())
            .stderr(log(name));
        Proc(Some(c.spawn().expect("hugs coordinator")))
    };
    // Workers run with their own key: read the bucket, write below staging/ only.
    let worker = |id: &str, s3_endpoint: &str| {
        let mut w = Command::new(bin("hugs-worker"));
        s3.env_key(&mut w, s3_endpoint, &s3.worker.0, &s3.worker.1);
        w.args(["--connect", &endpoint, "--run-id", "s3run", "--worker-id", id, "--optimizers", "1"])
            .args(["--max-jobs", "1", "--give-up-s", "120", "--out", "s3://hugs/k1", "--cache"])
            .arg(dir.path().join(format!("cache-{id}")))
            .stdout(Stdio::null())
            .stderr(log(&format!("worker-{id}.log")));
        Proc(Some(w.spawn().expect("hugs-worker")))
    };
    let armed = Arc::new(AtomicBool::new(false));
    let (tx, stalled) = mpsc::channel();
    let proxy = format!("http://127.0.0.1:{}", stalling_proxy(s3.endpoint.clone(), armed.clone(), tx));

    // A worker with a wrong key says so and exits at start-up.
    let mut coord = coordinator("coordinator-1.log");
    let mut bad = Command::new(bin("hugs-worker"));
    s3.env(&mut bad, &s3.endpoint, "wrong");
    let o = bad
        .args(["--connect", &endpoint, "--run-id", "s3run", "--worker-id", "bad", "--give-up-s", "60"])
        .output()
        .expect("hugs-worker");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("SignatureDoesNotMatch"), "{err}");

    let mut slow = worker("slow", &proxy);
    let _fast = worker("fast", &s3.endpoint);
    armed.store(true, Ordering::SeqCst);
    let line = stalled.recv_timeout(Duration::from_secs(120)).unwrap_or_else(|_| {
        let log = std::fs::read_to_string(dir.path().join("worker-slow.log")).unwrap_or_default();
        panic!("no staged upload went through the proxy in 120 s; the worker said:\n{log}")
    });
    // `PUT /hugs/k1/staging/part-job-….<lease>.parquet HTTP/1.1`
    let key = line.split_whitespace().nth(1).expect("path").trim_start_matches("/hugs/").to_string();
    let _ = slow.0.as_mut().map(|c| c.kill());
    let _ = coord.0.as_mut().map(|c| c.kill());
    drop(slow);
    drop(coord);
    assert!(!s3.keys("k1/staging/").contains(&key), "the killed upload left {key}");

    // The coordinator comes back on the same port and state directory; a fresh worker joins.
    let coord = coordinator("coordinator-2.log");
    let _again = worker("again", &s3.endpoint);
    let mut coord = coord;
    let child = coord.0.as_mut().expect("running");
    let deadline = Instant::now() + Duration::from_secs(240);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(Instant::now() < deadline, "the resumed run did not finish in 240 s");
        std::thread::sleep(Duration::from_millis(200));
    };
    let err = std::fs::read_to_string(dir.path().join("coordinator-2.log")).expect("log");
    assert!(status.success(), "resumed coordinator: {err}");
    assert!(err.contains("resumed"), "{err}");
    let keys = s3.keys("k1/");
    assert!(keys.contains(&"k1/finished".to_string()), "{keys:?}");
    assert!(!keys.iter().any(|k| k.contains("staging/")), "staged shards left: {keys:?}");
    let uploads = s3.python("print(len(s3.list_multipart_uploads(Bucket='hugs').get('Uploads', [])))");
    assert_eq!(uploads, "0");
    // The workers' key cannot replace a committed shard: only the coordinator writes grasps/.
    let denied = s3.python(&format!(
        "w = boto3.client('s3', endpoint_url='{}', region_name='us-east-1', aws_access_key_id='{}', aws_secret_access_key='{}')\n\
         try:\n    w.put_object(Bucket='hugs', Key='k1/grasps/part-job-000000.parquet', Body=b'forged')\n    print('written')\n\
         except Exception as e:\n    print(e.response['Error']['Code'])",
        s3.endpoint, s3.worker.0, s3.worker.1
    ));
    assert_eq!(denied, "AccessDenied");
    let copy: PathBuf = dir.path().join("copy");
    download(&s3, "k1", &copy);
    assert_same_dataset(local, &copy, 24);
}
