//! Where an object's convex pieces come from: its hull when it is convex, the convex parts its file
//! brings, pieces shipped beside it, or CoACD (after a manifold remeshing when the mesh is open or
//! non-manifold). Decompositions are cached by content, so an object is decomposed once per machine.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use sha2::{Digest, Sha256};

use crate::solid::{Piece, Solid};
use crate::{Mesh, MeshError, Real};

/// How an object's pieces were obtained.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PieceSource {
    /// The mesh is convex (its volume is within 2 % of its hull's): one piece, the hull.
    Hull,
    /// The mesh file's own convex parts (OBJ `o`/`g` groups, each closed and convex).
    Parts,
    /// Pieces shipped beside the mesh (`<stem>.pieces/*.obj`, or DGN_2k's `urdf/meshes/`).
    Given,
    /// CoACD's decomposition of the closed mesh.
    Coacd,
    /// CoACD's decomposition after its manifold remeshing of an open or non-manifold mesh.
    Remeshed,
}

impl PieceSource {
    /// The name written to the catalog.
    pub fn as_str(self) -> &'static str {
        match self {
            PieceSource::Hull => "hull",
            PieceSource::Parts => "parts",
            PieceSource::Given => "given",
            PieceSource::Coacd => "coacd",
            PieceSource::Remeshed => "remeshed",
        }
    }
}

/// Settings of the decomposition.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decomposition {
    /// A mesh whose volume is at least this share of its hull's is treated as convex.
    pub convex_volume_ratio: Real,
    /// CoACD's concavity threshold (relative to the bounding-box diagonal).
    pub threshold: Real,
    /// Most pieces (CoACD merges down to it).
    pub max_pieces: i32,
    /// Grid resolution of the manifold remeshing.
    pub remesh_resolution: i32,
}

impl Default for Decomposition {
    fn default() -> Self {
        Decomposition { convex_volume_ratio: 0.98, threshold: 0.03, max_pieces: 48, remesh_resolution: 50 }
    }
}

/// The pieces of a closed, prepared mesh: its hull when it is convex, else CoACD's (cached).
pub fn decompose(name: &str, mesh: &Mesh, params: &Decomposition) -> Result<(Solid, PieceSource), MeshError> {
    let bad = |detail: String| MeshError::Degenerate { name: name.into(), detail };
    let hull = Piece::hull_of(&mesh.vertices).ok_or_else(|| bad("its points span no volume".into()))?;
    if mesh.mass_properties().volume >= params.convex_volume_ratio * hull.mesh.mass_properties().volume {
        return Ok((Solid::new(vec![hull]).ok_or_else(|| bad("no convex hull".into()))?, PieceSource::Hull));
    }
    Ok((coacd(name, mesh, false, params)?, PieceSource::Coacd))
}

/// The pieces of an open or non-manifold mesh: CoACD's after its manifold remeshing (cached).
pub fn remesh_and_decompose(name: &str, mesh: &Mesh, params: &Decomposition) -> Result<Solid, MeshError> {
    coacd(name, mesh, true, params)
}

/// Pieces from convex parts (each replaced by its hull), when every part is closed and convex
/// (volume within 5 % of its hull's); `None` otherwise, so a file split into groups for its
/// materials is decomposed as a whole instead.
pub fn from_parts(parts: &[Mesh]) -> Option<Solid> {
    if parts.len() < 2 {
        return None;
    }
    let mut pieces = Vec::with_capacity(parts.len());
    for part in parts {
        let (closed, _) = part.clone().prepare("part").ok()?;
        let hull = Piece::hull_of(&closed.vertices)?;
        if closed.mass_properties().volume < 0.95 * hull.mesh.mass_properties().volume {
            return None;
        }
        pieces.push(hull);
    }
    Solid::new(pieces)
}

/// The pieces shipped beside a mesh file, if any: `<dir>/<stem>.pieces/*.obj` (what the catalog
/// writes), or for a DGN_2k `<obj>/mesh/simplified.obj` the files `<obj>/urdf/meshes/convex_piece_*.obj`.
/// Each piece is replaced by its hull; a piece file that does not load is an error naming it.
pub fn given_pieces(mesh_path: &Path) -> Result<Option<Solid>, MeshError> {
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
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj"))
                    && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(prefix))
            })
            .collect();
        if files.is_empty() {
            continue;
        }
        // In number order: `convex_piece_10` after `convex_piece_9` (the order is the geoms' in
        // the lift test's model).
        files.sort_by_cached_key(|p| piece_order(p));
        let mut pieces = Vec::with_capacity(files.len());
        for f in &files {
            let m = Mesh::load(f)?;
            pieces.push(Piece::hull_of(&m.vertices).ok_or_else(|| MeshError::Degenerate {
                name: f.display().to_string(),
                detail: "this convex piece spans no volume".into(),
            })?);
        }
        return Ok(Solid::new(pieces));
    }
    Ok(None)
}

