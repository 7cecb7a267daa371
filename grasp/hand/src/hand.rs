//! A hand: a [`KinematicModel`] plus its resolved config (fingertips, modes, open hand,
//! index-MCP transfer), and the bimanual composite.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3xX, Point3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};

use crate::Real;
use crate::config::{ContactMode, HandConfig, Side};
use crate::error::{HandError, Result};
use crate::model::{KinematicModel, KinematicState};

/// The shipped hand configs: (name, TOML text).
const SHIPPED: [(&str, &str); 4] = [
    ("shadow-right", include_str!("../hands/shadow-right.toml")),
    ("shadow-left", include_str!("../hands/shadow-left.toml")),
    ("leap-right", include_str!("../hands/leap-right.toml")),
    ("leap-left", include_str!("../hands/leap-left.toml")),
];

/// Names of the shipped hands.
pub fn shipped_hand_names() -> Vec<&'static str> {
    SHIPPED.iter().map(|(n, _)| *n).collect()
}

/// The TOML text of a shipped hand config.
pub fn shipped_config_text(name: &str) -> Option<&'static str> {
    SHIPPED.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Folder with the installed hand descriptions: `$HUGS_HANDS_DIR`, else `$HUGS_DEPS_DIR/hands`
/// (at run time, else as set when this crate was built).
pub fn hands_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("HUGS_HANDS_DIR") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("HUGS_DEPS_DIR") {
        return PathBuf::from(d).join("hands");
    }
    match option_env!("HUGS_DEPS_DIR") {
        Some(d) => PathBuf::from(d).join("hands"),
        None => PathBuf::from(".deps/hands"),
    }
}

/// A contact point on a link with its inward normal, both in the link frame.
#[derive(Clone, Debug)]
pub struct ContactPoint {
    /// Finger name (`thumb`, `index`, ...); prefixed `right/` or `left/` in the composite.
    pub name: String,
    /// Link index in the model.
    pub link: usize,
    /// Point in the link frame.
    pub point: Point3<Real>,
    /// Unit inward normal in the link frame.
    pub normal: Unit<Vector3<Real>>,
}

/// World contact points and normals with their Jacobians, for a list of [`ContactPoint`]s.
/// Allocate once with [`ContactFrames::new`], fill with [`KinematicModel::contact_frames`].
#[derive(Clone, Debug)]
pub struct ContactFrames {
    /// World points.
    pub points: Vec<Point3<Real>>,
    /// World unit normals.
    pub normals: Vec<Vector3<Real>>,
    /// d point / d q (3 × dof) per contact.
    pub point_jacobians: Vec<Matrix3xX<Real>>,
    /// d normal / d q (3 × dof) per contact.
    pub normal_jacobians: Vec<Matrix3xX<Real>>,
    /// Link each contact's Jacobians were last computed for: columns outside that link's chain
    /// are already zero and need no clearing while the link stays the same.
    last_link: Vec<Option<usize>>,
}

impl ContactFrames {
    /// Buffers for `n` contacts of a model with `dof` joints.
    pub fn new(n: usize, dof: usize) -> Self {
        Self {
            points: vec![Point3::origin(); n],
            normals: vec![Vector3::zeros(); n],
            point_jacobians: vec![Matrix3xX::zeros(dof); n],
            normal_jacobians: vec![Matrix3xX::zeros(dof); n],
            last_link: vec![None; n],
        }
    }
}

