//! The kinematic model: a tree of links with hinge and slide joints, fixed transforms, collision
//! geometry and sphere proxies; forward kinematics and Jacobians without allocation per call.

use std::ops::Range;
use std::path::PathBuf;

use nalgebra::{Isometry3, Matrix3xX, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::Real;
use crate::error::{HandError, Result};
use crate::spheres;
use crate::surface::Surface;

mod collision;
mod composite;
mod convex;
mod pairs;

pub(crate) use collision::SLACK;
pub use convex::ConvexGeom;

/// Kind of a one-degree-of-freedom joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about an axis through an anchor point (MJCF `hinge`, URDF `revolute`/`continuous`).
    Hinge,
    /// Translation along an axis (MJCF `slide`, URDF `prismatic`).
    Slide,
}

/// One joint. Its index in [`KinematicModel::joints`] is its index in the joint vector.
#[derive(Clone, Debug)]
pub struct Joint {
    /// Joint name from the description file.
    pub name: String,
    /// Hinge or slide.
    pub kind: JointKind,
    /// The link this joint moves (relative to the link's parent).
    pub link: usize,
    /// Unit axis in the link frame.
    pub axis: Unit<Vector3<Real>>,
    /// Anchor point in the link frame (hinges rotate about it).
    pub anchor: Vector3<Real>,
    /// Joint value at which the link sits at its fixed offset (MuJoCo's `qpos0`, MJCF `ref`).
    pub reference: Real,
    /// Lower and upper limit; `None` for an unlimited joint.
    pub limits: Option<(Real, Real)>,
}

/// One link (MJCF body, URDF link).
#[derive(Clone, Debug)]
pub struct Link {
    /// Link name from the description file.
    pub name: String,
    /// Parent link; `None` for a link attached to the base frame.
    pub parent: Option<usize>,
    /// Fixed transform from the parent frame (or the base frame) to this link at zero joint motion.
    pub offset: Isometry3<Real>,
    /// The joints of this link, applied in order after `offset`.
    pub joints: Range<usize>,
}

/// Collision shape in its geom frame (MuJoCo's conventions: capsules and cylinders along z, sizes
/// as half lengths).
#[derive(Clone, Debug)]
pub enum Shape {
    /// Sphere.
    Sphere {
        /// Radius.
        radius: Real,
    },
    /// Capsule along z.
    Capsule {
        /// Radius.
        radius: Real,
        /// Half length of the segment.
        half_length: Real,
    },
    /// Cylinder along z.
    Cylinder {
        /// Radius.
        radius: Real,
        /// Half height.
        half_length: Real,
    },
    /// Box.
    Box {
        /// Half extents.
        half_extents: Vector3<Real>,
    },
    /// Ellipsoid.
    Ellipsoid {
        /// Semi-axes.
        radii: Vector3<Real>,
    },
    /// Convex hull of a mesh (vertices of the hull, computed with parry3d).
    ConvexHull {
        /// Hull vertices in the geom frame.
        points: Vec<Point3<Real>>,
    },
}

/// A collision geom attached to a link.
#[derive(Clone, Debug)]
pub struct CollisionGeom {
    /// Geom name (may be empty).
    pub name: String,
    /// The link it belongs to.
    pub link: usize,
    /// Pose of the geom frame in the link frame.
    pub pose: Isometry3<Real>,
    /// The shape.
    pub shape: Shape,
}

/// A named point on a link (MJCF site).
#[derive(Clone, Debug)]
pub struct Site {
    /// Site name.
    pub name: String,
    /// The link it belongs to.
    pub link: usize,
    /// Pose in the link frame.
    pub pose: Isometry3<Real>,
}

/// A proxy sphere fitted to a link's collision geometry.
#[derive(Clone, Copy, Debug)]
pub struct Sphere {
    /// The link it belongs to.
    pub link: usize,
    /// Centre in the link frame.
    pub center: Point3<Real>,
    /// Radius.
    pub radius: Real,
}

/// Joints driven together by one actuator through a fixed tendon (the Shadow's distal joints):
/// the actuator sets `sum(coef * q)`, within `range`.
#[derive(Clone, Debug)]
pub struct Coupling {
    /// The actuator's name.
    pub name: String,
    /// (joint index, coefficient).
    pub joints: Vec<(usize, Real)>,
    /// Control range of the actuator (tendon length it can hold), if limited.
    pub range: Option<(Real, Real)>,
}

