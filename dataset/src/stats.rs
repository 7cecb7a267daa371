//! Statistics of a run (docs/design.md §8): per job and aggregated per (hand, mode, scale bin) —
//! budget, attempts, optimizer convergence, validated grasps, success rate and pose diversity —
//! and the `stats/*.parquet` files.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use hugs_schemas::{ContactMode, Real, StatsRow, stats_schema, stats_to_batch};
use nalgebra::DMatrix;

use crate::{Attempt, FileError};

/// Explained-variance ratio of the first principal component of `vectors` (rows), from the
/// eigenvalues of the centred Gram matrix (the same non-zero spectrum as the covariance, and
/// smaller when there are fewer grasps than dimensions). None for fewer than two vectors or
/// vectors of different lengths; 1 when they are all equal.
pub fn first_component_ratio(vectors: &[Vec<Real>]) -> Option<Real> {
    let n = vectors.len();
    let d = vectors.first()?.len();
    if n < 2 || d == 0 || vectors.iter().any(|v| v.len() != d) {
        return None;
    }
    let mut x = DMatrix::<Real>::from_fn(n, d, |i, j| vectors[i][j]);
    for j in 0..d {
        let mean = x.column(j).mean();
        x.column_mut(j).add_scalar_mut(-mean);
    }
    let gram = &x * x.transpose();
    let trace = gram.trace();
    if trace.is_nan() || trace <= 1e-18 {
        return Some(1.0);
    }
    let eig = gram.symmetric_eigenvalues();
    let top = eig.iter().copied().fold(Real::MIN, Real::max);
    Some((top / trace).clamp(0.0, 1.0))
}

/// The key of a scale bin: its half-diagonal in whole micrometres (statistics rows are grouped by
/// it, so that bins compare exactly).
pub fn bin_um(half_diagonal_m: Real) -> i64 {
    (half_diagonal_m * 1e6).round() as i64
}

/// Statistics of one job's rows, one per (hand, mode, scale bin); `scale_of` maps a scene id to
/// its half-diagonal (rows of scenes it does not know are counted in bin 0), `converged` says
/// whether a row met the optimizer's convergence thresholds. The diversity measure takes each
/// validated row's [`Attempt::pose`]: per hand used, the grasp wrist pose (position and
/// quaternion) and the grasp joints. The CPU seconds are the rows' sums, the sink's
/// (`sink_cpu_s`, the whole shard's) shared by the rows.
pub fn job_stats(
    run_id: &str,
    job_id: Option<&str>,
    rows: &[Attempt],
    sink_cpu_s: Real,
    scale_of: impl Fn(&str) -> Option<Real>,
    converged: impl Fn(&Attempt) -> bool,
) -> Vec<StatsRow> {
    let sink_per_row = sink_cpu_s / rows.len().max(1) as Real;
    // (hand, mode, bin in µm) → rows
    let mut cells: BTreeMap<(String, ContactMode, i64), Vec<&Attempt>> = BTreeMap::new();
    for r in rows {
        let bin = scale_of(&r.scene_id).unwrap_or(0.0);
        cells.entry((r.hand.clone(), r.mode, bin_um(bin))).or_default().push(r);
    }
    cells
        .into_iter()
        .map(|((hand, mode, bin_um), members)| {
            let attempts = members.len() as u64;
            let validated: Vec<&&Attempt> = members.iter().filter(|r| r.success == Some(true)).collect();
            let mut by_scene: BTreeMap<&str, Vec<Vec<Real>>> = BTreeMap::new();
            for r in &validated {
                by_scene.entry(r.scene_id.as_str()).or_default().push(r.pose.clone());
            }
            let ratios: Vec<Real> = by_scene.values().filter_map(|v| first_component_ratio(v)).collect();
            let cpu = |k: usize| members.iter().map(|r| r.cpu_s[k]).sum::<Real>();
            StatsRow {
                run_id: run_id.to_string(),
                job_id: job_id.map(str::to_string),
                hand,
                mode,
                scale_bin_m: bin_um as Real / 1e6,
                budget: attempts,
                attempts,
                converged: members.iter().filter(|r| converged(r)).count() as u64,
                validated: validated.len() as u64,
                success_rate: validated.len() as Real / attempts.max(1) as Real,
                pose_diversity: (!ratios.is_empty())
                    .then(|| ratios.iter().sum::<Real>() / ratios.len() as Real),
                pose_diversity_scenes: ratios.len() as u64,
                prior_cpu_s: cpu(0),
                optimize_cpu_s: cpu(1),
                filter_cpu_s: cpu(2),
                sink_cpu_s: sink_per_row * attempts as Real,
            }
        })
        .collect()
}

