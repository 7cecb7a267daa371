//! Optimizer settings with documented defaults (TOML/JSON via serde; every field optional).

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::fc::FcParams;
use crate::geometry::GridParams;

/// Weights of the energy terms. Distances enter divided by [`OptimConfig::length_scale`], so a
/// weight is "energy per (length scale)²".
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Weights {
    /// Force-closure Φ.
    pub force_closure: Real,
    /// Active-fingertip distance to the surface (minus the stage target).
    pub contact_distance: Real,
    /// Pad alignment, 1 − n_pad · n_surface (dimensionless).
    pub contact_alignment: Real,
    /// Hand spheres inside the object (SDF) and object surface points inside hand spheres.
    pub penetration: Real,
    /// Points on the hand's collision geoms (the geometry MuJoCo collides) inside the object or
    /// below the table. Off by default: it makes validated grasps shallower in MuJoCo but fewer
    /// (the fingers fold into self collision); docs/results.md measures the trade-off.
    pub surface_penetration: Real,
    /// Self and hand–hand sphere penetration.
    pub self_penetration: Real,
    /// Hand spheres below the table plane z = 0.
    pub table: Real,
}

impl Default for Weights {
    fn default() -> Self {
        Weights {
            force_closure: 3.0,
            contact_distance: 1.0,
            contact_alignment: 3.0,
            penetration: 50.0,
            surface_penetration: 0.0,
            self_penetration: 20.0,
            table: 20.0,
        }
    }
}

/// Learning rates of Adam per variable group, at the start; they decay geometrically to
/// `final_fraction` of themselves at the last iteration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Rates {
    /// Wrist translation, metres per step.
    pub translation: Real,
    /// Wrist rotation, radians per step.
    pub rotation: Real,
    /// Finger joints, radians (or metres) per step.
    pub joints: Real,
    /// Rate at the end relative to the start.
    pub final_fraction: Real,
}

impl Default for Rates {
    fn default() -> Self {
        Rates { translation: 0.004, rotation: 0.04, joints: 0.06, final_fraction: 0.2 }
    }
}

/// Convex-hull wrist sampling (docs/design.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitParams {
    /// How far the hull is expanded along its vertex normals, metres.
    pub distance: Real,
    /// Where on the hand the sampled point goes: 0 = palm centre, 1 = centroid of the mode's
    /// fingertip pads (open hand).
    pub anchor_to_fingertips: Real,
    /// Candidate points on the expanded hull.
    pub candidates: usize,
    /// Translation jitter (σ per axis), metres.
    pub jitter_translation: Real,
    /// Rotation jitter (σ per axis), radians.
    pub jitter_rotation: Real,
    /// Joint jitter (uniform ±), radians.
    pub jitter_joints: Real,
    /// Initializations tried per attempt; each runs `probe_iterations` of the first stage and
    /// the attempt continues from the lowest energy.
    pub probes: usize,
    /// Iterations of each probe.
    pub probe_iterations: u32,
    /// Probes of a bimanual attempt (each costs about twice a single-hand one).
    pub bimanual_probes: usize,
    /// Given wrists (the learned prior's): how far, at most, a wrist whose open hand reaches
    /// into the object or the table is moved back against the way its palm faces, in steps of
    /// [`BACKOFF_STEP`](crate::init::BACKOFF_STEP), metres, at most [`MAX_GIVEN_BACKOFF`]; 0 keeps
    /// given wrists as they are.
    #[serde(deserialize_with = "given_backoff")]
    pub given_backoff: Real,
}

/// The largest `init.given_backoff`, metres: farther than this from where a grasp held is no
/// longer that grasp's wrist.
pub const MAX_GIVEN_BACKOFF: Real = 0.5;

fn given_backoff<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Real, D::Error> {
    let v = Real::deserialize(d)?;
    if !(0.0..=MAX_GIVEN_BACKOFF).contains(&v) {
        return Err(serde::de::Error::custom(format!(
            "given_backoff must be between 0 and {MAX_GIVEN_BACKOFF} m, got {v}"
        )));
    }
    Ok(v)
}

impl Default for InitParams {
    fn default() -> Self {
        InitParams {
            distance: 0.04,
            anchor_to_fingertips: 0.3,
            candidates: 64,
            jitter_translation: 0.003,
            jitter_rotation: 0.08,
            jitter_joints: 0.05,
            probes: 8,
            probe_iterations: 30,
            bimanual_probes: 4,
            given_backoff: 0.10,
        }
    }
}

/// Thresholds that call an optimized grasp converged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Thresholds {
    /// Force-closure residual Φ (sum over the 6 disturbances).
    pub force_closure: Real,
    /// Largest penetration of a hand sphere into the object, metres.
    pub penetration: Real,
    /// Largest distance of an active fingertip from the surface, metres.
    pub contact_distance: Real,
}

impl Thresholds {
    /// Whether a grasp of this force-closure residual, largest penetration and largest contact
    /// distance counts as converged.
    pub fn met(&self, fc_residual: Real, max_penetration: Real, max_contact_distance: Real) -> bool {
        fc_residual <= self.force_closure
            && max_penetration <= self.penetration
            && max_contact_distance <= self.contact_distance
    }

    /// Whether an optimized grasp row counts as converged.
    pub fn converged(&self, row: &hugs_schemas::GraspRow) -> bool {
        self.met(row.fc_residual, row.max_penetration_m, row.max_contact_distance_m)
    }
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds { force_closure: 0.5, penetration: 0.001, contact_distance: 0.002 }
    }
}

