//! Which link pairs of a model are checked for self collision: the sphere pairs of links that
//! can touch (not adjacent, not excluded, apart in the open hand), grouped by link pair.

use nalgebra::{Isometry3, Point3, Vector3};

use super::{KinematicModel, LinkPair, Sphere};
use crate::Real;

impl KinematicModel {
    /// Sorts `self_pairs` by link pair and computes the link bounding spheres.
    pub(super) fn group_pairs(&mut self) {
        let spheres = &self.spheres;
        let key = |&(a, b): &(u32, u32)| {
            let (la, lb) = (spheres[a as usize].link, spheres[b as usize].link);
            (la.min(lb), la.max(lb))
        };
        self.self_pairs.sort_by_key(key);
        let mut link_pairs: Vec<LinkPair> = Vec::new();
        for (k, p) in self.self_pairs.iter().enumerate() {
            let (la, lb) = key(p);
            match link_pairs.last_mut() {
                Some(lp) if (lp.a as usize, lp.b as usize) == (la, lb) => lp.range.end = k + 1,
                _ => link_pairs.push(LinkPair { a: la as u32, b: lb as u32, range: k..k + 1 }),
            }
        }
        self.link_pairs = link_pairs;
        self.link_spheres = (0..self.links.len())
            .map(|l| {
                let start = self.spheres.iter().position(|s| s.link == l).unwrap_or(0);
                let n = self.spheres.iter().filter(|s| s.link == l).count();
                start..start + n
            })
            .collect();
        debug_assert!(
            self.link_spheres
                .iter()
                .enumerate()
                .all(|(l, r)| self.spheres[r.clone()].iter().all(|s| s.link == l)),
            "spheres must be stored link by link"
        );
        debug_assert!(
            self.link_pairs.iter().all(|lp| lp.range.len()
                == self.link_spheres[lp.a as usize].len() * self.link_spheres[lp.b as usize].len()),
            "a link pair holds all sphere pairs of its two links"
        );
        self.link_bounds = (0..self.links.len())
            .map(|l| {
                let mine: Vec<&Sphere> = self.spheres.iter().filter(|s| s.link == l).collect();
                if mine.is_empty() {
                    return (Point3::origin(), 0.0);
                }
                let c =
                    mine.iter().fold(Vector3::zeros(), |acc, s| acc + s.center.coords) / mine.len() as Real;
                let r = mine.iter().map(|s| (s.center.coords - c).norm() + s.radius).fold(0.0, Real::max);
                (Point3::from(c), r)
            })
            .collect();
    }

    /// Chooses the sphere pairs for self collision: pairs on different links that are not
    /// parent and child, not in `excluded` (link index pairs), and not closer than `margin` at the
    /// open-hand joint vector `open` (pairs that touch in the open hand are part of the design).
    pub(crate) fn build_self_pairs(&mut self, open: &[Real], excluded: &[(usize, usize)], margin: Real) {
        let n_links = self.links.len();
        let mut skip = vec![false; n_links * n_links];
        let mut mark = |a: usize, b: usize| {
            skip[a * n_links + b] = true;
            skip[b * n_links + a] = true;
        };
        for (i, link) in self.links.iter().enumerate() {
            mark(i, i);
            if let Some(p) = link.parent {
                mark(i, p);
            }
        }
        for &(a, b) in excluded.iter().chain(&self.excluded) {
            mark(a, b);
        }
        let mut state = self.new_state();
        self.forward(&Isometry3::identity(), open, &mut state);
        self.update_spheres(&mut state);
        // Link pairs with any sphere pair touching at the open hand are skipped as a whole.
        let mut touching = vec![false; n_links * n_links];
        for (a, sa) in self.spheres.iter().enumerate() {
            for (b, sb) in self.spheres.iter().enumerate().skip(a + 1) {
                let d = (state.sphere_centers[a] - state.sphere_centers[b]).norm() - sa.radius - sb.radius;
                if d < margin {
                    touching[sa.link * n_links + sb.link] = true;
                    touching[sb.link * n_links + sa.link] = true;
                }
            }
        }
        let mut pairs = Vec::new();
        for (a, sa) in self.spheres.iter().enumerate() {
            for (b, sb) in self.spheres.iter().enumerate().skip(a + 1) {
                let k = sa.link * n_links + sb.link;
                if !skip[k] && !touching[k] {
                    pairs.push((a as u32, b as u32));
                }
            }
        }
        self.self_pairs = pairs;
        self.group_pairs();
        // Surface pairs: the same rules with the exact geometry; a pair closer than `margin`
        // at the open hand touches by design and is left out.
        self.update_surface(&mut state);
        let mut surface_pairs = Vec::new();
        let mut probe = Vec::new();
        for a in 0..n_links {
            for b in a + 1..n_links {
                if skip[a * n_links + b]
                    || self.surface.link_points[a].is_empty()
                    || self.surface.link_points[b].is_empty()
                {
                    continue;
                }
                probe.clear();
                self.link_contacts(&state, a, self, &state, b, margin, &mut probe);
                self.link_contacts(&state, b, self, &state, a, margin, &mut probe);
                if probe.is_empty() {
                    surface_pairs.push((a as u32, b as u32));
                }
            }
        }
        self.surface_pairs = surface_pairs;
    }
}
