//! Signed-distance grid of an object with trilinear value and gradient (negative inside).

use nalgebra::{Matrix3, Vector3};
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{TriMesh, TriMeshFlags};
use rayon::prelude::*;

use crate::{Mesh, Real, Solid};

/// A signed-distance function sampled on a regular grid over the object's padded bounding box.
#[derive(Debug, Clone)]
pub struct SdfGrid {
    origin: Vector3<Real>,
    cell: Real,
    dims: [usize; 3],
    values: Vec<Real>,
}

/// Why an SDF could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SdfError {
    /// parry refused the mesh.
    #[error("cannot build a distance structure for the mesh: {0}")]
    Mesh(String),
    /// The resolution is below 2 cells along the longest axis.
    #[error("SDF resolution {0} is too small (at least 2)")]
    Resolution(usize),
}

/// Where a point falls in a grid ([`SdfGrid::locate`]).
type Located = ([usize; 3], [Real; 3], Vector3<Real>, [bool; 3]);

impl SdfGrid {
    /// Samples the exact signed distance of the (closed, outward-wound) mesh at grid nodes.
    /// `resolution` cells span the longest side of the box padded by `padding` on each side.
    pub fn build(mesh: &Mesh, resolution: usize, padding: Real) -> Result<SdfGrid, SdfError> {
        let verts: Vec<parry3d_f64::math::Vector> =
            mesh.vertices.iter().map(|v| parry3d_f64::math::Vector::new(v.x, v.y, v.z)).collect();
        let tri = TriMesh::with_flags(verts, mesh.faces.clone(), TriMeshFlags::ORIENTED)
            .map_err(|e| SdfError::Mesh(e.to_string()))?;
        let (lo, hi) = mesh.bounds();
        Self::sample(lo, hi, resolution, padding, |p| {
            let q = parry3d_f64::math::Vector::new(p.x, p.y, p.z);
            let proj = tri.project_local_point(q, false);
            let d = (q - proj.point).length();
            if proj.is_inside { -d } else { d }
        })
    }

    /// Samples the solid's signed distance ([`Solid::signed_distance`]) at grid nodes, as
    /// [`SdfGrid::build`] does for a mesh.
    pub fn of_solid(solid: &Solid, resolution: usize, padding: Real) -> Result<SdfGrid, SdfError> {
        let (lo, hi) = solid.union_mesh().bounds();
        Self::sample(lo, hi, resolution, padding, |p| solid.signed_distance(p))
    }

    fn sample(
        lo: Vector3<Real>,
        hi: Vector3<Real>,
        resolution: usize,
        padding: Real,
        distance: impl Fn(&Vector3<Real>) -> Real + Sync,
    ) -> Result<SdfGrid, SdfError> {
        if resolution < 2 {
            return Err(SdfError::Resolution(resolution));
        }
        let lo = lo - Vector3::repeat(padding);
        let hi = hi + Vector3::repeat(padding);
        let ext = hi - lo;
        let cell = ext.max() / resolution as Real;
        let dims = [
            (ext.x / cell).ceil() as usize + 1,
            (ext.y / cell).ceil() as usize + 1,
            (ext.z / cell).ceil() as usize + 1,
        ];
        let values: Vec<Real> = (0..dims[0] * dims[1] * dims[2])
            .into_par_iter()
            .map(|i| {
                let (x, y, z) = (i % dims[0], (i / dims[0]) % dims[1], i / (dims[0] * dims[1]));
                distance(&(lo + Vector3::new(x as Real, y as Real, z as Real) * cell))
            })
            .collect();
        Ok(SdfGrid { origin: lo, cell, dims, values })
    }

    fn at(&self, x: usize, y: usize, z: usize) -> Real {
        self.values[x + self.dims[0] * (y + self.dims[1] * z)]
    }

    /// Signed distance and its gradient at `p` by trilinear interpolation. Outside the grid the
    /// distance to the grid box is added to the value at the clamped point.
    pub fn eval(&self, p: &Vector3<Real>) -> (Real, Vector3<Real>) {
        self.interpolate(&self.locate(p))
    }

