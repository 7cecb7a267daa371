//! The hand's exact collision geometry for the optimizer: points spread over the surface of
//! every link's collision geoms, and signed distances to those geoms.
//!
//! Sphere proxies are inscribed in the links, so a flat pad (LEAP's fingertips, boxes of its
//! phalanges) reaches millimetres beyond them where no sphere sees it; MuJoCo collides the
//! real geoms. Surface points on the real geoms close that gap: a point inside the object or
//! inside another link is a penetration the simulator will also see.

use std::ops::Range;

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use crate::Real;
use crate::model::{CollisionGeom, Shape};

/// Target spacing of surface points, metres, before thinning.
const SPACING: Real = 0.003;

/// Spacing the thinned points aim at: a link keeps about area / THINNED² points.
const THINNED: Real = 0.006;

/// Fewest and most surface points per link (farthest-point thinning keeps corners and spreads
/// the rest).
pub(crate) const MIN_POINTS_PER_LINK: usize = 16;
pub(crate) const MAX_POINTS_PER_LINK: usize = 128;

/// A point on the surface of a link's collision geometry, in the link frame.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    /// The link it belongs to.
    pub link: usize,
    /// Position in the link frame.
    pub point: Point3<Real>,
}

/// A geom frame in its link's frame as a rotation matrix and origin (cheaper to apply than a
/// quaternion, and queries apply it per point).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Frame {
    rot: Matrix3<Real>,
    origin: Vector3<Real>,
}

impl Frame {
    fn new(pose: &Isometry3<Real>) -> Frame {
        Frame { rot: *pose.rotation.to_rotation_matrix().matrix(), origin: pose.translation.vector }
    }

    /// A link-frame point in the geom frame.
    #[inline]
    fn local(&self, p: &Point3<Real>) -> Vector3<Real> {
        self.rot.tr_mul(&(p.coords - self.origin))
    }

    /// A geom-frame direction in the link frame.
    #[inline]
    fn out(&self, v: &Vector3<Real>) -> Vector3<Real> {
        self.rot * v
    }
}

/// A convex collision solid in its link's frame, ready for signed-distance queries.
#[derive(Clone, Debug)]
pub(crate) enum Solid {
    Sphere {
        center: Point3<Real>,
        radius: Real,
    },
    Capsule {
        a: Point3<Real>,
        b: Point3<Real>,
        radius: Real,
    },
    Cylinder {
        frame: Frame,
        radius: Real,
        half_length: Real,
    },
    Box {
        frame: Frame,
        half_extents: Vector3<Real>,
    },
    Ellipsoid {
        frame: Frame,
        radii: Vector3<Real>,
    },
    /// Convex polyhedron as face planes `n · x ≤ d` in the link frame.
    Planes {
        normals: Vec<Vector3<Real>>,
        offsets: Vec<Real>,
        /// The faces to try first, by where the query point is.
        first: FaceGrid,
    },
}

/// For a polyhedron of many faces (a mesh hull has hundreds): a coarse grid over its bounding
/// box, a margin around it, holding for each cell the faces whose planes are farthest below
/// the cell's centre. A point far outside the polyhedron is beyond one of those faces, so the
/// queries that stop at the first face a point is beyond try them before scanning the rest.
#[derive(Clone, Debug)]
pub(crate) struct FaceGrid {
    lo: Vector3<Real>,
    cell: Real,
    dims: [usize; 3],
    /// [`FIRST_FACES`] face indices per cell, x fastest (a query hull has at most 256 vertices,
    /// so fewer than 512 faces).
    faces: Vec<u16>,
}

/// Faces tried first per cell of a [`FaceGrid`], and the grid's cells along its longest side.
const FIRST_FACES: usize = 6;
const FACE_GRID_CELLS: Real = 10.0;

impl FaceGrid {
    fn build(normals: &[Vector3<Real>], offsets: &[Real], lo: Vector3<Real>, hi: Vector3<Real>) -> FaceGrid {
        let pad = 0.005;
        let (lo, hi) = (lo - Vector3::repeat(pad), hi + Vector3::repeat(pad));
        let cell = (hi - lo).max() / FACE_GRID_CELLS;
        let dims = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / cell).ceil() as usize).max(1));
        let mut faces = Vec::with_capacity(dims[0] * dims[1] * dims[2] * FIRST_FACES);
        // Per cell, the faces of the largest plane distances, largest first (earlier faces first
        // among equals), kept by insertion: the rest need no order.
        let mut top: Vec<(Real, usize)> = Vec::with_capacity(FIRST_FACES + 1);
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let c = lo + Vector3::new(x as Real + 0.5, y as Real + 0.5, z as Real + 0.5) * cell;
                    top.clear();
                    for (k, (n, d)) in normals.iter().zip(offsets).enumerate() {
                        let h = n.dot(&c) - d;
                        if top.len() == FIRST_FACES && h.total_cmp(&top[FIRST_FACES - 1].0).is_le() {
                            continue;
                        }
                        let at = top.partition_point(|t| t.0.total_cmp(&h).is_ge());
                        top.insert(at, (h, k));
                        top.truncate(FIRST_FACES);
                    }
                    faces.extend((0..FIRST_FACES).map(|i| top[i.min(top.len() - 1)].1 as u16));
                }
            }
        }
        FaceGrid { lo, cell, dims, faces }
    }

    /// The faces to try first for `p` (its cell, clamped to the grid).
    #[inline]
    fn at(&self, p: &Point3<Real>) -> &[u16] {
        let i = |k: usize| (((p[k] - self.lo[k]) / self.cell).max(0.0) as usize).min(self.dims[k] - 1);
        let cell = i(0) + self.dims[0] * (i(1) + self.dims[1] * i(2));
        &self.faces[cell * FIRST_FACES..(cell + 1) * FIRST_FACES]
    }
}

