//! Settling the grasp keyframe on the surface: each active finger opens along its line to the
//! pregrasp until its collision geoms are no deeper in the object's convex pieces than a target,
//! or, short of the surface, closes along its line to the squeeze until they touch.
//!
//! The optimizer measures penetration with sphere proxies inscribed in the links, and its last
//! stage presses the pads onto the surface; the collision geoms MuJoCo uses (convex meshes, boxes,
//! capsules) reach beyond the spheres, so the optimized grasp can sit millimetres inside the object
//! in the simulator's eyes. Here the depth is MuJoCo's own measure for convex shapes, the
//! penetration depth between each geom and each piece (GJK/EPA, parry), and only the finger's own
//! joints move (a joint shared with another fingertip, such as a wrist joint, stays), so the
//! contact set and the wrist are those the optimizer chose.

use hugs_hand::{ConvexGeom, Hand, KinematicState};
use nalgebra::{Isometry3, Vector3};
use parry3d_f64::math::{Pose, Rot3, Vector as PVector};
use parry3d_f64::shape::ConvexPolyhedron;

use crate::Real;
use crate::geometry::SceneGeometry;

/// Bisection steps along a finger's path (the depth is then within 1/2⁸ of the path's change).
const STEPS: usize = 8;

/// The object's convex pieces with their bounding spheres, world frame.
#[derive(Debug, Clone)]
pub(crate) struct PieceShapes {
    pieces: Vec<(ConvexPolyhedron, Vector3<Real>, Real)>,
}

impl PieceShapes {
    pub(crate) fn of(geo: &SceneGeometry) -> PieceShapes {
        let pieces = geo
            .solid()
            .pieces()
            .iter()
            .filter_map(|piece| {
                let v = &piece.mesh.vertices;
                let points: Vec<PVector> = v.iter().map(|p| PVector::new(p.x, p.y, p.z)).collect();
                let hull = ConvexPolyhedron::from_convex_hull(&points)?;
                let centre = v.iter().sum::<Vector3<Real>>() / v.len().max(1) as Real;
                let radius = v.iter().map(|p| (p - centre).norm()).fold(0.0, Real::max);
                Some((hull, centre, radius))
            })
            .collect();
        PieceShapes { pieces }
    }
}

/// MuJoCo's convex view of a geom (meshes are their hulls) and its bounding radius.
fn pose(iso: &Isometry3<Real>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(PVector::new(t.x, t.y, t.z), Rot3::from_xyzw(q.i, q.j, q.k, q.w))
}

/// How far beyond the surface [`overlap`] looks, metres: a finger farther away is "not near".
const REACH: Real = 0.02;

/// The largest overlap of the collision geoms of `links` with the pieces at the link poses of
/// `state`: the penetration depth (m) when a geom is inside, minus the gap to the nearest piece
/// when none is and the gap is at most `reach` ≤ [`REACH`], else −[`REACH`].
fn overlap(
    state: &KinematicState,
    links: &[usize],
    hand: &[Vec<ConvexGeom>],
    pieces: &PieceShapes,
    reach: Real,
) -> Real {
    let mut deepest: Real = -REACH;
    for &link in links {
        let link_pose = state.link_pose(link);
        for ConvexGeom { pose: geom_pose, shape, radius } in &hand[link] {
            let world = link_pose * geom_pose;
            let centre = world.translation.vector;
            let g = pose(&world);
            for (piece, c, r) in &pieces.pieces {
                if (centre - c).norm() > radius + r + reach {
                    continue;
                }
                let contact = parry3d_f64::query::contact(&g, &*shape.0, &Pose::IDENTITY, piece, reach);
                if let Ok(Some(contact)) = contact {
                    deepest = deepest.max(-contact.dist);
                }
            }
        }
    }
    deepest
}

/// One finger of a hand: the joints only it moves and the links they carry.
struct Finger {
    joints: Vec<usize>,
    links: Vec<usize>,
}

