//! The HUGS prior, baseline half (docs/design.md §5): how a scene's attempt budget is spread over
//! contact modes.
//!
//! - [`allocate`]: B_c = π(c|o)·B with largest-remainder rounding and a per-mode cap.
//! - [`ScaleRules`]: per half-diagonal bin, the empirical mode distribution of a demonstration set
//!   (validated grasps of a factory run, or any list of (half-diagonal, mode) pairs), and the
//!   scale-rule priors built on it: Heur-Single (the bin's most frequent mode), Heur-Multi (every
//!   mode whose share in the bin reaches a threshold, equal budget). Heur-Fix (Single-Full always)
//!   needs no data.
//!
//! - The learned prior ([`learned`], networks in [`net`], demonstrations in [`data`]): a point
//!   encoder with a mode head, π(c|o), and a mode-conditioned wrist-pose diffusion, π(T0|c,o),
//!   trained on HUGS-Human files or on a factory run's validated grasps.
//! - [`eval`]: KL(q‖p), soft precision and soft recall of a predicted mode distribution (the
//!   paper's appendix), and how near the pose head's wrists come to the demonstrations.
//! - [`run`]: a factory run's validated grasps as demonstrations.

pub mod data;
pub mod eval;
pub mod learned;
pub mod net;
pub mod plan;
pub mod run;

pub use eval::{NearestWrist, mode_metrics, nearest_wrists};

use std::collections::BTreeMap;

use hugs_schemas::{ContactMode, PriorMethod, Real};
use serde::{Deserialize, Serialize};

/// What can go wrong with a prior.
#[derive(Debug, thiserror::Error)]
pub enum PriorError {
    /// The rules have no bin.
    #[error("the scale rules have no data")]
    Empty,
    /// Heur-Single was asked for without scale rules.
    ///
    /// How to fix: fit them from a factory run (`hugs prior fit`) and pass them (`--prior-rules`).
    #[error("heur-single needs scale rules (hugs prior fit)")]
    NeedsRules,
    /// A learned prior's method was asked of the scale rules, or a baseline's of the learned
    /// prior.
    #[error("prior `{}` {}", method.name(), if method.is_learned() { "is the learned prior: its modes come from the trained model (--prior-model)" } else { "is not a learned prior" })]
    WrongPrior {
        /// The method asked for.
        method: PriorMethod,
    },
    /// Bimanual modes were asked for without a left hand.
    #[error("bimanual modes need a left hand")]
    NoLeftHand,
    /// Training or query settings that cannot work.
    #[error("prior settings: {0}")]
    Config(String),
    /// A tensor computation failed (candle's message).
    #[error("tensor computation failed: {0}")]
    Tensor(String),
    /// A demonstration source cannot be used (a shard without hands or scenes in its metadata,
    /// a mesh that does not load, an unknown kind of source).
    #[error("demonstrations {origin}: {message}")]
    Demonstrations {
        /// Where they come from: a file, a directory or the command line's spec.
        origin: String,
        /// What was wrong.
        message: String,
    },
    /// A run's file cannot be read.
    #[error(transparent)]
    Dataset(#[from] hugs_dataset::FileError),
    /// A hand a run names cannot be loaded.
    #[error(transparent)]
    Hand(#[from] hugs_hand::HandError),
    /// A rules file is malformed.
    #[error("scale rules {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What was wrong.
        message: String,
    },
}

/// Spreads `budget` attempts over modes in proportion to `probs` (largest-remainder rounding), at
/// most `cap` per mode; what the cap cuts goes to the other modes by the same rule. Modes with
/// probability 0 get nothing; the result sums to `budget` unless the modes with probability > 0
/// cannot hold it (then to their caps). Deterministic: ties go to the mode listed first.
pub fn allocate(probs: &[(ContactMode, Real)], budget: u32, cap: u32) -> Vec<(ContactMode, u32)> {
    let mut out: Vec<(ContactMode, u32)> = probs.iter().map(|&(m, _)| (m, 0)).collect();
    let mut open: Vec<usize> =
        (0..probs.len()).filter(|&i| probs[i].1.is_finite() && probs[i].1 > 0.0 && cap > 0).collect();
    let mut left = budget;
    while left > 0 && !open.is_empty() {
        let total: Real = open.iter().map(|&i| probs[i].1).sum();
        let quota: Vec<Real> = open.iter().map(|&i| probs[i].1 / total * left as Real).collect();
        let mut give: Vec<u32> = quota.iter().map(|q| q.floor() as u32).collect();
        let mut rest = left - give.iter().sum::<u32>();
        let mut order: Vec<usize> = (0..open.len()).collect();
        order.sort_by(|&a, &b| {
            let (fa, fb) = (quota[a] - quota[a].floor(), quota[b] - quota[b].floor());
            fb.total_cmp(&fa).then(a.cmp(&b))
        });
        for &k in &order {
            if rest == 0 {
                break;
            }
            give[k] += 1;
            rest -= 1;
        }
        let mut capped = false;
        for (k, &i) in open.iter().enumerate() {
            let room = cap - out[i].1;
            let g = give[k].min(room);
            out[i].1 += g;
            left -= g;
            capped |= give[k] > room;
        }
        open.retain(|&i| out[i].1 < cap);
        if !capped {
            break;
        }
    }
    out
}

/// The empirical mode distribution of one half-diagonal bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bin {
    /// Half-diagonal of the bin, metres.
    pub half_diagonal_m: Real,
    /// Demonstrations (e.g. validated grasps) per mode.
    pub counts: BTreeMap<ContactMode, u64>,
}

