//! Approximate convex decomposition with CoACD (Wei et al., SIGGRAPH 2022), the decomposition the
//! grasp-synthesis field gives its objects (DexGraspNet's and BODex's object pieces are CoACD's).
//!
//! The library is the one in CoACD's PyPI wheel (version [`VERSION`]), fetched and checksummed by
//! `scripts/setup.sh` into `.deps/coacd/` and loaded when first needed: from `$HUGS_COACD_LIB` if
//! set, else from where set-up put it when this binary was built ([`library_path`]). [`decompose`] is the whole interface: a triangle mesh
//! in, closed convex pieces out. With [`Preprocess::On`] CoACD first remeshes the input into a
//! manifold (an SDF of the surface at [`Params::preprocess_resolution`], then marching cubes), which
//! is how a mesh with holes or non-manifold edges becomes a solid.
#![allow(unsafe_code)]

use std::ffi::{CStr, c_char, c_double, c_int, c_uint};
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

/// The CoACD release linked.
pub const VERSION: &str = "1.0.14";

#[repr(C)]
struct CoacdMesh {
    vertices_ptr: *mut c_double,
    vertices_count: u64,
    triangles_ptr: *mut c_int,
    triangles_count: u64,
}

#[repr(C)]
struct CoacdMeshArray {
    meshes_ptr: *mut CoacdMesh,
    meshes_count: u64,
}

type SetLogLevel = unsafe extern "C" fn(level: *const c_char);
type FreeMeshArray = unsafe extern "C" fn(array: CoacdMeshArray);
type Run = unsafe extern "C" fn(
    input: *const CoacdMesh,
    threshold: c_double,
    max_convex_hull: c_int,
    preprocess_mode: c_int,
    prep_resolution: c_int,
    sample_resolution: c_int,
    mcts_nodes: c_int,
    mcts_iteration: c_int,
    mcts_max_depth: c_int,
    pca: bool,
    merge: bool,
    decimate: bool,
    max_ch_vertex: c_int,
    extrude: bool,
    extrude_margin: c_double,
    apx_mode: c_int,
    seed: c_uint,
    real_metric: bool,
) -> CoacdMeshArray;

struct Library {
    run: Run,
    free: FreeMeshArray,
    _lib: libloading::Library,
}

/// Where the library is loaded from: `$HUGS_COACD_LIB`, else set-up's copy next to this build.
pub fn library_path() -> PathBuf {
    std::env::var_os("HUGS_COACD_LIB")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("HUGS_COACD_BUILT_LIB")))
}

fn library() -> Result<&'static Library, CoacdError> {
    static LIB: OnceLock<Result<Library, String>> = OnceLock::new();
    LIB.get_or_init(|| {
        let path = library_path();
        let fail = |e: libloading::Error| {
            format!(
                "cannot load CoACD {VERSION} from {}: {e}; run `bash scripts/setup.sh` (it fetches it), or set HUGS_COACD_LIB to its lib_coacd.so",
                path.display()
            )
        };
        // SAFETY: loading CoACD runs its static initialisers, which only set up its logger.
        let lib = unsafe { libloading::Library::new(&path) }.map_err(fail)?;
        // SAFETY: the symbols have these signatures in CoACD's C API (coacd.h of the release).
        unsafe {
            let run = *lib.get::<Run>(b"CoACD_run\0").map_err(fail)?;
            let free = *lib.get::<FreeMeshArray>(b"CoACD_freeMeshArray\0").map_err(fail)?;
            let quiet = *lib.get::<SetLogLevel>(b"CoACD_setLogLevel\0").map_err(fail)?;
            let level: &CStr = c"error";
            quiet(level.as_ptr());
            Ok(Library { run, free, _lib: lib })
        }
    })
    .as_ref()
    .map_err(|e| CoacdError::Library(e.clone()))
}

/// Whether CoACD remeshes its input into a manifold first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preprocess {
    /// Only when the mesh is not manifold (CoACD's own check).
    Auto,
    /// Always.
    On,
    /// Never (the input must be a closed manifold).
    Off,
}

/// CoACD's settings (its defaults, but for the seed, which is fixed so that a decomposition is a
/// function of the mesh).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    /// Concavity threshold: the largest allowed distance between a piece and the part of the
    /// surface it covers, relative to the mesh's bounding-box diagonal.
    pub threshold: f64,
    /// Most pieces (-1: no limit; pieces are merged down to it).
    pub max_pieces: i32,
    /// Manifold pre-processing.
    pub preprocess: Preprocess,
    /// Grid resolution of the manifold pre-processing.
    pub preprocess_resolution: i32,
    /// Surface samples of the concavity metric.
    pub sample_resolution: i32,
    /// Monte-Carlo tree search: nodes, iterations, depth.
    pub mcts_nodes: i32,
    /// Monte-Carlo tree search iterations.
    pub mcts_iterations: i32,
    /// Monte-Carlo tree search depth.
    pub mcts_max_depth: i32,
    /// Merge pieces whose union stays within the threshold.
    pub merge: bool,
    /// Most vertices of a piece (when decimating).
    pub max_piece_vertices: i32,
    /// Random seed of the tree search.
    pub seed: u32,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            threshold: 0.05,
            max_pieces: -1,
            preprocess: Preprocess::Off,
            preprocess_resolution: 50,
            sample_resolution: 2000,
            mcts_nodes: 20,
            mcts_iterations: 150,
            mcts_max_depth: 3,
            merge: true,
            max_piece_vertices: 256,
            seed: 0,
        }
    }
}