    /// [`SdfGrid::eval`] at a point already located.
    fn interpolate(&self, located: &Located) -> (Real, Vector3<Real>) {
        let (idx, t, outside, inside_axis) = *located;
        let w = |b: usize, t: Real| if b == 0 { 1.0 - t } else { t };
        let dw = |b: usize| if b == 0 { -1.0 } else { 1.0 };
        let mut value = 0.0;
        let mut g = Vector3::zeros();
        for corner in 0..8 {
            let b = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
            let c = self.at(idx[0] + b[0], idx[1] + b[1], idx[2] + b[2]);
            let wv = [w(b[0], t[0]), w(b[1], t[1]), w(b[2], t[2])];
            value += c * wv[0] * wv[1] * wv[2];
            for k in 0..3 {
                let (k1, k2) = ((k + 1) % 3, (k + 2) % 3);
                g[k] += c * dw(b[k]) * wv[k1] * wv[k2];
            }
        }
        g /= self.cell;
        for k in 0..3 {
            if !inside_axis[k] {
                g[k] = 0.0;
            }
        }
        let out = outside.norm();
        if out > 0.0 {
            value += out;
            g += outside / out;
        }
        (value, g)
    }

    /// The cell holding `p` (clamped to the grid), `p`'s fractions within it, how far `p` is
    /// beyond the grid along each axis, and the axes along which it is inside.
    fn locate(&self, p: &Vector3<Real>) -> Located {
        let mut idx = [0usize; 3];
        let mut t = [0.0; 3];
        let mut outside = Vector3::zeros();
        let mut inside_axis = [true; 3];
        for k in 0..3 {
            let max = (self.dims[k] - 1) as Real;
            let u = (p[k] - self.origin[k]) / self.cell;
            let uc = u.clamp(0.0, max);
            outside[k] = (u - uc) * self.cell;
            inside_axis[k] = u == uc;
            let i = (uc.floor() as usize).min(self.dims[k] - 2);
            idx[k] = i;
            t[k] = uc - i as Real;
        }
        (idx, t, outside, inside_axis)
    }

    /// Signed distance, gradient and Hessian of the trilinear interpolant at `p` (all exact
    /// derivatives of the interpolated field, so finite differences agree inside a cell).
    /// Outside the grid the distance to the grid box is added to the clamped value, and the
    /// gradient and Hessian are those of that sum.
    pub fn eval_hessian(&self, p: &Vector3<Real>) -> (Real, Vector3<Real>, Matrix3<Real>) {
        let located = self.locate(p);
        let (value, g) = self.interpolate(&located);
        let (idx, t, outside, inside_axis) = located;
        let w = |b: usize, t: Real| if b == 0 { 1.0 - t } else { t };
        let dw = |b: usize| if b == 0 { -1.0 } else { 1.0 };
        let mut h = Matrix3::zeros();
        for corner in 0..8 {
            let b = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
            let c = self.at(idx[0] + b[0], idx[1] + b[1], idx[2] + b[2]);
            for k in 0..3 {
                let (k1, k2) = ((k + 1) % 3, (k + 2) % 3);
                // Mixed second derivative d²/dk dk1 (the interpolant is linear along each axis).
                let m = c * dw(b[k]) * dw(b[k1]) * w(b[k2], t[k2]);
                h[(k, k1)] += m;
                h[(k1, k)] += m;
            }
        }
        h /= self.cell * self.cell;
        for k in 0..3 {
            if !inside_axis[k] {
                for l in 0..3 {
                    h[(k, l)] = 0.0;
                    h[(l, k)] = 0.0;
                }
            }
        }
        let out = outside.norm();
        if out > 0.0 {
            let u = outside / out;
            h += (Matrix3::identity() - u * u.transpose()) / out;
            for k in 0..3 {
                if inside_axis[k] {
                    for l in 0..3 {
                        h[(k, l)] -= (if k == l { 1.0 } else { 0.0 }) / out;
                    }
                }
            }
        }
        (value, g, h)
    }

    /// World position of the first grid node.
    pub fn origin(&self) -> Vector3<Real> {
        self.origin
    }

