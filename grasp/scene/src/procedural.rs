//! The built-in object set: closed, consistently wound meshes generated in code (boxes, cylinders,
//! spheres, ellipsoids, capsules, cones, tori, mugs with handles, superquadrics, bottles), so the
//! factory runs with no download. Sizes are in metres around 5–15 cm; the catalog rescales them.

use std::f64::consts::{PI, TAU};

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{Mesh, Real};

/// A named generated object.
#[derive(Debug, Clone)]
pub struct BuiltinObject {
    /// Object id (also the OBJ file stem).
    pub id: String,
    /// The mesh.
    pub mesh: Mesh,
}

/// Number of objects in the default built-in set.
pub const DEFAULT_BUILTIN_COUNT: usize = 48;

/// The default built-in set ([`DEFAULT_BUILTIN_COUNT`] objects, fixed ids).
pub fn builtin_objects() -> Vec<BuiltinObject> {
    builtin_objects_n(DEFAULT_BUILTIN_COUNT)
}

/// `n` built-in objects: the first 48 are the fixed default set; further ones are seeded random
/// variations of the same families (used by the catalog benchmark at DGN_2k's size).
pub fn builtin_objects_n(n: usize) -> Vec<BuiltinObject> {
    let fixed = fixed_set();
    let mut out: Vec<BuiltinObject> = fixed.into_iter().take(n).collect();
    let mut k = 0usize;
    while out.len() < n {
        out.push(random_object(k));
        k += 1;
    }
    out
}

fn obj(id: impl Into<String>, mesh: Mesh) -> BuiltinObject {
    BuiltinObject { id: id.into(), mesh }
}

fn fixed_set() -> Vec<BuiltinObject> {
    let mut v = Vec::new();
    // Boxes of many aspect ratios (a, b, c full edge lengths).
    for (a, b, c) in [
        (0.06, 0.06, 0.06),
        (0.09, 0.06, 0.03),
        (0.12, 0.04, 0.04),
        (0.10, 0.10, 0.02),
        (0.16, 0.03, 0.015),
        (0.08, 0.05, 0.05),
        (0.14, 0.09, 0.05),
        (0.20, 0.02, 0.02),
    ] {
        v.push(obj(format!("box_{:.0}x{:.0}x{:.0}mm", a * 1e3, b * 1e3, c * 1e3), cuboid(a, b, c)));
    }
    // Cylinders: (radius, height).
    for (r, h) in [(0.03, 0.10), (0.05, 0.04), (0.015, 0.15), (0.04, 0.08), (0.06, 0.02), (0.025, 0.05)] {
        v.push(obj(format!("cylinder_r{:.0}_h{:.0}mm", r * 1e3, h * 1e3), cylinder(r, h, 48)));
    }
    // Spheres and ellipsoids.
    for r in [0.03, 0.05] {
        v.push(obj(format!("sphere_r{:.0}mm", r * 1e3), ellipsoid(r, r, r, 24, 48)));
    }
    for (a, b, c) in [(0.06, 0.04, 0.03), (0.08, 0.03, 0.03), (0.05, 0.05, 0.02), (0.07, 0.05, 0.04)] {
        v.push(obj(
            format!("ellipsoid_{:.0}x{:.0}x{:.0}mm", a * 1e3, b * 1e3, c * 1e3),
            ellipsoid(a, b, c, 24, 48),
        ));
    }
    // Capsules: (radius, cylinder length).
    for (r, l) in [(0.02, 0.08), (0.03, 0.04), (0.012, 0.12), (0.04, 0.06)] {
        v.push(obj(format!("capsule_r{:.0}_l{:.0}mm", r * 1e3, l * 1e3), capsule(r, l, 12, 48)));
    }
    // Cones: (radius, height) — flat ones only rest on their base.
    for (r, h) in [(0.04, 0.10), (0.05, 0.05), (0.06, 0.02), (0.02, 0.12)] {
        v.push(obj(format!("cone_r{:.0}_h{:.0}mm", r * 1e3, h * 1e3), cone(r, h, 48)));
    }
    // Tori: (major, minor).
    for (big, small) in [(0.05, 0.015), (0.04, 0.02), (0.06, 0.008)] {
        v.push(obj(format!("torus_R{:.0}_r{:.0}mm", big * 1e3, small * 1e3), torus(big, small, 48, 24)));
    }
    // Mugs: (outer radius, height).
    for (r, h) in [(0.04, 0.10), (0.035, 0.08), (0.05, 0.09), (0.03, 0.12)] {
        v.push(obj(format!("mug_r{:.0}_h{:.0}mm", r * 1e3, h * 1e3), mug(r, h)));
    }
    // Superquadrics: (a, b, c, e1, e2).
    for (i, (a, b, c, e1, e2)) in [
        (0.05, 0.05, 0.05, 0.3, 0.3),
        (0.06, 0.04, 0.03, 0.5, 1.0),
        (0.04, 0.04, 0.07, 1.5, 0.5),
        (0.05, 0.03, 0.05, 0.2, 1.5),
        (0.07, 0.07, 0.02, 0.4, 0.4),
        (0.03, 0.05, 0.06, 1.0, 0.25),
    ]
    .into_iter()
    .enumerate()
    {
        v.push(obj(format!("superquadric_{i:02}"), superquadric(a, b, c, e1, e2, 24, 48)));
    }
    // Bottles and vases (surfaces of revolution).
    v.push(obj("bottle_tall", revolve(&bottle_profile(0.035, 0.20), 48)));
    v.push(obj("bottle_short", revolve(&bottle_profile(0.045, 0.12), 48)));
    v.push(obj("vase_bulb", revolve(&vase_profile(0.05, 0.14), 48)));
    v.push(obj("hexagonal_prism", cylinder(0.04, 0.06, 6)));
    v.push(obj("triangular_prism", cylinder(0.05, 0.12, 3)));
    v.push(obj("octagonal_disc", cylinder(0.07, 0.025, 8)));
    v
}

