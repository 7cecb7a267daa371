//! Convex hull and stable tabletop poses (quasi-static resting probabilities from solid angles).

use std::collections::HashMap;

use nalgebra::{Unit, UnitQuaternion, Vector3};

use crate::{Mesh, Real};

/// The convex hull of a mesh, outward-wound.
#[derive(Debug, Clone)]
pub struct Hull {
    /// Hull vertices.
    pub vertices: Vec<Vector3<Real>>,
    /// Hull triangles, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
}

impl Hull {
    /// Computes the hull of the mesh's vertices (parry's quickhull).
    pub fn of(mesh: &Mesh) -> Hull {
        let pts: Vec<parry3d_f64::math::Vector> =
            mesh.vertices.iter().map(|v| parry3d_f64::math::Vector::new(v.x, v.y, v.z)).collect();
        let (vs, fs) = parry3d_f64::transformation::convex_hull(&pts);
        Self::oriented(&vs, fs)
    }

    /// The hull of `points`, or `None` when quickhull fails on them (e.g. all coplanar).
    pub fn try_of(points: &[Vector3<Real>]) -> Option<Hull> {
        let pts: Vec<parry3d_f64::math::Vector> =
            points.iter().map(|v| parry3d_f64::math::Vector::new(v.x, v.y, v.z)).collect();
        let (vs, fs) = parry3d_f64::transformation::try_convex_hull(&pts).ok()?;
        Some(Self::oriented(&vs, fs))
    }

    /// Quickhull's output with every face wound outward (seen from the centroid).
    fn oriented(vs: &[parry3d_f64::math::Vector], fs: Vec<[u32; 3]>) -> Hull {
        let vertices: Vec<Vector3<Real>> = vs.iter().map(|v| Vector3::new(v.x, v.y, v.z)).collect();
        let centroid = vertices.iter().sum::<Vector3<Real>>() / vertices.len().max(1) as Real;
        let faces = fs
            .into_iter()
            .map(|f| {
                let (a, b, c) = (vertices[f[0] as usize], vertices[f[1] as usize], vertices[f[2] as usize]);
                if (b - a).cross(&(c - a)).dot(&(a - centroid)) < 0.0 { [f[0], f[2], f[1]] } else { f }
            })
            .collect();
        Hull { vertices, faces }
    }

    /// The hull as a mesh.
    pub fn to_mesh(&self) -> Mesh {
        Mesh { vertices: self.vertices.clone(), faces: self.faces.clone() }
    }
}

/// One way the object can rest on the table.
#[derive(Debug, Clone)]
pub struct StablePose {
    /// Rotation from the mesh frame to the resting frame (the facet's outward normal goes to −z).
    pub rotation: UnitQuaternion<Real>,
    /// Outward normal of the supporting facet, mesh frame.
    pub normal: Vector3<Real>,
    /// Outward normals of every stable facet this pose stands for (those equal to it up to a turn
    /// about the vertical, such as a box's top and bottom), `normal` first.
    pub normals: Vec<Vector3<Real>>,
    /// Probability of coming to rest in this pose (solid angle of the facet at the centre of mass,
    /// plus the solid angles of unstable facets that topple into it, over 4π).
    pub probability: Real,
}

struct Facet {
    tris: Vec<usize>,
    normal: Vector3<Real>,
    solid_angle: Real,
}

