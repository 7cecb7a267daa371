//! MJCF loading: MuJoCo compiles the file (so every MJCF rule — defaults, childclass, frames,
//! mesh recentring — is MuJoCo's own), the root free joint and the keyframes are removed, and
//! the compiled arrays become a [`KinematicModel`]. Also MuJoCo's own forward kinematics, the
//! reference the model is tested against.

use std::path::{Path, PathBuf};

use hugs_mujoco::mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};

use crate::Real;
use crate::error::{HandError, Result};
use crate::model::{CollisionGeom, Coupling, Joint, JointKind, KinematicModel, Link, Shape, Site};

/// Fails unless the linked MuJoCo is 3.17.0.
pub fn check_mujoco_version() -> Result<()> {
    Ok(hugs_mujoco::check_version()?)
}

/// First number after "line" in a parser message (MuJoCo/tinyxml2 say "Line number=N" or
/// "line N").
pub(crate) fn line_from_message(message: &str) -> Option<usize> {
    let lower = message.to_ascii_lowercase();
    let mut rest = lower.as_str();
    while let Some(at) = rest.find("line") {
        rest = &rest[at + 4..];
        let digits: String = rest
            .trim_start_matches(|c: char| !c.is_ascii_digit() && c != '\n')
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        if let Ok(n) = digits.parse() {
            return Some(n);
        }
    }
    None
}

/// The error of MuJoCo's message about `path`, with the line number when it names one.
fn parse_error(path: &Path, message: String) -> HandError {
    HandError::DescriptionParse { path: path.to_owned(), line: line_from_message(&message), message }
}

