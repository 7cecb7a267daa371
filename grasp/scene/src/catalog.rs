//! The scene catalog: objects × stable poses × scales, resting on the table, as Parquet.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use hugs_schemas::{SCALE_HALF_DIAGONALS, SceneRow};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;

use crate::dgn::{self, DgnObject};
use crate::poses::{Hull, StablePose, stable_poses};
use crate::procedural::{DEFAULT_BUILTIN_COUNT, builtin_objects_n};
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
    /// Where built-in objects are written as OBJ files.
    pub objects_dir: PathBuf,
}

impl CatalogOptions {
    /// Defaults: 6 poses, the 12 scales of docs/design.md §3, built-in OBJs under `objects_dir`.
    pub fn new(objects_dir: impl Into<PathBuf>) -> Self {
        CatalogOptions {
            max_poses: 6,
            scales: SCALE_HALF_DIAGONALS.to_vec(),
            objects_dir: objects_dir.into(),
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

/// An object ready for the factory: checked mesh, mass properties, hull, stable poses.
#[derive(Debug, Clone)]
pub struct PreparedObject {
    /// Object id.
    pub id: String,
    /// Mesh file (absolute path).
    pub mesh_path: PathBuf,
    /// The checked and repaired mesh.
    pub mesh: Mesh,
    /// What was repaired.
    pub repairs: Repairs,
    /// Enclosed volume (mesh units³).
    pub volume: Real,
    /// Centre of mass (uniform density).
    pub com: Vector3<Real>,
    /// Convex hull.
    pub hull: Hull,
    /// Stable poses, most probable first (already cut to `max_poses`).
    pub poses: Vec<StablePose>,
}

impl PreparedObject {
    /// Checks a mesh and finds its stable poses.
    pub fn new(id: &str, mesh_path: PathBuf, mesh: Mesh, max_poses: usize) -> Result<Self, MeshError> {
        let (mesh, repairs) = mesh.prepare(id)?;
        let mp = mesh.mass_properties();
        let hull = Hull::of(&mesh);
        let poses = stable_poses(&hull, &mp.com, max_poses);
        if poses.is_empty() {
            return Err(MeshError::Degenerate {
                name: id.into(),
                detail: "no stable resting pose found".into(),
            });
        }
        Ok(PreparedObject {
            id: id.into(),
            mesh_path,
            mesh,
            repairs,
            volume: mp.volume,
            com: mp.com,
            hull,
            poses,
        })
    }

    /// Loads a mesh file and prepares it; the same call later stages use, so they see the same mesh.
    pub fn load(id: &str, path: &Path, max_poses: usize) -> Result<Self, MeshError> {
        let mesh = Mesh::load(path)?;
        PreparedObject::new(id, absolute(path), mesh, max_poses)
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
        }
    }
}

/// Stable scene id: `<object>/poseNNN/scaleSSS`, SSS the half-diagonal in millimetres.
pub fn scene_id(object: &str, pose: u32, half_diagonal: Real) -> String {
    format!("{object}/pose{pose:03}/scale{:03}", (half_diagonal * 1000.0).round() as i64)
}

/// The scene's object-frame mesh, loaded from its file and checked as the catalog did.
pub fn load_scene_mesh(scene: &SceneRow) -> Result<Mesh, MeshError> {
    Ok(Mesh::load(Path::new(&scene.mesh_path))?.prepare(&scene.object_id)?.0)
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
    /// Object id or file.
    pub object: String,
    /// The error, as text.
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
}

enum Input {
    Built(String, Mesh),
    File(String, PathBuf),
    Dgn(DgnObject),
}

fn skip(object: &str, e: MeshError) -> Skipped {
    Skipped { object: object.to_string(), reason: e.to_string() }
}

/// Builds the catalog of a source. One bad object is skipped and reported, never fatal.
pub fn build_catalog(source: &ObjectSource, opts: &CatalogOptions) -> Result<Catalog, CatalogError> {
    let inputs = list_inputs(source, opts)?;
    let results: Vec<Result<(ObjectReport, Vec<SceneRow>), Skipped>> = inputs
        .into_par_iter()
        .map(|input| {
            let obj = match input {
                Input::Built(id, mesh) => {
                    let path = absolute(&opts.objects_dir.join(format!("{id}.obj")));
                    mesh.write_obj(&path, &format!("HUGS built-in object {id}")).map_err(|e| Skipped {
                        object: id.clone(),
                        reason: format!("{}: cannot write: {e}", path.display()),
                    })?;
                    PreparedObject::new(&id, path, mesh, opts.max_poses).map_err(|e| skip(&id, e))?
                }
                Input::File(id, path) => {
                    PreparedObject::load(&id, &path, opts.max_poses).map_err(|e| skip(&id, e))?
                }
                Input::Dgn(d) => {
                    let id = d.id.clone();
                    return dgn::scenes(d, opts).map_err(|reason| Skipped { object: id, reason });
                }
            };
            let poses: Vec<_> =
                obj.poses.iter().enumerate().map(|(i, p)| (i as u32, p.probability, p.rotation)).collect();
            let report = ObjectReport { id: obj.id.clone(), poses: poses.len(), repairs: obj.repairs };
            Ok((report, scenes_of(&obj, &poses, opts)))
        })
        .collect();
    let mut catalog = Catalog { scenes: Vec::new(), objects: Vec::new(), skipped: Vec::new() };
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

fn list_inputs(source: &ObjectSource, opts: &CatalogOptions) -> Result<Vec<Input>, CatalogError> {
    match source {
        ObjectSource::Builtin(n) => {
            std::fs::create_dir_all(&opts.objects_dir)
                .map_err(|source| CatalogError::Write { path: opts.objects_dir.clone(), source })?;
            Ok(builtin_objects_n(*n).into_iter().map(|o| Input::Built(o.id, o.mesh)).collect())
        }
        ObjectSource::Dir(dir) => {
            let mut files = Vec::new();
            walk(dir, &mut files).map_err(|source| CatalogError::Source { path: dir.clone(), source })?;
            files.sort();
            if files.is_empty() {
                return Err(CatalogError::NoObjects(dir.clone()));
            }
            let mut ids = std::collections::HashSet::new();
            Ok(files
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
                .collect())
        }
        ObjectSource::Dgn2k(dir) => Ok(dgn::list(dir)?.into_iter().map(Input::Dgn).collect()),
    }
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let p = entry?.path();
        if p.is_dir() {
            walk(&p, out)?;
        } else if matches!(
            p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref(),
            Some("obj" | "stl" | "ply")
        ) {
            out.push(p);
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
