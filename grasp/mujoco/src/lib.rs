//! The MuJoCo layer of the HUGS factory, and the workspace's only `unsafe` code: the calls that
//! `mujoco-rs` exposes as `unsafe` or not at all.
//!
//! - [`check_version`]: the linked library is the MuJoCo this workspace is built and tested
//!   against (3.17.0);
//! - [`route_log_to_tracing`]: MuJoCo's messages go to `tracing`, not to stdout;
//! - [`strip_free_joints_and_keys`], [`delete_actuators`], [`delete_joint`]: model-spec edits;
//! - [`SplitStep`]: the lift test's step, with the main solver warm-started from its own last
//!   solution;
//! - [`noslip`]: the lift test's noslip pass on the factor of M, without MuJoCo's dual matrix.
//!
//! Why unsafe is needed: `mj_version` is a raw FFI function, and deleting an element of a
//! model specification (`SpecObject::delete`) is `unsafe` because a second deletion of the same
//! element would be a use-after-free. Each deletion below looks the element up afresh, deletes
//! it once and drops every handle before the next lookup, which is the documented contract.
//! [`SplitStep`] calls MuJoCo's stepping stages (`mj_step1`, `mj_forwardSkip`, `mj_step2`,
//! `mj_implicit`) on raw pointers, with model copies whose options differ, which `mujoco-rs` does
//! not wrap; [`noslip`] reads and writes `mjData`'s constraint arrays, which it exposes as raw
//! pointers only, and calls two of MuJoCo's exported solver routines that `mujoco.h` does not
//! declare.
#![allow(unsafe_code)]

use std::sync::Arc;

use mujoco_rs::prelude::*;

pub mod noslip;

/// The MuJoCo version this crate is built and tested against (`mj_version()` of 3.17.0).
pub const EXPECTED_MUJOCO_VERSION: i32 = 3_017_000;

/// The safe MuJoCo API this layer builds on (model editing, compiling, stepping).
pub use mujoco_rs;

/// The linked MuJoCo library is not the one this workspace is built against.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "the linked MuJoCo library is version {found}, this build expects {expected}; \
     run `bash scripts/setup.sh` and rebuild"
)]
pub struct VersionError {
    /// `mj_version()` of the linked library.
    pub found: i32,
    /// [`EXPECTED_MUJOCO_VERSION`].
    pub expected: i32,
}

/// Fails unless the linked MuJoCo is [`EXPECTED_MUJOCO_VERSION`].
pub fn check_version() -> Result<(), VersionError> {
    let found = linked_mujoco_version();
    if found == EXPECTED_MUJOCO_VERSION {
        Ok(())
    } else {
        Err(VersionError { found, expected: EXPECTED_MUJOCO_VERSION })
    }
}

/// `mj_version()` of the linked MuJoCo library.
pub fn linked_mujoco_version() -> i32 {
    // SAFETY: mj_version reads a compile-time constant of the loaded library; no arguments, no
    // state.
    unsafe { mujoco_rs::mujoco_c::mj_version() }
}

/// Removes every free joint (the floating base of the shipped hand files) and every keyframe
/// (sized for the free joint) from `spec`. Returns the number of free joints removed.
pub fn strip_free_joints_and_keys(spec: &mut MjSpec) -> Result<usize, MjEditError> {
    let mut removed = 0;
    while let Some(joint) = spec.joint_iter_mut().find(|j| j.type_() == MjtJoint::mjJNT_FREE) {
        // SAFETY: the handle was just found in the live spec and is deleted once; the iterator
        // that produced it is never advanced after the deletion, and the next iteration looks
        // the next free joint up with a fresh iterator.
        unsafe { joint.delete() }?;
        removed += 1;
    }
    while let Some(key) = spec.key_iter_mut().next() {
        // SAFETY: as above, one fresh handle deleted once, its iterator not advanced again.
        unsafe { key.delete() }?;
    }
    Ok(removed)
}

/// Removes every actuator of `spec` (the filter drives the joints with its own). Returns how
/// many were removed.
pub fn delete_actuators(spec: &mut MjSpec) -> Result<usize, MjEditError> {
    let mut removed = 0;
    while let Some(actuator) = spec.actuator_iter_mut().next() {
        // SAFETY: one fresh handle, deleted once; its iterator is not advanced again.
        unsafe { actuator.delete() }?;
        removed += 1;
    }
    Ok(removed)
}

