//! The object's solid: closed convex pieces, the one geometry the optimizer's distances, the
//! catalog's mass and poses, and the lift test's collisions all use.
//!
//! A point's signed distance to the solid is the simulator's view of it: outside every piece, the
//! distance to the nearest piece (the exact distance to the union); inside, minus the depth in the
//! piece it is deepest in (what MuJoCo reports as penetration against convex geoms).

use nalgebra::Vector3;
use parry3d_f64::query::{PointQuery, Ray, RayCast};
use parry3d_f64::shape::TriMesh;

use crate::mesh::bounds;
use crate::{MassProperties, Mesh, Real};

/// One closed convex piece: its hull as a mesh, the planes of its faces and its bounds.
#[derive(Debug, Clone)]
pub struct Piece {
    /// The piece as an outward-wound triangle mesh.
    pub mesh: Mesh,
    planes: Vec<(Vector3<Real>, Real)>,
    lo: Vector3<Real>,
    hi: Vector3<Real>,
}

impl Piece {
    /// The convex hull of `points` as a piece, or `None` when they span no volume.
    pub fn hull_of(points: &[Vector3<Real>]) -> Option<Piece> {
        if points.len() < 4 {
            return None;
        }
        let hull = crate::Hull::try_of(points)?;
        if hull.faces.len() < 4 {
            return None;
        }
        let piece = Piece::new(hull.to_mesh());
        (piece.mesh.mass_properties().volume > 0.0).then_some(piece)
    }

    fn new(mesh: Mesh) -> Piece {
        let planes = mesh
            .faces
            .iter()
            .filter_map(|f| {
                let (a, _, n) = mesh.triangle(f);
                let len = n.norm();
                (len > 0.0).then(|| {
                    let n = n / len;
                    (n, n.dot(&a))
                })
            })
            .collect();
        let (lo, hi) = bounds(&mesh.vertices);
        Piece { mesh, planes, lo, hi }
    }

    /// Largest signed plane distance of `p`: negative inside (minus the depth), positive outside (a
    /// lower bound of the distance).
    fn plane_distance(&self, p: &Vector3<Real>) -> Real {
        self.planes.iter().map(|(n, d)| n.dot(p) - d).fold(Real::NEG_INFINITY, Real::max)
    }

    /// [`Piece::plane_distance`] with the normal of the plane that gives it.
    fn plane_distance_normal(&self, p: &Vector3<Real>) -> (Real, Vector3<Real>) {
        self.planes
            .iter()
            .map(|(n, d)| (n.dot(p) - d, *n))
            .fold((Real::NEG_INFINITY, Vector3::z()), |a, b| if b.0 > a.0 { b } else { a })
    }

    fn may_contain(&self, p: &Vector3<Real>) -> bool {
        (0..3).all(|k| p[k] >= self.lo[k] && p[k] <= self.hi[k])
    }
}

/// A solid made of closed convex pieces (they may touch or overlap).
#[derive(Debug, Clone)]
pub struct Solid {
    pieces: Vec<Piece>,
    surface: TriMesh,
}

impl Solid {
    /// The solid of these pieces; `None` when there are none.
    pub fn new(pieces: Vec<Piece>) -> Option<Solid> {
        if pieces.is_empty() {
            return None;
        }
        let union = concat(pieces.iter().map(|p| &p.mesh));
        let verts: Vec<parry3d_f64::math::Vector> =
            union.vertices.iter().map(|v| parry3d_f64::math::Vector::new(v.x, v.y, v.z)).collect();
        let surface = TriMesh::new(verts, union.faces).ok()?;
        Some(Solid { pieces, surface })
    }

    /// The solid of one convex mesh (its hull).
    pub fn convex(mesh: &Mesh) -> Option<Solid> {
        Solid::new(vec![Piece::hull_of(&mesh.vertices)?])
    }

