//! `hugs prior fit` (scale rules from a factory run's validated grasps), `hugs prior train` (the
//! learned prior from HUGS-Human files or factory runs), `hugs prior sample` (a prior's mode
//! probabilities, budget and wrists for one scene) and `hugs prior eval` (mode prediction on
//! held-out objects against scale rules: KL, soft precision, soft recall).

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use hugs_hand::{HandSet, pose_to_xyzq};
use hugs_prior::data::{Dataset, Split};
use hugs_prior::eval::{
    CLOSE_M, CLOSE_RAD, Nearest, WristSummary, mode_prediction, wrist_errors, wrist_summary,
};
use hugs_prior::learned::{LearnedPrior, QueryParams, TrainConfig};
use hugs_prior::{Baseline, ScaleRules};
use hugs_schemas::{ContactMode, PriorMethod};
use indicatif::{ProgressBar, ProgressStyle};

use crate::args::{parse_modes, parse_prior};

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
        demos.extend(hugs_prior::run::validated_modes(std::path::Path::new(dir))?);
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
    let modes = parse_modes(&args.modes)?;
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

/// The demonstrations `specs` name, saying which HUGS-Human files were skipped.
fn load_data(specs: &[String]) -> anyhow::Result<Dataset> {
    let (data, skipped) = hugs_prior::run::load_data(specs)?;
    for s in &skipped {
        eprintln!("skipped {}: {}", s.path.display(), s.reason);
    }
    Ok(data)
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
    let modes = mode_prediction(&prior, &train_set, &test_set)?;
    let n = modes.objects;
    anyhow::ensure!(n > 0, "no held-out posed object with demonstrations");
    let (l, r) = (modes.learned, modes.scale_rules);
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
    let modes = parse_modes(&args.modes)?;
    let scene = args.scene()?;
    // A config file is one hand: its bimanual modes get no wrists.
    let bimanual = modes.iter().any(|m| m.is_bimanual()) && !args.hand.ends_with(".toml");
    let hands = HandSet::load(&args.hand, bimanual).with_context(|| format!("loading hand {}", args.hand))?;
    let mesh =
        hugs_scene::load_scene_solid(&scene).with_context(|| format!("solid of scene {}", scene.scene_id))?;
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
        hands.single(),
        hands.left(),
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
        hugs_dataset::read_catalog(&self.scenes)
            .with_context(|| format!("reading {}", self.scenes.display()))?
            .into_iter()
            .find(|s| s.scene_id == self.scene)
            .with_context(|| format!("no scene `{}` in {}", self.scene, self.scenes.display()))
    }
}
