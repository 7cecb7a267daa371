//! The Slurm path for real: a one-host Slurm (`tests/slurm/cluster.sh`: munged, slurmctld and
//! slurmd as root, everything in a temporary folder) runs `deploy/slurm/hugs-coordinator.sbatch`
//! and a two-task array of `deploy/slurm/hugs-workers.sbatch` as shipped (only `--export`,
//! `--output` and `--array` on the command line), with `hugs secrets init` credentials (mutual
//! TLS). The workers find the coordinator through the endpoint file it writes into the run
//! directory.
//!
//! - The run ends with every Slurm job COMPLETED with exit code 0 and the dataset of `hugs run`
//!   with the same settings.
//! - `scancel` of one worker task while it holds a job, then `scontrol requeue` of the other while
//!   it holds one: the cancelled task's jobs are done by the other, the requeued task comes back
//!   under a new worker id (`…-r1-a0`) and finishes the run, with the same dataset; the
//!   coordinator and the requeued task exit 0.
//!
//! Where Slurm is missing and apt-get cannot install it (no network), the test prints
//! `SKIPPED: …` and passes; anything else that fails fails it.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use hugs_e2e::{assert_same_dataset, bin, python_check};

/// The run id of the baseline and the Slurm runs (the grasp rows carry it).
const RUN: &str = "slurm";

/// The settings of `tests/factory.rs`: 6 scenes, one job each, 4 attempts per scene.
const MAX_SCENES: &str = "6";
const BUDGET: &str = "4";
const JOB_SIZE: &str = "1";
const LEASE_S: &str = "30";

/// How long the Slurm jobs of one run may take.
const RUN_LIMIT: Duration = Duration::from_secs(300);

fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

fn host_name() -> String {
    let o = Command::new("hostname").output().expect("hostname runs");
    assert!(o.status.success());
    text(&o.stdout).trim().to_string()
}

/// The one-host Slurm of `tests/slurm/cluster.sh`; stopped when dropped (its jobs cancelled, its
/// daemons ended by PID), also when the test fails.
struct Cluster {
    state: PathBuf,
    conf: PathBuf,
}

impl Cluster {
    /// Starts the cluster in `state`, or says SKIPPED and returns `None` where Slurm cannot be
    /// installed.
    fn start(state: &Path) -> Option<Cluster> {
        let cluster = Cluster { state: state.to_path_buf(), conf: state.join("slurm.conf") };
        let o = cluster.script("start");
        match o.status.code() {
            Some(0) => Some(cluster),
            Some(3) => {
                // Straight to the process's stderr: libtest captures `eprintln!` of a passing test.
                let _ = writeln!(
                    std::io::stderr(),
                    "\n================================================================\n\
                     SKIPPED: tests/slurm.rs: Slurm is not installed and apt-get could not install it:\n{}\
                     ================================================================",
                    text(&o.stderr)
                );
                None
            }
            _ => panic!("the test cluster did not start ({}):\n{}", o.status, text(&o.stderr)),
        }
    }

    fn script(&self, what: &str) -> Output {
        Command::new("bash")
            .arg(repo("tests/slurm/cluster.sh"))
            .arg(what)
            .arg(&self.state)
            .output()
            .expect("bash runs")
    }

    /// A Slurm command of this cluster; panics with its stderr when it fails. The jobs get this
    /// process's environment (`--export=ALL,…`) less the templates' variables the test leaves at
    /// their defaults.
    fn cmd(&self, program: &str, args: &[&str]) -> String {
        let mut c = Command::new(program);
        for v in ["COORDINATOR", "COORDINATOR_HOST", "SEED", "RESTARTS", "ZENOH_CONFIG"] {
            c.env_remove(v);
        }
        let o =
            c.args(args).env("SLURM_CONF", &self.conf).output().unwrap_or_else(|e| panic!("{program}: {e}"));
        assert!(o.status.success(), "{program} {args:?} failed: {}", text(&o.stderr));
        text(&o.stdout).trim().to_string()
    }

