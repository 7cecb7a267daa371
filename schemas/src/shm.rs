//! Fixed-size payloads the worker's stage processes hand over through iceoryx2 shared memory.
//! They are `#[repr(C)]`, `Copy`, and hold no pointers, so they are valid in any process mapping.

use crate::Real;

/// Largest joint vector of one hand (Shadow has 24 with the wrist, LEAP 16), with room for custom hands.
pub const MAX_JOINTS: usize = 32;
/// Attempts carried by one batch.
pub const MAX_ATTEMPTS_PER_BATCH: usize = 8;

/// Prior → optimizer: one attempt to optimize.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttemptSeed {
    /// Index of the scene within the job.
    pub scene_index: u32,
    /// Attempt index within the scene.
    pub attempt_index: u32,
    /// Contact-mode id (1..=5).
    pub mode_id: u8,
    /// Padding, zero.
    pub _pad: [u8; 7],
    /// Seed of the attempt.
    pub seed: u64,
    /// Initial wrist poses `[x y z qw qx qy qz]`, right then left.
    pub wrist: [[Real; 7]; 2],
}

/// Optimizer → filter → sink: one optimized (and later simulated) grasp.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspPayload {
    /// The attempt this grasp came from.
    pub attempt: AttemptSeed,
    /// Joints per hand actually used (the rest of each array is zero).
    pub n_joints: [u32; 2],
    /// Hands used: 1 = right, 2 = left, 3 = both.
    pub hands_mask: u32,
    /// Lift-test outcome: 0 = not run, 1 = success, 2.. = failure reason code + 2.
    pub outcome: u32,
    /// Wrist poses per hand and phase (pregrasp, grasp, squeeze).
    pub wrist: [[[Real; 7]; 3]; 2],
    /// Joint vectors per hand and phase.
    pub qpos: [[[Real; MAX_JOINTS]; 3]; 2],
    /// Energy terms, in the order of the grasp row's energy columns.
    pub energies: [Real; 10],
    /// Simulation metrics: lift height, position deviation, rotation deviation, initial penetration,
    /// sim time.
    pub sim: [Real; 5],
    /// Optimizer iterations.
    pub iterations: u32,
    /// Padding, zero.
    pub _pad: u32,
    /// Optimization wall time, seconds.
    pub optimize_time_s: Real,
}

/// A fixed-size batch of payloads with a fill count.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct ShmBatch<T: Copy, const N: usize> {
    /// Job sequence number the batch belongs to.
    pub job_seq: u64,
    /// Number of valid items.
    pub len: u32,
    /// Set on the last batch of a job.
    pub last: u32,
    /// Items; only the first `len` are valid.
    pub items: [T; N],
}

// The layouts are part of the protocol between stage processes: pin their sizes.
const _: () = assert!(std::mem::size_of::<AttemptSeed>() == 136);
const _: () = assert!(std::mem::size_of::<GraspPayload>() == 136 + 16 + 336 + 1536 + 80 + 40 + 8 + 8);
