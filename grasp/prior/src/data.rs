//! Demonstrations the learned prior trains on: posed objects (a centred point cloud and the
//! empirical mode distribution of their grasps) and grasps (a contact mode and a 24-d index-MCP
//! wrist pose), from HUGS-Human files ([`load_hugs_human`]) or from a factory run (built by the
//! `hugs` tool from validated grasps); the object split; the training augmentation.
//!
//! Frames and units: each posed object's cloud is centred on its centroid in the tabletop frame
//! (z up) and given in *human* metres: a robot run's cloud and wrist positions are divided by the
//! hand's human-to-robot scale ratio. Wrist poses are index-MCP frames relative to that centroid.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use hugs_schemas::{ContactMode, Real};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::PriorError;
use crate::net::POSE_DIM;

/// Translation of the placeholder left hand of one-hand grasps (docs/design.md §5).
pub const LEFT_PLACEHOLDER: [f32; 3] = [0.0, 0.0, -0.5];

/// One posed object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PosedObject {
    /// `<object>` or `<object>/<pose>`; unique in the dataset.
    pub id: String,
    /// The object this is a pose (or mirror image) of: the unit of the train/test split.
    pub object: String,
    /// Half-diagonal of the posed object's bounding box (human metres).
    pub half_diagonal: f32,
    /// The centred cloud (human metres).
    pub points: Vec<[f32; 3]>,
    /// The centroid the cloud and the grasps are relative to, in the source's frame.
    pub centroid: [f32; 3],
    /// Empirical mode distribution of this posed object's grasps, in [`ContactMode::ALL`] order;
    /// `None` for mirror images (their grasps are counted on the original).
    pub modes: Option<[f32; 5]>,
}

/// One demonstrated grasp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspSample {
    /// Index into [`Dataset::objects`].
    pub object: usize,
    /// Its contact mode.
    pub mode: ContactMode,
    /// [R_r (9, row-major), p_r (3), R_l (9), p_l (3)], index-MCP frames relative to the centroid.
    pub pose: [f32; POSE_DIM],
}

/// A demonstration set.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// Where it came from (`hugs-human:<dir>`, `run:<dir>`, a test).
    pub source: String,
    /// Posed objects.
    pub objects: Vec<PosedObject>,
    /// Grasps.
    pub grasps: Vec<GraspSample>,
}

impl Dataset {
    /// SHA-256 of the contents (recorded with a trained prior).
    pub fn hash(&self) -> String {
        let mut h = Sha256::new();
        for o in &self.objects {
            h.update(o.id.as_bytes());
            h.update(o.half_diagonal.to_le_bytes());
            for p in &o.points {
                p.iter().for_each(|v| h.update(v.to_le_bytes()));
            }
            if let Some(m) = o.modes {
                m.iter().for_each(|v| h.update(v.to_le_bytes()));
            }
        }
        for g in &self.grasps {
            h.update((g.object as u64).to_le_bytes());
            h.update([g.mode.id()]);
            g.pose.iter().for_each(|v| h.update(v.to_le_bytes()));
        }
        format!("{:x}", h.finalize())
    }

    /// The distinct objects (split units), sorted.
    pub fn object_names(&self) -> Vec<String> {
        self.objects.iter().map(|o| o.object.clone()).collect::<BTreeSet<_>>().into_iter().collect()
    }

    /// The part of the set whose objects are (`keep` = true) or are not in `names`.
    pub fn subset(&self, names: &BTreeSet<String>, keep: bool) -> Dataset {
        let mut map = vec![usize::MAX; self.objects.len()];
        let mut objects = Vec::new();
        for (i, o) in self.objects.iter().enumerate() {
            if names.contains(&o.object) == keep {
                map[i] = objects.len();
                objects.push(o.clone());
            }
        }
        let grasps = self
            .grasps
            .iter()
            .filter(|g| map[g.object] != usize::MAX)
            .map(|g| GraspSample { object: map[g.object], ..g.clone() })
            .collect();
        Dataset { source: self.source.clone(), objects, grasps }
    }

    /// Posed objects with a mode label.
    pub fn labelled(&self) -> impl Iterator<Item = (usize, &PosedObject, [f32; 5])> {
        self.objects.iter().enumerate().filter_map(|(i, o)| o.modes.map(|m| (i, o, m)))
    }