impl KinematicModel {
    /// World points, normals and their Jacobians for `contacts`, after
    /// [`KinematicModel::forward`]. No allocation.
    ///
    /// # Panics
    /// If `out` was made for fewer contacts or another dof.
    pub fn contact_frames(&self, state: &KinematicState, contacts: &[ContactPoint], out: &mut ContactFrames) {
        for (k, c) in contacts.iter().enumerate() {
            let pose = state.link_pose(c.link);
            let p = pose * c.point;
            let n = pose.rotation * c.normal.into_inner();
            out.points[k] = p;
            out.normals[k] = n;
            if out.last_link[k] != Some(c.link) {
                out.point_jacobians[k].fill(0.0);
                out.normal_jacobians[k].fill(0.0);
                out.last_link[k] = Some(c.link);
            }
            let (jp, jn) = (&mut out.point_jacobians[k], &mut out.normal_jacobians[k]);
            for j in self.chain(c.link) {
                let (o, a) = self.joint_axis_world(state, j);
                let (cp, cn) = match self.joints()[j].kind {
                    crate::JointKind::Hinge => (a.cross(&(p - o)), a.cross(&n)),
                    crate::JointKind::Slide => (a, Vector3::zeros()),
                };
                jp.fixed_view_mut::<3, 1>(0, j).copy_from(&cp);
                jn.fixed_view_mut::<3, 1>(0, j).copy_from(&cn);
            }
        }
    }
}

/// Finger position gain (N·m/rad) when a hand config sets none (DexGraspBench's value).
pub const DEFAULT_FINGER_KP: Real = 5.0;

/// Finger force limit (±, N·m) when a hand config sets none (DexGraspBench's value).
pub const DEFAULT_FINGER_FORCE: Real = 3.0;

/// A single hand, ready for the optimizer and the filter.
#[derive(Clone, Debug)]
pub struct Hand {
    config: HandConfig,
    description: PathBuf,
    model: KinematicModel,
    fingertips: Vec<ContactPoint>,
    modes: [Vec<usize>; 5],
    open: Vec<Real>,
    preshape: Vec<Real>,
    locked: Vec<usize>,
    palm_link: usize,
    palm_outward: Unit<Vector3<Real>>,
    index_mcp: Isometry3<Real>,
}

fn arr3(a: [Real; 3]) -> Vector3<Real> {
    Vector3::new(a[0], a[1], a[2])
}

impl Hand {
    /// Loads a shipped hand (`shadow-right`, `shadow-left`, `leap-right`, `leap-left`).
    pub fn shipped(name: &str) -> Result<Hand> {
        let text = shipped_config_text(name).ok_or_else(|| HandError::UnknownHand {
            name: name.to_owned(),
            available: shipped_hand_names().iter().map(|s| s.to_string()).collect(),
        })?;
        Hand::from_config_str(text, Path::new(&format!("<shipped {name}.toml>")), &hands_dir())
    }

    /// Loads a hand as a grasp file or a run names it ([`Hand::reference`]): a shipped hand name
    /// (`shadow-right`) or the path of a hand config file (`….toml`).
    pub fn from_reference(reference: &str) -> Result<Hand> {
        if reference.ends_with(".toml") {
            Hand::from_config_file(Path::new(reference))
        } else {
            Hand::shipped(reference)
        }
    }

    /// The hand `spec` names on `side`: a hand family (`shadow`, `leap`) gives its shipped
    /// `<family>-<side>` hand; a hand config file (`….toml`) is one hand, on the side its
    /// `side` key names, and asking for the other side is [`HandError::WrongSide`].
    pub fn for_side(spec: &str, side: Side) -> Result<Hand> {
        if spec.ends_with(".toml") {
            let hand = Hand::from_config_file(Path::new(spec))?;
            if hand.side() != side {
                return Err(HandError::WrongSide { path: spec.into(), found: hand.side(), wanted: side });
            }
            return Ok(hand);
        }
        Hand::shipped(&format!("{spec}-{}", side.name()))
    }

    /// How a grasp file names this hand, loaded from `spec`: the config file's absolute path
    /// for a custom hand, the shipped name otherwise ([`Hand::from_reference`] loads it back).
    pub fn reference(&self, spec: &str) -> String {
        if spec.ends_with(".toml") {
            std::fs::canonicalize(spec).map(|p| p.display().to_string()).unwrap_or_else(|_| spec.to_string())
        } else {
            self.name().to_string()
        }
    }