/// Parses `path` and removes the free joint(s) and keyframes.
fn parse_without_free_joint(path: &Path) -> Result<MjSpec> {
    check_mujoco_version()?;
    if !path.is_file() {
        return Err(HandError::Io {
            path: path.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    let mut spec = MjSpec::from_xml(path).map_err(|e| parse_error(path, e.to_string()))?;
    hugs_mujoco::strip_free_joints_and_keys(&mut spec).map_err(|e| parse_error(path, e.to_string()))?;
    Ok(spec)
}

/// Parses `path`, removes the free joint(s) and keyframes, and compiles it with MuJoCo.
pub(crate) fn compile_without_free_joint(path: &Path) -> Result<MjModel> {
    parse_without_free_joint(path)?.compile().map_err(|e| parse_error(path, e.to_string()))
}

fn iso(pos: &[f64; 3], quat: &[f64; 4]) -> Isometry3<Real> {
    Isometry3::from_parts(
        Translation3::new(pos[0], pos[1], pos[2]),
        UnitQuaternion::new_normalize(Quaternion::new(quat[0], quat[1], quat[2], quat[3])),
    )
}

fn name_of(model: &MjModel, kind: MjtObjBase, id: usize, fallback: &str) -> String {
    match model.id_to_name(kind, id) {
        Some(n) if !n.is_empty() => n.to_owned(),
        _ => format!("{fallback}{id}"),
    }
}

/// Loads an MJCF hand into a [`KinematicModel`]. Links are MuJoCo's bodies without the world
/// body (link `i` is MuJoCo body `i + 1`); joints are MuJoCo's joints in qpos order.
pub fn load_mjcf(path: &Path) -> Result<KinematicModel> {
    let model = compile_without_free_joint(path)?;
    from_compiled(&model, path.to_owned())
}

fn from_compiled(model: &MjModel, source: PathBuf) -> Result<KinematicModel> {
    let unsupported = |message: String| HandError::Unsupported { path: source.clone(), message };
    let nbody = model.ffi().nbody as usize;
    let njnt = model.ffi().njnt as usize;
    let parent = model.body_parentid();
    let jntadr = model.body_jntadr();
    let jntnum = model.body_jntnum();
    let mut links = Vec::with_capacity(nbody.saturating_sub(1));
    for b in 1..nbody {
        let p = parent[b] as usize;
        let start = jntadr[b].max(0) as usize;
        let n = jntnum[b].max(0) as usize;
        links.push(Link {
            name: name_of(model, MjtObjBase::mjOBJ_BODY, b, "body"),
            parent: if p == 0 { None } else { Some(p - 1) },
            offset: iso(&model.body_pos()[b], &model.body_quat()[b]),
            joints: start..start + n,
        });
    }
    let mut joints = Vec::with_capacity(njnt);
    for j in 0..njnt {
        let name = name_of(model, MjtObjBase::mjOBJ_JOINT, j, "joint");
        let kind = match model.jnt_type()[j] {
            MjtJoint::mjJNT_HINGE => JointKind::Hinge,
            MjtJoint::mjJNT_SLIDE => JointKind::Slide,
            other => {
                return Err(unsupported(format!(
                    "joint `{name}` is {other:?}; only hinge and slide joints (and one root free joint) are supported"
                )));
            }
        };
        let qadr = model.jnt_qposadr()[j] as usize;
        if qadr != j {
            return Err(unsupported(format!("joint `{name}`: qpos address {qadr} != {j}")));
        }
        let a = model.jnt_axis()[j];
        let axis = Unit::try_new(Vector3::new(a[0], a[1], a[2]), 1e-12)
            .ok_or_else(|| unsupported(format!("joint `{name}` has a zero axis")))?;
        let r = model.jnt_range()[j];
        let limits = model.jnt_limited()[j].then_some((r[0], r[1]));
        let p = model.jnt_pos()[j];
        joints.push(Joint {
            name,
            kind,
            link: model.jnt_bodyid()[j] as usize - 1,
            axis,
            anchor: Vector3::new(p[0], p[1], p[2]),
            reference: model.qpos0()[qadr],
            limits,
        });
    }

    let ngeom = model.ffi().ngeom as usize;
    let mut geoms = Vec::new();
    for g in 0..ngeom {
        let body = model.geom_bodyid()[g] as usize;
        if body == 0 || (model.geom_contype()[g] == 0 && model.geom_conaffinity()[g] == 0) {
            continue;
        }
        let s = model.geom_size()[g];
        let name = model.id_to_name(MjtObjBase::mjOBJ_GEOM, g).unwrap_or_default().to_owned();
        let shape = match model.geom_type()[g] {
            MjtGeomBase::mjGEOM_SPHERE => Shape::Sphere { radius: s[0] },
            MjtGeomBase::mjGEOM_CAPSULE => Shape::Capsule { radius: s[0], half_length: s[1] },
            MjtGeomBase::mjGEOM_CYLINDER => Shape::Cylinder { radius: s[0], half_length: s[1] },
            MjtGeomBase::mjGEOM_BOX => Shape::Box { half_extents: Vector3::new(s[0], s[1], s[2]) },
            MjtGeomBase::mjGEOM_ELLIPSOID => Shape::Ellipsoid { radii: Vector3::new(s[0], s[1], s[2]) },
            MjtGeomBase::mjGEOM_MESH => {
                let mesh = model.geom_dataid()[g];
                if mesh < 0 {
                    return Err(unsupported(format!("mesh geom `{name}` without a mesh")));
                }
                let mesh = mesh as usize;
                let adr = model.mesh_vertadr()[mesh] as usize;
                let num = model.mesh_vertnum()[mesh] as usize;
                let verts = &model.mesh_vert()[adr..adr + num];
                let points: Vec<Point3<Real>> =
                    verts.iter().map(|v| Point3::new(v[0] as Real, v[1] as Real, v[2] as Real)).collect();
                Shape::ConvexHull { points: crate::urdf::hull_vertices(&points) }
            }
            other => {
                return Err(unsupported(format!("collision geom `{name}` has type {other:?}")));
            }
        };
        geoms.push(CollisionGeom {
            name,
            link: body - 1,
            pose: iso(&model.geom_pos()[g], &model.geom_quat()[g]),
            shape,
        });
    }

    let nsite = model.ffi().nsite as usize;
    let mut sites = Vec::with_capacity(nsite);
    for s in 0..nsite {
        let body = model.site_bodyid()[s] as usize;
        if body == 0 {
            continue;
        }
        sites.push(Site {
            name: name_of(model, MjtObjBase::mjOBJ_SITE, s, "site"),
            link: body - 1,
            pose: iso(&model.site_pos()[s], &model.site_quat()[s]),
        });
    }

    let mut couplings = Vec::new();
    let nu = model.ffi().nu as usize;
    for u in 0..nu {
        if model.actuator_trntype()[u] != MjtTrn::mjTRN_TENDON {
            continue;
        }
        let t = model.actuator_trnid()[u][0] as usize;
        let adr = model.tendon_adr()[t] as usize;
        let num = model.tendon_num()[t] as usize;
        let mut cj = Vec::new();
        for w in adr..adr + num {
            if model.wrap_type()[w] == MjtWrap::mjWRAP_JOINT {
                cj.push((model.wrap_objid()[w] as usize, model.wrap_prm()[w]));
            }
        }
        if cj.len() < 2 {
            continue;
        }
        let r = model.actuator_ctrlrange()[u];
        couplings.push(Coupling {
            name: name_of(model, MjtObjBase::mjOBJ_ACTUATOR, u, "actuator"),
            joints: cj,
            range: model.actuator_ctrllimited()[u].then_some((r[0], r[1])),
        });
    }

    let mut out = KinematicModel::new(source, links, joints, geoms, sites, couplings)?;
    // The file's `<contact><exclude>` pairs: MuJoCo never collides them, so neither do we.
    for &sig in model.exclude_signature() {
        let (b1, b2) = ((sig >> 16) as usize, (sig & 0xffff) as usize);
        if b1 > 0 && b2 > 0 {
            out.excluded.push((b1 - 1, b2 - 1));
        }
    }
    Ok(out)
}

/// A hand's description as a MuJoCo model specification for simulation: the root free joint,
/// the keyframes and the description's own actuators removed (the filter adds its own), and every
/// locked joint whose open value equals its reference removed, so the link is rigidly held there.
/// Returns the spec and the locked joints that had to stay (name, value to hold), which the
/// caller pins with an equality constraint.
pub fn simulation_spec(hand: &crate::Hand) -> Result<(MjSpec, Vec<(String, Real)>)> {
    let path = hand.description();
    let parse_err = |message: String| parse_error(path, message);
    let mut spec = parse_without_free_joint(path)?;
    hugs_mujoco::delete_actuators(&mut spec).map_err(|e| parse_err(e.to_string()))?;
    let mut pinned = Vec::new();
    for &j in hand.locked_joints() {
        let joint = &hand.model().joints()[j];
        let value = hand.open_qpos()[j];
        if (value - joint.reference).abs() <= 1e-9 {
            hugs_mujoco::delete_joint(&mut spec, &joint.name).map_err(|e| parse_err(e.to_string()))?;
        } else {
            pinned.push((joint.name.clone(), value));
        }
    }
    Ok((spec, pinned))
}

/// MuJoCo's own forward kinematics of a description file with its root free joint and
/// keyframes removed: the reference the Rust model is checked against, and the filter's view of
/// the hand.
pub struct MujocoKinematics {
    model: MjModel,
}

impl MujocoKinematics {
    /// Compiles `path` (MJCF) as [`load_mjcf`] does.
    pub fn load(path: &Path) -> Result<Self> {
        Ok(Self { model: compile_without_free_joint(path)? })
    }

    /// Compiles an MJCF string (assets resolved against the working directory).
    pub fn from_xml_string(xml: &str) -> Result<Self> {
        check_mujoco_version()?;
        let mut spec = MjSpec::from_xml_string(xml).map_err(|e| HandError::DescriptionParse {
            path: PathBuf::from("<string>"),
            line: line_from_message(&e.to_string()),
            message: e.to_string(),
        })?;
        hugs_mujoco::strip_free_joints_and_keys(&mut spec).map_err(|e| HandError::DescriptionParse {
            path: PathBuf::from("<string>"),
            line: None,
            message: e.to_string(),
        })?;
        let model = spec.compile().map_err(|e| HandError::DescriptionParse {
            path: PathBuf::from("<string>"),
            line: line_from_message(&e.to_string()),
            message: e.to_string(),
        })?;
        Ok(Self { model })
    }

    /// Number of qpos entries.
    pub fn nq(&self) -> usize {
        self.model.ffi().nq as usize
    }

    /// Fresh data with `qpos` set (checked against nq).
    fn data_at(&self, qpos: &[Real]) -> Result<MjData<&MjModel>> {
        if qpos.len() != self.nq() {
            return Err(HandError::BadJointVector(format!(
                "has {} entries, MuJoCo's model has nq = {}",
                qpos.len(),
                self.nq()
            )));
        }
        let mut data = self.model.make_data();
        data.qpos_mut().copy_from_slice(qpos);
        Ok(data)
    }

    /// Runs `mj_kinematics` for `qpos` and returns (body name, world pose) for every body but
    /// the world body.
    pub fn body_poses(&self, qpos: &[Real]) -> Result<Vec<(String, Isometry3<Real>)>> {
        let mut data = self.data_at(qpos)?;
        data.kinematics();
        let nbody = self.model.ffi().nbody as usize;
        Ok((1..nbody)
            .map(|b| {
                (
                    name_of(&self.model, MjtObjBase::mjOBJ_BODY, b, "body"),
                    iso(&data.xpos()[b], &data.xquat()[b]),
                )
            })
            .collect())
    }

    /// Runs `mj_forward` (collision included) for `qpos` and returns MuJoCo's contacts between
    /// two bodies of the hand: (body, body, penetration depth in metres, positive when they
    /// overlap). MuJoCo's own filters apply (parent–child pairs, the file's excludes).
    pub fn self_contacts(&self, qpos: &[Real]) -> Result<Vec<(String, String, Real)>> {
        let mut data = self.data_at(qpos)?;
        data.forward();
        let body = |g: i32| {
            let b = self.model.geom_bodyid()[g as usize] as usize;
            name_of(&self.model, MjtObjBase::mjOBJ_BODY, b, "body")
        };
        Ok(data.contact().iter().map(|c| (body(c.geom[0]), body(c.geom[1]), -c.dist)).collect())
    }

    /// Converts this compiled model into a [`KinematicModel`].
    pub fn to_kinematic_model(&self, source: PathBuf) -> Result<KinematicModel> {
        from_compiled(&self.model, source)
    }
}
