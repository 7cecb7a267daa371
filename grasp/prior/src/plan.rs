//! A scene's attempts under the learned prior (docs/design.md §5): π(c|o) → B_c by largest remainder
//! with a per-mode cap of ⌈B/2⌉ (`hugs`; lifted where the other modes cannot take the rest) or the whole budget on the most probable mode
//! (`hugs-single`); each attempt of mode c takes retained wrist j mod K of c, mapped from the
//! index-MCP frame to the robot's base (bimanual: backed off 10 cm, away from the side the palm
//! faces). `hugs-modes` spends the budget as `hugs` and leaves the wrists to the optimizer's
//! convex-hull initialization (no pose query). The same code
//! serves the factory's prior stage and `hugs prior sample`, so both give the same plan.

use hugs_hand::Hand;
use hugs_schemas::{ContactMode, PriorMethod, Real, SceneRow};
use nalgebra::{Isometry3, Translation3, Vector3};

use crate::PriorError;
use crate::learned::{LearnedPrior, QueryParams, Wrist};

/// How far bimanual initial wrists are pushed back from the object, metres: along the back of
/// the hand, against the palm normal (which points out of the palm, towards the object).
pub const BIMANUAL_PUSH: Real = 0.10;

/// One planned attempt.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedAttempt {
    /// Its mode.
    pub mode: ContactMode,
    /// Initial base pose per hand (right first); empty where the optimizer initializes the
    /// wrists (`hugs-modes`).
    pub bases: Vec<Isometry3<Real>>,
    /// Which retained wrist of the mode it starts from.
    pub wrist: usize,
}

/// A scene's plan.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenePlan {
    /// π(c|o) over the run's modes.
    pub modes: Vec<(ContactMode, Real)>,
    /// Attempts per mode.
    pub budget: Vec<(ContactMode, u32)>,
    /// The retained wrists per mode (index-MCP frames, world frame).
    pub wrists: Vec<(ContactMode, Vec<Wrist>)>,
    /// The attempts, mode by mode in [`ContactMode::ALL`] order.
    pub attempts: Vec<PlannedAttempt>,
}

/// The cloud the prior sees of a scene: the points the optimizer's scene geometry holds
/// ([`hugs_scene::scene_points`] of the placed solid).
pub fn scene_cloud(scene: &SceneRow, solid: &hugs_scene::Solid) -> Vec<Vector3<Real>> {
    hugs_scene::scene_points(&scene.scene_id, &hugs_scene::place_solid(scene, solid))
}

/// The seed of a scene's prior query in a run: the factory's prior stage and `hugs prior sample
/// --run-seed` draw the same candidates.
pub fn query_seed(scene_id: &str, run_seed: u64) -> u64 {
    hugs_scene::stable_hash(&[scene_id.as_bytes(), b"prior", &run_seed.to_le_bytes()])
}

/// The robot base pose that puts `hand`'s index-MCP frame at `wrist` (world frame).
pub fn base_of(
    hand: &Hand,
    wrist: &(nalgebra::UnitQuaternion<Real>, Vector3<Real>),
    push: Real,
) -> Isometry3<Real> {
    let mcp = Isometry3::from_parts(Translation3::from(wrist.1), wrist.0);
    let mut base = hand.base_from_index_mcp(&mcp);
    if push != 0.0 {
        base.translation.vector -= base.rotation * hand.palm_outward_in_base() * push;
    }
    base
}

/// Plans a scene's `budget` attempts over `allowed` with the learned prior.
#[allow(clippy::too_many_arguments)]
pub fn plan_scene(
    prior: &LearnedPrior,
    method: PriorMethod,
    points: &[Vector3<Real>],
    allowed: &[ContactMode],
    budget: u32,
    right: &Hand,
    left: Option<&Hand>,
    params: &QueryParams,
) -> Result<ScenePlan, PriorError> {
    let ratio = right.scale_ratio();
    let modes = prior.modes(points, ratio, allowed)?;
    let split = match method {
        PriorMethod::Hugs | PriorMethod::HugsModes => {
            // The cap spreads the budget; where the modes that may have attempts cannot hold it
            // (one allowed mode, or probabilities that underflowed to 0), the scene still gets
            // its whole budget.
            let capped = crate::allocate(&modes, budget, budget.div_ceil(2));
            if capped.iter().map(|m| m.1).sum::<u32>() == budget {
                capped
            } else {
                crate::allocate(&modes, budget, budget)
            }
        }
        PriorMethod::HugsSingle => {
            let best = modes.iter().max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0))).map(|m| m.0);
            modes.iter().map(|&(m, _)| (m, if Some(m) == best { budget } else { 0 })).collect()
        }
        method => return Err(PriorError::WrongPrior { method }),
    };
    if !method.learned_wrists() {
        let attempts = split
            .iter()
            .flat_map(|&(mode, n)| {
                std::iter::repeat_n(PlannedAttempt { mode, bases: Vec::new(), wrist: 0 }, n as usize)
            })
            .collect();
        return Ok(ScenePlan { modes, budget: split, wrists: Vec::new(), attempts });
    }
    let sample: Vec<ContactMode> = split.iter().filter(|(_, n)| *n > 0).map(|(m, _)| *m).collect();
    if sample.iter().any(|m| m.is_bimanual()) && left.is_none() {
        return Err(PriorError::NoLeftHand);
    }
    let (wrists, c) = prior.wrists(points, ratio, &sample, params)?;
    let wrists: Vec<(ContactMode, Vec<Wrist>)> = wrists
        .into_iter()
        .map(|(m, list)| {
            let world = list.into_iter().map(|w| w.translated(&c)).collect();
            (m, world)
        })
        .collect();
    let mut attempts = Vec::new();
    for &(mode, n) in &split {
        let Some((_, list)) = wrists.iter().find(|(m, _)| *m == mode) else { continue };
        if list.is_empty() {
            continue;
        }
        for j in 0..n as usize {
            let w = &list[j % list.len()];
            let bases = match (mode.is_bimanual(), left, &w.left) {
                (true, Some(lh), Some(lw)) => {
                    vec![base_of(right, &w.right, BIMANUAL_PUSH), base_of(lh, lw, BIMANUAL_PUSH)]
                }
                _ => vec![base_of(right, &w.right, 0.0)],
            };
            attempts.push(PlannedAttempt { mode, bases, wrist: j % list.len() });
        }
    }
    Ok(ScenePlan { modes, budget: split, wrists, attempts })
}