    /// Fills every labelled object's mode distribution from its grasps (and those of its mirror
    /// image, `<id>#mirror`), and drops objects without grasps.
    pub fn finish(mut self) -> Dataset {
        let index: BTreeMap<String, usize> =
            self.objects.iter().enumerate().map(|(i, o)| (o.id.clone(), i)).collect();
        let mut counts = vec![[0f32; 5]; self.objects.len()];
        for g in &self.grasps {
            let id = &self.objects[g.object].id;
            let target = id.strip_suffix("#mirror").and_then(|b| index.get(b).copied()).unwrap_or(g.object);
            counts[target][g.mode as usize] += 1.0;
        }
        for (o, c) in self.objects.iter_mut().zip(&counts) {
            let n: f32 = c.iter().sum();
            o.modes = if o.id.ends_with("#mirror") || n == 0.0 { None } else { Some(c.map(|x| x / n)) };
        }
        let used: BTreeSet<usize> = self.grasps.iter().map(|g| g.object).collect();
        let keep: BTreeSet<usize> = (0..self.objects.len())
            .filter(|i| used.contains(i) || self.objects[*i].modes.is_some())
            .collect();
        let names: BTreeSet<String> = keep.iter().map(|&i| self.objects[i].id.clone()).collect();
        let mut map = vec![usize::MAX; self.objects.len()];
        let mut objects = Vec::new();
        for (i, o) in self.objects.into_iter().enumerate() {
            if names.contains(&o.id) {
                map[i] = objects.len();
                objects.push(o);
            }
        }
        self.grasps.iter_mut().for_each(|g| g.object = map[g.object]);
        Dataset { source: self.source, objects, grasps: self.grasps }
    }
}

/// The object ids a file lists, one a line (`#` starts a comment; blank lines are skipped).
pub fn read_object_list(path: &Path) -> std::io::Result<BTreeSet<String>> {
    Ok(std::fs::read_to_string(path)?
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim().to_string())
        .filter(|l| !l.is_empty())
        .collect())
}

/// Which objects are held out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Split {
    /// 20 % of the objects, drawn with this seed.
    Seed(u64),
    /// The objects listed in a file (one id a line; `#` comments).
    File(PathBuf),
}

impl Split {
    /// Parses `seed:<n>`, a bare number, or a file path.
    pub fn parse(s: &str) -> Split {
        let t = s.strip_prefix("seed:").unwrap_or(s);
        match t.parse::<u64>() {
            Ok(n) => Split::Seed(n),
            Err(_) => Split::File(PathBuf::from(s)),
        }
    }

    /// The held-out object names of `names` (sorted input): the listed ones, or 20 % (at least
    /// one when there are two or more) in the seed's order.
    pub fn test_objects(&self, names: &[String]) -> Result<BTreeSet<String>, PriorError> {
        match self {
            Split::Seed(seed) => {
                let mut order: Vec<(u64, &String)> = names
                    .iter()
                    .map(|n| {
                        let mut h = Sha256::new();
                        h.update(seed.to_le_bytes());
                        h.update(n.as_bytes());
                        let d = h.finalize();
                        (u64::from_le_bytes(d[..8].try_into().unwrap_or([0; 8])), n)
                    })
                    .collect();
                order.sort();
                let k =
                    if names.len() >= 2 { ((names.len() as f64 * 0.2).round() as usize).max(1) } else { 0 };
                Ok(order.into_iter().take(k).map(|(_, n)| n.clone()).collect())
            }
            Split::File(path) => {
                let listed = read_object_list(path).map_err(|e| PriorError::Parse {
                    path: path.display().to_string(),
                    message: e.to_string(),
                })?;
                if let Some(unknown) = listed.iter().find(|n| !names.contains(n)) {
                    return Err(PriorError::Parse {
                        path: path.display().to_string(),
                        message: format!("object `{unknown}` is not in the data"),
                    });
                }
                Ok(listed)
            }
        }
    }

    /// The split as text (`seed:<n>` or the path).
    pub fn describe(&self) -> String {
        match self {
            Split::Seed(s) => format!("seed:{s}"),
            Split::File(p) => p.display().to_string(),
        }
    }
}

