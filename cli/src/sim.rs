//! `hugs sim export`: one row of a grasp file as a standalone MJCF scene.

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
