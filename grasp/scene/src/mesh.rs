//! Triangle meshes: loading (OBJ, STL, PLY), checks, safe repairs, mass properties, OBJ output.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use crate::Real;

/// A triangle mesh with shared vertices. After [`Mesh::prepare`] it is closed, consistently wound with
/// outward normals, and free of duplicate vertices and collapsed faces.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<Vector3<Real>>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
}

/// Why a mesh could not be used. Each variant names the mesh (file path or built-in id).
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The file could not be read.
    #[error("{path}: cannot read mesh file: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a valid mesh of its format.
    #[error("{path}: not a valid {format} file: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// OBJ, STL or PLY.
        format: &'static str,
        /// What the parser said.
        reason: String,
    },
    /// The extension is none of obj, stl, ply.
    #[error("{path}: unsupported mesh format (expected .obj, .stl or .ply)")]
    Unsupported {
        /// The file.
        path: PathBuf,
    },
    /// No vertices or no faces.
    #[error("{name}: empty mesh ({vertices} vertices, {faces} faces)")]
    Empty {
        /// Mesh name.
        name: String,
        /// Vertex count.
        vertices: usize,
        /// Face count.
        faces: usize,
    },
    /// A vertex coordinate is NaN or infinite.
    #[error("{name}: vertex {index} has a non-finite coordinate {value:?}")]
    NonFinite {
        /// Mesh name.
        name: String,
        /// Vertex index (0-based, in file order).
        index: usize,
        /// The coordinates.
        value: [Real; 3],
    },
    /// A face refers to a vertex that does not exist.
    #[error("{name}: face {face} refers to vertex {index}, but the mesh has {vertices} vertices")]
    BadIndex {
        /// Mesh name.
        name: String,
        /// Face index.
        face: usize,
        /// The bad vertex index.
        index: u32,
        /// Vertex count.
        vertices: usize,
    },
    /// The mesh encloses no volume (flat, a line, or a point).
    #[error("{name}: degenerate mesh encloses no volume ({detail}); a solid object is needed")]
    Degenerate {
        /// Mesh name.
        name: String,
        /// What was measured.
        detail: String,
    },
    /// Some edges do not have exactly two faces (only with repair off: by default such a mesh is
    /// remeshed into a solid).
    #[error(
        "{name}: not watertight: {}; without --no-repair it is remeshed into a solid (or close it in a mesh editor)",
        open_detail(*holes, *boundary, *non_manifold)
    )]
    NotWatertight {
        /// Mesh name.
        name: String,
        /// Holes (loops of boundary edges).
        holes: usize,
        /// Edges with one face.
        boundary: usize,
        /// Edges with three or more faces.
        non_manifold: usize,
    },
    /// Faces cannot be wound consistently (a Möbius-like surface).
    #[error(
        "{name}: not orientable: its faces cannot be wound consistently; without --no-repair it is remeshed into a solid"
    )]
    NonOrientable {
        /// Mesh name.
        name: String,
    },
}

/// What [`Mesh::prepare`] repaired.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Repairs {
    /// Vertices merged into an identical one.
    pub merged_vertices: usize,
    /// Faces dropped because two of their corners coincide, or they repeat another face.
    pub dropped_faces: usize,
    /// Faces whose winding was reversed to agree with their neighbours and face outward.
    pub flipped_faces: usize,
    /// An open or non-manifold surface remeshed into a solid: (holes, non-manifold edges) it had.
    pub remeshed: Option<(usize, usize)>,
}

impl Repairs {
    /// Whether anything was repaired.
    pub fn any(&self) -> bool {
        self.merged_vertices + self.dropped_faces + self.flipped_faces > 0 || self.remeshed.is_some()
    }

    /// What was repaired, in words (empty when nothing was).
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some((holes, non_manifold)) = self.remeshed {
            parts.push(format!("remeshed into a solid ({})", open_detail(holes, 0, non_manifold)));
        }
        for (n, what) in [
            (self.merged_vertices, "duplicate vertices merged"),
            (self.dropped_faces, "collapsed or repeated faces dropped"),
            (self.flipped_faces, "faces turned outward"),
        ] {
            if n > 0 {
                parts.push(format!("{n} {what}"));
            }
        }
        parts.join(", ")
    }
}