/// One stage of the schedule: contact-distance target and weight multipliers until a fraction
/// of the iterations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    /// Contact-distance target, metres.
    pub target: Real,
    /// The stage ends at this fraction of the iterations.
    pub until: Real,
    /// Multiplier of the contact-distance weight.
    #[serde(default = "one")]
    pub contact_weight: Real,
    /// Multiplier of the force-closure weight.
    #[serde(default = "one")]
    pub fc_weight: Real,
    /// Multiplier of the wrist learning rates.
    #[serde(default = "one")]
    pub wrist_rate: Real,
}

fn one() -> Real {
    1.0
}

impl Stage {
    /// A stage with unit multipliers.
    pub fn new(target: Real, until: Real) -> Self {
        Stage { target, until, contact_weight: 1.0, fc_weight: 1.0, wrist_rate: 1.0 }
    }
}

impl OptimConfig {
    /// Keys added after runs began to record their settings, with the value a run recorded
    /// without them ran with (see `hugs_sim::SimConfig::ADDED_KEYS`; dotted for a key inside a
    /// table).
    pub const ADDED_KEYS: &'static [(&'static str, &'static str)] =
        &[("settle_depth", "-1.0"), ("fc.solver", "\"clarabel\"")];
}

/// Everything the optimizer can be told.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimConfig {
    /// Outer iterations.
    pub iterations: u32,
    /// The QP is re-solved every this many iterations; in between, Φ and its gradient use the
    /// last optimal forces (see `benches/optim_bench.rs` for the cadence trade-off).
    pub qp_every: u32,
    /// The same for bimanual attempts (three QP groups per evaluation; `benches/optim_bench.rs`
    /// compares 8 and 16).
    pub bimanual_qp_every: u32,
    /// Between solves the cached forces are reused only while every contact stays within this
    /// distance (metres) of where the QP was solved ...
    pub qp_trust_distance: Real,
    /// ... and its normal within this distance (unit vectors).
    pub qp_trust_normal: Real,
    /// Force-closure QP.
    pub fc: FcParams,
    /// SDF grid.
    pub grid: GridParams,
    /// Energy weights.
    pub weights: Weights,
    /// Length scale of the distance terms, metres.
    pub length_scale: Real,
    /// Least clearance the self and hand–hand penetration term keeps between links, metres: a
    /// surface point closer than this (or than its hand config's `self_clearance`, whichever
    /// is larger) to another link is penalized by (margin − distance)². 0: touching is allowed,
    /// overlap is not.
    pub self_margin: Real,
    /// The schedule; the pregrasp is captured at the end of the second-to-last stage, the grasp
    /// at the end of the last.
    pub stages: Vec<Stage>,
    /// Learning rates.
    pub rates: Rates,
    /// Initialization.
    pub init: InitParams,
    /// Convergence thresholds reported per attempt.
    pub thresholds: Thresholds,
    /// Bimanual: the grasp is optimized in one stage with these settings (contact target 0).
    pub bimanual_grasp: Stage,
    /// Bimanual: iterations of the pregrasp pass after the grasp, as a fraction of `iterations`.
    pub bimanual_pregrasp_fraction: Real,
    /// Pregrasp contact-distance target, metres.
    pub pregrasp_distance: Real,
    /// Squeeze: the normal force (N) each active fingertip presses with, on average. The squeeze
    /// joints are q_grasp + Σ_k J_kᵀ f_k / kp with the hand's finger gain kp, so that the filter's
    /// position actuators press with about the forces f_k once the object stops the fingers;
    /// `squeeze_balance` says how the f_k are chosen.
    pub squeeze_force: Real,
    /// How a single-hand squeeze's forces are chosen (see [`SqueezeBalance`]).
    pub squeeze_balance: SqueezeBalance,
    /// The same for a bimanual squeeze, solved over both hands' contacts together.
    pub bimanual_squeeze_balance: SqueezeBalance,
    /// The grasp keyframe is settled on the surface: each active finger backs off towards its
    /// pregrasp joints until its collision geoms (MuJoCo's convex shapes) are at most this deep
    /// in the object's pieces, metres; the squeeze follows from the settled grasp. Negative: off.
    pub settle_depth: Real,
}

/// How the squeeze's fingertip forces are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SqueezeBalance {
    /// Every active fingertip presses with `squeeze_force` along its pad normal, whether or not
    /// those pushes cancel.
    Equal,
    /// Each fingertip presses along its pad normal with its share of a summed normal force of
    /// `squeeze_force` per fingertip: the shares of the friction-cone forces (μ) whose net wrench
    /// best matches carrying the object's weight (its mass from the scene). A thumb opposite four
    /// fingers presses about as hard as the four together, so the squeeze does not push the object
    /// away.
    Balanced,
    /// Those friction-cone forces themselves, normal and tangential parts: the fingers already
    /// carry the object's weight as the table falls away during the lift.
    Lift,
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            iterations: 300,
            qp_every: 8,
            bimanual_qp_every: 16,
            qp_trust_distance: 0.05,
            qp_trust_normal: 1.0,
            fc: FcParams::default(),
            grid: GridParams::default(),
            weights: Weights::default(),
            length_scale: 0.01,
            self_margin: 0.0,
            stages: vec![
                Stage::new(0.02, 0.3),
                Stage { contact_weight: 3.0, ..Stage::new(0.01, 0.75) },
                Stage { contact_weight: 10.0, wrist_rate: 0.5, ..Stage::new(0.0, 1.0) },
            ],
            rates: Rates::default(),
            init: InitParams::default(),
            thresholds: Thresholds::default(),
            bimanual_grasp: Stage { contact_weight: 30.0, ..Stage::new(0.0, 1.0) },
            bimanual_pregrasp_fraction: 0.2,
            pregrasp_distance: 0.01,
            squeeze_force: 6.0,
            squeeze_balance: SqueezeBalance::Balanced,
            bimanual_squeeze_balance: SqueezeBalance::Lift,
            settle_depth: 0.0005,
        }
    }
}
