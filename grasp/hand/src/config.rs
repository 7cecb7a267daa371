//! The hand config file (TOML): which description file, fingertip contacts, contact modes,
//! index-MCP transfer, scale ratio, open hand, palm direction, and the filter's overrides.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::Real;

/// One hand config file. Every field but the tables marked optional is required.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandConfig {
    /// Hand name, e.g. `shadow-right`.
    pub name: String,
    /// `right` or `left`.
    pub side: Side,
    /// The MJCF (`.xml`) or URDF (`.urdf`) file. A relative path is resolved against the config
    /// file's folder, or for the shipped configs against the hands folder (`HUGS_HANDS_DIR`, by
    /// default `$HUGS_DEPS_DIR/hands`).
    pub description: String,
    /// Human-to-robot scale ratio (Shadow 1.0, LEAP 1.4).
    pub scale_ratio: Real,
    /// The palm link.
    pub palm_link: String,
    /// Unit direction out of the palm (the side fingertips close towards), in the palm frame.
    pub palm_outward: [Real; 3],
    /// Index-MCP transfer: `r` and `t` of R_base = R_h · rᵀ, p_base = p_h − R_base · t.
    pub index_mcp: IndexMcp,
    /// Fingertip contact points.
    #[serde(rename = "fingertip")]
    pub fingertips: Vec<FingertipConfig>,
    /// Active fingertips per contact mode.
    pub modes: ModesConfig,
    /// Open-hand joint values by joint name; joints not listed are 0 clamped into their limits.
    #[serde(default)]
    pub open_qpos: BTreeMap<String, Real>,
    /// Grasp-ready joint values by joint name (thumb opposed, fingers slightly flexed) that the
    /// optimizer starts from; joints not listed take their open value.
    #[serde(default)]
    pub preshape_qpos: BTreeMap<String, Real>,
    /// Optional joint-limit overrides `[lower, upper]` by joint name (radians or metres).
    #[serde(default)]
    pub joint_limits: BTreeMap<String, [Real; 2]>,
    /// Joints held at their open value (the optimizer leaves them alone; the filter may lock
    /// them).
    #[serde(default)]
    pub locked_joints: Vec<String>,
    /// Link pairs never checked for self collision (and excluded from contact in the filter).
    #[serde(default)]
    pub exclude_contacts: Vec<[String; 2]>,
    /// Pairs of links closer than this (m) at the open hand are not checked for self collision.
    #[serde(default = "default_margin")]
    pub self_collision_margin: Real,
    /// Clearance (m) the optimizer keeps between links of this hand and from the other hand: a
    /// surface point closer than this to another link is penalized. 0 (the default) lets links
    /// touch; a hand whose fingers crowd each other around small objects (LEAP) needs a little,
    /// since the squeeze closes them further and the lift test rejects overlaps over 1 mm.
    #[serde(default)]
    pub self_clearance: Real,
    /// Actuator overrides for the MuJoCo filter.
    #[serde(default)]
    pub actuators: Option<ActuatorOverrides>,
}

fn default_margin() -> Real {
    0.002
}

/// Which hand.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Right hand.
    Right,
    /// Left hand.
    Left,
}

impl Side {
    /// `right` or `left`, as files and the command line name it.
    pub fn name(self) -> &'static str {
        match self {
            Side::Right => "right",
            Side::Left => "left",
        }
    }
}

/// The index-MCP transfer of docs/design.md §4.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IndexMcp {
    /// Rotation r as a quaternion `[w, x, y, z]`: the index-MCP frame's orientation in the base
    /// frame.
    pub rotation: [Real; 4],
    /// Offset t: the index-MCP point in the base frame (m).
    pub offset: [Real; 3],
}

/// One fingertip contact.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingertipConfig {
    /// Finger name: `thumb`, `index`, `middle`, `ring`, `little`.
    pub name: String,
    /// The link carrying the contact.
    pub link: String,
    /// Contact point in the link frame (m).
    pub point: [Real; 3],
    /// Inward contact normal (pointing from the pad into the grasped object) in the link frame.
    pub normal: [Real; 3],
}

/// Fingertips of each contact mode (docs/design.md §4). For the bimanual modes, the fingertips this
/// hand contributes.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModesConfig {
    /// Mode 1.
    pub single_two: Vec<String>,
    /// Mode 2.
    pub single_three: Vec<String>,
    /// Mode 3.
    pub single_full: Vec<String>,
    /// Mode 4 (this hand's part).
    pub both_three: Vec<String>,
    /// Mode 5 (this hand's part).
    pub both_full: Vec<String>,
}

/// Actuator overrides applied by the MuJoCo filter (DexGraspBench uses kp = 5, ±3).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorOverrides {
    /// Position gain of every finger actuator.
    pub kp: Option<Real>,
    /// Force range `[lower, upper]` of every finger actuator.
    pub force_range: Option<[Real; 2]>,
}

/// The contact modes of docs/design.md §4 (one type across the project).
pub use hugs_schemas::ContactMode;

impl ModesConfig {
    /// The fingertip names of `mode`.
    pub fn get(&self, mode: ContactMode) -> &[String] {
        match mode {
            ContactMode::SingleTwo => &self.single_two,
            ContactMode::SingleThree => &self.single_three,
            ContactMode::SingleFull => &self.single_full,
            ContactMode::BothThree => &self.both_three,
            ContactMode::BothFull => &self.both_full,
        }
    }
}