/// A kinematic tree with collision geometry, as loaded from MJCF or URDF.
#[derive(Clone, Debug)]
pub struct KinematicModel {
    pub(crate) source: PathBuf,
    pub(crate) links: Vec<Link>,
    pub(crate) joints: Vec<Joint>,
    pub(crate) geoms: Vec<CollisionGeom>,
    pub(crate) sites: Vec<Site>,
    pub(crate) couplings: Vec<Coupling>,
    pub(crate) spheres: Vec<Sphere>,
    /// Joint indices that move link i: `chain[chain_ranges[i]]`, root first.
    chain: Vec<u32>,
    chain_ranges: Vec<Range<usize>>,
    /// Sphere pairs checked for self collision (indices into `spheres`), grouped by link pair.
    pub(crate) self_pairs: Vec<(u32, u32)>,
    /// Link pairs with their range in `self_pairs`, for bounding-sphere culling.
    link_pairs: Vec<LinkPair>,
    /// Per link: bounding sphere (centre in the link frame, radius) of its proxy spheres.
    link_bounds: Vec<(Point3<Real>, Real)>,
    /// Per link: its range in `spheres` (spheres are stored link by link).
    link_spheres: Vec<Range<usize>>,
    /// Surface points of the collision geoms and their solids, link by link.
    pub(crate) surface: Surface,
    /// Link pairs checked for self collision with surface points (lower index first).
    pub(crate) surface_pairs: Vec<(u32, u32)>,
    /// Link pairs the description file excludes from collision (MJCF `<contact><exclude>`).
    pub(crate) excluded: Vec<(usize, usize)>,
    /// The geoms as convex shapes ([`KinematicModel::convex_geoms`]), made on first use.
    pub(crate) convex: std::sync::OnceLock<Vec<Vec<ConvexGeom>>>,
}

/// A pair of links whose sphere pairs are `self_pairs[range]`.
#[derive(Clone, Debug)]
struct LinkPair {
    a: u32,
    b: u32,
    range: Range<usize>,
}

/// Scratch and result buffers for [`KinematicModel::forward`]; allocate once per thread with
/// [`KinematicModel::new_state`] and reuse.
#[derive(Clone, Debug)]
pub struct KinematicState {
    poses: Vec<Isometry3<Real>>,
    axis_world: Vec<Vector3<Real>>,
    anchor_world: Vec<Vector3<Real>>,
    sphere_centers: Vec<Point3<Real>>,
    bound_centers: Vec<Point3<Real>>,
    link_moved: Vec<bool>,
    /// World centres of the links' surface bounding spheres (set by `forward`).
    surface_bounds: Vec<Point3<Real>>,
    surface_world: Vec<Point3<Real>>,
}

impl KinematicState {
    /// World pose of every link, after [`KinematicModel::forward`].
    pub fn link_poses(&self) -> &[Isometry3<Real>] {
        &self.poses
    }

    /// World pose of link `link`.
    pub fn link_pose(&self, link: usize) -> &Isometry3<Real> {
        &self.poses[link]
    }

    /// World centres of the proxy spheres, after [`KinematicModel::update_spheres`].
    pub fn sphere_centers(&self) -> &[Point3<Real>] {
        &self.sphere_centers
    }

    /// World positions of the surface points, after [`KinematicModel::update_surface`].
    pub fn surface_points(&self) -> &[Point3<Real>] {
        &self.surface_world
    }
}

/// A surface point of one link within `margin` of (or inside) another link of the same model,
/// from [`KinematicModel::surface_self_contacts`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SelfContact {
    /// The link the surface point belongs to.
    pub link: usize,
    /// The link it is close to or inside.
    pub other: usize,
    /// World position of the point.
    pub point: Point3<Real>,
    /// Signed distance of the point to `other`'s geometry (negative inside).
    pub distance: Real,
    /// World unit direction out of `other` at the point (the distance's gradient).
    pub normal: Vector3<Real>,
    /// Index of the point in [`KinematicModel::surface_points`].
    pub index: usize,
    /// The feature of `other` the distance was measured to (a face, edge region …): the
    /// distance has a kink where it changes.
    pub feature: u32,
}

/// Result of a sphere-proxy self-collision query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SelfCollision {
    /// Smallest signed distance (centre distance minus radii) over the checked pairs; negative
    /// means penetration. `Real::INFINITY` when there are no pairs.
    pub min_distance: Real,
    /// Sum over the checked pairs of the penetration depth (0 where they are apart).
    pub penetration: Real,
}

