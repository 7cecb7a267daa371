//! Object meshes in, scene catalog out: mesh import and repair, stable tabletop poses, the 12-scale
//! grid, surface point clouds and signed-distance grids.
//!
//! In: a directory of OBJ/STL/PLY meshes, a DGN_2k tree, or the built-in procedural set.
//! Out: [`SceneRow`](hugs_schemas::SceneRow)s (object × stable pose × scale, resting on z = 0) written
//! as `scenes.parquet`, plus per-object [`SdfGrid`]s and point clouds for the later stages.

mod catalog;
mod dgn;
mod mesh;
pub mod npy;
mod pieces;
mod poses;
mod procedural;
mod sample;
mod sdf;
mod solid;

pub use catalog::{
    Catalog, CatalogError, CatalogOptions, ObjectReport, ObjectSource, Preparation, PreparedObject, Skipped,
    build_catalog, density, load_scene_solid, object_mass, place, place_solid, sanitize, scene_id,
};
pub use mesh::{MassProperties, Mesh, MeshError, Repairs, bounds};
pub use pieces::{
    Decomposition, PieceSource, cache_dir, decompose, from_parts, given_pieces, remesh_and_decompose,
};
pub use poses::{Hull, StablePose, rotation_to_down, stable_poses};
pub use procedural::{
    BuiltinObject, DEFAULT_BUILTIN_COUNT, builtin_objects, builtin_objects_n, capsule, cone, cuboid,
    cylinder, ellipsoid, mug, revolve, superquadric, torus,
};
pub use sample::{POINT_CLOUD_SIZE, centre, sample_surface, scene_points, stable_hash};
pub use sdf::{SdfError, SdfGrid};
pub use solid::{Piece, Solid};

/// Floating-point type of all geometry.
pub use hugs_schemas::Real;
