//! What `hugs coordinator` and `hugs run` say about a run they open.

use hugs_coordinator::ledger::{Ledger, Opened};
use hugs_coordinator::setup::PreparedRun;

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
