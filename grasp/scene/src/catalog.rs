//! The scene catalog: objects × stable poses × scales, resting on the table, as Parquet.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use hugs_schemas::{SCALE_HALF_DIAGONALS, SceneRow};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;

use crate::dgn::{self, DgnObject};
use crate::pieces::{self, Decomposition, PieceSource};
use crate::poses::{Hull, StablePose, stable_poses};
use crate::procedural::{DEFAULT_BUILTIN_COUNT, builtin_objects_n};
use crate::solid::Solid;
use crate::{Mesh, MeshError, Real, Repairs};

/// Where the objects of a catalog come from.
#[derive(Debug, Clone, PartialEq)]
pub enum ObjectSource {
    /// The built-in procedural set (`builtin`, or `builtin:N` for N objects).
    Builtin(usize),
    /// Every OBJ/STL/PLY file under a directory (recursively).
    Dir(PathBuf),
    /// The DGN_2k layout (`dgn2k:<DIR>`, DIR holding `processed_data/` and optionally `scene_cfg/`).
    Dgn2k(PathBuf),
}

impl FromStr for ObjectSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "builtin" {
            return Ok(ObjectSource::Builtin(DEFAULT_BUILTIN_COUNT));
        }
        if let Some(n) = s.strip_prefix("builtin:") {
            return n
                .parse()
                .map(ObjectSource::Builtin)
                .map_err(|_| format!("`{s}`: expected builtin:<count>, e.g. builtin:2400"));
        }
        if let Some(dir) = s.strip_prefix("dgn2k:") {
            return Ok(ObjectSource::Dgn2k(PathBuf::from(dir)));
        }
        Ok(ObjectSource::Dir(PathBuf::from(s)))
    }
}

/// Catalog settings.
#[derive(Debug, Clone)]
pub struct CatalogOptions {
    /// Stable poses kept per object, most probable first.
    pub max_poses: usize,
    /// Target half-diagonals, metres.
    pub scales: Vec<Real>,
    /// Where every object is written as `<id>.obj` with its convex pieces in `<id>.pieces/`.
    pub objects_dir: PathBuf,
    /// How the meshes become solids.
    pub preparation: Preparation,
}

/// How a mesh becomes the object's solid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preparation {
    /// Remesh an open or non-manifold surface into a solid (else refuse it).
    pub repair: bool,
    /// The convex decomposition.
    pub decomposition: Decomposition,
}

impl Default for Preparation {
    fn default() -> Self {
        Preparation { repair: true, decomposition: Decomposition::default() }
    }
}

impl CatalogOptions {
    /// Defaults: 6 poses, the 12 scales of docs/design.md §3, built-in OBJs under `objects_dir`.
    pub fn new(objects_dir: impl Into<PathBuf>) -> Self {
        CatalogOptions {
            max_poses: 6,
            scales: SCALE_HALF_DIAGONALS.to_vec(),
            objects_dir: objects_dir.into(),
            preparation: Preparation::default(),
        }
    }
}