/// Removes the joint named `name` (its body becomes rigidly attached at the joint's reference
/// value). Returns whether it existed.
pub fn delete_joint(spec: &mut MjSpec, name: &str) -> Result<bool, MjEditError> {
    let Some(joint) = spec.joint_iter_mut().find(|j| j.name() == name) else {
        return Ok(false);
    };
    // SAFETY: one fresh handle, deleted once; its iterator is not advanced again.
    unsafe { joint.delete() }?;
    Ok(true)
}

/// Sends MuJoCo's log messages to `tracing` (target `mujoco`) instead of stdout, once per
/// process. Call it at the start of a program, before any other thread uses MuJoCo.
pub fn route_log_to_tracing() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // SAFETY: the documented precondition (no other thread uses MuJoCo yet) is the caller's;
        // `Once` makes the installation happen at most once.
        unsafe { mujoco_rs::prelude::set_log_handler(log_to_tracing) }
    });
}

fn log_to_tracing(message: &mujoco_rs::prelude::MjLogMessage) {
    use mujoco_rs::prelude::MjtLogLevel;
    let text = message.subject();
    match message.level() {
        // mjs_attach warns that an empty prefix "may prevent the model from being saved
        // correctly"; a single hand is attached without one on purpose, and its exports load.
        _ if text.contains("empty prefix") => tracing::debug!(target: "mujoco", "{text}"),
        MjtLogLevel::mjLOG_ERROR => tracing::error!(target: "mujoco", "{text}"),
        MjtLogLevel::mjLOG_WARNING => tracing::warn!(target: "mujoco", "{text}"),
        MjtLogLevel::mjLOG_INFO => tracing::debug!(target: "mujoco", "{text}"),
        MjtLogLevel::mjLOG_DEBUG => tracing::debug!(target: "mujoco", "{text}"),
    }
}

/// A scene model with two copies that differ from it in solver options only, to step it with
/// the main solver warm-started from its own last solution ([`SplitStep::step`]).
///
/// Why: with a noslip pass, `mj_step` warm-starts the next step's main (Newton) solver from the
/// acceleration *after* noslip, which moved it away from Newton's own optimum, so Newton needs
/// several times the iterations it needs from its own last solution (the lift test's benchmark,
/// `lift_bench`, prints both). The copies: `newton`, without the noslip pass; `noslip`, whose
/// main solver (CG) runs no iterations, so that its constraint stage is the noslip pass on top
/// of its warm start.
pub struct SplitStep {
    model: Arc<MjModel>,
    newton: MjModel,
    noslip: MjModel,
    /// Whether the split applies (noslip on, an implicit integrator, no energy, no fwd/inv
    /// comparison); otherwise [`SplitStep::step`] is `mj_step`.
    split: bool,
    /// Whether the noslip pass is [`noslip::NoSlip`]'s (else MuJoCo's).
    own_noslip: bool,
}

/// Which noslip pass [`SplitStep`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoslipPass {
    /// MuJoCo's (`mj_step2` of a copy whose constraint stage is the noslip pass alone); the
    /// position stage then builds MuJoCo's dual matrix every step.
    Mujoco,
    /// [`noslip::NoSlip`]'s: the same iteration on the factor of M, no dual matrix. Where the
    /// model has what it does not cover ([`noslip::supported`]), MuJoCo's.
    Own,
}

std::thread_local! {
    static NOSLIP_SCRATCH: std::cell::RefCell<noslip::NoSlip> = std::cell::RefCell::default();
}

impl SplitStep {
    /// The split step of `model`, with the noslip pass `pass`.
    pub fn new(model: Arc<MjModel>, pass: NoslipPass) -> Self {
        use mujoco_rs::mujoco_c::{mjtEnableBit, mjtIntegrator, mjtSolver};
        let opt = &model.ffi().opt;
        let implicit = opt.integrator == mjtIntegrator::mjINT_IMPLICIT as i32
            || opt.integrator == mjtIntegrator::mjINT_IMPLICITFAST as i32;
        let plain = ((mjtEnableBit::mjENBL_ENERGY as i32 | mjtEnableBit::mjENBL_FWDINV as i32)
            & opt.enableflags)
            == 0;
        let split = opt.noslip_iterations > 0 && implicit && plain;
        let mut newton = (*model).clone();
        newton.opt_mut().noslip_iterations = 0;
        let mut noslip = (*model).clone();
        noslip.opt_mut().solver = mjtSolver::mjSOL_CG as i32;
        noslip.opt_mut().iterations = 0;
        let own_noslip = pass == NoslipPass::Own && noslip::supported(model.ffi());
        Self { model, newton, noslip, split, own_noslip }
    }

