//! Stable poses against answers known by hand.

use std::f64::consts::PI;

use hugs_scene::{Hull, PreparedObject, cone, cuboid, cylinder, ellipsoid, stable_poses};
use nalgebra::Vector3;

fn poses_of(mesh: hugs_scene::Mesh) -> Vec<hugs_scene::StablePose> {
    let obj = PreparedObject::new("t", "/nonexistent.obj".into(), mesh, usize::MAX).expect("valid mesh");
    stable_poses(&Hull::of(&obj.mesh), &obj.com, usize::MAX)
}

/// Solid angle of a 2p × 2q rectangle seen from distance d above its centre.
fn rect_solid_angle(p: f64, q: f64, d: f64) -> f64 {
    4.0 * (p * q / ((p * p + d * d) * (q * q + d * d)).sqrt()).asin()
}

#[test]
fn box_3_2_1_rests_on_its_faces_by_solid_angle() {
    let (a, b, c) = (0.3, 0.2, 0.1);
    let poses = poses_of(cuboid(a, b, c));
    // Six faces, opposite faces the same pose up to a turn about z: three poses.
    assert_eq!(poses.len(), 3, "{poses:?}");
    let want = [
        2.0 * rect_solid_angle(a / 2.0, b / 2.0, c / 2.0) / (4.0 * PI), // on the 3x2 face
        2.0 * rect_solid_angle(a / 2.0, c / 2.0, b / 2.0) / (4.0 * PI), // on the 3x1 face
        2.0 * rect_solid_angle(b / 2.0, c / 2.0, a / 2.0) / (4.0 * PI), // on the 2x1 face
    ];
    assert!(want[0] > want[1] && want[1] > want[2]);
    for (p, w) in poses.iter().zip(want) {
        assert!((p.probability - w).abs() < 1e-9, "{} vs {w}", p.probability);
    }
    assert!(poses[0].normal.z.abs() > 1.0 - 1e-12, "largest face first: {:?}", poses[0].normal);
    assert!(poses[2].normal.x.abs() > 1.0 - 1e-12);
    let total: f64 = poses.iter().map(|p| p.probability).sum();
    assert!((total - 1.0).abs() < 1e-9);
}

#[test]
fn tall_cylinder_rests_mostly_on_its_side() {
    let (r, h) = (0.02, 0.12);
    let poses = poses_of(cylinder(r, h, 96));
    assert_eq!(poses.len(), 2, "side and cap: {poses:?}");
    let side = (h / 2.0) / ((h / 2.0) * (h / 2.0) + r * r).sqrt();
    assert!(poses[0].normal.z.abs() < 1e-9, "side first");
    assert!((poses[0].probability - side).abs() < 0.01, "{} vs {side}", poses[0].probability);
    assert!((poses[1].probability - (1.0 - side)).abs() < 0.01);
}

#[test]
fn tall_cone_rests_on_base_or_side() {
    let (r, h) = (0.02, 0.1);
    let poses = poses_of(cone(r, h, 96));
    assert_eq!(poses.len(), 2, "{poses:?}");
    let d = h / 4.0; // centre of mass above the base
    let base = (2.0 * PI * (1.0 - d / (d * d + r * r).sqrt())) / (4.0 * PI);
    let on_base = poses.iter().find(|p| p.normal.z < -0.999).expect("base pose");
    assert!((on_base.probability - base).abs() < 0.01, "{} vs {base}", on_base.probability);
    assert!(poses[0].normal.z > -0.999, "the side is more likely than the base");
}

#[test]
fn cones_of_any_aspect_can_rest_on_their_side() {
    // Lying on a generatrix of length L, the centre of mass (h/4 above the base) projects onto it at
    // t = (r² + h²/4) / L from the rim, and t ≤ L always: flat or tall, the side is a stable pose.
    for (r, h) in [(0.1, 0.01), (0.05, 0.05), (0.01, 0.2)] {
        let poses = poses_of(cone(r, h, 64));
        assert_eq!(poses.len(), 2, "r={r} h={h}: {poses:?}");
        assert!(poses.iter().any(|p| p.normal.z > -0.999), "side pose present");
        let total: f64 = poses.iter().map(|p| p.probability).sum();
        assert!((total - 1.0).abs() < 1e-9, "all solid angle ends in a stable pose: {total}");
    }
}

#[test]
fn sphere_like_polyhedron_rests_on_every_facet_with_area_like_probability() {
    // A UV sphere with 12 latitude bands: every facet is stable; the facets of one band are the
    // same pose up to a turn about z, and band k mirrors band 11 - k, so 6 poses remain, each with
    // about the sphere's area share of its two bands.
    let rings = 12;
    let poses = poses_of(ellipsoid(0.05, 0.05, 0.05, rings, 24));
    assert_eq!(poses.len(), rings / 2, "{poses:?}");
    let total: f64 = poses.iter().map(|p| p.probability).sum();
    assert!((total - 1.0).abs() < 1e-9, "{total}");
    let band = |k: usize| {
        let (t0, t1) = (PI * k as f64 / rings as f64, PI * (k + 1) as f64 / rings as f64);
        (t0.cos() - t1.cos()) / 2.0
    };
    for p in &poses {
        // The pose's band from its normal's polar angle.
        let k = ((p.normal.z.clamp(-1.0, 1.0).acos() / PI) * rings as f64).floor() as usize;
        let want = band(k.min(rings - 1)) + band(rings - 1 - k.min(rings - 1));
        assert!((p.probability - want).abs() < 0.01, "band {k}: {} vs {want}", p.probability);
    }
}

#[test]
fn rotation_puts_the_facet_normal_down() {
    for p in poses_of(cuboid(0.3, 0.2, 0.1)) {
        let down = p.rotation * p.normal;
        assert!((down - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }
}