impl Solid {
    pub(crate) fn from_geom(geom: &CollisionGeom) -> Option<Solid> {
        let pose = geom.pose;
        Some(match &geom.shape {
            Shape::Sphere { radius } => Solid::Sphere { center: pose * Point3::origin(), radius: *radius },
            Shape::Capsule { radius, half_length } => Solid::Capsule {
                a: pose * Point3::new(0.0, 0.0, -half_length),
                b: pose * Point3::new(0.0, 0.0, *half_length),
                radius: *radius,
            },
            Shape::Cylinder { radius, half_length } => {
                Solid::Cylinder { frame: Frame::new(&pose), radius: *radius, half_length: *half_length }
            }
            Shape::Box { half_extents } => {
                Solid::Box { frame: Frame::new(&pose), half_extents: *half_extents }
            }
            Shape::Ellipsoid { radii } => Solid::Ellipsoid { frame: Frame::new(&pose), radii: *radii },
            Shape::ConvexHull { points } => {
                let (normals, offsets, lo, hi) = hull_planes(&query_hull(points), &pose)?;
                let first = FaceGrid::build(&normals, &offsets, lo, hi);
                Solid::Planes { normals, offsets, first }
            }
        })
    }

    /// Signed distance of `p` (link frame) to the solid, negative inside, and the unit outward
    /// direction (the gradient of the distance). Exact for every shape but two: an ellipsoid
    /// (a first-order estimate) and a polyhedron outside its faces, where the largest face
    /// distance is a lower bound of the distance (exact inside, where penetration is measured).
    pub(crate) fn distance(&self, p: &Point3<Real>) -> (Real, Vector3<Real>) {
        let (d, g, _) = self.distance_feature(p);
        (d, g)
    }

    /// A lower bound of the distance from `p` (link frame) to the solid and of the distance
    /// [`Solid::distance_within`] measures: the exact distance; for a polyhedron the largest
    /// distance to the planes of the few faces its [`FaceGrid`] names at `p`; for an ellipsoid
    /// (whose estimate is no such bound) minus infinity. At a point `o` away the distance is at
    /// least this less `o` (the same faces' planes are `o` nearer at most).
    #[inline]
    pub(crate) fn lower_bound(&self, p: &Point3<Real>) -> Real {
        match self {
            Solid::Planes { normals, offsets, first } => first
                .at(p)
                .iter()
                .map(|&k| normals[k as usize].dot(&p.coords) - offsets[k as usize])
                .fold(Real::NEG_INFINITY, Real::max),
            Solid::Ellipsoid { .. } => Real::NEG_INFINITY,
            _ => self.distance_feature(p).0,
        }
    }

    /// Whether `p` (link frame) is farther than `t` > 0 from the solid by the distance
    /// [`Solid::distance_within`] measures (the exact distance; a polyhedron's largest face
    /// distance), without its square roots; an ellipsoid's estimate is no lower bound of the
    /// true distance, so for an ellipsoid it never says so.
    #[inline]
    pub(crate) fn beyond(&self, p: &Point3<Real>, t: Real) -> bool {
        match self {
            Solid::Sphere { center, radius } => (p - center).norm_squared() > (t + radius) * (t + radius),
            Solid::Capsule { a, b, radius } => {
                let ab = b - a;
                let s = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
                (p - (a + ab * s)).norm_squared() > (t + radius) * (t + radius)
            }
            Solid::Cylinder { frame, radius, half_length } => {
                let q = frame.local(p);
                let (r2, dz) = (q.x * q.x + q.y * q.y, q.z.abs() - half_length);
                if r2 <= radius * radius {
                    dz > t
                } else if dz <= 0.0 {
                    r2 > (t + radius) * (t + radius)
                } else {
                    let dr = r2.sqrt() - radius;
                    dr * dr + dz * dz > t * t
                }
            }
            Solid::Box { frame, half_extents } => {
                let q = frame.local(p);
                let d = q.abs() - half_extents;
                d.map(|x| x.max(0.0)).norm_squared() > t * t
            }
            Solid::Planes { normals, offsets, first } => {
                let beyond = |k: usize| normals[k].dot(&p.coords) - offsets[k] > t;
                first.at(p).iter().any(|&k| beyond(k as usize)) || (0..normals.len()).any(beyond)
            }
            Solid::Ellipsoid { .. } => false,
        }
    }

