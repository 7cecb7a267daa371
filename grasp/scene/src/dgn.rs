//! Import of the DGN_2k layout (BODex's processed DexGraspNet objects):
//!
//! ```text
//! <DIR>/processed_data/<obj>/info/simplified.json        scale, obb, gravity_center, mass, density
//! <DIR>/processed_data/<obj>/mesh/simplified.obj         the object mesh (else the convex pieces)
//! <DIR>/processed_data/<obj>/urdf/meshes/convex_piece_*.obj
//! <DIR>/scene_cfg/<obj>/tabletop_ur10e/scaleSSS_poseNNN_K.npy   np.save'd dicts: scene.<obj>.pose
//! ```
//!
//! The scene files' poses (their rotations) become the object's poses; each is re-seated on the
//! table and crossed with the catalog's scales. Without scene files, stable poses are computed.

use std::path::{Path, PathBuf};

use nalgebra::{Quaternion, UnitQuaternion};
use serde_pickle::Value;

use crate::npy::{floats, get, npy_pickle, unwrap_object_array};

use crate::catalog::{
    CatalogError, CatalogOptions, ObjectReport, PreparedObject, absolute, sanitize, scenes_of,
};
use crate::{Mesh, Real};
use hugs_schemas::SceneRow;

/// One object directory of a DGN_2k tree.
#[derive(Debug, Clone)]
pub struct DgnObject {
    /// Object id (the directory name, sanitized).
    pub id: String,
    /// `processed_data/<obj>`.
    pub dir: PathBuf,
    /// Scene files of the object, sorted.
    pub scene_files: Vec<PathBuf>,
}

/// Lists the objects of a DGN_2k tree.
pub fn list(root: &Path) -> Result<Vec<DgnObject>, CatalogError> {
    let processed = root.join("processed_data");
    let entries = std::fs::read_dir(&processed).map_err(|e| CatalogError::Dgn {
        path: root.to_path_buf(),
        reason: format!("cannot list {}: {e}", processed.display()),
    })?;
    let mut dirs: Vec<PathBuf> =
        entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect();
    dirs.sort();
    if dirs.is_empty() {
        return Err(CatalogError::Dgn {
            path: root.to_path_buf(),
            reason: "processed_data/ has no object folders".into(),
        });
    }
    Ok(dirs
        .into_iter()
        .map(|dir| {
            let name = dir.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
            let cfg = root.join("scene_cfg").join(&name).join("tabletop_ur10e");
            let mut scene_files: Vec<PathBuf> = std::fs::read_dir(&cfg)
                .map(|rd| {
                    rd.filter_map(|e| e.ok().map(|e| e.path()))
                        .filter(|p| p.extension().is_some_and(|e| e == "npy"))
                        .collect()
                })
                .unwrap_or_default();
            scene_files.sort();
            DgnObject { id: sanitize(&name), dir, scene_files }
        })
        .collect())
}

