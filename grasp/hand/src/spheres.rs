//! Sphere proxies fitted to collision geometry (as cuRobo and BODex do): a few spheres inside
//! each shape, along its long axis, each as large as fits at its centre.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use parry3d_f64::shape::ConvexPolyhedron;

use crate::Real;
use crate::model::{CollisionGeom, Shape, Sphere};

/// Most spheres per geom along one axis.
const MAX_PER_AXIS: usize = 4;

/// Most spheres per link after reduction.
pub(crate) const MAX_PER_LINK: usize = 8;

/// `spheres` shrunk to stay inside their link's collision geometry (merging two spheres puts the
/// larger radius between them, which can reach millimetres beyond a rounded fingertip: MuJoCo
/// would never see that part, and it would hold a pad off the surface); a sphere whose centre is
/// outside the geometry is dropped.
pub(crate) fn inscribed(mut spheres: Vec<Sphere>, surface: &crate::surface::Surface) -> Vec<Sphere> {
    spheres.retain_mut(|s| match surface.link_distance(s.link, &s.center) {
        Some((d, _, _)) if d < 0.0 => {
            s.radius = s.radius.min(-d);
            true
        }
        Some(_) => false,
        None => true,
    });
    spheres
}

/// Spheres of all geoms, reduced per link: spheres inside another sphere of the same link are
/// dropped, then the closest pair is merged into one sphere between them (the larger radius)
/// until at most [`MAX_PER_LINK`] remain. Keeps link order.
pub(crate) fn fit_links(geoms: &[CollisionGeom], n_links: usize) -> Vec<Sphere> {
    let mut out = Vec::new();
    for link in 0..n_links {
        let mut s: Vec<Sphere> = geoms.iter().filter(|g| g.link == link).flat_map(fit_geom).collect();
        // Drop contained spheres.
        let mut k = 0;
        while k < s.len() {
            let contained = s.iter().enumerate().any(|(m, o)| {
                m != k
                    && (s[k].center - o.center).norm() + s[k].radius <= o.radius + 1e-12
                    && (o.radius > s[k].radius || m < k)
            });
            if contained {
                s.swap_remove(k);
            } else {
                k += 1;
            }
        }
        while s.len() > MAX_PER_LINK {
            // Merge the closest pair (relative to their size) into one sphere between them with
            // the larger radius. An enclosing sphere would bulge out of thin links (the LEAP
            // fingertips grew spheres reaching 1 cm beyond their pads); this one stays close to
            // the union, at the price of slightly less coverage between the two.
            let mut best = (Real::INFINITY, 0, 1);
            for a in 0..s.len() {
                for b in a + 1..s.len() {
                    let d = (s[a].center - s[b].center).norm();
                    let cost = d / s[a].radius.max(s[b].radius).max(1e-9);
                    if cost < best.0 {
                        best = (cost, a, b);
                    }
                }
            }
            let (_, a, b) = best;
            let (sa, sb) = (s[a], s[b]);
            let w = sa.radius / (sa.radius + sb.radius).max(1e-12);
            let center = Point3::from(sa.center.coords * w + sb.center.coords * (1.0 - w));
            s[a] = Sphere { link, center, radius: sa.radius.max(sb.radius) };
            s.swap_remove(b);
        }
        out.extend(s);
    }
    out
}