    /// Loads a hand from a config file; relative description paths are resolved against the
    /// config file's folder.
    pub fn from_config_file(path: &Path) -> Result<Hand> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| HandError::Io { path: path.to_owned(), source })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        Hand::from_config_str(&text, path, dir)
    }

    /// Loads a hand from config text; `origin` names it in errors, `base_dir` resolves a
    /// relative description path.
    pub fn from_config_str(text: &str, origin: &Path, base_dir: &Path) -> Result<Hand> {
        let config: HandConfig = toml::from_str(text)
            .map_err(|e| HandError::ConfigParse { path: origin.to_owned(), message: e.to_string() })?;
        let description = if Path::new(&config.description).is_absolute() {
            PathBuf::from(&config.description)
        } else {
            base_dir.join(&config.description)
        };
        let description = std::path::absolute(&description).unwrap_or(description);
        let model = load_description(&description)?;
        Hand::from_model(config, description, model)
    }

    /// Builds a hand from a loaded model and its config.
    pub fn from_model(config: HandConfig, description: PathBuf, mut model: KinematicModel) -> Result<Hand> {
        let hand = config.name.clone();
        let invalid = |message: String| HandError::InvalidConfig { hand: hand.clone(), message };
        let unit = |what: String, v: Vector3<Real>| {
            if v.iter().all(|x| x.is_finite()) {
                Unit::try_new(v, 1e-9).ok_or_else(|| invalid(format!("{what} is zero")))
            } else {
                Err(invalid(format!("{what} is not finite")))
            }
        };
        if !(config.scale_ratio.is_finite() && config.scale_ratio > 0.0) {
            return Err(invalid(format!("scale_ratio {} must be > 0", config.scale_ratio)));
        }

        let mut fingertips = Vec::with_capacity(config.fingertips.len());
        for f in &config.fingertips {
            let l = find_link(&model, &hand, format!("fingertip `{}`", f.name), &f.link)?;
            if fingertips.iter().any(|c: &ContactPoint| c.name == f.name) {
                return Err(invalid(format!("fingertip `{}` is listed twice", f.name)));
            }
            if !f.point.iter().all(|x| x.is_finite()) {
                return Err(invalid(format!("fingertip `{}` point is not finite", f.name)));
            }
            let point = Point3::from(arr3(f.point));
            let normal = unit(format!("fingertip `{}` normal", f.name), arr3(f.normal))?;
            check_pad_on_geometry(&model, &f.name, l, &point, &normal).map_err(invalid)?;
            fingertips.push(ContactPoint { name: f.name.clone(), link: l, point, normal });
        }
        let mut modes: [Vec<usize>; 5] = Default::default();
        for mode in ContactMode::ALL {
            for name in config.modes.get(mode) {
                let k = fingertips.iter().position(|c| &c.name == name).ok_or_else(|| {
                    invalid(format!(
                        "mode {} names fingertip `{name}`, which is not among the fingertips ({})",
                        mode.name(),
                        fingertips.iter().map(|c| c.name.as_str()).collect::<Vec<_>>().join(", ")
                    ))
                })?;
                modes[mode as usize].push(k);
            }
            if config.modes.get(mode).is_empty() {
                return Err(invalid(format!("mode {} has no fingertips", mode.name())));
            }
        }

        for (name, [lo, hi]) in &config.joint_limits {
            let j = find_joint(&model, &hand, "joint_limits".to_owned(), name)?;
            model.set_limits(j, *lo, *hi)?;
        }
        let mut open = vec![0.0; model.dof()];
        for (name, v) in &config.open_qpos {
            let j = find_joint(&model, &hand, "open_qpos".to_owned(), name)?;
            if !v.is_finite() {
                return Err(invalid(format!("open_qpos.{name} is not finite")));
            }
            open[j] = *v;
        }
        for (j, q) in open.iter_mut().enumerate() {
            if let Some((lo, hi)) = model.joints()[j].limits {
                *q = q.clamp(lo, hi);
            }
        }
        let mut preshape = open.clone();
        for (name, v) in &config.preshape_qpos {
            let j = find_joint(&model, &hand, "preshape_qpos".to_owned(), name)?;
            if !v.is_finite() {
                return Err(invalid(format!("preshape_qpos.{name} is not finite")));
            }
            preshape[j] = match model.joints()[j].limits {
                Some((lo, hi)) => v.clamp(lo, hi),
                None => *v,
            };
        }
        let locked = config
            .locked_joints
            .iter()
            .map(|n| find_joint(&model, &hand, "locked_joints".to_owned(), n))
            .collect::<Result<Vec<_>>>()?;
        let mut excluded = Vec::new();
        for [a, b] in &config.exclude_contacts {
            excluded.push((
                find_link(&model, &hand, "exclude_contacts".to_owned(), a)?,
                find_link(&model, &hand, "exclude_contacts".to_owned(), b)?,
            ));
        }
        let palm_link = find_link(&model, &hand, "palm_link".to_owned(), &config.palm_link)?;
        let palm_outward = unit("palm_outward".to_owned(), arr3(config.palm_outward))?;
        let r = config.index_mcp.rotation;
        let rq = Quaternion::new(r[0], r[1], r[2], r[3]);
        if !(rq.norm().is_finite() && rq.norm() > 1e-9) {
            return Err(invalid("index_mcp.rotation is not a rotation".to_owned()));
        }
        let t = arr3(config.index_mcp.offset);
        if !t.iter().all(|x| x.is_finite()) {
            return Err(invalid("index_mcp.offset is not finite".to_owned()));
        }
        let index_mcp = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::new_normalize(rq));
        model.build_self_pairs(&open, &excluded, config.self_collision_margin);
        Ok(Hand {
            config,
            description,
            model,
            fingertips,
            modes,
            open,
            preshape,
            locked,
            palm_link,
            palm_outward,
            index_mcp,
        })
    }

    /// The hand's name.
    pub fn name(&self) -> &str {
        &self.config.name
    }

    /// Right or left.
    pub fn side(&self) -> Side {
        self.config.side
    }

    /// The config it was built from.
    pub fn config(&self) -> &HandConfig {
        &self.config
    }

    /// Absolute path of the description file.
    pub fn description(&self) -> &Path {
        &self.description
    }

    /// The kinematic model (joint vector = the description's joints, free joint excluded).
    pub fn model(&self) -> &KinematicModel {
        &self.model
    }

    /// All fingertip contacts.
    pub fn fingertips(&self) -> &[ContactPoint] {
        &self.fingertips
    }

    /// Indices into [`Hand::fingertips`] of the contacts active in `mode`.
    pub fn mode_contacts(&self, mode: ContactMode) -> &[usize] {
        &self.modes[mode as usize]
    }

    /// The open-hand joint vector.
    pub fn open_qpos(&self) -> &[Real] {
        &self.open
    }

    /// The grasp-ready joint vector the optimizer starts from (the open hand where the config
    /// gives no `preshape_qpos`).
    pub fn preshape_qpos(&self) -> &[Real] {
        &self.preshape
    }

    /// Joints held at their open value.
    pub fn locked_joints(&self) -> &[usize] {
        &self.locked
    }

    /// The names of [`Hand::locked_joints`].
    pub fn locked_joint_names(&self) -> Vec<String> {
        self.locked.iter().map(|&j| self.model().joints()[j].name.clone()).collect()
    }

    /// The palm link and its outward unit direction in the palm frame.
    pub fn palm(&self) -> (usize, Unit<Vector3<Real>>) {
        (self.palm_link, self.palm_outward)
    }

    /// The palm-outward direction in the base frame, at the open hand (preshape).
    pub fn palm_outward_in_base(&self) -> Vector3<Real> {
        let mut st = self.model.new_state();
        self.model.forward(&Isometry3::identity(), self.preshape_qpos(), &mut st);
        st.link_pose(self.palm_link).rotation * self.palm_outward.into_inner()
    }

    /// Position gain of the finger actuators in simulation: the config's `[actuators] kp`, else
    /// [`DEFAULT_FINGER_KP`].
    pub fn finger_kp(&self) -> Real {
        self.config.actuators.as_ref().and_then(|a| a.kp).unwrap_or(DEFAULT_FINGER_KP)
    }

    /// Force range of the finger actuators in simulation: the config's `[actuators]
    /// force_range`, else ±[`DEFAULT_FINGER_FORCE`].
    pub fn finger_force_range(&self) -> [Real; 2] {
        self.config
            .actuators
            .as_ref()
            .and_then(|a| a.force_range)
            .unwrap_or([-DEFAULT_FINGER_FORCE, DEFAULT_FINGER_FORCE])
    }

    /// Human-to-robot scale ratio.
    pub fn scale_ratio(&self) -> Real {
        self.config.scale_ratio
    }

    /// The index-MCP transfer (r, t) as an isometry (rotation r, translation t).
    pub fn index_mcp(&self) -> &Isometry3<Real> {
        &self.index_mcp
    }

    /// Robot base pose from a prior wrist pose in the index-MCP frame:
    /// R_base = R_h · rᵀ, p_base = p_h − R_base · t.
    pub fn base_from_index_mcp(&self, wrist: &Isometry3<Real>) -> Isometry3<Real> {
        let r_base = wrist.rotation * self.index_mcp.rotation.inverse();
        let p_base = wrist.translation.vector - r_base * self.index_mcp.translation.vector;
        Isometry3::from_parts(Translation3::from(p_base), r_base)
    }

    /// Makes `q` a configuration the hand's actuators can hold: locked joints at their open
    /// value, joints within limits, and each tendon-coupled group (Shadow J1+J2) within its
    /// actuator's range (the excess is removed along the coupling's coefficients).
    pub fn project_feasible(&self, q: &mut [Real]) {
        let clamp = |q: &mut [Real]| {
            for (j, v) in q.iter_mut().enumerate() {
                if let Some((lo, hi)) = self.model.joints()[j].limits {
                    *v = v.clamp(lo, hi);
                }
            }
        };
        for &j in &self.locked {
            q[j] = self.open[j];
        }
        clamp(q);
        for c in self.model.couplings() {
            let Some((lo, hi)) = c.range else { continue };
            let s: Real = c.joints.iter().map(|&(j, k)| k * q[j]).sum();
            let target = s.clamp(lo, hi);
            let norm2: Real = c.joints.iter().map(|&(_, k)| k * k).sum();
            if target != s && norm2 > 0.0 {
                let step = (target - s) / norm2;
                for &(j, k) in &c.joints {
                    q[j] += step * k;
                }
            }
        }
        clamp(q);
    }
}

