//! Evaluation of a learned prior on held-out objects: mode prediction against the empirical mode
//! distribution (KL, soft precision, soft recall; the paper's appendix) with fitted scale rules
//! as the baseline, and the pose head's wrists against the demonstrations.

use std::collections::BTreeMap;

use hugs_schemas::{ContactMode, Real};

use crate::data::{Dataset, unpack_hand};
use crate::learned::{LearnedPrior, QueryParams, Wrist};
use crate::{PriorError, ScaleRules};

/// KL(q‖p), soft precision and soft recall of a predicted mode distribution `p` against the
/// empirical `q` (the paper's appendix): KL = Σ q log(q/p) with p floored at 1e-6 and
/// renormalized; SoftPrec = Σ_{t: q_t > 0} p_t; SoftRec = Σ of q over the |{t: q_t > 0}| modes
/// of largest p (ties to the lower id).
pub fn mode_metrics(p: &[Real; 5], q: &[Real; 5]) -> [Real; 3] {
    let floor: Vec<Real> = p.iter().map(|v| v.max(1e-6)).collect();
    let z: Real = floor.iter().sum();
    let kl = q.iter().zip(&floor).filter(|(q, _)| **q > 0.0).map(|(q, p)| q * (q / (p / z)).ln()).sum();
    let prec = p.iter().zip(q).filter(|(_, q)| **q > 0.0).map(|(p, _)| *p).sum();
    let k = q.iter().filter(|v| **v > 0.0).count();
    let mut order: Vec<usize> = (0..5).collect();
    order.sort_by(|&a, &b| p[b].total_cmp(&p[a]).then(a.cmp(&b)));
    let rec = order.iter().take(k).map(|&i| q[i]).sum();
    [kl, prec, rec]
}

/// One wrist's nearest partner, as [`nearest_wrists`] finds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NearestWrist {
    /// Index-MCP distance, metres (bimanual: the larger of the two hands').
    pub distance: Real,
    /// Rotation angle, radians (bimanual: the larger).
    pub angle: Real,
    /// Some wrist of the other set is within both of the `unit`s at once.
    pub close: bool,
}

/// For each wrist of `from`, the wrist of `to` nearest to it (a prior's wrists against the
/// demonstrations of the same posed object and mode, or the other way round) in the pose metric
/// distance / `unit.0` + angle / `unit.1`, which weighs position and rotation alike: a pair
/// matched by position alone can be the right place with the hand turned any way. Empty when
/// `to` is.
pub fn nearest_wrists(from: &[Wrist], to: &[Wrist], unit: (Real, Real)) -> Vec<NearestWrist> {
    let gap = |a: &Wrist, b: &Wrist| {
        let hand = |x: &(nalgebra::UnitQuaternion<Real>, nalgebra::Vector3<Real>),
                    y: &(nalgebra::UnitQuaternion<Real>, nalgebra::Vector3<Real>)| {
            ((x.1 - y.1).norm(), x.0.angle_to(&y.0))
        };
        let r = hand(&a.right, &b.right);
        match (&a.left, &b.left) {
            (Some(la), Some(lb)) => {
                let l = hand(la, lb);
                (r.0.max(l.0), r.1.max(l.1))
            }
            _ => r,
        }
    };
    let metric = |g: &(Real, Real)| g.0 / unit.0 + g.1 / unit.1;
    from.iter()
        .filter_map(|w| {
            let gaps: Vec<(Real, Real)> = to.iter().map(|d| gap(w, d)).collect();
            let best = gaps.iter().min_by(|a, b| metric(a).total_cmp(&metric(b)))?;
            Some(NearestWrist {
                distance: best.0,
                angle: best.1,
                close: gaps.iter().any(|g| g.0 <= unit.0 && g.1 <= unit.1),
            })
        })
        .collect()
}

/// One direction of [`nearest_wrists`], summarized: how many, the median distance and
/// rotation, and the share with a partner within [`CLOSE_M`] and [`CLOSE_RAD`].
pub struct Nearest {
    /// How many.
    pub count: usize,
    /// Median index-MCP distance, m.
    pub distance: f64,
    /// Median rotation, rad.
    pub angle: f64,
    /// Share with a partner within [`CLOSE_M`] and [`CLOSE_RAD`].
    pub close: f64,
}

