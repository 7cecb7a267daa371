//! The optimizer stage: force-closure optimization of each attempt it is handed.

use std::collections::VecDeque;
use std::sync::Arc;

use anyhow::Context;
use hugs_hand::pose_from_xyzq;
use hugs_optim::{AttemptKey, Energy, SceneGeometry, optimize_attempt_from};
use hugs_schemas::{
    AttemptSeed, ContactMode, FailureReason, GraspPayload, GraspRow, PriorMethod, Real, hand_column,
};
use nalgebra::Isometry3;

use super::{AttemptBatch, GraspBatch, Lru, Stage, StageKind, TICK, announce};
use crate::context::RunContext;
use crate::ipc::{Inbox, Outbox};

/// A grasp row for an attempt the optimizer could not run (its input is unusable): it is
/// recorded as failed with `invalid-input`, so that the dataset still holds one row per attempt.
fn invalid_row(ctx: &RunContext, a: &AttemptSeed, scene_id: &str, mode: ContactMode) -> GraspRow {
    let prior = PriorMethod::from_id(a.prior_id).unwrap_or(PriorMethod::HeurMulti);
    let mut row = GraspRow::new(
        "",
        "",
        "",
        scene_id,
        a.attempt_index,
        a.seed,
        &hand_column(ctx.hand_names(), mode),
        mode,
        prior,
    );
    row.simulated = true;
    row.success = Some(false);
    row.failure_reason = Some(FailureReason::InvalidInput);
    row
}

/// Failpoint for tests and drills: an optimizer stage that is handed an attempt of the scene this
/// environment variable names aborts (SIGABRT), as a stage that crashes on a poison input would.
pub const FAILPOINT_ABORT_SCENE: &str = "HUGS_FAILPOINT_ABORT_SCENE";

/// Runs optimizer stage `index` until shut down: each attempt it receives is optimized and
/// sent on to the filter.
pub(super) fn run(stage: Stage<'_>, index: u32) -> anyhow::Result<()> {
    let Stage { ctx, names, node, bell, parent } = stage;
    let inbox: Inbox<AttemptBatch> = Inbox::open(node, &names.attempts(index))?;
    let out: Outbox<GraspBatch> =
        Outbox::open(node, &names.optimized(), &[names.bell("filter"), names.bell("prior")])?;
    let _ready = announce(names, node, StageKind::Optimize, index)?;
    let mut geometry: Lru<u32, Result<Arc<SceneGeometry>, String>> = Lru::new(4);
    let mut energy = Energy::new(&ctx.optim);
    let mut queue: VecDeque<(u64, AttemptSeed)> = VecDeque::new();
    let abort_on = std::env::var(FAILPOINT_ABORT_SCENE).ok();
    loop {
        parent.check();
        inbox.drain(|b| queue.extend(b.items().iter().map(|a| (b.job_seq, *a))))?;
        while let Some((seq, a)) = queue.pop_front() {
            let scene = ctx
                .scenes
                .get(a.scene_index as usize)
                .with_context(|| format!("scene index {} is not in the catalog", a.scene_index))?;
            if abort_on.as_deref() == Some(scene.scene_id.as_str()) {
                tracing::error!(scene = scene.scene_id, "{FAILPOINT_ABORT_SCENE} names this scene: aborting");
                std::process::abort();
            }
            let mode =
                ContactMode::from_id(a.mode_id).with_context(|| format!("unknown mode id {}", a.mode_id))?;
            let geo = geometry
                .get_or_try(a.scene_index, || {
                    Ok::<_, anyhow::Error>(
                        SceneGeometry::from_scene(scene, &ctx.optim.grid)
                            .map(Arc::new)
                            .map_err(|e| e.to_string()),
                    )
                })?
                .clone();
            let row = match geo {
                Err(e) => {
                    tracing::warn!(scene = scene.scene_id, "scene geometry failed: {e}");
                    invalid_row(ctx, &a, &scene.scene_id, mode)
                }
                Ok(geo) => {
                    let hands = ctx.hands(mode)?;
                    let key = AttemptKey {
                        run_seed: ctx.info.run_seed,
                        scene_id: scene.scene_id.clone(),
                        attempt: a.attempt_index,
                    };
                    let given: Option<Vec<Isometry3<Real>>> = (a.wrist_given == 1).then(|| {
                        a.wrist[..if mode.is_bimanual() { 2 } else { 1 }].iter().map(pose_from_xyzq).collect()
                    });
                    match optimize_attempt_from(
                        hands,
                        mode,
                        &geo,
                        &ctx.optim,
                        &key,
                        &mut energy,
                        given.as_deref(),
                    ) {
                        Ok(attempt) => attempt.row,
                        Err(e) => {
                            tracing::warn!(
                                scene = scene.scene_id,
                                attempt = a.attempt_index,
                                "optimization failed: {e}"
                            );
                            invalid_row(ctx, &a, &scene.scene_id, mode)
                        }
                    }
                }
            };
            let mut row = row;
            row.prior_method = PriorMethod::from_id(a.prior_id).unwrap_or(row.prior_method);
            let payload = GraspPayload::from_row(&row, a)?;
            out.send(GraspBatch::one(seq, payload))?;
            // New attempts may have arrived meanwhile; they join the queue.
            inbox.drain(|b| queue.extend(b.items().iter().map(|a| (b.job_seq, *a))))?;
        }
        bell.wait(TICK)?;
    }
}