fn find_link(model: &KinematicModel, hand: &str, what: String, name: &str) -> Result<usize> {
    model.link_index(name).ok_or_else(|| HandError::UnknownLink {
        hand: hand.to_owned(),
        what,
        link: name.to_owned(),
        available: model.link_names(),
    })
}

fn find_joint(model: &KinematicModel, hand: &str, what: String, name: &str) -> Result<usize> {
    model.joint_index(name).ok_or_else(|| HandError::UnknownJoint {
        hand: hand.to_owned(),
        what,
        joint: name.to_owned(),
        available: model.joints().iter().map(|j| j.name.clone()).collect(),
    })
}

/// Loads an MJCF (`.xml`) or URDF (`.urdf`) description by extension.
pub fn load_description(path: &Path) -> Result<KinematicModel> {
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("urdf") => crate::urdf::load_urdf(path),
        _ => crate::mjcf::load_mjcf(path),
    }
}

/// The hands of a grasp: one (single-hand modes) or a right and a left (bimanual). What the
/// optimizer, the lift test and the stages above them take; [`HandSet`] owns the hands it
/// borrows from.
#[derive(Debug, Clone, Copy)]
pub enum Hands<'a> {
    /// One hand (right or left, as its config says).
    Single(&'a Hand),
    /// Right and left.
    Both(&'a Hand, &'a Hand),
}