/// A closed convex piece: vertices and counter-clockwise triangles.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Piece {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
}

/// Why a decomposition could not run.
#[derive(Debug, thiserror::Error)]
pub enum CoacdError {
    /// The input cannot be handed to CoACD.
    #[error("cannot decompose: {0}")]
    Input(String),
    /// CoACD returned nothing.
    #[error("CoACD produced no convex piece")]
    Empty,
    /// The library could not be loaded.
    #[error("{0}")]
    Library(String),
}

// CoACD keeps global state (its logger, a thread-local random engine seeded per call); one
// decomposition at a time, each using OpenMP inside.
static LOCK: Mutex<()> = Mutex::new(());

/// Decomposes a triangle mesh into convex pieces.
pub fn decompose(
    vertices: &[[f64; 3]],
    triangles: &[[u32; 3]],
    params: &Params,
) -> Result<Vec<Piece>, CoacdError> {
    if vertices.len() < 4 || triangles.len() < 4 {
        return Err(CoacdError::Input(format!(
            "{} vertices and {} triangles; a solid needs at least 4 of each",
            vertices.len(),
            triangles.len()
        )));
    }
    if let Some(i) = vertices.iter().position(|v| !v.iter().all(|c| c.is_finite())) {
        return Err(CoacdError::Input(format!("vertex {i} is not finite")));
    }
    let n = vertices.len() as u32;
    if let Some(i) = triangles.iter().position(|t| t.iter().any(|&k| k >= n)) {
        return Err(CoacdError::Input(format!("triangle {i} refers to a vertex beyond the {n} given")));
    }
    if vertices.len() > i32::MAX as usize / 3 || triangles.len() > i32::MAX as usize / 3 {
        return Err(CoacdError::Input("too many vertices or triangles".into()));
    }
    let mut flat_v: Vec<c_double> = vertices.iter().flatten().copied().collect();
    let mut flat_t: Vec<c_int> = triangles.iter().flatten().map(|&k| k as c_int).collect();
    let input = CoacdMesh {
        vertices_ptr: flat_v.as_mut_ptr(),
        vertices_count: vertices.len() as u64,
        triangles_ptr: flat_t.as_mut_ptr(),
        triangles_count: triangles.len() as u64,
    };
    let mode = match params.preprocess {
        Preprocess::Auto => 0,
        Preprocess::On => 1,
        Preprocess::Off => 2,
    };
    let lib = library()?;
    let _guard = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    // SAFETY: `input` points into two live vectors of the counts it states; CoACD reads them only
    // during the call and returns arrays it owns, freed below with its own function.
    let out = unsafe {
        (lib.run)(
            &input,
            params.threshold,
            params.max_pieces,
            mode,
            params.preprocess_resolution,
            params.sample_resolution,
            params.mcts_nodes,
            params.mcts_iterations,
            params.mcts_max_depth,
            false,
            params.merge,
            false,
            params.max_piece_vertices,
            false,
            0.01,
            0,
            params.seed,
            false,
        )
    };
    let mut pieces = Vec::with_capacity(out.meshes_count as usize);
    for i in 0..out.meshes_count as usize {
        // SAFETY: CoACD's array holds `meshes_count` meshes, each with the counts it states.
        let m = unsafe { &*out.meshes_ptr.add(i) };
        let (nv, nt) = (m.vertices_count as usize, m.triangles_count as usize);
        let v = unsafe { std::slice::from_raw_parts(m.vertices_ptr, nv * 3) };
        let t = unsafe { std::slice::from_raw_parts(m.triangles_ptr, nt * 3) };
        let piece = Piece {
            vertices: v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            triangles: t.chunks_exact(3).map(|c| [c[0] as u32, c[1] as u32, c[2] as u32]).collect(),
        };
        if piece.triangles.iter().flatten().all(|&k| (k as usize) < nv) && nv >= 4 {
            pieces.push(piece);
        }
    }
    // SAFETY: the array CoACD_run returned, freed once.
    unsafe { (lib.free)(out) };
    drop(_guard);
    if pieces.is_empty() {
        return Err(CoacdError::Empty);
    }
    Ok(pieces)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(lo: f64, hi: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let v: Vec<[f64; 3]> = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { lo } else { hi },
                    if i & 2 == 0 { lo } else { hi },
                    if i & 4 == 0 { lo } else { hi },
                ]
            })
            .collect();
        let t = vec![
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
        (v, t)
    }

    #[test]
    fn a_cube_is_one_piece_and_bad_input_is_refused() {
        let (v, t) = cube(0.0, 1.0);
        let pieces = decompose(&v, &t, &Params::default()).expect("decompose");
        assert_eq!(pieces.len(), 1);
        let (lo, hi) = pieces[0].vertices.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
            (p.iter().fold(lo, |a, &b| a.min(b)), p.iter().fold(hi, |a, &b| a.max(b)))
        });
        assert!(lo > -0.02 && hi < 1.02, "piece spans {lo}..{hi}");
        let mut bad = t.clone();
        bad[3] = [0, 1, 99];
        let e = decompose(&v, &bad, &Params::default()).expect_err("bad index");
        assert!(e.to_string().contains("triangle 3"), "{e}");
    }
}
