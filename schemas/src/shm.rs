//! Fixed-size payloads the worker's stage processes hand over through iceoryx2 shared memory.
//! They are `#[repr(C)]`, `Copy`, and hold no pointers, so they are valid in any process mapping.
//!
//! The only `unsafe` of this crate is here: the marker-trait implementations that promise iceoryx2
//! exactly that (a self-contained, `repr(C)` layout).

use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use crate::{ContactMode, FailureReason, GraspRow, HandPose, PriorMethod, Real};

/// Largest joint vector of one hand (Shadow has 24 with the wrist, LEAP 16), with room for custom hands.
pub const MAX_JOINTS: usize = 32;
/// Attempts carried by one batch.
pub const MAX_ATTEMPTS_PER_BATCH: usize = 8;
/// Most scenes of one job a worker accepts (the coordinator's `--job-size`).
pub const MAX_SCENES_PER_JOB: usize = 256;
/// Longest job id, bytes.
pub const MAX_JOB_ID: usize = 48;

/// Prior → optimizer: one attempt to optimize.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttemptSeed {
    /// Index of the scene in the run's catalog (the order of `scenes.parquet`).
    pub scene_index: u32,
    /// Attempt index within the scene.
    pub attempt_index: u32,
    /// Contact-mode id (1..=5).
    pub mode_id: u8,
    /// Prior method id ([`PriorMethod::id`]).
    pub prior_id: u8,
    /// 1 when `wrist` holds the prior's initial wrist poses, 0 when the optimizer initializes
    /// itself (convex-hull sampling).
    pub wrist_given: u8,
    /// Padding, zero.
    pub _pad: [u8; 5],
    /// Seed of the attempt.
    pub seed: u64,
    /// Initial wrist poses `[x y z qw qx qy qz]`, right then left.
    pub wrist: [[Real; 7]; 2],
    /// CPU seconds the prior spent on this attempt (its scene's share).
    pub prior_cpu_s: Real,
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
    /// Bit k set when `sim[k]` holds a value (the row's optional column is not null).
    pub sim_mask: u32,
    /// Optimization wall time, seconds.
    pub optimize_time_s: Real,
    /// CPU seconds of the optimization and of the lift test.
    pub cpu_s: [Real; 2],
}

/// A fixed-size batch of payloads with a fill count.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct ShmBatch<T: Copy, const N: usize> {
    /// Job sequence number the batch belongs to (the worker's own numbering of its jobs).
    pub job_seq: u64,
    /// Number of valid items.
    pub len: u32,
    /// Set on the last batch of a job.
    pub last: u32,
    /// Items; only the first `len` are valid.
    pub items: [T; N],
}

impl<T: Copy, const N: usize> ShmBatch<T, N> {
    /// A batch of one item.
    pub fn one(job_seq: u64, item: T) -> Self {
        ShmBatch { job_seq, len: 1, last: 0, items: [item; N] }
    }

    /// The valid items.
    pub fn items(&self) -> &[T] {
        &self.items[..(self.len as usize).min(N)]
    }
}

/// What a [`JobTicket`] asks of the stages.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TicketKind {
    /// Start (or, with a higher generation, restart) the job.
    Start = 1,
    /// Drop the job: its lease is gone.
    Cancel = 2,
    /// Exit: the worker is shutting down.
    Shutdown = 3,
}

/// Supervisor → prior and sink: a job to run, in the worker's own numbering.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JobTicket {
    /// Worker-local job sequence number (unique for the worker's lifetime).
    pub job_seq: u64,
    /// [`TicketKind`] as a number.
    pub kind: u32,
    /// Incremented each time the job is dispatched again after a stage restart.
    pub generation: u32,
    /// Scenes used in `scene_index`.
    pub n_scenes: u32,
    /// Attempts per scene (B).
    pub budget_per_scene: u32,
    /// Bit `id - 1` set for each contact mode of the run.
    pub modes_mask: u32,
    /// Prior method id ([`PriorMethod::id`]).
    pub prior_id: u32,
    /// Bytes used in `job_id`.
    pub job_id_len: u32,
    /// Padding, zero.
    pub _pad: u32,
    /// The lease the worker holds the job under (it names the shard the sink writes).
    pub lease: [u8; 16],
    /// The coordinator's job id, UTF-8.
    pub job_id: [u8; MAX_JOB_ID],
    /// Catalog indices of the job's scenes.
    pub scene_index: [u32; MAX_SCENES_PER_JOB],
}