/// Builds the scenes of one DGN_2k object; the error text names the file and the problem.
pub fn scenes(obj: DgnObject, opts: &CatalogOptions) -> Result<(ObjectReport, Vec<SceneRow>), String> {
    check_info(&obj.dir.join("info").join("simplified.json"))?;
    let simplified = obj.dir.join("mesh").join("simplified.obj");
    let prepared = if simplified.is_file() {
        PreparedObject::load(&obj.id, &simplified, usize::MAX).map_err(|e| e.to_string())?
    } else {
        // Union of the convex pieces (each closed), written out so later stages load the same mesh.
        let pieces_dir = obj.dir.join("urdf").join("meshes");
        let mut pieces: Vec<PathBuf> = std::fs::read_dir(&pieces_dir)
            .map_err(|e| {
                format!("{}: no mesh/simplified.obj and cannot list convex pieces: {e}", pieces_dir.display())
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("convex_piece_")))
            .collect();
        pieces.sort();
        if pieces.is_empty() {
            return Err(format!("{}: no mesh/simplified.obj and no convex_piece_*.obj", obj.dir.display()));
        }
        let mut mesh = Mesh { vertices: Vec::new(), faces: Vec::new() };
        for p in &pieces {
            let m = Mesh::load(p).map_err(|e| e.to_string())?;
            let base = mesh.vertices.len() as u32;
            mesh.vertices.extend(m.vertices);
            mesh.faces.extend(m.faces.iter().map(|f| [f[0] + base, f[1] + base, f[2] + base]));
        }
        std::fs::create_dir_all(&opts.objects_dir)
            .map_err(|e| format!("{}: {e}", opts.objects_dir.display()))?;
        let path = absolute(&opts.objects_dir.join(format!("{}.obj", obj.id)));
        mesh.write_obj(&path, &format!("union of the convex pieces of {}", obj.dir.display()))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        // The pieces themselves next to it, where the lift test looks for them.
        let pieces_out = opts.objects_dir.join(format!("{}.pieces", obj.id));
        std::fs::create_dir_all(&pieces_out).map_err(|e| format!("{}: {e}", pieces_out.display()))?;
        for p in &pieces {
            let name = p.file_name().map(|n| n.to_os_string()).unwrap_or_default();
            std::fs::copy(p, pieces_out.join(&name)).map_err(|e| format!("{}: {e}", p.display()))?;
        }
        let given = crate::pieces::given_pieces(&path).map_err(|e| e.to_string())?;
        PreparedObject::prepare(&obj.id, path, mesh, None, given, usize::MAX, &opts.preparation)
            .map_err(|e| e.to_string())?
    };

    let mut poses: Vec<(u32, Real, UnitQuaternion<Real>)> = Vec::new();
    for file in &obj.scene_files {
        let index = pose_index(file)?;
        if poses.iter().any(|(i, _, _)| *i == index) {
            continue;
        }
        let rot = read_scene_rotation(file, &obj.id)?;
        // Probability: that of the stable facet this rotation puts down, if any.
        let prob = prepared.poses.iter().find(|p| (rot * p.normal).z < -0.999).map_or(0.0, |p| p.probability);
        poses.push((index, prob, rot));
    }
    if poses.is_empty() {
        poses =
            prepared.poses.iter().enumerate().map(|(i, p)| (i as u32, p.probability, p.rotation)).collect();
    }
    poses.sort_by_key(|p| p.0);
    poses.truncate(opts.max_poses);
    Ok((ObjectReport::of(&prepared, poses.len()), scenes_of(&prepared, &poses, opts)))
}

fn check_info(path: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: invalid JSON: {e}", path.display()))?;
    for key in ["scale", "gravity_center", "mass", "density"] {
        if v.get(key).is_none() {
            return Err(format!("{}: missing key `{key}`", path.display()));
        }
    }
    Ok(())
}

fn pose_index(file: &Path) -> Result<u32, String> {
    let name = file.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    name.split('_').find_map(|part| part.strip_prefix("pose").and_then(|n| n.parse().ok())).ok_or_else(|| {
        format!("{}: file name lacks poseNNN (expected scaleSSS_poseNNN_K.npy)", file.display())
    })
}

/// Reads `scene.<obj>.pose` = [x y z qw qx qy qz] from an `np.save`d dict and returns its rotation.
pub(crate) fn read_scene_rotation(file: &Path, object: &str) -> Result<UnitQuaternion<Real>, String> {
    let err = |m: String| format!("{}: {m}", file.display());
    let bytes = std::fs::read(file).map_err(|e| err(e.to_string()))?;
    let value = npy_pickle(&bytes).map_err(err)?;
    let dict = unwrap_object_array(value);
    let Value::Dict(top) = dict else { return Err(err("not a pickled dict".into())) };
    let scene = get(&top, "scene").ok_or_else(|| err("no `scene` key".into()))?;
    let Value::Dict(entries) = scene else { return Err(err("`scene` is not a dict".into())) };
    let entry = get(entries, object)
        .or_else(|| entries.values().find(|v| matches!(v, Value::Dict(d) if get(d, "pose").is_some())))
        .ok_or_else(|| err(format!("`scene` has no entry for `{object}` with a pose")))?;
    let Value::Dict(entry) = entry else { return Err(err("scene entry is not a dict".into())) };
    let pose = get(entry, "pose").ok_or_else(|| err("scene entry lacks `pose`".into()))?;
    let p = floats(pose).ok_or_else(|| err("`pose` is not a float array".into()))?;
    if p.len() != 7 || p.iter().any(|x| !x.is_finite()) {
        return Err(err(format!("`pose` must be 7 finite numbers [x y z qw qx qy qz], got {p:?}")));
    }
    let q = Quaternion::new(p[3], p[4], p[5], p[6]);
    if q.norm() < 1e-9 {
        return Err(err("`pose` quaternion is zero".into()));
    }
    Ok(UnitQuaternion::from_quaternion(q))
}