    /// [`Solid::distance_feature`] where the distance is below `margin`, else `None`; a
    /// polyhedron stops at the first face the point is `margin` outside of.
    pub(crate) fn distance_within(
        &self,
        p: &Point3<Real>,
        margin: Real,
    ) -> Option<(Real, Vector3<Real>, u32)> {
        if let Solid::Planes { normals, offsets, first } = self {
            if first.at(p).iter().any(|&k| normals[k as usize].dot(&p.coords) - offsets[k as usize] >= margin)
            {
                return None;
            }
            let mut best = (Real::NEG_INFINITY, Vector3::z(), 0);
            for (k, (n, d)) in normals.iter().zip(offsets).enumerate() {
                let s = n.dot(&p.coords) - d;
                if s >= margin {
                    return None;
                }
                if s > best.0 {
                    best = (s, *n, k as u32);
                }
            }
            return Some(best);
        }
        let r = self.distance_feature(p);
        (r.0 < margin).then_some(r)
    }

    /// [`Solid::distance`] and the geometric feature it was measured to (a face, an edge
    /// region, a segment end …, as a small number): where it changes, the distance has a kink.
    pub(crate) fn distance_feature(&self, p: &Point3<Real>) -> (Real, Vector3<Real>, u32) {
        match self {
            Solid::Sphere { center, radius } => {
                let v = p - center;
                let n = v.norm();
                (n - radius, if n > 1e-12 { v / n } else { Vector3::z() }, 0)
            }
            Solid::Capsule { a, b, radius } => {
                let ab = b - a;
                let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
                let v = p - (a + ab * t);
                let n = v.norm();
                let feature = if t <= 0.0 {
                    0
                } else if t >= 1.0 {
                    2
                } else {
                    1
                };
                (n - radius, if n > 1e-12 { v / n } else { Vector3::z() }, feature)
            }
            Solid::Cylinder { frame, radius, half_length } => {
                let q = frame.local(p);
                let rho = (q.x * q.x + q.y * q.y).sqrt();
                let radial = if rho > 1e-12 { Vector3::new(q.x / rho, q.y / rho, 0.0) } else { Vector3::x() };
                let axial = Vector3::new(0.0, 0.0, q.z.signum());
                let dr = rho - radius;
                let dz = q.z.abs() - half_length;
                let (d, g, feature) = if dr > 0.0 && dz > 0.0 {
                    let n = (dr * dr + dz * dz).sqrt();
                    (n, (radial * dr + axial * dz) / n, 2)
                } else if dr > dz {
                    (dr, radial, 0)
                } else {
                    (dz, axial, 1)
                };
                (d, frame.out(&g), feature)
            }
            Solid::Box { frame, half_extents } => {
                let q = frame.local(p);
                let d = q.abs() - half_extents;
                let outside = d.map(|x| x.max(0.0));
                let n = outside.norm();
                let (g, feature) = if n > 0.0 {
                    // Outside: the region (face, edge or corner) is which axes are beyond.
                    let region = (0..3).map(|k| u32::from(d[k] > 0.0) << k).sum::<u32>();
                    (outside.component_mul(&q.map(Real::signum)) / n, 8 + region)
                } else {
                    let k = d.imax();
                    let mut g = Vector3::zeros();
                    g[k] = q[k].signum();
                    (g, k as u32)
                };
                let dist = if n > 0.0 { n } else { d.max() };
                (dist, frame.out(&g), feature)
            }
            Solid::Ellipsoid { frame, radii } => {
                let q = frame.local(p);
                let k0 = q.component_div(radii).norm();
                let r2 = radii.component_mul(radii);
                let grad = q.component_div(&r2);
                let k1 = grad.norm();
                let d = if k1 > 1e-12 { k0 * (k0 - 1.0) / k1 } else { -radii.min() };
                let g = if k1 > 1e-12 { grad / k1 } else { Vector3::z() };
                (d, frame.out(&g), 0)
            }
            Solid::Planes { normals, offsets, .. } => {
                let mut best = (Real::NEG_INFINITY, Vector3::z(), 0);
                for (k, (n, d)) in normals.iter().zip(offsets).enumerate() {
                    let s = n.dot(&p.coords) - d;
                    if s > best.0 {
                        best = (s, *n, k as u32);
                    }
                }
                best
            }
        }
    }
}

/// Most hull vertices kept for queries and sampling.
const HULL_VERTICES: usize = 256;

/// The vertices of a mesh hull the queries use: at most [`HULL_VERTICES`] of them, chosen by
/// farthest-point thinning (a mesh hull of a thousand vertices would make every distance query
/// a thousand-plane scan). The hull of the kept vertices lies inside the full hull, within a
/// fraction of a millimetre of it on fingertip-sized links.
fn query_hull(points: &[Point3<Real>]) -> Vec<Point3<Real>> {
    if points.len() <= HULL_VERTICES { points.to_vec() } else { thin(points.to_vec(), HULL_VERTICES) }
}