/// Spheres for one geom, in its link frame.
pub(crate) fn fit_geom(geom: &CollisionGeom) -> Vec<Sphere> {
    let local: Vec<(Point3<Real>, Real)> = match &geom.shape {
        Shape::Sphere { radius } => vec![(Point3::origin(), *radius)],
        Shape::Capsule { radius, half_length } => along_axis(Vector3::z(), *half_length, *radius, true),
        Shape::Cylinder { radius, half_length } => {
            if *half_length <= *radius {
                // Flat disc: a ring of spheres of the half height would be many; use spheres of
                // radius = half height across the disc.
                disc(*radius, *half_length)
            } else {
                along_axis(Vector3::z(), *half_length - *radius, *radius, true)
            }
        }
        Shape::Box { half_extents } => box_spheres(half_extents),
        Shape::Ellipsoid { radii } => {
            // Spheres along the longest semi-axis, radius from the cross-section at that point.
            let (long, a, r_small) = sorted_axes(radii);
            let n = count(a, r_small);
            (0..n)
                .map(|i| {
                    let s = if n == 1 { 0.0 } else { -1.0 + 2.0 * i as Real / (n - 1) as Real }
                        * (a - r_small).max(0.0);
                    let r = r_small * (1.0 - (s / a).powi(2)).max(0.0).sqrt();
                    (Point3::from(long * s), r.max(1e-4))
                })
                .collect()
        }
        Shape::ConvexHull { points } => hull_spheres(points),
    };
    local.into_iter().map(|(c, r)| Sphere { link: geom.link, center: geom.pose * c, radius: r }).collect()
}

/// Number of spheres of radius `r` to cover a half length `a`.
fn count(a: Real, r: Real) -> usize {
    if r <= 0.0 {
        return 1;
    }
    ((a / r).ceil() as usize).clamp(1, MAX_PER_AXIS)
}

/// Spheres of radius `r` with centres on `[-h, h]` along `axis`.
fn along_axis(axis: Vector3<Real>, h: Real, r: Real, ends: bool) -> Vec<(Point3<Real>, Real)> {
    let n = if ends { count(h, r) + 1 } else { count(h, r) };
    if n <= 1 || h <= 0.0 {
        return vec![(Point3::origin(), r)];
    }
    (0..n)
        .map(|i| {
            let s = -h + 2.0 * h * i as Real / (n - 1) as Real;
            (Point3::from(axis * s), r)
        })
        .collect()
}

fn disc(r: Real, h: Real) -> Vec<(Point3<Real>, Real)> {
    let rr = h.max(1e-4);
    let reach = (r - rr).max(0.0);
    let n = count(reach, rr);
    let mut out = vec![(Point3::origin(), rr)];
    if reach > 0.0 {
        let ring = (2 * n).clamp(4, 8);
        for k in 0..ring {
            let t = std::f64::consts::TAU * k as Real / ring as Real;
            out.push((Point3::new(reach * t.cos(), reach * t.sin(), 0.0), rr));
        }
    }
    out
}

/// Unit vector of the longest axis, its half length, and the second-largest half extent.
fn sorted_axes(h: &Vector3<Real>) -> (Vector3<Real>, Real, Real) {
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| h[b].total_cmp(&h[a]));
    let mut axis = Vector3::zeros();
    axis[idx[0]] = 1.0;
    (axis, h[idx[0]], h[idx[1]])
}

/// A grid over the two largest extents with spheres of radius = the smallest half extent
/// (at least a fraction of the middle one, to keep the count small for thin plates).
fn box_spheres(h: &Vector3<Real>) -> Vec<(Point3<Real>, Real)> {
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| h[b].total_cmp(&h[a]));
    let (ia, ib) = (idx[0], idx[1]);
    let r = h[idx[2]].max(h[ib] * 0.5).min(h[ib]);
    let ra = (h[ia] - r).max(0.0);
    let rb = (h[ib] - r).max(0.0);
    let na = count(ra, r) + usize::from(ra > 0.0);
    let nb = count(rb, r) + usize::from(rb > 0.0);
    let mut out = Vec::with_capacity(na * nb);
    for i in 0..na {
        for k in 0..nb {
            let mut c = Vector3::zeros();
            c[ia] = if na == 1 { 0.0 } else { -ra + 2.0 * ra * i as Real / (na - 1) as Real };
            c[ib] = if nb == 1 { 0.0 } else { -rb + 2.0 * rb * k as Real / (nb - 1) as Real };
            out.push((Point3::from(c), r));
        }
    }
    out
}

