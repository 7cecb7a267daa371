//! What a generator is judged by (paper §4.3): availability precision and recall over held-out
//! (scene, mode) pairs, and the lift-test success of its sampled grasps by mode and scale. The
//! sampled grasps become grasp rows here ([`grasp_rows`]); the lift test itself is the filter's.

use std::collections::{BTreeMap, HashMap};

use hugs_hand::{Hand, HandSet, pose_to_xyzq};
use hugs_schemas::{ContactMode, GraspRow, HandPose, PriorMethod, Real, hand_column};
use nalgebra::Isometry3;
use serde::Serialize;

use crate::model::{HandSample, Sampled};

/// One point of the availability precision-recall curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PrPoint {
    /// A (scene, mode) pair is predicted available when its score is at least this.
    pub threshold: Real,
    /// Of the predicted pairs, the share that are available (1 when none is predicted).
    pub precision: Real,
    /// Of the available pairs, the share predicted (1 when none is available).
    pub recall: Real,
    /// Their harmonic mean.
    pub f1: Real,
    /// Pairs predicted available.
    pub predicted: usize,
}

/// Precision and recall at `threshold` of (score, available) pairs.
pub fn at_threshold(scored: &[(Real, bool)], threshold: Real) -> PrPoint {
    let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
    for &(s, a) in scored {
        match (s >= threshold, a) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, true) => fn_ += 1,
            (false, false) => {}
        }
    }
    let share = |num: usize, den: usize| if den == 0 { 1.0 } else { num as Real / den as Real };
    let (precision, recall) = (share(tp, tp + fp), share(tp, tp + fn_));
    let f1 = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    PrPoint { threshold, precision, recall, f1, predicted: tp + fp }
}

/// The curve at thresholds 0, 0.01, …, 1.
pub fn pr_curve(scored: &[(Real, bool)]) -> Vec<PrPoint> {
    (0..=100).map(|k| at_threshold(scored, k as Real / 100.0)).collect()
}

/// A hand's row pose of a sampled hand: base poses from the index-MCP frames, joints made
/// feasible (locked joints at their open value, limits, couplings).
fn hand_pose(hand: &Hand, s: &HandSample) -> HandPose {
    let wrist = |m: &Isometry3<Real>| pose_to_xyzq(&hand.base_from_index_mcp(m));
    let q = |k: usize| {
        let mut q = s.qpos[k].clone();
        hand.project_feasible(&mut q);
        q
    };
    HandPose {
        pregrasp_wrist: wrist(&s.pregrasp),
        grasp_wrist: wrist(&s.grasp),
        squeeze_wrist: wrist(&s.squeeze),
        pregrasp_qpos: q(0),
        grasp_qpos: q(1),
        squeeze_qpos: q(2),
    }
}

/// Grasp rows of one scene's samples (modes in the order given, each its samples in order;
/// attempt indices count from 0 across them): `prior_method` `distilled`, the optimizer's
/// columns unknown, the simulation's empty. A bimanual sample needs `hands`' left hand.
pub fn grasp_rows(
    scene_id: &str,
    samples: &[(ContactMode, Vec<Sampled>)],
    hands: &HandSet,
    run_id: &str,
    job_id: &str,
) -> Vec<GraspRow> {
    let right = hands.single();
    let names = [right.name(), hands.left().map_or("", |l| l.name())];
    let mut rows = Vec::new();
    for (mode, drawn) in samples {
        for s in drawn {
            let left = match (&s.left, hands.left()) {
                (Some(l), Some(hand)) => Some(hand_pose(hand, l)),
                _ => None,
            };
            if mode.is_bimanual() && left.is_none() {
                continue;
            }
            rows.push(GraspRow {
                right: Some(hand_pose(right, &s.right)),
                left,
                ..GraspRow::new(
                    run_id,
                    job_id,
                    "",
                    scene_id,
                    rows.len() as u32,
                    0,
                    &hand_column(names, *mode),
                    *mode,
                    PriorMethod::Distilled,
                )
                .without_energies()
            });
        }
    }
    rows
}

/// Lift-test outcomes of one (mode, scale bin).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Cell {
    /// Grasps tested.
    pub tested: usize,
    /// Grasps that held.
    pub validated: usize,
    /// Failed grasps by failure reason.
    pub failures: BTreeMap<String, usize>,
}

impl Cell {
    /// Success rate (0 when nothing was tested).
    pub fn rate(&self) -> Real {
        if self.tested == 0 { 0.0 } else { self.validated as Real / self.tested as Real }
    }

    fn add(&mut self, row: &GraspRow) {
        self.tested += 1;
        if row.success == Some(true) {
            self.validated += 1;
        } else {
            let why = row.failure_reason.map_or("not simulated", |f| f.name());
            *self.failures.entry(why.to_string()).or_default() += 1;
        }
    }
}

/// Outcomes of filtered rows per (mode, half-diagonal in µm), with `None` as the mode's or the
/// bin's total: keys (Some(mode), Some(bin)), (Some(mode), None), (None, Some(bin)) and
/// (None, None).
pub fn success_table(
    rows: &[GraspRow],
    half_diagonal: &HashMap<String, Real>,
) -> BTreeMap<(Option<ContactMode>, Option<i64>), Cell> {
    let mut table: BTreeMap<(Option<ContactMode>, Option<i64>), Cell> = BTreeMap::new();
    for r in rows {
        let bin = half_diagonal.get(&r.scene_id).map(|&h| hugs_dataset::bin_um(h)).unwrap_or(0);
        for key in [(Some(r.mode), Some(bin)), (Some(r.mode), None), (None, Some(bin)), (None, None)] {
            table.entry(key).or_default().add(r);
        }
    }
    table
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precision_and_recall_count_pairs() {
        let scored = [(0.95, true), (0.92, false), (0.5, true), (0.1, false), (0.99, true)];
        let p = at_threshold(&scored, 0.9);
        assert_eq!(p.predicted, 3);
        assert!((p.precision - 2.0 / 3.0).abs() < 1e-12 && (p.recall - 2.0 / 3.0).abs() < 1e-12);
        assert!((p.f1 - 2.0 / 3.0).abs() < 1e-12);
        let curve = pr_curve(&scored);
        assert_eq!(curve.len(), 101);
        assert_eq!((curve[0].recall, curve[0].predicted), (1.0, 5));
        assert_eq!((curve[100].precision, curve[100].predicted), (1.0, 0));
        assert!(curve.windows(2).all(|w| w[1].recall <= w[0].recall));
    }
}