/// Planes of a hull's faces (outward unit normals, offsets) and the corners of its bounding box.
type HullPlanes = (Vec<Vector3<Real>>, Vec<Real>, Vector3<Real>, Vector3<Real>);

/// Face planes (outward unit normal, offset) of the hull of `points` after `pose`, near-equal
/// planes merged, and the hull's bounding box; `None` for a degenerate (flat) hull.
fn hull_planes(points: &[Point3<Real>], pose: &Isometry3<Real>) -> Option<HullPlanes> {
    let pts: Vec<parry3d_f64::math::Vector> = points
        .iter()
        .map(|p| {
            let w = pose * p;
            parry3d_f64::math::Vector::new(w.x, w.y, w.z)
        })
        .collect();
    let (verts, faces) = parry3d_f64::transformation::try_convex_hull(&pts).ok()?;
    if faces.len() < 4 {
        return None;
    }
    let v: Vec<Vector3<Real>> = verts.iter().map(|p| Vector3::new(p.x, p.y, p.z)).collect();
    let centroid = v.iter().fold(Vector3::zeros(), |s, p| s + p) / v.len() as Real;
    let mut normals: Vec<Vector3<Real>> = Vec::new();
    let mut offsets: Vec<Real> = Vec::new();
    for f in &faces {
        let (a, b, c) = (v[f[0] as usize], v[f[1] as usize], v[f[2] as usize]);
        let n = (b - a).cross(&(c - a));
        let len = n.norm();
        if len < 1e-14 {
            continue;
        }
        let mut n = n / len;
        if n.dot(&(a - centroid)) < 0.0 {
            n = -n;
        }
        let d = n.dot(&a);
        if normals.iter().zip(&offsets).any(|(m, e)| m.dot(&n) > 1.0 - 1e-9 && (e - d).abs() < 1e-9) {
            continue;
        }
        normals.push(n);
        offsets.push(d);
    }
    let lo = v.iter().fold(Vector3::repeat(Real::INFINITY), |m, p| m.inf(p));
    let hi = v.iter().fold(Vector3::repeat(Real::NEG_INFINITY), |m, p| m.sup(p));
    (normals.len() >= 4).then_some((normals, offsets, lo, hi))
}

/// The surface model of a hand: solids and surface points, stored link by link.
#[derive(Clone, Debug, Default)]
pub(crate) struct Surface {
    pub(crate) solids: Vec<Solid>,
    /// Per solid: a sphere (centre in the link frame, radius) that holds it.
    pub(crate) solid_bounds: Vec<(Point3<Real>, Real)>,
    pub(crate) link_solids: Vec<Range<usize>>,
    pub(crate) points: Vec<SurfacePoint>,
    pub(crate) link_points: Vec<Range<usize>>,
    /// Per link: bounding sphere (centre in the link frame, radius) of its surface points.
    pub(crate) bounds: Vec<(Point3<Real>, Real)>,
    /// Clusters of nearby surface points (a link's points are stored cluster by cluster):
    /// the range in `points`, and a bounding sphere in the link frame. Collision queries skip
    /// a cluster whose sphere is away from the other link.
    pub(crate) clusters: Vec<(Range<usize>, Point3<Real>, Real)>,
    /// Per link: its range in `clusters`.
    pub(crate) link_clusters: Vec<Range<usize>>,
    /// Per point: its distance from its cluster's centre.
    pub(crate) cluster_offsets: Vec<Real>,
}

/// Points per cluster, about.
const CLUSTER: usize = 12;

impl Surface {
    pub(crate) fn build(geoms: &[CollisionGeom], n_links: usize) -> Surface {
        let mut s = Surface::default();
        for link in 0..n_links {
            let mine: Vec<&CollisionGeom> = geoms.iter().filter(|g| g.link == link).collect();
            let start = s.solids.len();
            let mut solids: Vec<Solid> = Vec::new();
            let mut pts: Vec<Point3<Real>> = Vec::new();
            let mut corners: Vec<Point3<Real>> = Vec::new();
            for g in &mine {
                corners.extend(geom_corners(g));
                let samples = sample_geom(g);
                if let Some(solid) = Solid::from_geom(g) {
                    // The samples include every vertex of boxes and hulls; curved shapes get
                    // one spacing of slack.
                    let (c, r) = bounding_sphere(&samples);
                    solids.push(solid);
                    s.solid_bounds.push((c, r + SPACING));
                }
                pts.extend(samples);
            }
            // Only the surface of the union: drop points inside another solid of the link.
            let outside =
                |p: &Point3<Real>| solids.iter().all(|sol| sol.beyond(p, -1e-4) || sol.distance(p).0 > -1e-4);
            pts.retain(outside);
            corners.retain(outside);
            let area: Real = mine.iter().map(|g| geom_area(g)).sum();
            let cap = ((area / (THINNED * THINNED)).ceil() as usize)
                .clamp(MIN_POINTS_PER_LINK, MAX_POINTS_PER_LINK);
            // Corners first (a box corner or hull vertex is where a link reaches farthest).
            let pts = thin_keeping(pts, corners, cap);
            s.solids.extend(solids);
            s.link_solids.push(start..s.solids.len());
            let pstart = s.points.len();
            let cstart = s.clusters.len();
            // Clusters: farthest-point seeds, every point to its nearest seed.
            let seeds = thin(pts.clone(), pts.len().div_ceil(CLUSTER));
            let mut groups: Vec<Vec<Point3<Real>>> = vec![Vec::new(); seeds.len()];
            for p in &pts {
                let nearest = (0..seeds.len())
                    .min_by(|&a, &b| (seeds[a] - p).norm_squared().total_cmp(&(seeds[b] - p).norm_squared()))
                    .unwrap_or(0);
                groups[nearest].push(*p);
            }
            for g in groups.into_iter().filter(|g| !g.is_empty()) {
                let first = s.points.len();
                s.points.extend(g.iter().map(|&point| SurfacePoint { link, point }));
                let (c, r) = bounding_sphere(&g);
                s.cluster_offsets.extend(g.iter().map(|p| (p - c).norm()));
                s.clusters.push((first..s.points.len(), c, r));
            }
            s.link_clusters.push(cstart..s.clusters.len());
            s.link_points.push(pstart..s.points.len());
            s.bounds.push(bounding_sphere(&pts));
        }
        s
    }