/// Spheres along the principal axis of a convex hull, each the largest inscribed at its centre.
fn hull_spheres(points: &[Point3<Real>]) -> Vec<(Point3<Real>, Real)> {
    if points.is_empty() {
        return Vec::new();
    }
    let n = points.len() as Real;
    let centroid = points.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p.coords - centroid;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let axis: Vector3<Real> = eig.eigenvectors.column(order[0]).into_owned();
    let second: Vector3<Real> = eig.eigenvectors.column(order[1]).into_owned();
    let (mut lo, mut hi) = (Real::INFINITY, Real::NEG_INFINITY);
    let (mut lo2, mut hi2) = (Real::INFINITY, Real::NEG_INFINITY);
    for p in points {
        let d = p.coords - centroid;
        let s = d.dot(&axis);
        lo = lo.min(s);
        hi = hi.max(s);
        let s2 = d.dot(&second);
        lo2 = lo2.min(s2);
        hi2 = hi2.max(s2);
    }
    let half = 0.5 * (hi - lo);
    let mid = centroid + axis * (0.5 * (hi + lo));
    let half2 = 0.5 * (hi2 - lo2);

    let parry_points: Vec<parry3d_f64::math::Vector> =
        points.iter().map(|p| parry3d_f64::math::Vector::new(p.x, p.y, p.z)).collect();
    let Some(hull) = ConvexPolyhedron::from_convex_hull(&parry_points) else {
        // Degenerate (flat) hull: one sphere enclosing nothing much; use the bounding half width.
        return vec![(Point3::from(mid), half2.max(1e-4))];
    };
    let inscribed = |c: &Vector3<Real>| -> Real {
        use parry3d_f64::query::PointQuery;
        let pt = parry3d_f64::math::Vector::new(c.x, c.y, c.z);
        let proj = hull.project_local_point(pt, false);
        if proj.is_inside { (proj.point - pt).length() } else { 0.0 }
    };
    let r_est = half2.max(1e-4);
    let k = count((half - r_est).max(0.0), r_est) + 1;
    let reach = (half - r_est).max(0.0);
    let mut out = Vec::with_capacity(k);
    for i in 0..k {
        let s = if k == 1 { 0.0 } else { -reach + 2.0 * reach * i as Real / (k - 1) as Real };
        let c = mid + axis * s;
        let r = inscribed(&c);
        if r > 1e-4 {
            out.push((Point3::from(c), r));
        }
    }
    if out.is_empty() {
        out.push((Point3::from(mid), inscribed(&mid).max(1e-4)));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Isometry3;

    fn geom(shape: Shape) -> CollisionGeom {
        CollisionGeom { name: String::new(), link: 0, pose: Isometry3::identity(), shape }
    }

    /// Every sphere of a box lies inside the box grown by at most the sphere radius beyond the
    /// thinnest extent, and the spheres reach both ends of the long axis.
    #[test]
    fn box_spheres_stay_inside_and_span() {
        let h = Vector3::new(0.03, 0.01, 0.008);
        let s = fit_geom(&geom(Shape::Box { half_extents: h }));
        assert!(!s.is_empty());
        for sp in &s {
            for k in 0..2 {
                assert!(sp.center.coords[k].abs() + sp.radius <= h[k] + 1e-12, "{sp:?}");
            }
        }
        let max_x = s.iter().map(|sp| sp.center.x + sp.radius).fold(0.0, Real::max);
        assert!((max_x - h.x).abs() < 1e-12);
    }

    /// Hull spheres of a cube mesh are inside the cube.
    #[test]
    fn hull_spheres_inside_cube() {
        let mut pts = Vec::new();
        for x in [-0.02, 0.02] {
            for y in [-0.01, 0.01] {
                for z in [-0.01, 0.01] {
                    pts.push(Point3::new(x, y, z));
                }
            }
        }
        let s = fit_geom(&geom(Shape::ConvexHull { points: pts }));
        assert!(s.len() >= 2);
        for sp in &s {
            assert!(sp.center.x.abs() + sp.radius <= 0.02 + 1e-9);
            assert!(sp.center.y.abs() + sp.radius <= 0.01 + 1e-9);
            assert!(sp.radius > 0.009);
        }
    }
}
