//! Robot hand models for the HUGS factory: MJCF/URDF hand description + TOML config in, kinematic tree with allocation-free FK and Jacobians, sphere collision proxies and surface points of the collision geoms, per-mode fingertip contacts, index-MCP transfer and the bimanual composite out.
//!
//! In: a hand description (MJCF compiled by MuJoCo 3.17.0 itself, with the root free joint
//! treated as the floating base, or URDF through urdf-rs) and a hand config (TOML; four shipped:
//! `shadow-right`, `shadow-left`, `leap-right`, `leap-left`).
//! Out: a [`Hand`] whose [`KinematicModel`] computes link poses ([`KinematicModel::forward`],
//! equal to MuJoCo's `mj_kinematics`), Jacobians of points and directions, contact frames per
//! mode, sphere proxies, and surface points of the real collision geoms with exact signed
//! distances (self and hand–hand collision as MuJoCo sees it); a [`Bimanual`] composite of two hands.
//! [`Hands`] is what the optimizer and the lift test take (one hand or a right and a left), and
//! [`HandSet`] the hands of a run or a grasp file that it borrows from.
//!
//! ```no_run
//! # fn main() -> Result<(), hugs_hand::HandError> {
//! use hugs_hand::{ContactFrames, ContactMode, Hand};
//! let hand = Hand::shipped("shadow-right")?;
//! let model = hand.model();
//! let mut state = model.new_state();
//! model.forward(&nalgebra::Isometry3::identity(), hand.open_qpos(), &mut state);
//! let contacts: Vec<_> = hand.mode_contacts(ContactMode::SingleThree).iter()
//!     .map(|&k| hand.fingertips()[k].clone()).collect();
//! let mut frames = ContactFrames::new(contacts.len(), model.dof());
//! model.contact_frames(&state, &contacts, &mut frames);
//! # Ok(()) }
//! ```

mod config;
mod error;
mod hand;
mod mjcf;
mod model;
mod pose;
mod spheres;
mod surface;
mod urdf;

/// The scalar type of geometry and kinematics.
pub type Real = f64;

pub use config::{ActuatorOverrides, ContactMode, FingertipConfig, HandConfig, IndexMcp, ModesConfig, Side};
pub use error::{HandError, Result};
pub use hand::{
    Bimanual, ContactFrames, ContactPoint, DEFAULT_FINGER_FORCE, DEFAULT_FINGER_KP, Hand, HandSet, Hands,
    hands_dir, load_description, shipped_config_text, shipped_hand_names,
};
pub use mjcf::{MujocoKinematics, check_mujoco_version, load_mjcf, simulation_spec};
pub use model::{
    CollisionGeom, ConvexGeom, Coupling, Joint, JointKind, KinematicModel, KinematicState, Link,
    SelfCollision, SelfContact, Shape, Site, Sphere,
};
pub use pose::{pose_from_xyzq, pose_to_xyzq};
pub use surface::SurfacePoint;
pub use urdf::load_urdf;

/// The linear-algebra crate of this API (poses, points, Jacobians).
pub use nalgebra;