fn open_detail(holes: usize, boundary: usize, non_manifold: usize) -> String {
    let mut parts = Vec::new();
    if holes > 0 {
        let edges = if boundary > 0 { format!(" ({boundary} boundary edges)") } else { String::new() };
        parts.push(format!("open with {holes} hole{}{edges}", if holes == 1 { "" } else { "s" }));
    }
    if non_manifold > 0 {
        parts.push(format!("{non_manifold} non-manifold edges (shared by more than two faces)"));
    }
    parts.join(" and ")
}

impl MeshError {
    /// Whether a remeshing into a solid can fix it (an open, non-manifold or non-orientable surface).
    pub fn remeshable(&self) -> bool {
        matches!(self, MeshError::NotWatertight { .. } | MeshError::NonOrientable { .. })
    }
}

/// Volume, centre of mass and bounds of a closed mesh of uniform density.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassProperties {
    /// Enclosed volume, cubic mesh units.
    pub volume: Real,
    /// Centre of mass.
    pub com: Vector3<Real>,
}

impl Mesh {
    /// Loads an OBJ, STL or PLY file (chosen by extension). Does not check or repair; see
    /// [`Mesh::prepare`].
    pub fn load(path: &Path) -> Result<Mesh, MeshError> {
        let ext =
            path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).unwrap_or_default();
        match ext.as_str() {
            "obj" => load_obj(path),
            "stl" => load_stl(path),
            "ply" => load_ply(path),
            _ => Err(MeshError::Unsupported { path: path.to_path_buf() }),
        }
    }

    /// The convex parts an OBJ file brings as its `o`/`g` groups (two or more), each as its own mesh;
    /// `None` for other formats or a single group.
    pub fn load_parts(path: &Path) -> Result<Option<Vec<Mesh>>, MeshError> {
        if !path.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj")) {
            return Ok(None);
        }
        Ok(Mesh::load_groups(path).ok().filter(|groups| groups.len() >= 2))
    }

    /// Each `o`/`g` group of an OBJ file as its own mesh.
    pub(crate) fn load_groups(path: &Path) -> Result<Vec<Mesh>, tobj::LoadError> {
        let opts = tobj::LoadOptions { triangulate: true, single_index: false, ..Default::default() };
        let (models, _) = tobj::load_obj(path, &opts)?;
        Ok(models
            .iter()
            .map(|m| Mesh {
                vertices: m.mesh.positions.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect(),
                faces: m.mesh.indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            })
            .collect())
    }

    /// Checks the mesh and repairs what is safe to repair: merges duplicate vertices, drops collapsed
    /// and repeated faces, makes the winding consistent and outward. Rejects empty, non-finite,
    /// non-watertight, non-orientable and zero-volume meshes. `name` goes into the errors.
    pub fn prepare(self, name: &str) -> Result<(Mesh, Repairs), MeshError> {
        let (mut mesh, mut repairs) = self.clean(name)?;
        mesh.close(name, &mut repairs)?;
        Ok((mesh, repairs))
    }

    /// The checks and repairs of [`Mesh::prepare`] that any surface gets, closed or not: rejects empty
    /// and non-finite meshes and bad indices, merges duplicate vertices, drops collapsed and repeated
    /// faces.
    pub fn clean(mut self, name: &str) -> Result<(Mesh, Repairs), MeshError> {
        let mut repairs = Repairs::default();
        if self.vertices.is_empty() || self.faces.is_empty() {
            return Err(MeshError::Empty {
                name: name.into(),
                vertices: self.vertices.len(),
                faces: self.faces.len(),
            });
        }
        if let Some((index, v)) =
            self.vertices.iter().enumerate().find(|(_, v)| !v.iter().all(|c| c.is_finite()))
        {
            return Err(MeshError::NonFinite { name: name.into(), index, value: [v.x, v.y, v.z] });
        }
        let n = self.vertices.len();
        for (fi, f) in self.faces.iter().enumerate() {
            if let Some(&index) = f.iter().find(|&&i| i as usize >= n) {
                return Err(MeshError::BadIndex { name: name.into(), face: fi, index, vertices: n });
            }
        }
        let (lo, hi) = bounds(&self.vertices);
        let diag = (hi - lo).norm();
        if diag <= 0.0 {
            return Err(MeshError::Degenerate { name: name.into(), detail: "all vertices coincide".into() });
        }

        // Merge vertices that coincide up to a relative tolerance.
        let tol = diag * 1e-9;
        let mut remap = vec![0u32; n];
        let mut keep: Vec<Vector3<Real>> = Vec::with_capacity(n);
        let mut seen: HashMap<[i64; 3], u32> = HashMap::with_capacity(n);
        for (i, v) in self.vertices.iter().enumerate() {
            let key = [(v.x / tol).round() as i64, (v.y / tol).round() as i64, (v.z / tol).round() as i64];
            let id = *seen.entry(key).or_insert_with(|| {
                keep.push(*v);
                (keep.len() - 1) as u32
            });
            remap[i] = id;
        }
        repairs.merged_vertices = n - keep.len();
        self.vertices = keep;

        // Drop collapsed and repeated faces.
        let mut faces = Vec::with_capacity(self.faces.len());
        let mut seen_faces = std::collections::HashSet::with_capacity(self.faces.len());
        for f in &self.faces {
            let g = [remap[f[0] as usize], remap[f[1] as usize], remap[f[2] as usize]];
            let mut key = g;
            key.sort_unstable();
            if g[0] == g[1] || g[1] == g[2] || g[0] == g[2] || !seen_faces.insert(key) {
                repairs.dropped_faces += 1;
                continue;
            }
            faces.push(g);
        }
        self.faces = faces;
        if self.faces.is_empty() {
            return Err(MeshError::Empty { name: name.into(), vertices: self.vertices.len(), faces: 0 });
        }
        Ok((self, repairs))
    }

    /// Boundary edges, holes (their loops) and non-manifold edges of the surface.
    pub fn openness(&self) -> (usize, usize, usize) {
        let mut edges: HashMap<(u32, u32), usize> = HashMap::with_capacity(self.faces.len() * 3 / 2);
        for f in &self.faces {
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        let boundary: Vec<(u32, u32)> = edges.iter().filter(|(_, n)| **n == 1).map(|(e, _)| *e).collect();
        let non_manifold = edges.values().filter(|n| **n > 2).count();
        // Holes: connected components of the boundary edges (union-find over their vertices).
        let mut parent: HashMap<u32, u32> = HashMap::new();
        fn find(parent: &mut HashMap<u32, u32>, x: u32) -> u32 {
            let mut r = x;
            while let Some(&p) = parent.get(&r) {
                if p == r {
                    break;
                }
                r = p;
            }
            parent.insert(x, r);
            r
        }
        for &(a, b) in &boundary {
            parent.entry(a).or_insert(a);
            parent.entry(b).or_insert(b);
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb {
                parent.insert(ra, rb);
            }
        }
        let keys: Vec<u32> = parent.keys().copied().collect();
        let holes =
            keys.iter().map(|&k| find(&mut parent, k)).collect::<std::collections::HashSet<_>>().len();
        (boundary.len(), holes, non_manifold)
    }

    pub(crate) fn close(&mut self, name: &str, repairs: &mut Repairs) -> Result<(), MeshError> {
        let (lo, hi) = bounds(&self.vertices);
        let diag = (hi - lo).norm();
        // Watertight: every undirected edge has exactly two faces.
        let mut edges: HashMap<(u32, u32), [usize; 3]> = HashMap::with_capacity(self.faces.len() * 3 / 2);
        for (fi, f) in self.faces.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                let e = edges.entry((a.min(b), a.max(b))).or_insert([usize::MAX, usize::MAX, 0]);
                if e[2] < 2 {
                    e[e[2]] = fi;
                }
                e[2] += 1;
            }
        }
        if edges.values().any(|e| e[2] != 2) {
            let (boundary, holes, non_manifold) = self.openness();
            return Err(MeshError::NotWatertight { name: name.into(), holes, boundary, non_manifold });
        }

        // Consistent winding, component by component (breadth-first over shared edges).
        let nf = self.faces.len();
        let mut flipped = vec![false; nf];
        let mut visited = vec![false; nf];
        let mut components: Vec<Vec<usize>> = Vec::new();
        for start in 0..nf {
            if visited[start] {
                continue;
            }
            visited[start] = true;
            let mut comp = vec![start];
            let mut queue = std::collections::VecDeque::from([start]);
            while let Some(fi) = queue.pop_front() {
                let f = oriented(self.faces[fi], flipped[fi]);
                for k in 0..3 {
                    let (a, b) = (f[k], f[(k + 1) % 3]);
                    let e = edges[&(a.min(b), a.max(b))];
                    let other = if e[0] == fi { e[1] } else { e[0] };
                    // The neighbour must traverse the shared edge as b -> a.
                    let g = self.faces[other];
                    let same_dir = (0..3).any(|j| g[j] == a && g[(j + 1) % 3] == b);
                    let needs_flip = same_dir;
                    if visited[other] {
                        if needs_flip != flipped[other] {
                            return Err(MeshError::NonOrientable { name: name.into() });
                        }
                    } else {
                        visited[other] = true;
                        flipped[other] = needs_flip;
                        comp.push(other);
                        queue.push_back(other);
                    }
                }
            }
            components.push(comp);
        }
        // Each closed component must enclose positive volume with outward normals.
        for comp in &components {
            let vol: Real = comp
                .iter()
                .map(|&fi| signed_tet_volume(&self.vertices, oriented(self.faces[fi], flipped[fi]), &lo))
                .sum();
            if vol < 0.0 {
                for &fi in comp {
                    flipped[fi] = !flipped[fi];
                }
            }
        }
        for (fi, f) in self.faces.iter_mut().enumerate() {
            if flipped[fi] {
                *f = oriented(*f, true);
                repairs.flipped_faces += 1;
            }
        }

        let mp = self.mass_properties();
        let extent = hi - lo;
        let box_volume = extent.x * extent.y * extent.z;
        if mp.volume.is_nan() || mp.volume <= box_volume * 1e-6 || extent.min() <= diag * 1e-6 {
            return Err(MeshError::Degenerate {
                name: name.into(),
                detail: format!(
                    "volume {:.3e} against bounding box {:.3e} x {:.3e} x {:.3e}",
                    mp.volume, extent.x, extent.y, extent.z
                ),
            });
        }
        Ok(())
    }

    /// Volume and centre of mass for uniform density (signed tetrahedra from a reference point).
    pub fn mass_properties(&self) -> MassProperties {
        let (lo, hi) = bounds(&self.vertices);
        let r = (lo + hi) * 0.5;
        let mut vol = 0.0;
        let mut m1 = Vector3::zeros();
        for f in &self.faces {
            let a = self.vertices[f[0] as usize] - r;
            let b = self.vertices[f[1] as usize] - r;
            let c = self.vertices[f[2] as usize] - r;
            let v = a.dot(&b.cross(&c)) / 6.0;
            vol += v;
            m1 += (a + b + c) * (v / 4.0);
        }
        let com = if vol != 0.0 { m1 / vol + r } else { r };
        MassProperties { volume: vol, com }
    }

    /// Axis-aligned bounds `(min, max)`.
    pub fn bounds(&self) -> (Vector3<Real>, Vector3<Real>) {
        bounds(&self.vertices)
    }

    /// Total surface area.
    pub fn area(&self) -> Real {
        self.faces.iter().map(|f| self.triangle(f).2.norm() * 0.5).sum()
    }

    /// The corners `a`, `b` and the un-normalized normal `(b - a) × (c - a)` of a face.
    pub(crate) fn triangle(&self, f: &[u32; 3]) -> (Vector3<Real>, Vector3<Real>, Vector3<Real>) {
        let a = self.vertices[f[0] as usize];
        let b = self.vertices[f[1] as usize];
        let c = self.vertices[f[2] as usize];
        (a, b, (b - a).cross(&(c - a)))
    }

    /// Writes the mesh as a Wavefront OBJ file, atomically (temporary file, then rename). Coordinates
    /// are written with round-trip precision, so loading the file gives this mesh back exactly.
    pub fn write_obj(&self, path: &Path, comment: &str) -> std::io::Result<()> {
        let tmp = path.with_extension("obj.tmp");
        {
            let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
            for line in comment.lines() {
                writeln!(w, "# {line}")?;
            }
            for v in &self.vertices {
                writeln!(w, "v {} {} {}", v.x, v.y, v.z)?;
            }
            for f in &self.faces {
                writeln!(w, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1)?;
            }
            w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        }
        std::fs::rename(tmp, path)
    }
}

