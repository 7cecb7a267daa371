//! The prior stage: each job's attempts, planned by a baseline or the learned prior, handed to
//! the optimizers under credit-based flow control.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::Arc;

use anyhow::Context;
use hugs_hand::pose_to_xyzq;
use hugs_optim::AttemptKey;
use hugs_prior::allocate;
use hugs_schemas::{AttemptSeed, ContactMode, JobTicket, PriorMethod, Real, SceneRow, TicketKind};
use nalgebra::Isometry3;

use super::{
    AttemptBatch, AttemptId, GraspBatch, Lru, PER_OPTIMIZER, Stage, StageKind, TICK, WINDOW, announce,
    attempt_id,
};
use crate::context::RunContext;
use crate::ipc::{Inbox, Outbox};

/// The attempts of a job's scenes as a heuristic prior plans them (learned priors go through
/// [`Planner`]).
pub fn plan_attempts(ctx: &RunContext, t: &JobTicket) -> anyhow::Result<Vec<AttemptSeed>> {
    let prior = ticket_prior(ctx, t)?;
    let mut out = Vec::with_capacity(t.attempts() as usize);
    for &si in t.scenes() {
        let cpu = hugs_schemas::thread_cpu_seconds();
        let scene = scene_of(ctx, si)?;
        // The heuristic priors give each selected mode an equal share of the whole budget: no cap.
        let split =
            ctx.baseline.budget(scene.half_diagonal, &t.modes(), t.budget_per_scene, t.budget_per_scene)?;
        push_attempts(ctx, &mut out, si, prior, cpu, unguided(&split));
    }
    Ok(out)
}

/// A budget per mode as attempts without given wrists (the optimizer initializes them).
fn unguided(
    split: &[(ContactMode, u32)],
) -> impl Iterator<Item = (ContactMode, Option<Vec<Isometry3<Real>>>)> + '_ {
    split.iter().flat_map(|&(m, n)| std::iter::repeat_n((m, None), n as usize))
}

/// How many attempts the prior plans for a job (what its shard must hold), without running a
/// learned prior: those give every scene exactly its budget.
pub fn planned_count(ctx: &RunContext, t: &JobTicket) -> anyhow::Result<usize> {
    if ticket_prior(ctx, t)?.is_learned() {
        Ok(t.scenes().len() * t.budget_per_scene as usize)
    } else {
        Ok(plan_attempts(ctx, t)?.len())
    }
}

fn ticket_prior(ctx: &RunContext, t: &JobTicket) -> anyhow::Result<PriorMethod> {
    let prior = PriorMethod::from_id(t.prior_id as u8).context("ticket names no known prior")?;
    anyhow::ensure!(prior == ctx.baseline.method, "ticket prior {} is not the run's", prior.name());
    Ok(prior)
}

fn scene_of(ctx: &RunContext, si: u32) -> anyhow::Result<&SceneRow> {
    ctx.scenes.get(si as usize).with_context(|| format!("scene index {si} is not in the catalog"))
}

/// Appends a scene's attempts, numbered from 0 in the order given; `Some(bases)` are the given
/// initial base poses. The thread's CPU time since `cpu_start` (the scene's planning) is shared
/// evenly by the attempts.
fn push_attempts(
    ctx: &RunContext,
    out: &mut Vec<AttemptSeed>,
    si: u32,
    prior: PriorMethod,
    cpu_start: Real,
    attempts: impl Iterator<Item = (ContactMode, Option<Vec<Isometry3<Real>>>)>,
) {
    let scene_id = &ctx.scenes[si as usize].scene_id;
    let attempts: Vec<_> = attempts.collect();
    let cpu = (hugs_schemas::thread_cpu_seconds() - cpu_start).max(0.0) / attempts.len().max(1) as Real;
    for (attempt, (mode, bases)) in attempts.into_iter().enumerate() {
        let key =
            AttemptKey { run_seed: ctx.info.run_seed, scene_id: scene_id.clone(), attempt: attempt as u32 };
        let mut wrist = [[0.0; 7]; 2];
        if let Some(b) = &bases {
            for (h, pose) in b.iter().take(2).enumerate() {
                wrist[h] = pose_to_xyzq(pose);
            }
        }
        out.push(AttemptSeed {
            scene_index: si,
            attempt_index: attempt as u32,
            mode_id: mode.id(),
            prior_id: prior.id(),
            wrist_given: u8::from(bases.is_some()),
            _pad: [0; 5],
            seed: key.seed(),
            wrist,
            prior_cpu_s: cpu,
        });
    }
}

