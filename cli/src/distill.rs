//! `hugs distill`: the distilled grasp generator (docs/design.md §10) — trained on factory runs,
//! evaluated on held-out objects (availability precision/recall, lift-tested samples), sampled
//! for one scene.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail, ensure};
use clap::{Args, Subcommand};
use hugs_dataset::{GraspFileMeta, RunDir, bin_um, read_catalog, write_grasps};
use hugs_distill::data::{DistillSet, read_split};
use hugs_distill::eval::{Cell, PrPoint, at_threshold, grasp_rows, pr_curve, success_table};
use hugs_distill::model::{self, TrainConfig};
use hugs_distill::{AVAILABILITY_MODES, Generator, load_runs, scene_cloud, scene_seed};
use hugs_hand::{Hand, HandSet};
use hugs_schemas::{ContactMode, GraspRow, Real, SceneRow};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::grasp_file;
use crate::report::plots;

/// `hugs distill` subcommands.
#[derive(Subcommand, Debug)]
pub enum DistillCommand {
    /// Train a generator on runs' validated grasps (objects of --split held out).
    Train(TrainArgs),
    /// Evaluate a generator on the held-out objects of a run: availability precision/recall, and
    /// the lift test of grasps sampled for the modes it predicts.
    Eval(EvalArgs),
    /// Sample one scene: availability per mode and the most likely grasps of each.
    Sample(SampleArgs),
}

/// Arguments of `hugs distill train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Training runs: `run:<dir>`, comma-separated or repeated.
    #[arg(long, required = true, value_delimiter = ',')]
    pub data: Vec<String>,
    /// Objects to hold out (one id a line): their scenes are not trained on.
    #[arg(long)]
    pub split: Option<PathBuf>,
    /// Output directory (distill.safetensors, distill.json, loss.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Iterations [default: 3000].
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Scene clouds per iteration [default: 16].
    #[arg(long)]
    pub scenes: Option<usize>,
    /// Grasps per iteration [default: 128].
    #[arg(long)]
    pub batch: Option<usize>,
    /// Turn each training scene (cloud and grasps) about the vertical by a random angle.
    #[arg(long, default_value_t = TrainConfig::default().augment.z_rotation, action = clap::ArgAction::Set)]
    pub turn: bool,
    /// Seed of initialization, batches and augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Arguments of `hugs distill eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Model directory written by `hugs distill train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Runs whose held-out scenes are evaluated (their validated modes are the labels):
    /// `run:<dir>`, comma-separated or repeated.
    #[arg(long, required = true, value_delimiter = ',')]
    pub data: Vec<String>,
    /// The held-out objects (one id a line); only their scenes are evaluated.
    #[arg(long)]
    pub split: PathBuf,
    /// Output directory (eval.md, eval.json, availability.csv, pr.csv, success.csv,
    /// samples.parquet, pr.svg, pr.png, success.svg).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub draw: Draw,
    /// Lift-test settings (TOML, as `hugs filter --config`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also hold generated grasps to the factory's check of the grasp keyframe (active
    /// fingertips touching, at most 2 mm deep), as a validated grasp must pass; off, a grasp's
    /// trajectory is executed as generated, as the paper evaluates generators.
    #[arg(long)]
    pub grasp_check: bool,
    /// Lift-test the data's own validated grasps of the held-out scenes, carried through the
    /// generator's representation (index-MCP frames, single precision, feasible joints), instead
    /// of samples: what a perfect generator would score.
    #[arg(long)]
    pub replay: bool,
}