    /// Whether the noslip pass is [`noslip::NoSlip`]'s.
    pub fn own_noslip(&self) -> bool {
        self.split && self.own_noslip
    }

    /// Whether [`SplitStep::step`] splits (else it is `mj_step`): the model has a noslip pass,
    /// an implicit integrator, and neither the energy nor the forward/inverse comparison flag.
    pub fn splits(&self) -> bool {
        self.split
    }

    /// One step of `data`: `mj_step1` (positions, velocities, collisions, constraint rows); the
    /// acceleration stage (`mj_forwardSkip` past the velocity stage) of the copy without noslip,
    /// its main solver warm-started from `newton_qacc` (the last step's Newton solution; empty:
    /// the data's own warm start), whose solution goes back into `newton_qacc`; then the noslip
    /// pass on top of that solution and the integrator. With MuJoCo's pass, the position stage
    /// is the scene model's (its noslip makes MuJoCo build the dual matrix the pass reads) and
    /// the last part is `mj_step2` of the copy whose constraint stage is the noslip pass alone;
    /// with the own pass, every stage is the copy's and the last part is [`noslip::NoSlip`],
    /// `mj_sensorAcc`, `mj_checkAcc` and `mj_implicit`. The result is `mj_step`'s to within the
    /// solver tolerance (only the warm start differs, and with the own pass the rounding); where
    /// the split does not apply it is `mj_step`. Clear `newton_qacc` whenever the state is set
    /// anew.
    ///
    /// Returns the main solver's iterations of the step (summed over MuJoCo's islands).
    ///
    /// Panics when `data` belongs to another model.
    pub fn step(&self, data: &mut MjData<Arc<MjModel>>, newton_qacc: &mut Vec<f64>) -> u32 {
        assert!(
            std::ptr::eq(data.model().ffi(), self.model.ffi()),
            "SplitStep::step: the data belongs to another model"
        );
        if !self.split {
            data.step();
            return solver_iterations(data.ffi());
        }
        use mujoco_rs::mujoco_c as mj;
        let scene: *const mj::mjModel = self.model.ffi();
        let newton: *const mj::mjModel = self.newton.ffi();
        let noslip: *const mj::mjModel = self.noslip.ffi();
        let nv = self.model.ffi().nv as usize;
        // SAFETY: the three models are live and were copied from one compiled model, differing
        // in `opt` values only, so they share sizes and layout and `data` (allocated for
        // `self.model`, checked above) is valid for each. With MuJoCo's noslip pass the position
        // stage runs with the scene model, whose noslip makes MuJoCo allocate and fill the dual
        // matrices that the pass of the last call reads; the own pass reads the factor of M, the
        // Jacobian and the islands, which the stages before it filled (and the scene model's
        // noslip options, checked by `noslip::supported` when the step was made). Every call is
        // MuJoCo's API, on one thread; the copies cover `nv` entries of `nv`-long arrays.
        unsafe {
            let d: *mut mj::mjData = data.ffi_mut();
            mj::mj_step1(if self.own_noslip { newton } else { scene }, d);
            if newton_qacc.len() == nv {
                std::ptr::copy_nonoverlapping(newton_qacc.as_ptr(), (*d).qacc_warmstart, nv);
            }
            mj::mj_forwardSkip(newton, d, mj::mjtStage::mjSTAGE_VEL as i32, 1);
            let iterations = solver_iterations(&*d);
            newton_qacc.clear();
            newton_qacc.extend_from_slice(std::slice::from_raw_parts((*d).qacc, nv));
            std::ptr::copy_nonoverlapping((*d).qacc, (*d).qacc_warmstart, nv);
            if self.own_noslip {
                NOSLIP_SCRATCH.with_borrow_mut(|pass| pass.apply(&*scene, &mut *d));
                mj::mj_sensorAcc(newton, d);
                mj::mj_checkAcc(newton, d);
                mj::mj_implicit(newton, d);
            } else {
                mj::mj_step2(noslip, d);
            }
            iterations
        }
    }
}

/// The main solver's iterations of the last constraint stage, summed over its islands (one
/// entry when the island solver is off or there are no islands).
pub fn solver_iterations(d: &mujoco_rs::mujoco_c::mjData) -> u32 {
    let n = (d.nisland.max(1) as usize).min(d.solver_niter.len());
    d.solver_niter[..n].iter().map(|&i| i.max(0) as u32).sum()
}