/// Packs hand poses into the 24-d vector; `left` = `None` writes the placeholder.
pub fn pack_pose(
    right: (&Matrix3<Real>, &Vector3<Real>),
    left: Option<(&Matrix3<Real>, &Vector3<Real>)>,
) -> [f32; POSE_DIM] {
    let mut v = [0f32; POSE_DIM];
    let put = |v: &mut [f32], r: &Matrix3<Real>, p: &Vector3<Real>| {
        for i in 0..3 {
            for j in 0..3 {
                v[3 * i + j] = r[(i, j)] as f32;
            }
            v[9 + i] = p[i] as f32;
        }
    };
    put(&mut v[..12], right.0, right.1);
    match left {
        Some((r, p)) => put(&mut v[12..], r, p),
        None => put(&mut v[12..], &Matrix3::identity(), &Vector3::from(LEFT_PLACEHOLDER.map(Real::from))),
    }
    v
}

/// Unpacks hand `h` (0 right, 1 left) of a 24-d pose: the nearest rotation to its 9 entries, and
/// its translation.
pub fn unpack_hand(v: &[f32; POSE_DIM], h: usize) -> (UnitQuaternion<Real>, Vector3<Real>) {
    let o = 12 * h;
    let m = Matrix3::from_fn(|i, j| Real::from(v[o + 3 * i + j]));
    let rot = nearest_rotation(&m);
    (rot, Vector3::new(Real::from(v[o + 9]), Real::from(v[o + 10]), Real::from(v[o + 11])))
}

/// The rotation nearest to `m` (Frobenius), by SVD with the determinant fixed.
pub fn nearest_rotation(m: &Matrix3<Real>) -> UnitQuaternion<Real> {
    let svd = m.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return UnitQuaternion::identity() };
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(u * d * vt))
}

/// Augmentation settings (docs/design.md §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Augment {
    /// Random rotation about z.
    pub z_rotation: bool,
    /// Largest x/y tilt, degrees.
    pub tilt_deg: f32,
    /// Uniform scale range.
    pub scale: [f32; 2],
    /// Point noise standard deviation, metres (clipped at 3σ).
    pub noise_m: f32,
    /// Share of points dropped (replaced by copies of kept points).
    pub dropout: f32,
}

impl Default for Augment {
    fn default() -> Self {
        Augment { z_rotation: true, tilt_deg: 3.0, scale: [0.9, 1.1], noise_m: 0.001, dropout: 0.1 }
    }
}

impl Augment {
    /// No augmentation.
    pub fn none() -> Augment {
        Augment { z_rotation: false, tilt_deg: 0.0, scale: [1.0, 1.0], noise_m: 0.0, dropout: 0.0 }
    }

    /// One random similarity (rotation, scale) for an object and its grasps.
    pub fn draw(&self, rng: &mut ChaCha8Rng) -> (Matrix3<f32>, f32) {
        let yaw = if self.z_rotation { rng.random_range(0.0..std::f32::consts::TAU) } else { 0.0 };
        let t = self.tilt_deg.to_radians();
        let (ax, ay) =
            if t > 0.0 { (rng.random_range(-t..=t), rng.random_range(-t..=t)) } else { (0.0, 0.0) };
        let r = Rotation3::from_euler_angles(ax, ay, yaw).into_inner();
        let s = if self.scale[1] > self.scale[0] {
            rng.random_range(self.scale[0]..self.scale[1])
        } else {
            self.scale[0]
        };
        (r, s)
    }

    /// Writes `n` augmented points of `points` under (`r`, `s`) into `out`.
    pub fn cloud(
        &self,
        points: &[[f32; 3]],
        r: &Matrix3<f32>,
        s: f32,
        rng: &mut ChaCha8Rng,
        out: &mut Vec<f32>,
    ) {
        let n = points.len();
        for i in 0..n {
            let src = if self.dropout > 0.0 && rng.random::<f32>() < self.dropout {
                points[rng.random_range(0..n)]
            } else {
                points[i]
            };
            let p = r * Vector3::from(src) * s;
            for k in 0..3 {
                let noise = if self.noise_m > 0.0 {
                    (gauss(rng) as f32).clamp(-3.0, 3.0) * self.noise_m
                } else {
                    0.0
                };
                out.push(p[k] + noise);
            }
        }
    }