    /// Whether solid `k` is provably farther than `reach` from `p` (its link's frame): by its
    /// bounding sphere, then by [`Solid::beyond`]; both with a rounding slack.
    #[inline]
    pub(crate) fn apart(&self, k: usize, p: &Point3<Real>, reach: Real) -> bool {
        let (c, r) = &self.solid_bounds[k];
        let t = r + reach + crate::model::SLACK;
        (p - c).norm_squared() > t * t || self.solids[k].beyond(p, reach + crate::model::SLACK)
    }

    /// A lower bound of the distance from `p` (its link's frame) to solid `k`: the larger of the
    /// gap to its bounding sphere and [`Solid::lower_bound`]. At a point `o` away, the solid is
    /// at least this less `o` away, by either measure.
    #[inline]
    pub(crate) fn lower_bound(&self, k: usize, p: &Point3<Real>) -> Real {
        let (c, r) = &self.solid_bounds[k];
        ((p - c).norm() - r).max(self.solids[k].lower_bound(p))
    }

    /// [`Surface::link_distance`] where it is below `margin`: solids whose bounding sphere is
    /// farther than `margin` are skipped, and `None` means no solid is within `margin`.
    pub(crate) fn link_distance_within(
        &self,
        link: usize,
        p: &Point3<Real>,
        margin: Real,
    ) -> Option<(Real, Vector3<Real>, u32)> {
        let range = self.link_solids[link].clone();
        let mut best: Option<(Real, Vector3<Real>, u32)> = None;
        for (i, (sol, (c, r))) in self.solids[range.clone()].iter().zip(&self.solid_bounds[range]).enumerate()
        {
            if (p - c).norm_squared() > (r + margin) * (r + margin) {
                continue;
            }
            if let Some((d, g, f)) = sol.distance_within(p, margin)
                && best.is_none_or(|(b, _, _)| d < b)
            {
                best = Some((d, g, i as u32 * 4096 + f));
            }
        }
        best
    }

    /// Signed distance of `p` (in `link`'s frame) to the link's geometry (the union of its
    /// solids: the smallest distance), with the outward direction in the link frame and the
    /// feature measured to (solid index in the link × 4096 + the solid's feature); `None` for
    /// a link without solids.
    pub(crate) fn link_distance(&self, link: usize, p: &Point3<Real>) -> Option<(Real, Vector3<Real>, u32)> {
        self.link_distance_within(link, p, Real::INFINITY)
    }
}

fn bounding_sphere(pts: &[Point3<Real>]) -> (Point3<Real>, Real) {
    if pts.is_empty() {
        return (Point3::origin(), 0.0);
    }
    let c = pts.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / pts.len() as Real;
    let r = pts.iter().map(|p| (p.coords - c).norm()).fold(0.0, Real::max);
    (Point3::from(c), r)
}

/// Points closer than 0.1 mm (in one 0.1 mm cell) dropped, order kept.
fn dedupe(pts: Vec<Point3<Real>>) -> Vec<Point3<Real>> {
    let mut seen = rustc_hash::FxHashSet::default();
    seen.reserve(pts.len());
    pts.into_iter()
        .filter(|p| {
            seen.insert([(p.x * 1e4).round() as i64, (p.y * 1e4).round() as i64, (p.z * 1e4).round() as i64])
        })
        .collect()
}

/// Farthest-point thinning to at most `max` points, starting from the point farthest from the
/// centroid; deterministic. Near-duplicates are dropped first.
fn thin(pts: Vec<Point3<Real>>, max: usize) -> Vec<Point3<Real>> {
    thin_keeping(pts, Vec::new(), max)
}