/// Merges statistics rows (of jobs) into one row per (hand, mode, scale bin), `job_id` None.
/// Pose diversity is averaged over the scenes of all merged rows.
pub fn aggregate<'a>(run_id: &str, rows: impl IntoIterator<Item = &'a StatsRow>) -> Vec<StatsRow> {
    let mut cells: BTreeMap<(String, ContactMode, i64), StatsRow> = BTreeMap::new();
    let mut div_sum: BTreeMap<(String, ContactMode, i64), Real> = BTreeMap::new();
    for r in rows {
        let k = (r.hand.clone(), r.mode, bin_um(r.scale_bin_m));
        let c = cells.entry(k.clone()).or_insert_with(|| StatsRow {
            run_id: run_id.to_string(),
            job_id: None,
            hand: r.hand.clone(),
            mode: r.mode,
            scale_bin_m: r.scale_bin_m,
            budget: 0,
            attempts: 0,
            converged: 0,
            validated: 0,
            success_rate: 0.0,
            pose_diversity: None,
            pose_diversity_scenes: 0,
            prior_cpu_s: 0.0,
            optimize_cpu_s: 0.0,
            filter_cpu_s: 0.0,
            sink_cpu_s: 0.0,
        });
        c.budget += r.budget;
        c.attempts += r.attempts;
        c.converged += r.converged;
        c.validated += r.validated;
        c.pose_diversity_scenes += r.pose_diversity_scenes;
        c.prior_cpu_s += r.prior_cpu_s;
        c.optimize_cpu_s += r.optimize_cpu_s;
        c.filter_cpu_s += r.filter_cpu_s;
        c.sink_cpu_s += r.sink_cpu_s;
        if let Some(d) = r.pose_diversity {
            *div_sum.entry(k).or_default() += d * r.pose_diversity_scenes as Real;
        }
    }
    cells
        .into_iter()
        .map(|(k, mut c)| {
            c.success_rate = c.validated as Real / c.attempts.max(1) as Real;
            if c.pose_diversity_scenes > 0 {
                c.pose_diversity =
                    Some(div_sum.get(&k).copied().unwrap_or(0.0) / c.pose_diversity_scenes as Real);
            }
            c
        })
        .collect()
}

/// Writes statistics rows to a Parquet file (zstd), atomically.
pub fn write_stats(path: &Path, rows: &[StatsRow]) -> Result<(), FileError> {
    let batch =
        stats_to_batch(rows).map_err(|e| FileError::Schema { path: path.to_owned(), message: e.to_string() });
    crate::write_parquet(path, Arc::new(stats_schema()), [batch])
}

#[cfg(test)]
mod tests {
    use super::*;
    use hugs_schemas::{GraspRow, HandPose, PriorMethod};

    fn row(scene: &str, attempt: u32, mode: ContactMode, ok: bool, x: Real) -> Attempt {
        let mut r = GraspRow::new("r", "j", "w", scene, attempt, 1, "shadow", mode, PriorMethod::HeurMulti);
        r.right = Some(HandPose {
            pregrasp_wrist: [0.0; 7],
            grasp_wrist: [x, 2.0 * x, 0.0, 1.0, 0.0, 0.0, 0.0],
            squeeze_wrist: [0.0; 7],
            pregrasp_qpos: vec![0.0; 2],
            grasp_qpos: vec![x * x, 0.0],
            squeeze_qpos: vec![0.0; 2],
        });
        r.simulated = true;
        r.success = Some(ok);
        r.fc_residual = if ok { 0.1 } else { 2.0 };
        r.prior_cpu_s = 0.001;
        r.optimize_cpu_s = 0.1;
        r.filter_cpu_s = if mode.is_bimanual() { 0.4 } else { 0.2 };
        Attempt::from(&r)
    }

    #[test]
    fn job_stats_count_and_aggregate_merges() {
        let rows = vec![
            row("a", 0, ContactMode::SingleTwo, true, 0.0),
            row("a", 1, ContactMode::SingleTwo, true, 1.0),
            row("a", 2, ContactMode::SingleTwo, false, 2.0),
            row("b", 0, ContactMode::SingleTwo, true, 0.0),
            row("b", 1, ContactMode::BothFull, false, 0.0),
        ];
        let scale = |s: &str| Some(if s == "a" { 0.06 } else { 0.02 });
        let st = job_stats("r", Some("j"), &rows, 0.05, scale, |r| r.fc_residual <= 0.5);
        assert_eq!(st.len(), 3);
        let a = st.iter().find(|s| s.scale_bin_m == 0.06).expect("bin 0.06");
        assert_eq!((a.attempts, a.validated, a.converged), (3, 2, 2));
        // CPU seconds: the rows' sums, the shard's sink cost shared by its five rows.
        let close = |x: Real, y: Real| (x - y).abs() < 1e-12;
        assert!(close(a.prior_cpu_s, 0.003) && close(a.optimize_cpu_s, 0.3) && close(a.filter_cpu_s, 0.6));
        assert!(close(a.sink_cpu_s, 0.03) && close(a.cpu_s(), 0.933));
        assert!(close(st.iter().map(|s| s.sink_cpu_s).sum::<Real>(), 0.05));
        assert_eq!(a.pose_diversity_scenes, 1);
        // Two points: all variance on one component.
        assert!((a.pose_diversity.expect("diversity") - 1.0).abs() < 1e-12);
        let agg = aggregate("r", st.iter().chain(st.iter()));
        assert_eq!(agg.len(), 3);
        let a2 = agg.iter().find(|s| s.scale_bin_m == 0.06).expect("bin");
        assert_eq!((a2.attempts, a2.validated, a2.pose_diversity_scenes), (6, 4, 2));
        assert!(close(a2.filter_cpu_s, 1.2) && close(a2.sink_cpu_s, 0.06));
        assert!((a2.success_rate - 4.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn first_component_ratio_of_a_plane_and_a_line() {
        let line: Vec<Vec<Real>> = (0..5).map(|i| vec![i as Real, 2.0 * i as Real]).collect();
        assert!((first_component_ratio(&line).expect("ratio") - 1.0).abs() < 1e-12);
        let square = vec![vec![1.0, 0.0], vec![-1.0, 0.0], vec![0.0, 1.0], vec![0.0, -1.0]];
        assert!((first_component_ratio(&square).expect("ratio") - 0.5).abs() < 1e-12);
        assert_eq!(first_component_ratio(&line[..1]), None);
    }
}