fn oriented(f: [u32; 3], flip: bool) -> [u32; 3] {
    if flip { [f[0], f[2], f[1]] } else { f }
}

fn signed_tet_volume(v: &[Vector3<Real>], f: [u32; 3], r: &Vector3<Real>) -> Real {
    let a = v[f[0] as usize] - r;
    let b = v[f[1] as usize] - r;
    let c = v[f[2] as usize] - r;
    a.dot(&b.cross(&c)) / 6.0
}

/// The axis-aligned bounds (lowest and highest corner) of `vs`; infinite for none.
pub fn bounds(vs: &[Vector3<Real>]) -> (Vector3<Real>, Vector3<Real>) {
    let mut lo = Vector3::repeat(Real::INFINITY);
    let mut hi = Vector3::repeat(Real::NEG_INFINITY);
    for v in vs {
        lo = lo.inf(v);
        hi = hi.sup(v);
    }
    (lo, hi)
}

fn load_obj(path: &Path) -> Result<Mesh, MeshError> {
    let opts = tobj::LoadOptions { triangulate: true, single_index: false, ..Default::default() };
    let (models, _materials) = tobj::load_obj(path, &opts).map_err(|e| match e {
        tobj::LoadError::OpenFileFailed => MeshError::Io {
            path: path.to_path_buf(),
            source: std::fs::File::open(path).err().unwrap_or_else(|| std::io::Error::other("open failed")),
        },
        other => MeshError::Parse { path: path.to_path_buf(), format: "OBJ", reason: other.to_string() },
    })?;
    let mut mesh = Mesh { vertices: Vec::new(), faces: Vec::new() };
    for m in models {
        let base = mesh.vertices.len() as u32;
        let p = &m.mesh.positions;
        mesh.vertices.extend(p.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])));
        mesh.faces.extend(m.mesh.indices.chunks_exact(3).map(|c| [base + c[0], base + c[1], base + c[2]]));
    }
    Ok(mesh)
}