/// Farthest-point thinning of `keep` and `pts` together to at most `max` points, where the
/// points of `keep` (thinned to at most half of `max` first) are chosen before any other.
fn thin_keeping(pts: Vec<Point3<Real>>, keep: Vec<Point3<Real>>, max: usize) -> Vec<Point3<Real>> {
    let keep = if keep.len() > max / 2 { thin(keep, max / 2) } else { dedupe(keep) };
    let n_keep = keep.len();
    let uniq = dedupe(keep.into_iter().chain(pts).collect());
    if uniq.len() <= max {
        return uniq;
    }
    let mut chosen: Vec<usize> = (0..n_keep.min(uniq.len())).collect();
    if chosen.is_empty() {
        let (c, _) = bounding_sphere(&uniq);
        let first = (0..uniq.len())
            .max_by(|&a, &b| (uniq[a] - c).norm_squared().total_cmp(&(uniq[b] - c).norm_squared()))
            .unwrap_or(0);
        chosen.push(first);
    }
    let mut dist: Vec<Real> = uniq
        .iter()
        .map(|p| chosen.iter().map(|&k| (p - uniq[k]).norm_squared()).fold(Real::INFINITY, Real::min))
        .collect();
    // The farthest point (the last of equals, as `max_by` picks), found while the distances are
    // updated; they are squared norms, never NaN or -0, so `>=` orders them as `total_cmp` does.
    let farthest = |dist: &[Real]| {
        dist.iter().enumerate().fold(0, |best, (i, &d)| if d >= dist[best] { i } else { best })
    };
    let mut next = farthest(&dist);
    while chosen.len() < max {
        if dist[next] <= 0.0 {
            break;
        }
        chosen.push(next);
        let q = uniq[next];
        next = 0;
        for i in 0..uniq.len() {
            let d = dist[i].min((uniq[i] - q).norm_squared());
            dist[i] = d;
            if d >= dist[next] {
                next = i;
            }
        }
    }
    chosen.into_iter().map(|i| uniq[i]).collect()
}

/// The corners of a geom in the link frame: a box's eight, a hull's (query) vertices.
fn geom_corners(geom: &CollisionGeom) -> Vec<Point3<Real>> {
    let local: Vec<Point3<Real>> = match &geom.shape {
        Shape::Box { half_extents: h } => (0..8)
            .map(|i| {
                Point3::new(
                    if i & 1 == 0 { -h.x } else { h.x },
                    if i & 2 == 0 { -h.y } else { h.y },
                    if i & 4 == 0 { -h.z } else { h.z },
                )
            })
            .collect(),
        Shape::ConvexHull { points } => query_hull(points),
        _ => Vec::new(),
    };
    local.into_iter().map(|p| geom.pose * p).collect()
}

/// Surface area of a geom (hulls: of their faces).
fn geom_area(geom: &CollisionGeom) -> Real {
    use std::f64::consts::PI;
    match &geom.shape {
        Shape::Sphere { radius } => 4.0 * PI * radius * radius,
        Shape::Capsule { radius, half_length } => {
            4.0 * PI * radius * radius + 4.0 * PI * radius * half_length
        }
        Shape::Cylinder { radius, half_length } => {
            2.0 * PI * radius * radius + 4.0 * PI * radius * half_length
        }
        Shape::Box { half_extents: h } => 8.0 * (h.x * h.y + h.y * h.z + h.x * h.z),
        // Knud Thomsen's approximation.
        Shape::Ellipsoid { radii: r } => {
            let p = 1.6075;
            let (a, b, c) = (r.x.powf(p), r.y.powf(p), r.z.powf(p));
            4.0 * PI * ((a * b + a * c + b * c) / 3.0).powf(1.0 / p)
        }
        Shape::ConvexHull { points } => {
            let pts: Vec<parry3d_f64::math::Vector> =
                points.iter().map(|p| parry3d_f64::math::Vector::new(p.x, p.y, p.z)).collect();
            let Ok((v, faces)) = parry3d_f64::transformation::try_convex_hull(&pts) else { return 0.0 };
            faces
                .iter()
                .map(|f| {
                    let (a, b, c) = (v[f[0] as usize], v[f[1] as usize], v[f[2] as usize]);
                    0.5 * (b - a).cross(c - a).length()
                })
                .sum()
        }
    }
}

