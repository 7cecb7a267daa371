//! `hugs filter`: the MuJoCo lift test (or DexGraspBench's force-closure test) of every row of a
//! grasp file.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use hugs_dataset::write_grasps;
use hugs_schemas::GraspRow;
use hugs_sim::{Filter, Protocol, SimConfig, row_hands};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::grasp_file::{GraspInput, Loaded};

/// Arguments of `hugs filter`.
#[derive(Args, Debug)]
pub struct FilterArgs {
    #[command(flatten)]
    pub grasps: GraspInput,
    /// Output grasp file with the simulation columns filled.
    #[arg(long)]
    pub out: PathBuf,
    /// The test: `lift` (the tabletop lift, the factory's) or `fc` (DexGraspBench's
    /// force-closure test: no gravity and no table, six pushes of 1 N on a 0.1 kg object; its
    /// settings are `[fc]` of --config) [default: the config's `protocol`, else lift].
    #[arg(long, value_parser = parse_protocol)]
    pub protocol: Option<Protocol>,
}

fn parse_protocol(s: &str) -> Result<Protocol, String> {
    Protocol::from_name(s).ok_or_else(|| format!("unknown protocol `{s}`; expected lift or fc"))
}

/// Runs `hugs filter`.
pub fn run(args: FilterArgs) -> anyhow::Result<()> {
    let (mut config, loaded) = args.grasps.load()?;
    if let Some(p) = args.protocol {
        config.protocol = p;
    }
    let test = match config.protocol {
        Protocol::Lift => "lift tests",
        Protocol::ForceClosure => "force-closure tests",
    };
    let t0 = Instant::now();
    let out = test_rows(&loaded, config, test)?;
    let secs = t0.elapsed().as_secs_f64();
    write_grasps(&args.out, &out, &loaded.meta).with_context(|| format!("writing {}", args.out.display()))?;
    let ok = out.iter().filter(|r| r.success == Some(true)).count();
    let mut reasons: BTreeMap<&str, usize> = BTreeMap::new();
    for r in &out {
        if let Some(f) = r.failure_reason {
            *reasons.entry(f.name()).or_default() += 1;
        }
    }
    let reasons: Vec<String> = reasons.iter().map(|(k, v)| format!("{k} {v}")).collect();
    eprintln!(
        "{}: {} {test}, {} succeeded ({:.1} %){}, {:.2} s",
        args.out.display(),
        out.len(),
        ok,
        100.0 * ok as f64 / out.len().max(1) as f64,
        if reasons.is_empty() { String::new() } else { format!("; failed: {}", reasons.join(", ")) },
        secs
    );
    Ok(())
}

/// Every row of `loaded` tested under `config` (`test` names the tests on the progress bar):
/// the scenes and meshes are all checked first, then one scene at a time is assembled and its
/// rows run in parallel. The rows come back with their outcomes, in order.
pub fn test_rows(loaded: &Loaded, config: SimConfig, test: &str) -> anyhow::Result<Vec<GraspRow>> {
    // Every mesh is kept and one scene at a time is assembled: the rows are grouped by scene and
    // hand set.
    let mut filter = Filter::keeping(&loaded.hands, config, usize::MAX, 1);
    let mut groups: BTreeMap<(String, bool), Vec<usize>> = BTreeMap::new();
    for (i, r) in loaded.rows.iter().enumerate() {
        let bimanual = row_hands(&loaded.hands, r)?.is_bimanual();
        groups.entry((r.scene_id.clone(), bimanual)).or_default().push(i);
    }
    // Every scene and mesh is checked before anything is simulated.
    for (scene_id, _) in groups.keys() {
        filter.pieces(loaded.scene(scene_id)?)?;
    }
    let bar = ProgressBar::new(loaded.rows.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {test}, {{per_sec}}, ETA {{eta}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix("filter");
    let mut out = loaded.rows.clone();
    for ((scene_id, bimanual), members) in &groups {
        let scene = loaded.scene(scene_id)?;
        let (lift, _) = filter
            .scene(scene, *bimanual)
            .with_context(|| format!("assembling the lift test of {scene_id}"))?;
        let lift = &*lift;
        let outcomes: Vec<_> = members
            .par_iter()
            .map_init(
                || lift.new_data(),
                |data, &i| {
                    let o = lift.run(data, &loaded.rows[i]);
                    bar.inc(1);
                    (i, o)
                },
            )
            .collect();
        for (i, o) in outcomes {
            o.apply(&mut out[i]);
        }
    }
    bar.finish_and_clear();
    Ok(out)
}
