//! The MuJoCo lift-test filter of the HUGS factory (docs/design.md §7).
//!
//! In: the hand(s) an optimizer used ([`hugs_hand::Hand`]), a scene (object mesh, stable pose,
//! scale, mass; [`hugs_schemas::SceneRow`]) and grasp rows ([`hugs_schemas::GraspRow`]).
//! Out: per grasp a [`SimOutcome`] (success or a [`FailureReason`](hugs_schemas::FailureReason),
//! lift height, position and rotation deviation of the object relative to the palm, initial
//! penetration, simulated time), and on request a standalone MJCF scene with `pregrasp`, `grasp`
//! and `squeeze` keyframes ([`export_scene`]).
//!
//! The scene is assembled in memory with MuJoCo's model-editing API: a table plane at z = 0, the
//! object as a free body of the convex pieces of its solid ([`object`]: the catalog's, which the
//! optimizer measures too) with the density rule's mass, and each hand
//! from the same description file the optimizer used, attached to a base body with three slide and
//! three hinge joints, all position-controlled; the description's own actuators are replaced by one
//! position actuator per finger joint (gain and force range from the hand config's `[actuators]`, by default
//! kp = 5, ±3 N·m as in DexGraspBench), the locked joints are removed
//! and every hand body is gravity-compensated, so that the test measures the grasp and not the
//! arm. The protocol is [`LiftScene::run`]; `protocol = "force-closure"` runs DexGraspBench's
//! force-closure test in the same scene instead, without gravity and table ([`FcTest`]).
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use std::path::Path;
//! use hugs_hand::Hands;
//! use hugs_sim::{LiftScene, SimConfig, scene_pieces};
//! let hand = hugs_hand::Hand::shipped("shadow-right")?;
//! // A file `hugs optimize` wrote; it carries its scene rows in the metadata.
//! let (rows, meta) = hugs_dataset::read_grasps(Path::new("out/grasps/box_90x60x30mm-single-three.parquet"))?;
//! let scene = &meta.scenes[0];
//! let pieces = scene_pieces(scene)?;
//! let lift = LiftScene::build(Hands::Single(&hand), scene, &pieces, &SimConfig::default())?;
//! let mut data = lift.new_data();
//! for row in &rows {
//!     let outcome = lift.run(&mut data, row);
//!     println!("attempt {}: {:?} {:?}", row.attempt_index, outcome.success, outcome.failure);
//! }
//! # Ok(()) }
//! ```

mod filter;
pub mod object;
mod scene;

pub use filter::{Filter, row_hands};

pub use hugs_scene::Decomposition as DecompositionParams;
pub use object::{ConvexPieces, PieceSource, convex_pieces, scene_pieces};
pub use scene::{LiftScene, SimData, SimOutcome, TOUCH_DISTANCE, Touch, export_scene};

use serde::{Deserialize, Serialize};

/// Scalar type.
pub type Real = f64;

/// What can go wrong while assembling a simulation. A grasp that fails or diverges is not an
/// error: it is a [`SimOutcome`] with a failure reason.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The object could not be turned into convex pieces.
    #[error("object {object}: {message}")]
    Object {
        /// Object id.
        object: String,
        /// What was wrong.
        message: String,
    },
    /// The hand description or config could not be used.
    #[error(transparent)]
    Hand(#[from] hugs_hand::HandError),
    /// A scene's lift test could not be set up (remembered by a [`Filter`]).
    #[error("scene {scene}: the lift test cannot be set up: {message}")]
    Setup {
        /// Scene id.
        scene: String,
        /// Why.
        message: String,
    },
    /// MuJoCo refused the assembled scene.
    #[error("scene {scene}: MuJoCo: {message}")]
    Mujoco {
        /// Scene id.
        scene: String,
        /// MuJoCo's message.
        message: String,
    },
    /// A grasp row this scene cannot test: a hand it lacks or the scene does not have, joint
    /// vectors of another length, values that are not finite or not a pose.
    #[error("scene {scene} attempt {attempt}: {message}")]
    Row {
        /// Scene id.
        scene: String,
        /// Attempt index.
        attempt: u32,
        /// What is wrong with the row.
        message: String,
    },
    /// A bimanual row or scene, but no left hand is loaded.
    #[error("scene {scene}: a bimanual grasp, but no left hand is loaded")]
    NoLeftHand {
        /// Scene id.
        scene: String,
    },
    /// The hands cannot be put in one scene: a description with other than one root body, or
    /// two hands on the same side.
    #[error("hand {hand}: {message}")]
    Hands {
        /// The hand.
        hand: String,
        /// What is wrong.
        message: String,
    },
    /// Writing an export failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Which test [`LiftScene::run`] runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// The tabletop lift (docs/design.md §7): close, squeeze, lift the base, hold.
    #[default]
    Lift,
    /// DexGraspBench's force-closure test ([`FcTest`]): no gravity and no table; from a fresh
    /// start for each of six directions (±x, ±y, ±z) the hand closes and squeezes, then a force
    /// pushes the object; the object must stay near its start in the world.
    ForceClosure,
}

