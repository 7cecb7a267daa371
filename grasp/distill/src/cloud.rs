//! The generator's input as a robot sees a scene: three depth cameras around the table, 120° apart
//! in azimuth (turned by a per-scene angle from the scene id), 35° above the table, aimed at the
//! centre of the object's bounding box and framing its bounding sphere; one ray per pixel of a
//! 48 × 48 image, cast against the object's solid (the catalog's convex pieces, the same solid the
//! lift test collides: the table is segmented out). The hits of the three cameras are fused in
//! the table frame and thinned to [`CLOUD_POINTS`] by farthest-point selection. What no camera
//! sees (the underside, faces turned away) is missing, as in a real partial view.

use hugs_scene::{Real, Solid, stable_hash};
use hugs_schemas::SceneRow;

use crate::DistillError;
use nalgebra::Vector3;

/// Points of a generator's cloud (the prior's cloud size).
pub const CLOUD_POINTS: usize = hugs_scene::POINT_CLOUD_SIZE;
/// Cameras around the table.
pub const CAMERAS: usize = 3;
/// Their elevation above the table plane.
pub const ELEVATION_DEG: Real = 35.0;
/// Pixels per image side.
pub const PIXELS: usize = 48;

/// Each camera's position and unit viewing direction for a placed solid of bounding-box
/// centre `centre` and half-diagonal `radius`; `turn` (radians) is the first camera's azimuth.
pub fn cameras(centre: &Vector3<Real>, radius: Real, turn: Real) -> Vec<(Vector3<Real>, Vector3<Real>)> {
    let distance = 3.0 * radius + 0.3;
    let e = ELEVATION_DEG.to_radians();
    (0..CAMERAS)
        .map(|k| {
            let az = turn + std::f64::consts::TAU * k as Real / CAMERAS as Real;
            let eye = centre + distance * Vector3::new(e.cos() * az.cos(), e.cos() * az.sin(), e.sin());
            (eye, (centre - eye).normalize())
        })
        .collect()
}

/// The fused camera cloud of a solid placed in the table frame (`hugs_scene::place_solid`), in
/// that frame: [`CLOUD_POINTS`] points (repeated cyclically if the cameras saw fewer), empty if
/// no ray met the solid. The same solid and scene id give the same points on every machine.
pub fn camera_cloud(placed: &Solid, scene_id: &str) -> Vec<Vector3<Real>> {
    let vertices = placed.union_mesh().vertices;
    if vertices.is_empty() {
        return Vec::new();
    }
    let (lo, hi) = hugs_scene::bounds(&vertices);
    let centre = (lo + hi) / 2.0;
    let radius = ((hi - lo).norm() / 2.0).max(1e-4);
    let turn =
        (stable_hash(&[scene_id.as_bytes(), b"cameras"]) % 3600) as Real / 3600.0 * std::f64::consts::TAU;
    let mut hits = Vec::new();
    for (eye, forward) in cameras(&centre, radius, turn) {
        let right = forward.cross(&Vector3::z()).normalize();
        let up = right.cross(&forward);
        let distance = (centre - eye).norm();
        // The bounding sphere's angular radius, with a margin.
        let half = 1.1 * radius / (distance * distance - radius * radius).max(1e-12).sqrt();
        for i in 0..PIXELS {
            for j in 0..PIXELS {
                let u = (2.0 * (i as Real + 0.5) / PIXELS as Real - 1.0) * half;
                let v = (2.0 * (j as Real + 0.5) / PIXELS as Real - 1.0) * half;
                let dir = (forward + u * right + v * up).normalize();
                if let Some(t) = placed.cast_ray(&eye, &dir, 2.0 * distance) {
                    hits.push(eye + dir * t);
                }
            }
        }
    }
    farthest_points(&hits, CLOUD_POINTS)
}

/// The camera cloud of a catalog scene (its solid read from the catalog's pieces and placed).
pub fn scene_cloud(scene: &SceneRow) -> Result<Vec<Vector3<Real>>, DistillError> {
    let solid = hugs_scene::load_scene_solid(scene)?;
    let cloud = camera_cloud(&hugs_scene::place_solid(scene, &solid), &scene.scene_id);
    if cloud.is_empty() {
        return Err(DistillError::Data {
            origin: scene.scene_id.clone(),
            message: "no camera ray meets the object".into(),
        });
    }
    Ok(cloud)
}

/// `n` of `points` by farthest-point selection from the first (all of them, repeated cyclically,
/// when there are fewer).
pub fn farthest_points(points: &[Vector3<Real>], n: usize) -> Vec<Vector3<Real>> {
    if points.is_empty() {
        return Vec::new();
    }
    if points.len() <= n {
        return (0..n).map(|k| points[k % points.len()]).collect();
    }
    let mut out = Vec::with_capacity(n);
    let mut near: Vec<Real> = vec![Real::INFINITY; points.len()];
    let mut pick = 0;
    for _ in 0..n {
        out.push(points[pick]);
        let p = points[pick];
        let mut best = (0, -1.0);
        for (k, q) in points.iter().enumerate() {
            let d = (q - p).norm_squared();
            if d < near[k] {
                near[k] = d;
            }
            if near[k] > best.1 {
                best = (k, near[k]);
            }
        }
        pick = best.0;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_on_the_table_is_seen_from_above_and_the_side_but_not_below() {
        // A 10 × 6 × 4 cm box standing on the table.
        let mesh = hugs_scene::cuboid(0.1, 0.06, 0.04);
        let solid = Solid::convex(&mesh).expect("box").map(|p| p + Vector3::new(0.2, -0.1, 0.02));
        let cloud = camera_cloud(&solid, "box/pose000/scale058");
        assert_eq!(cloud.len(), CLOUD_POINTS);
        // Every point is on the box's surface.
        for p in &cloud {
            assert!(solid.signed_distance(p).abs() < 1e-9, "{p:?} is off the surface");
        }
        // The top is seen, the bottom (on the table) is not.
        let top = cloud.iter().filter(|p| (p.z - 0.04).abs() < 1e-9).count();
        let bottom = cloud.iter().filter(|p| p.z.abs() < 1e-9).count();
        assert!(top > 100 && bottom == 0, "top {top}, bottom {bottom}");
        // Three cameras at 120° see at least three side faces.
        let sides = [
            cloud.iter().any(|p| (p.x - 0.25).abs() < 1e-9),
            cloud.iter().any(|p| (p.x - 0.15).abs() < 1e-9),
            cloud.iter().any(|p| (p.y + 0.07).abs() < 1e-9),
            cloud.iter().any(|p| (p.y + 0.13).abs() < 1e-9),
        ];
        assert!(sides.iter().filter(|s| **s).count() >= 3, "{sides:?}");
        // The same scene gives the same cloud; another scene id turns the cameras.
        assert_eq!(cloud, camera_cloud(&solid, "box/pose000/scale058"));
        assert_ne!(cloud, camera_cloud(&solid, "box/pose000/scale059"));
    }

    #[test]
    fn farthest_points_spread_and_repeat() {
        let line: Vec<Vector3<Real>> = (0..101).map(|k| Vector3::new(k as Real / 100.0, 0.0, 0.0)).collect();
        let three = farthest_points(&line, 3);
        assert_eq!(three, vec![line[0], line[100], line[50]]);
        let more = farthest_points(&line[..2], 5);
        assert_eq!(more, vec![line[0], line[1], line[0], line[1], line[0]]);
        assert!(farthest_points(&[], 4).is_empty());
    }
}