    /// The pose of a grasp under (`r`, `s`); a placeholder left hand stays where it is.
    pub fn pose(pose: &[f32; POSE_DIM], r: &Matrix3<f32>, s: f32, bimanual: bool) -> [f32; POSE_DIM] {
        let mut out = *pose;
        for h in 0..if bimanual { 2 } else { 1 } {
            let o = 12 * h;
            let m = Matrix3::from_fn(|i, j| pose[o + 3 * i + j]);
            let p = Vector3::new(pose[o + 9], pose[o + 10], pose[o + 11]);
            let (m, p) = (r * m, r * p * s);
            for i in 0..3 {
                for j in 0..3 {
                    out[o + 3 * i + j] = m[(i, j)];
                }
                out[o + 9 + i] = p[i];
            }
        }
        out
    }
}

/// A standard normal deviate (Box–Muller).
pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The mode of a human grasp from its fingers in contact (docs/design.md §5): one hand with ≤ 2
/// contacts → Single-Two, 3 → Single-Three, 4–5 → Single-Full; two hands → Both-Full if either
/// has more than 3, else Both-Three. `None` when no finger touches.
pub fn mode_from_contacts(right: usize, left: usize) -> Option<ContactMode> {
    match (right, left) {
        (0, 0) => None,
        (n, 0) | (0, n) => Some(match n {
            1 | 2 => ContactMode::SingleTwo,
            3 => ContactMode::SingleThree,
            _ => ContactMode::SingleFull,
        }),
        (a, b) => Some(if a > 3 || b > 3 { ContactMode::BothFull } else { ContactMode::BothThree }),
    }
}

/// MANO's mean-shape joint positions (right hand, metres, in MANO's frame): the wrist (root)
/// and the index MCP (`index1`). MANO rotates about the wrist joint, so the index MCP of a grasp
/// with global translation `trans` and root rotation `R` is `trans + J_w + R (J_i − J_w)`. Used
/// when a file lacks `index_mcp_pos`; the left hand's template is the mirror image (x negated).
pub const MANO_WRIST: [Real; 3] = [0.095_669_94, 0.006_383_43, 0.006_186_31];
/// See [`MANO_WRIST`].
pub const MANO_INDEX_MCP: [Real; 3] = [0.007_572_68, 0.001_183_07, 0.026_874_40];

/// One hand of a HUGS-Human record.
#[derive(Debug, Clone, PartialEq)]
pub struct HumanHand {
    /// Fingers in contact (thumb, index, middle, ring, little).
    pub contacts: [bool; 5],
    /// Index-MCP position in the file's frame.
    pub index_mcp: Vector3<Real>,
    /// Wrist (root) rotation.
    pub rotation: Matrix3<Real>,
}

/// One HUGS-Human record: the object pose and the right and left hands.
pub type HumanRecord = (nalgebra::Isometry3<Real>, Option<HumanHand>, Option<HumanHand>);