    /// The pieces.
    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }

    /// Volume of each piece.
    pub fn volumes(&self) -> Vec<Real> {
        self.pieces.iter().map(|p| p.mesh.mass_properties().volume).collect()
    }

    /// Volume (the pieces' sum) and centre of mass for uniform density.
    pub fn mass_properties(&self) -> MassProperties {
        let (mut volume, mut m1) = (0.0, Vector3::zeros());
        for p in &self.pieces {
            let mp = p.mesh.mass_properties();
            volume += mp.volume;
            m1 += mp.com * mp.volume;
        }
        MassProperties { volume, com: if volume > 0.0 { m1 / volume } else { m1 } }
    }

    /// Every piece's vertices in one mesh (components not joined): for hulls, bounds, export.
    pub fn union_mesh(&self) -> Mesh {
        concat(self.pieces.iter().map(|p| &p.mesh))
    }

    /// The solid with every point mapped by `f` (a similarity: rotation, uniform scale,
    /// translation), so pieces stay convex.
    pub fn map(&self, f: impl Fn(&Vector3<Real>) -> Vector3<Real>) -> Solid {
        let pieces = self
            .pieces
            .iter()
            .map(|p| {
                Piece::new(Mesh {
                    vertices: p.mesh.vertices.iter().map(&f).collect(),
                    faces: p.mesh.faces.clone(),
                })
            })
            .collect();
        Solid::new(pieces).expect("a mapped solid keeps its pieces")
    }

    /// Signed distance of `p` (negative inside; see the module documentation).
    pub fn signed_distance(&self, p: &Vector3<Real>) -> Real {
        self.signed_distance_gradient(p).0
    }

    /// Inside the solid: [`Solid::signed_distance`] (minus the depth in the deepest piece) with
    /// the outward normal of that piece's nearest face; `None` outside. Plane tests only, no
    /// search of the surface: the cheap exact test of a penetration.
    pub fn inside_distance_gradient(&self, p: &Vector3<Real>) -> Option<(Real, Vector3<Real>)> {
        let mut deepest: Option<(Real, Vector3<Real>)> = None;
        for piece in self.pieces.iter().filter(|piece| piece.may_contain(p)) {
            let (d, n) = piece.plane_distance_normal(p);
            if d <= 0.0 && deepest.is_none_or(|(best, _)| d < best) {
                deepest = Some((d, n));
            }
        }
        deepest
    }

    /// [`Solid::signed_distance`] with its gradient: inside, the outward normal of the face of
    /// the deepest piece that is nearest; outside, the unit direction from the nearest surface
    /// point to `p`.
    pub fn signed_distance_gradient(&self, p: &Vector3<Real>) -> (Real, Vector3<Real>) {
        if let Some(inside) = self.inside_distance_gradient(p) {
            return inside;
        }
        let q = parry3d_f64::math::Vector::new(p.x, p.y, p.z);
        let projection = self.surface.project_local_point(q, false);
        let v = q - projection.point;
        let d = v.length();
        if d > 1e-12 {
            (d, Vector3::new(v.x, v.y, v.z) / d)
        } else {
            (0.0, self.pieces.first().map_or(Vector3::z(), |piece| piece.plane_distance_normal(p).1))
        }
    }

    /// Where the ray from `origin` along the unit `direction` first meets the solid's surface,
    /// within `max_distance`: the distance along the ray. A ray that starts inside a piece meets
    /// that piece's faces from within (the surface is the pieces' faces, not a closed hull).
    pub fn cast_ray(
        &self,
        origin: &Vector3<Real>,
        direction: &Vector3<Real>,
        max_distance: Real,
    ) -> Option<Real> {
        let v = |p: &Vector3<Real>| parry3d_f64::math::Vector::new(p.x, p.y, p.z);
        self.surface.cast_local_ray(&Ray::new(v(origin), v(direction)), max_distance, false)
    }

    /// `n` points uniformly by area on the solid's outer surface (the pieces' faces, less what lies
    /// inside another piece or on its surface, as the faces where two pieces meet do); the same
    /// solid, `n` and `seed` give the same points on every machine.
    pub fn sample_surface(&self, n: usize, seed: u64) -> Vec<Vector3<Real>> {
        let mesh = self.union_mesh();
        let (lo, hi) = bounds(&mesh.vertices);
        // A face point is outer when a step outward leaves every other piece: CoACD's pieces of one
        // cut meet face to face up to a few micrometres apart (it writes single precision).
        let step = (hi - lo).norm() * 1e-3;
        let mut owner = Vec::with_capacity(mesh.faces.len());
        for (k, p) in self.pieces.iter().enumerate() {
            owner.extend(std::iter::repeat_n(k, p.mesh.faces.len()));
        }
        let mut draw = crate::sample::area_sampler(&mesh, seed);
        let mut out = Vec::with_capacity(n);
        // Outer surface is at least a share of the whole; the cap only guards a degenerate solid.
        for _ in 0..n.saturating_mul(100) {
            if out.len() == n {
                break;
            }
            let (p, t) = draw();
            let q = p + mesh.triangle(&mesh.faces[t]).2.normalize() * step;
            let covered =
                self.pieces.iter().enumerate().any(|(k, piece)| {
                    k != owner[t] && piece.may_contain(&q) && piece.plane_distance(&q) <= 0.0
                });
            if !covered {
                out.push(p);
            }
        }
        out
    }

    /// The pieces' volume over `mesh`'s and the symmetric Hausdorff distance between the two
    /// surfaces (estimated on `samples` surface points each way, in mesh units).
    pub fn fidelity(&self, mesh: &Mesh, samples: usize) -> (Real, Real) {
        let mesh_volume = mesh.mass_properties().volume;
        let ratio = self.mass_properties().volume / mesh_volume;
        let verts: Vec<parry3d_f64::math::Vector> =
            mesh.vertices.iter().map(|v| parry3d_f64::math::Vector::new(v.x, v.y, v.z)).collect();
        let Ok(tri) = TriMesh::new(verts, mesh.faces.clone()) else { return (ratio, Real::NAN) };
        let to_mesh = self
            .sample_surface(samples, 1)
            .iter()
            .map(|p| {
                let q = parry3d_f64::math::Vector::new(p.x, p.y, p.z);
                (q - tri.project_local_point(q, false).point).length()
            })
            .fold(0.0, Real::max);
        let to_solid = crate::sample_surface(mesh, samples, 2)
            .iter()
            .map(|p| self.signed_distance(p).abs())
            .fold(0.0, Real::max);
        (if ratio.is_finite() && mesh_volume > 0.0 { ratio } else { Real::NAN }, to_mesh.max(to_solid))
    }

    /// Writes each piece as `<dir>/piece_NNN.obj` (the directory is replaced whole).
    pub fn write_pieces(&self, dir: &std::path::Path, comment: &str) -> std::io::Result<()> {
        let tmp = dir.with_extension("pieces.tmp");
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp)?;
        }
        std::fs::create_dir_all(&tmp)?;
        for (k, p) in self.pieces.iter().enumerate() {
            p.mesh
                .write_obj(&tmp.join(format!("piece_{k:03}.obj")), &format!("{comment}: convex piece {k}"))?;
        }
        if dir.exists() {
            std::fs::remove_dir_all(dir)?;
        }
        std::fs::rename(tmp, dir)
    }
}