impl<'a> Hands<'a> {
    /// The hands as a list, right first.
    pub fn list(&self) -> Vec<&'a Hand> {
        match *self {
            Hands::Single(h) => vec![h],
            Hands::Both(r, l) => vec![r, l],
        }
    }

    /// Whether there are two hands.
    pub fn is_bimanual(&self) -> bool {
        matches!(self, Hands::Both(..))
    }
}

/// The hands of a run or a grasp file, owned: the hand of the single-hand modes and, when a
/// bimanual mode is asked for, the other side's hand of the same family.
#[derive(Debug, Clone)]
pub struct HandSet {
    single: Hand,
    other: Option<Hand>,
}

impl HandSet {
    /// The hands `spec` names ([`Hand::for_side`]): its right hand (a config file: the hand it
    /// describes) and, when `bimanual`, its left hand as well, which a config file cannot give.
    pub fn load(spec: &str, bimanual: bool) -> Result<HandSet> {
        if spec.ends_with(".toml") {
            if bimanual {
                return Err(HandError::NotAFamily { path: spec.into() });
            }
            return Ok(HandSet { single: Hand::from_config_file(Path::new(spec))?, other: None });
        }
        let single = Hand::for_side(spec, Side::Right)?;
        let other = if bimanual { Some(Hand::for_side(spec, Side::Left)?) } else { None };
        Ok(HandSet { single, other })
    }

