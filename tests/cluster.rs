//! Several hosts on one machine: Linux network namespaces joined by veth pairs to a bridge (in a
//! namespace of its own), the coordinator on one host and a worker on each of three others, all
//! over TCP between addresses inside the namespaces this test made. While the run goes, faults
//! are injected between the hosts: worker links cut mid-job for longer than a lease (the jobs go
//! to the others; the worker's late commits are refused when its link is back), short cuts and
//! flaps, the coordinator's host cut off and restored (the workers keep retrying and carry on),
//! and lossy and slow links (random drops by nftables; a token-bucket `tc` qdisc whose queue delays
//! every packet: this machine's kernel has no `sch_netem`). The dataset ends identical
//! to an undisturbed `hugs run`, every committed shard is the one the ledger names, and nothing
//! is staged or left half-written.
//!
//! Zenoh runs with a 2 s session lease, so that cuts of seconds outlast it; a worker whose session
//! stays split from the coordinator after a fault opens a new one after three leases of silence.
//!
//! Needs root (network namespaces); without it the test says SKIPPED and passes.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hugs_e2e::{Proc, bin, python_check};

const RUN: &str = "net";
/// 30 scenes of 12 attempts, one job each: enough jobs, and long enough, that every fault lands
/// mid-run.
const RUN_SETTINGS: &[&str] =
    &["--run-id", RUN, "--max-scenes", "30", "--budget", "12", "--job-size", "1", "--lease-s", "4"];
const JOBS: usize = 30;
const ROWS: usize = 360;
/// Zenoh on plain TCP with a 2 s session lease (10 s by default), so that a cut of a few seconds
/// outlasts it.
const ZENOH: &str = r#"{ mode: "peer", scouting: { multicast: { enabled: false }, gossip: { enabled: false } },
  transport: { link: { tx: { lease: 2000, keep_alive: 4 } } } }"#;
const WORKERS: usize = 3;

fn sh(args: &[&str]) -> std::process::Output {
    Command::new(args[0]).args(&args[1..]).output().unwrap_or_else(|e| panic!("{args:?}: {e}"))
}

fn must(args: &[&str]) {
    let out = sh(args);
    assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
}

/// The hosts: `<prefix>-sw` holds the bridge, `<prefix>-h<i>` host i with `eth0` at
/// 10.213.<net>.<i + 1>/24. Dropping it deletes them all.
struct Hosts {
    prefix: String,
    net: u32,
    n: usize,
}

impl Hosts {
    /// Host 0 is the coordinator's. None (and a loud message) where namespaces cannot be made.
    fn create(n: usize) -> Option<Hosts> {
        let id = std::process::id() % 10_000;
        let hosts = Hosts { prefix: format!("hg{id}"), net: id % 200 + 20, n };
        let sw = hosts.switch();
        let made = sh(&["ip", "netns", "add", &sw]);
        if !made.status.success() {
            loud(&format!(
                "SKIPPED: tests/cluster.rs: network namespaces cannot be made here (`ip netns add` failed: {}); the several-hosts test needs root",
                String::from_utf8_lossy(&made.stderr).trim()
            ));
            return None;
        }
        must(&["ip", "-n", &sw, "link", "add", "br0", "type", "bridge"]);
        must(&["ip", "-n", &sw, "link", "set", "br0", "up"]);
        for i in 0..n {
            let ns = hosts.ns(i);
            let port = format!("v{i}");
            must(&["ip", "netns", "add", &ns]);
            must(&[
                "ip", "-n", &sw, "link", "add", &port, "type", "veth", "peer", "name", "eth0", "netns", &ns,
            ]);
            must(&["ip", "-n", &sw, "link", "set", &port, "master", "br0", "up"]);
            must(&["ip", "-n", &ns, "addr", "add", &format!("{}/24", hosts.addr(i)), "dev", "eth0"]);
            must(&["ip", "-n", &ns, "link", "set", "eth0", "up"]);
            must(&["ip", "-n", &ns, "link", "set", "lo", "up"]);
        }
        Some(hosts)
    }

