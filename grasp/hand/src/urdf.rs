//! URDF loading (urdf-rs): links become a tree ordered parents first, joint origins become the
//! links' fixed offsets, joint axes live in the child link frame (URDF's convention), collision
//! geometry becomes shapes (meshes: STL or OBJ, as convex hulls).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use parry3d_f64::shape::ConvexPolyhedron;

use crate::Real;
use crate::error::{HandError, Result};
use crate::mjcf::line_from_message;
use crate::model::{CollisionGeom, Joint, JointKind, KinematicModel, Link, Shape};

fn pose(p: &urdf_rs::Pose) -> Isometry3<Real> {
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
    )
}

/// Vertices of the convex hull of `points` (the points themselves when the hull is degenerate).
pub(crate) fn hull_vertices(points: &[Point3<Real>]) -> Vec<Point3<Real>> {
    let pts: Vec<parry3d_f64::math::Vector> =
        points.iter().map(|p| parry3d_f64::math::Vector::new(p.x, p.y, p.z)).collect();
    match ConvexPolyhedron::from_convex_hull(&pts) {
        Some(hull) => hull.points().iter().map(|v| Point3::new(v.x, v.y, v.z)).collect(),
        None => points.to_vec(),
    }
}

/// Loads a URDF hand. The root link (the one no joint has as child) is attached to the base.
pub fn load_urdf(path: &Path) -> Result<KinematicModel> {
    let text =
        std::fs::read_to_string(path).map_err(|source| HandError::Io { path: path.to_owned(), source })?;
    let robot = urdf_rs::read_from_string(&text).map_err(|e| {
        let message = e.to_string();
        // urdf-rs's XML reader does not always say where; find the line of the first XML
        // error ourselves.
        let line = line_from_message(&message).or_else(|| xml_error_line(&text));
        HandError::DescriptionParse { path: path.to_owned(), line, message }
    })?;
    from_robot(&robot, path)
}

/// 1-based line of the first well-formedness error in `text`, if any.
fn xml_error_line(text: &str) -> Option<usize> {
    let mut reader = quick_xml::Reader::from_str(text);
    loop {
        match reader.read_event() {
            Ok(quick_xml::events::Event::Eof) => return None,
            Ok(_) => {}
            Err(_) => {
                let at = usize::try_from(reader.error_position()).ok()?.min(text.len());
                return Some(text.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1);
            }
        }
    }
}