    /// A set of given hands: `single` for the single-hand modes, `left` (with `single` the right
    /// hand) for the bimanual ones.
    pub fn new(single: Hand, left: Option<Hand>) -> HandSet {
        HandSet { single, other: left }
    }

    /// The hand of the single-hand modes.
    pub fn single(&self) -> &Hand {
        &self.single
    }

    /// The left hand of the bimanual modes, if loaded.
    pub fn left(&self) -> Option<&Hand> {
        self.other.as_ref()
    }

    /// The hands of a grasp in `mode` ([`HandSet::hands`]).
    pub fn for_mode(&self, mode: ContactMode) -> Option<Hands<'_>> {
        self.hands(mode.is_bimanual())
    }

    /// The hands of a grasp: the single hand, or right and left for a bimanual one; `None` when
    /// a bimanual grasp is asked of a set without its left hand.
    pub fn hands(&self, bimanual: bool) -> Option<Hands<'_>> {
        if bimanual {
            self.other.as_ref().map(|l| Hands::Both(&self.single, l))
        } else {
            Some(Hands::Single(&self.single))
        }
    }
}

/// A right and a left hand as one model: each hand hangs from a root link with 6 base joints
/// (slide x, y, z, hinge x, y, z); the joint vector is
/// `[right base 6, right fingers, left base 6, left fingers]`. Self-collision pairs include every
/// right–left sphere pair (hand–hand penetration).
#[derive(Clone, Debug)]
pub struct Bimanual {
    model: KinematicModel,
    right: Hand,
    left: Hand,
    contacts: Vec<ContactPoint>,
    modes: [Vec<usize>; 5],
}

