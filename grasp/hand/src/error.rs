//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong while loading or configuring a hand.
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The hand description (MJCF or URDF) does not parse or compile.
    ///
    /// How to fix: open the file at the given line; MuJoCo's or the URDF reader's message follows.
    #[error("cannot parse hand description {path}{}: {message}", line.map(|l| format!(" (line {l})")).unwrap_or_default())]
    DescriptionParse {
        /// The description file.
        path: PathBuf,
        /// The 1-based line the parser stopped at, when it said.
        line: Option<usize>,
        /// The parser's message.
        message: String,
    },
    /// The hand config (TOML) does not parse or has unknown fields.
    #[error("cannot parse hand config {path}: {message}")]
    ConfigParse {
        /// The config file (or the name of a shipped config).
        path: PathBuf,
        /// The TOML reader's message, with line and column.
        message: String,
    },
    /// A config or caller names a link that the description does not have.
    ///
    /// How to fix: use one of the listed link names (they are the `<body>` names of the MJCF or
    /// the `<link>` names of the URDF).
    #[error("hand {hand}: {what} names link `{link}`, which does not exist; links are: {}", available.join(", "))]
    UnknownLink {
        /// The hand.
        hand: String,
        /// Which entry named it.
        what: String,
        /// The missing name.
        link: String,
        /// The links that exist.
        available: Vec<String>,
    },
    /// A config names a joint that the description does not have.
    #[error("hand {hand}: {what} names joint `{joint}`, which does not exist; joints are: {}", available.join(", "))]
    UnknownJoint {
        /// The hand.
        hand: String,
        /// Which entry named it.
        what: String,
        /// The missing name.
        joint: String,
        /// The joints that exist.
        available: Vec<String>,
    },
    /// A config entry is inconsistent (a mode naming an unknown fingertip, a zero normal, ...).
    #[error("hand {hand}: {message}")]
    InvalidConfig {
        /// The hand.
        hand: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A joint's limits are inverted (lower > upper) or not finite.
    ///
    /// How to fix: give `lower <= upper`, both finite, in the description or in the config's
    /// `joint_limits` table.
    #[error("joint `{joint}` has invalid limits [{lower}, {upper}] (need finite lower <= upper)")]
    InvalidLimits {
        /// The joint.
        joint: String,
        /// Lower limit.
        lower: f64,
        /// Upper limit.
        upper: f64,
    },
    /// The description uses a feature the kinematic model does not support (ball joints, planar
    /// or floating joints other than the root free joint, mesh formats other than STL/OBJ).
    #[error("{path}: unsupported: {message}")]
    Unsupported {
        /// The description file.
        path: PathBuf,
        /// What is unsupported.
        message: String,
    },
    /// The linked MuJoCo library is not the version this crate was built and tested against.
    #[error(transparent)]
    MujocoVersion(#[from] hugs_mujoco::VersionError),
    /// A hand config file was asked for on the other side than the one it describes.
    ///
    /// How to fix: a config file is one hand; bimanual modes take a hand family (`shadow`,
    /// `leap`), and a single hand is used on the side its `side` key names.
    #[error("hand config {path} describes a {} hand (its `side`), not a {} one", found.name(), wanted.name())]
    WrongSide {
        /// The config file.
        path: PathBuf,
        /// The side it describes.
        found: crate::Side,
        /// The side asked for.
        wanted: crate::Side,
    },
    /// Two hands were asked of a hand config file, which describes one.
    ///
    /// How to fix: bimanual modes take a hand family (`shadow`, `leap`).
    #[error("bimanual modes need a hand family (shadow, leap), not the config file {path}")]
    NotAFamily {
        /// The config file.
        path: PathBuf,
    },
    /// No shipped hand config has this name.
    #[error("no hand named `{name}`; shipped hands are: {}", available.join(", "))]
    UnknownHand {
        /// The requested name.
        name: String,
        /// The shipped names.
        available: Vec<String>,
    },
    /// A joint vector has the wrong length or a non-finite entry.
    #[error("joint vector: {0}")]
    BadJointVector(String),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, HandError>;
