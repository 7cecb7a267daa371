//! The stage processes of a worker: prior (1), optimize (one per core by default), filter
//! (MuJoCo) and sink. Each is `hugs-worker stage <kind>`, started and restarted by the
//! supervisor, and exits when the supervisor is gone or sends a shutdown ticket.
//!
//! Flow control is by credit: the prior sends an optimizer at most [`PER_OPTIMIZER`] attempts it
//! has not yet seen come out of that optimizer, and keeps at most [`WINDOW`] attempts between
//! itself and the sink; it learns both by subscribing to the optimizers' and the filter's output
//! (zero-copy, it only reads the attempt key). So every buffer stays far below its capacity, a
//! slow stage holds the prior back, and the optimizers that are free get the next attempt.

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use hugs_hand::{pose_from_xyzq, pose_to_xyzq};
use hugs_optim::{AttemptKey, Energy, Hands, SceneGeometry, optimize_attempt_from};
use hugs_prior::allocate;
use hugs_schemas::{
    AttemptSeed, ContactMode, FailureReason, GraspPayload, GraspRow, JobDone, JobTicket, PriorMethod, Real,
    SceneRow, ShmBatch, StageReady, TicketKind,
};
use hugs_sim::{ConvexPieces, LiftScene, SimHands, SimOutcome, scene_pieces};
use nalgebra::Isometry3;

use crate::context::RunContext;
use crate::ipc::{Doorbell, Inbox, Names, Outbox, node};

/// Attempts one optimizer may hold (queued or in progress).
pub const PER_OPTIMIZER: u32 = 2;
/// Attempts in flight between the prior and the sink.
pub const WINDOW: usize = 64;
/// How long a stage sleeps on its doorbell before it looks at its parent again.
const TICK: Duration = Duration::from_millis(100);

/// One attempt in shared memory.
pub type AttemptBatch = ShmBatch<AttemptSeed, 1>;
/// One grasp in shared memory.
pub type GraspBatch = ShmBatch<GraspPayload, 1>;

/// The kinds of stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum StageKind {
    /// Budget allocation and attempt seeds.
    Prior,
    /// Force-closure optimization.
    Optimize,
    /// MuJoCo lift test.
    Filter,
    /// Shard writer.
    Sink,
}

impl StageKind {
    /// The number in [`StageReady::kind`].
    pub fn code(self) -> u32 {
        match self {
            StageKind::Prior => 1,
            StageKind::Optimize => 2,
            StageKind::Filter => 3,
            StageKind::Sink => 4,
        }
    }

    /// The name on the command line and in logs.
    pub fn name(self) -> &'static str {
        match self {
            StageKind::Prior => "prior",
            StageKind::Optimize => "optimize",
            StageKind::Filter => "filter",
            StageKind::Sink => "sink",
        }
    }

    /// The doorbell name of stage `index` of this kind.
    pub fn bell(self, index: u32) -> String {
        match self {
            StageKind::Optimize => format!("optimize-{index}"),
            k => k.name().to_string(),
        }
    }
}

/// Key of one attempt of one job.
type AttemptId = (u64, u32, u32);

fn attempt_id(job_seq: u64, a: &AttemptSeed) -> AttemptId {
    (job_seq, a.scene_index, a.attempt_index)
}

/// Exits the process when the supervisor that started it is gone (its parent changed).
struct ParentWatch(u32);

impl ParentWatch {
    fn new() -> Self {
        ParentWatch(std::os::unix::process::parent_id())
    }
    fn check(&self) {
        if std::os::unix::process::parent_id() != self.0 {
            tracing::warn!("the worker supervisor is gone; this stage exits");
            std::process::exit(3);
        }
    }
}

