//! End-to-end throughput of the factory against its stages measured alone.
//!
//! On one set of attempts (the first `SCENES` built-in scenes at their most stable pose, `BUDGET`
//! attempts per scene over the four modes, seed 0):
//! - each stage alone, in this process on one thread: the optimizer and the lift test of every
//!   attempt, timed (the prior and the sink are microseconds per attempt);
//! - `hugs run` with one worker of one optimizer process, and with two such workers (jobs of 6
//!   scenes), wall time of the whole command (process start-up and shutdown included), and, for
//!   one worker, the steady state: the shards after the first, from the first shard written to
//!   the last, against the slowest stage alone on the same jobs.
//!
//! A worker is a pipeline (optimizer ∥ filter), so one worker is bound by its slowest stage:
//! efficiency = attempts/s ÷ (1 / the slowest stage's time per attempt). Two workers on C cores
//! are bound by the CPU as well: C ÷ (optimizer + filter time per attempt).
//!
//! `cargo bench -p hugs-worker --bench factory_bench` (needs `cargo build --release --bins`).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use hugs_optim::{AttemptKey, Energy, SceneGeometry, optimize_attempt};
use hugs_schemas::{ContactMode, JobTicket, PriorMethod, RunInfo, TicketKind};
use hugs_sim::{LiftScene, scene_pieces};
use hugs_worker::context::RunContext;
use hugs_worker::stages::plan_attempts;

const SCENES: usize = 24;
const BUDGET: u32 = 4;
/// Scenes per job (`--job-size`).
const JOB_SIZE: usize = 6;
const MODES: [ContactMode; 4] =
    [ContactMode::SingleTwo, ContactMode::SingleThree, ContactMode::SingleFull, ContactMode::BothFull];

fn target_bin(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let p = exe.parent().and_then(|d| d.parent()).map(|d| d.join(name)).expect("target dir");
    anyhow::ensure!(p.is_file(), "{} missing: cargo build --release --bins", p.display());
    Ok(p)
}

/// (optimizer, lift test) seconds summed over jobs.
fn stage_sums(jobs: &[(f64, f64)]) -> (f64, f64) {
    jobs.iter().fold((0.0, 0.0), |(o, m), j| (o + j.0, m + j.1))
}

