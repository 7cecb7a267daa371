//! Peak memory of `hugs coordinator` holding a 157K-scene catalog (the paper's dataset size):
//! the built-in catalog replicated to 157,000 scenes, 19,625 jobs of 8 in the ledger, the control
//! plane answering claims. Reads the process's VmHWM (peak resident set) from /proc.
//!
//! `cargo bench -p hugs-coordinator --bench coordinator_memory` (needs the release `hugs` binary:
//! `cargo build --release --bins`).

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hugs_control::{ControlClient, zenoh_config};
use hugs_scene::{CatalogOptions, ObjectSource};
use hugs_schemas::ClaimReply;
use zenoh::Wait;

const SCENES: usize = 157_000;

fn vm_hwm_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()
}

fn main() -> anyhow::Result<()> {
    if std::env::args().any(|a| a == "--test" || a == "--list") {
        return Ok(());
    }
    let exe = std::env::current_exe()?;
    let hugs: PathBuf = exe.parent().and_then(|d| d.parent()).map(|d| d.join("hugs")).expect("target dir");
    anyhow::ensure!(hugs.is_file(), "{} missing: cargo build --release --bins", hugs.display());
    let dir = tempfile::tempdir()?;
    let built = hugs_scene::build_catalog(
        &"builtin".parse::<ObjectSource>().map_err(anyhow::Error::msg)?,
        &CatalogOptions::new(dir.path().join("objects")),
    )?;
    let base = built.scenes;
    let scenes: Vec<_> = (0..SCENES)
        .map(|i| {
            let mut s = base[i % base.len()].clone();
            s.scene_id = format!("{}-r{}", s.scene_id, i / base.len());
            s
        })
        .collect();
    let catalog = dir.path().join("scenes.parquet");
    hugs_dataset::write_catalog(&scenes, &catalog)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let t0 = Instant::now();
    let mut child = Command::new(&hugs)
        .arg("coordinator")
        .arg("--scenes")
        .arg(&catalog)
        .arg("--out")
        .arg(dir.path().join("run"))
        .args(["--listen", &endpoint, "--job-size", "8"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let session = zenoh::open(zenoh_config(&[], std::slice::from_ref(&endpoint))?)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let client = ControlClient::new(session, "hugs", Duration::from_secs(5));
    let status = loop {
        if let Ok(s) = client.status() {
            break s;
        }
        anyhow::ensure!(t0.elapsed() < Duration::from_secs(300), "the coordinator never answered");
        std::thread::sleep(Duration::from_millis(200));
    };
    let ready_s = t0.elapsed().as_secs_f64();
    let mut claimed = 0;
    for i in 0..200 {
        if let Ok(ClaimReply::Job { .. }) = client.claim(&format!("bench-{}", i % 4)) {
            claimed += 1;
        }
    }
    let _ = client.status()?;
    let hwm = vm_hwm_kib(child.id()).unwrap_or(0);
    let _ = child.kill();
    let _ = child.wait();
    println!(
        "coordinator with {SCENES} scenes in {} jobs: ready in {ready_s:.1} s, {claimed} claims served, peak RSS {:.1} MiB (target < 500 MiB)",
        status.jobs_total,
        hwm as f64 / 1024.0
    );
    Ok(())
}
