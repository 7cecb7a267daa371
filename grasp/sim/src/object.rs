//! The simulated object: convex pieces of the object mesh (MuJoCo collides convex hulls, so a
//! non-convex mesh must arrive in convex pieces).

use hugs_scene::Mesh;
use nalgebra::Vector3;
use parry3d_f64::math::Vector as PVector;
use parry3d_f64::transformation::vhacd::{VHACD, VHACDParameters};

use crate::{Real, SimError};

/// How the pieces were obtained.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PieceSource {
    /// The mesh is convex (its volume is within 2 % of its hull's): one piece, the hull.
    Hull,
    /// Approximate convex decomposition (parry3d's VHACD, exact hulls of the original geometry).
    Vhacd,
    /// Pieces that came with the mesh ([`given_pieces`]).
    Given,
}

/// Convex pieces of an object in its own (mesh file) frame, unscaled.
#[derive(Clone, Debug)]
pub struct ConvexPieces {
    /// Each piece as a closed convex triangle mesh.
    pub pieces: Vec<Mesh>,
    /// Volume of each piece, m³ at scale 1.
    pub volumes: Vec<Real>,
    /// Volume of the object mesh itself, m³ at scale 1 (the mass rule's volume).
    pub mesh_volume: Real,
    /// How they were made.
    pub source: PieceSource,
}

/// Settings of the convex decomposition.
#[derive(Clone, Copy, Debug)]
pub struct DecompositionParams {
    /// A mesh whose volume is at least this share of its hull's is treated as convex.
    pub convex_volume_ratio: Real,
    /// VHACD voxel resolution along the longest side.
    pub resolution: u32,
    /// VHACD concavity threshold.
    pub concavity: Real,
    /// Most pieces kept.
    pub max_pieces: u32,
}

impl Default for DecompositionParams {
    fn default() -> Self {
        Self { convex_volume_ratio: 0.98, resolution: 64, concavity: 0.0025, max_pieces: 24 }
    }
}

fn hull_mesh(points: &[PVector]) -> Option<Mesh> {
    if points.len() < 4 {
        return None;
    }
    let (vs, fs) = parry3d_f64::transformation::try_convex_hull(points).ok()?;
    if fs.len() < 4 {
        return None;
    }
    let mesh = Mesh { vertices: vs.iter().map(|v| Vector3::new(v.x, v.y, v.z)).collect(), faces: fs };
    (mesh.mass_properties().volume > 0.0).then_some(mesh)
}

/// The convex pieces that come with a mesh file, if any, in the mesh's frame:
///
/// - `<dir>/<stem>.pieces/*.obj` next to the mesh file `<dir>/<stem>.<ext>` (any source; the DGN_2k
///   import writes the pieces there when it builds the mesh as their union);
/// - for a DGN_2k mesh `<obj>/mesh/simplified.obj`, the files `<obj>/urdf/meshes/convex_piece_*.obj`.
///
/// Each piece is replaced by its convex hull. `mesh_volume` is the volume of `mesh` (the mass
/// rule's volume). A piece file that does not load is an error naming it.
pub fn given_pieces(
    name: &str,
    mesh_path: &std::path::Path,
    mesh: &Mesh,
) -> Result<Option<ConvexPieces>, SimError> {
    let bad = |message: String| SimError::Object { object: name.to_owned(), message };
    let mut candidates = Vec::new();
    if let (Some(dir), Some(stem)) = (mesh_path.parent(), mesh_path.file_stem()) {
        candidates.push((dir.join(format!("{}.pieces", stem.to_string_lossy())), ""));
        if dir.file_name().is_some_and(|n| n == "mesh")
            && let Some(obj) = dir.parent()
        {
            candidates.push((obj.join("urdf").join("meshes"), "convex_piece_"));
        }
    }
    for (dir, prefix) in candidates {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        let mut files: Vec<_> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj"))
                    && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(prefix))
            })
            .collect();
        if files.is_empty() {
            continue;
        }
        files.sort();
        let mut pieces = Vec::new();
        for f in &files {
            let m = Mesh::load(f).map_err(|e| bad(format!("convex piece {}: {e}", f.display())))?;
            let pts: Vec<PVector> = m.vertices.iter().map(|v| PVector::new(v.x, v.y, v.z)).collect();
            let hull = hull_mesh(&pts)
                .ok_or_else(|| bad(format!("convex piece {} has no 3-D hull", f.display())))?;
            pieces.push(hull);
        }
        let volumes = pieces.iter().map(|p| p.mass_properties().volume).collect();
        let mesh_volume = mesh.mass_properties().volume;
        return Ok(Some(ConvexPieces { pieces, volumes, mesh_volume, source: PieceSource::Given }));
    }
    Ok(None)
}

/// Splits `mesh` (a prepared, closed mesh in its own frame) into convex pieces: the hull when the
/// mesh is convex, else a VHACD decomposition.
pub fn convex_pieces(
    name: &str,
    mesh: &Mesh,
    params: &DecompositionParams,
) -> Result<ConvexPieces, SimError> {
    let bad = |message: String| SimError::Object { object: name.to_owned(), message };
    let points: Vec<PVector> = mesh.vertices.iter().map(|v| PVector::new(v.x, v.y, v.z)).collect();
    let mesh_volume = mesh.mass_properties().volume;
    if !(mesh_volume.is_finite() && mesh_volume > 0.0) {
        return Err(bad(format!("mesh volume is {mesh_volume}; the object must be a closed solid")));
    }
    let hull = hull_mesh(&points).ok_or_else(|| bad("the mesh has no 3-D convex hull".into()))?;
    let hull_volume = hull.mass_properties().volume;
    if mesh_volume >= params.convex_volume_ratio * hull_volume {
        return Ok(ConvexPieces {
            pieces: vec![hull],
            volumes: vec![hull_volume],
            mesh_volume,
            source: PieceSource::Hull,
        });
    }
    let vhacd_params = VHACDParameters {
        resolution: params.resolution,
        concavity: params.concavity,
        max_convex_hulls: params.max_pieces,
        ..VHACDParameters::default()
    };
    let decomposition = VHACD::decompose(&vhacd_params, &points, &mesh.faces, true);
    let mut pieces = Vec::new();
    for (verts, _) in decomposition.compute_exact_convex_hulls(&points, &mesh.faces) {
        if let Some(piece) = hull_mesh(&verts) {
            pieces.push(piece);
        }
    }
    if pieces.is_empty() {
        return Err(bad("the convex decomposition produced no piece".into()));
    }
    let volumes = pieces.iter().map(|p| p.mass_properties().volume).collect();
    Ok(ConvexPieces { pieces, volumes, mesh_volume, source: PieceSource::Vhacd })
}

/// Convex pieces of a scene's object: the ones that come with its mesh ([`given_pieces`]), else
/// the hull or a VHACD decomposition ([`convex_pieces`]). The mesh is loaded and checked as the
/// catalog did.
pub fn scene_pieces(scene: &hugs_schemas::SceneRow) -> Result<ConvexPieces, SimError> {
    let path = std::path::Path::new(&scene.mesh_path);
    let mesh = hugs_scene::load_scene_mesh(scene).map_err(|e| SimError::Object {
        object: scene.object_id.clone(),
        message: format!("loading the mesh {}: {e}", path.display()),
    })?;
    if let Some(given) = given_pieces(&scene.object_id, path, &mesh)? {
        return Ok(given);
    }
    convex_pieces(&scene.object_id, &mesh, &DecompositionParams::default())
}