impl Protocol {
    /// Parses `lift` or `fc` / `force-closure`.
    pub fn from_name(name: &str) -> Option<Protocol> {
        match name {
            "lift" => Some(Protocol::Lift),
            "fc" | "force-closure" => Some(Protocol::ForceClosure),
            _ => None,
        }
    }
}

/// The settings of the force-closure test (`protocol = "force-closure"`), DexGraspBench's values
/// by default. Its thresholds are [`SimConfig::max_position_deviation`] and
/// [`SimConfig::max_rotation_deviation_deg`] (5 cm, 15°, the same as DexGraspBench's), measured
/// against the object's start pose in the world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FcTest {
    /// The object's mass in this test, kg (its pieces share it by volume).
    pub object_mass: Real,
    /// The force pushing the object along each direction, N.
    pub force: Real,
    /// Object friction: sliding, torsional, rolling.
    pub friction: [Real; 3],
    /// Pregrasp → grasp, s.
    pub close_s: Real,
    /// Grasp → squeeze, s.
    pub squeeze_s: Real,
    /// How long each direction's force pushes, s.
    pub push_s: Real,
    /// The object's pose is checked this often while it is pushed (the test ends at the first
    /// check it fails), s.
    pub check_s: Real,
}

impl Default for FcTest {
    fn default() -> Self {
        Self {
            object_mass: 0.1,
            force: 1.0,
            friction: [0.6, 0.02, 0.0001],
            close_s: 0.4,
            squeeze_s: 0.4,
            push_s: 2.0,
            check_s: 0.2,
        }
    }
}