fn run_args(out: &Path, workers: u32) -> Vec<String> {
    let mut v: Vec<String> = ["run", "--objects", "builtin:2", "--max-poses", "1", "--optimizers", "1"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    v.extend(["--max-scenes".into(), SCENES.to_string(), "--budget".into(), BUDGET.to_string()]);
    v.extend(["--job-size".into(), JOB_SIZE.to_string()]);
    v.extend(["--workers".into(), workers.to_string(), "--out".into(), out.display().to_string()]);
    v
}

fn main() -> anyhow::Result<()> {
    if std::env::args().any(|a| a == "--test" || a == "--list") {
        return Ok(());
    }
    hugs_mujoco::route_log_to_tracing();
    let hugs = target_bin("hugs")?;
    target_bin("hugs-worker")?;
    let dir = tempfile::tempdir()?;
    // The catalog the runs use (each run builds the same one in its own directory).
    let first = dir.path().join("catalog");
    let st = Command::new(&hugs)
        .args(["scenes", "build", "--objects", "builtin:2", "--max-poses", "1", "--out"])
        .arg(first.join("scenes.parquet"))
        .stdout(Stdio::null())
        .status()?;
    anyhow::ensure!(st.success(), "hugs scenes build failed");
    let info = RunInfo {
        run_id: "bench".into(),
        out_dir: first.display().to_string(),
        catalog: first.join("scenes.parquet").display().to_string(),
        hand: "shadow".into(),
        modes: MODES.to_vec(),
        budget_per_scene: BUDGET,
        run_seed: 0,
        prior: PriorMethod::HeurMulti,
        prior_rules: None,
        prior_threshold: 0.1,
        optim_config: None,
        sim_config: None,
        prior_model: None,
        prior_model_sha256: None,
    };
    let ctx = RunContext::load(info, "bench", None)?;
    let mut ticket = JobTicket::new(TicketKind::Start, 1);
    ticket.set_scenes(&(0..SCENES as u32).collect::<Vec<_>>())?;
    ticket.set_modes(&MODES);
    ticket.budget_per_scene = BUDGET;
    ticket.prior_id = u32::from(PriorMethod::HeurMulti.id());
    let attempts = plan_attempts(&ctx, &ticket)?;

    // Stages alone, one thread.
    let mut energy = Energy::new(&ctx.optim);
    // Per job (scenes in catalog order, `JOB_SIZE` per job): the stages' time alone.
    let mut per_job = [(0.0f64, 0.0f64); SCENES / JOB_SIZE];
    let mut last_scene = u32::MAX;
    let mut geo = None;
    let mut lift: Option<(LiftScene, LiftScene)> = None;
    for a in &attempts {
        let scene = &ctx.scenes[a.scene_index as usize];
        let mode = ContactMode::from_id(a.mode_id).expect("mode");
        let t = Instant::now();
        if a.scene_index != last_scene {
            geo = Some(SceneGeometry::from_scene(scene, &ctx.optim.grid)?);
        }
        let hands = ctx.hands(mode)?;
        let key = AttemptKey { run_seed: 0, scene_id: scene.scene_id.clone(), attempt: a.attempt_index };
        let row =
            optimize_attempt(hands, mode, geo.as_ref().expect("geometry"), &ctx.optim, &key, &mut energy)?
                .row;
        per_job[a.scene_index as usize / JOB_SIZE].0 += t.elapsed().as_secs_f64();
        let t = Instant::now();
        if a.scene_index != last_scene {
            let pieces = scene_pieces(scene)?;
            let single = LiftScene::build(ctx.hands(ContactMode::SingleFull)?, scene, &pieces, &ctx.sim)?;
            let both = LiftScene::build(ctx.hands(ContactMode::BothFull)?, scene, &pieces, &ctx.sim)?;
            lift = Some((single, both));
        }
        let (single, both) = lift.as_ref().expect("lift scenes");
        let l = if mode.is_bimanual() { both } else { single };
        let mut data = l.new_data();
        std::hint::black_box(l.run(&mut data, &row));
        per_job[a.scene_index as usize / JOB_SIZE].1 += t.elapsed().as_secs_f64();
        last_scene = a.scene_index;
    }
    let n = attempts.len() as f64;
    let (t_opt, t_sim) = stage_sums(&per_job);
    let (opt, sim) = (t_opt / n, t_sim / n);
    println!("{} attempts ({SCENES} scenes × {BUDGET}, four modes), Shadow, seed 0", attempts.len());
    println!("optimizer alone: {:.1} ms/attempt ({:.2} attempts/s)", 1e3 * opt, 1.0 / opt);
    println!(
        "lift test alone (model build included): {:.1} ms/attempt ({:.2} attempts/s)",
        1e3 * sim,
        1.0 / sim
    );

    let mut rates = Vec::new();
    for workers in [1u32, 2] {
        let out = dir.path().join(format!("run-{workers}"));
        let t = Instant::now();
        let st = Command::new(&hugs)
            .args(run_args(&out, workers))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()?;
        anyhow::ensure!(st.success(), "hugs run with {workers} worker(s) failed");
        let secs = t.elapsed().as_secs_f64();
        rates.push(n / secs);
        println!("hugs run, {workers} worker(s) × 1 optimizer: {secs:.1} s, {:.2} attempts/s", n / secs);
        if workers == 1 {
            // Steady state: the attempts of the shards after the first over the time from the
            // first shard written to the last (start-up, catalog build and the first job's fill
            // left out), against the slowest stage alone on the same jobs. The worker's single
            // optimizer takes a job's attempts only once the previous job's are optimized, so
            // jobs overlap by at most one lift test. (Two workers each hold two of the four jobs
            // from the start: no clean boundary, so only their whole run is compared.)
            let mut written: Vec<std::time::SystemTime> = std::fs::read_dir(out.join("grasps"))?
                .filter_map(|e| e.ok())
                .filter(|e| e.path().extension().is_some_and(|x| x == "parquet"))
                .map(|e| e.metadata().and_then(|m| m.modified()))
                .collect::<Result<_, _>>()?;
            written.sort();
            let jobs = SCENES / JOB_SIZE;
            anyhow::ensure!(written.len() == jobs, "expected {jobs} shards, found {}", written.len());
            let span = written[jobs - 1].duration_since(written[0])?.as_secs_f64();
            let counted = (jobs - 1) * JOB_SIZE * BUDGET as usize;
            let (o, m) = stage_sums(&per_job[1..]);
            let bound = o.max(m);
            println!(
                "  steady state (shards 2..{jobs}): {span:.1} s for {counted} attempts ({:.2}/s); \
                 the slowest stage alone needs {bound:.1} s for them: pipeline efficiency {:.2} (target ≥ 0.95)",
                counted as f64 / span,
                bound / span
            );
        }
    }
    let cores = std::thread::available_parallelism().map(|c| c.get()).unwrap_or(1) as f64;
    let slowest = opt.max(sim);
    println!(
        "pipeline efficiency, 1 worker: {:.2} (attempts/s ÷ 1/slowest stage = {:.2}; target ≥ 0.95)",
        rates[0] * slowest,
        1.0 / slowest
    );
    println!(
        "2 workers ÷ 1 worker: {:.2}× on {cores} cores (target ≥ 1.85×); CPU bound for 2 workers: {:.2} attempts/s, efficiency {:.2}",
        rates[1] / rates[0],
        cores / (opt + sim),
        rates[1] * (opt + sim) / cores
    );
    Ok(())
}
