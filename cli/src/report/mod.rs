//! What `hugs coordinator` and `hugs run` say about a run they open and write when it is finished.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context as _;
use hugs_coordinator::ledger::{Ledger, Opened};
use hugs_coordinator::setup::PreparedRun;
use hugs_dataset::{RunDir, Store, aggregate, write_stats};
use hugs_schemas::{ContactMode, StatsRow};

pub mod page;
pub(crate) mod plots;

/// Reports how a run was opened.
pub fn report_opened(run: &PreparedRun, run_id: &str, job_size: usize) {
    match run.opened {
        Opened::Fresh { jobs } => eprintln!("run {run_id}: {jobs} jobs of up to {job_size} scenes"),
        Opened::Resumed { committed, requeued } => {
            eprintln!("run {run_id}: resumed, {committed} jobs committed, {requeued} leases requeued")
        }
    }
    for note in &run.notes {
        eprintln!("run {run_id}: {note}");
    }
    for job in &run.redone {
        eprintln!("job {job}: its shard is missing or changed; the job goes back in the queue");
    }
    report_given_up(&run.ledger);
}

/// Says which jobs are given up (leased `--max-leases` times without a commit), if any.
pub fn report_given_up(ledger: &Ledger) {
    let given_up = match ledger.given_up() {
        Ok(g) => g,
        Err(e) => {
            eprintln!("could not list the given-up jobs: {e}");
            return;
        }
    };
    if given_up.is_empty() {
        return;
    }
    let names: Vec<String> = given_up.iter().take(10).map(|(j, n)| format!("{j} ({n} leases)")).collect();
    eprintln!(
        "{} job(s) given up after {} leases without a commit, their scenes left out: {}{}; \
         their stages kept crashing on the workers that ran them (see their logs); rerun with a higher --max-leases to try again",
        given_up.len(),
        ledger.max_leases(),
        names.join(", "),
        if given_up.len() > 10 { ", …" } else { "" }
    );
}

/// The statistics of every committed job, as the ledger recorded them (what [`finish`] writes).
pub fn committed_stats(ledger: &Ledger) -> anyhow::Result<Vec<StatsRow>> {
    Ok(ledger.committed()?.into_iter().flat_map(|j| j.record.stats).collect())
}

/// Marks the run in `out` (and its bucket) as not finished, as a run that starts serving does.
pub fn unfinish(out: &Path, store: Option<&Store>) -> anyhow::Result<()> {
    RunDir::new(out).set_finished(false)?;
    if let Some(store) = store {
        store.delete(hugs_dataset::FINISHED)?;
    }
    Ok(())
}

/// Writes `stats/jobs.parquet`, `stats/summary.parquet` and `report.md`, and prints the table.
/// Staged shards left by workers that lost their leases are removed. For a run in a bucket
/// (`store`), they are written in its local directory `out` and uploaded with a copy of the
/// ledger ([`hugs_coordinator::bucket::upload_finished`]).
pub fn finish(
    out: &Path,
    run_id: &str,
    jobs: &[StatsRow],
    bucket: Option<(&Store, &Ledger)>,
) -> anyhow::Result<()> {
    RunDir::new(out).clear_staging()?;
    let summary = aggregate(run_id, jobs);
    write_stats(&out.join("stats/jobs.parquet"), jobs)?;
    write_stats(&out.join("stats/summary.parquet"), &summary)?;
    let table = table(&summary);
    let cpu = cpu_table(&summary);
    std::fs::write(
        out.join("report.md"),
        format!(
            "# Run {run_id}\n\nLift-test success per contact mode and half-diagonal (from `stats/summary.parquet`).\n\n```\n{table}```\n\n\
             CPU seconds per attempt in each stage and per validated grasp (the stages' own threads, from the \
             same file).\n\n```\n{cpu}```\n"
        ),
    )?;
    let place = match bucket {
        Some((store, ledger)) => {
            hugs_coordinator::bucket::upload_finished(store, out, ledger)
                .with_context(|| format!("uploading the finished run's files to {}", store.url()))?;
            store.url().to_string()
        }
        None => {
            RunDir::new(out).set_finished(true)?;
            out.display().to_string()
        }
    };
    print!("{table}");
    let (att, val, cpu_s) = cpu_totals(summary.iter());
    if att > 0 {
        println!(
            "CPU: {:.3} s per attempt, {} per validated grasp (report.md: per stage and mode)",
            cpu_s / att as f64,
            if val > 0 { format!("{:.3} s", cpu_s / val as f64) } else { "-".into() }
        );
    }
    println!("grasps: {place}/grasps/part-*.parquet, statistics: {place}/stats/, settings: {place}/run.toml");
    if bucket.is_none() {
        println!("plots: hugs report {place} --out {place}/report");
    }
    Ok(())
}

