//! The stage processes of a worker: prior (1), optimize (one per core by default), filter
//! (MuJoCo) and sink. Each is `hugs-worker stage <kind>`, started and restarted by the
//! supervisor, and exits when the supervisor is gone or sends a shutdown ticket.
//!
//! Flow control is by credit: the prior sends an optimizer at most [`PER_OPTIMIZER`] attempts it
//! has not yet seen come out of that optimizer, and keeps at most [`WINDOW`] attempts between
//! itself and the sink; it learns both by subscribing to the optimizers' and the filter's output
//! (zero-copy, it only reads the attempt key). So every buffer stays far below its capacity, a
//! slow stage holds the prior back, and the optimizers that are free get the next attempt.
//!
//! One file per kind: [`prior`], [`optimize`], [`filter`], [`sink`].

use std::collections::VecDeque;
use std::time::Duration;

use hugs_schemas::{AttemptSeed, GraspPayload, ShmBatch, StageReady};

use crate::context::RunContext;
use crate::ipc::{Doorbell, Names, Outbox, node};

pub mod filter;
pub mod optimize;
pub mod prior;
pub mod sink;

pub use optimize::FAILPOINT_ABORT_SCENE;
pub use prior::{Planner, plan_attempts, planned_count};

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
    let stage = Stage { ctx, names: &names, node: &node, bell: &bell, parent: &parent };
    match kind {
        StageKind::Prior => prior::run(stage, optimizers),
        StageKind::Optimize => optimize::run(stage, index),
        StageKind::Filter => filter::run(stage),
        StageKind::Sink => sink::run(stage),
    }
}

/// What every stage runs with: the run, the worker's iceoryx2 service names, the stage's node and
/// doorbell, and the watch on its supervisor.
#[derive(Clone, Copy)]
struct Stage<'a> {
    ctx: &'a RunContext,
    names: &'a Names,
    node: &'a iceoryx2::prelude::Node<crate::ipc::Svc>,
    bell: &'a Doorbell,
    parent: &'a ParentWatch,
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
