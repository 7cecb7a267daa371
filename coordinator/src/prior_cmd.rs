//! `hugs prior fit` (scale rules from a factory run's validated grasps) and `hugs prior sample`
//! (a baseline prior's mode probabilities and budget for one scene).

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use hugs_prior::{Baseline, ScaleRules};
use hugs_schemas::{ContactMode, PriorMethod};

use crate::coordinator_cmd::parse_prior;

/// `hugs prior …`.
#[derive(Subcommand, Debug)]
pub enum PriorCommand {
    /// Fit scale rules (per half-diagonal bin, the mode distribution of validated grasps) from
    /// factory runs.
    Fit(FitArgs),
    /// The mode probabilities and the budget a baseline prior gives one scene.
    Sample(SampleArgs),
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
    /// heur-fix, heur-single or heur-multi.
    #[arg(long, value_parser = parse_prior)]
    pub prior: PriorMethod,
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
}

/// Runs `hugs prior …`.
pub fn run(cmd: PriorCommand) -> anyhow::Result<()> {
    match cmd {
        PriorCommand::Fit(a) => fit(a),
        PriorCommand::Sample(a) => sample(a),
    }
}

fn fit(args: FitArgs) -> anyhow::Result<()> {
    let mut demos = Vec::new();
    for d in &args.data {
        let Some(dir) = d.strip_prefix("run:") else {
            bail!(
                "--data {d}: expected run:<factory run directory> (HUGS-Human files are not supported yet)"
            );
        };
        let dir = PathBuf::from(dir);
        let catalog = dir.join("scenes.parquet");
        let scale: HashMap<String, f64> = hugs_scene::read_catalog(&catalog)
            .with_context(|| format!("reading {}", catalog.display()))?
            .into_iter()
            .map(|s| (s.scene_id, s.half_diagonal))
            .collect();
        let mut shards: Vec<PathBuf> = std::fs::read_dir(dir.join("grasps"))
            .with_context(|| format!("{} has no grasps/ folder", dir.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            .collect();
        shards.sort();
        for shard in shards {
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
    let rules = match &args.rules {
        Some(p) => Some(ScaleRules::from_json(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            &p.display().to_string(),
        )?),
        None => None,
    };
    let modes = hugs_coordinator::setup::parse_modes(&args.modes)?;
    let scenes = hugs_scene::read_catalog(&args.scenes)
        .with_context(|| format!("reading {}", args.scenes.display()))?;
    let scene = scenes
        .iter()
        .find(|s| s.scene_id == args.scene)
        .with_context(|| format!("no scene `{}` in {}", args.scene, args.scenes.display()))?;
    let prior = Baseline { method: args.prior, rules, threshold: args.threshold };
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
            args.prior.name()
        );
        for m in ContactMode::ALL {
            if let (Some(p), Some(n)) = (probs.get(m.name()), budget.get(m.name())) {
                println!("  {:<13} p = {p:.3}  attempts {n}", m.name());
            }
        }
    }
    Ok(())
}
