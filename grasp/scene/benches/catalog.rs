//! Catalog benchmark at DGN_2k's size: 2,400 procedural objects × up to 6 poses × 12 scales.
//! Reports wall time and peak memory (VmHWM). Run: `cargo bench -p hugs-scene --bench catalog`
//! (`HUGS_BENCH_OBJECTS=N` changes the object count).

use std::time::Instant;

use hugs_dataset::write_catalog;
use hugs_scene::{CatalogOptions, ObjectSource, build_catalog};

fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn main() {
    let n: usize = std::env::var("HUGS_BENCH_OBJECTS").ok().and_then(|s| s.parse().ok()).unwrap_or(2400);
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = CatalogOptions::new(dir.path().join("objects"));
    let t0 = Instant::now();
    let catalog = build_catalog(&ObjectSource::Builtin(n), &opts).expect("catalog");
    let built = t0.elapsed().as_secs_f64();
    let out = dir.path().join("scenes.parquet");
    write_catalog(&catalog.scenes, &out).expect("write");
    let total = t0.elapsed().as_secs_f64();
    println!(
        "catalog: {} objects ({} skipped), {} scenes; build {:.2} s, build+write {:.2} s, peak RSS {:.0} MiB, {} threads",
        catalog.objects.len(),
        catalog.skipped.len(),
        catalog.scenes.len(),
        built,
        total,
        peak_rss_mib().unwrap_or(f64::NAN),
        rayon::current_num_threads()
    );
}
