//! The simulated object: the convex pieces of the object's solid (MuJoCo collides convex hulls),
//! the same pieces the catalog wrote beside the mesh and the optimizer measures distances to.

pub use hugs_scene::PieceSource;
use hugs_scene::{Decomposition, Mesh, Solid};

use crate::{Real, SimError};

/// Convex pieces of an object in its own (mesh file) frame, unscaled.
#[derive(Clone, Debug)]
pub struct ConvexPieces {
    /// Each piece as a closed convex triangle mesh.
    pub pieces: Vec<Mesh>,
    /// Volume of each piece, m³ at scale 1.
    pub volumes: Vec<Real>,
    /// Volume of the solid, m³ at scale 1 (the mass rule's volume).
    pub mesh_volume: Real,
    /// How they were made (`None` when read from a catalog, which records it in its rows).
    pub source: Option<PieceSource>,
}

impl ConvexPieces {
    /// The pieces of a solid.
    pub fn of(solid: &Solid, source: Option<PieceSource>) -> ConvexPieces {
        ConvexPieces {
            pieces: solid.pieces().iter().map(|p| p.mesh.clone()).collect(),
            volumes: solid.volumes(),
            mesh_volume: solid.mass_properties().volume,
            source,
        }
    }
}

/// The pieces of a closed mesh as the catalog makes them: its hull when it is convex, else CoACD's
/// decomposition (for tests and examples that start from a mesh rather than a catalog).
pub fn convex_pieces(name: &str, mesh: &Mesh, params: &Decomposition) -> Result<ConvexPieces, SimError> {
    let (solid, source) = hugs_scene::decompose(name, mesh, params)
        .map_err(|e| SimError::Object { object: name.to_owned(), message: e.to_string() })?;
    Ok(ConvexPieces::of(&solid, Some(source)))
}

/// Convex pieces of a scene's object: those the catalog wrote beside its mesh
/// ([`hugs_scene::load_scene_solid`]).
pub fn scene_pieces(scene: &hugs_schemas::SceneRow) -> Result<ConvexPieces, SimError> {
    let solid = hugs_scene::load_scene_solid(scene).map_err(|e| SimError::Object {
        object: scene.object_id.clone(),
        message: format!("the solid of {}: {e}", scene.mesh_path),
    })?;
    Ok(ConvexPieces::of(&solid, None))
}