impl JobTicket {
    /// A ticket of `kind` with no scenes.
    pub fn new(kind: TicketKind, job_seq: u64) -> Self {
        JobTicket {
            job_seq,
            kind: kind as u32,
            generation: 0,
            n_scenes: 0,
            budget_per_scene: 0,
            modes_mask: 0,
            prior_id: 0,
            job_id_len: 0,
            _pad: 0,
            lease: [0; 16],
            job_id: [0; MAX_JOB_ID],
            scene_index: [0; MAX_SCENES_PER_JOB],
        }
    }

    /// The kind, if it is a known one.
    pub fn kind(&self) -> Option<TicketKind> {
        match self.kind {
            1 => Some(TicketKind::Start),
            2 => Some(TicketKind::Cancel),
            3 => Some(TicketKind::Shutdown),
            _ => None,
        }
    }

    /// Sets the job id; fails when it is longer than [`MAX_JOB_ID`] bytes.
    pub fn set_job_id(&mut self, id: &str) -> Result<(), PayloadError> {
        let b = id.as_bytes();
        if b.len() > MAX_JOB_ID {
            return Err(PayloadError::JobIdTooLong { id: id.to_string() });
        }
        self.job_id = [0; MAX_JOB_ID];
        self.job_id[..b.len()].copy_from_slice(b);
        self.job_id_len = b.len() as u32;
        Ok(())
    }

    /// The job id.
    pub fn job_id(&self) -> String {
        let n = (self.job_id_len as usize).min(MAX_JOB_ID);
        String::from_utf8_lossy(&self.job_id[..n]).into_owned()
    }

    /// Sets the scenes; fails when there are more than [`MAX_SCENES_PER_JOB`].
    pub fn set_scenes(&mut self, indices: &[u32]) -> Result<(), PayloadError> {
        if indices.len() > MAX_SCENES_PER_JOB {
            return Err(PayloadError::TooManyScenes { scenes: indices.len() });
        }
        self.scene_index[..indices.len()].copy_from_slice(indices);
        self.n_scenes = indices.len() as u32;
        Ok(())
    }

    /// The scenes' catalog indices.
    pub fn scenes(&self) -> &[u32] {
        &self.scene_index[..(self.n_scenes as usize).min(MAX_SCENES_PER_JOB)]
    }

    /// The contact modes of `modes_mask`, in id order.
    pub fn modes(&self) -> Vec<ContactMode> {
        ContactMode::ALL.into_iter().filter(|m| self.modes_mask & (1 << (m.id() - 1)) != 0).collect()
    }

    /// Sets `modes_mask` from a list of modes.
    pub fn set_modes(&mut self, modes: &[ContactMode]) {
        self.modes_mask = modes.iter().fold(0, |acc, m| acc | (1 << (m.id() - 1)));
    }

    /// Attempts the job holds: scenes × budget.
    pub fn attempts(&self) -> u64 {
        u64::from(self.n_scenes) * u64::from(self.budget_per_scene)
    }
}

/// Sink → supervisor: a job's shard is on disk (or could not be written).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JobDone {
    /// The job.
    pub job_seq: u64,
    /// Generation of the ticket the shard answers.
    pub generation: u32,
    /// 0 = the shard is written, 1 = it could not be (see `message`).
    pub status: u32,
    /// Rows written.
    pub rows: u64,
    /// Bytes used in `message`.
    pub message_len: u32,
    /// Padding, zero.
    pub _pad: u32,
    /// Error message, UTF-8.
    pub message: [u8; 256],
}

impl JobDone {
    /// A report; long messages are cut at a character boundary.
    pub fn new(job_seq: u64, generation: u32, rows: u64, error: Option<&str>) -> Self {
        let mut message = [0u8; 256];
        let mut n = 0;
        if let Some(e) = error {
            for ch in e.chars() {
                let mut buf = [0u8; 4];
                let s = ch.encode_utf8(&mut buf);
                if n + s.len() > message.len() {
                    break;
                }
                message[n..n + s.len()].copy_from_slice(s.as_bytes());
                n += s.len();
            }
        }
        JobDone {
            job_seq,
            generation,
            status: u32::from(error.is_some()),
            rows,
            message_len: n as u32,
            _pad: 0,
            message,
        }
    }

    /// The error message of a failed job.
    pub fn error(&self) -> Option<String> {
        (self.status != 0).then(|| {
            String::from_utf8_lossy(&self.message[..(self.message_len as usize).min(256)]).into_owned()
        })
    }
}

