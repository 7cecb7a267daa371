//! The only module with `unsafe` code: MuJoCo calls that `mujoco-rs` exposes as `unsafe`.
//!
//! Why unsafe is needed here: `mj_version` is a raw FFI function, and deleting an element of a
//! model specification (`SpecObject::delete`) is `unsafe` because a second deletion of the same
//! element would be a use-after-free. Each deletion below looks the element up afresh, deletes
//! it once and drops every handle before the next lookup, which is the documented contract.
#![allow(unsafe_code)]

use mujoco_rs::prelude::*;

/// The MuJoCo version this crate is built and tested against (`mj_version()` of 3.17.0).
pub const EXPECTED_MUJOCO_VERSION: i32 = 3_017_000;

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
pub fn route_mujoco_log_to_tracing() {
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