impl Bin {
    /// The mode distribution (all zeros for an empty bin).
    pub fn distribution(&self) -> Vec<(ContactMode, Real)> {
        let total: u64 = self.counts.values().sum();
        ContactMode::ALL
            .iter()
            .map(|&m| {
                (m, if total == 0 { 0.0 } else { *self.counts.get(&m).unwrap_or(&0) as Real / total as Real })
            })
            .collect()
    }
}

/// Scale rules: per half-diagonal bin, what the demonstrations did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScaleRules {
    /// Where the demonstrations came from.
    pub source: String,
    /// Bins in increasing half-diagonal.
    pub bins: Vec<Bin>,
}

impl ScaleRules {
    /// Counts (half-diagonal, mode) demonstrations per bin (half-diagonals equal to the micrometre
    /// share a bin).
    pub fn fit(source: &str, demos: impl IntoIterator<Item = (Real, ContactMode)>) -> ScaleRules {
        let mut bins: BTreeMap<i64, BTreeMap<ContactMode, u64>> = BTreeMap::new();
        for (s, m) in demos {
            *bins.entry((s * 1e6).round() as i64).or_default().entry(m).or_default() += 1;
        }
        ScaleRules {
            source: source.to_string(),
            bins: bins
                .into_iter()
                .map(|(um, counts)| Bin { half_diagonal_m: um as Real / 1e6, counts })
                .collect(),
        }
    }

    /// Like [`ScaleRules::fit`], with each half-diagonal first snapped to the nearest point of the
    /// geometric grid 0.02 · ratio^k m (the catalog's scales lie on it for ratio 15^(1/11)), so
    /// that continuous sizes (human demonstrations) share bins.
    pub fn fit_binned(
        source: &str,
        demos: impl IntoIterator<Item = (Real, ContactMode)>,
        ratio: Real,
    ) -> ScaleRules {
        let snap = |s: Real| 0.02 * ratio.powf(((s.max(1e-9) / 0.02).ln() / ratio.ln()).round());
        Self::fit(source, demos.into_iter().map(|(s, m)| (snap(s), m)))
    }

    /// Reads rules written by [`ScaleRules::to_json`].
    pub fn from_json(text: &str, path: &str) -> Result<ScaleRules, PriorError> {
        let r: ScaleRules = serde_json::from_str(text)
            .map_err(|e| PriorError::Parse { path: path.into(), message: e.to_string() })?;
        if r.bins.is_empty() {
            return Err(PriorError::Parse { path: path.into(), message: "no bins".into() });
        }
        Ok(r)
    }

    /// The rules as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("rules serialize")
    }

    /// The bin nearest to `half_diagonal` (in log scale: bins are spread geometrically) that has
    /// demonstrations.
    pub fn bin(&self, half_diagonal: Real) -> Result<&Bin, PriorError> {
        self.bins
            .iter()
            .filter(|b| b.counts.values().sum::<u64>() > 0)
            .min_by(|a, b| {
                let d = |x: &Bin| (x.half_diagonal_m.max(1e-9).ln() - half_diagonal.max(1e-9).ln()).abs();
                d(a).total_cmp(&d(b))
            })
            .ok_or(PriorError::Empty)
    }
}

/// A baseline prior: which modes a scene gets, with what probability.
#[derive(Debug, Clone, PartialEq)]
pub struct Baseline {
    /// Heur-Fix, Heur-Single or Heur-Multi.
    pub method: PriorMethod,
    /// Scale rules (Heur-Single, Heur-Multi); without them Heur-Multi spreads over every mode the
    /// run allows.
    pub rules: Option<ScaleRules>,
    /// Heur-Multi keeps the modes whose share in the bin is at least this.
    pub threshold: Real,
}

