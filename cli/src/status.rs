//! `hugs status`: a run's progress, asked of its coordinator over the control plane — jobs by
//! state, attempts and validated grasps per mode, the recent rate and ETA, and the workers with
//! their last contact. `--watch` redraws it until the run is finished; `--json` prints the
//! coordinator's reply. `hugs coordinator` and `hugs run` print the same summary line.

use std::fmt::Write as _;
use std::io::IsTerminal as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use hugs_control::{ClientError, ControlClient, now_ms};
use hugs_schemas::{ContactMode, StatusReply};
use zenoh::Wait;

/// Arguments of `hugs status`.
#[derive(Args, Debug)]
pub struct StatusArgs {
    /// Zenoh endpoint of the coordinator, e.g. `tcp/10.0.0.1:7447` or `tls/coord01:7447`
    /// (repeatable; replaces the endpoints of the configuration file).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh configuration file, e.g. the `worker.json5` of `hugs secrets init` [default: the file
    /// `ZENOH_CONFIG` names, else plain TCP].
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Run id.
    #[arg(long, default_value = "hugs")]
    pub run_id: String,
    /// Print the coordinator's reply as JSON (one line per reading with --watch).
    #[arg(long)]
    pub json: bool,
    /// Redraw every SECONDS (default 5) until the run is finished.
    #[arg(long, value_name = "SECONDS", num_args = 0..=1, default_missing_value = "5")]
    pub watch: Option<u64>,
    /// Seconds to wait for the coordinator's answer.
    #[arg(long, default_value_t = 15)]
    pub timeout_s: u64,
}

/// Runs `hugs status`.
pub fn run(args: StatusArgs) -> anyhow::Result<()> {
    hugs_control::check_run_id(&args.run_id).map_err(anyhow::Error::msg)?;
    let config = hugs_control::load_config(args.zenoh_config.as_deref(), &[], &args.connect)?;
    let endpoints = hugs_control::endpoints(&config, "connect");
    anyhow::ensure!(
        !endpoints.is_empty(),
        "no coordinator to ask: give --connect <endpoint> (e.g. tcp/10.0.0.1:7447) or a --zenoh-config that names one"
    );
    let session = zenoh::open(config).wait().map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let client = ControlClient::new(session.clone(), &args.run_id, Duration::from_secs(5));
    let timeout = Duration::from_secs(args.timeout_s);
    let terminal = std::io::stdout().is_terminal();
    loop {
        let st = ask(&client, timeout).with_context(|| {
            format!("no status from the coordinator of run {} at {}", args.run_id, endpoints.join(", "))
        })?;
        if args.json {
            println!("{}", serde_json::to_string(&st)?);
        } else {
            if args.watch.is_some() && terminal {
                // Clear the screen and go home: a redraw, not a scroll.
                print!("\x1b[2J\x1b[H");
            }
            print!("{}", render(&st, now_ms()));
        }
        match args.watch {
            Some(every) if !st.finished() => {
                if !args.json && !terminal {
                    println!();
                }
                std::thread::sleep(Duration::from_secs(every.max(1)));
            }
            _ => return Ok(()),
        }
    }
}

/// The status, retried until `timeout`: a fresh session needs a moment to find its coordinator.
fn ask(client: &ControlClient, timeout: Duration) -> anyhow::Result<StatusReply> {
    let start = Instant::now();
    loop {
        match client.status() {
            Ok(st) => return Ok(st),
            Err(e @ (ClientError::Refused { .. } | ClientError::Reply { .. })) => return Err(e.into()),
            Err(e) if start.elapsed() >= timeout => return Err(e.into()),
            Err(_) => std::thread::sleep(Duration::from_millis(250)),
        }
    }
}

/// One line: validated, attempts, jobs, rate and ETA (the progress line of `hugs coordinator`).
pub fn summary(st: &StatusReply) -> String {
    let attempts: u64 = st.stats.iter().map(|s| s.attempts).sum();
    let validated: u64 = st.stats.iter().map(|s| s.validated).sum();
    let alive = st.workers.iter().filter(|w| w.alive).count();
    format!(
        "{attempts}/{} attempts, {validated} validated ({:.0} %), jobs {}/{} committed, {} leased, {} given up; {alive} workers; {:.1} attempts/s; ETA {}",
        st.attempts_budgeted,
        100.0 * validated as f64 / attempts.max(1) as f64,
        st.jobs_committed,
        st.jobs_total,
        st.jobs_leased,
        st.jobs_given_up,
        st.attempts_per_s,
        eta(st)
    )
}

fn eta(st: &StatusReply) -> String {
    if st.finished() {
        return "done".into();
    }
    match st.eta_s() {
        Some(s) => duration(s),
        None => "unknown (no commits yet)".into(),
    }
}

/// `3 h 05 min`, `4 min 10 s`, `12 s`.
fn duration(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{} h {:02} min", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{} min {:02} s", s / 60, s % 60)
    } else {
        format!("{s} s")
    }
}

/// The status as `hugs status` prints it, ages measured from `now` (Unix ms).
pub fn render(st: &StatusReply, now: u64) -> String {
    let mut s = String::new();
    let attempts: u64 = st.stats.iter().map(|r| r.attempts).sum();
    let validated: u64 = st.stats.iter().map(|r| r.validated).sum();
    let _ = writeln!(
        s,
        "run {}: {}  (coordinator serving for {})",
        st.run_id,
        if st.finished() { "finished" } else { "running" },
        duration(now.saturating_sub(st.serving_since_unix_ms) as f64 / 1000.0)
    );
    let _ = writeln!(
        s,
        "jobs      {} total: {} committed, {} leased, {} pending, {} given up",
        st.jobs_total, st.jobs_committed, st.jobs_leased, st.jobs_pending, st.jobs_given_up
    );
    let _ = writeln!(
        s,
        "attempts  {attempts} of {} ({:.1} %), {validated} validated; {:.2} attempts/s over the last {}; ETA {}",
        st.attempts_budgeted,
        100.0 * attempts as f64 / st.attempts_budgeted.max(1) as f64,
        st.attempts_per_s,
        duration(st.rate_window_s),
        eta(st)
    );
    let _ = writeln!(
        s,
        "\n{:<14}{:>10}{:>11}{:>11}{:>9}",
        "mode", "attempts", "converged", "validated", "success"
    );
    for mode in ContactMode::ALL {
        let rows: Vec<_> = st.stats.iter().filter(|r| r.mode == mode).collect();
        if rows.is_empty() {
            continue;
        }
        let (a, c, v) = rows
            .iter()
            .fold((0u64, 0u64, 0u64), |(a, c, v), r| (a + r.attempts, c + r.converged, v + r.validated));
        let _ = writeln!(
            s,
            "{:<14}{a:>10}{c:>11}{v:>11}{:>8.1}%",
            mode.name(),
            100.0 * v as f64 / a.max(1) as f64
        );
    }
    let alive = st.workers.iter().filter(|w| w.alive).count();
    let _ = writeln!(s, "\nworkers   {alive} alive of {} known", st.workers.len());
    for w in &st.workers {
        let seen = if w.last_seen_unix_ms == 0 {
            "not heard from yet".to_string()
        } else {
            format!("last heard {} ago", duration(now.saturating_sub(w.last_seen_unix_ms) as f64 / 1000.0))
        };
        let _ = writeln!(
            s,
            "  {:<32} {:<6} {} job(s)  {seen}",
            w.worker_id,
            if w.alive { "alive" } else { "gone" },
            w.jobs_held
        );
    }
    s
}