/// Stage → supervisor: the stage has created its ports and waits for work.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StageReady {
    /// Stage kind: 1 prior, 2 optimize, 3 filter, 4 sink.
    pub kind: u32,
    /// Index among stages of that kind.
    pub index: u32,
    /// Process id.
    pub pid: u32,
    /// Padding, zero.
    pub _pad: u32,
}

// SAFETY: every type below is `#[repr(C)]`, `Copy`, and made of plain numbers and arrays of plain
// numbers only: no pointers, references or heap handles, so its bytes mean the same in every
// process that maps them. That is all iceoryx2's marker traits ask for.
#[allow(unsafe_code)]
mod marker_impls {
    use super::*;

    macro_rules! plain {
        ($($t:ty),*) => {$(
            unsafe impl ZeroCopySend for $t {}
        )*};
    }
    plain!(AttemptSeed, GraspPayload, JobTicket, JobDone, StageReady);

    unsafe impl<T: Copy + ZeroCopySend, const N: usize> ZeroCopySend for ShmBatch<T, N> {}
}

/// A value does not fit a shared-memory payload, or a payload does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PayloadError {
    /// A job id longer than [`MAX_JOB_ID`] bytes.
    #[error("job id `{id}` is longer than {MAX_JOB_ID} bytes")]
    JobIdTooLong {
        /// The id.
        id: String,
    },
    /// A job of more than [`MAX_SCENES_PER_JOB`] scenes.
    #[error(
        "a job of {scenes} scenes is larger than a worker takes ({MAX_SCENES_PER_JOB}); use a smaller --job-size"
    )]
    TooManyScenes {
        /// Its scenes.
        scenes: usize,
    },
    /// A hand of more than [`MAX_JOINTS`] joints.
    #[error("the {hand} has {joints} joints; shared-memory payloads hold {MAX_JOINTS}")]
    TooManyJoints {
        /// Which hand.
        hand: &'static str,
        /// Its joints.
        joints: usize,
    },
    /// The joint vectors of one hand differ in length.
    #[error("scene {scene} attempt {attempt}: joint vectors of one hand differ in length")]
    JointLengths {
        /// Scene id.
        scene: String,
        /// Attempt index.
        attempt: u32,
    },
    /// A row marked simulated has neither success nor a failure reason.
    #[error("scene {scene} attempt {attempt}: simulated without an outcome")]
    NoOutcome {
        /// Scene id.
        scene: String,
        /// Attempt index.
        attempt: u32,
    },
    /// A mode or prior id this build does not know.
    #[error("unknown {what} id {id}")]
    UnknownId {
        /// `mode`, `prior` or `outcome`.
        what: &'static str,
        /// The id.
        id: u32,
    },
}

// The layouts are part of the protocol between stage processes: pin their sizes.
const _: () = assert!(std::mem::size_of::<AttemptSeed>() == 144);
const _: () = assert!(std::mem::size_of::<GraspPayload>() == 144 + 16 + 336 + 1536 + 80 + 40 + 8 + 8 + 16);

const SIM_METRICS: usize = 5;

fn copy_joints(dst: &mut [Real; MAX_JOINTS], src: &[Real], hand: &'static str) -> Result<(), PayloadError> {
    if src.len() > MAX_JOINTS {
        return Err(PayloadError::TooManyJoints { hand, joints: src.len() });
    }
    dst[..src.len()].copy_from_slice(src);
    Ok(())
}

