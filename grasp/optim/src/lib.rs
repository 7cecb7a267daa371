//! Force-closure grasp optimizer after BODex's bi-level formulation (docs/design.md §6).
//!
//! In: a scene (object placed on the table, [`SceneGeometry`]), one hand or two
//! ([`Hands`]), a contact mode and an attempt key (run seed, scene id, attempt index).
//! Out: one [`GraspRow`](hugs_schemas::GraspRow) per attempt with the pregrasp, grasp and
//! squeeze poses, every energy term, the force-closure residual, penetration and contact
//! distance.
//!
//! The outer loop is Adam on the wrist pose(s) and finger joints; the force-closure energy Φ is
//! the optimum of small second-order cone programs ([`fc`]; a semismooth Newton method on their
//! 6-d duals, clarabel as reference and fallback), differentiated by the envelope theorem; the feasibility terms use the object's SDF grid and the hand's sphere
//! proxies; all gradients are chained through the hand Jacobians analytically.

pub mod config;
mod energy;
pub mod fc;
mod fc_newton;
pub mod geometry;
pub mod init;
mod optimizer;
mod settle;

pub use config::{InitParams, OptimConfig, Rates, SqueezeBalance, Stage, Thresholds, Weights};
pub use energy::{Energy, Slot, Terms};
pub use fc::{FcContact, FcEval, FcParams, FcSolver, ForceClosure, pure_forces};
pub use geometry::{GridParams, SceneGeometry, stable_hash};
pub use optimizer::{
    Attempt, AttemptKey, Quality, measure, optimize_attempt, optimize_attempt_from, squeeze_row,
};
pub use settle::hand_overlap;

/// Scalar type.
pub type Real = f64;

/// What can go wrong in the optimizer.
#[derive(Debug, thiserror::Error)]
pub enum OptimError {
    /// The scene's object could not be prepared.
    #[error("scene {scene}: {message}")]
    Scene {
        /// Scene id.
        scene: String,
        /// What was wrong.
        message: String,
    },
    /// A mode asked of another number of hands than it takes.
    #[error("mode {mode} needs {} hand(s), got {given}", if mode.is_bimanual() { 2 } else { 1 })]
    HandCount {
        /// The mode.
        mode: hugs_schemas::ContactMode,
        /// Hands given.
        given: usize,
    },
    /// A grasp row's hand poses do not match the hands given.
    #[error("the row's hand poses do not match the {given} hand(s) given")]
    RowHands {
        /// Hands given.
        given: usize,
    },
    /// A joint vector of another length than its hand's degrees of freedom.
    #[error("{given} joints for {hand}'s {dof}")]
    JointCount {
        /// The hand.
        hand: String,
        /// Joints given.
        given: usize,
        /// The hand's degrees of freedom.
        dof: usize,
    },
    /// Initial wrist poses for another number of hands than the attempt's.
    #[error("{given} initial wrist pose(s) for {hands} hand(s)")]
    InitialWrists {
        /// Poses given.
        given: usize,
        /// Hands of the attempt.
        hands: usize,
    },
    /// No initialization was tried (the probe counts are at least 1, so this means a bug).
    #[error("no initialization was tried")]
    NoInitialization,
}
