//! The collision geoms as convex shapes for GJK/EPA (parry): MuJoCo's own view of them, meshes as
//! their hulls, cylinders and ellipsoids as hulls of points on their surfaces. Made once per model.

use nalgebra::{Isometry3, Point3};
use parry3d_f64::math::Vector as PVector;
use parry3d_f64::shape::SharedShape;

use super::{KinematicModel, Shape};
use crate::Real;

/// Points on an ellipsoid geom's surface for its convex stand-in.
const ELLIPSOID_POINTS: usize = 96;

/// Points around a cylinder geom's rims for its convex stand-in.
const CYLINDER_POINTS: usize = 48;

/// One collision geom as a convex shape.
#[derive(Clone, Debug)]
pub struct ConvexGeom {
    /// The geom's pose in its link's frame.
    pub pose: Isometry3<Real>,
    /// The shape, in the geom's frame.
    pub shape: SharedShape,
    /// Bounding radius about the geom's origin.
    pub radius: Real,
}

impl KinematicModel {
    /// Per link, its collision geoms as convex shapes (a geom whose hull cannot be made is left
    /// out); made on first use and kept.
    pub fn convex_geoms(&self) -> &[Vec<ConvexGeom>] {
        self.convex.get_or_init(|| {
            let mut links = vec![Vec::new(); self.links.len()];
            for geom in &self.geoms {
                if let Some((shape, radius)) = convex_shape(&geom.shape) {
                    links[geom.link].push(ConvexGeom { pose: geom.pose, shape, radius });
                }
            }
            links
        })
    }
}

fn hull(points: impl Iterator<Item = Point3<Real>>) -> Option<SharedShape> {
    let p: Vec<PVector> = points.map(|p| PVector::new(p.x, p.y, p.z)).collect();
    SharedShape::convex_hull(&p)
}

fn convex_shape(shape: &Shape) -> Option<(SharedShape, Real)> {
    Some(match shape {
        Shape::Sphere { radius } => (SharedShape::ball(*radius), *radius),
        Shape::Capsule { radius, half_length } => {
            (SharedShape::capsule_z(*half_length, *radius), half_length + radius)
        }
        Shape::Cylinder { radius, half_length } => {
            // parry's cylinders lie along y, MuJoCo's along z.
            let rims = (0..CYLINDER_POINTS).flat_map(|k| {
                let a = k as Real * std::f64::consts::TAU / CYLINDER_POINTS as Real;
                let (x, y) = (radius * a.cos(), radius * a.sin());
                [Point3::new(x, y, -half_length), Point3::new(x, y, *half_length)]
            });
            (hull(rims)?, radius.hypot(*half_length))
        }
        Shape::Box { half_extents: h } => (SharedShape::cuboid(h.x, h.y, h.z), h.norm()),
        Shape::Ellipsoid { radii } => {
            let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
            let points = (0..ELLIPSOID_POINTS).map(|k| {
                let z = 1.0 - 2.0 * (k as Real + 0.5) / ELLIPSOID_POINTS as Real;
                let r = (1.0 - z * z).sqrt();
                let a = golden * k as Real;
                Point3::new(radii.x * r * a.cos(), radii.y * r * a.sin(), radii.z * z)
            });
            (hull(points)?, radii.max())
        }
        Shape::ConvexHull { points } => {
            let radius = points.iter().map(|p| p.coords.norm()).fold(0.0, Real::max);
            (hull(points.iter().copied())?, radius)
        }
    })
}
