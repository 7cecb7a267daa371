//! `hugs run`: the whole factory on this machine — the coordinator in this process and N
//! `hugs-worker` processes over Zenoh on loopback — with a progress bar and, at the end, the
//! per-mode table, `<out>/stats/*.parquet` and `<out>/report.md`. Running it again on the same
//! directory resumes; on a finished run it says so.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use hugs_coordinator::setup::{RunSettings, prepare};
use hugs_scene::{CatalogOptions, ObjectSource};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use hugs_coordinator::control::Server;

use crate::args::{RunArgs, out_location};
use crate::report::{committed_stats, finish, report_given_up, report_opened, unfinish};

/// Arguments of `hugs run`.
#[derive(Args, Debug)]
pub struct LocalRunArgs {
    /// Objects: `builtin`, `builtin:N` (the first N built-in objects), a directory of meshes, or
    /// `dgn2k:<DIR>`.
    #[arg(long, default_value = "builtin")]
    pub objects: String,
    /// Stable poses kept per object.
    #[arg(long, default_value_t = 6)]
    pub max_poses: usize,
    /// Worker processes.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Optimizer processes per worker [default: cores / workers, at least 1].
    #[arg(long)]
    pub optimizers: Option<u32>,
    /// Run directory: scenes.parquet, objects/, ledger.sqlite, grasps/, stats/, run.toml,
    /// report.md; or a bucket, `s3://bucket/prefix` (configured by the `AWS_*` environment; the
    /// ledger stays on this host, see --state-dir).
    #[arg(long, default_value = "out/run")]
    pub out: String,
    /// For a run in a bucket: this host's directory for its ledger, catalog and statistics
    /// [default: $XDG_STATE_HOME/hugs/s3/<bucket>/<prefix>, i.e. ~/.local/state/…].
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    #[command(flatten)]
    pub run: RunArgs,
}

/// `<out>/run.toml`: everything that determines the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunToml {
    /// Object source.
    objects: String,
    /// Stable poses per object.
    max_poses: usize,
    /// The run (`optim_config` and `sim_config` as the user gave them at the start).
    run: RunSettings,
    /// The optimizer settings the run uses, every field (as recorded in its ledger; written for
    /// reading, not compared on resume: the ledger checks them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    optim: Option<toml::Table>,
    /// The lift-test settings the run uses, the same way.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sim: Option<toml::Table>,
}

fn worker_exe() -> anyhow::Result<PathBuf> {
    let me = std::env::current_exe().context("locating the hugs executable")?;
    let exe = me.with_file_name("hugs-worker");
    if !exe.is_file() {
        bail!(
            "{} is missing: build both binaries (`cargo build --release --bins`) before `hugs run`",
            exe.display()
        );
    }
    Ok(exe)
}

fn spawn_worker(
    exe: &Path,
    endpoint: &str,
    run_id: &str,
    id: &str,
    optimizers: u32,
    place: &[String],
) -> anyhow::Result<Child> {
    let mut cmd = Command::new(exe);
    cmd.args(["--connect", endpoint, "--run-id", run_id, "--worker-id", id, "--exit-with-parent"])
        .args(["--optimizers", &optimizers.to_string()])
        .args(place)
        // Local mode is plain TCP on loopback: a Zenoh configuration meant for a cluster is not
        // the workers'.
        .env_remove(hugs_control::CONFIG_ENV);
    if std::env::var_os("RUST_LOG").is_none() {
        // Workers say only what goes wrong; the progress bar says the rest.
        cmd.env("RUST_LOG", "warn,zenoh=error,iceoryx2_bb_loggers=error");
    }
    cmd.spawn().with_context(|| format!("starting {}", exe.display()))
}