/// Points on a geom's surface, in the link frame, about [`SPACING`] apart (corners and edges of
/// boxes and hulls included).
fn sample_geom(geom: &CollisionGeom) -> Vec<Point3<Real>> {
    let local: Vec<Point3<Real>> = match &geom.shape {
        Shape::Sphere { radius } => fibonacci(*radius, &Vector3::repeat(1.0)),
        Shape::Ellipsoid { radii } => fibonacci(1.0, radii),
        Shape::Capsule { radius, half_length } => {
            let mut out: Vec<Point3<Real>> = fibonacci(*radius, &Vector3::repeat(1.0))
                .into_iter()
                .map(|p| Point3::new(p.x, p.y, p.z + half_length * p.z.signum()))
                .collect();
            out.extend(tube(*radius, *half_length));
            out
        }
        Shape::Cylinder { radius, half_length } => {
            let mut out = tube(*radius, *half_length);
            for z in [-half_length, *half_length] {
                let rings = (radius / SPACING).ceil() as usize;
                out.push(Point3::new(0.0, 0.0, z));
                for k in 1..=rings {
                    let r = radius * k as Real / rings as Real;
                    let n = ((std::f64::consts::TAU * r / SPACING).ceil() as usize).max(6);
                    for i in 0..n {
                        let t = std::f64::consts::TAU * i as Real / n as Real;
                        out.push(Point3::new(r * t.cos(), r * t.sin(), z));
                    }
                }
            }
            out
        }
        Shape::Box { half_extents: h } => {
            let n = h.map(|x| ((2.0 * x / SPACING).ceil() as usize).max(1));
            let mut out = Vec::new();
            for axis in 0..3 {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                for side in [-1.0, 1.0] {
                    for i in 0..=n[u] {
                        for k in 0..=n[v] {
                            let mut p = Vector3::zeros();
                            p[axis] = side * h[axis];
                            p[u] = -h[u] + 2.0 * h[u] * i as Real / n[u] as Real;
                            p[v] = -h[v] + 2.0 * h[v] * k as Real / n[v] as Real;
                            out.push(Point3::from(p));
                        }
                    }
                }
            }
            out
        }
        Shape::ConvexHull { points } => hull_surface(&query_hull(points)),
    };
    local.into_iter().map(|p| geom.pose * p).collect()
}

/// Points on the side of a z-aligned tube of `radius` between `±half_length`.
fn tube(radius: Real, half_length: Real) -> Vec<Point3<Real>> {
    let n = ((std::f64::consts::TAU * radius / SPACING).ceil() as usize).max(6);
    let m = ((2.0 * half_length / SPACING).ceil() as usize).max(1);
    let mut out = Vec::with_capacity(n * (m + 1));
    for k in 0..=m {
        let z = -half_length + 2.0 * half_length * k as Real / m as Real;
        for i in 0..n {
            let t = std::f64::consts::TAU * i as Real / n as Real;
            out.push(Point3::new(radius * t.cos(), radius * t.sin(), z));
        }
    }
    out
}

/// Fibonacci points on the unit sphere scaled by `scale · radii`, about [`SPACING`] apart.
fn fibonacci(scale: Real, radii: &Vector3<Real>) -> Vec<Point3<Real>> {
    let r = scale * radii.max();
    let n = ((4.0 * std::f64::consts::PI * r * r / (SPACING * SPACING)).ceil() as usize).clamp(8, 400);
    let golden = std::f64::consts::PI * (3.0 - 5.0_f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as Real + 0.5) / n as Real;
            let rho = (1.0 - z * z).sqrt();
            let t = golden * i as Real;
            Point3::new(rho * t.cos() * radii.x, rho * t.sin() * radii.y, z * radii.z) * scale
        })
        .collect()
}