/// Errors that stop a whole catalog (one bad object never does; it is skipped and reported).
#[derive(Debug, thiserror::Error)]
pub enum CatalogError {
    /// The object source cannot be listed.
    #[error("{path}: cannot read object source: {source}")]
    Source {
        /// Path.
        path: PathBuf,
        /// I/O error.
        source: std::io::Error,
    },
    /// The source holds no usable object file at all.
    #[error("{0}: no .obj, .stl or .ply files found")]
    NoObjects(PathBuf),
    /// The DGN_2k layout is not there.
    #[error("{path}: not a DGN_2k directory ({reason})")]
    Dgn {
        /// Path.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// Writing an output failed.
    #[error("{path}: cannot write: {source}")]
    Write {
        /// Path.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// An object ready for the factory: its surface mesh, its solid (convex pieces), mass properties,
/// hull and stable poses, all of the solid.
#[derive(Debug, Clone)]
pub struct PreparedObject {
    /// Object id.
    pub id: String,
    /// Mesh file (absolute path).
    pub mesh_path: PathBuf,
    /// The checked and repaired surface (closed unless it was remeshed).
    pub mesh: Mesh,
    /// What was repaired.
    pub repairs: Repairs,
    /// The solid the optimizer and the lift test use.
    pub solid: Solid,
    /// Where its pieces came from.
    pub source: PieceSource,
    /// Volume of the solid (mesh units³).
    pub volume: Real,
    /// Centre of mass of the solid (uniform density).
    pub com: Vector3<Real>,
    /// Convex hull.
    pub hull: Hull,
    /// Stable poses, most probable first (already cut to `max_poses`).
    pub poses: Vec<StablePose>,
    /// The solid's volume over the mesh's (`None` for a remeshed surface, which encloses none).
    pub volume_ratio: Option<Real>,
    /// Hausdorff distance between the solid's surface and the mesh (mesh units).
    pub hausdorff: Real,
}

impl PreparedObject {
    /// Checks a closed mesh, decomposes it and finds its stable poses (no remeshing).
    pub fn new(id: &str, mesh_path: PathBuf, mesh: Mesh, max_poses: usize) -> Result<Self, MeshError> {
        let strict = Preparation { repair: false, ..Preparation::default() };
        Self::prepare(id, mesh_path, mesh, None, None, max_poses, &strict)
    }

    /// Loads a mesh file and prepares it as the catalog does (its own convex parts and pieces shipped
    /// beside it used, an open surface remeshed).
    pub fn load(id: &str, path: &Path, max_poses: usize) -> Result<Self, MeshError> {
        Self::load_with(id, path, max_poses, &Preparation::default())
    }

    /// [`PreparedObject::load`] with these preparation settings.
    pub fn load_with(id: &str, path: &Path, max_poses: usize, prep: &Preparation) -> Result<Self, MeshError> {
        let mesh = Mesh::load(path)?;
        let parts = Mesh::load_parts(path)?;
        let given = pieces::given_pieces(path)?;
        Self::prepare(id, absolute(path), mesh, parts, given, max_poses, prep)
    }

    /// The whole preparation: clean the surface; if it is closed, use the given pieces, else its
    /// convex parts, else decompose it; if it is open (and `prep.repair`), use its convex parts or
    /// the given pieces, else remesh and decompose it.
    pub fn prepare(
        id: &str,
        mesh_path: PathBuf,
        raw: Mesh,
        parts: Option<Vec<Mesh>>,
        given: Option<Solid>,
        max_poses: usize,
        prep: &Preparation,
    ) -> Result<Self, MeshError> {
        let (clean, mut repairs) = raw.clean(id)?;
        let mut closed = clean.clone();
        let (mesh, solid, source) = match closed.close(id, &mut repairs) {
            Ok(()) => {
                let (solid, source) = match (given, parts.as_deref().and_then(pieces::from_parts)) {
                    (Some(g), _) => (g, PieceSource::Given),
                    (None, Some(p)) => (p, PieceSource::Parts),
                    (None, None) => pieces::decompose(id, &closed, &prep.decomposition)?,
                };
                (closed, solid, source)
            }
            Err(e) if e.remeshable() && prep.repair => {
                let (lo, hi) = clean.bounds();
                if (hi - lo).min() <= 1e-6 * (hi - lo).norm() {
                    return Err(MeshError::Degenerate {
                        name: id.into(),
                        detail: format!(
                            "a flat open surface of {} triangles bounds no solid, and remeshing cannot make one",
                            clean.faces.len()
                        ),
                    });
                }
                let (_, holes, non_manifold) = clean.openness();
                repairs.remeshed = Some((holes, non_manifold));
                repairs.flipped_faces = 0;
                let (solid, source) = match (parts.as_deref().and_then(pieces::from_parts), given) {
                    (Some(p), _) => (p, PieceSource::Parts),
                    (None, Some(g)) => (g, PieceSource::Given),
                    (None, None) => (
                        pieces::remesh_and_decompose(id, &clean, &prep.decomposition)?,
                        PieceSource::Remeshed,
                    ),
                };
                (clean, solid, source)
            }
            Err(e) => return Err(e),
        };
        let (lo, hi) = mesh.bounds();
        if (hi - lo).max() > 5.0 {
            tracing::info!(
                "{id}: largest extent {:.1} mesh units, likely millimetres; fine, the scale grid rescales every object",
                (hi - lo).max()
            );
        }
        let mp = solid.mass_properties();
        let hull = Hull::of(&solid.union_mesh());
        let poses = stable_poses(&hull, &mp.com, max_poses);
        if poses.is_empty() {
            return Err(MeshError::Degenerate {
                name: id.into(),
                detail: "no stable resting pose found".into(),
            });
        }
        let (ratio, hausdorff) = solid.fidelity(&mesh, 2000);
        let volume_ratio = (repairs.remeshed.is_none() && ratio.is_finite()).then_some(ratio);
        Ok(PreparedObject {
            id: id.into(),
            mesh_path,
            mesh,
            repairs,
            solid,
            source,
            volume: mp.volume,
            com: mp.com,
            hull,
            poses,
            volume_ratio,
            hausdorff,
        })
    }

    /// Writes the surface as `<dir>/<id>.obj` and the pieces as `<dir>/<id>.pieces/`, and points
    /// `mesh_path` at the former.
    /// A source file that is that very file (objects read from the objects folder) is left as it is.
    pub fn write_into(&mut self, dir: &Path) -> std::io::Result<()> {
        let path = absolute(&dir.join(format!("{}.obj", self.id)));
        let same =
            |a: &Path, b: &Path| matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b);
        if !same(&path, &self.mesh_path) {
            let what = format!("{} ({})", self.id, self.mesh_path.display());
            self.mesh.write_obj(&path, &format!("HUGS object {what}"))?;
        }
        self.solid
            .write_pieces(&dir.join(format!("{}.pieces", self.id)), &format!("HUGS object {}", self.id))?;
        self.mesh_path = path;
        Ok(())
    }

    /// The scene row of this object in `rotation` at half-diagonal `half_diagonal`.
    pub fn scene(
        &self,
        pose_index: u32,
        probability: Real,
        rotation: &UnitQuaternion<Real>,
        half_diagonal: Real,
    ) -> SceneRow {
        let posed: Vec<Vector3<Real>> = self.hull.vertices.iter().map(|v| rotation * v).collect();
        let (lo, hi) = crate::mesh::bounds(&posed);
        let factor = half_diagonal / (0.5 * (hi - lo).norm());
        let com = rotation * self.com * factor;
        let position = [-com.x, -com.y, -lo.z * factor];
        let q = rotation.quaternion();
        SceneRow {
            scene_id: scene_id(&self.id, pose_index, half_diagonal),
            object_id: self.id.clone(),
            mesh_path: self.mesh_path.display().to_string(),
            pose_index,
            pose_probability: probability,
            position,
            quaternion: [q.w, q.i, q.j, q.k],
            half_diagonal,
            scale_factor: factor,
            mass: object_mass(half_diagonal, self.volume * factor.powi(3)),
            solid: hugs_schemas::SolidInfo {
                source: self.source.as_str().into(),
                pieces: self.solid.pieces().len() as u32,
                volume_ratio: self.volume_ratio,
                hausdorff_m: Some(self.hausdorff * factor),
            },
        }
    }
}

/// Stable scene id: `<object>/poseNNN/scaleSSS`, SSS the half-diagonal in millimetres.
pub fn scene_id(object: &str, pose: u32, half_diagonal: Real) -> String {
    format!("{object}/pose{pose:03}/scale{:03}", (half_diagonal * 1000.0).round() as i64)
}

/// The scene's object-frame solid: the pieces beside its mesh file (what the catalog wrote), or, for
/// a catalog without them, the mesh prepared as the catalog does now.
pub fn load_scene_solid(scene: &SceneRow) -> Result<Solid, MeshError> {
    let path = Path::new(&scene.mesh_path);
    if let Some(solid) = pieces::given_pieces(path)? {
        return Ok(solid);
    }
    Ok(PreparedObject::load(&scene.object_id, path, 1)?.solid)
}

/// The object-frame `mesh` of `scene` scaled, rotated and translated into the world as the
/// scene says.
pub fn place(scene: &SceneRow, mesh: &Mesh) -> Mesh {
    let [w, x, y, z] = scene.quaternion;
    let rot = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let tr = nalgebra::Vector3::new(scene.position[0], scene.position[1], scene.position[2]);
    let f = scene.scale_factor;
    Mesh { vertices: mesh.vertices.iter().map(|v| rot * (v * f) + tr).collect(), faces: mesh.faces.clone() }
}

/// The object-frame `solid` of `scene` placed in the world as [`place`] places its mesh.
pub fn place_solid(scene: &SceneRow, solid: &Solid) -> Solid {
    let [w, x, y, z] = scene.quaternion;
    let rot = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let tr = nalgebra::Vector3::new(scene.position[0], scene.position[1], scene.position[2]);
    let f = scene.scale_factor;
    solid.map(|v| rot * (v * f) + tr)
}

/// Density rule of docs/design.md §7: d(s) = 700 (s / 0.06)^-2 kg/m³.
pub fn density(half_diagonal: Real) -> Real {
    700.0 * (half_diagonal / 0.06).powi(-2)
}

/// Mass of a solid of `volume` m³ at half-diagonal `s`, capped at 0.5 kg.
pub fn object_mass(half_diagonal: Real, volume: Real) -> Real {
    (density(half_diagonal) * volume).min(0.5)
}

/// An object that was left out of the catalog, and why.
#[derive(Debug, Clone)]
pub struct Skipped {
    /// The object's file (or id, for a built-in object).
    pub object: String,
    /// The problem, as text (without the file's name).
    pub reason: String,
}

/// One object of a catalog.
#[derive(Debug, Clone)]
pub struct ObjectReport {
    /// Object id.
    pub id: String,
    /// Stable poses kept.
    pub poses: usize,
    /// What was repaired in its mesh.
    pub repairs: Repairs,
    /// Where its pieces came from, and how many.
    pub source: PieceSource,
    /// Number of convex pieces.
    pub pieces: usize,
}

impl ObjectReport {
    /// The report of a prepared object with `poses` poses kept.
    pub fn of(obj: &PreparedObject, poses: usize) -> ObjectReport {
        ObjectReport {
            id: obj.id.clone(),
            poses,
            repairs: obj.repairs,
            source: obj.source,
            pieces: obj.solid.pieces().len(),
        }
    }
}

/// The result of a catalog build.
#[derive(Debug, Clone)]
pub struct Catalog {
    /// Scenes in deterministic order (object id, pose, scale).
    pub scenes: Vec<SceneRow>,
    /// Objects that made it, in catalog order.
    pub objects: Vec<ObjectReport>,
    /// Objects left out.
    pub skipped: Vec<Skipped>,
    /// Files of the source that are not meshes (nor a mesh's material or texture), ignored.
    pub ignored: Vec<PathBuf>,
}

enum Input {
    Built(String, Mesh),
    File(String, PathBuf),
    Dgn(DgnObject),
}

/// `e` as a skip of `object` (a file or built-in id), without repeating the names the error starts
/// with.
fn skip(object: &str, id: &str, e: MeshError) -> Skipped {
    let text = e.to_string();
    let mut reason = text.as_str();
    for name in [object, id] {
        reason = reason.strip_prefix(name).and_then(|r| r.strip_prefix(": ")).unwrap_or(reason);
    }
    Skipped { object: object.to_string(), reason: reason.to_string() }
}

/// Builds the catalog of a source. One bad object is skipped and reported, never fatal.
pub fn build_catalog(source: &ObjectSource, opts: &CatalogOptions) -> Result<Catalog, CatalogError> {
    let (inputs, ignored) = list_inputs(source, opts)?;
    std::fs::create_dir_all(&opts.objects_dir)
        .map_err(|source| CatalogError::Write { path: opts.objects_dir.clone(), source })?;
    let results: Vec<Result<(ObjectReport, Vec<SceneRow>), Skipped>> = inputs
        .into_par_iter()
        .map(|input| {
            let (name, mut obj) = match input {
                Input::Built(id, mesh) => {
                    let path = opts.objects_dir.join(format!("{id}.obj"));
                    let obj = PreparedObject::prepare(
                        &id,
                        path,
                        mesh,
                        None,
                        None,
                        opts.max_poses,
                        &opts.preparation,
                    )
                    .map_err(|e| skip(&id, &id, e))?;
                    (id, obj)
                }
                Input::File(id, path) => {
                    let name = path.display().to_string();
                    let obj = PreparedObject::load_with(&id, &path, opts.max_poses, &opts.preparation)
                        .map_err(|e| skip(&name, &id, e))?;
                    (name, obj)
                }
                Input::Dgn(d) => {
                    let id = d.id.clone();
                    return dgn::scenes(d, opts).map_err(|reason| Skipped { object: id, reason });
                }
            };
            obj.write_into(&opts.objects_dir).map_err(|e| Skipped {
                object: name.clone(),
                reason: format!("cannot write it into {}: {e}", opts.objects_dir.display()),
            })?;
            let poses: Vec<_> =
                obj.poses.iter().enumerate().map(|(i, p)| (i as u32, p.probability, p.rotation)).collect();
            Ok((ObjectReport::of(&obj, poses.len()), scenes_of(&obj, &poses, opts)))
        })
        .collect();
    let mut catalog = Catalog { scenes: Vec::new(), objects: Vec::new(), skipped: Vec::new(), ignored };
    for r in results {
        match r {
            Ok((report, scenes)) => {
                catalog.objects.push(report);
                catalog.scenes.extend(scenes);
            }
            Err(s) => catalog.skipped.push(s),
        }
    }
    Ok(catalog)
}

pub(crate) fn scenes_of(
    obj: &PreparedObject,
    poses: &[(u32, Real, UnitQuaternion<Real>)],
    opts: &CatalogOptions,
) -> Vec<SceneRow> {
    let mut out = Vec::with_capacity(poses.len() * opts.scales.len());
    for (index, prob, rot) in poses {
        for &s in &opts.scales {
            out.push(obj.scene(*index, *prob, rot, s));
        }
    }
    out
}

fn list_inputs(
    source: &ObjectSource,
    _opts: &CatalogOptions,
) -> Result<(Vec<Input>, Vec<PathBuf>), CatalogError> {
    match source {
        ObjectSource::Builtin(n) => {
            Ok((builtin_objects_n(*n).into_iter().map(|o| Input::Built(o.id, o.mesh)).collect(), Vec::new()))
        }
        ObjectSource::Dir(dir) => {
            let (mut files, mut ignored) = (Vec::new(), Vec::new());
            walk(dir, &mut files, &mut ignored)
                .map_err(|source| CatalogError::Source { path: dir.clone(), source })?;
            files.sort();
            ignored.sort();
            if files.is_empty() {
                return Err(CatalogError::NoObjects(dir.clone()));
            }
            let mut ids = std::collections::HashSet::new();
            let inputs = files
                .into_iter()
                .map(|f| {
                    let rel = f.strip_prefix(dir).unwrap_or(&f).with_extension("");
                    let mut id = sanitize(&rel.to_string_lossy());
                    if !ids.insert(id.clone()) {
                        id = format!(
                            "{id}_{}",
                            f.extension().map(|e| e.to_string_lossy().to_string()).unwrap_or_default()
                        );
                        ids.insert(id.clone());
                    }
                    Input::File(id, f)
                })
                .collect();
            Ok((inputs, ignored))
        }
        ObjectSource::Dgn2k(dir) => Ok((dgn::list(dir)?.into_iter().map(Input::Dgn).collect(), Vec::new())),
    }
}

/// Mesh files go to `out`; other files to `ignored`, but for a mesh's companions (materials,
/// textures) and the pieces folders this catalog writes.
fn walk(dir: &Path, out: &mut Vec<PathBuf>, ignored: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let p = entry?.path();
        let ext = p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
        if p.is_dir() {
            if ext.as_deref() != Some("pieces") {
                walk(&p, out, ignored)?;
            }
        } else if matches!(ext.as_deref(), Some("obj" | "stl" | "ply")) {
            out.push(p);
        } else if !matches!(ext.as_deref(), Some("mtl" | "png" | "jpg" | "jpeg" | "tga" | "bmp")) {
            ignored.push(p);
        }
    }
    Ok(())
}

/// Object ids keep letters, digits, `-`, `_` and `.`; anything else (path separators too) becomes `_`.
pub fn sanitize(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect()
}

pub(crate) fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}