impl Bimanual {
    /// Composes `right` and `left`.
    pub fn new(right: Hand, left: Hand) -> Result<Bimanual> {
        let mut model = KinematicModel::empty(PathBuf::from(format!(
            "{} + {}",
            right.description().display(),
            left.description().display()
        )));
        model.append_with_base(right.model(), "right_base", "right/")?;
        let left_link_offset = model.links().len() + 1;
        model.append_with_base(left.model(), "left_base", "left/")?;
        let right_link_offset = 1;
        let mut contacts = Vec::new();
        for (hand, offset, side) in [(&right, right_link_offset, "right"), (&left, left_link_offset, "left")]
        {
            for c in hand.fingertips() {
                contacts.push(ContactPoint {
                    name: format!("{side}/{}", c.name),
                    link: c.link + offset,
                    ..c.clone()
                });
            }
        }
        let n_right = right.fingertips().len();
        let mut modes: [Vec<usize>; 5] = Default::default();
        for mode in ContactMode::ALL {
            let m = &mut modes[mode as usize];
            m.extend(right.mode_contacts(mode).iter().copied());
            if mode.is_bimanual() {
                m.extend(left.mode_contacts(mode).iter().map(|k| k + n_right));
            }
        }
        Ok(Bimanual { model, right, left, contacts, modes })
    }

    /// The composite model.
    pub fn model(&self) -> &KinematicModel {
        &self.model
    }

    /// The right hand.
    pub fn right(&self) -> &Hand {
        &self.right
    }

    /// The left hand.
    pub fn left(&self) -> &Hand {
        &self.left
    }

    /// All fingertip contacts, right then left, with composite link indices.
    pub fn contacts(&self) -> &[ContactPoint] {
        &self.contacts
    }

    /// Indices into [`Bimanual::contacts`] for `mode` (single-hand modes use the right hand).
    pub fn mode_contacts(&self, mode: ContactMode) -> &[usize] {
        &self.modes[mode as usize]
    }

    /// Composite joint vector from base poses (x, y, z, rx, ry, rz each) and finger vectors.
    pub fn joint_vector(
        &self,
        right_base: [Real; 6],
        right: &[Real],
        left_base: [Real; 6],
        left: &[Real],
    ) -> Vec<Real> {
        let mut q = Vec::with_capacity(self.model.dof());
        q.extend_from_slice(&right_base);
        q.extend_from_slice(right);
        q.extend_from_slice(&left_base);
        q.extend_from_slice(left);
        q
    }
}

/// How far a fingertip's pad point may lie from its link's collision geometry, metres.
pub const PAD_TOLERANCE: Real = 0.001;

/// A pad point must lie on its link's collision geometry (within [`PAD_TOLERANCE`]): the
/// optimizer brings the pad point to the object's surface, and MuJoCo collides the geoms, so a
/// pad floating outside them never touches in the simulator and one inside them pushes the geom
/// into the object. The error names the point moved along its normal onto the geometry.
fn check_pad_on_geometry(
    model: &KinematicModel,
    name: &str,
    link: usize,
    point: &Point3<Real>,
    normal: &Vector3<Real>,
) -> std::result::Result<(), String> {
    let link_name = &model.links()[link].name;
    let Some((d, _)) = model.link_signed_distance(link, point) else {
        return Err(format!(
            "fingertip `{name}` is on link {link_name}, which has no collision geometry: MuJoCo could \
             never touch the object with it"
        ));
    };
    if d.abs() <= PAD_TOLERANCE {
        return Ok(());
    }
    // Newton steps along the normal (out of the pad) to the geometry's surface.
    let mut p = *point;
    for _ in 0..8 {
        if let Some((d, g)) = model.link_signed_distance(link, &p) {
            let slope = g.dot(normal);
            if slope.abs() < 0.1 {
                break;
            }
            p -= (d / slope) * normal;
        }
    }
    Err(format!(
        "fingertip `{name}` point [{:.4}, {:.4}, {:.4}] is {:.1} mm {} the collision geometry of {link_name} \
         (it must lie on it, within {:.0} mm, where MuJoCo's contact is); along its normal the surface is at \
         [{:.4}, {:.4}, {:.4}]",
        point.x,
        point.y,
        point.z,
        d.abs() * 1e3,
        if d > 0.0 { "outside" } else { "inside" },
        PAD_TOLERANCE * 1e3,
        p.x,
        p.y,
        p.z
    ))
}
