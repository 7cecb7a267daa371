//! The sink stage: each job's rows, once complete, written to its shard.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::time::Instant;

use anyhow::Context;
use hugs_schemas::{GraspPayload, GraspRow, JobDone, JobTicket, TicketKind};

use super::prior::planned_count;
use super::{GraspBatch, Stage, StageKind, TICK, WINDOW, announce};
use crate::context::RunContext;
use crate::ipc::{Inbox, Outbox};

struct SinkJob {
    ticket: JobTicket,
    /// The job's planned attempts (what the prior plans for the ticket).
    expected: usize,
    items: BTreeMap<(u32, u32), GraspPayload>,
    started: Instant,
}

/// Runs the sink stage until shut down: it gathers each job's rows and, once the job is
/// complete, writes its shard and tells the supervisor.
pub(super) fn run(stage: Stage<'_>) -> anyhow::Result<()> {
    let Stage { ctx, names, node, bell, parent } = stage;
    let tickets: Inbox<JobTicket> = Inbox::open(node, &names.tickets())?;
    let inbox: Inbox<GraspBatch> = Inbox::open(node, &names.validated())?;
    let done: Outbox<JobDone> = Outbox::open(node, &names.done(), &[names.bell("supervisor")])?;
    let _ready = announce(names, node, StageKind::Sink, 0)?;
    let mut jobs: HashMap<u64, SinkJob> = HashMap::new();
    // Jobs written or cancelled: late duplicates of their rows are dropped.
    let mut closed: HashSet<u64> = HashSet::new();
    // Results that arrived before their ticket was read.
    let mut early: Vec<(u64, GraspPayload)> = Vec::new();
    loop {
        parent.check();
        let mut fresh = Vec::new();
        let mut empty = Vec::new();
        tickets.drain(|t| fresh.push(*t))?;
        for t in fresh {
            match t.kind() {
                Some(TicketKind::Start) if closed.contains(&t.job_seq) => {}
                Some(TicketKind::Start) => match jobs.get_mut(&t.job_seq) {
                    // A restart of the job: keep what arrived (rows are deterministic).
                    Some(j) => j.ticket.generation = j.ticket.generation.max(t.generation),
                    None => {
                        let expected = planned_count(ctx, &t)?;
                        let job =
                            SinkJob { ticket: t, expected, items: BTreeMap::new(), started: Instant::now() };
                        jobs.insert(t.job_seq, job);
                        if expected == 0 {
                            // The prior gave this job's scenes nothing: an empty shard.
                            empty.push(t.job_seq);
                        }
                    }
                },
                Some(TicketKind::Cancel) => {
                    jobs.remove(&t.job_seq);
                    closed.insert(t.job_seq);
                }
                Some(TicketKind::Shutdown) => return Ok(()),
                None => {}
            }
        }
        let mut arrived = std::mem::take(&mut early);
        inbox.drain(|b| arrived.extend(b.items().iter().map(|p| (b.job_seq, *p))))?;
        let mut complete = empty;
        for (seq, p) in arrived {
            match jobs.get_mut(&seq) {
                Some(j) => {
                    j.items.insert((p.attempt.scene_index, p.attempt.attempt_index), p);
                    if j.items.len() >= j.expected && !complete.contains(&seq) {
                        complete.push(seq);
                    }
                }
                None if closed.contains(&seq) => {}
                None if early.len() < 4 * WINDOW => early.push((seq, p)),
                None => tracing::warn!(job_seq = seq, "rows of an unknown job dropped"),
            }
        }
        for seq in complete {
            let Some(job) = jobs.remove(&seq) else { continue };
            closed.insert(seq);
            let report = match write_shard(ctx, &job) {
                Ok(rows) => {
                    tracing::info!(
                        job = job.ticket.job_id(),
                        rows,
                        seconds = format!("{:.1}", job.started.elapsed().as_secs_f64()),
                        "shard written"
                    );
                    JobDone::new(seq, job.ticket.generation, rows, None)
                }
                Err(e) => {
                    tracing::error!(job = job.ticket.job_id(), "shard not written: {e:#}");
                    JobDone::new(seq, job.ticket.generation, 0, Some(&format!("{e:#}")))
                }
            };
            done.send(report)?;
        }
        bell.wait(TICK)?;
    }
}

/// Writes a complete job's rows, in (scene, attempt) order, to its shard: a temporary name,
/// fsync, rename, fsync of the directory; with the CPU seconds it took to make the rows and encode
/// them in the footer. Returns the rows written.
fn write_shard(ctx: &RunContext, job: &SinkJob) -> anyhow::Result<u64> {
    let cpu = hugs_schemas::thread_cpu_seconds();
    let job_id = job.ticket.job_id();
    let hands = ctx.hand_names();
    let order: HashMap<u32, usize> = job.ticket.scenes().iter().enumerate().map(|(i, &s)| (s, i)).collect();
    let mut items: Vec<&GraspPayload> = job.items.values().collect();
    items.sort_by_key(|p| {
        (order.get(&p.attempt.scene_index).copied().unwrap_or(usize::MAX), p.attempt.attempt_index)
    });
    let rows: Vec<GraspRow> = items
        .iter()
        .map(|p| {
            let scene = ctx
                .scenes
                .get(p.attempt.scene_index as usize)
                .with_context(|| format!("scene index {}", p.attempt.scene_index))?;
            Ok(p.to_row(&ctx.info.run_id, &job_id, &ctx.worker_id, &scene.scene_id, hands)?)
        })
        .collect::<anyhow::Result<_>>()?;
    let scenes = job.ticket.scenes().iter().filter_map(|&s| ctx.scenes.get(s as usize).cloned()).collect();
    let lease = hugs_schemas::LeaseId(job.ticket.lease);
    let path = ctx.out_dir.join(hugs_dataset::RunDir::staging_rel(&job_id, &lease));
    hugs_dataset::write_shard(&path, &rows, &ctx.shard_meta(scenes), || {
        hugs_schemas::thread_cpu_seconds() - cpu
    })
    .with_context(|| format!("writing {}", path.display()))?;
    Ok(rows.len() as u64)
}
