//! `hugs scenes build` and the catalog summary.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use hugs_scene::{CatalogOptions, ObjectSource};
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
    /// Where every object is written as `<id>.obj`, with its convex pieces in `<id>.pieces/`
    /// [default: `objects/` next to the catalog].
    #[arg(long)]
    pub objects_dir: Option<PathBuf>,
    /// Refuse open or non-manifold meshes instead of remeshing them into solids.
    #[arg(long)]
    pub no_repair: bool,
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
    opts.preparation.repair = !args.no_repair;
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
    let skipped: Vec<(String, String)> =
        catalog.skipped.iter().map(|s| (s.object.clone(), s.reason.clone())).collect();
    hugs_dataset::write_catalog_noting(&catalog.scenes, &skipped, &args.out)?;
    tracing::info!(
        scenes = catalog.scenes.len(),
        seconds = format!("{:.2}", t0.elapsed().as_secs_f64()),
        "wrote {}",
        args.out.display()
    );
    print!("{}", summary(&catalog.scenes, &skipped));
    print!("{}", preparation_report(&catalog));
    println!("catalog: {}", args.out.display());
    Ok(())
}

/// What the build repaired (object by object), how the solids were made, and the files it ignored.
pub fn preparation_report(catalog: &hugs_scene::Catalog) -> String {
    let mut s = String::new();
    let repaired: Vec<_> = catalog.objects.iter().filter(|o| o.repairs.any()).collect();
    if !repaired.is_empty() {
        let _ = writeln!(s, "repaired objects: {}", repaired.len());
        for o in repaired {
            let _ = writeln!(s, "  {}: {}", o.id, o.repairs.describe());
        }
    }
    let mut sources: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    for o in &catalog.objects {
        let e = sources.entry(o.source.as_str()).or_default();
        e.0 += 1;
        e.1 += o.pieces;
    }
    let _ = writeln!(s, "solids (objects, convex pieces):");
    for (source, (objects, pieces)) in sources {
        let _ = writeln!(s, "  {source:<9} {objects:>5} {pieces:>6}");
    }
    if !catalog.ignored.is_empty() {
        let _ = writeln!(s, "ignored files (not .obj, .stl or .ply): {}", catalog.ignored.len());
        for p in &catalog.ignored {
            let _ = writeln!(s, "  {}", p.display());
        }
    }
    s
}

/// `hugs scenes summary`: the summary of a written catalog, with the objects its build skipped.
pub fn print_summary(catalog: &std::path::Path) -> anyhow::Result<()> {
    let read = || format!("reading catalog {}", catalog.display());
    let rows = hugs_dataset::read_catalog(catalog).with_context(read)?;
    let skipped = hugs_dataset::read_catalog_skipped(catalog).with_context(read)?;
    print!("{}", summary(&rows, &skipped));
    Ok(())
}

/// A human summary: objects, skipped objects with reasons, scenes, scenes per scale.
pub fn summary(scenes: &[SceneRow], skipped: &[(String, String)]) -> String {
    let mut s = String::new();
    let objects: std::collections::BTreeSet<&str> = scenes.iter().map(|r| r.object_id.as_str()).collect();
    let _ = writeln!(s, "objects: {}", objects.len());
    let _ = writeln!(s, "skipped objects: {}", skipped.len());
    for (object, reason) in skipped {
        let _ = writeln!(s, "  {object}: {reason}");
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
