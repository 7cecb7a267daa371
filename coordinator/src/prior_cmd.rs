//! `hugs prior fit` (scale rules from a factory run's validated grasps), `hugs prior train` (the
//! learned prior from HUGS-Human files or factory runs), `hugs prior sample` (a prior's mode
//! probabilities, budget and wrists for one scene) and `hugs prior eval` (mode prediction on
//! held-out objects against scale rules: KL, soft precision, soft recall).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use hugs_hand::{Hand, pose_from_xyzq, pose_to_xyzq};
use hugs_prior::data::{Dataset, GraspSample, PosedObject, Split, load_hugs_human, pack_pose, unpack_hand};
use hugs_prior::learned::{LearnedPrior, QueryParams, TrainConfig, Wrist};
use hugs_prior::{Baseline, NearestWrist, ScaleRules, mode_metrics, nearest_wrists};
use hugs_schemas::{ContactMode, PriorMethod};
use indicatif::{ProgressBar, ProgressStyle};

use crate::coordinator_cmd::parse_prior;
use crate::optimize_cmd::load_hand_reference;

/// `hugs prior …`.
#[derive(Subcommand, Debug)]
pub enum PriorCommand {
    /// Fit scale rules (per half-diagonal bin, the mode distribution of validated grasps) from
    /// factory runs.
    Fit(FitArgs),
    /// The mode probabilities, the budget and the wrists a prior gives one scene.
    Sample(SampleArgs),
    /// Train the learned prior (mode head and wrist-pose diffusion).
    Train(TrainArgs),
    /// Mode prediction of a trained prior and of scale rules on held-out objects.
    Eval(EvalArgs),
}

/// Arguments of `hugs prior train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Demonstrations: `hugs-human:<dir>` (HUGS-Human files) or `run:<dir>` (a factory run's
    /// validated grasps). Repeatable.
    #[arg(long, required = true)]
    pub data: Vec<String>,
    /// Output directory (prior.safetensors, prior.json, loss.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Hold objects out: `seed:<n>` (20 % of the objects) or a file listing object ids.
    #[arg(long)]
    pub split: Option<String>,
    /// Mode-head iterations.
    #[arg(long)]
    pub mode_iterations: Option<usize>,
    /// Pose-head iterations.
    #[arg(long)]
    pub pose_iterations: Option<usize>,
    /// Batch size.
    #[arg(long)]
    pub batch: Option<usize>,
    /// Distinct posed objects per pose-head batch (the batch's grasps are drawn from theirs).
    #[arg(long)]
    pub pose_objects: Option<usize>,
    /// Hidden width of the pose head's denoiser.
    #[arg(long)]
    pub denoiser_hidden: Option<usize>,
    /// Residual blocks of the denoiser.
    #[arg(long)]
    pub denoiser_blocks: Option<usize>,
    /// Seed of initialization, batches and augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Arguments of `hugs prior eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// A trained prior (`hugs prior train --out`).
    #[arg(long)]
    pub prior: PathBuf,
    /// Demonstrations, as for `hugs prior train`.
    #[arg(long, required = true)]
    pub data: Vec<String>,
    /// The held-out objects: `seed:<n>` or a file (use the split the prior was trained with).
    #[arg(long)]
    pub split: String,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `hugs prior fit`.
