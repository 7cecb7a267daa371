//! Collision queries of a kinematic model: proxy spheres and surface points moved to a state,
//! exact signed distances of surface points to the links, self contacts and sphere self collision.

use std::ops::Range;

use nalgebra::{Point3, Vector3};

use super::{KinematicModel, KinematicState, SelfCollision, SelfContact};
use crate::Real;
use crate::surface::SurfacePoint;

/// Rounding slack of the culls: a lower bound must clear its threshold by this much.
pub(crate) const SLACK: Real = 1e-9;

impl KinematicModel {
    /// Moves the proxy spheres to the link poses of `state` (after [`KinematicModel::forward`]).
    pub fn update_spheres(&self, state: &mut KinematicState) {
        let mut last = usize::MAX;
        let mut rot = nalgebra::Matrix3::identity();
        let mut tr = Vector3::zeros();
        for (c, s) in state.sphere_centers.iter_mut().zip(&self.spheres) {
            if s.link != last {
                last = s.link;
                let pose = &state.poses[last];
                rot = *pose.rotation.to_rotation_matrix().matrix();
                tr = pose.translation.vector;
            }
            *c = Point3::from(rot * s.center.coords + tr);
        }
    }

    /// Surface points of the collision geoms (link frames), stored link by link: the geometry
    /// MuJoCo collides (corners and edges included), about one point per 6 × 6 mm of surface,
    /// 16 to 128 per link.
    pub fn surface_points(&self) -> &[SurfacePoint] {
        &self.surface.points
    }

    /// The range of `link`'s points in [`KinematicModel::surface_points`].
    pub fn link_surface(&self, link: usize) -> Range<usize> {
        self.surface.link_points[link].clone()
    }

    /// Bounding sphere of `link`'s surface points: centre in the link frame, radius.
    pub fn link_surface_bound(&self, link: usize) -> (Point3<Real>, Real) {
        self.surface.bounds[link]
    }

    /// Link pairs checked by [`KinematicModel::surface_self_contacts`].
    pub fn surface_pairs(&self) -> &[(u32, u32)] {
        &self.surface_pairs
    }

    /// Moves the surface points to the link poses of `state` (after [`KinematicModel::forward`]),
    /// for [`KinematicState::surface_points`]; the collision queries do not need it.
    pub fn update_surface(&self, state: &mut KinematicState) {
        for (link, range) in self.surface.link_points.iter().enumerate() {
            let pose = &state.poses[link];
            let rot = pose.rotation.to_rotation_matrix();
            for k in range.clone() {
                state.surface_world[k] =
                    Point3::from(rot * self.surface.points[k].point.coords + pose.translation.vector);
            }
        }
    }