impl KinematicModel {
    /// Builds a model from its parts, checking the tree and limits, and fits proxy spheres.
    ///
    /// Links must be listed parents first; joint `i` must belong to the link whose `joints` range
    /// holds `i`.
    pub(crate) fn new(
        source: PathBuf,
        links: Vec<Link>,
        joints: Vec<Joint>,
        geoms: Vec<CollisionGeom>,
        sites: Vec<Site>,
        couplings: Vec<Coupling>,
    ) -> Result<Self> {
        for joint in &joints {
            if let Some((lo, hi)) = joint.limits {
                check_limits(&joint.name, lo, hi)?;
            }
        }
        let mut chain = Vec::new();
        let mut chain_ranges: Vec<Range<usize>> = Vec::with_capacity(links.len());
        for (i, link) in links.iter().enumerate() {
            let start = chain.len();
            if let Some(p) = link.parent {
                if p >= i {
                    return Err(HandError::Unsupported {
                        path: source.clone(),
                        message: format!("link `{}` is listed before its parent", link.name),
                    });
                }
                let parent_range = chain_ranges[p].clone();
                chain.extend_from_within(parent_range);
            }
            chain.extend(link.joints.clone().map(|j| j as u32));
            chain_ranges.push(start..chain.len());
        }
        let surface = Surface::build(&geoms, links.len());
        let spheres = spheres::inscribed(spheres::fit_links(&geoms, links.len()), &surface);
        Ok(Self {
            source,
            links,
            joints,
            geoms,
            sites,
            couplings,
            spheres,
            chain,
            chain_ranges,
            self_pairs: Vec::new(),
            link_pairs: Vec::new(),
            link_bounds: Vec::new(),
            link_spheres: Vec::new(),
            surface,
            surface_pairs: Vec::new(),
            excluded: Vec::new(),
            convex: std::sync::OnceLock::new(),
        })
    }

    /// The description file this model was loaded from.
    pub fn source(&self) -> &std::path::Path {
        &self.source
    }

    /// Number of joints (length of the joint vector).
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The links, parents first.
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    /// The joints, in joint-vector order.
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// The collision geoms.
    pub fn geoms(&self) -> &[CollisionGeom] {
        &self.geoms
    }

    /// The named sites.
    pub fn sites(&self) -> &[Site] {
        &self.sites
    }

    /// Joint couplings driven by one actuator.
    pub fn couplings(&self) -> &[Coupling] {
        &self.couplings
    }

    /// The proxy spheres.
    pub fn spheres(&self) -> &[Sphere] {
        &self.spheres
    }

    /// The sphere pairs checked by [`KinematicModel::self_collision`].
    pub fn self_pairs(&self) -> &[(u32, u32)] {
        &self.self_pairs
    }

    /// Index of the link named `name`.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Index of the joint named `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The link names, parents first.
    pub fn link_names(&self) -> Vec<String> {
        self.links.iter().map(|l| l.name.clone()).collect()
    }