/// The per-mode table: budget, attempts, converged, validated, success rate, and the success
/// rate per scale bin.
pub fn table(summary: &[StatsRow]) -> String {
    let mut bins: Vec<i64> = summary.iter().map(|s| (s.scale_bin_m * 1000.0).round() as i64).collect();
    bins.sort_unstable();
    bins.dedup();
    let mut s = String::new();
    let _ = write!(
        s,
        "{:<14}{:>8}{:>10}{:>11}{:>11}{:>9}  success by half-diagonal (cm):",
        "mode", "budget", "attempts", "converged", "validated", "success"
    );
    for b in &bins {
        let _ = write!(s, "{:>6}", format!("{:.0}", *b as f64 / 10.0));
    }
    s.push('\n');
    for mode in ContactMode::ALL {
        let rows: Vec<&StatsRow> = summary.iter().filter(|r| r.mode == mode).collect();
        if rows.is_empty() {
            continue;
        }
        let sum = |f: fn(&StatsRow) -> u64| rows.iter().map(|r| f(r)).sum::<u64>();
        let (att, val) = (sum(|r| r.attempts), sum(|r| r.validated));
        let _ = write!(
            s,
            "{:<14}{:>8}{:>10}{:>11}{:>11}{:>8.1}%{:32}",
            mode.name(),
            sum(|r| r.budget),
            att,
            sum(|r| r.converged),
            val,
            100.0 * val as f64 / att.max(1) as f64,
            ""
        );
        for b in &bins {
            let cell: Vec<&&StatsRow> =
                rows.iter().filter(|r| (r.scale_bin_m * 1000.0).round() as i64 == *b).collect();
            let a: u64 = cell.iter().map(|r| r.attempts).sum();
            let v: u64 = cell.iter().map(|r| r.validated).sum();
            if a == 0 {
                let _ = write!(s, "{:>6}", "-");
            } else {
                let _ = write!(s, "{:>5.0}%", 100.0 * v as f64 / a as f64);
            }
        }
        s.push('\n');
    }
    let (att, val): (u64, u64) =
        (summary.iter().map(|r| r.attempts).sum(), summary.iter().map(|r| r.validated).sum());
    let _ = writeln!(
        s,
        "{:<14}{:>8}{:>10}{:>11}{:>11}{:>8.1}%",
        "all",
        summary.iter().map(|r| r.budget).sum::<u64>(),
        att,
        summary.iter().map(|r| r.converged).sum::<u64>(),
        val,
        100.0 * val as f64 / att.max(1) as f64
    );
    s
}

/// Attempts, validated grasps and CPU seconds over all stages of `rows`.
fn cpu_totals<'a>(rows: impl Iterator<Item = &'a StatsRow>) -> (u64, u64, f64) {
    rows.fold((0, 0, 0.0), |(a, v, c), r| (a + r.attempts, v + r.validated, c + r.cpu_s()))
}

/// The paper's dataset: 157,000 scenes with 40 attempts each.
const PAPER_ATTEMPTS: f64 = 157_000.0 * 40.0;

/// The per-mode CPU table: seconds per attempt in each stage (prior, optimizer, lift test, sink)
/// and in all, seconds per validated grasp, and what the paper's 157K scenes × 40 attempts would
/// cost at this run's rate.
pub fn cpu_table(summary: &[StatsRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<14}{:>10}{:>11}{:>9}{:>10}{:>9}{:>9}{:>9}{:>13}",
        "mode", "attempts", "validated", "prior", "optimize", "filter", "sink", "all", "per grasp"
    );
    let mut line = |name: &str, rows: &[&StatsRow]| {
        let (att, val, cpu) = cpu_totals(rows.iter().copied());
        if att == 0 {
            return;
        }
        let per = |f: fn(&StatsRow) -> f64| rows.iter().map(|r| f(r)).sum::<f64>() / att as f64;
        let all = cpu / att as f64;
        let grasp = if val > 0 { format!("{:.3}", cpu / val as f64) } else { "-".into() };
        let _ = writeln!(
            s,
            "{:<14}{:>10}{:>11}{:>9.4}{:>10.3}{:>9.3}{:>9.4}{:>9.3}{:>13}",
            name,
            att,
            val,
            per(|r| r.prior_cpu_s),
            per(|r| r.optimize_cpu_s),
            per(|r| r.filter_cpu_s),
            per(|r| r.sink_cpu_s),
            all,
            grasp
        );
    };
    for mode in ContactMode::ALL {
        let rows: Vec<&StatsRow> = summary.iter().filter(|r| r.mode == mode).collect();
        line(mode.name(), &rows);
    }
    let all: Vec<&StatsRow> = summary.iter().collect();
    line("all", &all);
    let (att, _, cpu) = cpu_totals(summary.iter());
    if att > 0 {
        let _ = writeln!(
            s,
            "\nAt this run's {:.3} CPU-s per attempt (its mix of modes and scales), the paper's 157,000 scenes \
             × 40 attempts would take {:.0} core-hours.",
            cpu / att as f64,
            PAPER_ATTEMPTS * cpu / att as f64 / 3600.0
        );
    }
    s
}