fn concat<'a>(meshes: impl Iterator<Item = &'a Mesh>) -> Mesh {
    let mut out = Mesh { vertices: Vec::new(), faces: Vec::new() };
    for m in meshes {
        let base = out.vertices.len() as u32;
        out.vertices.extend_from_slice(&m.vertices);
        out.faces.extend(m.faces.iter().map(|f| [f[0] + base, f[1] + base, f[2] + base]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::procedural::cuboid;

    fn boxes() -> Solid {
        // Two unit-ish boxes side by side along x, overlapping by 0.02: [-0.1, 0.01] and [-0.01, 0.1].
        let a = cuboid(0.11, 0.1, 0.1)
            .vertices
            .iter()
            .map(|v| v + Vector3::new(-0.045, 0.0, 0.0))
            .collect::<Vec<_>>();
        let b = cuboid(0.11, 0.1, 0.1)
            .vertices
            .iter()
            .map(|v| v + Vector3::new(0.045, 0.0, 0.0))
            .collect::<Vec<_>>();
        Solid::new(vec![Piece::hull_of(&a).expect("a"), Piece::hull_of(&b).expect("b")]).expect("solid")
    }

    #[test]
    fn distance_is_exact_outside_and_the_deepest_piece_inside() {
        let s = boxes();
        assert!((s.signed_distance(&Vector3::new(0.15, 0.0, 0.0)) - 0.05).abs() < 1e-12);
        assert!((s.signed_distance(&Vector3::new(0.0, 0.08, 0.0)) - 0.03).abs() < 1e-12);
        // 0.015 deep in box b, 0.005 in box a: the deeper one counts.
        assert!((s.signed_distance(&Vector3::new(0.005, 0.0, 0.03)) + 0.015).abs() < 1e-12);
        assert!((s.signed_distance(&Vector3::new(0.095, 0.0, 0.0)) + 0.005).abs() < 1e-12);
        let mp = s.mass_properties();
        assert!((mp.volume - 2.0 * 0.11 * 0.01).abs() < 1e-12);
    }

    #[test]
    fn the_gradient_points_out_of_the_deepest_piece_and_away_from_the_surface() {
        let s = boxes();
        // Inside: 0.01 deep in box b, whose nearest face is its top (+z).
        let (d, g) = s.signed_distance_gradient(&Vector3::new(0.03, 0.0, 0.04));
        assert!((d + 0.01).abs() < 1e-12 && (g - Vector3::z()).norm() < 1e-12, "{d} {g:?}");
        assert_eq!(s.inside_distance_gradient(&Vector3::new(0.03, 0.0, 0.04)).map(|x| x.0), Some(d));
        // Outside, off a corner: the unit direction from the nearest point.
        let (d, g) = s.signed_distance_gradient(&Vector3::new(0.13, 0.09, 0.0));
        assert!((d - 0.05).abs() < 1e-12, "{d}");
        assert!((g - Vector3::new(0.6, 0.8, 0.0)).norm() < 1e-9, "{g:?}");
        assert!(s.inside_distance_gradient(&Vector3::new(0.13, 0.09, 0.0)).is_none());
        // Finite differences agree off the pieces' edges.
        for p in
            [Vector3::new(0.03, -0.02, 0.01), Vector3::new(0.14, 0.01, 0.02), Vector3::new(-0.05, 0.0, 0.045)]
        {
            let (_, g) = s.signed_distance_gradient(&p);
            for k in 0..3 {
                let e = Vector3::ith(k, 1e-7);
                let fd = (s.signed_distance(&(p + e)) - s.signed_distance(&(p - e))) / 2e-7;
                assert!((fd - g[k]).abs() < 1e-6, "{p:?} axis {k}: {fd} vs {}", g[k]);
            }
        }
    }

    #[test]
    fn surface_samples_skip_faces_inside_another_piece() {
        let s = boxes();
        let pts = s.sample_surface(4000, 7);
        assert_eq!(pts.len(), 4000);
        assert_eq!(pts, s.sample_surface(4000, 7));
        for p in &pts {
            let on_outer = (p.x.abs() - 0.1).abs() < 1e-9
                || (p.y.abs() - 0.05).abs() < 1e-9
                || (p.z.abs() - 0.05).abs() < 1e-9;
            assert!(on_outer, "{p:?} is not on the outer surface");
        }
        let (ratio, hausdorff) = s.fidelity(&cuboid(0.2, 0.1, 0.1), 2000);
        assert!((ratio - 1.1).abs() < 1e-9, "{ratio}");
        assert!(hausdorff < 1e-9, "{hausdorff}");
    }
}