    /// The tail of the daemons' logs, for a failure message.
    fn logs(&self) -> String {
        tails(&self.state.join("log"), "log")
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let o = self.script("stop");
        if !o.status.success() {
            eprintln!("stopping the test cluster failed: {}", text(&o.stderr));
        }
    }
}

/// The last lines of every `*.<ext>` file in `dir`.
fn tails(dir: &Path, ext: &str) -> String {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == ext)).collect())
        .unwrap_or_default();
    files.sort();
    let mut s = String::new();
    for f in files {
        let t = std::fs::read_to_string(&f).unwrap_or_default();
        let lines: Vec<&str> = t.lines().collect();
        s += &format!("==== {}\n{}\n", f.display(), lines[lines.len().saturating_sub(30)..].join("\n"));
    }
    s
}

/// A Slurm job's state, exit code and requeue count (`JobState`, `ExitCode`, `Restarts` of
/// `scontrol show job`).
#[derive(Debug, Clone, PartialEq)]
struct JobEnd {
    id: String,
    state: String,
    exit: String,
    restarts: String,
}

/// What `scontrol -o show job <id>` says of each job (each task of an array), by `JobId`.
fn jobs(cluster: &Cluster, id: &str) -> Vec<JobEnd> {
    let out = cluster.cmd("scontrol", &["-o", "show", "job", id]);
    out.lines()
        .map(|line| {
            let field = |k: &str| {
                line.split_whitespace()
                    .find_map(|w| w.strip_prefix(k).and_then(|r| r.strip_prefix('=')))
                    .unwrap_or("")
                    .to_string()
            };
            let task = field("ArrayTaskId");
            let id = if task.is_empty() { field("JobId") } else { format!("{}_{task}", field("ArrayJobId")) };
            JobEnd { id, state: field("JobState"), exit: field("ExitCode"), restarts: field("Restarts") }
        })
        .collect()
}

fn ended(state: &str) -> bool {
    !matches!(
        state,
        "PENDING" | "RUNNING" | "CONFIGURING" | "COMPLETING" | "SUSPENDED" | "REQUEUED" | "RESIZING"
    )
}

/// One run submitted to the cluster: the coordinator job and the worker array.
struct Submitted {
    run: PathBuf,
    /// The jobs' output files.
    out: PathBuf,
    /// The coordinator's Zenoh port.
    port: u16,
    coordinator: String,
    workers: String,
}

impl Submitted {
    /// Every job's output and the cluster's logs, for a failure message.
    fn logs(&self, cluster: &Cluster) -> String {
        format!("{}{}", tails(&self.out, "out"), cluster.logs())
    }

    /// Waits (bounded) until the coordinator and both worker tasks have ended; returns their
    /// ends (coordinator first, then the tasks in order).
    fn wait(&self, cluster: &Cluster) -> Vec<JobEnd> {
        let t0 = Instant::now();
        loop {
            let mut all = jobs(cluster, &self.coordinator);
            let mut tasks = jobs(cluster, &self.workers);
            tasks.sort_by(|a, b| a.id.cmp(&b.id));
            all.extend(tasks);
            if all.len() == 3 && all.iter().all(|j| ended(&j.state)) {
                return all;
            }
            assert!(
                t0.elapsed() < RUN_LIMIT,
                "the Slurm jobs did not end in {RUN_LIMIT:?}: {all:?}\n{}",
                self.logs(cluster)
            );
            std::thread::sleep(Duration::from_millis(250));
        }
    }
}

