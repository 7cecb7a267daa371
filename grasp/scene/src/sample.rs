//! Area-uniform surface point clouds, seeded.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{Mesh, Real};

/// Points of the prior's object cloud (docs/design.md §3).
pub const POINT_CLOUD_SIZE: usize = 1024;

/// Samples `n` points uniformly by area on the mesh surface. The same mesh, `n` and `seed` give the
/// same points on every machine.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> Vec<Vector3<Real>> {
    let mut draw = area_sampler(mesh, seed);
    (0..n).map(|_| draw().0).collect()
}

/// A seeded draw of points uniformly by area on `mesh`'s faces: each call gives a point and the
/// index of its face.
pub(crate) fn area_sampler(mesh: &Mesh, seed: u64) -> impl FnMut() -> (Vector3<Real>, usize) + '_ {
    let mut cdf = Vec::with_capacity(mesh.faces.len());
    let mut total = 0.0;
    for f in &mesh.faces {
        total += mesh.triangle(f).2.norm() * 0.5;
        cdf.push(total);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    move || {
        let x = rng.random::<Real>() * total;
        let t = cdf.partition_point(|&c| c < x).min(mesh.faces.len() - 1);
        let f = mesh.faces[t];
        let (a, b, c) =
            (mesh.vertices[f[0] as usize], mesh.vertices[f[1] as usize], mesh.vertices[f[2] as usize]);
        let (r1, r2): (Real, Real) = (rng.random(), rng.random());
        let s = r1.sqrt();
        (a * (1.0 - s) + b * (s * (1.0 - r2)) + c * (s * r2), t)
    }
}

/// A stable 64-bit FNV-1a hash (seeds must not depend on the Rust version's hasher).
pub fn stable_hash(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for part in parts {
        for &b in *part {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        // Separator so ("ab", "c") and ("a", "bc") differ.
        h ^= 0xff;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The cloud of scene `scene_id`'s placed solid: [`POINT_CLOUD_SIZE`] points on its outer surface,
/// seeded by the scene id. The optimizer's scene geometry and the prior both take their points from
/// here, so the prior sees the points the optimizer works with.
pub fn scene_points(scene_id: &str, placed: &crate::Solid) -> Vec<Vector3<Real>> {
    placed.sample_surface(POINT_CLOUD_SIZE, stable_hash(&[scene_id.as_bytes(), b"points"]))
}

/// Subtracts the centroid of the points (the prior's input is a centred cloud).
pub fn centre(points: &mut [Vector3<Real>]) -> Vector3<Real> {
    let c = points.iter().sum::<Vector3<Real>>() / points.len().max(1) as Real;
    for p in points.iter_mut() {
        *p -= c;
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::procedural::cuboid;

    #[test]
    fn samples_lie_on_the_surface_and_follow_area() {
        let m = cuboid(0.4, 0.2, 0.1);
        let pts = sample_surface(&m, 20_000, 3);
        assert_eq!(pts, sample_surface(&m, 20_000, 3), "seeded sampling is deterministic");
        // Every point is on a face of the box.
        for p in &pts {
            let d = [(p.x.abs() - 0.2).abs(), (p.y.abs() - 0.1).abs(), (p.z.abs() - 0.05).abs()];
            assert!(d.iter().cloned().fold(Real::INFINITY, Real::min) < 1e-12, "{p:?}");
        }
        // The two 0.4 x 0.2 faces hold 0.16 / 0.28 of the area.
        let top = pts.iter().filter(|p| (p.z.abs() - 0.05).abs() < 1e-12).count() as Real;
        let share = top / pts.len() as Real;
        assert!((share - 0.16 / 0.28).abs() < 0.015, "{share}");
    }
}
