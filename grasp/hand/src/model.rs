//! The kinematic model: a tree of links with hinge and slide joints, fixed transforms, collision
//! geometry and sphere proxies; forward kinematics and Jacobians without allocation per call.

use std::ops::Range;
use std::path::PathBuf;

use nalgebra::{Isometry3, Matrix3xX, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::Real;
use crate::error::{HandError, Result};
use crate::spheres;
use crate::surface::{Surface, SurfacePoint};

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
    surface_world: Vec<Point3<Real>>,
    cluster_world: Vec<Point3<Real>>,
    solid_world: Vec<Point3<Real>>,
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
        let spheres = spheres::fit_links(&geoms, links.len());
        let surface = Surface::build(&geoms, links.len());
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
            surface_world: vec![Point3::origin(); self.surface.points.len()],
            cluster_world: vec![Point3::origin(); self.surface.clusters.len()],
            solid_world: vec![Point3::origin(); self.surface.solids.len()],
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

    /// Moves the proxy spheres to the link poses of `state` (after [`KinematicModel::forward`]).
    pub fn update_spheres(&self, state: &mut KinematicState) {
        let mut last = usize::MAX;
        let mut rot = nalgebra::Matrix3::identity();
        let mut tr = Vector3::zeros();
        for (c, s) in state.sphere_centers.iter_mut().zip(&self.spheres) {
            if s.link != last {
                last = s.link;
                let pose = &state.poses[last];
                rot = *pose.rotation.to_rotation_matrix().matrix();
                tr = pose.translation.vector;
            }
            *c = Point3::from(rot * s.center.coords + tr);
        }
    }

    /// Surface points of the collision geoms (link frames), stored link by link: the geometry
    /// MuJoCo collides (corners and edges included), about one point per 6 × 6 mm of surface,
    /// 16 to 128 per link.
    pub fn surface_points(&self) -> &[SurfacePoint] {
        &self.surface.points
    }

    /// The range of `link`'s points in [`KinematicModel::surface_points`].
    pub fn link_surface(&self, link: usize) -> Range<usize> {
        self.surface.link_points[link].clone()
    }

    /// Bounding sphere of `link`'s surface points: centre in the link frame, radius.
    pub fn link_surface_bound(&self, link: usize) -> (Point3<Real>, Real) {
        self.surface.bounds[link]
    }

    /// Link pairs checked by [`KinematicModel::surface_self_contacts`].
    pub fn surface_pairs(&self) -> &[(u32, u32)] {
        &self.surface_pairs
    }

    /// Moves the surface points to the link poses of `state` (after [`KinematicModel::forward`]).
    pub fn update_surface(&self, state: &mut KinematicState) {
        for (link, range) in self.surface.link_points.iter().enumerate() {
            let pose = &state.poses[link];
            let rot = pose.rotation.to_rotation_matrix();
            for k in range.clone() {
                state.surface_world[k] =
                    Point3::from(rot * self.surface.points[k].point.coords + pose.translation.vector);
            }
            for c in self.surface.link_clusters[link].clone() {
                state.cluster_world[c] =
                    Point3::from(rot * self.surface.clusters[c].1.coords + pose.translation.vector);
            }
            for k in self.surface.link_solids[link].clone() {
                state.solid_world[k] =
                    Point3::from(rot * self.surface.solid_bounds[k].0.coords + pose.translation.vector);
            }
        }
    }

    /// Surface points of `link` (this model, at `state`) closer than `margin` to link `other` of
    /// `other_model` (at `other_state`), appended to `out`; returns the deepest penetration.
    /// Point clusters are culled against the bounding spheres of the other link's solids.
    #[allow(clippy::too_many_arguments)]
    fn link_contacts(
        &self,
        state: &KinematicState,
        link: usize,
        other_model: &KinematicModel,
        other_state: &KinematicState,
        other: usize,
        margin: Real,
        out: &mut Vec<SelfContact>,
    ) -> Real {
        const MAX_CANDIDATES: usize = 32;
        let mut deepest: Real = 0.0;
        let pose = &other_state.poses[other];
        let rot = *pose.rotation.to_rotation_matrix().matrix();
        let origin = pose.translation.vector;
        let solids = other_model.surface.link_solids[other].clone();
        let bounds = &other_model.surface.solid_bounds;
        for c in self.surface.link_clusters[link].clone() {
            let (range, _, rc) = &self.surface.clusters[c];
            let cw = state.cluster_world[c];
            // The other link's solids this cluster can reach (all of them if too many).
            let mut cand = [0usize; MAX_CANDIDATES];
            let mut n = 0;
            let mut overflow = false;
            for k in solids.clone() {
                let reach = bounds[k].1 + rc + margin;
                if (cw - other_state.solid_world[k]).norm_squared() <= reach * reach {
                    if n == MAX_CANDIDATES {
                        overflow = true;
                        break;
                    }
                    cand[n] = k;
                    n += 1;
                }
            }
            if n == 0 {
                continue;
            }
            for k in range.clone() {
                let x = state.surface_world[k];
                let local = Point3::from(rot.tr_mul(&(x.coords - origin)));
                let mut best: Option<(Real, Vector3<Real>, u32)> = None;
                if overflow {
                    best = other_model.surface.link_distance_within(other, &local, margin);
                } else {
                    for &sk in &cand[..n] {
                        let reach = bounds[sk].1 + margin;
                        if (x - other_state.solid_world[sk]).norm_squared() > reach * reach {
                            continue;
                        }
                        if let Some((d, g, f)) =
                            other_model.surface.solids[sk].distance_within(&local, margin)
                            && best.is_none_or(|(b, _, _)| d < b)
                        {
                            best = Some((d, g, (sk - solids.start) as u32 * 4096 + f));
                        }
                    }
                }
                if let Some((d, g, feature)) = best {
                    deepest = deepest.max(-d);
                    out.push(SelfContact {
                        link,
                        other,
                        point: x,
                        distance: d,
                        normal: rot * g,
                        index: k,
                        feature,
                    });
                }
            }
        }
        deepest
    }

    /// Signed distance of the world point `p` to `link`'s collision geometry at the pose of
    /// `state` (negative inside), with the world outward direction; `None` for a link without
    /// collision geometry.
    pub fn surface_distance(
        &self,
        state: &KinematicState,
        link: usize,
        p: &Point3<Real>,
    ) -> Option<(Real, Vector3<Real>)> {
        let pose = &state.poses[link];
        let local = pose.inverse_transform_point(p);
        self.surface.link_distance(link, &local).map(|(d, g, _)| (d, pose.rotation * g))
    }

    /// Surface points of this model's links closer than `margin` to (or inside) a link of
    /// `other` (another hand), into `out` (cleared first): `link` is this model's, `other` the
    /// other model's link. Both states after `forward` and `update_surface`. Returns the
    /// largest penetration depth found (0 if none). Call it both ways for the symmetric check.
    pub fn surface_contacts_with(
        &self,
        state: &KinematicState,
        other: &KinematicModel,
        other_state: &KinematicState,
        margin: Real,
        out: &mut Vec<SelfContact>,
    ) -> Real {
        out.clear();
        let mut deepest: Real = 0.0;
        for la in 0..self.links.len() {
            if self.surface.link_points[la].is_empty() {
                continue;
            }
            let (ca, ra) = self.surface.bounds[la];
            let ca_w = state.poses[la] * ca;
            for lb in 0..other.links.len() {
                if other.surface.link_solids[lb].is_empty() {
                    continue;
                }
                let (cb, rb) = other.surface.bounds[lb];
                if (ca_w - other_state.poses[lb] * cb).norm() - ra - rb > margin {
                    continue;
                }
                deepest = deepest.max(self.link_contacts(state, la, other, other_state, lb, margin, out));
            }
        }
        deepest
    }

    /// Surface points of one link closer than `margin` to another link of the pair list
    /// [`KinematicModel::surface_pairs`] (both directions), into `out` (cleared first), at the
    /// pose of `state` after [`KinematicModel::forward`] and [`KinematicModel::update_surface`].
    /// Returns the largest penetration depth found (0 if none).
    pub fn surface_self_contacts(
        &self,
        state: &KinematicState,
        margin: Real,
        out: &mut Vec<SelfContact>,
    ) -> Real {
        out.clear();
        let mut deepest: Real = 0.0;
        for &(a, b) in &self.surface_pairs {
            let (a, b) = (a as usize, b as usize);
            let (ca, ra) = self.surface.bounds[a];
            let (cb, rb) = self.surface.bounds[b];
            let gap = (state.poses[a] * ca - state.poses[b] * cb).norm() - ra - rb;
            if gap > margin {
                continue;
            }
            deepest = deepest.max(self.link_contacts(state, a, self, state, b, margin, out));
            deepest = deepest.max(self.link_contacts(state, b, self, state, a, margin, out));
        }
        deepest
    }

    /// Sphere-proxy self-collision over [`KinematicModel::self_pairs`] for the link poses of
    /// `state` (after [`KinematicModel::forward`]; moves the spheres it needs itself). Link
    /// pairs whose bounding spheres are apart and farther than the closest pair so far are
    /// skipped, and square roots are taken only where a pair can matter, which keeps both
    /// results exact.
    pub fn self_collision(&self, state: &mut KinematicState) -> SelfCollision {
        for (i, (c, _)) in self.link_bounds.iter().enumerate() {
            state.bound_centers[i] = state.poses[i] * c;
            state.link_moved[i] = false;
        }
        let mut min_distance = Real::INFINITY;
        let mut penetration = 0.0;
        for lp in &self.link_pairs {
            let (la, lb) = (lp.a as usize, lp.b as usize);
            let bound = (state.bound_centers[la] - state.bound_centers[lb]).norm()
                - self.link_bounds[la].1
                - self.link_bounds[lb].1;
            if bound > 0.0 && bound >= min_distance {
                continue;
            }
            for l in [la, lb] {
                if !state.link_moved[l] {
                    state.link_moved[l] = true;
                    let pose = &state.poses[l];
                    let rot = pose.rotation.to_rotation_matrix();
                    for k in self.link_spheres[l].clone() {
                        state.sphere_centers[k] =
                            Point3::from(rot * self.spheres[k].center.coords + pose.translation.vector);
                    }
                }
            }
            // A link pair's sphere pairs are all of la's spheres against all of lb's.
            let c = &state.sphere_centers;
            let (cb, rb) = (state.bound_centers[lb], self.link_bounds[lb].1);
            for a in self.link_spheres[la].clone() {
                let (ca, ra) = (c[a], self.spheres[a].radius);
                let da = (ca - cb).norm() - ra - rb;
                if da > 0.0 && da >= min_distance {
                    continue;
                }
                for b in self.link_spheres[lb].clone() {
                    let rsum = ra + self.spheres[b].radius;
                    let d2 = (ca - c[b]).norm_squared();
                    let t = min_distance + rsum;
                    if d2 >= rsum * rsum && t > 0.0 && d2 >= t * t {
                        continue;
                    }
                    let d = d2.sqrt() - rsum;
                    min_distance = min_distance.min(d);
                    if d < 0.0 {
                        penetration -= d;
                    }
                }
            }
        }
        SelfCollision { min_distance, penetration }
    }

    /// Sorts `self_pairs` by link pair and computes the link bounding spheres.
    fn group_pairs(&mut self) {
        let spheres = &self.spheres;
        let key = |&(a, b): &(u32, u32)| {
            let (la, lb) = (spheres[a as usize].link, spheres[b as usize].link);
            (la.min(lb), la.max(lb))
        };
        self.self_pairs.sort_by_key(key);
        let mut link_pairs: Vec<LinkPair> = Vec::new();
        for (k, p) in self.self_pairs.iter().enumerate() {
            let (la, lb) = key(p);
            match link_pairs.last_mut() {
                Some(lp) if (lp.a as usize, lp.b as usize) == (la, lb) => lp.range.end = k + 1,
                _ => link_pairs.push(LinkPair { a: la as u32, b: lb as u32, range: k..k + 1 }),
            }
        }
        self.link_pairs = link_pairs;
        self.link_spheres = (0..self.links.len())
            .map(|l| {
                let start = self.spheres.iter().position(|s| s.link == l).unwrap_or(0);
                let n = self.spheres.iter().filter(|s| s.link == l).count();
                start..start + n
            })
            .collect();
        debug_assert!(
            self.link_spheres
                .iter()
                .enumerate()
                .all(|(l, r)| self.spheres[r.clone()].iter().all(|s| s.link == l)),
            "spheres must be stored link by link"
        );
        debug_assert!(
            self.link_pairs.iter().all(|lp| lp.range.len()
                == self.link_spheres[lp.a as usize].len() * self.link_spheres[lp.b as usize].len()),
            "a link pair holds all sphere pairs of its two links"
        );
        self.link_bounds = (0..self.links.len())
            .map(|l| {
                let mine: Vec<&Sphere> = self.spheres.iter().filter(|s| s.link == l).collect();
                if mine.is_empty() {
                    return (Point3::origin(), 0.0);
                }
                let c =
                    mine.iter().fold(Vector3::zeros(), |acc, s| acc + s.center.coords) / mine.len() as Real;
                let r = mine.iter().map(|s| (s.center.coords - c).norm() + s.radius).fold(0.0, Real::max);
                (Point3::from(c), r)
            })
            .collect();
    }

    /// Chooses the sphere pairs for self collision: pairs on different links that are not
    /// parent and child, not in `excluded` (link index pairs), and not closer than `margin` at the
    /// open-hand joint vector `open` (pairs that touch in the open hand are part of the design).
    pub(crate) fn build_self_pairs(&mut self, open: &[Real], excluded: &[(usize, usize)], margin: Real) {
        let n_links = self.links.len();
        let mut skip = vec![false; n_links * n_links];
        let mut mark = |a: usize, b: usize| {
            skip[a * n_links + b] = true;
            skip[b * n_links + a] = true;
        };
        for (i, link) in self.links.iter().enumerate() {
            mark(i, i);
            if let Some(p) = link.parent {
                mark(i, p);
            }
        }
        for &(a, b) in excluded.iter().chain(&self.excluded) {
            mark(a, b);
        }
        let mut state = self.new_state();
        self.forward(&Isometry3::identity(), open, &mut state);
        self.update_spheres(&mut state);
        // Link pairs with any sphere pair touching at the open hand are skipped as a whole.
        let mut touching = vec![false; n_links * n_links];
        for (a, sa) in self.spheres.iter().enumerate() {
            for (b, sb) in self.spheres.iter().enumerate().skip(a + 1) {
                let d = (state.sphere_centers[a] - state.sphere_centers[b]).norm() - sa.radius - sb.radius;
                if d < margin {
                    touching[sa.link * n_links + sb.link] = true;
                    touching[sb.link * n_links + sa.link] = true;
                }
            }
        }
        let mut pairs = Vec::new();
        for (a, sa) in self.spheres.iter().enumerate() {
            for (b, sb) in self.spheres.iter().enumerate().skip(a + 1) {
                let k = sa.link * n_links + sb.link;
                if !skip[k] && !touching[k] {
                    pairs.push((a as u32, b as u32));
                }
            }
        }
        self.self_pairs = pairs;
        self.group_pairs();
        // Surface pairs: the same rules with the exact geometry; a pair closer than `margin`
        // at the open hand touches by design and is left out.
        self.update_surface(&mut state);
        let mut surface_pairs = Vec::new();
        let mut probe = Vec::new();
        for a in 0..n_links {
            for b in a + 1..n_links {
                if skip[a * n_links + b]
                    || self.surface.link_points[a].is_empty()
                    || self.surface.link_points[b].is_empty()
                {
                    continue;
                }
                probe.clear();
                self.link_contacts(&state, a, self, &state, b, margin, &mut probe);
                self.link_contacts(&state, b, self, &state, a, margin, &mut probe);
                if probe.is_empty() {
                    surface_pairs.push((a as u32, b as u32));
                }
            }
        }
        self.surface_pairs = surface_pairs;
    }

    /// Appends `other` under a new root link `root_name` that carries 6 base joints (slide x, y,
    /// z, then hinge x, y, z, all at the root origin); `other`'s root links hang from it.
    /// Used for the bimanual composite. Self pairs of `other` are kept; pairs between the
    /// existing links and `other` are all added.
    pub(crate) fn append_with_base(
        &mut self,
        other: &KinematicModel,
        root_name: &str,
        prefix: &str,
    ) -> Result<()> {
        let link_offset = self.links.len() + 1;
        let joint_offset = self.joints.len() + 6;
        let sphere_offset = self.spheres.len();
        let old_spheres = self.spheres.len();
        let root = self.links.len();
        let base_joint_start = self.joints.len();
        let axes = [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()];
        for (k, kind, label) in [
            (0, JointKind::Slide, "tx"),
            (1, JointKind::Slide, "ty"),
            (2, JointKind::Slide, "tz"),
            (0, JointKind::Hinge, "rx"),
            (1, JointKind::Hinge, "ry"),
            (2, JointKind::Hinge, "rz"),
        ] {
            self.joints.push(Joint {
                name: format!("{prefix}base_{label}"),
                kind,
                link: root,
                axis: axes[k],
                anchor: Vector3::zeros(),
                reference: 0.0,
                limits: None,
            });
        }
        self.links.push(Link {
            name: root_name.to_owned(),
            parent: None,
            offset: Isometry3::identity(),
            joints: base_joint_start..base_joint_start + 6,
        });
        for l in &other.links {
            self.links.push(Link {
                name: format!("{prefix}{}", l.name),
                parent: Some(l.parent.map_or(root, |p| p + link_offset)),
                offset: l.offset,
                joints: l.joints.start + joint_offset..l.joints.end + joint_offset,
            });
        }
        for j in &other.joints {
            let mut j = j.clone();
            j.name = format!("{prefix}{}", j.name);
            j.link += link_offset;
            self.joints.push(j);
        }
        for g in &other.geoms {
            let mut g = g.clone();
            g.link += link_offset;
            self.geoms.push(g);
        }
        for s in &other.sites {
            let mut s = s.clone();
            s.name = format!("{prefix}{}", s.name);
            s.link += link_offset;
            self.sites.push(s);
        }
        for c in &other.couplings {
            self.couplings.push(Coupling {
                name: format!("{prefix}{}", c.name),
                joints: c.joints.iter().map(|&(j, k)| (j + joint_offset, k)).collect(),
                range: c.range,
            });
        }
        // Rebuild the chains, keep both sphere sets and pair lists, add all cross pairs.
        let mut rebuilt = KinematicModel::new(
            self.source.clone(),
            std::mem::take(&mut self.links),
            std::mem::take(&mut self.joints),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        )?;
        rebuilt.geoms = std::mem::take(&mut self.geoms);
        rebuilt.sites = std::mem::take(&mut self.sites);
        rebuilt.couplings = std::mem::take(&mut self.couplings);
        let mut spheres = std::mem::take(&mut self.spheres);
        spheres.extend(other.spheres.iter().map(|s| Sphere { link: s.link + link_offset, ..*s }));
        rebuilt.spheres = spheres;
        rebuilt.self_pairs = merged_pairs(
            std::mem::take(&mut self.self_pairs),
            &other.self_pairs,
            old_spheres,
            sphere_offset,
            other.spheres.len(),
        );
        rebuilt.group_pairs();
        rebuilt.surface = Surface::build(&rebuilt.geoms, rebuilt.links.len());
        rebuilt.surface_pairs = merged_pairs(
            std::mem::take(&mut self.surface_pairs),
            &other.surface_pairs,
            link_offset - 1,
            link_offset,
            other.links.len(),
        );
        let mut excluded = std::mem::take(&mut self.excluded);
        excluded.extend(other.excluded.iter().map(|&(a, b)| (a + link_offset, b + link_offset)));
        rebuilt.excluded = excluded;
        *self = rebuilt;
        Ok(())
    }

    /// An empty model (no links) to append hands to.
    pub(crate) fn empty(source: PathBuf) -> Self {
        Self {
            source,
            links: Vec::new(),
            joints: Vec::new(),
            geoms: Vec::new(),
            sites: Vec::new(),
            couplings: Vec::new(),
            spheres: Vec::new(),
            chain: Vec::new(),
            chain_ranges: Vec::new(),
            self_pairs: Vec::new(),
            link_pairs: Vec::new(),
            link_bounds: Vec::new(),
            link_spheres: Vec::new(),
            surface: Surface::default(),
            surface_pairs: Vec::new(),
            excluded: Vec::new(),
        }
    }

    /// Replaces joint `j`'s limits (checked).
    pub(crate) fn set_limits(&mut self, j: usize, lo: Real, hi: Real) -> Result<()> {
        check_limits(&self.joints[j].name, lo, hi)?;
        self.joints[j].limits = Some((lo, hi));
        Ok(())
    }
}

/// The pair list of a composite: `mine` (indices below `n_mine`), `theirs` shifted by `offset`,
/// then every cross pair of one of mine with one of their `n_theirs`.
fn merged_pairs(
    mut mine: Vec<(u32, u32)>,
    theirs: &[(u32, u32)],
    n_mine: usize,
    offset: usize,
    n_theirs: usize,
) -> Vec<(u32, u32)> {
    mine.extend(theirs.iter().map(|&(a, b)| (a + offset as u32, b + offset as u32)));
    for a in 0..n_mine {
        for b in 0..n_theirs {
            mine.push((a as u32, (b + offset) as u32));
        }
    }
    mine
}

/// Rejects inverted or non-finite limits.
pub(crate) fn check_limits(joint: &str, lo: Real, hi: Real) -> Result<()> {
    if lo.is_finite() && hi.is_finite() && lo <= hi {
        Ok(())
    } else {
        Err(HandError::InvalidLimits { joint: joint.to_owned(), lower: lo, upper: hi })
    }
}