/// A seeded random variation of one of the families (index → family and parameters).
fn random_object(k: usize) -> BuiltinObject {
    let mut rng = ChaCha8Rng::seed_from_u64(0x4855_4753 ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut u = |lo: Real, hi: Real| rng.random_range(lo..hi);
    let family = k % 9;
    let (id, mesh) = match family {
        0 => ("box", cuboid(u(0.02, 0.2), u(0.02, 0.2), u(0.01, 0.15))),
        1 => ("cylinder", cylinder(u(0.01, 0.08), u(0.01, 0.2), 32)),
        2 => ("ellipsoid", ellipsoid(u(0.02, 0.08), u(0.02, 0.08), u(0.02, 0.08), 16, 32)),
        3 => ("capsule", capsule(u(0.01, 0.05), u(0.0, 0.15), 8, 32)),
        4 => ("cone", cone(u(0.02, 0.07), u(0.02, 0.15), 32)),
        5 => {
            let big = u(0.03, 0.07);
            ("torus", torus(big, big * u(0.15, 0.6), 32, 16))
        }
        6 => ("mug", mug(u(0.025, 0.06), u(0.06, 0.14))),
        7 => (
            "superquadric",
            superquadric(u(0.02, 0.08), u(0.02, 0.08), u(0.02, 0.08), u(0.2, 1.8), u(0.2, 1.8), 16, 32),
        ),
        _ => ("prism", cylinder(u(0.02, 0.08), u(0.02, 0.15), 3 + (k / 9) % 6)),
    };
    obj(format!("gen_{id}_{k:05}"), mesh)
}

/// Box centred at the origin with full edge lengths `a × b × c`.
pub fn cuboid(a: Real, b: Real, c: Real) -> Mesh {
    let h = Vector3::new(a / 2.0, b / 2.0, c / 2.0);
    let vertices = (0..8)
        .map(|i| {
            Vector3::new(
                if i & 1 == 1 { h.x } else { -h.x },
                if i & 2 == 2 { h.y } else { -h.y },
                if i & 4 == 4 { h.z } else { -h.z },
            )
        })
        .collect();
    let faces = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    Mesh { vertices, faces }
}

/// Surface of revolution about z of a profile `(r, z)` running from a point on the axis (r = 0,
/// bottom) to a point on the axis (top); interior profile points must have r > 0.
pub fn revolve(profile: &[(Real, Real)], segments: usize) -> Mesh {
    let n = profile.len();
    assert!(
        n >= 3 && profile[0].0 == 0.0 && profile[n - 1].0 == 0.0,
        "profile must start and end on the axis"
    );
    let mut vertices = vec![Vector3::new(0.0, 0.0, profile[0].1)];
    for &(r, z) in &profile[1..n - 1] {
        for s in 0..segments {
            let t = TAU * s as Real / segments as Real;
            vertices.push(Vector3::new(r * t.cos(), r * t.sin(), z));
        }
    }
    vertices.push(Vector3::new(0.0, 0.0, profile[n - 1].1));
    let top = (vertices.len() - 1) as u32;
    let ring = |i: usize, s: usize| (1 + i * segments + s % segments) as u32;
    let rings = n - 2;
    let mut faces = Vec::new();
    for s in 0..segments {
        faces.push([0, ring(0, s + 1), ring(0, s)]);
        for i in 0..rings - 1 {
            let (a, b, c, d) = (ring(i, s), ring(i, s + 1), ring(i + 1, s), ring(i + 1, s + 1));
            faces.push([a, b, d]);
            faces.push([a, d, c]);
        }
        faces.push([top, ring(rings - 1, s), ring(rings - 1, s + 1)]);
    }
    Mesh { vertices, faces }
}

/// Cylinder (or regular prism for small `segments`) of radius `r` and height `h`, centred.
pub fn cylinder(r: Real, h: Real, segments: usize) -> Mesh {
    revolve(&[(0.0, -h / 2.0), (r, -h / 2.0), (r, h / 2.0), (0.0, h / 2.0)], segments)
}

/// Cone of base radius `r` and height `h`, base at z = 0.
pub fn cone(r: Real, h: Real, segments: usize) -> Mesh {
    // The apex is the top pole: profile (0,0) → (r,0) → (0,h).
    revolve(&[(0.0, 0.0), (r, 0.0), (0.0, h)], segments)
}

/// Capsule: cylinder of length `l` with hemispherical caps of radius `r`, axis z.
pub fn capsule(r: Real, l: Real, cap_rings: usize, segments: usize) -> Mesh {
    let mut p = vec![(0.0, -l / 2.0 - r)];
    for i in 1..=cap_rings {
        let t = -PI / 2.0 + PI / 2.0 * i as Real / cap_rings as Real;
        p.push((r * t.cos(), -l / 2.0 + r * t.sin()));
    }
    for i in 0..cap_rings {
        let t = PI / 2.0 * i as Real / cap_rings as Real;
        if i == 0 && l <= 0.0 {
            continue;
        }
        p.push((r * t.cos(), l / 2.0 + r * t.sin()));
    }
    p.push((0.0, l / 2.0 + r));
    revolve(&p, segments)
}

fn signed_pow(x: Real, e: Real) -> Real {
    x.signum() * x.abs().powf(e)
}

/// Superquadric with semi-axes `a, b, c` and shape exponents `e1` (latitude) and `e2` (longitude).
pub fn superquadric(a: Real, b: Real, c: Real, e1: Real, e2: Real, rings: usize, segments: usize) -> Mesh {
    // Latitude η ∈ (−π/2, π/2): z = c·sgn(sin η)|sin η|^e1, r(η) = |cos η|^e1.
    let mut m = revolve(
        &(0..=rings)
            .map(|i| {
                let eta = -PI / 2.0 + PI * i as Real / rings as Real;
                let r = if i == 0 || i == rings { 0.0 } else { eta.cos().abs().powf(e1) };
                (r, signed_pow(eta.sin(), e1))
            })
            .collect::<Vec<_>>(),
        segments,
    );
    // Reshape each ring point (r cos ω, r sin ω) to the superellipse of exponent e2.
    for v in &mut m.vertices {
        let r = (v.x * v.x + v.y * v.y).sqrt();
        if r > 0.0 {
            let w = v.y.atan2(v.x);
            v.x = a * r * signed_pow(w.cos(), e2);
            v.y = b * r * signed_pow(w.sin(), e2);
        }
        v.z *= c;
    }
    m
}

/// Ellipsoid with semi-axes `a, b, c`.
pub fn ellipsoid(a: Real, b: Real, c: Real, rings: usize, segments: usize) -> Mesh {
    superquadric(a, b, c, 1.0, 1.0, rings, segments)
}

/// Torus in the xy-plane with major radius `big` and tube radius `small`.
pub fn torus(big: Real, small: Real, segments: usize, tube: usize) -> Mesh {
    let mut vertices = Vec::with_capacity(segments * tube);
    for s in 0..segments {
        let u = TAU * s as Real / segments as Real;
        for t in 0..tube {
            let v = TAU * t as Real / tube as Real;
            let r = big + small * v.cos();
            vertices.push(Vector3::new(r * u.cos(), r * u.sin(), small * v.sin()));
        }
    }
    let id = |s: usize, t: usize| ((s % segments) * tube + t % tube) as u32;
    let mut faces = Vec::new();
    for s in 0..segments {
        for t in 0..tube {
            faces.push([id(s, t), id(s + 1, t), id(s + 1, t + 1)]);
            faces.push([id(s, t), id(s + 1, t + 1), id(s, t + 1)]);
        }
    }
    Mesh { vertices, faces }
}

/// Mug: an open cup (outer radius `r`, height `h`, wall 8 % of r, bottom 6 % of h) with a D-shaped
/// handle tube whose capped ends are buried in the wall. Two closed shells, overlapping only inside
/// the wall.
pub fn mug(r: Real, h: Real) -> Mesh {
    let w = 0.08 * r;
    let b = 0.06 * h;
    let mut cup = revolve(&[(0.0, 0.0), (r, 0.0), (r, h), (r - w, h), (r - w, b), (0.0, b)], 48);
    // The profile's last pole is the inside bottom, whose surface faces +z: the revolve winding
    // (bottom pole outward-down, top pole outward-up) is right for it as well.
    let handle = handle_tube(r - w / 2.0, 0.25 * h, 0.8 * h, 0.36 * h, 0.38 * w, 24, 12);
    let base = cup.vertices.len() as u32;
    cup.vertices.extend(handle.vertices);
    cup.faces.extend(handle.faces.iter().map(|f| [f[0] + base, f[1] + base, f[2] + base]));
    cup
}

/// A tube of radius `tr` along a half-ellipse in the xz-plane from (x0, z0) to (x0, z1) bulging out
/// to x0 + reach, with flat end caps.
fn handle_tube(x0: Real, z0: Real, z1: Real, reach: Real, tr: Real, steps: usize, around: usize) -> Mesh {
    let zc = (z0 + z1) / 2.0;
    let hz = (z1 - z0) / 2.0;
    let path: Vec<(Vector3<Real>, Vector3<Real>)> = (0..=steps)
        .map(|i| {
            let t = -PI / 2.0 + PI * i as Real / steps as Real;
            let p = Vector3::new(x0 + reach * t.cos(), 0.0, zc + hz * t.sin());
            let d = Vector3::new(-reach * t.sin(), 0.0, hz * t.cos()).normalize();
            (p, d)
        })
        .collect();
    let y = Vector3::y();
    let mut vertices = Vec::new();
    for (p, d) in &path {
        let nrm = y.cross(d).normalize();
        for k in 0..around {
            let a = TAU * k as Real / around as Real;
            vertices.push(p + tr * (a.cos() * nrm + a.sin() * y));
        }
    }
    let c0 = vertices.len() as u32;
    vertices.push(path[0].0);
    let c1 = vertices.len() as u32;
    vertices.push(path[steps].0);
    let id = |i: usize, k: usize| (i * around + k % around) as u32;
    let mut faces = Vec::new();
    for i in 0..steps {
        for k in 0..around {
            faces.push([id(i, k), id(i + 1, k + 1), id(i + 1, k)]);
            faces.push([id(i, k), id(i, k + 1), id(i + 1, k + 1)]);
        }
    }
    for k in 0..around {
        faces.push([c0, id(0, k + 1), id(0, k)]);
        faces.push([c1, id(steps, k), id(steps, k + 1)]);
    }
    Mesh { vertices, faces }
}

fn bottle_profile(r: Real, h: Real) -> Vec<(Real, Real)> {
    let neck = 0.35 * r;
    vec![
        (0.0, 0.0),
        (r * 0.9, 0.0),
        (r, 0.03 * h),
        (r, 0.6 * h),
        (0.8 * r, 0.7 * h),
        (neck, 0.8 * h),
        (neck, 0.97 * h),
        (neck * 0.9, h),
        (0.0, h),
    ]
}

fn vase_profile(r: Real, h: Real) -> Vec<(Real, Real)> {
    let mut p = vec![(0.0, 0.0)];
    for i in 0..=16 {
        let t = i as Real / 16.0;
        p.push((r * (0.55 + 0.45 * (PI * t * 1.3).sin().abs()), h * t));
    }
    p.push((0.0, h));
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_object_is_a_valid_solid_without_repairs_beyond_welding() {
        let objects = builtin_objects_n(DEFAULT_BUILTIN_COUNT + 30);
        assert_eq!(objects.len(), DEFAULT_BUILTIN_COUNT + 30);
        let mut ids = std::collections::HashSet::new();
        for o in &objects {
            assert!(ids.insert(o.id.clone()), "duplicate id {}", o.id);
            let (m, r) = o.mesh.clone().prepare(&o.id).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(r.flipped_faces, 0, "{}: winding of the generator is wrong", o.id);
            assert!(m.mass_properties().volume > 0.0);
        }
    }

    #[test]
    fn analytic_volumes_are_approached() {
        let v = |m: Mesh| m.prepare("x").expect("valid").0.mass_properties().volume;
        assert!((v(cuboid(0.3, 0.2, 0.1)) - 0.006).abs() < 1e-15);
        let cyl = v(cylinder(0.05, 0.1, 256));
        assert!((cyl / (PI * 0.05 * 0.05 * 0.1) - 1.0).abs() < 1e-3, "{cyl}");
        let sph = v(ellipsoid(0.05, 0.05, 0.05, 128, 256));
        assert!((sph / (4.0 / 3.0 * PI * 0.05f64.powi(3)) - 1.0).abs() < 1e-3, "{sph}");
        let tor = v(torus(0.05, 0.01, 256, 64));
        assert!((tor / (2.0 * PI * PI * 0.05 * 0.01 * 0.01) - 1.0).abs() < 2e-3, "{tor}");
    }
}