/// Plans jobs' attempts in the prior stage: the heuristic priors, or the learned prior (loaded
/// once) with the scenes' meshes cached.
pub struct Planner {
    learned: Option<hugs_prior::learned::LearnedPrior>,
    meshes: Lru<String, Result<Arc<hugs_scene::Solid>, String>>,
}

impl Planner {
    /// Loads the run's learned prior when it names one.
    pub fn new(ctx: &RunContext) -> anyhow::Result<Planner> {
        let learned = if ctx.info.prior.is_learned() {
            let dir = ctx.prior_dir()?;
            let p = hugs_prior::learned::LearnedPrior::load(&dir)
                .with_context(|| format!("loading the run's prior {}", dir.display()))?;
            if let Some(want) = &ctx.info.prior_model_sha256 {
                anyhow::ensure!(
                    &p.sidecar.weights_sha256 == want,
                    "the prior in {} (weights sha256 {}) is not the run's ({want})",
                    dir.display(),
                    p.sidecar.weights_sha256
                );
            }
            Some(p)
        } else {
            None
        };
        Ok(Planner { learned, meshes: Lru::new(8) })
    }

    /// A job's attempts.
    pub fn plan(&mut self, ctx: &RunContext, t: &JobTicket) -> anyhow::Result<Vec<AttemptSeed>> {
        let Some(learned) = &self.learned else { return plan_attempts(ctx, t) };
        let prior = ticket_prior(ctx, t)?;
        let modes = t.modes();
        let mut out = Vec::with_capacity(t.attempts() as usize);
        for &si in t.scenes() {
            let cpu = hugs_schemas::thread_cpu_seconds();
            let scene = scene_of(ctx, si)?;
            let mesh = self
                .meshes
                .get_or_try(scene.mesh_path.clone(), || {
                    Ok::<_, anyhow::Error>(
                        hugs_scene::load_scene_solid(scene).map(Arc::new).map_err(|e| e.to_string()),
                    )
                })?
                .clone();
            let budget = t.budget_per_scene;
            let mesh = match mesh {
                Ok(m) => m,
                Err(e) => {
                    // No cloud, no query: the attempts go ahead without wrists and the optimizer
                    // records the scene's failure on each (invalid-input).
                    tracing::warn!(scene = scene.scene_id, "the prior cannot read the mesh: {e}");
                    let per = allocate(&modes.iter().map(|&m| (m, 1.0)).collect::<Vec<_>>(), budget, budget);
                    push_attempts(ctx, &mut out, si, prior, cpu, unguided(&per));
                    continue;
                }
            };
            let points = hugs_prior::plan::scene_cloud(scene, &mesh);
            let params = hugs_prior::learned::QueryParams {
                seed: hugs_prior::plan::query_seed(&scene.scene_id, ctx.info.run_seed),
                ..Default::default()
            };
            let plan = hugs_prior::plan::plan_scene(
                learned,
                prior,
                &points,
                &modes,
                budget,
                ctx.hands.single(),
                ctx.hands.left(),
                &params,
            )
            .with_context(|| format!("the prior on scene {}", scene.scene_id))?;
            anyhow::ensure!(
                plan.attempts.len() == budget as usize,
                "the prior planned {} attempts for scene {} (budget {budget})",
                plan.attempts.len(),
                scene.scene_id
            );
            push_attempts(
                ctx,
                &mut out,
                si,
                prior,
                cpu,
                plan.attempts.into_iter().map(|a| (a.mode, (!a.bases.is_empty()).then_some(a.bases))),
            );
        }
        Ok(out)
    }
}