/// How `hugs distill eval` and `sample` draw a scene's grasps (the same flags draw the same).
#[derive(Args, Debug)]
pub struct Draw {
    /// A mode is predicted available (and sampled) at this score or above.
    #[arg(long, default_value_t = 0.9)]
    pub threshold: Real,
    /// Grasps drawn per mode.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// The most likely of them kept (and lift-tested).
    #[arg(long, default_value_t = 10)]
    pub keep: usize,
    /// Seed of the draws (with each scene's id).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Arguments of `hugs distill sample`.
#[derive(Args, Debug)]
pub struct SampleArgs {
    /// Model directory written by `hugs distill train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Scene id.
    #[arg(long)]
    pub scene: String,
    /// Where the scene is described: a run directory or a catalog file.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Modes to sample, comma-separated [default: those scored at --threshold or above].
    #[arg(long, value_delimiter = ',')]
    pub modes: Vec<String>,
    #[command(flatten)]
    pub draw: Draw,
    /// Print JSON (availability, then each kept grasp's row pose and score) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write the kept grasps as a grasp file (for `hugs filter`, `hugs sim export`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs a `hugs distill` subcommand.
pub fn run(cmd: DistillCommand) -> anyhow::Result<()> {
    match cmd {
        DistillCommand::Train(a) => train(a),
        DistillCommand::Eval(a) => eval(a),
        DistillCommand::Sample(a) => sample(a),
    }
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let held_out = match &args.split {
        Some(p) => read_split(p)?,
        None => BTreeSet::new(),
    };
    let ds = load_runs(&args.data, &|o| !held_out.contains(o))?;
    let held_in_data = ds.left_out.len();
    let held_out: Vec<String> = held_out.into_iter().collect();
    ensure!(!ds.scenes.is_empty(), "every scene of {} is held out by the split", args.data.join(","));
    eprintln!(
        "distill train: {} scenes of {} objects, {} validated grasps ({}), {} objects held out ({held_in_data} of them in the data), read in {:.1} s",
        ds.scenes.len(),
        ds.objects().len(),
        ds.grasps.len(),
        per_mode(&ds),
        held_out.len(),
        t0.elapsed().as_secs_f64()
    );
    let defaults = TrainConfig::default();
    let cfg = TrainConfig {
        iterations: args.iterations.unwrap_or(defaults.iterations),
        scenes: args.scenes.unwrap_or(defaults.scenes),
        batch: args.batch.unwrap_or(defaults.batch),
        seed: args.seed,
        augment: hugs_prior::data::Augment { z_rotation: args.turn, ..defaults.augment.clone() },
        ..defaults
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let csv_path = args.out.join("loss.csv");
    let mut csv = std::io::BufWriter::new(
        std::fs::File::create(&csv_path).with_context(|| format!("creating {}", csv_path.display()))?,
    );
    writeln!(csv, "iteration,total,{},lr", model::TERMS.join(","))?;
    let bar = ProgressBar::new(cfg.iterations as u64);
    bar.set_style(
        ProgressStyle::with_template("distill [{bar:30}] {pos}/{len} iterations, loss {msg}, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut write_err = None;
    let mut generator =
        model::train(&ds, &cfg, held_out, args.split.as_ref().map(|p| p.display().to_string()), |l| {
            let terms: Vec<String> = l.terms.iter().map(|v| format!("{v:.6}")).collect();
            if let Err(e) = writeln!(csv, "{},{:.6},{},{:.3e}", l.iteration, l.total, terms.join(","), l.lr) {
                write_err.get_or_insert(e);
            }
            bar.set_message(format!("{:.4}", l.total));
            bar.inc(1);
        })?;
    bar.finish_and_clear();
    if let Some(e) = write_err {
        bail!("writing {}: {e}", csv_path.display());
    }
    csv.flush().with_context(|| format!("writing {}", csv_path.display()))?;
    generator.save(&args.out)?;
    let s = &generator.sidecar;
    let terms: Vec<String> =
        model::TERMS.iter().zip(s.final_loss).map(|(n, v)| format!("{n} {v:.4}")).collect();
    eprintln!(
        "distill train: {} iterations in {:.0} s; final losses {}; model in {}",
        cfg.iterations,
        s.train_seconds,
        terms.join(", "),
        args.out.display()
    );
    Ok(())
}

fn per_mode(ds: &DistillSet) -> String {
    let mut n: BTreeMap<ContactMode, usize> = BTreeMap::new();
    for g in &ds.grasps {
        *n.entry(g.mode).or_default() += 1;
    }
    n.iter().map(|(m, k)| format!("{m} {k}")).collect::<Vec<_>>().join(", ")
}

fn hand_set(generator: &Generator) -> anyhow::Result<HandSet> {
    let hands = &generator.sidecar.hands;
    let right = hands.get("right").context("the model names no right hand")?;
    let right = Hand::from_reference(right).with_context(|| format!("loading hand {right}"))?;
    let left = hands
        .get("left")
        .map(|l| Hand::from_reference(l).with_context(|| format!("loading hand {l}")))
        .transpose()?;
    Ok(HandSet::new(right, left))
}

fn grasp_meta(hands: &HandSet, scenes: Vec<SceneRow>) -> GraspFileMeta {
    let mut meta = GraspFileMeta { scenes, ..Default::default() };
    for (side, hand) in [("right", Some(hands.single())), ("left", hands.left())] {
        if let Some(h) = hand {
            meta.joint_names.insert(side.into(), h.model().joints().iter().map(|j| j.name.clone()).collect());
            meta.hands.insert(side.into(), h.name().to_string());
            meta.locked_joints.insert(side.into(), h.locked_joint_names());
        }
    }
    meta
}

/// The modes a generator can sample whose score is at least `threshold`.
fn predicted(generator: &Generator, scores: &[Real; 4], threshold: Real) -> Vec<ContactMode> {
    AVAILABILITY_MODES
        .iter()
        .zip(scores)
        .filter(|(m, s)| generator.can_sample(**m) && **s >= threshold)
        .map(|(m, _)| *m)
        .collect()
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let generator = Generator::load(&args.model)?;
    let listed = read_split(&args.split)?;
    let test = load_runs(&args.data, &|o| listed.contains(o))?;
    ensure!(
        test.hands == generator.sidecar.hands,
        "{} was run with hands {:?}, the model was trained with {:?}",
        args.data.join(","),
        test.hands,
        generator.sidecar.hands
    );
    ensure!(
        !test.scenes.is_empty(),
        "none of the {} objects of {} is in {}",
        listed.len(),
        args.split.display(),
        args.data.join(",")
    );
    let trained: BTreeSet<&String> = generator.sidecar.train_objects.iter().collect();
    if let Some(o) = test.objects().iter().find(|o| trained.contains(o)) {
        bail!("object {o} is held out by {} but the model was trained on it", args.split.display());
    }
    let mut config = grasp_file::sim_config(args.config.as_deref())?;
    config.grasp_check = args.grasp_check;
    let hands = hand_set(&generator)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;

    // Availability: every held-out (scene, mode) pair the generator can sample.
    let clouds: Vec<Vec<nalgebra::Vector3<Real>>> = test
        .scenes
        .iter()
        .map(|s| {
            s.cloud.iter().map(|p| nalgebra::Vector3::new(p[0].into(), p[1].into(), p[2].into())).collect()
        })
        .collect();
    let scores: Vec<[Real; 4]> =
        clouds.iter().map(|c| generator.availability(c)).collect::<Result<_, _>>()?;
    let modes: Vec<usize> =
        (0..AVAILABILITY_MODES.len()).filter(|&k| generator.can_sample(AVAILABILITY_MODES[k])).collect();
    let pairs = |k: Option<usize>| -> Vec<(Real, bool)> {
        test.scenes
            .iter()
            .zip(&scores)
            .flat_map(|(s, sc)| {
                modes
                    .iter()
                    .filter(move |&&m| k.is_none_or(|k| k == m))
                    .map(move |&m| (sc[m], s.available[m]))
            })
            .collect()
    };
    let mut csv = String::from("scene_id,object_id,half_diagonal_m,mode,score,available\n");
    for (s, sc) in test.scenes.iter().zip(&scores) {
        for &k in &modes {
            let _ = writeln!(
                csv,
                "{},{},{:.4},{},{:.6},{}",
                s.scene.scene_id,
                s.scene.object_id,
                s.scene.half_diagonal,
                AVAILABILITY_MODES[k],
                sc[k],
                s.available[k]
            );
        }
    }
    write(&args.out.join("availability.csv"), &csv)?;
    let scored = pairs(None);
    let curve = pr_curve(&scored);
    let at = at_threshold(&scored, args.draw.threshold);
    let mut csv = String::from("threshold,precision,recall,f1,predicted\n");
    for p in &curve {
        let _ = writeln!(
            csv,
            "{:.2},{:.6},{:.6},{:.6},{}",
            p.threshold, p.precision, p.recall, p.f1, p.predicted
        );
    }
    write(&args.out.join("pr.csv"), &csv)?;
    let points: Vec<(Real, Real)> = curve.iter().map(|p| (p.recall, p.precision)).collect();
    let mark = (at.recall, at.precision);
    write(&args.out.join("pr.svg"), &plots::precision_recall(&points, mark, args.draw.threshold)?)?;
    let png = args.out.join("pr.png");
    std::fs::write(&png, plots::precision_recall_png(&points, mark, args.draw.threshold)?)
        .with_context(|| format!("writing {}", png.display()))?;

    // Samples of the predicted modes, then the lift test.
    let sampled: Vec<Vec<GraspRow>> = test
        .scenes
        .par_iter()
        .zip(&clouds)
        .zip(&scores)
        .enumerate()
        .map(|(i, ((s, cloud), sc))| {
            let drawn = if args.replay {
                // The data's own validated grasps of the scene, mode by mode.
                AVAILABILITY_MODES
                    .iter()
                    .map(|&m| {
                        let own = test.grasps.iter().filter(|g| g.scene == i && g.mode == m);
                        (m, own.map(|g| g.as_sample(&s.centroid, test.joint_counts)).collect())
                    })
                    .collect()
            } else {
                let want = predicted(&generator, sc, args.draw.threshold);
                let seed = scene_seed(&s.scene.scene_id, args.draw.seed);
                generator.sample(cloud, &want, args.draw.samples, args.draw.keep, seed)?
            };
            Ok(grasp_rows(&s.scene.scene_id, &drawn, &hands, "distill", &model_name(&args.model)))
        })
        .collect::<Result<_, hugs_distill::DistillError>>()?;
    let rows: Vec<GraspRow> = sampled.into_iter().flatten().collect();
    let sample_file = args.out.join("samples.parquet");
    let used: BTreeSet<&str> = rows.iter().map(|r| r.scene_id.as_str()).collect();
    let meta = grasp_meta(
        &hands,
        test.scenes
            .iter()
            .filter(|s| used.contains(s.scene.scene_id.as_str()))
            .map(|s| s.scene.clone())
            .collect(),
    );
    let sample_secs = t0.elapsed().as_secs_f64();
    let tested = if rows.is_empty() {
        Vec::new()
    } else {
        write_grasps(&sample_file, &rows, &meta)
            .with_context(|| format!("writing {}", sample_file.display()))?;
        let loaded = grasp_file::load(&sample_file, None)?;
        crate::filter::test_rows(&loaded, config, "lift tests")?
    };
    if !tested.is_empty() {
        write_grasps(&sample_file, &tested, &meta)
            .with_context(|| format!("writing {}", sample_file.display()))?;
    }
    let half: HashMap<String, Real> =
        test.scenes.iter().map(|s| (s.scene.scene_id.clone(), s.scene.half_diagonal)).collect();
    let table = success_table(&tested, &half);
    let bins: Vec<i64> = half.values().map(|&h| bin_um(h)).collect::<BTreeSet<_>>().into_iter().collect();
    let sample_modes: Vec<ContactMode> = modes.iter().map(|&k| AVAILABILITY_MODES[k]).collect();
    write(
        &args.out.join("success.svg"),
        &plots::sampled_success(&sample_modes, &bins, |m, b| {
            table.get(&(Some(m), Some(b))).filter(|c| c.tested > 0).map(Cell::rate)
        })?,
    )?;
    let mut csv = String::from("mode,half_diagonal_m,tested,validated,success,failures\n");
    for ((m, b), c) in &table {
        let (Some(m), Some(b)) = (m, b) else { continue };
        let why: Vec<String> = c.failures.iter().map(|(k, v)| format!("{k}:{v}")).collect();
        let _ = writeln!(
            csv,
            "{m},{:.3},{},{},{:.4},{}",
            *b as Real / 1e6,
            c.tested,
            c.validated,
            c.rate(),
            why.join(";")
        );
    }
    write(&args.out.join("success.csv"), &csv)?;

    let per_mode: Vec<(ContactMode, PrPoint)> = modes
        .iter()
        .map(|&k| (AVAILABILITY_MODES[k], at_threshold(&pairs(Some(k)), args.draw.threshold)))
        .collect();
    let report = Report {
        args: &args,
        generator: &generator,
        test: &test,
        pairs: scored.len(),
        at,
        best: curve.iter().copied().max_by(|a, b| a.f1.total_cmp(&b.f1)).unwrap_or(at),
        per_mode: &per_mode,
        table: &table,
        bins: &bins,
        modes: &sample_modes,
    };
    write(&args.out.join("eval.md"), &report.markdown())?;
    write(&args.out.join("eval.json"), &serde_json::to_string_pretty(&report.json())?)?;
    let all_cell = table.get(&(None, None)).cloned().unwrap_or_default();
    eprintln!(
        "distill eval: {} held-out scenes of {} objects; availability at {}: precision {:.3}, recall {:.3}, F1 {:.3} over {} pairs; {} grasps {} in {:.1} s, {} held in the lift test ({:.1} %); {:.0} s in all; {}",
        test.scenes.len(),
        test.objects().len(),
        args.draw.threshold,
        at.precision,
        at.recall,
        at.f1,
        scored.len(),
        all_cell.tested,
        if args.replay { "replayed" } else { "sampled" },
        sample_secs,
        all_cell.validated,
        100.0 * all_cell.rate(),
        t0.elapsed().as_secs_f64(),
        args.out.join("eval.md").display()
    );
    Ok(())
}

fn model_name(dir: &Path) -> String {
    dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned())
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// What `hugs distill eval` writes about one evaluation.
struct Report<'a> {
    args: &'a EvalArgs,
    generator: &'a Generator,
    test: &'a DistillSet,
    pairs: usize,
    at: PrPoint,
    /// The curve's point of highest F1.
    best: PrPoint,
    per_mode: &'a [(ContactMode, PrPoint)],
    table: &'a BTreeMap<(Option<ContactMode>, Option<i64>), Cell>,
    bins: &'a [i64],
    modes: &'a [ContactMode],
}

fn failures(c: &Cell) -> String {
    if c.failures.is_empty() {
        return "—".into();
    }
    c.failures.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
}

impl Report<'_> {
    fn cell(&self, m: Option<ContactMode>, b: Option<i64>) -> Option<&Cell> {
        self.table.get(&(m, b)).filter(|c| c.tested > 0)
    }

    fn markdown(&self) -> String {
        let s = &self.generator.sidecar;
        let a = self.args;
        let mut md = String::new();
        let _ = writeln!(md, "# Distilled generator on held-out objects\n");
        let _ = writeln!(
            md,
            "Model `{}` (trained on {} scenes and {} validated grasps of {} objects from `{}`), evaluated on {} held-out scenes of {} objects from `{}`. Threshold {}; {}; the lift test {} the factory's grasp-keyframe check.\n",
            a.model.display(),
            s.counts[0],
            s.counts[1],
            s.train_objects.len(),
            s.data_source,
            self.test.scenes.len(),
            self.test.objects().len(),
            a.data.join(","),
            a.draw.threshold,
            if a.replay {
                "lift-tested: the data's own validated grasps of these scenes through the generator's representation (`--replay`), not samples".to_string()
            } else {
                format!(
                    "{} samples per predicted mode, the {} most likely lift-tested",
                    a.draw.samples, a.draw.keep
                )
            },
            if a.grasp_check { "with" } else { "without" }
        );
        let _ = writeln!(md, "## Contact-mode availability\n");
        let _ = writeln!(
            md,
            "| modes | pairs predicted | precision | recall | F1 |\n| --- | --- | --- | --- | --- |"
        );
        let row = |md: &mut String, name: &str, p: &PrPoint| {
            let _ = writeln!(
                md,
                "| {name} | {} | {:.3} | {:.3} | {:.3} |",
                p.predicted, p.precision, p.recall, p.f1
            );
        };
        row(&mut md, &format!("all ({} pairs)", self.pairs), &self.at);
        for (m, p) in self.per_mode {
            row(&mut md, m.name(), p);
        }
        let b = &self.best;
        let _ = writeln!(
            md,
            "\nBest F1 over the thresholds: {:.3} at {:.2} (precision {:.3}, recall {:.3}).\n\n![precision-recall](pr.svg) (also `pr.png`; `pr.csv`: every threshold)\n",
            b.f1, b.threshold, b.precision, b.recall
        );
        let _ = writeln!(md, "## Lift test of the sampled grasps\n");
        let mut head = String::from("| half-diagonal (mm) |");
        for m in self.modes {
            let _ = write!(head, " {m} |");
        }
        head.push_str(" all |");
        let _ = writeln!(md, "{head}\n|{}", " --- |".repeat(self.modes.len() + 2));
        let fmt = |c: Option<&Cell>| {
            c.map_or("—".to_string(), |c| {
                format!("{:.1} % ({}/{})", 100.0 * c.rate(), c.validated, c.tested)
            })
        };
        for &b in self.bins {
            let mut line = format!("| {:.0} |", b as Real / 1e3);
            for &m in self.modes {
                let _ = write!(line, " {} |", fmt(self.cell(Some(m), Some(b))));
            }
            let _ = writeln!(md, "{line} {} |", fmt(self.cell(None, Some(b))));
        }
        let mut line = String::from("| **all** |");
        for &m in self.modes {
            let _ = write!(line, " {} |", fmt(self.cell(Some(m), None)));
        }
        let _ = writeln!(md, "{line} {} |", fmt(self.cell(None, None)));
        let _ = writeln!(md, "\nFailure causes:\n\n| mode | failures |\n| --- | --- |");
        for &m in self.modes {
            if let Some(c) = self.cell(Some(m), None) {
                let _ = writeln!(md, "| {m} | {} |", failures(c));
            }
        }
        if let Some(c) = self.cell(None, None) {
            let _ = writeln!(md, "| all | {} |", failures(c));
        }
        let _ = writeln!(
            md,
            "\n![success](success.svg) (`success.csv`; the grasps with their outcomes: `samples.parquet`)"
        );
        md
    }

    fn json(&self) -> serde_json::Value {
        let cell =
            |c: Option<&Cell>| serde_json::to_value(c.cloned().unwrap_or_default()).unwrap_or_default();
        let modes: serde_json::Map<String, serde_json::Value> = self
            .modes
            .iter()
            .map(|m| {
                let p = self.per_mode.iter().find(|(k, _)| k == m).map(|(_, p)| *p);
                (
                    m.name().to_string(),
                    serde_json::json!({ "availability": p, "lift_test": cell(self.cell(Some(*m), None)) }),
                )
            })
            .collect();
        serde_json::json!({
            "model": self.args.model.display().to_string(),
            "data": self.args.data,
            "split": self.args.split.display().to_string(),
            "threshold": self.args.draw.threshold,
            "replay": self.args.replay,
            "grasp_check": self.args.grasp_check,
            "scenes": self.test.scenes.len(),
            "objects": self.test.objects().len(),
            "availability": self.at,
            "best_f1": self.best,
            "lift_test": cell(self.cell(None, None)),
            "modes": modes,
        })
    }
}

fn sample(args: SampleArgs) -> anyhow::Result<()> {
    let generator = Generator::load(&args.model)?;
    let catalog =
        if args.scenes.is_dir() { RunDir::new(&args.scenes).catalog() } else { args.scenes.clone() };
    let scenes = read_catalog(&catalog).with_context(|| format!("reading catalog {}", catalog.display()))?;
    let scene = scenes
        .into_iter()
        .find(|s| s.scene_id == args.scene)
        .with_context(|| format!("scene {} is not in {}", args.scene, catalog.display()))?;
    let cloud = scene_cloud(&scene)?;
    let scores = generator.availability(&cloud)?;
    let modes = if args.modes.is_empty() {
        predicted(&generator, &scores, args.draw.threshold)
    } else {
        crate::args::parse_modes(&args.modes)?
    };
    let hands = hand_set(&generator)?;
    let drawn = generator.sample(
        &cloud,
        &modes,
        args.draw.samples,
        args.draw.keep,
        scene_seed(&scene.scene_id, args.draw.seed),
    )?;
    let rows = grasp_rows(&scene.scene_id, &drawn, &hands, "distill", &model_name(&args.model));
    if let Some(out) = &args.out {
        write_grasps(out, &rows, &grasp_meta(&hands, vec![scene.clone()]))
            .with_context(|| format!("writing {}", out.display()))?;
    }
    let scores_by_mode: BTreeMap<&str, Real> =
        AVAILABILITY_MODES.iter().zip(scores).map(|(m, s)| (m.name(), s)).collect();
    if args.json {
        let grasps: Vec<serde_json::Value> = rows
            .iter()
            .zip(drawn.iter().flat_map(|(_, d)| d.iter()))
            .map(|(r, d)| serde_json::json!({ "mode": r.mode.name(), "score": d.score, "hand": r.hand, "right": r.right, "left": r.left }))
            .collect();
        let v = serde_json::json!({ "scene_id": scene.scene_id, "availability": scores_by_mode, "grasps": grasps });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("scene {} (half-diagonal {:.1} mm)", scene.scene_id, scene.half_diagonal * 1e3);
        for (m, s) in &scores_by_mode {
            println!("  {m:<13} availability {s:.3}");
        }
        for (m, d) in &drawn {
            let best = d.first().map_or("—".to_string(), |s| format!("{:.2}", s.score));
            println!("  {m}: {} grasps kept of {}, best score {best}", d.len(), args.draw.samples);
        }
    }
    Ok(())
}