#[derive(Args, Debug)]
pub struct FitArgs {
    /// Demonstrations: `run:<dir>`, a factory run directory (its `grasps/` and `scenes.parquet`).
    /// Repeatable.
    #[arg(long, required = true)]
    pub data: Vec<String>,
    /// Output rules file (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `hugs prior sample`.
#[derive(Args, Debug)]
pub struct SampleArgs {
    /// heur-fix, heur-single, heur-multi, or a trained prior's directory (`hugs prior train`).
    #[arg(long)]
    pub prior: String,
    /// With a trained prior: hugs (budget over modes by π(c|o), cap ⌈B/2⌉), hugs-single (all
    /// of it on the most probable mode) or hugs-modes (the budget of hugs, no wrists: the
    /// optimizer initializes them).
    #[arg(long, default_value = "hugs", value_parser = parse_prior)]
    pub method: PriorMethod,
    /// Hand family or config whose index-MCP transfer and scale ratio map the wrists.
    #[arg(long, default_value = "shadow")]
    pub hand: String,
    /// Scale rules (`hugs prior fit`); heur-single needs them.
    #[arg(long)]
    pub rules: Option<PathBuf>,
    /// Heur-Multi's share threshold.
    #[arg(long, default_value_t = 0.1)]
    pub threshold: f64,
    /// Scene catalog.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Scene id.
    #[arg(long)]
    pub scene: String,
    /// Modes allowed, comma-separated.
    #[arg(long, default_value = "single-two,single-three,single-full,both-full", value_delimiter = ',')]
    pub modes: Vec<String>,
    /// Attempts per scene (B).
    #[arg(long, default_value_t = 40)]
    pub budget: u32,
    /// Most attempts per mode.
    #[arg(long, default_value_t = 40)]
    pub cap: u32,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Run seed of the factory run whose query to reproduce (learned prior).
    #[arg(long, default_value_t = 0)]
    pub run_seed: u64,
}

/// Runs `hugs prior …`.
pub fn run(cmd: PriorCommand) -> anyhow::Result<()> {
    match cmd {
        PriorCommand::Fit(a) => fit(a),
        PriorCommand::Sample(a) => sample(a),
        PriorCommand::Train(a) => train(a),
        PriorCommand::Eval(a) => eval(a),
    }
}

fn fit(args: FitArgs) -> anyhow::Result<()> {
    let mut demos = Vec::new();
    for d in &args.data {
        let Some(dir) = d.strip_prefix("run:") else {
            bail!(
                "--data {d}: expected run:<factory run directory> (scale rules from HUGS-Human files: `hugs prior eval`)"
            );
        };
        let dir = PathBuf::from(dir);
        let catalog = dir.join("scenes.parquet");
        let scale: HashMap<String, f64> = hugs_scene::read_catalog(&catalog)
            .with_context(|| format!("reading {}", catalog.display()))?
            .into_iter()
            .map(|s| (s.scene_id, s.half_diagonal))
            .collect();
        for shard in run_shards(&dir)? {
            let (rows, _) =
                hugs_optim::read_grasps(&shard).with_context(|| format!("reading {}", shard.display()))?;
            for r in rows.iter().filter(|r| r.success == Some(true)) {
                let s = scale.get(&r.scene_id).with_context(|| {
                    format!("{}: scene {} is not in {}", shard.display(), r.scene_id, catalog.display())
                })?;
                demos.push((*s, r.mode));
            }
        }
    }
    anyhow::ensure!(!demos.is_empty(), "no validated grasp in {}", args.data.join(", "));
    let n = demos.len();
    let rules = ScaleRules::fit(&args.data.join(" "), demos);
    std::fs::write(&args.out, rules.to_json()).with_context(|| format!("writing {}", args.out.display()))?;
    println!("{n} validated grasps in {} half-diagonal bins → {}", rules.bins.len(), args.out.display());
    for b in &rules.bins {
        let total: u64 = b.counts.values().sum();
        let parts: Vec<String> = b
            .distribution()
            .into_iter()
            .filter(|(_, p)| *p > 0.0)
            .map(|(m, p)| format!("{m} {:.0} %", 100.0 * p))
            .collect();
        println!("  {:>5.3} m ({total:>4}): {}", b.half_diagonal_m, parts.join(", "));
    }
    Ok(())
}

fn sample(args: SampleArgs) -> anyhow::Result<()> {
    let Ok(method) = parse_prior(&args.prior) else { return sample_learned(args) };
    let rules = match &args.rules {
        Some(p) => Some(ScaleRules::from_json(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            &p.display().to_string(),
        )?),
        None => None,
    };
    let modes = hugs_coordinator::setup::parse_modes(&args.modes)?;
    let scene = args.scene()?;
    let prior = Baseline { method, rules, threshold: args.threshold };
    let probs = prior.modes(scene.half_diagonal, &modes)?;
    let budget = hugs_prior::allocate(&probs, args.budget, args.cap);
    let probs: BTreeMap<&str, f64> = probs.iter().map(|(m, p)| (m.name(), *p)).collect();
    let budget: BTreeMap<&str, u32> = budget.iter().map(|(m, n)| (m.name(), *n)).collect();
    if args.json {
        // Heuristic priors place no wrist: the optimizer samples the convex hull.
        let wrists: Vec<[f64; 7]> = Vec::new();
        println!("{}", serde_json::json!({ "modes": probs, "budget": budget, "wrists": wrists }));
    } else {
        println!(
            "scene {} (half-diagonal {:.3} m), prior {}",
            scene.scene_id,
            scene.half_diagonal,
            method.name()
        );
        for m in ContactMode::ALL {
            if let (Some(p), Some(n)) = (probs.get(m.name()), budget.get(m.name())) {
                println!("  {:<13} p = {p:.3}  attempts {n}", m.name());
            }
        }
    }
    Ok(())
}

/// The demonstrations `specs` name (`hugs-human:<dir>`, `run:<dir>`), merged.
pub fn load_data(specs: &[String]) -> anyhow::Result<Dataset> {
    let mut all = Dataset { source: specs.join(" "), ..Dataset::default() };
    for d in specs {
        let part = if let Some(dir) = d.strip_prefix("hugs-human:") {
            let (ds, skipped) = load_hugs_human(Path::new(dir), hugs_scene::POINT_CLOUD_SIZE)?;
            for s in &skipped {
                eprintln!("skipped {}: {}", s.path.display(), s.reason);
            }
            ds
        } else if let Some(dir) = d.strip_prefix("run:") {
            load_run(Path::new(dir))?
        } else {
            bail!("--data {d}: expected hugs-human:<dir> or run:<factory run directory>");
        };
        let base = all.objects.len();
        all.objects.extend(part.objects);
        all.grasps.extend(part.grasps.into_iter().map(|g| GraspSample { object: g.object + base, ..g }));
    }
    anyhow::ensure!(!all.grasps.is_empty(), "no demonstration in {}", specs.join(", "));
    Ok(all)
}

/// The grasp shards of a factory run directory, sorted.
fn run_shards(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut shards: Vec<PathBuf> = std::fs::read_dir(dir.join("grasps"))
        .with_context(|| format!("{} has no grasps/ folder", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
        .collect();
    shards.sort();
    Ok(shards)
}

/// A factory run's validated grasps as demonstrations: per scene, the prior's cloud of the
/// scene (the factory's seed) divided by the hand's scale ratio, and each validated grasp's
/// index-MCP frame(s) through the hand's transfer (base · index_mcp).
pub fn load_run(dir: &Path) -> anyhow::Result<Dataset> {
    let shards = run_shards(dir)?;
    let mut ds = Dataset { source: format!("run:{}", dir.display()), ..Dataset::default() };
    let mut hands: HashMap<String, Hand> = HashMap::new();
    let mut objects: HashMap<String, (usize, nalgebra::Vector3<f64>, f64)> = HashMap::new();
    let mut meshes: HashMap<String, hugs_scene::Mesh> = HashMap::new();
    for shard in shards {
        let (rows, meta) =
            hugs_optim::read_grasps(&shard).with_context(|| format!("reading {}", shard.display()))?;
        for side in ["right", "left"] {
            if let Some(spec) = meta.hands.get(side)
                && !hands.contains_key(spec)
            {
                hands.insert(spec.clone(), load_hand_reference(spec)?);
            }
        }
        let right_spec = meta
            .hands
            .get("right")
            .with_context(|| format!("{}: no right hand in the metadata", shard.display()))?;
        let ratio = hands[right_spec].scale_ratio();
        for r in rows.iter().filter(|r| r.success == Some(true)) {
            let scene = meta.scenes.iter().find(|s| s.scene_id == r.scene_id).with_context(|| {
                format!("{}: scene {} is not in its metadata", shard.display(), r.scene_id)
            })?;
            if !objects.contains_key(&scene.scene_id) {
                if !meshes.contains_key(&scene.mesh_path) {
                    let m = hugs_scene::load_scene_mesh(scene)
                        .with_context(|| format!("mesh of scene {}", scene.scene_id))?;
                    meshes.insert(scene.mesh_path.clone(), m);
                }
                let mut pts = hugs_prior::plan::scene_cloud(scene, &meshes[&scene.mesh_path]);
                let c = hugs_scene::centre(&mut pts);
                ds.objects.push(PosedObject {
                    id: scene.scene_id.clone(),
                    object: scene.object_id.clone(),
                    half_diagonal: (scene.half_diagonal / ratio) as f32,
                    points: pts.iter().map(|p| (p / ratio).map(|v| v as f32).into()).collect(),
                    centroid: c.map(|v| v as f32).into(),
                    modes: None,
                });
                objects.insert(scene.scene_id.clone(), (ds.objects.len() - 1, c, ratio));
            }
            let (object, c, ratio) = objects[&scene.scene_id];
            let mcp = |pose: &hugs_schemas::HandPose, spec: &str| {
                let m = pose_from_xyzq(&pose.grasp_wrist) * hands[spec].index_mcp();
                (m.rotation.to_rotation_matrix().into_inner(), (m.translation.vector - c) / ratio)
            };
            let right = r.right.as_ref().with_context(|| {
                format!("{}: a row of scene {} has no right hand", shard.display(), r.scene_id)
            })?;
            let rr = mcp(right, right_spec);
            let left = match (&r.left, meta.hands.get("left")) {
                (Some(l), Some(spec)) => Some(mcp(l, spec)),
                _ => None,
            };
            let pose = pack_pose((&rr.0, &rr.1), left.as_ref().map(|l| (&l.0, &l.1)));
            ds.grasps.push(GraspSample { object, mode: r.mode, pose });
        }
    }
    Ok(ds.finish())
}

fn split_of(ds: &Dataset, split: &str) -> anyhow::Result<(Split, BTreeSet<String>)> {
    let split = Split::parse(split);
    let test = split.test_objects(&ds.object_names())?;
    Ok((split, test))
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
    let all = load_data(&args.data)?;
    let (ds, split) = match &args.split {
        Some(s) => {
            let (split, test) = split_of(&all, s)?;
            println!(
                "holding out {} of {} objects ({})",
                test.len(),
                all.object_names().len(),
                split.describe()
            );
            (all.subset(&test, false), Some(split.describe()))
        }
        None => (all, None),
    };
    let mut cfg = TrainConfig { seed: args.seed, ..TrainConfig::default() };
    cfg.mode_iterations = args.mode_iterations.unwrap_or(cfg.mode_iterations);
    cfg.pose_iterations = args.pose_iterations.unwrap_or(cfg.pose_iterations);
    cfg.batch = args.batch.unwrap_or(cfg.batch);
    cfg.pose_objects = args.pose_objects.unwrap_or(cfg.pose_objects);
    cfg.arch.denoiser_hidden = args.denoiser_hidden.unwrap_or(cfg.arch.denoiser_hidden);
    cfg.arch.denoiser_blocks = args.denoiser_blocks.unwrap_or(cfg.arch.denoiser_blocks);
    println!(
        "training on {} posed objects ({} labelled), {} grasps: {} mode + {} pose iterations, batch {} ({} posed objects per pose batch)",
        ds.objects.len(),
        ds.labelled().count(),
        ds.grasps.len(),
        cfg.mode_iterations,
        cfg.pose_iterations,
        cfg.batch,
        cfg.pose_objects
    );
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let log_path = args.out.join("loss.csv");
    // One line per iteration as it happens: with no terminal for the progress bar (a batch job,
    // `nohup`), the log shows how far training is.
    let mut log = std::io::LineWriter::new(
        std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?,
    );
    writeln!(log, "head,iteration,loss,lr,clouds")?;
    let bar = ProgressBar::new((cfg.mode_iterations + cfg.pose_iterations) as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} {msg} (ETA {eta})")
            .expect("template")
            .progress_chars("=> "),
    );
    let mut io_error = None;
    let (mut prior, tensors) = hugs_prior::learned::train(&ds, &cfg, split, |l| {
        if let Err(e) = writeln!(log, "{},{},{},{},{}", l.head, l.iteration, l.loss, l.lr, l.clouds) {
            io_error.get_or_insert(e);
        }
        bar.set_message(format!("{} loss {:.4}", l.head, l.loss));
        bar.inc(1);
    })?;
    bar.finish();
    if let Some(e) = io_error {
        return Err(e).with_context(|| format!("writing {}", log_path.display()));
    }
    log.flush()?;
    hugs_prior::learned::save(&args.out, &mut prior, &tensors)?;
    let s = &prior.sidecar;
    println!(
        "trained in {:.1} s: final mode loss {:.4}, pose loss {:.4} → {}",
        s.train_seconds,
        s.final_loss[0],
        s.final_loss[1],
        args.out.display()
    );
    Ok(())
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let prior = LearnedPrior::load(&args.prior)?;
    let all = load_data(&args.data)?;
    let (split, test) = split_of(&all, &args.split)?;
    if let Some(seen) = test.iter().find(|o| prior.sidecar.train_objects.contains(o)) {
        bail!(
            "the prior in {} was trained on held-out object `{seen}` (trained with split {:?}; eval split {})",
            args.prior.display(),
            prior.sidecar.split,
            split.describe()
        );
    }
    let (train_set, test_set) = (all.subset(&test, false), all.subset(&test, true));
    let demos =
        train_set.grasps.iter().map(|g| (f64::from(train_set.objects[g.object].half_diagonal), g.mode));
    let rules = ScaleRules::fit_binned("train split", demos, 15f64.powf(1.0 / 11.0));
    let mut sums = [[0.0f64; 3]; 2];
    let mut n = 0usize;
    for (_, o, q) in test_set.labelled() {
        let q = q.map(f64::from);
        let pts: Vec<nalgebra::Vector3<f64>> =
            o.points.iter().map(|p| nalgebra::Vector3::from(*p).cast()).collect();
        let learned = prior.mode_distribution(&pts, 1.0)?;
        let dist = rules.bin(f64::from(o.half_diagonal))?.distribution();
        let scale: [f64; 5] = std::array::from_fn(|i| dist[i].1);
        for (k, p) in [learned, scale].iter().enumerate() {
            let m = mode_metrics(p, &q);
            for i in 0..3 {
                sums[k][i] += m[i];
            }
        }
        n += 1;
    }
    anyhow::ensure!(n > 0, "no held-out posed object with demonstrations");
    let mean = |k: usize| sums[k].map(|v| v / n as f64);
    let (l, r) = (mean(0), mean(1));
    // The pose head, on the held-out objects and, for comparison, on those it was trained on.
    let held_out = wrist_summary(&wrist_errors(&prior, &test_set)?);
    let trained = wrist_summary(&wrist_errors(&prior, &train_set)?);
    if args.json {
        let row = |m: [f64; 3]| serde_json::json!({"kl": m[0], "soft_precision": m[1], "soft_recall": m[2]});
        let side = |s: &Nearest| {
            serde_json::json!({"count": s.count, "median_distance_m": s.distance, "median_angle_rad": s.angle,
                               "share_close": s.close})
        };
        let poses = |summary: &[WristSummary]| -> serde_json::Map<String, serde_json::Value> {
            summary
                .iter()
                .map(|w| {
                    let v = serde_json::json!({"wrist_to_demo": side(&w.wrist_to_demo),
                                               "demo_to_wrist": side(&w.demo_to_wrist)});
                    (w.mode.name().to_string(), v)
                })
                .collect()
        };
        println!(
            "{}",
            serde_json::json!({"split": split.describe(), "test_objects": test.len(), "test_posed_objects": n,
                               "learned": row(l), "scale_rules": row(r),
                               "wrists": poses(&held_out), "wrists_train": poses(&trained),
                               "close": {"distance_m": CLOSE_M, "angle_rad": CLOSE_RAD}})
        );
    } else {
        println!("{n} held-out posed objects of {} objects ({})", test.len(), split.describe());
        println!("| method | KL ↓ | soft precision ↑ | soft recall ↑ |");
        println!("| --- | --- | --- | --- |");
        println!("| scale rules | {:.3} | {:.3} | {:.3} |", r[0], r[1], r[2]);
        println!("| learned prior | {:.3} | {:.3} | {:.3} |", l[0], l[1], l[2]);
        println!();
        println!(
            "The pose head's retained wrists and the demonstrations of the same posed object and mode \
             (nearest in the pose metric distance / {0:.0} cm + rotation / {1:.0}°: median index-MCP \
             distance, median rotation, share with a partner within {0:.0} cm and {1:.0}°):",
            CLOSE_M * 100.0,
            CLOSE_RAD.to_degrees()
        );
        println!(
            "| objects | mode | retained wrists | to the nearest demonstration | demonstrations | to the nearest retained wrist |"
        );
        println!("| --- | --- | --- | --- | --- | --- |");
        let cell = |s: &Nearest| {
            format!("{:.1} cm, {:.0}°, {:.0} %", s.distance * 100.0, s.angle.to_degrees(), s.close * 100.0)
        };
        for (set, summary) in [("held out", &held_out), ("trained on", &trained)] {
            for w in summary {
                println!(
                    "| {set} | {} | {} | {} | {} | {} |",
                    w.mode.name(),
                    w.wrist_to_demo.count,
                    cell(&w.wrist_to_demo),
                    w.demo_to_wrist.count,
                    cell(&w.demo_to_wrist)
                );
            }
        }
    }
    Ok(())
}

/// One direction of [`nearest_wrists`], summarized: how many, the median distance and
/// rotation, and the share with a partner within [`CLOSE_M`] and [`CLOSE_RAD`].
struct Nearest {
    count: usize,
    distance: f64,
    angle: f64,
    close: f64,
}

impl Nearest {
    fn of(near: &[NearestWrist]) -> Nearest {
        let median = |pick: fn(&NearestWrist) -> f64| {
            let mut v: Vec<f64> = near.iter().map(pick).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        let close = near.iter().filter(|e| e.close).count();
        Nearest {
            count: near.len(),
            distance: median(|e| e.distance),
            angle: median(|e| e.angle),
            close: close as f64 / near.len().max(1) as f64,
        }
    }
}

/// Per mode: each retained wrist against the nearest demonstration (are the proposals near
/// grasps that held?) and each demonstration against the nearest retained wrist (does some
/// proposal come near each grasp that held?).
struct WristSummary {
    mode: ContactMode,
    wrist_to_demo: Nearest,
    demo_to_wrist: Nearest,
}

fn wrist_summary(errors: &WristErrors) -> Vec<WristSummary> {
    errors
        .iter()
        .filter(|(_, (to_demo, to_wrist))| !to_demo.is_empty() && !to_wrist.is_empty())
        .map(|(&mode, (to_demo, to_wrist))| WristSummary {
            mode,
            wrist_to_demo: Nearest::of(to_demo),
            demo_to_wrist: Nearest::of(to_wrist),
        })
        .collect()
}

/// Per mode: (each retained wrist → nearest demonstration, each demonstration → nearest
/// retained wrist), as [`nearest_wrists`] gives them.
type WristErrors = BTreeMap<ContactMode, (Vec<NearestWrist>, Vec<NearestWrist>)>;

/// A retained wrist this near a demonstration (index-MCP distance, rotation) counts as close:
/// about where `--example given_wrists` shows attempts still starting as well as from the
/// demonstration itself. They are also the units of the pose metric that pairs wrists.
const CLOSE_M: f64 = 0.02;
const CLOSE_RAD: f64 = 0.3;

/// The pose head on a set of posed objects: for every posed object and mode with
/// demonstrations, the prior's retained wrists (default query, seeded by the object's index)
/// against those demonstrations, both ways.
fn wrist_errors(prior: &LearnedPrior, test: &Dataset) -> anyhow::Result<WristErrors> {
    let mut demos: BTreeMap<usize, BTreeMap<ContactMode, Vec<Wrist>>> = BTreeMap::new();
    for g in &test.grasps {
        let right = unpack_hand(&g.pose, 0);
        let left = g.mode.is_bimanual().then(|| unpack_hand(&g.pose, 1));
        demos.entry(g.object).or_default().entry(g.mode).or_default().push(Wrist { right, left, score: 0.0 });
    }
    let mut out = WristErrors::new();
    for (i, by_mode) in &demos {
        let o = &test.objects[*i];
        let pts: Vec<nalgebra::Vector3<f64>> =
            o.points.iter().map(|p| nalgebra::Vector3::from(*p).cast()).collect();
        let modes: Vec<ContactMode> = by_mode.keys().copied().collect();
        let params = QueryParams { seed: *i as u64, ..QueryParams::default() };
        let (wrists, c) = prior.wrists(&pts, 1.0, &modes, &params)?;
        for (m, list) in wrists {
            let placed: Vec<Wrist> = list.into_iter().map(|w| w.translated(&c)).collect();
            let (to_demo, to_wrist) = out.entry(m).or_default();
            to_demo.extend(nearest_wrists(&placed, &by_mode[&m], (CLOSE_M, CLOSE_RAD)));
            to_wrist.extend(nearest_wrists(&by_mode[&m], &placed, (CLOSE_M, CLOSE_RAD)));
        }
    }
    Ok(out)
}

fn sample_learned(args: SampleArgs) -> anyhow::Result<()> {
    let dir = PathBuf::from(&args.prior);
    anyhow::ensure!(
        dir.is_dir(),
        "--prior {}: neither a prior method ({}) nor a directory",
        args.prior,
        PriorMethod::ALL.iter().map(|m| m.name()).collect::<Vec<_>>().join(", ")
    );
    anyhow::ensure!(
        args.method.is_learned(),
        "--method must be hugs, hugs-single or hugs-modes with a trained prior"
    );
    let prior = LearnedPrior::load(&dir)?;
    let modes = hugs_coordinator::setup::parse_modes(&args.modes)?;
    let scene = args.scene()?;
    let (rname, lname) = if args.hand.ends_with(".toml") {
        (args.hand.clone(), None)
    } else {
        (format!("{}-right", args.hand), Some(format!("{}-left", args.hand)))
    };
    let right = load_hand_reference(&rname)?;
    let left = match (&lname, modes.iter().any(|m| m.is_bimanual())) {
        (Some(l), true) => Some(load_hand_reference(l)?),
        _ => None,
    };
    let mesh =
        hugs_scene::load_scene_mesh(&scene).with_context(|| format!("mesh of scene {}", scene.scene_id))?;
    let points = hugs_prior::plan::scene_cloud(&scene, &mesh);
    let params = QueryParams {
        seed: hugs_prior::plan::query_seed(&scene.scene_id, args.run_seed),
        ..QueryParams::default()
    };
    let plan = hugs_prior::plan::plan_scene(
        &prior,
        args.method,
        &points,
        &modes,
        args.budget,
        &right,
        left.as_ref(),
        &params,
    )?;
    let probs: BTreeMap<&str, f64> = plan.modes.iter().map(|(m, p)| (m.name(), *p)).collect();
    let budget: BTreeMap<&str, u32> = plan.budget.iter().map(|(m, n)| (m.name(), *n)).collect();
    if args.json {
        let q7 = |r: &nalgebra::UnitQuaternion<f64>, p: &nalgebra::Vector3<f64>| {
            pose_to_xyzq(&nalgebra::Isometry3::from_parts(nalgebra::Translation3::from(*p), *r))
        };
        let wrists: Vec<serde_json::Value> = plan
            .wrists
            .iter()
            .flat_map(|(m, list)| {
                list.iter().map(move |w| {
                    serde_json::json!({"mode": m.name(), "score": w.score,
                        "right_index_mcp": q7(&w.right.0, &w.right.1),
                        "left_index_mcp": w.left.as_ref().map(|l| q7(&l.0, &l.1))})
                })
            })
            .collect();
        let attempts: Vec<serde_json::Value> = plan
            .attempts
            .iter()
            .map(|a| {
                serde_json::json!({"mode": a.mode.name(), "wrist": a.wrist,
                                         "bases": a.bases.iter().map(pose_to_xyzq).collect::<Vec<_>>()})
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({ "modes": probs, "budget": budget, "wrists": wrists, "attempts": attempts })
        );
    } else {
        println!(
            "scene {} (half-diagonal {:.3} m), prior {} ({})",
            scene.scene_id,
            scene.half_diagonal,
            dir.display(),
            args.method.name()
        );
        for (m, list) in &plan.wrists {
            println!(
                "  {:<13} p = {:.3}  attempts {}  wrists kept {}",
                m.name(),
                probs.get(m.name()).copied().unwrap_or(0.0),
                budget.get(m.name()).copied().unwrap_or(0),
                list.len()
            );
        }
    }
    Ok(())
}

impl SampleArgs {
    /// The scene `--scene` names in the catalog `--scenes`.
    fn scene(&self) -> anyhow::Result<hugs_schemas::SceneRow> {
        hugs_scene::read_catalog(&self.scenes)
            .with_context(|| format!("reading {}", self.scenes.display()))?
            .into_iter()
            .find(|s| s.scene_id == self.scene)
            .with_context(|| format!("no scene `{}` in {}", self.scene, self.scenes.display()))
    }
}
