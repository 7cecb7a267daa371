//! `hugs scenes build` and the catalog summary.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use hugs_scene::{CatalogOptions, ObjectSource, Skipped};
use hugs_schemas::SceneRow;

/// Arguments of `hugs scenes build`.
#[derive(clap::Args, Debug)]
pub struct BuildArgs {
    /// Objects: `builtin` (the 48 built-in objects), `builtin:N`, a directory of OBJ/STL/PLY files,
    /// or `dgn2k:<DIR>` for the DGN_2k layout.
    #[arg(long, default_value = "builtin")]
    pub objects: ObjectSource,
    /// Output catalog file (Parquet).
    #[arg(long)]
    pub out: PathBuf,
    /// Stable poses kept per object, most probable first.
    #[arg(long, default_value_t = 6)]
    pub max_poses: usize,
    /// Where built-in (and DGN piece-union) objects are written as OBJ files
    /// [default: `objects/` next to the catalog].
    #[arg(long)]
    pub objects_dir: Option<PathBuf>,
}

/// Builds and writes the catalog, then prints its summary on stdout.
pub fn build(args: BuildArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.max_poses >= 1, "--max-poses must be at least 1");
    let objects_dir = args.objects_dir.clone().unwrap_or_else(|| {
        args.out
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map(|p| p.join("objects"))
            .unwrap_or_else(|| "objects".into())
    });
    let mut opts = CatalogOptions::new(objects_dir);
    opts.max_poses = args.max_poses;
    let t0 = Instant::now();
    let catalog = hugs_scene::build_catalog(&args.objects, &opts).context("building the scene catalog")?;
    anyhow::ensure!(
        !catalog.scenes.is_empty(),
        "no usable object: all {} were skipped:\n{}",
        catalog.skipped.len(),
        catalog
            .skipped
            .iter()
            .map(|s| format!("  {}: {}", s.object, s.reason))
            .collect::<Vec<_>>()
            .join("\n")
    );
    hugs_dataset::write_catalog(&catalog.scenes, &args.out)?;
    tracing::info!(
        scenes = catalog.scenes.len(),
        seconds = format!("{:.2}", t0.elapsed().as_secs_f64()),
        "wrote {}",
        args.out.display()
    );
    let repaired = catalog.objects.iter().filter(|o| o.repairs.any()).count();
    print!("{}", summary(&catalog.scenes, &catalog.skipped));
    if repaired > 0 {
        println!("repaired objects: {repaired} (winding, duplicate vertices or collapsed faces)");
    }
    println!("catalog: {}", args.out.display());
    Ok(())
}

/// A human summary: objects, skipped objects with reasons, scenes, scenes per scale.
pub fn summary(scenes: &[SceneRow], skipped: &[Skipped]) -> String {
    let mut s = String::new();
    let objects: std::collections::BTreeSet<&str> = scenes.iter().map(|r| r.object_id.as_str()).collect();
    let _ = writeln!(s, "objects: {}", objects.len());
    let _ = writeln!(s, "skipped objects: {}", skipped.len());
    for k in skipped {
        let _ = writeln!(s, "  {}: {}", k.object, k.reason);
    }
    let _ = writeln!(s, "scenes: {}", scenes.len());
    let mut per_scale: BTreeMap<i64, usize> = BTreeMap::new();
    for r in scenes {
        *per_scale.entry((r.half_diagonal * 1000.0).round() as i64).or_default() += 1;
    }
    let _ = writeln!(s, "scenes per half-diagonal:");
    for (mm, n) in per_scale {
        let _ = writeln!(s, "  {:>5.3} m  {n}", mm as f64 / 1000.0);
    }
    s
}