    fn switch(&self) -> String {
        format!("{}-sw", self.prefix)
    }

    fn ns(&self, i: usize) -> String {
        format!("{}-h{i}", self.prefix)
    }

    fn addr(&self, i: usize) -> String {
        format!("10.213.{}.{}", self.net, i + 1)
    }

    /// `cmd` run on host `i` (its PID is the program's: `ip netns exec` execs it).
    fn spawn(&self, i: usize, cmd: &Command, log: &Path) -> Proc {
        let log = std::fs::File::create(log).expect("log file");
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns(i)]).arg(cmd.get_program()).args(cmd.get_args());
        for (k, v) in cmd.get_envs() {
            if let Some(v) = v {
                c.env(k, v);
            }
        }
        let child = c.stdout(Stdio::null()).stderr(log).spawn().expect("process starts");
        Proc(Some(child))
    }

    /// Cuts host `i` off the bridge (its side stays up: its sockets see silence, not an error).
    fn cut(&self, i: usize) {
        must(&["ip", "-n", &self.switch(), "link", "set", &format!("v{i}"), "down"]);
    }

    fn restore(&self, i: usize) {
        must(&["ip", "-n", &self.switch(), "link", "set", &format!("v{i}"), "up"]);
    }

    /// Random loss of `percent` % of host `i`'s packets, both ways (nftables `numgen random`).
    fn lossy(&self, i: usize, percent: u32) {
        let ns = self.ns(i);
        let nft = |args: &[&str]| must(&[&["ip", "netns", "exec", &ns, "nft"], args].concat());
        nft(&["add", "table", "inet", "faults"]);
        for (chain, hook) in [("out", "output"), ("in", "input")] {
            nft(&[
                "add",
                "chain",
                "inet",
                "faults",
                chain,
                &format!("{{ type filter hook {hook} priority 0; }}"),
            ]);
            nft(&[
                "add",
                "rule",
                "inet",
                "faults",
                chain,
                "numgen",
                "random",
                "mod",
                "100",
                "<",
                &percent.to_string(),
                "drop",
            ]);
        }
    }

    /// A slow link out of host `i`: a token bucket at `rate` (e.g. `64kbit`), whose queue delays
    /// every packet by its serialization time and more under load.
    fn slow(&self, i: usize, rate: &str) {
        let ns = self.ns(i);
        must(&[
            "ip", "netns", "exec", &ns, "tc", "qdisc", "replace", "dev", "eth0", "root", "tbf", "rate", rate,
            "burst", "4kb", "latency", "2s",
        ]);
    }

    /// Ends the loss and the slow link of host `i`.
    fn clear(&self, i: usize) {
        let ns = self.ns(i);
        let _ = sh(&["ip", "netns", "exec", &ns, "nft", "delete", "table", "inet", "faults"]);
        let _ = sh(&["ip", "netns", "exec", &ns, "tc", "qdisc", "del", "dev", "eth0", "root"]);
    }
}

/// Says `text` on the test's stderr itself: the harness shows what `eprintln!` says only when a
/// test fails.
fn loud(text: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr(), "\n======== {text} ========\n");
}

/// nftables for the lossy links: installed when missing (false, with a loud message, when it
/// cannot be).
fn have_nft() -> bool {
    let ok = || Command::new("nft").arg("--version").output().is_ok_and(|o| o.status.success());
    if ok() {
        return true;
    }
    let installed = Command::new("apt-get")
        .args(["install", "-y", "-q", "nftables"])
        .env("DEBIAN_FRONTEND", "noninteractive")
        .output()
        .is_ok_and(|o| o.status.success());
    if !(installed && ok()) {
        loud(
            "SKIPPED: tests/cluster.rs: nftables (for the lossy links) is missing and `apt-get install nftables` failed",
        );
        return false;
    }
    true
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for i in 0..self.n {
            let _ = sh(&["ip", "netns", "del", &self.ns(i)]);
        }
        let _ = sh(&["ip", "netns", "del", &self.switch()]);
    }
}