/// Lift-test settings. Every field has the default of docs/design.md §7; a TOML file may set any of
/// them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The test: the tabletop lift (default) or DexGraspBench's force-closure test.
    pub protocol: Protocol,
    /// The force-closure test's settings.
    pub fc: FcTest,
    /// Simulation timestep, s.
    pub timestep: Real,
    /// Noslip solver iterations.
    pub noslip_iterations: i32,
    /// Ratio of frictional to normal constraint impedance.
    pub impratio: Real,
    /// Main constraint-solver tolerance (MuJoCo `opt.tolerance`; MuJoCo's default is 1e-8).
    /// The quality example's `--sim` option compares the verdicts of two tolerances.
    pub solver_tolerance: Real,
    /// Main constraint-solver iteration cap (MuJoCo `opt.iterations`).
    pub solver_iterations: i32,
    /// Warm-start the main solver from its own last solution, before the noslip pass, instead of
    /// from the acceleration after it as `mj_step` does ([`hugs_mujoco::SplitStep`]): the same
    /// physics to within `solver_tolerance`, with fewer Newton iterations per step (`lift_bench`
    /// prints both). Off: `mj_step`.
    pub solver_own_warm_start: bool,
    /// With `solver_own_warm_start`, run the noslip pass on the factor of the mass matrix
    /// ([`hugs_mujoco::noslip`]) instead of MuJoCo's, which builds the whole dual matrix J M⁻¹ Jᵀ
    /// every step: MuJoCo's iteration to rounding, at a fraction of the cost.
    pub own_noslip: bool,
    /// Convex collision (GJK/EPA) tolerance, m (MuJoCo `opt.ccd_tolerance`).
    pub ccd_tolerance: Real,
    /// Object and table friction: sliding, torsional, rolling.
    pub friction: [Real; 3],
    /// Contact dimensionality of object and table contacts (4: sliding + torsional friction).
    pub condim: i32,
    /// Solver reference (time constant s, damping ratio) of object and table contacts; they
    /// have geom priority, so this and `solimp` hold for every contact with the object or table.
    pub solref: [Real; 2],
    /// Solver impedance (d0, dwidth, width m, midpoint, power) of object and table contacts.
    pub solimp: [Real; 5],
    /// Duration of pregrasp → grasp, s.
    pub close_s: Real,
    /// Duration of grasp → squeeze, s.
    pub squeeze_s: Real,
    /// Duration of the lift, s.
    pub lift_s: Real,
    /// Holding time after the lift, before the verdict, s (0.25: the same verdicts as 0.5 on all but
    /// 3 of the 1,536 grasps of the quality set, for 9 % less simulation; docs/results.md).
    pub hold_s: Real,
    /// How far the base(s) rise, m.
    pub lift_height: Real,
    /// Initial hand–object or hand–hand penetration that rejects a grasp, m.
    pub max_initial_penetration: Real,
    /// Check the grasp keyframe itself before the test: no hand geom deeper than
    /// `max_grasp_penetration` in the object and at least `min_grasp_tips` of each hand's active
    /// fingertips (all of them when fewer) within 1 mm of it, as a validated grasp must be.
    pub grasp_check: bool,
    /// Deepest hand geom in the object at the grasp keyframe, m (with `grasp_check`).
    pub max_grasp_penetration: Real,
    /// Active fingertips per hand that must touch the object at the grasp keyframe (with
    /// `grasp_check`).
    pub min_grasp_tips: u32,
    /// Penetration between two links of one hand that counts as self collision, m.
    pub self_collision_depth: Real,
    /// Largest position change of the object relative to the palm, m.
    pub max_position_deviation: Real,
    /// Largest rotation of the object relative to the palm, degrees.
    pub max_rotation_deviation_deg: Real,
    /// The object must rise at least this share of `lift_height` (else: dropped).
    pub min_lift_fraction: Real,
    /// Once the lift has begun, an object that has rested on the table, touched by no hand, for
    /// this long ends the test as `dropped` (s; 0: always run to the end). The hand only rises
    /// and holds from then on.
    pub drop_exit_s: Real,
    /// Position gain of the base slides, N/m.
    pub base_kp_slide: Real,
    /// Damping of the base slides, N·s/m.
    pub base_damping_slide: Real,
    /// Position gain of the base hinges, N·m/rad.
    pub base_kp_hinge: Real,
    /// Damping of the base hinges, N·m·s/rad.
    pub base_damping_hinge: Real,
    /// Finger actuator velocity gain (damping), N·m·s/rad.
    pub finger_kv: Real,
    /// A joint speed above this (rad/s or m/s) counts as a diverged simulation.
    pub max_speed: Real,
}

impl SimConfig {
    /// Keys added after runs began to record their settings, each with the value (TOML) that a
    /// run recorded without it ran with: the recorded settings of such a run are completed with
    /// these, not with the defaults, when it resumes.
    pub const ADDED_KEYS: &'static [(&'static str, &'static str)] =
        &[("solver_own_warm_start", "false"), ("grasp_check", "false"), ("own_noslip", "false")];
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            protocol: Protocol::Lift,
            fc: FcTest::default(),
            timestep: 0.004,
            noslip_iterations: 2,
            impratio: 10.0,
            solver_tolerance: 1e-4,
            solver_iterations: 100,
            own_noslip: true,
            solver_own_warm_start: true,
            ccd_tolerance: 1e-6,
            friction: [0.8, 0.02, 0.0001],
            condim: 4,
            solref: [0.02, 1.0],
            solimp: [0.9, 0.95, 0.001, 0.5, 2.0],
            close_s: 1.0,
            squeeze_s: 0.5,
            lift_s: 1.0,
            hold_s: 0.25,
            lift_height: 0.1,
            max_initial_penetration: 0.01,
            grasp_check: true,
            max_grasp_penetration: 0.002,
            min_grasp_tips: 2,
            self_collision_depth: 0.001,
            max_position_deviation: 0.05,
            max_rotation_deviation_deg: 15.0,
            min_lift_fraction: 0.5,
            drop_exit_s: 0.2,
            base_kp_slide: 3000.0,
            base_damping_slide: 200.0,
            base_kp_hinge: 300.0,
            base_damping_hinge: 20.0,
            finger_kv: 0.05,
            max_speed: 200.0,
        }
    }
}

/// Fails unless the linked MuJoCo is the 3.17.0 the bindings were built for.
pub fn check_mujoco() -> Result<(), SimError> {
    Ok(hugs_hand::check_mujoco_version()?)
}