impl Baseline {
    /// The baseline a run names: `method`, its rules as JSON text (parsed; `origin` names them in
    /// errors), its threshold. Fails, with the reason, when the rules do not parse or this build
    /// cannot run `method` over `modes`.
    pub fn for_run(
        method: PriorMethod,
        rules_json: Option<&str>,
        origin: &str,
        threshold: Real,
        modes: &[ContactMode],
    ) -> Result<Baseline, PriorError> {
        let rules = rules_json.map(|t| ScaleRules::from_json(t, origin)).transpose()?;
        let b = Baseline { method, rules, threshold };
        if !method.is_learned() {
            b.modes(0.06, modes)?;
        }
        Ok(b)
    }

    /// The mode probabilities of a scene of half-diagonal `half_diagonal`, over the modes in
    /// `allowed` (the run's modes): Heur-Fix puts everything on Single-Full; Heur-Single on the
    /// bin's most frequent allowed mode; Heur-Multi equal shares on the allowed modes whose share
    /// in the bin reaches the threshold (or on every allowed mode without rules).
    pub fn modes(
        &self,
        half_diagonal: Real,
        allowed: &[ContactMode],
    ) -> Result<Vec<(ContactMode, Real)>, PriorError> {
        let pick = |chosen: Vec<ContactMode>| {
            let n = chosen.len().max(1) as Real;
            allowed.iter().map(|&m| (m, if chosen.contains(&m) { 1.0 / n } else { 0.0 })).collect()
        };
        match self.method {
            PriorMethod::HeurFix => Ok(vec![(ContactMode::SingleFull, 1.0)]),
            PriorMethod::HeurSingle => {
                let rules = self.rules.as_ref().ok_or(PriorError::NeedsRules)?;
                let dist = rules.bin(half_diagonal)?.distribution();
                let best = dist
                    .iter()
                    .filter(|(m, p)| allowed.contains(m) && *p > 0.0)
                    .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
                    .map(|(m, _)| *m);
                Ok(pick(best.into_iter().collect()))
            }
            PriorMethod::HeurMulti => match &self.rules {
                None => Ok(pick(allowed.to_vec())),
                Some(rules) => {
                    let dist = rules.bin(half_diagonal)?.distribution();
                    let chosen: Vec<ContactMode> = dist
                        .iter()
                        .filter(|(m, p)| allowed.contains(m) && *p > 0.0 && *p >= self.threshold)
                        .map(|(m, _)| *m)
                        .collect();
                    Ok(pick(chosen))
                }
            },
            method => Err(PriorError::WrongPrior { method }),
        }
    }

