//! The object of one scene in the world (table) frame: posed and scaled mesh, signed-distance
//! grid, surface point cloud, convex hull, exact distance queries for the final metrics.

pub use hugs_scene::stable_hash;
use hugs_scene::{Hull, Mesh, SdfGrid, scene_points};
use hugs_schemas::SceneRow;
use nalgebra::{Matrix3, Vector3};
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{TriMesh, TriMeshFlags};

use crate::{OptimError, Real};

/// An object placed as its scene says, ready for the optimizer.
#[derive(Debug, Clone)]
pub struct SceneGeometry {
    /// Scene id.
    pub scene_id: String,
    /// The mesh in the world frame (resting on z = 0).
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
    exact: TriMesh,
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
    /// Loads the scene's mesh file, checks it as the catalog did, and places it.
    pub fn from_scene(scene: &SceneRow, grid: &GridParams) -> Result<SceneGeometry, OptimError> {
        let mesh = hugs_scene::load_scene_mesh(scene)
            .map_err(|e| OptimError::Scene { scene: scene.scene_id.clone(), message: e.to_string() })?;
        Self::from_mesh(scene, &mesh, grid)
    }

    /// Places an already checked object-frame mesh as `scene` says.
    pub fn from_mesh(scene: &SceneRow, mesh: &Mesh, grid: &GridParams) -> Result<SceneGeometry, OptimError> {
        let world = hugs_scene::place(scene, mesh);
        let com = world.mass_properties().com;
        let err = |message: String| OptimError::Scene { scene: scene.scene_id.clone(), message };
        let padding = (grid.padding_fraction * scene.half_diagonal).max(grid.padding_min);
        let sdf = SdfGrid::build(&world, grid.resolution, padding).map_err(|e| err(e.to_string()))?;
        let verts: Vec<parry3d_f64::math::Vector> =
            world.vertices.iter().map(|v| parry3d_f64::math::Vector::new(v.x, v.y, v.z)).collect();
        let exact = TriMesh::with_flags(verts, world.faces.clone(), TriMeshFlags::ORIENTED)
            .map_err(|e| err(e.to_string()))?;
        let points = scene_points(&scene.scene_id, &world);
        let hull = Hull::of(&world);
        Ok(SceneGeometry {
            scene_id: scene.scene_id.clone(),
            mesh: world,
            com,
            half_diagonal: scene.half_diagonal,
            mass: scene.mass,
            hull,
            points,
            sdf,
            exact,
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
        Self::from_mesh(&row, &prepared.mesh, grid)
    }

    /// Grid signed distance, gradient and Hessian (negative inside).
    #[inline]
    pub fn sdf(&self, p: &Vector3<Real>) -> (Real, Vector3<Real>, Matrix3<Real>) {
        self.sdf.eval_hessian(p)
    }

    /// Exact signed distance to the mesh (negative inside), for reported metrics.
    pub fn exact_distance(&self, p: &Vector3<Real>) -> Real {
        let q = parry3d_f64::math::Vector::new(p.x, p.y, p.z);
        let proj = self.exact.project_local_point(q, false);
        let d = (q - proj.point).length();
        if proj.is_inside { -d } else { d }
    }

    /// The SDF grid.
    pub fn grid(&self) -> &SdfGrid {
        &self.sdf
    }
}