/// Submits the coordinator and a two-task worker array for a run into `root/name`, on TLS with
/// the credentials in `secrets`, the templates as shipped.
fn submit(cluster: &Cluster, root: &Path, name: &str, scenes: &Path, secrets: &Path) -> Submitted {
    let run = root.join(name);
    let out = root.join(format!("{name}-slurm"));
    std::fs::create_dir_all(&out).expect("output folder");
    let bin_dir = bin("hugs").parent().expect("target dir").to_path_buf();
    let (bin_dir, secrets) = (bin_dir.display().to_string(), secrets.display().to_string());
    let port = free_port();
    let shared = format!("ALL,RUN_DIR={},RUN_ID={RUN},SECRETS={secrets},HUGS_BIN={bin_dir}", run.display());
    let coordinator_vars = format!(
        "{shared},SCENES={},PORT={port},MAX_SCENES={MAX_SCENES},BUDGET={BUDGET},JOB_SIZE={JOB_SIZE},HUGS_ARGS=--lease-s {LEASE_S}",
        scenes.display()
    );
    let coordinator = cluster.cmd(
        "sbatch",
        &[
            "--parsable",
            &format!("--export={coordinator_vars}"),
            &format!("--output={}/coordinator-%j.out", out.display()),
            &repo("deploy/slurm/hugs-coordinator.sbatch").display().to_string(),
        ],
    );
    // One optimizer per worker, as the baseline (the cluster's one node claims 8 CPUs).
    let workers = cluster.cmd(
        "sbatch",
        &[
            "--parsable",
            "--array=0-1",
            &format!("--export={shared},OPTIMIZERS=1,WAIT_S=120,GIVE_UP_S=120"),
            &format!("--output={}/worker-%A_%a.out", out.display()),
            &repo("deploy/slurm/hugs-workers.sbatch").display().to_string(),
        ],
    );
    Submitted { run, out, port, coordinator, workers }
}

/// Checks what a finished run leaves: the dataset of the baseline, the coordinator's statistics
/// and report, and `finished` in the endpoint file.
fn assert_finished_run(s: &Submitted, baseline: &Path, cluster: &Cluster) {
    for f in ["stats/jobs.parquet", "stats/summary.parquet", "report.md"] {
        assert!(s.run.join(f).is_file(), "the coordinator wrote no {f}:\n{}", s.logs(cluster));
    }
    let endpoint = std::fs::read_to_string(s.run.join("coordinator.endpoint")).expect("coordinator.endpoint");
    assert_eq!(endpoint.trim(), "finished");
    assert_same_dataset(baseline, &s.run, 24);
}