    /// Joint indices that move `link`, root first.
    pub fn chain(&self, link: usize) -> impl Iterator<Item = usize> + '_ {
        self.chain[self.chain_ranges[link].clone()].iter().map(|&j| j as usize)
    }

    /// Allocates the buffers [`KinematicModel::forward`] writes into.
    pub fn new_state(&self) -> KinematicState {
        KinematicState {
            poses: vec![Isometry3::identity(); self.links.len()],
            axis_world: vec![Vector3::zeros(); self.joints.len()],
            anchor_world: vec![Vector3::zeros(); self.joints.len()],
            sphere_centers: vec![Point3::origin(); self.spheres.len()],
            bound_centers: vec![Point3::origin(); self.links.len()],
            link_moved: vec![false; self.links.len()],
            surface_bounds: vec![Point3::origin(); self.links.len()],
            surface_world: vec![Point3::origin(); self.surface.points.len()],
        }
    }

    /// A joint vector drawn uniformly within limits (unlimited joints: [-pi, pi]), reproducible
    /// from `seed` (ChaCha8).
    pub fn random_qpos(&self, seed: u64) -> Vec<Real> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        self.joints
            .iter()
            .map(|j| {
                let (lo, hi) = j.limits.unwrap_or((-std::f64::consts::PI, std::f64::consts::PI));
                if hi > lo { rng.random_range(lo..=hi) } else { lo }
            })
            .collect()
    }

    /// Checks a joint vector from outside the process: length and finiteness.
    pub fn check_joint_vector(&self, q: &[Real]) -> Result<()> {
        if q.len() != self.dof() {
            return Err(HandError::BadJointVector(format!(
                "has {} entries, the model has {} joints",
                q.len(),
                self.dof()
            )));
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(HandError::BadJointVector(format!(
                "entry {i} ({}) is not finite",
                self.joints[i].name
            )));
        }
        Ok(())
    }

    /// Forward kinematics: world poses of all links for base pose `base` and joint vector `q`,
    /// computed as MuJoCo's `mj_kinematics` does. No allocation.
    ///
    /// # Panics
    /// If `q.len() != self.dof()` or `state` was made for another model.
    pub fn forward(&self, base: &Isometry3<Real>, q: &[Real], state: &mut KinematicState) {
        assert_eq!(q.len(), self.joints.len(), "joint vector length");
        assert_eq!(state.poses.len(), self.links.len(), "state of another model");
        for (i, link) in self.links.iter().enumerate() {
            let mut x = match link.parent {
                Some(p) => state.poses[p] * link.offset,
                None => base * link.offset,
            };
            for j in link.joints.clone() {
                let joint = &self.joints[j];
                let axis_w = x.rotation * joint.axis.into_inner();
                let anchor_w = x.rotation * joint.anchor + x.translation.vector;
                state.axis_world[j] = axis_w;
                state.anchor_world[j] = anchor_w;
                let d = q[j] - joint.reference;
                match joint.kind {
                    JointKind::Hinge => {
                        x.rotation *= UnitQuaternion::from_axis_angle(&joint.axis, d);
                        if joint.anchor != Vector3::zeros() {
                            x.translation = Translation3::from(anchor_w - x.rotation * joint.anchor);
                        }
                    }
                    JointKind::Slide => {
                        x.translation.vector += axis_w * d;
                    }
                }
            }
            state.surface_bounds[i] = x * self.surface.bounds[i].0;
            state.poses[i] = x;
        }
    }

    /// Jacobian of a world point `p` rigidly attached to `link` (3 × dof), after
    /// [`KinematicModel::forward`]. Columns of joints outside the link's chain are zero.
    pub fn point_jacobian(
        &self,
        state: &KinematicState,
        link: usize,
        p: &Point3<Real>,
        out: &mut Matrix3xX<Real>,
    ) {
        out.fill(0.0);
        for j in self.chain(link) {
            let a = state.axis_world[j];
            let col = match self.joints[j].kind {
                JointKind::Hinge => a.cross(&(p.coords - state.anchor_world[j])),
                JointKind::Slide => a,
            };
            out.set_column(j, &col);
        }
    }

    /// Jacobian of a world direction `d` rigidly attached to `link` (3 × dof): column j is
    /// `axis_j × d` for hinges, zero for slides.
    pub fn direction_jacobian(
        &self,
        state: &KinematicState,
        link: usize,
        d: &Vector3<Real>,
        out: &mut Matrix3xX<Real>,
    ) {
        out.fill(0.0);
        for j in self.chain(link) {
            if self.joints[j].kind == JointKind::Hinge {
                out.set_column(j, &state.axis_world[j].cross(d));
            }
        }
    }

    /// Angular-velocity Jacobian of `link` (3 × dof), world frame.
    pub fn rotation_jacobian(&self, state: &KinematicState, link: usize, out: &mut Matrix3xX<Real>) {
        out.fill(0.0);
        for j in self.chain(link) {
            if self.joints[j].kind == JointKind::Hinge {
                out.set_column(j, &state.axis_world[j]);
            }
        }
    }

    /// World pose of joint `j`'s axis (anchor, unit axis) after [`KinematicModel::forward`].
    pub fn joint_axis_world(&self, state: &KinematicState, j: usize) -> (Point3<Real>, Vector3<Real>) {
        (Point3::from(state.anchor_world[j]), state.axis_world[j])
    }
}

/// Rejects inverted or non-finite limits.
pub(crate) fn check_limits(joint: &str, lo: Real, hi: Real) -> Result<()> {
    if lo.is_finite() && hi.is_finite() && lo <= hi {
        Ok(())
    } else {
        Err(HandError::InvalidLimits { joint: joint.to_owned(), lower: lo, upper: hi })
    }
}