/// Reads one `np.save`d HUGS-Human record: the object pose (identity when absent) and its hands.
pub(crate) fn read_human_record(path: &Path) -> Result<HumanRecord, String> {
    use hugs_scene::npy::{floats, get, npy_pickle, unwrap_object_array};
    use serde_pickle::Value;
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    let value = unwrap_object_array(npy_pickle(&bytes)?);
    let Value::Dict(top) = value else { return Err("not a pickled dict".into()) };
    let pose = match get(&top, "obj_pose") {
        None | Some(Value::None) => nalgebra::Isometry3::identity(),
        Some(v) => {
            let p = floats(v).ok_or("`obj_pose` is not a number array")?;
            match p.len() {
                7 => hugs_hand::pose_from_xyzq(&std::array::from_fn(|i| p[i])),
                16 => {
                    let m = Matrix3::from_fn(|i, j| p[4 * i + j]);
                    nalgebra::Isometry3::from_parts(
                        nalgebra::Translation3::new(p[3], p[7], p[11]),
                        nearest_rotation(&m),
                    )
                }
                n => {
                    return Err(format!(
                        "`obj_pose` has {n} numbers (expected 7 [x y z qw qx qy qz] or a 4×4 matrix)"
                    ));
                }
            }
        }
    };
    let hands = get(&top, "hand").ok_or("no `hand` key")?;
    let Value::Dict(hands) = hands else { return Err("`hand` is not a dict".into()) };
    let mut out = [None, None];
    for (k, side) in ["right", "left"].iter().enumerate() {
        let Some(Value::Dict(h)) = get(hands, side) else { continue };
        let num = |key: &str, n: usize| -> Result<Vec<Real>, String> {
            let v = get(h, key).ok_or_else(|| format!("hand.{side} lacks `{key}`"))?;
            let x = floats(v).ok_or_else(|| format!("hand.{side}.{key} is not a number array"))?;
            if x.len() != n || x.iter().any(|v| !v.is_finite()) {
                return Err(format!("hand.{side}.{key} must be {n} finite numbers, got {}", x.len()));
            }
            Ok(x)
        };
        let c = num("contacts", 5)?;
        let rv = num("rot", 3)?;
        let rotation = Rotation3::new(Vector3::new(rv[0], rv[1], rv[2])).into_inner();
        let index_mcp = match get(h, "index_mcp_pos") {
            Some(Value::None) | None => {
                let t = num("trans", 3)?;
                let sign = if k == 0 { 1.0 } else { -1.0 };
                let jw = Vector3::new(sign * MANO_WRIST[0], MANO_WRIST[1], MANO_WRIST[2]);
                let ji = Vector3::new(sign * MANO_INDEX_MCP[0], MANO_INDEX_MCP[1], MANO_INDEX_MCP[2]);
                Vector3::new(t[0], t[1], t[2]) + jw + rotation * (ji - jw)
            }
            Some(_) => {
                let p = num("index_mcp_pos", 3)?;
                Vector3::new(p[0], p[1], p[2])
            }
        };
        out[k] = Some(HumanHand { contacts: std::array::from_fn(|i| c[i] > 0.5), index_mcp, rotation });
    }
    let [r, l] = out;
    Ok((pose, r, l))
}

/// What [`load_hugs_human`] skipped, with the reason.
#[derive(Debug, Clone, PartialEq)]
pub struct Skipped {
    /// The file.
    pub path: PathBuf,
    /// Why.
    pub reason: String,
}