/// Runs `hugs run`.
pub fn run(args: LocalRunArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.workers >= 1, "--workers must be at least 1");
    anyhow::ensure!(args.max_poses >= 1, "--max-poses must be at least 1");
    let source: ObjectSource = args.objects.parse().map_err(anyhow::Error::msg)?;
    let (out, bucket) = out_location(&args.out, args.state_dir.as_deref())?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let catalog = out.join("scenes.parquet");
    let mut settings = args.run.settings(&catalog, &out)?;
    settings.store = bucket.clone();
    let toml_path = out.join("run.toml");
    let mut wanted = RunToml {
        objects: args.objects.clone(),
        max_poses: args.max_poses,
        run: settings.clone(),
        optim: None,
        sim: None,
    };
    let found: Option<RunToml> = if toml_path.exists() {
        let text = std::fs::read_to_string(&toml_path)?;
        Some(toml::from_str(&text).with_context(|| format!("parsing {}", toml_path.display()))?)
    } else {
        None
    };
    if let Some(found) = &found {
        // The optimizer and lift-test settings are compared by the ledger (`prepare`), which
        // knows what the run recorded and says where they differ; without the flags a resumed
        // run keeps its own.
        let same = |a: &RunToml| RunToml {
            run: RunSettings {
                catalog: PathBuf::new(),
                out: PathBuf::new(),
                optim_config: None,
                sim_config: None,
                ..a.run.clone()
            },
            optim: None,
            sim: None,
            ..a.clone()
        };
        if same(found) != same(&wanted) {
            bail!(
                "{} holds a run with other settings (see {}); resume it with the same arguments or choose another --out",
                args.out,
                toml_path.display()
            );
        }
    }
    if !catalog.exists() {
        let mut opts = CatalogOptions::new(out.join("objects"));
        opts.max_poses = args.max_poses;
        let built = hugs_scene::build_catalog(&source, &opts).context("building the scene catalog")?;
        for s in &built.skipped {
            eprintln!("skipped object {}: {}", s.object, s.reason);
        }
        eprint!("{}", crate::scenes::preparation_report(&built));
        anyhow::ensure!(!built.scenes.is_empty(), "no usable object in {}", args.objects);
        let skipped: Vec<(String, String)> =
            built.skipped.iter().map(|s| (s.object.clone(), s.reason.clone())).collect();
        hugs_dataset::write_catalog_noting(&built.scenes, &skipped, &catalog)?;
    }
    let mut prepared = prepare(&settings)?;
    if let Some(found) = found {
        // A resume without the flags keeps what the user gave at the start.
        wanted.run.optim_config = wanted.run.optim_config.or(found.run.optim_config);
        wanted.run.sim_config = wanted.run.sim_config.or(found.run.sim_config);
    }
    let table = |text: &Option<String>| text.as_deref().map(toml::from_str::<toml::Table>).transpose();
    wanted.optim = table(&prepared.info.optim_config).context("the run's optimizer settings")?;
    wanted.sim = table(&prepared.info.sim_config).context("the run's lift-test settings")?;
    std::fs::write(&toml_path, toml::to_string_pretty(&wanted)?)?;
    let store = prepared.check.store().cloned();
    if let Some(store) = &store {
        store.put_file("run.toml", &toml_path)?;
    }
    prepared.ledger.set_max_leases(args.run.max_leases);
    report_opened(&prepared, &settings.run_id, settings.job_size);
    let total_attempts: u64 =
        prepared.jobs.iter().map(|j| j.scene_ids.len() as u64 * u64::from(j.budget_per_scene)).sum();
    let counts = prepared.ledger.counts()?;
    if counts.done() {
        eprintln!("run {} is already finished ({} jobs); nothing to do", settings.run_id, counts.total());
        let jobs = committed_stats(&prepared.ledger)?;
        return finish(&out, &settings.run_id, &jobs, store.as_ref().map(|s| (s, &prepared.ledger)));
    }

    unfinish(&out, store.as_ref())?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let scenes: usize = prepared.jobs.iter().map(|j| j.scene_ids.len()).sum();
    let config = hugs_control::zenoh_config(std::slice::from_ref(&endpoint), &[])?;
    let (_session, server) = Server::listen(config, prepared, &settings, args.run.lease_s * 1000)?;
    let exe = worker_exe()?;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let optimizers = args.optimizers.unwrap_or((cores / args.workers).max(1) as u32);
    // Workers of a bucket run read it from the bucket, into one cache beside the ledger.
    let place: Vec<String> = match &bucket {
        Some(url) => {
            vec!["--out".into(), url.clone(), "--cache".into(), out.join("cache").display().to_string()]
        }
        None => Vec::new(),
    };
    let mut workers: Vec<(String, Child)> = Vec::new();
    let mut spawned = 0usize;
    for _ in 0..args.workers {
        spawned += 1;
        let id = format!("w{spawned}-{}", std::process::id());
        workers.push((id.clone(), spawn_worker(&exe, &endpoint, &settings.run_id, &id, optimizers, &place)?));
    }
    eprintln!(
        "run {}: coordinator on {endpoint} (plain TCP, loopback only: local mode; `hugs coordinator --zenoh-config` serves a cluster over TLS), {} workers × {optimizers} optimizer(s), output in {}",
        settings.run_id, args.workers, args.out
    );
    let bar = ProgressBar::new(total_attempts);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} attempts, {per_sec}, {msg}, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("{scenes} scenes"));
    let started = Instant::now();
    let mut restarts = 0;
    let st = loop {
        std::thread::sleep(Duration::from_millis(300));
        let st = server.status()?;
        let attempts: u64 = st.stats.iter().map(|s| s.attempts).sum();
        let validated: u64 = st.stats.iter().map(|s| s.validated).sum();
        bar.set_position(attempts);
        bar.set_message(format!(
            "{validated} validated ({:.0} %), jobs {}/{}, {} workers",
            100.0 * validated as f64 / attempts.max(1) as f64,
            st.jobs_committed,
            st.jobs_total,
            st.workers.iter().filter(|w| w.alive).count()
        ));
        if st.finished() {
            break st;
        }
        // A worker that died is replaced; its jobs come back to the queue when its liveliness
        // token disappears.
        for slot in workers.iter_mut() {
            if let Some(status) = slot.1.try_wait()? {
                restarts += 1;
                if restarts > 10 {
                    bar.abandon();
                    bail!("workers keep exiting (last: {} with {status}); see the messages above", slot.0);
                }
                bar.suspend(|| eprintln!("worker {} exited ({status}); starting another", slot.0));
                spawned += 1;
                let id = format!("w{spawned}-{}", std::process::id());
                *slot =
                    (id.clone(), spawn_worker(&exe, &endpoint, &settings.run_id, &id, optimizers, &place)?);
            }
        }
    };
    bar.finish_and_clear();
    // Workers see "finished" on their next claim and exit.
    let deadline = Instant::now() + Duration::from_secs(15);
    for (_, child) in workers.iter_mut() {
        while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(50));
        }
        if matches!(child.try_wait(), Ok(None)) {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
    let ledger = server.stop()?;
    report_given_up(&ledger);
    let attempts: u64 = st.stats.iter().map(|s| s.attempts).sum();
    eprintln!(
        "run {} finished: {} jobs, {attempts} attempts in {:.1} s",
        settings.run_id,
        st.jobs_total,
        started.elapsed().as_secs_f64()
    );
    let jobs = committed_stats(&ledger)?;
    finish(&out, &settings.run_id, &jobs, store.as_ref().map(|s| (s, &ledger)))
}
