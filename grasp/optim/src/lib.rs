//! Force-closure grasp optimizer after BODex's bi-level formulation (DESIGN.md §6).
//!
//! In: a scene (object placed on the table, [`SceneGeometry`]), one hand or two
//! ([`Hands`]), a contact mode and an attempt key (run seed, scene id, attempt index).
//! Out: one [`GraspRow`](hugs_schemas::GraspRow) per attempt with the pregrasp, grasp and
//! squeeze poses, every energy term, the force-closure residual, penetration and contact
//! distance.
//!
//! The outer loop is Adam on the wrist pose(s) and finger joints; the force-closure energy Φ is
//! the optimum of small second-order cone programs solved by clarabel ([`fc`]), differentiated by
//! the envelope theorem; the feasibility terms use the object's SDF grid and the hand's sphere
//! proxies; all gradients are chained through the hand Jacobians analytically.

pub mod config;
pub mod fc;
pub mod geometry;
pub mod init;
pub mod io;
mod optimizer;

pub use config::{InitParams, OptimConfig, Rates, SqueezeBalance, Stage, Thresholds, Weights};
pub use fc::{FcContact, FcEval, FcParams, ForceClosure, pure_forces};
pub use geometry::{GridParams, SceneGeometry, stable_hash};
pub use io::{GraspFileError, GraspFileMeta, ShardSummary, inspect_grasps, read_grasps, write_grasps};
pub use optimizer::{
    Attempt, AttemptKey, Energy, Hands, Quality, Slot, Terms, measure, optimize_attempt,
    optimize_attempt_from, squeeze_row,
};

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
    /// The request itself was inconsistent.
    #[error("{0}")]
    Input(String),
}