/// Runs the prior stage until shut down: it plans each ticket's attempts and hands them to the
/// `optimizers` optimizer stages under credit-based flow control.
pub(super) fn run(stage: Stage<'_>, optimizers: u32) -> anyhow::Result<()> {
    let Stage { ctx, names, node, bell, parent } = stage;
    let tickets: Inbox<JobTicket> = Inbox::open(node, &names.tickets())?;
    let optimized: Inbox<GraspBatch> = Inbox::open(node, &names.optimized())?;
    let validated: Inbox<GraspBatch> = Inbox::open(node, &names.validated())?;
    let outs: Vec<Outbox<AttemptBatch>> = (0..optimizers)
        .map(|k| Outbox::open(node, &names.attempts(k), &[names.bell(&StageKind::Optimize.bell(k))]))
        .collect::<anyhow::Result<_>>()?;
    let mut planner = Planner::new(ctx)?;
    let _ready = announce(names, node, StageKind::Prior, 0)?;
    let mut queue: VecDeque<(u64, AttemptSeed)> = VecDeque::new();
    let mut generation: HashMap<u64, u32> = HashMap::new();
    let mut outstanding = vec![0u32; optimizers as usize];
    let mut assigned: HashMap<AttemptId, usize> = HashMap::new();
    let mut in_flight: HashSet<AttemptId> = HashSet::new();
    loop {
        parent.check();
        let mut shutdown = false;
        let mut fresh = Vec::new();
        tickets.drain(|t| fresh.push(*t))?;
        for t in fresh {
            match t.kind() {
                Some(TicketKind::Start) => {
                    let known = generation.get(&t.job_seq).copied();
                    if known.is_some_and(|g| g >= t.generation) {
                        continue;
                    }
                    if known.is_some() || t.generation > 0 {
                        // A stage was restarted: what was in flight may be lost. Start the
                        // accounting afresh; stale acknowledgements are ignored.
                        outstanding.iter_mut().for_each(|o| *o = 0);
                        assigned.clear();
                        in_flight.clear();
                        queue.retain(|(seq, _)| *seq != t.job_seq);
                    }
                    generation.insert(t.job_seq, t.generation);
                    for a in planner.plan(ctx, &t)? {
                        queue.push_back((t.job_seq, a));
                    }
                    tracing::debug!(job = t.job_id(), attempts = t.attempts(), "planned");
                }
                Some(TicketKind::Cancel) => {
                    queue.retain(|(seq, _)| *seq != t.job_seq);
                    generation.remove(&t.job_seq);
                    // Its attempts in flight no longer hold credit: some may have been lost with a
                    // crashed stage and would never be acknowledged (late acknowledgements of the
                    // others are ignored).
                    assigned.retain(|id, k| {
                        let keep = id.0 != t.job_seq;
                        if !keep {
                            outstanding[*k] = outstanding[*k].saturating_sub(1);
                        }
                        keep
                    });
                    in_flight.retain(|id| id.0 != t.job_seq);
                }
                Some(TicketKind::Shutdown) => shutdown = true,
                None => tracing::warn!(kind = t.kind, "ticket of unknown kind ignored"),
            }
        }
        if shutdown {
            return Ok(());
        }
        optimized.drain(|b| {
            for p in b.items() {
                if let Some(k) = assigned.remove(&attempt_id(b.job_seq, &p.attempt)) {
                    outstanding[k] = outstanding[k].saturating_sub(1);
                }
            }
        })?;
        validated.drain(|b| {
            for p in b.items() {
                in_flight.remove(&attempt_id(b.job_seq, &p.attempt));
            }
        })?;
        // Hand out attempts while there is credit.
        let mut unreachable = vec![false; outs.len()];
        while in_flight.len() < WINDOW {
            let Some(&(seq, a)) = queue.front() else { break };
            let best = (0..outs.len())
                .filter(|&k| !unreachable[k] && outstanding[k] < PER_OPTIMIZER)
                .min_by_key(|&k| (outstanding[k], k));
            let Some(k) = best else { break };
            if outs[k].send(AttemptBatch::one(seq, a))? == 0 {
                // That optimizer is not connected (being restarted): try the others.
                unreachable[k] = true;
                continue;
            }
            queue.pop_front();
            outstanding[k] += 1;
            assigned.insert(attempt_id(seq, &a), k);
            in_flight.insert(attempt_id(seq, &a));
        }
        bell.wait(TICK)?;
    }
}
