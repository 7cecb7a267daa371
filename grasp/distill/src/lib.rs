//! The distilled grasp generator (paper §4.3; docs/design.md §10): what a factory run is for. A
//! network trained on a run's validated grasps that, from a partial point cloud of a posed object
//! as a robot's depth cameras see it, scores which contact modes the object affords and samples
//! grasps of each: wrists and joints of the pregrasp, grasp and squeeze, as grasp rows the lift
//! test can judge.
//!
//! - [`cloud`]: the input, a cloud fused from three virtual depth cameras around the table.
//! - [`data`]: a run (or several) as training data: per scene the cloud and the modes that have
//!   validated grasps, per validated grasp its targets.
//! - [`model`]: the networks (the prior's point encoder, an availability head, a diffusion pose
//!   head with regression heads), training, the files, sampling.
//! - [`eval`]: availability precision/recall, and success of sampled grasps by mode and scale.

pub mod cloud;
pub mod data;
pub mod eval;
pub mod model;

pub use cloud::{camera_cloud, scene_cloud};
pub use data::{DistillSet, GraspTarget, SceneSample, load_runs};
pub use model::{Generator, HandSample, Sampled, Sidecar, TrainConfig};

use hugs_schemas::ContactMode;

/// The contact modes the availability head scores (the factory's four; Both-Three is rare and
/// not a mode the factory's priors budget for).
pub const AVAILABILITY_MODES: [ContactMode; 4] =
    [ContactMode::SingleTwo, ContactMode::SingleThree, ContactMode::SingleFull, ContactMode::BothFull];

/// Index of `mode` in [`AVAILABILITY_MODES`].
pub fn availability_index(mode: ContactMode) -> Option<usize> {
    AVAILABILITY_MODES.iter().position(|&m| m == mode)
}

/// What can go wrong, with where.
#[derive(Debug, thiserror::Error)]
pub enum DistillError {
    /// Training or evaluation data that cannot be used.
    #[error("{origin}: {message}")]
    Data {
        /// The run, file or scene.
        origin: String,
        /// What is wrong.
        message: String,
    },
    /// A model directory's file.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// Settings that cannot work.
    #[error("distill settings: {0}")]
    Config(String),
    /// candle.
    #[error("tensor operation: {0}")]
    Tensor(String),
    /// A run's files.
    #[error(transparent)]
    Dataset(#[from] hugs_dataset::FileError),
    /// A hand.
    #[error(transparent)]
    Hand(#[from] hugs_hand::HandError),
    /// An object's mesh or pieces.
    #[error(transparent)]
    Mesh(#[from] hugs_scene::MeshError),
}

pub(crate) fn cerr(e: candle_core::Error) -> DistillError {
    DistillError::Tensor(e.to_string())
}

/// The seed of a scene's samples under a run seed: `hugs distill eval` and `hugs distill sample`
/// draw the same grasps for a scene and seed.
pub fn scene_seed(scene_id: &str, seed: u64) -> u64 {
    hugs_scene::stable_hash(&[scene_id.as_bytes(), b"distill", &seed.to_le_bytes()])
}