/// The finger of fingertip `tip`: the joints on its chain that no other fingertip's chain holds.
fn finger(hand: &Hand, tip: usize) -> Finger {
    let model = hand.model();
    let tips = hand.fingertips();
    let own: Vec<usize> = model.chain(tips[tip].link).collect();
    let joints: Vec<usize> = own
        .iter()
        .copied()
        .filter(|j| {
            !hand.locked_joints().contains(j)
                && tips.iter().enumerate().all(|(k, t)| k == tip || !model.chain(t.link).any(|i| i == *j))
        })
        .collect();
    let links = (0..model.links().len()).filter(|&l| model.chain(l).any(|j| joints.contains(&j))).collect();
    Finger { joints, links }
}

/// Settles each active finger of one hand at `base` on the object, its own joints only: a finger
/// whose geoms are deeper than `target` in the object opens along the straight line to its
/// pregrasp joints (to the open hand's, where the pregrasp does not clear it) by the least share
/// of the way that leaves it at most `target` deep; a finger that does not touch closes along the
/// line to its squeeze joints by the least share that brings it onto the surface. A finger
/// between the two, or that no share of its line settles, stays. Returns the settled joints.
#[allow(clippy::too_many_arguments)]
pub(crate) fn settle_hand(
    hand: &Hand,
    contacts: &[usize],
    base: &Isometry3<Real>,
    grasp: &[Real],
    pregrasp: &[Real],
    squeeze: &[Real],
    geo: &SceneGeometry,
    target: Real,
) -> Vec<Real> {
    let shapes = hand.model().convex_geoms();
    let pieces = geo.convex_pieces();
    let model = hand.model();
    let mut state = model.new_state();
    let mut q = grasp.to_vec();
    let mut feasible = q.clone();
    debug_assert!(target >= 0.0, "the settle's decisions need a target of at least 0");
    for &tip in contacts {
        let finger = finger(hand, tip);
        if finger.joints.is_empty() {
            continue;
        }
        // Every decision below compares the overlap with `target` ≥ 0 or with 0, so gaps need
        // not be measured: a finger apart from every piece counts as −REACH.
        let mut at = |to: &[Real], t: Real, q: &mut Vec<Real>| -> Real {
            for &j in &finger.joints {
                q[j] = grasp[j] + t * (to[j] - grasp[j]);
            }
            feasible.clone_from(q);
            hand.project_feasible(&mut feasible);
            model.forward(base, &feasible, &mut state);
            overlap(&state, &finger.links, shapes, pieces, 0.0)
        };
        let now = at(grasp, 0.0, &mut q);
        // The line, and whether it opens (a share must leave the finger no deeper than the
        // target) or closes (a share must bring it onto the surface).
        let (to, opening): (&[Real], bool) = if now > target {
            let to = if at(pregrasp, 1.0, &mut q) <= target { pregrasp } else { hand.open_qpos() };
            (to, true)
        } else if now < 0.0 {
            (squeeze, false)
        } else {
            continue;
        };
        let settled = |o: Real| if opening { o <= target } else { o >= 0.0 };
        if !settled(at(to, 1.0, &mut q)) {
            at(grasp, 0.0, &mut q);
            continue;
        }
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..STEPS {
            let mid = 0.5 * (lo + hi);
            if settled(at(to, mid, &mut q)) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        at(to, hi, &mut q);
    }
    hand.project_feasible(&mut q);
    q
}

/// The largest overlap of all of a hand's collision geoms with the object at `base`, `q`: the
/// deepest penetration, m, or minus the gap when nothing penetrates (at most 2 cm is looked at).
pub fn hand_overlap(hand: &Hand, base: &Isometry3<Real>, q: &[Real], geo: &SceneGeometry) -> Real {
    let shapes = hand.model().convex_geoms();
    let pieces = geo.convex_pieces();
    let mut state = hand.model().new_state();
    hand.model().forward(base, q, &mut state);
    let links: Vec<usize> = (0..hand.model().links().len()).collect();
    overlap(&state, &links, shapes, pieces, REACH)
}