/// Tells the supervisor that this stage is ready. The returned port must live as long as the
/// stage: a sample is valid only while its publisher exists.
fn announce(
    names: &Names,
    node: &iceoryx2::prelude::Node<crate::ipc::Svc>,
    kind: StageKind,
    index: u32,
) -> anyhow::Result<Outbox<StageReady>> {
    let ready: Outbox<StageReady> = Outbox::open(node, &names.ready(), &[names.bell("supervisor")])?;
    // The supervisor subscribed before it started us; the connection may still take a moment.
    let msg = StageReady { kind: kind.code(), index, pid: std::process::id(), _pad: 0 };
    for _ in 0..500 {
        if ready.send(msg)? > 0 {
            tracing::debug!(stage = kind.name(), index, "ready");
            return Ok(ready);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    anyhow::bail!("the worker supervisor does not listen on {}", names.ready())
}

/// Runs stage `kind` number `index` of worker `ctx.worker_id`, with `optimizers` optimizer stages
/// in the worker, until shut down.
pub fn run_stage(ctx: &RunContext, kind: StageKind, index: u32, optimizers: u32) -> anyhow::Result<()> {
    let names = Names::new(&ctx.worker_id);
    let node = node(&format!("{}-{}-{index}", ctx.worker_id, kind.name()))?;
    let parent = ParentWatch::new();
    let bell = Doorbell::open(&node, &names.bell(&kind.bell(index)))?;
    match kind {
        StageKind::Prior => prior(ctx, &names, &node, &bell, &parent, optimizers),
        StageKind::Optimize => optimize(ctx, &names, &node, &bell, &parent, index),
        StageKind::Filter => filter(ctx, &names, &node, &bell, &parent),
        StageKind::Sink => sink(ctx, &names, &node, &bell, &parent),
    }
}

/// The attempts of a job's scenes as a heuristic prior plans them (learned priors go through
/// [`Planner`]).
pub fn plan_attempts(ctx: &RunContext, t: &JobTicket) -> anyhow::Result<Vec<AttemptSeed>> {
    let prior = ticket_prior(ctx, t)?;
    let mut out = Vec::with_capacity(t.attempts() as usize);
    for &si in t.scenes() {
        let scene = scene_of(ctx, si)?;
        // The heuristic priors give each selected mode an equal share of the whole budget: no cap.
        let split =
            ctx.baseline.budget(scene.half_diagonal, &t.modes(), t.budget_per_scene, t.budget_per_scene)?;
        push_attempts(ctx, &mut out, si, prior, unguided(&split));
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
/// initial base poses.
fn push_attempts(
    ctx: &RunContext,
    out: &mut Vec<AttemptSeed>,
    si: u32,
    prior: PriorMethod,
    attempts: impl Iterator<Item = (ContactMode, Option<Vec<Isometry3<Real>>>)>,
) {
    let scene_id = &ctx.scenes[si as usize].scene_id;
    for (attempt, (mode, bases)) in attempts.enumerate() {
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
        });
    }
}

/// Plans jobs' attempts in the prior stage: the heuristic priors, or the learned prior (loaded
/// once) with the scenes' meshes cached.
pub struct Planner {
    learned: Option<hugs_prior::learned::LearnedPrior>,
    meshes: Lru<String, Result<Arc<hugs_scene::Mesh>, String>>,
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
            let scene = scene_of(ctx, si)?;
            let mesh = self
                .meshes
                .get_or_try(scene.mesh_path.clone(), || {
                    Ok::<_, anyhow::Error>(
                        hugs_scene::load_scene_mesh(scene).map(Arc::new).map_err(|e| e.to_string()),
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
                    push_attempts(ctx, &mut out, si, prior, unguided(&per));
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
                &ctx.right,
                ctx.left.as_ref(),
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
                plan.attempts.into_iter().map(|a| (a.mode, (!a.bases.is_empty()).then_some(a.bases))),
            );
        }
        Ok(out)
    }
}

fn prior(
    ctx: &RunContext,
    names: &Names,
    node: &iceoryx2::prelude::Node<crate::ipc::Svc>,
    bell: &Doorbell,
    parent: &ParentWatch,
    optimizers: u32,
) -> anyhow::Result<()> {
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

/// A grasp row for an attempt the optimizer could not run (its input is unusable): it is
/// recorded as failed with `invalid-input`, so that the dataset still holds one row per attempt.
fn invalid_row(ctx: &RunContext, a: &AttemptSeed, scene_id: &str, mode: ContactMode) -> GraspRow {
    let prior = PriorMethod::from_id(a.prior_id).unwrap_or(PriorMethod::HeurMulti);
    let mut row =
        GraspRow::new("", "", "", scene_id, a.attempt_index, a.seed, &ctx.hand_family(), mode, prior);
    row.simulated = true;
    row.success = Some(false);
    row.failure_reason = Some(FailureReason::InvalidInput);
    row
}

/// A small cache of the last few scenes' precomputed geometry.
struct Lru<K, V> {
    cap: usize,
    items: VecDeque<(K, V)>,
}

impl<K: PartialEq, V> Lru<K, V> {
    fn new(cap: usize) -> Self {
        Lru { cap, items: VecDeque::new() }
    }
    fn get_or_try<E>(&mut self, key: K, make: impl FnOnce() -> Result<V, E>) -> Result<&mut V, E> {
        if let Some(i) = self.items.iter().position(|(k, _)| *k == key) {
            let item = self.items.remove(i).expect("index is in range");
            self.items.push_front(item);
        } else {
            let v = make()?;
            self.items.push_front((key, v));
            self.items.truncate(self.cap);
        }
        Ok(&mut self.items.front_mut().expect("just inserted").1)
    }
}

/// Failpoint for tests and drills: an optimizer stage that is handed an attempt of the scene this
/// environment variable names aborts (SIGABRT), as a stage that crashes on a poison input would.
pub const FAILPOINT_ABORT_SCENE: &str = "HUGS_FAILPOINT_ABORT_SCENE";

fn optimize(
    ctx: &RunContext,
    names: &Names,
    node: &iceoryx2::prelude::Node<crate::ipc::Svc>,
    bell: &Doorbell,
    parent: &ParentWatch,
    index: u32,
) -> anyhow::Result<()> {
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
                    let (right, left) = ctx.hands(mode)?;
                    let hands = match left {
                        Some(l) => Hands::Both(right, l),
                        None => Hands::Single(right),
                    };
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
            let payload = GraspPayload::from_row(&row, a).map_err(anyhow::Error::msg)?;
            out.send(GraspBatch::one(seq, payload))?;
            // New attempts may have arrived meanwhile; they join the queue.
            inbox.drain(|b| queue.extend(b.items().iter().map(|a| (b.job_seq, *a))))?;
        }
        bell.wait(TICK)?;
    }
}

fn filter(
    ctx: &RunContext,
    names: &Names,
    node: &iceoryx2::prelude::Node<crate::ipc::Svc>,
    bell: &Doorbell,
    parent: &ParentWatch,
) -> anyhow::Result<()> {
    hugs_hand::route_mujoco_log_to_tracing();
    let inbox: Inbox<GraspBatch> = Inbox::open(node, &names.optimized())?;
    let out: Outbox<GraspBatch> =
        Outbox::open(node, &names.validated(), &[names.bell("sink"), names.bell("prior")])?;
    let _ready = announce(names, node, StageKind::Filter, 0)?;
    let mut pieces: Lru<String, Result<Arc<ConvexPieces>, String>> = Lru::new(8);
    let mut scenes: Lru<(u32, bool), Result<(LiftScene, hugs_sim::SimData), String>> = Lru::new(4);
    let mut queue: VecDeque<(u64, GraspPayload)> = VecDeque::new();
    let family = ctx.hand_family();
    loop {
        parent.check();
        inbox.drain(|b| queue.extend(b.items().iter().map(|p| (b.job_seq, *p))))?;
        while let Some((seq, p)) = queue.pop_front() {
            let mut p = p;
            if p.outcome == 0 {
                let scene = ctx.scenes.get(p.attempt.scene_index as usize).with_context(|| {
                    format!("scene index {} is not in the catalog", p.attempt.scene_index)
                })?;
                let mut row = p.to_row("", "", "", &scene.scene_id, &family).map_err(anyhow::Error::msg)?;
                let both = row.left.is_some() && row.right.is_some();
                let piece = pieces
                    .get_or_try(scene.mesh_path.clone(), || {
                        Ok::<_, anyhow::Error>(scene_pieces(scene).map(Arc::new).map_err(|e| e.to_string()))
                    })?
                    .clone();
                let outcome: Result<SimOutcome, String> = match piece {
                    Err(e) => Err(e),
                    Ok(piece) => {
                        let lift = scenes.get_or_try((p.attempt.scene_index, both), || {
                            let hands = match ctx.left.as_ref().filter(|_| both) {
                                Some(l) => SimHands::Both(&ctx.right, l),
                                None => SimHands::Single(&ctx.right),
                            };
                            Ok::<_, anyhow::Error>(
                                LiftScene::build(hands, scene, &piece, &ctx.sim)
                                    .map(|l| {
                                        let d = l.new_data();
                                        (l, d)
                                    })
                                    .map_err(|e| e.to_string()),
                            )
                        })?;
                        match lift {
                            Ok((lift, data)) => Ok(lift.run(data, &row)),
                            Err(e) => Err(e.clone()),
                        }
                    }
                };
                match outcome {
                    Ok(o) => o.apply(&mut row),
                    Err(e) => {
                        tracing::warn!(scene = scene.scene_id, "lift test could not be set up: {e}");
                        row.simulated = true;
                        row.success = Some(false);
                        row.failure_reason = Some(FailureReason::InvalidInput);
                    }
                }
                p = GraspPayload::from_row(&row, p.attempt).map_err(anyhow::Error::msg)?;
            }
            out.send(GraspBatch::one(seq, p))?;
            inbox.drain(|b| queue.extend(b.items().iter().map(|p| (b.job_seq, *p))))?;
        }
        bell.wait(TICK)?;
    }
}

struct SinkJob {
    ticket: JobTicket,
    /// The job's planned attempts (what the prior plans for the ticket).
    expected: usize,
    items: BTreeMap<(u32, u32), GraspPayload>,
    started: Instant,
}

fn sink(
    ctx: &RunContext,
    names: &Names,
    node: &iceoryx2::prelude::Node<crate::ipc::Svc>,
    bell: &Doorbell,
    parent: &ParentWatch,
) -> anyhow::Result<()> {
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
/// fsync, rename, fsync of the directory. Returns the rows written.
fn write_shard(ctx: &RunContext, job: &SinkJob) -> anyhow::Result<u64> {
    let job_id = job.ticket.job_id();
    let family = ctx.hand_family();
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
            p.to_row(&ctx.info.run_id, &job_id, &ctx.worker_id, &scene.scene_id, &family)
                .map_err(anyhow::Error::msg)
        })
        .collect::<anyhow::Result<_>>()?;
    let scenes = job.ticket.scenes().iter().filter_map(|&s| ctx.scenes.get(s as usize).cloned()).collect();
    let path = ctx.out_dir.join(RunContext::shard_rel_path(&job_id));
    hugs_optim::write_grasps(&path, &rows, &ctx.shard_meta(scenes))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(rows.len() as u64)
}