/// Final shards the coordinator has put in place.
fn placed(run: &Path) -> usize {
    std::fs::read_dir(run.join("grasps"))
        .map(|d| d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with("part-")).count())
        .unwrap_or(0)
}

/// The workers that hold a lease now, from the ledger (read-only).
fn holders(run: &Path) -> Vec<String> {
    let out = python_check(
        "import sys, sqlite3\n\
         c = sqlite3.connect('file:' + sys.argv[1] + '/ledger.sqlite?mode=ro', uri=True, timeout=5)\n\
         print(' '.join(r[0] for r in c.execute(\"SELECT worker FROM jobs WHERE state = 'leased'\")))",
        &[run],
    );
    out.split_whitespace().map(str::to_string).collect()
}

/// Waits (at most `limit`) until `cond` holds; false if it never did.
fn wait_for(limit: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    false
}

fn sleep_s(s: f64) {
    std::thread::sleep(Duration::from_secs_f64(s));
}

#[test]
fn a_run_across_four_hosts_survives_cuts_flaps_and_lossy_links_with_the_same_dataset() {
    if !have_nft() {
        return;
    }
    let Some(hosts) = Hosts::create(1 + WORKERS) else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    // The undisturbed run: the same settings in local mode.
    let baseline = dir.path().join("baseline");
    let out = Command::new(bin("hugs"))
        .args(["run", "--objects", "builtin:3", "--max-poses", "1", "--workers", "2", "--optimizers", "1"])
        .args(RUN_SETTINGS)
        .arg("--out")
        .arg(&baseline)
        .output()
        .expect("hugs run");
    assert!(out.status.success(), "baseline: {}", String::from_utf8_lossy(&out.stderr));

    let run = dir.path().join("run");
    let endpoint = format!("tcp/{}:7447", hosts.addr(0));
    let zenoh = dir.path().join("zenoh.json5");
    std::fs::write(&zenoh, ZENOH).expect("zenoh.json5");
    let mut coordinator = Command::new(bin("hugs"));
    coordinator
        .arg("coordinator")
        .arg("--zenoh-config")
        .arg(&zenoh)
        .args(["--listen", &endpoint, "--linger-s", "20", "--progress-s", "5", "--scenes"])
        .arg(baseline.join("scenes.parquet"))
        .arg("--out")
        .arg(&run)
        .args(RUN_SETTINGS)
        .env("RUST_LOG", "info,zenoh=warn");
    let coordinator_log = dir.path().join("coordinator.log");
    let mut coord = hosts.spawn(0, &coordinator, &coordinator_log);
    let mut workers: Vec<Proc> = (1..=WORKERS)
        .map(|i| {
            let mut w = Command::new(bin("hugs-worker"));
            w.arg("--zenoh-config")
                .arg(&zenoh)
                .args(["--connect", &endpoint, "--run-id", RUN, "--worker-id", &format!("host{i}")])
                .args(["--optimizers", "1", "--max-jobs", "1", "--give-up-s", "240"])
                .env("RUST_LOG", "info,zenoh=warn");
            hosts.spawn(i, &w, &dir.path().join(format!("worker{i}.log")))
        })
        .collect();
    assert!(wait_for(Duration::from_secs(120), || placed(&run) >= 1), "no shard was committed");

    // The faults, in order; each lands once the run has moved on since the one before, while
    // jobs are in flight (the run must not be finished yet: then it is too short for the test).
    let mut faults: Vec<String> = Vec::new();
    let mut seen = 0;
    let mut fault = |what: &str| {
        let moved = wait_for(Duration::from_secs(90), || placed(&run) > seen);
        seen = placed(&run);
        assert!(
            moved && seen < JOBS,
            "fault {} ({what}) found {seen} of {JOBS} shards in place",
            faults.len() + 1
        );
        eprintln!("fault {}: {what} ({seen} shards in place)", faults.len() + 1);
        faults.push(what.to_string());
    };
    fault("host1 loses 5 % of its packets");
    hosts.lossy(1, 5);
    // A worker cut off mid-job for longer than its lease: its job goes to the others.
    assert!(
        wait_for(Duration::from_secs(30), || holders(&run).iter().any(|w| w == "host2")),
        "host2 holds no job"
    );
    fault("host2 cut off mid-job for 8 s (job lease 4 s, Zenoh lease 2 s)");
    hosts.cut(2);
    sleep_s(8.0);
    hosts.restore(2);
    fault("the coordinator's host cut off for 1 s (less than a lease)");
    hosts.cut(0);
    sleep_s(1.0);
    hosts.restore(0);
    fault("host3 on a 64 kbit/s link (every message delayed by its size)");
    hosts.slow(3, "64kbit");
    fault("host3 cut off for 6 s (past its leases)");
    hosts.cut(3);
    sleep_s(6.0);
    hosts.restore(3);
    fault("the coordinator's host cut off for 6 s (every worker's session lapses)");
    hosts.cut(0);
    sleep_s(6.0);
    hosts.restore(0);
    for flap in 0..2 {
        fault(&format!("host1 flaps ({})", flap + 1));
        hosts.cut(1);
        sleep_s(0.5);
        hosts.restore(1);
    }
    hosts.clear(1);
    hosts.clear(3);
    fault("the coordinator's host: 10 % loss on a 256 kbit/s link for 4 s");
    hosts.lossy(0, 10);
    hosts.slow(0, "256kbit");
    sleep_s(4.0);
    hosts.clear(0);
    fault("host2 cut off for 2 s");
    hosts.cut(2);
    sleep_s(2.0);
    hosts.restore(2);
    assert!(faults.len() >= 10, "{faults:?}");

    // The run finishes: the coordinator writes the statistics and exits, the workers exit.
    let log = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = coord.0.as_mut().and_then(|c| c.try_wait().expect("wait")) {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "the run did not finish ({} shards in place); coordinator log:\n{}",
            placed(&run),
            log(&coordinator_log)
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(status.success(), "coordinator: {status}\n{}", log(&coordinator_log));
    for (i, w) in workers.iter_mut().enumerate() {
        let child = w.0.as_mut().expect("running");
        let done = wait_for(Duration::from_secs(60), || child.try_wait().ok().flatten().is_some());
        assert!(
            done,
            "worker {} did not exit:\n{}",
            i + 1,
            log(&dir.path().join(format!("worker{}.log", i + 1)))
        );
    }
    let coordinator_text = log(&coordinator_log);
    assert!(
        coordinator_text.contains("back in the queue"),
        "no lease was lost to a fault: the faults did not bite\n{coordinator_text}"
    );

    hugs_e2e::assert_same_dataset(&baseline, &run, ROWS);
    // Every shard is the one the ledger recorded; nothing staged or half-written is left.
    let verdict = python_check(
        "import sys, sqlite3, hashlib, os\n\
         run = sys.argv[1]\n\
         c = sqlite3.connect('file:' + run + '/ledger.sqlite?mode=ro', uri=True)\n\
         rows = c.execute('SELECT job_id, state, shard, sha256 FROM jobs').fetchall()\n\
         bad = [r[0] for r in rows if r[1] != 'committed' or hashlib.sha256(open(os.path.join(run, r[2]), 'rb').read()).hexdigest() != r[3]]\n\
         names = sorted(os.listdir(run + '/grasps'))\n\
         print(len(rows), 'bad', bad, 'files', len(names), 'staging', os.path.exists(run + '/staging'))",
        &[&run],
    );
    assert_eq!(verdict, format!("{JOBS} bad [] files {JOBS} staging False"), "{verdict}");
    drop(workers);
    drop(hosts);
}