    /// Surface points of `link` (this model, at `state`) closer than `margin` to link `other` of
    /// `other_model` (at `other_state`), appended to `out`; returns the deepest penetration.
    ///
    /// Work is culled top-down with lower bounds of the distance, which keep the result exact:
    /// the other link's solids this link's bounding sphere cannot reach are dropped, then for
    /// each point cluster the solids its sphere cannot reach (first by the solids' bounding
    /// spheres, then by the solid's own distance at the cluster's centre, which changes by at
    /// most the cluster's radius over its points), then each point by its offset from its
    /// cluster's centre.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn link_contacts(
        &self,
        state: &KinematicState,
        link: usize,
        other_model: &KinematicModel,
        other_state: &KinematicState,
        other: usize,
        margin: Real,
        out: &mut Vec<SelfContact>,
    ) -> Real {
        const MAX_CANDIDATES: usize = 32;
        let mut deepest: Real = 0.0;
        let pose = &other_state.poses[other];
        let mine = &state.poses[link];
        let rl = self.surface.bounds[link].1;
        let rot = *pose.rotation.to_rotation_matrix().matrix();
        let origin = pose.translation.vector;
        let my_rot = mine.rotation.to_rotation_matrix();
        let my_origin = mine.translation.vector;
        let solids = other_model.surface.link_solids[other].clone();
        let bounds = &other_model.surface.solid_bounds;
        let other_solids = &other_model.surface.solids;
        let apart = |k: usize, p: &Point3<Real>, reach: Real| other_model.surface.apart(k, p, reach);
        // The other link's solids this link can reach (all of them if too many).
        let cl_local = Point3::from(rot.tr_mul(&(state.surface_bounds[link].coords - origin)));
        let mut near = [0usize; MAX_CANDIDATES];
        let mut n_near = 0;
        let mut overflow = false;
        for k in solids.clone() {
            if apart(k, &cl_local, rl + margin) {
                continue;
            }
            if n_near == MAX_CANDIDATES {
                overflow = true;
                break;
            }
            near[n_near] = k;
            n_near += 1;
        }
        if n_near == 0 {
            return deepest;
        }
        for c in self.surface.link_clusters[link].clone() {
            let (range, cc, rc) = &self.surface.clusters[c];
            let cw = my_rot * cc.coords + my_origin;
            let c_local = Point3::from(rot.tr_mul(&(cw - origin)));
            // The solids this cluster can reach, with a lower bound of their distance at the
            // centre: a point `o` from the centre is at least that less `o` away.
            let mut cand = [0usize; MAX_CANDIDATES];
            let mut lower = [0.0; MAX_CANDIDATES];
            let mut n = 0;
            if overflow {
                n = usize::from(solids.clone().any(|k| !apart(k, &c_local, rc + margin)));
                lower[0] = Real::NEG_INFINITY;
            } else {
                for &k in &near[..n_near] {
                    if !apart(k, &c_local, rc + margin) {
                        cand[n] = k;
                        lower[n] = other_model.surface.lower_bound(k, &c_local) - margin - SLACK;
                        n += 1;
                    }
                }
            }
            if n == 0 {
                continue;
            }
            for k in range.clone() {
                let offset = self.surface.cluster_offsets[k];
                if lower[..n].iter().all(|&l| l > offset) {
                    continue;
                }
                let x = Point3::from(my_rot * self.surface.points[k].point.coords + my_origin);
                let local = Point3::from(rot.tr_mul(&(x.coords - origin)));
                let mut best: Option<(Real, Vector3<Real>, u32)> = None;
                if overflow {
                    best = other_model.surface.link_distance_within(other, &local, margin);
                } else {
                    for (&sk, &l) in cand[..n].iter().zip(&lower[..n]) {
                        if l > offset {
                            continue;
                        }
                        let reach = bounds[sk].1 + margin;
                        if (local - bounds[sk].0).norm_squared() > reach * reach {
                            continue;
                        }
                        if let Some((d, g, f)) = other_solids[sk].distance_within(&local, margin)
                            && best.is_none_or(|(b, _, _)| d < b)
                        {
                            best = Some((d, g, (sk - solids.start) as u32 * 4096 + f));
                        }
                    }
                }
                if let Some((d, g, feature)) = best {
                    deepest = deepest.max(-d);
                    out.push(SelfContact {
                        link,
                        other,
                        point: x,
                        distance: d,
                        normal: rot * g,
                        index: k,
                        feature,
                    });
                }
            }
        }
        deepest
    }

    /// Signed distance of the world point `p` to `link`'s collision geometry at the pose of
    /// `state` (negative inside), with the world outward direction; `None` for a link without
    /// collision geometry.
    pub fn surface_distance(
        &self,
        state: &KinematicState,
        link: usize,
        p: &Point3<Real>,
    ) -> Option<(Real, Vector3<Real>)> {
        let pose = &state.poses[link];
        let local = pose.inverse_transform_point(p);
        self.link_signed_distance(link, &local).map(|(d, g)| (d, pose.rotation * g))
    }

    /// Signed distance of `p` (in `link`'s frame) to the link's collision geometry (negative
    /// inside), with the outward direction in the link frame; `None` for a link without
    /// collision geometry.
    pub fn link_signed_distance(&self, link: usize, p: &Point3<Real>) -> Option<(Real, Vector3<Real>)> {
        self.surface.link_distance(link, p).map(|(d, g, _)| (d, g))
    }

    /// Surface points of this model's links closer than `margin` to (or inside) a link of
    /// `other` (another hand), into `out` (cleared first): `link` is this model's, `other` the
    /// other model's link. Both states after `forward`. Returns the largest penetration depth
    /// found (0 if none). Call it both ways for the symmetric check.
    pub fn surface_contacts_with(
        &self,
        state: &KinematicState,
        other: &KinematicModel,
        other_state: &KinematicState,
        margin: Real,
        out: &mut Vec<SelfContact>,
    ) -> Real {
        out.clear();
        let mut deepest: Real = 0.0;
        for (la, ca) in state.surface_bounds.iter().enumerate() {
            if self.surface.link_points[la].is_empty() {
                continue;
            }
            let ra = self.surface.bounds[la].1;
            for (lb, cb) in other_state.surface_bounds.iter().enumerate() {
                if other.surface.link_solids[lb].is_empty() {
                    continue;
                }
                let rb = other.surface.bounds[lb].1;
                if (ca - cb).norm() - ra - rb > margin {
                    continue;
                }
                deepest = deepest.max(self.link_contacts(state, la, other, other_state, lb, margin, out));
            }
        }
        deepest
    }

    /// Surface points of one link closer than `margin` to another link of the pair list
    /// [`KinematicModel::surface_pairs`] (both directions), into `out` (cleared first), at the
    /// pose of `state` after [`KinematicModel::forward`]. Returns the largest penetration depth
    /// found (0 if none).
    pub fn surface_self_contacts(
        &self,
        state: &KinematicState,
        margin: Real,
        out: &mut Vec<SelfContact>,
    ) -> Real {
        out.clear();
        let mut deepest: Real = 0.0;
        let centres = &state.surface_bounds;
        for &(a, b) in &self.surface_pairs {
            let (a, b) = (a as usize, b as usize);
            let (ra, rb) = (self.surface.bounds[a].1, self.surface.bounds[b].1);
            if (centres[a] - centres[b]).norm() - ra - rb > margin {
                continue;
            }
            deepest = deepest.max(self.link_contacts(state, a, self, state, b, margin, out));
            deepest = deepest.max(self.link_contacts(state, b, self, state, a, margin, out));
        }
        deepest
    }

    /// Sphere-proxy self-collision over [`KinematicModel::self_pairs`] for the link poses of
    /// `state` (after [`KinematicModel::forward`]; moves the spheres it needs itself). Link
    /// pairs whose bounding spheres are apart and farther than the closest pair so far are
    /// skipped, and square roots are taken only where a pair can matter, which keeps both
    /// results exact.
    pub fn self_collision(&self, state: &mut KinematicState) -> SelfCollision {
        for (i, (c, _)) in self.link_bounds.iter().enumerate() {
            state.bound_centers[i] = state.poses[i] * c;
            state.link_moved[i] = false;
        }
        let mut min_distance = Real::INFINITY;
        let mut penetration = 0.0;
        for lp in &self.link_pairs {
            let (la, lb) = (lp.a as usize, lp.b as usize);
            let bound = (state.bound_centers[la] - state.bound_centers[lb]).norm()
                - self.link_bounds[la].1
                - self.link_bounds[lb].1;
            if bound > 0.0 && bound >= min_distance {
                continue;
            }
            for l in [la, lb] {
                if !state.link_moved[l] {
                    state.link_moved[l] = true;
                    let pose = &state.poses[l];
                    let rot = pose.rotation.to_rotation_matrix();
                    for k in self.link_spheres[l].clone() {
                        state.sphere_centers[k] =
                            Point3::from(rot * self.spheres[k].center.coords + pose.translation.vector);
                    }
                }
            }
            // A link pair's sphere pairs are all of la's spheres against all of lb's.
            let c = &state.sphere_centers;
            let (cb, rb) = (state.bound_centers[lb], self.link_bounds[lb].1);
            for a in self.link_spheres[la].clone() {
                let (ca, ra) = (c[a], self.spheres[a].radius);
                let da = (ca - cb).norm() - ra - rb;
                if da > 0.0 && da >= min_distance {
                    continue;
                }
                for b in self.link_spheres[lb].clone() {
                    let rsum = ra + self.spheres[b].radius;
                    let d2 = (ca - c[b]).norm_squared();
                    let t = min_distance + rsum;
                    if d2 >= rsum * rsum && t > 0.0 && d2 >= t * t {
                        continue;
                    }
                    let d = d2.sqrt() - rsum;
                    min_distance = min_distance.min(d);
                    if d < 0.0 {
                        penetration -= d;
                    }
                }
            }
        }
        SelfCollision { min_distance, penetration }
    }
}