/// Loads a HUGS-Human tree:
///
/// ```text
/// <dir>/object/<obj>.{obj,stl,ply}   the object mesh, metres, in its own frame
/// <dir>/grasp/<obj>/*.npy            one grasp a file: np.save'd dict
///     obj_pose: [x y z qw qx qy qz] or 4×4 (optional; object pose in the tabletop frame)
///     hand: {right: {...} | None, left: {...} | None}, each with contacts (5 booleans),
///           trans (3), rot (rotation vector, 3), mano_pose, optional index_mcp_pos (3)
/// ```
///
/// Grasps of one object with the same `obj_pose` share a posed object. Left-only grasps are
/// mirrored (x → −x in the centred frame) onto a mirror image of the object, `<id>#mirror`;
/// their modes count on the original. Unreadable records are skipped and reported; a missing
/// or broken mesh skips its object.
pub fn load_hugs_human(dir: &Path, points: usize) -> Result<(Dataset, Vec<Skipped>), PriorError> {
    let perr = |p: &Path, m: String| PriorError::Parse { path: p.display().to_string(), message: m };
    let grasp_dir = dir.join("grasp");
    let mut objs: Vec<PathBuf> = std::fs::read_dir(&grasp_dir)
        .map_err(|e| perr(&grasp_dir, format!("{e} (a HUGS-Human tree has grasp/<obj>/*.npy)")))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    objs.sort();
    let mut ds = Dataset { source: format!("hugs-human:{}", dir.display()), ..Dataset::default() };
    let mut skipped = Vec::new();
    for od in objs {
        let name = od.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
        let mesh_path = ["obj", "stl", "ply"]
            .iter()
            .map(|e| dir.join("object").join(format!("{name}.{e}")))
            .find(|p| p.exists());
        let Some(mesh_path) = mesh_path else {
            skipped.push(Skipped { path: od.clone(), reason: format!("no mesh object/{name}.obj|stl|ply") });
            continue;
        };
        let mesh = match hugs_scene::Mesh::load(&mesh_path).and_then(|m| m.prepare(&name)) {
            Ok((m, _)) => m,
            Err(e) => {
                skipped.push(Skipped { path: mesh_path, reason: e.to_string() });
                continue;
            }
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(&od)
            .map_err(|e| perr(&od, e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "npy"))
            .collect();
        files.sort();
        // Posed objects of this object, by rounded pose.
        let mut posed: BTreeMap<String, (usize, Option<usize>, Vector3<Real>)> = BTreeMap::new();
        for f in files {
            let (pose, right, left) = match read_human_record(&f) {
                Ok(r) => r,
                Err(reason) => {
                    skipped.push(Skipped { path: f, reason });
                    continue;
                }
            };
            let count =
                |h: &Option<HumanHand>| h.as_ref().map_or(0, |h| h.contacts.iter().filter(|c| **c).count());
            let (nr, nl) = (count(&right), count(&left));
            let Some(mode) = mode_from_contacts(nr, nl) else {
                skipped.push(Skipped { path: f, reason: "no finger in contact".into() });
                continue;
            };
            let key = pose_key(&pose);
            let id = if posed.is_empty() && key == pose_key(&nalgebra::Isometry3::identity()) {
                name.clone()
            } else {
                format!("{name}/{key}")
            };
            let entry = posed.entry(key.clone()).or_insert_with(|| {
                let world = hugs_scene::Mesh {
                    vertices: mesh
                        .vertices
                        .iter()
                        .map(|v| pose * nalgebra::Point3::from(*v))
                        .map(|p| p.coords)
                        .collect(),
                    faces: mesh.faces.clone(),
                };
                let (lo, hi) = world.bounds();
                let mut cloud = hugs_scene::sample_surface(&world, points, seed_of(&id));
                let c = hugs_scene::centre(&mut cloud);
                ds.objects.push(PosedObject {
                    id: id.clone(),
                    object: name.clone(),
                    half_diagonal: (0.5 * (hi - lo).norm()) as f32,
                    points: cloud.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect(),
                    centroid: [c.x as f32, c.y as f32, c.z as f32],
                    modes: None,
                });
                (ds.objects.len() - 1, None, c)
            });
            let c = entry.2;
            let rel = |h: &HumanHand| (h.rotation, h.index_mcp - c);
            let (object, pose24) = if nr > 0 && nl > 0 {
                let (r, l) = (rel(right.as_ref().expect("right")), rel(left.as_ref().expect("left")));
                (entry.0, pack_pose((&r.0, &r.1), Some((&l.0, &l.1))))
            } else if nr > 0 {
                let r = rel(right.as_ref().expect("right"));
                (entry.0, pack_pose((&r.0, &r.1), None))
            } else {
                // Left only: mirror onto the object's mirror image.
                let (rot, p) = rel(left.as_ref().expect("left"));
                let m = Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0));
                let mirror = match entry.1 {
                    Some(k) => k,
                    None => {
                        let orig = ds.objects[entry.0].clone();
                        ds.objects.push(PosedObject {
                            id: format!("{}#mirror", orig.id),
                            points: orig.points.iter().map(|p| [-p[0], p[1], p[2]]).collect(),
                            centroid: [-orig.centroid[0], orig.centroid[1], orig.centroid[2]],
                            ..orig
                        });
                        entry.1 = Some(ds.objects.len() - 1);
                        ds.objects.len() - 1
                    }
                };
                (mirror, pack_pose((&(m * rot * m), &(m * p)), None))
            };
            ds.grasps.push(GraspSample { object, mode, pose: pose24 });
        }
    }
    Ok((ds.finish(), skipped))
}

fn pose_key(p: &nalgebra::Isometry3<Real>) -> String {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    format!(
        "pose_{:.4}_{:.4}_{:.4}_{:.4}_{:.4}_{:.4}_{:.4}",
        t.x,
        t.y,
        t.z,
        s * q.w,
        s * q.x,
        s * q.y,
        s * q.z
    )
}

/// A stable seed of a text.
pub fn seed_of(text: &str) -> u64 {
    let d = Sha256::digest(text.as_bytes());
    u64::from_le_bytes(d[..8].try_into().unwrap_or([0; 8]))
}