impl Nearest {
    /// The summary of one direction.
    pub fn of(near: &[NearestWrist]) -> Nearest {
        let median = |pick: fn(&NearestWrist) -> f64| {
            let mut v: Vec<f64> = near.iter().map(pick).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        let close = near.iter().filter(|e| e.close).count();
        Nearest {
            count: near.len(),
            distance: median(|e| e.distance),
            angle: median(|e| e.angle),
            close: close as f64 / near.len().max(1) as f64,
        }
    }
}

/// Per mode: each retained wrist against the nearest demonstration (are the proposals near
/// grasps that held?) and each demonstration against the nearest retained wrist (does some
/// proposal come near each grasp that held?).
pub struct WristSummary {
    /// The mode.
    pub mode: ContactMode,
    /// Each retained wrist against the nearest demonstration.
    pub wrist_to_demo: Nearest,
    /// Each demonstration against the nearest retained wrist.
    pub demo_to_wrist: Nearest,
}

/// Per mode with both directions non-empty, the summary of [`wrist_errors`].
pub fn wrist_summary(errors: &WristErrors) -> Vec<WristSummary> {
    errors
        .iter()
        .filter(|(_, (to_demo, to_wrist))| !to_demo.is_empty() && !to_wrist.is_empty())
        .map(|(&mode, (to_demo, to_wrist))| WristSummary {
            mode,
            wrist_to_demo: Nearest::of(to_demo),
            demo_to_wrist: Nearest::of(to_wrist),
        })
        .collect()
}

/// Per mode: (each retained wrist → nearest demonstration, each demonstration → nearest
/// retained wrist), as [`nearest_wrists`] gives them.
pub type WristErrors = BTreeMap<ContactMode, (Vec<NearestWrist>, Vec<NearestWrist>)>;

/// A retained wrist this near a demonstration (index-MCP distance, rotation) counts as close:
/// about where `--example given_wrists` shows attempts still starting as well as from the
/// demonstration itself. They are also the units of the pose metric that pairs wrists.
pub const CLOSE_M: f64 = 0.02;
/// See [`CLOSE_M`].
pub const CLOSE_RAD: f64 = 0.3;

/// The pose head on a set of posed objects: for every posed object and mode with
/// demonstrations, the prior's retained wrists (default query, seeded by the object's index)
/// against those demonstrations, both ways.
pub fn wrist_errors(prior: &LearnedPrior, test: &Dataset) -> Result<WristErrors, PriorError> {
    let mut demos: BTreeMap<usize, BTreeMap<ContactMode, Vec<Wrist>>> = BTreeMap::new();
    for g in &test.grasps {
        let right = unpack_hand(&g.pose, 0);
        let left = g.mode.is_bimanual().then(|| unpack_hand(&g.pose, 1));
        demos.entry(g.object).or_default().entry(g.mode).or_default().push(Wrist { right, left, score: 0.0 });
    }
    let mut out = WristErrors::new();
    for (i, by_mode) in &demos {
        let o = &test.objects[*i];
        let pts: Vec<nalgebra::Vector3<f64>> =
            o.points.iter().map(|p| nalgebra::Vector3::from(*p).cast()).collect();
        let modes: Vec<ContactMode> = by_mode.keys().copied().collect();
        let params = QueryParams { seed: *i as u64, ..QueryParams::default() };
        let (wrists, c) = prior.wrists(&pts, 1.0, &modes, &params)?;
        for (m, list) in wrists {
            let placed: Vec<Wrist> = list.into_iter().map(|w| w.translated(&c)).collect();
            let (to_demo, to_wrist) = out.entry(m).or_default();
            to_demo.extend(nearest_wrists(&placed, &by_mode[&m], (CLOSE_M, CLOSE_RAD)));
            to_wrist.extend(nearest_wrists(&by_mode[&m], &placed, (CLOSE_M, CLOSE_RAD)));
        }
    }
    Ok(out)
}

/// Mean mode-prediction metrics ([`mode_metrics`]: KL, soft precision, soft recall) over the
/// labelled posed objects of `test`, of the learned prior and of scale rules fitted on `train`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModePrediction {
    /// Labelled held-out posed objects.
    pub objects: usize,
    /// The learned prior's mode head.
    pub learned: [Real; 3],
    /// Scale rules fitted on the training split (bins of a factor 15^(1/11)).
    pub scale_rules: [Real; 3],
}

/// The mode head of `prior` and scale rules fitted on `train`, on the labelled posed objects of
/// `test`.
pub fn mode_prediction(
    prior: &LearnedPrior,
    train: &Dataset,
    test: &Dataset,
) -> Result<ModePrediction, PriorError> {
    let demos = train.grasps.iter().map(|g| (f64::from(train.objects[g.object].half_diagonal), g.mode));
    let rules = ScaleRules::fit_binned("train split", demos, 15f64.powf(1.0 / 11.0));
    let mut sums = [[0.0f64; 3]; 2];
    let mut n = 0usize;
    for (_, o, q) in test.labelled() {
        let q = q.map(f64::from);
        let pts: Vec<nalgebra::Vector3<f64>> =
            o.points.iter().map(|p| nalgebra::Vector3::from(*p).cast()).collect();
        let learned = prior.mode_distribution(&pts, 1.0)?;
        let dist = rules.bin(f64::from(o.half_diagonal))?.distribution();
        let scale: [f64; 5] = std::array::from_fn(|i| dist[i].1);
        for (k, p) in [learned, scale].iter().enumerate() {
            let m = mode_metrics(p, &q);
            for i in 0..3 {
                sums[k][i] += m[i];
            }
        }
        n += 1;
    }
    let mean = |k: usize| sums[k].map(|v| v / n.max(1) as f64);
    Ok(ModePrediction { objects: n, learned: mean(0), scale_rules: mean(1) })
}
