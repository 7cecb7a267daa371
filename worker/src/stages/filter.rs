//! The filter stage: the MuJoCo lift test of each optimized grasp.

use std::collections::VecDeque;

use anyhow::Context;
use hugs_schemas::GraspPayload;
use hugs_sim::Filter;

use super::{GraspBatch, Stage, StageKind, TICK, announce};
use crate::ipc::{Inbox, Outbox};

/// Runs the filter stage until shut down: each optimized grasp it receives is lift-tested
/// ([`Filter`]) and sent on to the sink.
pub(super) fn run(stage: Stage<'_>) -> anyhow::Result<()> {
    let Stage { ctx, names, node, bell, parent } = stage;
    hugs_mujoco::route_log_to_tracing();
    let inbox: Inbox<GraspBatch> = Inbox::open(node, &names.optimized())?;
    let out: Outbox<GraspBatch> =
        Outbox::open(node, &names.validated(), &[names.bell("sink"), names.bell("prior")])?;
    let _ready = announce(names, node, StageKind::Filter, 0)?;
    let mut filter = Filter::new(&ctx.hands, ctx.sim.clone());
    let mut queue: VecDeque<(u64, GraspPayload)> = VecDeque::new();
    let hands = ctx.hand_names();
    loop {
        parent.check();
        inbox.drain(|b| queue.extend(b.items().iter().map(|p| (b.job_seq, *p))))?;
        while let Some((seq, p)) = queue.pop_front() {
            let mut p = p;
            if p.outcome == 0 {
                let scene = ctx.scenes.get(p.attempt.scene_index as usize).with_context(|| {
                    format!("scene index {} is not in the catalog", p.attempt.scene_index)
                })?;
                let mut row = p.to_row("", "", "", &scene.scene_id, hands)?;
                if let Some(e) = filter.apply(scene, &mut row) {
                    tracing::warn!(scene = scene.scene_id, "lift test could not be set up: {e}");
                }
                p = GraspPayload::from_row(&row, p.attempt)?;
            }
            out.send(GraspBatch::one(seq, p))?;
            inbox.drain(|b| queue.extend(b.items().iter().map(|p| (b.job_seq, *p))))?;
        }
        bell.wait(TICK)?;
    }
}
