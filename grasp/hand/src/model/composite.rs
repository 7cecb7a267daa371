//! Composite models: one model appended to another under a 6-DoF base (the bimanual composite).

use std::path::PathBuf;

use nalgebra::{Isometry3, Vector3};

use super::{Coupling, Joint, JointKind, KinematicModel, Link, Sphere, check_limits};
use crate::Real;
use crate::error::Result;
use crate::surface::Surface;

impl KinematicModel {
    /// Appends `other` under a new root link `root_name` that carries 6 base joints (slide x, y,
    /// z, then hinge x, y, z, all at the root origin); `other`'s root links hang from it.
    /// Used for the bimanual composite. Self pairs of `other` are kept; pairs between the
    /// existing links and `other` are all added.
    pub(crate) fn append_with_base(
        &mut self,
        other: &KinematicModel,
        root_name: &str,
        prefix: &str,
    ) -> Result<()> {
        let link_offset = self.links.len() + 1;
        let joint_offset = self.joints.len() + 6;
        let sphere_offset = self.spheres.len();
        let old_spheres = self.spheres.len();
        let root = self.links.len();
        let base_joint_start = self.joints.len();
        let axes = [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()];
        for (k, kind, label) in [
            (0, JointKind::Slide, "tx"),
            (1, JointKind::Slide, "ty"),
            (2, JointKind::Slide, "tz"),
            (0, JointKind::Hinge, "rx"),
            (1, JointKind::Hinge, "ry"),
            (2, JointKind::Hinge, "rz"),
        ] {
            self.joints.push(Joint {
                name: format!("{prefix}base_{label}"),
                kind,
                link: root,
                axis: axes[k],
                anchor: Vector3::zeros(),
                reference: 0.0,
                limits: None,
            });
        }
        self.links.push(Link {
            name: root_name.to_owned(),
            parent: None,
            offset: Isometry3::identity(),
            joints: base_joint_start..base_joint_start + 6,
        });
        for l in &other.links {
            self.links.push(Link {
                name: format!("{prefix}{}", l.name),
                parent: Some(l.parent.map_or(root, |p| p + link_offset)),
                offset: l.offset,
                joints: l.joints.start + joint_offset..l.joints.end + joint_offset,
            });
        }
        for j in &other.joints {
            let mut j = j.clone();
            j.name = format!("{prefix}{}", j.name);
            j.link += link_offset;
            self.joints.push(j);
        }
        for g in &other.geoms {
            let mut g = g.clone();
            g.link += link_offset;
            self.geoms.push(g);
        }
        for s in &other.sites {
            let mut s = s.clone();
            s.name = format!("{prefix}{}", s.name);
            s.link += link_offset;
            self.sites.push(s);
        }
        for c in &other.couplings {
            self.couplings.push(Coupling {
                name: format!("{prefix}{}", c.name),
                joints: c.joints.iter().map(|&(j, k)| (j + joint_offset, k)).collect(),
                range: c.range,
            });
        }
        // Rebuild the chains, keep both sphere sets and pair lists, add all cross pairs.
        let mut rebuilt = KinematicModel::new(
            self.source.clone(),
            std::mem::take(&mut self.links),
            std::mem::take(&mut self.joints),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        )?;
        rebuilt.geoms = std::mem::take(&mut self.geoms);
        rebuilt.sites = std::mem::take(&mut self.sites);
        rebuilt.couplings = std::mem::take(&mut self.couplings);
        let mut spheres = std::mem::take(&mut self.spheres);
        spheres.extend(other.spheres.iter().map(|s| Sphere { link: s.link + link_offset, ..*s }));
        rebuilt.spheres = spheres;
        rebuilt.self_pairs = merged_pairs(
            std::mem::take(&mut self.self_pairs),
            &other.self_pairs,
            old_spheres,
            sphere_offset,
            other.spheres.len(),
        );
        rebuilt.group_pairs();
        rebuilt.surface = Surface::build(&rebuilt.geoms, rebuilt.links.len());
        rebuilt.surface_pairs = merged_pairs(
            std::mem::take(&mut self.surface_pairs),
            &other.surface_pairs,
            link_offset - 1,
            link_offset,
            other.links.len(),
        );
        let mut excluded = std::mem::take(&mut self.excluded);
        excluded.extend(other.excluded.iter().map(|&(a, b)| (a + link_offset, b + link_offset)));
        rebuilt.excluded = excluded;
        *self = rebuilt;
        Ok(())
    }

    /// An empty model (no links) to append hands to.
    pub(crate) fn empty(source: PathBuf) -> Self {
        Self {
            source,
            links: Vec::new(),
            joints: Vec::new(),
            geoms: Vec::new(),
            sites: Vec::new(),
            couplings: Vec::new(),
            spheres: Vec::new(),
            chain: Vec::new(),
            chain_ranges: Vec::new(),
            self_pairs: Vec::new(),
            link_pairs: Vec::new(),
            link_bounds: Vec::new(),
            link_spheres: Vec::new(),
            surface: Surface::default(),
            surface_pairs: Vec::new(),
            excluded: Vec::new(),
            convex: std::sync::OnceLock::new(),
        }
    }

    /// Replaces joint `j`'s limits (checked).
    pub(crate) fn set_limits(&mut self, j: usize, lo: Real, hi: Real) -> Result<()> {
        check_limits(&self.joints[j].name, lo, hi)?;
        self.joints[j].limits = Some((lo, hi));
        Ok(())
    }
}

/// The pair list of a composite: `mine` (indices below `n_mine`), `theirs` shifted by `offset`,
/// then every cross pair of one of mine with one of their `n_theirs`.
fn merged_pairs(
    mut mine: Vec<(u32, u32)>,
    theirs: &[(u32, u32)],
    n_mine: usize,
    offset: usize,
    n_theirs: usize,
) -> Vec<(u32, u32)> {
    mine.extend(theirs.iter().map(|&(a, b)| (a + offset as u32, b + offset as u32)));
    for a in 0..n_mine {
        for b in 0..n_theirs {
            mine.push((a as u32, (b + offset) as u32));
        }
    }
    mine
}