/// Vertices of a hull plus points on its faces about [`SPACING`] apart.
fn hull_surface(points: &[Point3<Real>]) -> Vec<Point3<Real>> {
    let pts: Vec<parry3d_f64::math::Vector> =
        points.iter().map(|p| parry3d_f64::math::Vector::new(p.x, p.y, p.z)).collect();
    let Ok((verts, faces)) = parry3d_f64::transformation::try_convex_hull(&pts) else {
        return points.to_vec();
    };
    let v: Vec<Point3<Real>> = verts.iter().map(|p| Point3::new(p.x, p.y, p.z)).collect();
    let mut out = v.clone();
    for f in &faces {
        let (a, b, c) = (v[f[0] as usize], v[f[1] as usize], v[f[2] as usize]);
        let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
        let m = (longest / SPACING).ceil() as usize;
        if m < 2 {
            continue;
        }
        for i in 0..=m {
            for k in 0..=(m - i) {
                let (u, w) = (i as Real / m as Real, k as Real / m as Real);
                out.push(Point3::from(a.coords * (1.0 - u - w) + b.coords * u + c.coords * w));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geom(shape: Shape, pose: Isometry3<Real>) -> CollisionGeom {
        CollisionGeom { name: String::new(), link: 0, pose, shape }
    }

    /// Every sampled point of every shape lies on its solid's surface (distance ≈ 0), and the
    /// distance has the right sign and size at known inside and outside points.
    #[test]
    fn samples_lie_on_the_surface_and_distances_are_signed() {
        let pose = Isometry3::new(Vector3::new(0.01, -0.02, 0.005), Vector3::new(0.3, -0.2, 0.5));
        let cube: Vec<Point3<Real>> = (0..8)
            .map(|i| {
                Point3::new(
                    if i & 1 == 0 { -0.01 } else { 0.01 },
                    if i & 2 == 0 { -0.02 } else { 0.02 },
                    if i & 4 == 0 { -0.005 } else { 0.005 },
                )
            })
            .collect();
        let shapes = [
            Shape::Sphere { radius: 0.01 },
            Shape::Capsule { radius: 0.008, half_length: 0.02 },
            Shape::Cylinder { radius: 0.01, half_length: 0.015 },
            Shape::Box { half_extents: Vector3::new(0.01, 0.02, 0.005) },
            Shape::ConvexHull { points: cube },
        ];
        for shape in shapes {
            let g = geom(shape.clone(), pose);
            let solid = Solid::from_geom(&g).expect("solid");
            let pts = sample_geom(&g);
            assert!(pts.len() >= 8, "{shape:?}");
            for p in &pts {
                let (d, n) = solid.distance(p);
                assert!(d.abs() < 1e-9, "{shape:?}: {d}");
                assert!((n.norm() - 1.0).abs() < 1e-9);
            }
            let centre = pose * Point3::origin();
            assert!(solid.distance(&centre).0 < -0.004, "{shape:?}");
            let far = centre + pose.rotation * Vector3::new(0.0, 0.0, 0.1);
            let d = solid.distance(&far).0;
            assert!(d > 0.05 && d < 0.1, "{shape:?}: {d}");
        }
    }

    /// The culling bounds agree with the distances they bound, on every shape and a hull of
    /// hundreds of faces: `beyond(p, t)` is `distance > t` (a polyhedron's: its largest face
    /// distance), `lower_bound` never exceeds that distance, and a polyhedron's
    /// `distance_within`, which tries a few faces first, equals a plain scan of every face.
    #[test]
    fn culling_bounds_agree_with_the_distances() {
        use rand::{Rng, SeedableRng};
        let pose = Isometry3::new(Vector3::new(0.01, -0.02, 0.005), Vector3::new(0.3, -0.2, 0.5));
        let ball: Vec<Point3<Real>> = fibonacci(0.012, &Vector3::new(1.0, 0.8, 1.6));
        let shapes = [
            Shape::Sphere { radius: 0.01 },
            Shape::Capsule { radius: 0.008, half_length: 0.02 },
            Shape::Cylinder { radius: 0.01, half_length: 0.015 },
            Shape::Box { half_extents: Vector3::new(0.01, 0.02, 0.005) },
            Shape::Ellipsoid { radii: Vector3::new(0.01, 0.02, 0.015) },
            Shape::ConvexHull { points: ball },
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for shape in shapes {
            let solid = Solid::from_geom(&geom(shape.clone(), pose)).expect("solid");
            if let Solid::Planes { normals, .. } = &solid {
                assert!(normals.len() > 200, "{}", normals.len());
            }
            let centre = pose * Point3::origin();
            for _ in 0..4000 {
                let p = centre + Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
                let t = rng.random_range(1e-4..0.02);
                let d = solid.distance(&p).0;
                let beyond = solid.beyond(&p, t);
                if let Solid::Ellipsoid { .. } = solid {
                    assert!(!beyond && solid.lower_bound(&p) == Real::NEG_INFINITY);
                    continue;
                }
                assert!(beyond == (d > t) || (d - t).abs() < 1e-12, "{shape:?} at {p:?}: {d} against {t}");
                assert!(solid.lower_bound(&p) <= d + 1e-12, "{shape:?}");
                if let Solid::Planes { normals, offsets, .. } = &solid {
                    let scan = |margin: Real| {
                        let mut best = (Real::NEG_INFINITY, Vector3::z(), 0);
                        for (k, (n, o)) in normals.iter().zip(offsets).enumerate() {
                            let s = n.dot(&p.coords) - o;
                            if s >= margin {
                                return None;
                            }
                            if s > best.0 {
                                best = (s, *n, k as u32);
                            }
                        }
                        Some(best)
                    };
                    assert_eq!(solid.distance_within(&p, t), scan(t));
                }
            }
        }
    }

    /// The box distance is exact: inside, the nearest face; outside a corner, the Euclidean
    /// distance to it.
    #[test]
    fn box_distance_is_exact() {
        let s = Solid::Box {
            frame: Frame::new(&Isometry3::identity()),
            half_extents: Vector3::new(0.01, 0.02, 0.03),
        };
        let (d, g) = s.distance(&Point3::new(0.008, 0.0, 0.0));
        assert!((d + 0.002).abs() < 1e-12 && (g - Vector3::x()).norm() < 1e-12);
        let (d, _) = s.distance(&Point3::new(0.013, 0.024, 0.03));
        assert!((d - 0.005).abs() < 1e-12);
    }

    /// Thinning keeps at most the cap, keeps the corners it is given, and is deterministic.
    #[test]
    fn thinning_keeps_extremes() {
        let g = geom(Shape::Box { half_extents: Vector3::new(0.03, 0.02, 0.01) }, Isometry3::identity());
        let pts = sample_geom(&g);
        assert!(pts.len() > 64);
        let a = thin_keeping(pts.clone(), geom_corners(&g), 64);
        let b = thin_keeping(pts, geom_corners(&g), 64);
        assert_eq!(a.len(), 64);
        assert_eq!(a, b);
        let corners = a
            .iter()
            .filter(|p| {
                (p.x.abs() - 0.03).abs() < 1e-12
                    && (p.y.abs() - 0.02).abs() < 1e-12
                    && (p.z.abs() - 0.01).abs() < 1e-12
            })
            .count();
        assert_eq!(corners, 8);
    }
}
