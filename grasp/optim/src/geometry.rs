//! The object of one scene in the world (table) frame: its posed and scaled solid (the convex pieces
//! the lift test collides), signed-distance grid, surface point cloud, convex hull, exact distance
//! queries for the final metrics. Every distance is to that solid, so "converged" and the lift
//! test's checks measure the same surface.

pub use hugs_scene::stable_hash;
use hugs_scene::{Hull, Mesh, SdfGrid, Solid, scene_points};
use hugs_schemas::SceneRow;
use nalgebra::{Matrix3, Vector3};

use crate::{OptimError, Real};

/// An object placed as its scene says, ready for the optimizer.
#[derive(Debug, Clone)]
pub struct SceneGeometry {
    /// Scene id.
    pub scene_id: String,
    /// The solid's pieces in the world frame as one mesh (resting on z = 0).
    pub mesh: Mesh,
    /// Centre of mass in the world frame.
    pub com: Vector3<Real>,
    /// Half-diagonal of the posed bounding box, metres.
    pub half_diagonal: Real,
    /// The object's mass (the scene's, from the density rule), kg.
    pub mass: Real,
    /// Convex hull of the posed mesh.
    pub hull: Hull,
    /// Area-uniform surface points (seeded by the scene id).
    pub points: Vec<Vector3<Real>>,
    sdf: SdfGrid,
    solid: Solid,
    /// The solid's pieces as convex shapes for GJK/EPA (the settle), made at first use.
    convex: std::sync::OnceLock<crate::settle::PieceShapes>,
}

/// SDF grid settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GridParams {
    /// Cells along the longest side of the padded box.
    pub resolution: usize,
    /// Padding around the object, as a fraction of the half-diagonal.
    pub padding_fraction: Real,
    /// Minimum padding, metres.
    pub padding_min: Real,
}

impl Default for GridParams {
    fn default() -> Self {
        GridParams { resolution: 64, padding_fraction: 0.5, padding_min: 0.02 }
    }
}

impl SceneGeometry {
    /// Loads the scene's solid (the pieces beside its mesh file) and places it.
    pub fn from_scene(scene: &SceneRow, grid: &GridParams) -> Result<SceneGeometry, OptimError> {
        let solid = hugs_scene::load_scene_solid(scene)
            .map_err(|e| OptimError::Scene { scene: scene.scene_id.clone(), message: e.to_string() })?;
        Self::from_solid(scene, &solid, grid)
    }

    /// Places an object-frame solid as `scene` says.
    pub fn from_solid(
        scene: &SceneRow,
        solid: &Solid,
        grid: &GridParams,
    ) -> Result<SceneGeometry, OptimError> {
        let world = hugs_scene::place_solid(scene, solid);
        let com = world.mass_properties().com;
        let err = |message: String| OptimError::Scene { scene: scene.scene_id.clone(), message };
        let padding = (grid.padding_fraction * scene.half_diagonal).max(grid.padding_min);
        let sdf = SdfGrid::of_solid(&world, grid.resolution, padding).map_err(|e| err(e.to_string()))?;
        let points = scene_points(&scene.scene_id, &world);
        let mesh = world.union_mesh();
        let hull = Hull::of(&mesh);
        Ok(SceneGeometry {
            scene_id: scene.scene_id.clone(),
            mesh,
            com,
            half_diagonal: scene.half_diagonal,
            mass: scene.mass,
            hull,
            points,
            sdf,
            solid: world,
            convex: std::sync::OnceLock::new(),
        })
    }

    /// The scene of built-in object `object` in its stable pose `pose` at half-diagonal `scale`
    /// (for tests, benchmarks and examples; the factory goes through the catalog).
    pub fn builtin(
        object: &str,
        pose: usize,
        scale: Real,
        grid: &GridParams,
    ) -> Result<SceneGeometry, OptimError> {
        let err = |message: String| OptimError::Scene { scene: object.to_string(), message };
        let obj = hugs_scene::builtin_objects()
            .into_iter()
            .find(|o| o.id == object)
            .ok_or_else(|| err("no such built-in object".into()))?;
        let prepared = hugs_scene::PreparedObject::new(
            &obj.id,
            std::path::PathBuf::from(format!("{object}.obj")),
            obj.mesh,
            6,
        )
        .map_err(|e| err(e.to_string()))?;
        let sp = prepared.poses.get(pose).ok_or_else(|| err(format!("no stable pose {pose}")))?;
        let row = prepared.scene(pose as u32, sp.probability, &sp.rotation, scale);
        Self::from_solid(&row, &prepared.solid, grid)
    }

    /// Grid signed distance and gradient (negative inside): [`SceneGeometry::sdf`] without the
    /// Hessian, and cheaper.
    #[inline]
    pub fn sdf_gradient(&self, p: &Vector3<Real>) -> (Real, Vector3<Real>) {
        self.sdf.eval(p)
    }

    /// Grid signed distance, gradient and Hessian (negative inside).
    #[inline]
    pub fn sdf(&self, p: &Vector3<Real>) -> (Real, Vector3<Real>, Matrix3<Real>) {
        self.sdf.eval_hessian(p)
    }

    /// Exact signed distance to the solid (negative inside: minus the depth in the deepest piece).
    pub fn exact_distance(&self, p: &Vector3<Real>) -> Real {
        self.solid.signed_distance(p)
    }

    /// [`SceneGeometry::exact_distance`] with its gradient (unit length, outward).
    pub fn exact_distance_gradient(&self, p: &Vector3<Real>) -> (Real, Vector3<Real>) {
        self.solid.signed_distance_gradient(p)
    }

    /// The placed solid.
    pub fn solid(&self) -> &Solid {
        &self.solid
    }

    /// The pieces as convex shapes, made once per scene.
    pub(crate) fn convex_pieces(&self) -> &crate::settle::PieceShapes {
        self.convex.get_or_init(|| crate::settle::PieceShapes::of(self))
    }

    /// The SDF grid.
    pub fn grid(&self) -> &SdfGrid {
        &self.sdf
    }
}
