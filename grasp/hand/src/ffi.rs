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