impl GraspPayload {
    /// Packs an optimized (and possibly simulated) grasp row. The strings of the row (run, job,
    /// worker, scene ids, hand family) travel out of band; [`GraspPayload::to_row`] takes them back.
    pub fn from_row(row: &GraspRow, attempt: AttemptSeed) -> Result<GraspPayload, PayloadError> {
        let mut p = GraspPayload {
            attempt,
            n_joints: [0; 2],
            hands_mask: 0,
            outcome: 0,
            wrist: [[[0.0; 7]; 3]; 2],
            qpos: [[[0.0; MAX_JOINTS]; 3]; 2],
            energies: [
                row.energy_total,
                row.energy_force_closure,
                row.energy_contact_distance,
                row.energy_penetration,
                row.energy_self_penetration,
                row.energy_table,
                row.energy_joint_limits,
                row.fc_residual,
                row.max_penetration_m,
                row.max_contact_distance_m,
            ],
            sim: [0.0; SIM_METRICS],
            iterations: row.iterations,
            sim_mask: 0,
            optimize_time_s: row.optimize_time_s,
            cpu_s: [row.optimize_cpu_s, row.filter_cpu_s],
        };
        p.attempt.mode_id = row.mode.id();
        p.attempt.prior_id = row.prior_method.id();
        p.attempt.attempt_index = row.attempt_index;
        p.attempt.seed = row.seed;
        for (h, pose) in [&row.right, &row.left].into_iter().enumerate() {
            let Some(pose) = pose else { continue };
            p.hands_mask |= 1 << h;
            let n = pose.grasp_qpos.len();
            if pose.pregrasp_qpos.len() != n || pose.squeeze_qpos.len() != n {
                return Err(PayloadError::JointLengths {
                    scene: row.scene_id.clone(),
                    attempt: row.attempt_index,
                });
            }
            p.n_joints[h] = n as u32;
            p.wrist[h] = [pose.pregrasp_wrist, pose.grasp_wrist, pose.squeeze_wrist];
            let hand = if h == 0 { "right hand" } else { "left hand" };
            copy_joints(&mut p.qpos[h][0], &pose.pregrasp_qpos, hand)?;
            copy_joints(&mut p.qpos[h][1], &pose.grasp_qpos, hand)?;
            copy_joints(&mut p.qpos[h][2], &pose.squeeze_qpos, hand)?;
        }
        if row.simulated {
            p.outcome = match (row.success, row.failure_reason) {
                (Some(true), _) => 1,
                (_, Some(f)) => 2 + FailureReason::ALL.iter().position(|r| *r == f).unwrap_or(0) as u32,
                _ => {
                    return Err(PayloadError::NoOutcome {
                        scene: row.scene_id.clone(),
                        attempt: row.attempt_index,
                    });
                }
            };
        }
        let sim = [
            row.lift_height_m,
            row.position_deviation_m,
            row.rotation_deviation_deg,
            row.initial_penetration_m,
            row.sim_time_s,
        ];
        for (k, v) in sim.into_iter().enumerate() {
            if let Some(v) = v {
                p.sim[k] = v;
                p.sim_mask |= 1 << k;
            }
        }
        Ok(p)
    }