    /// The scene's budget per mode: [`Baseline::modes`] then [`allocate`].
    pub fn budget(
        &self,
        half_diagonal: Real,
        allowed: &[ContactMode],
        budget: u32,
        cap: u32,
    ) -> Result<Vec<(ContactMode, u32)>, PriorError> {
        Ok(allocate(&self.modes(half_diagonal, allowed)?, budget, cap))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ContactMode::*;

    #[test]
    fn each_wrist_finds_its_nearest_demonstration_and_bimanual_takes_the_worse_hand() {
        use nalgebra::{UnitQuaternion, Vector3};
        let at = |x: Real, angle: Real| {
            (UnitQuaternion::from_euler_angles(0.0, 0.0, angle), Vector3::new(x, 0.0, 0.0))
        };
        let one = |x: Real, angle: Real| learned::Wrist { right: at(x, angle), left: None, score: 0.0 };
        let unit = (0.02, 0.3);
        let demos = [one(0.0, 0.0), one(0.10, 0.5)];
        let near = nearest_wrists(&[one(0.02, 0.1), one(0.09, 0.0)], &demos, unit);
        assert_eq!(near.len(), 2);
        assert!((near[0].distance - 0.02).abs() < 1e-12 && (near[0].angle - 0.1).abs() < 1e-12, "{near:?}");
        assert!((near[1].distance - 0.01).abs() < 1e-12 && (near[1].angle - 0.5).abs() < 1e-12, "{near:?}");
        assert!(near[0].close && !near[1].close, "{near:?}");
        assert!(nearest_wrists(&[one(0.0, 0.0)], &[], unit).is_empty());
        // Nearest in position is not nearest in pose: 1 cm away turned 1.5 rad loses to 3 cm
        // away turned 0.05 rad (0.5 + 5 against 1.5 + 0.17 units).
        let near = nearest_wrists(&[one(0.0, 0.0)], &[one(0.01, 1.5), one(0.03, 0.05)], unit);
        assert!((near[0].distance - 0.03).abs() < 1e-12 && !near[0].close, "{near:?}");
        let two = |r: Real, l: Real| learned::Wrist { right: at(r, 0.0), left: Some(at(l, 0.2)), score: 0.0 };
        let near = nearest_wrists(&[two(0.0, 0.3)], &[two(0.01, 0.25)], unit);
        assert!((near[0].distance - 0.05).abs() < 1e-12 && near[0].angle.abs() < 1e-12, "{near:?}");
    }

    #[test]
    fn allocation_sums_respects_the_cap_and_skips_zero_modes() {
        let p = [(SingleTwo, 0.5), (SingleThree, 0.3), (SingleFull, 0.2), (BothFull, 0.0)];
        let a = allocate(&p, 40, 20);
        assert_eq!(a, vec![(SingleTwo, 20), (SingleThree, 12), (SingleFull, 8), (BothFull, 0)]);
        // The cap moves attempts to the others.
        let a = allocate(&[(SingleTwo, 0.9), (SingleThree, 0.1)], 40, 20);
        assert_eq!(a, vec![(SingleTwo, 20), (SingleThree, 20)]);
        // Largest remainder, ties to the first.
        let a = allocate(&[(SingleTwo, 1.0), (SingleThree, 1.0), (SingleFull, 1.0)], 40, 20);
        assert_eq!(a, vec![(SingleTwo, 14), (SingleThree, 13), (SingleFull, 13)]);
        // A single possible mode holds only its cap.
        assert_eq!(
            allocate(&[(SingleFull, 1.0), (BothFull, 0.0)], 40, 20),
            vec![(SingleFull, 20), (BothFull, 0)]
        );
        assert_eq!(allocate(&p, 0, 20).iter().map(|x| x.1).sum::<u32>(), 0);
        // Deterministic, and exact on random inputs.
        let mut x = 12345u64;
        for _ in 0..500 {
            let mut probs = Vec::new();
            for m in ContactMode::ALL {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let v = (x >> 33) as Real / (1u64 << 31) as Real;
                probs.push((m, if v < 0.2 { 0.0 } else { v }));
            }
            let b = 1 + (x % 60) as u32;
            let a = allocate(&probs, b, 20);
            assert_eq!(a, allocate(&probs, b, 20));
            let live = probs.iter().filter(|p| p.1 > 0.0).count() as u32;
            assert_eq!(a.iter().map(|v| v.1).sum::<u32>(), b.min(20 * live));
            for (i, (_, n)) in a.iter().enumerate() {
                assert!(*n <= 20);
                if probs[i].1 == 0.0 {
                    assert_eq!(*n, 0);
                }
            }
        }
    }

    #[test]
    fn scale_rules_pick_modes_per_bin() {
        let mut demos = Vec::new();
        demos.extend(std::iter::repeat_n((0.02, SingleTwo), 8));
        demos.extend(std::iter::repeat_n((0.02, SingleThree), 2));
        demos.extend(std::iter::repeat_n((0.08, SingleFull), 6));
        demos.extend(std::iter::repeat_n((0.08, SingleThree), 4));
        demos.extend(std::iter::repeat_n((0.30, BothFull), 5));
        let rules = ScaleRules::fit("test", demos);
        assert_eq!(rules.bins.len(), 3);
        let back = ScaleRules::from_json(&rules.to_json(), "mem").expect("round trip");
        assert_eq!(back, rules);
        let all = [SingleTwo, SingleThree, SingleFull, BothFull];
        let single = Baseline { method: PriorMethod::HeurSingle, rules: Some(rules.clone()), threshold: 0.3 };
        assert_eq!(
            single.budget(0.021, &all, 40, 40).expect("budget"),
            vec![(SingleTwo, 40), (SingleThree, 0), (SingleFull, 0), (BothFull, 0)]
        );
        assert_eq!(single.budget(0.26, &all, 40, 20).expect("budget")[3], (BothFull, 20));
        let multi = Baseline { method: PriorMethod::HeurMulti, rules: Some(rules), threshold: 0.3 };
        // 0.08: Single-Full 60 %, Single-Three 40 %: both kept, equal budget.
        assert_eq!(
            multi.budget(0.08, &all, 40, 20).expect("budget"),
            vec![(SingleTwo, 0), (SingleThree, 20), (SingleFull, 20), (BothFull, 0)]
        );
        // 0.02: Single-Three has 20 % < 30 %.
        assert_eq!(
            multi.budget(0.02, &all, 40, 40).expect("budget")[..2],
            [(SingleTwo, 40), (SingleThree, 0)]
        );
        let fix = Baseline { method: PriorMethod::HeurFix, rules: None, threshold: 0.0 };
        assert_eq!(fix.budget(0.3, &all, 40, 40).expect("budget"), vec![(SingleFull, 40)]);
        let none = Baseline { method: PriorMethod::HeurMulti, rules: None, threshold: 0.0 };
        assert_eq!(
            none.budget(0.3, &all, 40, 20).expect("budget").iter().map(|x| x.1).collect::<Vec<_>>(),
            vec![10; 4]
        );
        assert!(
            Baseline { method: PriorMethod::Hugs, rules: None, threshold: 0.0 }.modes(0.1, &all).is_err()
        );
    }
}