/// A piece file's sort key: its stem with the trailing number, if any, compared as a number.
fn piece_order(path: &Path) -> (String, u64, String) {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let digits = stem.len() - stem.trim_end_matches(|c: char| c.is_ascii_digit()).len();
    let (name, number) = stem.split_at(stem.len() - digits);
    (name.to_string(), number.parse().unwrap_or(0), stem.clone())
}

/// Where decompositions are cached: `$HUGS_CACHE_DIR`, else `$XDG_CACHE_HOME/hugs`, else
/// `~/.cache/hugs`, each with `pieces/` below; `None` when none is set.
pub fn cache_dir() -> Option<PathBuf> {
    let env = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    let root = env("HUGS_CACHE_DIR")
        .or_else(|| env("XDG_CACHE_HOME").map(|d| d.join("hugs")))
        .or_else(|| env("HOME").map(|h| h.join(".cache/hugs")))?;
    Some(root.join("pieces"))
}

/// Meshes with more triangles than this are simplified before CoACD (meshoptimizer's edge
/// collapse, at most [`SIMPLIFY_ERROR`] of the extent away): CoACD's cost grows with the
/// triangles, far past the detail a fingertip feels; the pieces' fidelity is measured against the
/// mesh as given.
pub const COACD_MAX_FACES: usize = 8_000;

/// The largest deviation the simplification may introduce, relative to the mesh's extent.
pub const SIMPLIFY_ERROR: f32 = 0.002;

/// `mesh` with at most [`COACD_MAX_FACES`] triangles where the simplifier can get there within
/// [`SIMPLIFY_ERROR`] (it stops short otherwise), unused vertices dropped; the mesh itself when
/// it is small enough.
pub fn simplified(mesh: &Mesh) -> std::borrow::Cow<'_, Mesh> {
    if mesh.faces.len() <= COACD_MAX_FACES {
        return std::borrow::Cow::Borrowed(mesh);
    }
    let positions: Vec<[f32; 3]> =
        mesh.vertices.iter().map(|v| [v.x as f32, v.y as f32, v.z as f32]).collect();
    let indices: Vec<u32> = mesh.faces.iter().flatten().copied().collect();
    let Ok(adapter) = meshopt::VertexDataAdapter::new(meshopt::typed_to_bytes(&positions), 12, 0) else {
        return std::borrow::Cow::Borrowed(mesh);
    };
    let kept = meshopt::simplify(
        &indices,
        &adapter,
        COACD_MAX_FACES * 3,
        SIMPLIFY_ERROR,
        meshopt::SimplifyOptions::LockBorder,
        None,
    );
    let mut index = vec![u32::MAX; mesh.vertices.len()];
    let mut vertices = Vec::new();
    let mut remap = |k: u32| -> u32 {
        if index[k as usize] == u32::MAX {
            index[k as usize] = vertices.len() as u32;
            vertices.push(mesh.vertices[k as usize]);
        }
        index[k as usize]
    };
    let faces = kept.chunks_exact(3).map(|t| [remap(t[0]), remap(t[1]), remap(t[2])]).collect();
    std::borrow::Cow::Owned(Mesh { vertices, faces })
}