    /// Unpacks into a grasp row, with the out-of-band strings; `hands` names the right and the
    /// left hand, and the row's `hand` is the names of those it uses.
    pub fn to_row(
        &self,
        run_id: &str,
        job_id: &str,
        worker_id: &str,
        scene_id: &str,
        hands: [&str; 2],
    ) -> Result<GraspRow, PayloadError> {
        let a = &self.attempt;
        let mode = ContactMode::from_id(a.mode_id)
            .ok_or(PayloadError::UnknownId { what: "mode", id: a.mode_id.into() })?;
        let prior = PriorMethod::from_id(a.prior_id)
            .ok_or(PayloadError::UnknownId { what: "prior", id: a.prior_id.into() })?;
        let hand = crate::hand_column(hands, mode);
        let mut row =
            GraspRow::new(run_id, job_id, worker_id, scene_id, a.attempt_index, a.seed, &hand, mode, prior);
        let mut poses = [None, None];
        for (h, slot) in poses.iter_mut().enumerate() {
            if self.hands_mask & (1 << h) == 0 {
                continue;
            }
            let n = self.n_joints[h] as usize;
            if n > MAX_JOINTS {
                return Err(PayloadError::TooManyJoints {
                    hand: if h == 0 { "right hand" } else { "left hand" },
                    joints: n,
                });
            }
            *slot = Some(HandPose {
                pregrasp_wrist: self.wrist[h][0],
                grasp_wrist: self.wrist[h][1],
                squeeze_wrist: self.wrist[h][2],
                pregrasp_qpos: self.qpos[h][0][..n].to_vec(),
                grasp_qpos: self.qpos[h][1][..n].to_vec(),
                squeeze_qpos: self.qpos[h][2][..n].to_vec(),
            });
        }
        let [right, left] = poses;
        row.right = right;
        row.left = left;
        let e = &self.energies;
        row.energy_total = e[0];
        row.energy_force_closure = e[1];
        row.energy_contact_distance = e[2];
        row.energy_penetration = e[3];
        row.energy_self_penetration = e[4];
        row.energy_table = e[5];
        row.energy_joint_limits = e[6];
        row.fc_residual = e[7];
        row.max_penetration_m = e[8];
        row.max_contact_distance_m = e[9];
        row.iterations = self.iterations;
        row.optimize_time_s = self.optimize_time_s;
        row.prior_cpu_s = a.prior_cpu_s;
        [row.optimize_cpu_s, row.filter_cpu_s] = self.cpu_s;
        match self.outcome {
            0 => {}
            1 => {
                row.simulated = true;
                row.success = Some(true);
            }
            k => {
                let f = FailureReason::ALL
                    .get((k - 2) as usize)
                    .ok_or(PayloadError::UnknownId { what: "outcome", id: k })?;
                row.simulated = true;
                row.success = Some(false);
                row.failure_reason = Some(*f);
            }
        }
        let get = |k: usize| (self.sim_mask & (1 << k) != 0).then_some(self.sim[k]);
        row.lift_height_m = get(0);
        row.position_deviation_m = get(1);
        row.rotation_deviation_deg = get(2);
        row.initial_penetration_m = get(3);
        row.sim_time_s = get(4);
        Ok(row)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(n: usize, k: Real) -> HandPose {
        HandPose {
            pregrasp_wrist: [k, 0.1, 0.2, 1.0, 0.0, 0.0, 0.0],
            grasp_wrist: [k, 0.1, 0.19, 1.0, 0.0, 0.0, 0.0],
            squeeze_wrist: [k, 0.1, 0.19, 1.0, 0.0, 0.0, 0.0],
            pregrasp_qpos: (0..n).map(|i| i as Real * 0.01).collect(),
            grasp_qpos: (0..n).map(|i| i as Real * 0.02 + k).collect(),
            squeeze_qpos: (0..n).map(|i| i as Real * 0.03).collect(),
        }
    }

    #[test]
    fn rows_survive_the_payload_round_trip() {
        let mut row = GraspRow::new(
            "r",
            "job-000001",
            "w",
            "s",
            7,
            99,
            "shadow-right+shadow-left",
            ContactMode::BothFull,
            PriorMethod::HeurMulti,
        );
        row.right = Some(pose(24, 0.5));
        row.left = Some(pose(24, -0.5));
        row.energy_total = 1.5;
        row.max_contact_distance_m = 0.003;
        row.iterations = 300;
        row.optimize_time_s = 0.25;
        row.prior_cpu_s = 0.004;
        row.optimize_cpu_s = 0.24;
        let seed = AttemptSeed {
            scene_index: 12,
            attempt_index: 7,
            mode_id: 5,
            prior_id: 3,
            wrist_given: 0,
            _pad: [0; 5],
            seed: 99,
            wrist: [[0.0; 7]; 2],
            prior_cpu_s: 0.004,
        };
        let hands = ["shadow-right", "shadow-left"];
        let p = GraspPayload::from_row(&row, seed).expect("pack");
        assert_eq!(p.to_row("r", "job-000001", "w", "s", hands).expect("unpack"), row);
        row.simulated = true;
        row.success = Some(false);
        row.failure_reason = Some(FailureReason::Rotated);
        row.lift_height_m = Some(0.09);
        row.rotation_deviation_deg = Some(17.0);
        row.sim_time_s = Some(3.5);
        row.filter_cpu_s = 0.12;
        row.left = None;
        let p = GraspPayload::from_row(&row, seed).expect("pack");
        assert_eq!(p.to_row("r", "job-000001", "w", "s", hands).expect("unpack"), row);
        row.right = Some(pose(MAX_JOINTS + 1, 0.0));
        assert!(GraspPayload::from_row(&row, seed).is_err());
    }

    #[test]
    fn tickets_carry_ids_scenes_and_modes() {
        let mut t = JobTicket::new(TicketKind::Start, 3);
        t.set_job_id("job-000042").expect("id");
        t.set_scenes(&[5, 6, 7]).expect("scenes");
        t.set_modes(&[ContactMode::SingleTwo, ContactMode::BothFull]);
        t.budget_per_scene = 40;
        assert_eq!(t.job_id(), "job-000042");
        assert_eq!(t.scenes(), &[5, 6, 7]);
        assert_eq!(t.modes(), vec![ContactMode::SingleTwo, ContactMode::BothFull]);
        assert_eq!(t.attempts(), 120);
        assert_eq!(t.kind(), Some(TicketKind::Start));
        assert!(t.set_job_id(&"x".repeat(MAX_JOB_ID + 1)).is_err());
        assert!(t.set_scenes(&vec![0; MAX_SCENES_PER_JOB + 1]).is_err());
        let d = JobDone::new(3, 1, 0, Some(&"é".repeat(300)));
        assert!(d.error().is_some_and(|e| e.chars().all(|c| c == 'é') && e.len() <= 256));
        assert_eq!(JobDone::new(3, 1, 120, None).error(), None);
    }
}