fn from_robot(robot: &urdf_rs::Robot, path: &Path) -> Result<KinematicModel> {
    let unsupported = |message: String| HandError::Unsupported { path: path.to_owned(), message };
    let link_names: Vec<String> = robot.links.iter().map(|l| l.name.clone()).collect();
    let by_name: HashMap<&str, usize> =
        robot.links.iter().enumerate().map(|(i, l)| (l.name.as_str(), i)).collect();
    let unknown = |what: String, link: &str| HandError::UnknownLink {
        hand: path.display().to_string(),
        what,
        link: link.to_owned(),
        available: link_names.clone(),
    };
    // joint by child link
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for (ji, j) in robot.joints.iter().enumerate() {
        let c = *by_name
            .get(j.child.link.as_str())
            .ok_or_else(|| unknown(format!("joint `{}` child", j.name), &j.child.link))?;
        let p = *by_name
            .get(j.parent.link.as_str())
            .ok_or_else(|| unknown(format!("joint `{}` parent", j.name), &j.parent.link))?;
        if parent_joint[c].is_some() {
            return Err(unsupported(format!("link `{}` has two parent joints", j.child.link)));
        }
        parent_joint[c] = Some(ji);
        children[p].push(c);
    }
    let roots: Vec<usize> = (0..robot.links.len()).filter(|&i| parent_joint[i].is_none()).collect();
    if roots.len() != 1 {
        return Err(unsupported(format!("need exactly one root link, found {}", roots.len())));
    }
    // Depth-first order, parents first.
    let mut order = Vec::with_capacity(robot.links.len());
    let mut stack = vec![roots[0]];
    while let Some(i) = stack.pop() {
        order.push(i);
        for &c in children[i].iter().rev() {
            stack.push(c);
        }
    }
    if order.len() != robot.links.len() {
        return Err(unsupported("the link graph has a cycle".to_owned()));
    }
    let mut new_index = vec![0usize; robot.links.len()];
    for (k, &i) in order.iter().enumerate() {
        new_index[i] = k;
    }

    let base_dir = path.parent().unwrap_or(Path::new("."));
    let mut links = Vec::with_capacity(order.len());
    let mut joints = Vec::new();
    let mut geoms = Vec::new();
    for (k, &i) in order.iter().enumerate() {
        let ul = &robot.links[i];
        let (parent, offset, jrange) = match parent_joint[i] {
            None => (None, Isometry3::identity(), 0..0),
            Some(ji) => {
                let j = &robot.joints[ji];
                let parent = by_name
                    .get(j.parent.link.as_str())
                    .map(|&p| new_index[p])
                    .ok_or_else(|| unknown(format!("joint `{}` parent", j.name), &j.parent.link))?;
                let kind = match j.joint_type {
                    urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => Some(JointKind::Hinge),
                    urdf_rs::JointType::Prismatic => Some(JointKind::Slide),
                    urdf_rs::JointType::Fixed => None,
                    ref other => {
                        return Err(unsupported(format!(
                            "joint `{}` has type {other:?}; supported: revolute, continuous, prismatic, fixed",
                            j.name
                        )));
                    }
                };
                let start = joints.len();
                if let Some(kind) = kind {
                    let a = j.axis.xyz;
                    let axis = Unit::try_new(Vector3::new(a[0], a[1], a[2]), 1e-12)
                        .ok_or_else(|| unsupported(format!("joint `{}` has a zero axis", j.name)))?;
                    let limits = match j.joint_type {
                        urdf_rs::JointType::Continuous => None,
                        _ => Some((j.limit.lower, j.limit.upper)),
                    };
                    joints.push(Joint {
                        name: j.name.clone(),
                        kind,
                        link: k,
                        axis,
                        anchor: Vector3::zeros(),
                        reference: 0.0,
                        limits,
                    });
                }
                (Some(parent), pose(&j.origin), start..joints.len())
            }
        };
        links.push(Link { name: ul.name.clone(), parent, offset, joints: jrange });
        for (ci, c) in ul.collision.iter().enumerate() {
            let name = c.name.clone().unwrap_or_else(|| format!("{}_collision{ci}", ul.name));
            let shape = match &c.geometry {
                urdf_rs::Geometry::Box { size } => {
                    Shape::Box { half_extents: Vector3::new(size[0], size[1], size[2]) * 0.5 }
                }
                urdf_rs::Geometry::Cylinder { radius, length } => {
                    Shape::Cylinder { radius: *radius, half_length: length * 0.5 }
                }
                urdf_rs::Geometry::Capsule { radius, length } => {
                    Shape::Capsule { radius: *radius, half_length: length * 0.5 }
                }
                urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius: *radius },
                urdf_rs::Geometry::Mesh { filename, scale } => {
                    let file = resolve_mesh(base_dir, filename);
                    let s = scale.as_ref().map_or([1.0; 3], |s| s.0);
                    let pts: Vec<Point3<Real>> = read_mesh_vertices(&file, path)?
                        .into_iter()
                        .map(|p| Point3::new(p.x * s[0], p.y * s[1], p.z * s[2]))
                        .collect();
                    Shape::ConvexHull { points: hull_vertices(&pts) }
                }
            };
            geoms.push(CollisionGeom { name, link: k, pose: pose(&c.origin), shape });
        }
    }
    KinematicModel::new(path.to_owned(), links, joints, geoms, Vec::new(), Vec::new())
}

/// `package://pkg/rest` → `rest` searched upwards from the URDF's folder; relative → URDF folder.
fn resolve_mesh(base_dir: &Path, filename: &str) -> PathBuf {
    if let Some(rest) = filename.strip_prefix("package://") {
        let rel = rest.split_once('/').map_or(rest, |(_, r)| r);
        let mut dir = Some(base_dir);
        while let Some(d) = dir {
            let candidate = d.join(rel);
            if candidate.is_file() {
                return candidate;
            }
            dir = d.parent();
        }
        return base_dir.join(rel);
    }
    let f = filename.strip_prefix("file://").unwrap_or(filename);
    let p = Path::new(f);
    if p.is_absolute() { p.to_owned() } else { base_dir.join(p) }
}

fn read_mesh_vertices(file: &Path, urdf: &Path) -> Result<Vec<Point3<Real>>> {
    let ext = file.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    let io = |source: std::io::Error| HandError::Io { path: file.to_owned(), source };
    match ext.as_str() {
        "stl" => {
            let mut f = std::fs::File::open(file).map_err(io)?;
            let mesh = stl_io::read_stl(&mut f).map_err(io)?;
            Ok(mesh.vertices.iter().map(|v| Point3::new(v[0] as Real, v[1] as Real, v[2] as Real)).collect())
        }
        "obj" => {
            let (models, _) = tobj::load_obj(file, &tobj::LoadOptions::default()).map_err(|e| {
                HandError::DescriptionParse { path: file.to_owned(), line: None, message: e.to_string() }
            })?;
            Ok(models
                .iter()
                .flat_map(|m| {
                    m.mesh
                        .positions
                        .chunks_exact(3)
                        .map(|p| Point3::new(p[0] as Real, p[1] as Real, p[2] as Real))
                })
                .collect())
        }
        _ => Err(HandError::Unsupported {
            path: urdf.to_owned(),
            message: format!("mesh {} (only STL and OBJ meshes are read)", file.display()),
        }),
    }
}