/// Stable poses of a solid with centre of mass `com`, most probable first, poses that are the same
/// up to a rotation about the vertical merged, at most `max_poses` kept (probabilities are not
/// renormalized after the cut).
pub fn stable_poses(hull: &Hull, com: &Vector3<Real>, max_poses: usize) -> Vec<StablePose> {
    let v = &hull.vertices;
    let (lo, hi) = crate::mesh::bounds(v);
    let diag = (hi - lo).norm();
    let tri_normal = |f: &[u32; 3]| {
        let (a, b, c) = (v[f[0] as usize], v[f[1] as usize], v[f[2] as usize]);
        (b - a).cross(&(c - a))
    };

    // Edge → the (up to two) hull triangles that share it.
    let mut edge_tris: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (t, f) in hull.faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            edge_tris.entry((a.min(b), a.max(b))).or_default().push(t);
        }
    }

    // Merge adjacent coplanar triangles into facets (union-find).
    let nt = hull.faces.len();
    let mut parent: Vec<usize> = (0..nt).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let unit: Vec<Vector3<Real>> = hull.faces.iter().map(|f| tri_normal(f).normalize()).collect();
    for tris in edge_tris.values() {
        if let [a, b] = tris[..] {
            let same_plane = unit[a].dot(&unit[b]) > 1.0 - 1e-9
                && (v[hull.faces[b][0] as usize] - v[hull.faces[a][0] as usize]).dot(&unit[a]).abs()
                    < 1e-9 * diag;
            if same_plane {
                let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                parent[ra.max(rb)] = ra.min(rb);
            }
        }
    }
    let mut facet_of = vec![usize::MAX; nt];
    let mut facets: Vec<Facet> = Vec::new();
    let mut root_to_facet: HashMap<usize, usize> = HashMap::new();
    for t in 0..nt {
        let r = find(&mut parent, t);
        let id = *root_to_facet.entry(r).or_insert_with(|| {
            facets.push(Facet { tris: Vec::new(), normal: Vector3::zeros(), solid_angle: 0.0 });
            facets.len() - 1
        });
        facet_of[t] = id;
        let f = &mut facets[id];
        f.tris.push(t);
        f.normal += tri_normal(&hull.faces[t]);
        let (a, b, c) = (
            v[hull.faces[t][0] as usize] - com,
            v[hull.faces[t][1] as usize] - com,
            v[hull.faces[t][2] as usize] - com,
        );
        // Van Oosterom–Strackee solid angle of the triangle seen from the centre of mass.
        let num = a.dot(&b.cross(&c));
        let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
        let den = la * lb * lc + a.dot(&b) * lc + a.dot(&c) * lb + b.dot(&c) * la;
        f.solid_angle += 2.0 * num.atan2(den);
    }
    for f in &mut facets {
        f.normal = f.normal.normalize();
    }

    // Where the centre of mass falls on each facet's plane: inside → stable; otherwise the object
    // tips over the boundary edge it lies furthest beyond, onto the facet across that edge.
    let next: Vec<Option<usize>> = facets
        .iter()
        .enumerate()
        .map(|(fi, f)| {
            let n = f.normal;
            let p0 = v[hull.faces[f.tris[0]][0] as usize];
            let p = com - n * (com - p0).dot(&n);
            let mut worst: Option<(Real, usize)> = None;
            for &t in &f.tris {
                let tri = hull.faces[t];
                for k in 0..3 {
                    let (a, b) = (tri[k], tri[(k + 1) % 3]);
                    let across = edge_tris[&(a.min(b), a.max(b))].iter().copied().find(|&o| o != t);
                    let Some(other) = across else { continue };
                    if facet_of[other] == fi {
                        continue; // interior edge of the facet
                    }
                    let (ua, ub) = (v[a as usize], v[b as usize]);
                    let e = ub - ua;
                    let outside = -n.dot(&e.cross(&(p - ua))) / e.norm();
                    if outside > 1e-12 * diag && worst.is_none_or(|(d, _)| outside > d) {
                        worst = Some((outside, facet_of[other]));
                    }
                }
            }
            worst.map(|(_, f)| f)
        })
        .collect();

    let mut mass = vec![0.0; facets.len()];
    for (fi, f) in facets.iter().enumerate() {
        let mut cur = fi;
        let mut steps = 0;
        while let Some(n) = next[cur] {
            cur = n;
            steps += 1;
            if steps > facets.len() {
                break; // a cycle cannot happen for a convex solid; drop the share if numerics make one
            }
        }
        if next[cur].is_none() {
            mass[cur] += f.solid_angle;
        }
    }

    // Poses of stable facets, then merge those equal up to a rotation about z.
    let mut poses: Vec<(StablePose, Vec<(i64, i64)>)> = Vec::new();
    for (fi, f) in facets.iter().enumerate() {
        if next[fi].is_some() || mass[fi] <= 0.0 {
            continue;
        }
        let rotation = rotation_to_down(&f.normal);
        let q = 1e-6 * diag;
        let mut sig: Vec<(i64, i64)> = v
            .iter()
            .map(|p| {
                let r = rotation * (p - com);
                (((r.z) / q).round() as i64, ((r.x * r.x + r.y * r.y).sqrt() / q).round() as i64)
            })
            .collect();
        sig.sort_unstable();
        let probability = mass[fi] / (4.0 * std::f64::consts::PI);
        if let Some((p, _)) = poses.iter_mut().find(|(_, s)| *s == sig) {
            p.probability += probability;
            p.normals.push(f.normal);
        } else {
            poses
                .push((StablePose { rotation, normal: f.normal, normals: vec![f.normal], probability }, sig));
        }
    }
    let mut poses: Vec<StablePose> = poses
        .into_iter()
        .map(|(mut p, _)| {
            p.probability = p.probability.min(1.0); // a cube's six faces sum to 1 + rounding
            p
        })
        .collect();
    poses.sort_by(|a, b| {
        b.probability
            .total_cmp(&a.probability)
            .then_with(|| a.normal.z.total_cmp(&b.normal.z))
            .then_with(|| a.normal.y.total_cmp(&b.normal.y))
            .then_with(|| a.normal.x.total_cmp(&b.normal.x))
    });
    poses.truncate(max_poses);
    poses
}

/// Shortest rotation taking `n` to −z (π about x when `n` is +z already).
pub fn rotation_to_down(n: &Vector3<Real>) -> UnitQuaternion<Real> {
    let down = -Vector3::z();
    UnitQuaternion::rotation_between(n, &down).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Unit::new_unchecked(Vector3::x()), std::f64::consts::PI)
    })
}