fn coacd(name: &str, mesh: &Mesh, remesh: bool, params: &Decomposition) -> Result<Solid, MeshError> {
    let coacd_params = hugs_coacd::Params {
        threshold: params.threshold,
        max_pieces: params.max_pieces,
        preprocess: if remesh { hugs_coacd::Preprocess::On } else { hugs_coacd::Preprocess::Off },
        preprocess_resolution: params.remesh_resolution,
        ..hugs_coacd::Params::default()
    };
    let mut h = Sha256::new();
    h.update(format!("coacd {} {coacd_params:?}\n", hugs_coacd::VERSION));
    if mesh.faces.len() > COACD_MAX_FACES {
        h.update(format!("simplified to {COACD_MAX_FACES} within {SIMPLIFY_ERROR}\n"));
    }
    for v in &mesh.vertices {
        for c in v.iter() {
            h.update(c.to_le_bytes());
        }
    }
    for f in &mesh.faces {
        for k in f {
            h.update(k.to_le_bytes());
        }
    }
    let key: String = h.finalize().iter().take(16).map(|b| format!("{b:02x}")).collect();
    let cached = cache_dir().map(|d| d.join(format!("{key}.obj")));
    if let Some(path) = &cached
        && let Some(solid) = read_cached(path)
    {
        return Ok(solid);
    }
    let input = simplified(mesh);
    if input.faces.len() < mesh.faces.len() {
        tracing::info!(
            "{name}: simplified from {} to {} triangles for CoACD",
            mesh.faces.len(),
            input.faces.len()
        );
    }
    let vertices: Vec<[f64; 3]> = input.vertices.iter().map(|v| [v.x, v.y, v.z]).collect();
    let out = hugs_coacd::decompose(&vertices, &input.faces, &coacd_params).map_err(|e| {
        MeshError::Degenerate { name: name.into(), detail: format!("convex decomposition: {e}") }
    })?;
    let pieces: Vec<Piece> = out
        .iter()
        .filter_map(|p| {
            Piece::hull_of(&p.vertices.iter().map(|v| Vector3::new(v[0], v[1], v[2])).collect::<Vec<_>>())
        })
        .collect();
    let solid = Solid::new(pieces).ok_or_else(|| MeshError::Degenerate {
        name: name.into(),
        detail: "the convex decomposition produced no piece with volume".into(),
    })?;
    if let Some(path) = &cached
        && let Err(e) = write_cached(path, &solid)
    {
        tracing::warn!("cannot cache the convex pieces of {name} in {}: {e}", path.display());
    }
    Ok(solid)
}

fn read_cached(path: &Path) -> Option<Solid> {
    let pieces = Mesh::load_groups(path)
        .ok()?
        .iter()
        .map(|m| Piece::hull_of(&m.vertices))
        .collect::<Option<Vec<_>>>()?;
    Solid::new(pieces)
}

fn write_cached(path: &Path, solid: &Solid) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = hugs_schemas::temporary_path(path);
    let mut file = std::fs::File::create(&tmp)?;
    {
        let mut w = std::io::BufWriter::new(&mut file);
        writeln!(w, "# convex pieces by CoACD {}", hugs_coacd::VERSION)?;
        let mut base = 1;
        for (k, p) in solid.pieces().iter().enumerate() {
            writeln!(w, "o piece_{k:03}")?;
            for v in &p.mesh.vertices {
                writeln!(w, "v {} {} {}", v.x, v.y, v.z)?;
            }
            for f in &p.mesh.faces {
                writeln!(w, "f {} {} {}", f[0] + base, f[1] + base, f[2] + base)?;
            }
            base += p.mesh.vertices.len() as u32;
        }
        w.flush()?;
    }
    file.sync_all()?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_are_taken_in_number_order() {
        let mut files: Vec<PathBuf> = [
            "convex_piece_10.obj",
            "convex_piece_2.obj",
            "convex_piece_0.obj",
            "piece_001.obj",
            "piece_000.obj",
        ]
        .iter()
        .map(PathBuf::from)
        .collect();
        files.sort_by_cached_key(|p| piece_order(p));
        let names: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
        assert_eq!(
            names,
            [
                "convex_piece_0.obj",
                "convex_piece_2.obj",
                "convex_piece_10.obj",
                "piece_000.obj",
                "piece_001.obj"
            ]
        );
    }

    /// A fine mesh comes out of the simplifier closed, within the triangle budget and with the
    /// same volume to 1 %; a small one is passed through untouched.
    #[test]
    fn simplified_keeps_a_closed_fine_mesh_closed_and_its_volume() {
        let fine = crate::procedural::ellipsoid(0.05, 0.03, 0.02, 120, 240);
        assert!(fine.faces.len() > 4 * COACD_MAX_FACES, "{}", fine.faces.len());
        let coarse = simplified(&fine);
        assert!(coarse.faces.len() <= COACD_MAX_FACES, "{}", coarse.faces.len());
        assert_eq!(coarse.openness(), (0, 0, 0), "still closed and manifold");
        let (v0, v1) = (fine.mass_properties().volume, coarse.mass_properties().volume);
        assert!((v1 / v0 - 1.0).abs() < 0.01, "volume {v0} -> {v1}");
        let small = crate::procedural::ellipsoid(0.05, 0.03, 0.02, 12, 24);
        assert!(matches!(simplified(&small), std::borrow::Cow::Borrowed(_)));
    }
}