#[test]
fn the_slurm_templates_finish_a_run_also_through_a_cancel_and_a_requeue() {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path();
    let Some(cluster) = Cluster::start(&root.join("cluster")) else { return };

    // The baseline: `hugs run` of the same settings, whose catalog the Slurm runs serve.
    let baseline = root.join("baseline");
    let o = Command::new(bin("hugs"))
        .args(["run", "--objects", "builtin:2", "--max-poses", "1", "--workers", "2", "--optimizers", "1"])
        .args(["--run-id", RUN, "--max-scenes", MAX_SCENES, "--budget", BUDGET, "--job-size", JOB_SIZE])
        .args(["--lease-s", LEASE_S])
        .arg("--out")
        .arg(&baseline)
        .output()
        .expect("hugs run runs");
    assert!(o.status.success(), "hugs run failed: {}", text(&o.stderr));
    let scenes = baseline.join("scenes.parquet");

    // The run's credentials, for this host by name (the endpoint the coordinator job writes) and
    // by address. The port is the template's to choose (PORT): TLS names hosts, not ports.
    let secrets = root.join("secrets");
    let host = host_name();
    let o = Command::new(bin("hugs"))
        .args(["secrets", "init", "--run-id", RUN, "--host", &host, "--host", "127.0.0.1", "--out"])
        .arg(&secrets)
        .output()
        .expect("hugs secrets init runs");
    assert!(o.status.success(), "hugs secrets init failed: {}", text(&o.stderr));

    // 1. Undisturbed: every job completes with exit code 0.
    let s = submit(&cluster, root, "run-a", &scenes, &secrets);
    let ends = s.wait(&cluster);
    for j in &ends {
        assert_eq!((j.state.as_str(), j.exit.as_str()), ("COMPLETED", "0:0"), "{j:?}\n{}", s.logs(&cluster));
    }
    // The workers found the coordinator, by this host's name, in the file it wrote.
    for task in ["0", "1"] {
        let log =
            std::fs::read_to_string(s.out.join(format!("worker-{}_{task}.out", s.workers))).expect("output");
        let line = format!("coordinator tls/{host}:{}", s.port);
        assert!(log.contains(&line), "task {task} names no `{line}`:\n{log}");
    }
    assert_finished_run(&s, &baseline, &cluster);

    // 2. One worker task cancelled while it holds a job (once the ledger shows a commit): the
    //    other task does its work. Then that other task requeued while it holds a job: it comes
    //    back under a new worker id (restart count 1) and finishes the run.
    let s = submit(&cluster, root, "run-b", &scenes, &secrets);
    let (victim_id, victim_jobs) = holder(&s, &format!("slurm-{}-", s.workers), &cluster);
    // slurm-<array job>-<task>-r<restart>-a<attempt>
    let victim_task = victim_id.split('-').nth(2).expect("a task in the worker id").to_string();
    let other_task = if victim_task == "0" { "1" } else { "0" };
    let (victim, other) = (format!("{}_{victim_task}", s.workers), format!("{}_{other_task}", s.workers));
    cluster.cmd("scancel", &[&victim]);
    holder(&s, &format!("slurm-{}-{other_task}-r0-", s.workers), &cluster);
    cluster.cmd("scontrol", &["requeue", &other]);
    let ends = s.wait(&cluster);
    for j in &ends {
        if j.id == victim {
            assert_eq!(j.state, "CANCELLED", "{j:?}\n{}", s.logs(&cluster));
        } else {
            assert_eq!(
                (j.state.as_str(), j.exit.as_str()),
                ("COMPLETED", "0:0"),
                "{j:?}\n{}",
                s.logs(&cluster)
            );
        }
        let restarts = if j.id == other { "1" } else { "0" };
        assert_eq!(j.restarts, restarts, "{j:?}");
    }
    // Who wrote each committed shard: a job the cancelled worker held was done by another, and
    // the requeued task's second incarnation did work under its own id.
    let writers = python_check(
        r#"
import sys, sqlite3, pyarrow.parquet as pq
run = sys.argv[1]
for job, shard in sqlite3.connect(run + '/ledger.sqlite').execute("select job_id, shard from jobs where state = 'committed'"):
    print(job, *sorted(set(pq.read_table(run + '/' + shard, columns=['worker_id'])['worker_id'].to_pylist())))
"#,
        &[&s.run],
    );
    let writer = |job: &str| {
        writers
            .lines()
            .find_map(|l| l.split_once(' ').filter(|(j, _)| *j == job).map(|(_, w)| w.to_string()))
            .unwrap_or_default()
    };
    assert!(
        victim_jobs.iter().any(|j| !writer(j).is_empty() && writer(j) != victim_id),
        "none of the jobs {victim_jobs:?} that {victim_id} held was done by another worker:\n{writers}"
    );
    let second = format!("slurm-{}-{other_task}-r1-a0", s.workers);
    assert!(writers.contains(&second), "no shard of the requeued task's {second}:\n{writers}");
    assert_finished_run(&s, &baseline, &cluster);
}

/// Waits (bounded) until the ledger shows a committed job and a worker whose id starts with
/// `prefix` holds a lease; returns that worker's id and the jobs it holds.
fn holder(s: &Submitted, prefix: &str, cluster: &Cluster) -> (String, Vec<String>) {
    let found = python_check(
        r#"
import sys, sqlite3, time
run, prefix = sys.argv[1], sys.argv[2]
t0 = time.time()
while time.time() - t0 < 240:
    try:
        c = sqlite3.connect(run + '/ledger.sqlite', timeout=5)
        done = c.execute("select count(*) from jobs where state = 'committed'").fetchone()[0]
        held = [(w, j) for (w, j) in c.execute("select worker, job_id from jobs where state = 'leased'") if w and w.startswith(prefix)]
        c.close()
        if done > 0 and held:
            print(held[0][0], *[j for (w, j) in held if w == held[0][0]])
            break
    except sqlite3.Error:
        pass
    time.sleep(0.05)
"#,
        &[&s.run, Path::new(prefix)],
    );
    let mut words = found.split_whitespace().map(str::to_string);
    let worker =
        words.next().unwrap_or_else(|| panic!("no worker {prefix}* held a job:\n{}", s.logs(cluster)));
    (worker, words.collect())
}
