//! `hugs sim export`: one row of a grasp file as a standalone MJCF scene; `hugs sim touches`: what
//! MuJoCo sees between hand and object at each row's grasp and squeeze keyframes.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use hugs_sim::{row_hands, scene_pieces};

use crate::grasp_file::GraspInput;

/// Arguments of `hugs sim export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    #[command(flatten)]
    pub grasps: GraspInput,
    /// Row index (0-based) of the grasp to export.
    #[arg(long)]
    pub row: usize,
    /// Output folder: `scene.xml` and `meshes/`.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `hugs sim export`.
pub fn export(args: ExportArgs) -> anyhow::Result<()> {
    let (config, loaded) = args.grasps.load()?;
    let Some(row) = loaded.rows.get(args.row) else {
        bail!(
            "{} has {} rows; --row {} is out of range",
            args.grasps.input.display(),
            loaded.rows.len(),
            args.row
        );
    };
    let scene = loaded.scene(&row.scene_id)?;
    let pieces = scene_pieces(scene)?;
    let hands = row_hands(&loaded.hands, row)?;
    let path = hugs_sim::export_scene(hands, scene, &pieces, &config, row, &args.out)
        .with_context(|| format!("exporting row {} to {}", args.row, args.out.display()))?;
    println!("{}", path.display());
    eprintln!(
        "open it with: python -m mujoco.viewer --mjcf {}  (keyframes: pregrasp, grasp, squeeze)",
        path.display()
    );
    Ok(())
}

/// Arguments of `hugs sim touches`.
#[derive(Args, Debug)]
pub struct TouchesArgs {
    #[command(flatten)]
    pub grasps: GraspInput,
    /// Every row, not only the validated ones.
    #[arg(long)]
    pub all: bool,
    /// One JSON object per row on stdout instead of the summary.
    #[arg(long)]
    pub json: bool,
}

/// Runs `hugs sim touches`: for each (validated) row, what of each hand touches the object by
/// MuJoCo's geom distance with the hands set at the grasp and at the squeeze keyframe (object at
/// rest in its scene pose): the bodies within 1 mm and the deepest penetration, and MuJoCo's own
/// contact list.
pub fn touches(args: TouchesArgs) -> anyhow::Result<()> {
    let (config, loaded) = args.grasps.load()?;
    let mut scenes: std::collections::HashMap<(String, bool), hugs_sim::LiftScene> = Default::default();
    let (mut rows, mut touching, mut shallow) = (0usize, 0usize, 0usize);
    let mut depths = Vec::new();
    for row in loaded.rows.iter().filter(|r| args.all || r.success == Some(true)) {
        let key = (row.scene_id.clone(), row.left.is_some() && row.right.is_some());
        if !scenes.contains_key(&key) {
            let scene = loaded.scene(&row.scene_id)?;
            let pieces = scene_pieces(scene)?;
            let hands = row_hands(&loaded.hands, row)?;
            scenes.insert(key.clone(), hugs_sim::LiftScene::build(hands, scene, &pieces, &config)?);
        }
        let lift = &scenes[&key];
        let mut data = lift.new_data();
        let mut at = Vec::new();
        let mut contacts = Vec::new();
        for phase in [1, 2] {
            lift.set_phase(&mut data, row, phase)?;
            at.push(lift.touches(&mut data, row.mode));
            contacts.push(lift.object_contacts(&data));
        }
        let grasp = &at[0];
        let deepest = grasp.iter().map(|t| t.penetration).fold(0.0, f64::max);
        rows += 1;
        touching += usize::from(grasp.iter().all(|t| t.fingertips_touch(config.min_grasp_tips)));
        shallow += usize::from(deepest <= config.max_grasp_penetration);
        depths.push(deepest);
        if args.json {
            let per_hand = |t: &Vec<hugs_sim::Touch>| -> Vec<serde_json::Value> {
                t.iter()
                    .map(|t| {
                        serde_json::json!({
                            "bodies": t.bodies, "tips": t.tips, "active_tips": t.active,
                            "penetration_m": t.penetration,
                        })
                    })
                    .collect()
            };
            let listed = |c: &Vec<(String, f64)>| -> Vec<serde_json::Value> {
                c.iter().map(|(body, d)| serde_json::json!({"body": body, "penetration_m": d})).collect()
            };
            println!(
                "{}",
                serde_json::json!({
                    "scene_id": row.scene_id, "attempt_index": row.attempt_index, "mode": row.mode.name(),
                    "success": row.success, "grasp": per_hand(&at[0]), "squeeze": per_hand(&at[1]),
                    "grasp_contacts": listed(&contacts[0]), "squeeze_contacts": listed(&contacts[1]),
                })
            );
        }
    }
    if !args.json {
        depths.sort_by(f64::total_cmp);
        let median = depths.get(depths.len() / 2).copied().unwrap_or(0.0);
        let worst = depths.last().copied().unwrap_or(0.0);
        let mm = hugs_sim::TOUCH_DISTANCE * 1e3;
        let (tips, deep) = (config.min_grasp_tips, config.max_grasp_penetration * 1e3);
        println!("rows: {rows}");
        println!(
            "rows where every hand has >= {tips} active fingertips within {mm} mm of the object at the grasp keyframe: {touching}"
        );
        println!("rows whose deepest penetration at the grasp keyframe is <= {deep} mm: {shallow}");
        println!(
            "deepest penetration at the grasp keyframe: median {:.2} mm, max {:.2} mm",
            median * 1e3,
            worst * 1e3
        );
    }
    Ok(())
}