fn load_stl(path: &Path) -> Result<Mesh, MeshError> {
    let mut file =
        std::fs::File::open(path).map_err(|source| MeshError::Io { path: path.to_path_buf(), source })?;
    let stl = stl_io::read_stl(&mut file).map_err(|e| MeshError::Parse {
        path: path.to_path_buf(),
        format: "STL",
        reason: if e.kind() == std::io::ErrorKind::UnexpectedEof {
            "truncated: the file ends before the triangles its header announces".into()
        } else {
            e.to_string()
        },
    })?;
    Ok(Mesh {
        vertices: stl
            .vertices
            .iter()
            .map(|v| Vector3::new(v[0] as Real, v[1] as Real, v[2] as Real))
            .collect(),
        faces: stl
            .faces
            .iter()
            .map(|f| [f.vertices[0] as u32, f.vertices[1] as u32, f.vertices[2] as u32])
            .collect(),
    })
}

fn load_ply(path: &Path) -> Result<Mesh, MeshError> {
    use ply_rs::ply::Property;
    let parse_err = |reason: String| MeshError::Parse { path: path.to_path_buf(), format: "PLY", reason };
    let file =
        std::fs::File::open(path).map_err(|source| MeshError::Io { path: path.to_path_buf(), source })?;
    let mut reader = std::io::BufReader::new(file);
    let parser = ply_rs::parser::Parser::<ply_rs::ply::DefaultElement>::new();
    let ply = parser.read_ply(&mut reader).map_err(|e| {
        parse_err(if e.kind() == std::io::ErrorKind::UnexpectedEof {
            "truncated: the file ends before the elements its header announces".into()
        } else {
            e.to_string()
        })
    })?;
    let scalar = |p: Option<&Property>| -> Option<Real> {
        Some(match p? {
            Property::Float(x) => *x as Real,
            Property::Double(x) => *x,
            Property::Int(x) => *x as Real,
            Property::UInt(x) => *x as Real,
            Property::Short(x) => *x as Real,
            Property::UShort(x) => *x as Real,
            Property::Char(x) => *x as Real,
            Property::UChar(x) => *x as Real,
            _ => return None,
        })
    };
    let mut mesh = Mesh { vertices: Vec::new(), faces: Vec::new() };
    for (i, v) in ply.payload.get("vertex").map(|v| v.as_slice()).unwrap_or(&[]).iter().enumerate() {
        let (Some(x), Some(y), Some(z)) = (scalar(v.get("x")), scalar(v.get("y")), scalar(v.get("z"))) else {
            return Err(parse_err(format!("vertex {i} lacks numeric x, y, z properties")));
        };
        mesh.vertices.push(Vector3::new(x, y, z));
    }
    for (i, f) in ply.payload.get("face").map(|v| v.as_slice()).unwrap_or(&[]).iter().enumerate() {
        let idx: Vec<i64> = match f.get("vertex_indices").or_else(|| f.get("vertex_index")) {
            Some(Property::ListInt(l)) => l.iter().map(|&x| x as i64).collect(),
            Some(Property::ListUInt(l)) => l.iter().map(|&x| x as i64).collect(),
            Some(Property::ListUChar(l)) => l.iter().map(|&x| x as i64).collect(),
            Some(Property::ListChar(l)) => l.iter().map(|&x| x as i64).collect(),
            Some(Property::ListShort(l)) => l.iter().map(|&x| x as i64).collect(),
            Some(Property::ListUShort(l)) => l.iter().map(|&x| x as i64).collect(),
            _ => return Err(parse_err(format!("face {i} lacks a vertex_indices list"))),
        };
        if idx.len() < 3 || idx.iter().any(|&x| x < 0 || x > u32::MAX as i64) {
            return Err(parse_err(format!("face {i} has bad vertex indices {idx:?}")));
        }
        for k in 1..idx.len() - 1 {
            mesh.faces.push([idx[0] as u32, idx[k] as u32, idx[k + 1] as u32]);
        }
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn cube() -> Mesh {
        let v = (0..8)
            .map(|i| Vector3::new((i & 1) as Real, ((i >> 1) & 1) as Real, ((i >> 2) & 1) as Real))
            .collect();
        let faces = vec![
            [0, 2, 1],
            [1, 2, 3], // z = 0 (normal -z)
            [4, 5, 6],
            [5, 7, 6], // z = 1
            [0, 1, 4],
            [1, 5, 4], // y = 0
            [2, 6, 3],
            [3, 6, 7], // y = 1
            [0, 4, 2],
            [2, 4, 6], // x = 0
            [1, 3, 5],
            [3, 7, 5], // x = 1
        ];
        Mesh { vertices: v, faces }
    }

    #[test]
    fn a_clean_cube_needs_no_repair_and_has_unit_volume() {
        let (m, r) = cube().prepare("cube").expect("cube is valid");
        assert!(!r.any(), "{r:?}");
        let mp = m.mass_properties();
        assert!((mp.volume - 1.0).abs() < 1e-12);
        assert!((mp.com - Vector3::repeat(0.5)).norm() < 1e-12);
    }

    #[test]
    fn one_flipped_face_is_repaired() {
        let mut m = cube();
        m.faces[3] = [5, 6, 7];
        let (m, r) = m.prepare("cube").expect("repairable");
        assert_eq!(r.flipped_faces, 1);
        assert!((m.mass_properties().volume - 1.0).abs() < 1e-12);
    }

    #[test]
    fn inside_out_mesh_is_turned_outward() {
        let mut m = cube();
        for f in &mut m.faces {
            f.swap(1, 2);
        }
        let (m, r) = m.prepare("cube").expect("repairable");
        assert_eq!(r.flipped_faces, 12);
        assert!((m.mass_properties().volume - 1.0).abs() < 1e-12);
    }

    #[test]
    fn duplicate_vertices_are_merged() {
        let mut m = cube();
        // Split the mesh into per-face vertices (what STL-like exports do).
        let mut vs = Vec::new();
        let mut fs = Vec::new();
        for f in &m.faces {
            let base = vs.len() as u32;
            vs.extend(f.iter().map(|&i| m.vertices[i as usize]));
            fs.push([base, base + 1, base + 2]);
        }
        m.vertices = vs;
        m.faces = fs;
        let (m, r) = m.prepare("cube").expect("repairable");
        assert_eq!(m.vertices.len(), 8);
        assert_eq!(r.merged_vertices, 36 - 8);
    }

    #[test]
    fn each_bad_mesh_class_gives_its_error() {
        let empty = Mesh { vertices: vec![], faces: vec![] };
        assert!(matches!(empty.prepare("e"), Err(MeshError::Empty { .. })));

        let mut nan = cube();
        nan.vertices[3].y = Real::NAN;
        let err = nan.prepare("nan").expect_err("nan");
        assert!(matches!(err, MeshError::NonFinite { index: 3, .. }), "{err}");

        let mut open = cube();
        open.faces.truncate(10);
        let err = open.prepare("open").expect_err("open");
        assert!(
            matches!(err, MeshError::NotWatertight { boundary: 4, holes: 1, non_manifold: 0, .. }),
            "{err}"
        );
        assert!(
            err.to_string().starts_with("open: not watertight: open with 1 hole (4 boundary edges);"),
            "{err}"
        );
        assert!(err.remeshable());

        // A flat square, both sides: closed but encloses nothing.
        let flat = Mesh {
            vertices: vec![
                Vector3::new(0.0, 0.0, 0.0),
                Vector3::new(1.0, 0.0, 0.0),
                Vector3::new(1.0, 1.0, 0.0),
                Vector3::new(0.0, 1.0, 0.0),
            ],
            // Top and bottom triangulated along different diagonals: closed, orientable, flat.
            faces: vec![[0, 1, 2], [0, 2, 3], [1, 0, 3], [1, 3, 2]],
        };
        let err = flat.prepare("flat").expect_err("flat");
        assert!(matches!(err, MeshError::Degenerate { .. }), "{err}");

        let mut bad_index = cube();
        bad_index.faces[0][1] = 99;
        assert!(matches!(bad_index.prepare("bi"), Err(MeshError::BadIndex { index: 99, .. })));
    }

    #[test]
    fn obj_round_trip_is_exact() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("c.obj");
        let mut m = cube();
        for v in &mut m.vertices {
            *v *= 0.1234567890123;
        }
        m.write_obj(&path, "test").expect("write");
        let back = Mesh::load(&path).expect("load");
        // The OBJ reader may renumber vertices; faces (in order, corners in order) and coordinates
        // must come back exactly.
        let tris = |m: &Mesh| -> Vec<[[Real; 3]; 3]> {
            m.faces
                .iter()
                .map(|f| {
                    f.map(|i| {
                        let v = m.vertices[i as usize];
                        [v.x, v.y, v.z]
                    })
                })
                .collect()
        };
        assert_eq!(tris(&back), tris(&m));
    }
}