    /// Index of the cell holding `p` (clamped to the grid): where the interpolant's gradient is
    /// continuous, i.e. within one cell.
    pub fn cell_of(&self, p: &Vector3<Real>) -> [usize; 3] {
        let mut idx = [0usize; 3];
        for (k, i) in idx.iter_mut().enumerate() {
            let u = ((p[k] - self.origin[k]) / self.cell).clamp(0.0, (self.dims[k] - 1) as Real);
            *i = (u.floor() as usize).min(self.dims[k] - 2);
        }
        idx
    }

    /// Grid cell size.
    pub fn cell(&self) -> Real {
        self.cell
    }

    /// Nodes per axis.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::procedural::{cuboid, ellipsoid};

    #[test]
    fn sphere_sdf_matches_the_analytic_distance() {
        let (m, _) = ellipsoid(0.05, 0.05, 0.05, 64, 128).prepare("s").expect("valid");
        let sdf = SdfGrid::build(&m, 48, 0.02).expect("sdf");
        for p in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(0.03, 0.01, -0.02),
            Vector3::new(0.06, 0.0, 0.0),
            Vector3::new(0.0, -0.055, 0.03),
        ] {
            let (d, g) = sdf.eval(&p);
            let want = p.norm() - 0.05;
            assert!((d - want).abs() < 2.5e-3, "{p:?}: {d} vs {want}");
            if p.norm() > 0.02 {
                assert!(g.normalize().dot(&p.normalize()) > 0.95, "{p:?}: gradient {g:?}");
            }
        }
    }

    #[test]
    fn gradient_is_the_derivative_of_the_interpolant() {
        let (m, _) = cuboid(0.1, 0.06, 0.04).prepare("b").expect("valid");
        let sdf = SdfGrid::build(&m, 32, 0.01).expect("sdf");
        let p = Vector3::new(0.0123, -0.0071, 0.0089);
        let (_, g) = sdf.eval(&p);
        let h = 1e-7;
        for k in 0..3 {
            let mut a = p;
            let mut b = p;
            a[k] += h;
            b[k] -= h;
            let fd = (sdf.eval(&a).0 - sdf.eval(&b).0) / (2.0 * h);
            assert!((fd - g[k]).abs() < 1e-5, "axis {k}: {fd} vs {}", g[k]);
        }
        // A point inside the box is negative, outside positive.
        assert!(sdf.eval(&Vector3::zeros()).0 < 0.0);
        assert!(sdf.eval(&Vector3::new(0.2, 0.0, 0.0)).0 > 0.1);
    }

    #[test]
    fn hessian_is_the_derivative_of_the_gradient() {
        let (m, _) = ellipsoid(0.05, 0.03, 0.04, 32, 64).prepare("e").expect("valid");
        let sdf = SdfGrid::build(&m, 24, 0.01).expect("sdf");
        for p in [
            Vector3::new(0.0123, -0.0071, 0.0089),
            Vector3::new(0.0513, 0.0201, -0.0117),
            // Outside the grid box on one and on two axes.
            Vector3::new(0.0913, 0.0101, -0.0017),
            Vector3::new(0.0913, 0.0701, -0.0017),
        ] {
            let (d, g, hess) = sdf.eval_hessian(&p);
            assert_eq!(sdf.eval(&p), (d, g));
            let h = 1e-7;
            for k in 0..3 {
                let mut a = p;
                let mut b = p;
                a[k] += h;
                b[k] -= h;
                let fd = (sdf.eval_hessian(&a).0 - sdf.eval_hessian(&b).0) / (2.0 * h);
                assert!((fd - g[k]).abs() < 1e-5, "{p:?} axis {k}: {fd} vs {}", g[k]);
                let fdg = (sdf.eval_hessian(&a).1 - sdf.eval_hessian(&b).1) / (2.0 * h);
                for l in 0..3 {
                    assert!(
                        (fdg[l] - hess[(l, k)]).abs() < 1e-3 * (1.0 + hess[(l, k)].abs()),
                        "{p:?} H[{l},{k}]: {} vs {}",
                        fdg[l],
                        hess[(l, k)]
                    );
                }
            }
        }
    }
}
