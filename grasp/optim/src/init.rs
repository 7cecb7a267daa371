//! Heuristic initialization (docs/design.md §5): convex-hull wrist sampling, palm facing the object,
//! collision-filtered, jittered; bimanual mirror pairing of the left hand to the right.

use hugs_hand::{Hand, KinematicState};
use hugs_schemas::ContactMode;
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::Real;
use crate::config::InitParams;
use crate::geometry::SceneGeometry;

/// Initial wrist pose and joints of one hand.
#[derive(Debug, Clone)]
pub struct HandPlacement {
    /// Base pose in the world frame.
    pub base: Isometry3<Real>,
    /// Open-hand joint vector.
    pub q: Vec<Real>,
}

/// A point on the expanded hull with its outward normal.
#[derive(Debug, Clone, Copy)]
pub struct Candidate {
    /// Point on the expanded hull.
    pub point: Vector3<Real>,
    /// Outward unit normal.
    pub normal: Vector3<Real>,
}

/// Samples `n` area-uniform points on the object's hull expanded by `distance` along its vertex
/// normals.
pub fn hull_candidates(
    geo: &SceneGeometry,
    distance: Real,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Candidate> {
    let hull = &geo.hull;
    let mut vn = vec![Vector3::zeros(); hull.vertices.len()];
    for f in &hull.faces {
        let [a, b, c] = f.map(|i| hull.vertices[i as usize]);
        let area_n = (b - a).cross(&(c - a));
        for &i in f {
            vn[i as usize] += area_n;
        }
    }
    let expanded: Vec<Vector3<Real>> = hull
        .vertices
        .iter()
        .zip(&vn)
        .map(|(v, n)| v + n.try_normalize(1e-18).unwrap_or_else(Vector3::z) * distance)
        .collect();
    let mut cumulative = Vec::with_capacity(hull.faces.len());
    let mut total = 0.0;
    for f in &hull.faces {
        let [a, b, c] = f.map(|i| expanded[i as usize]);
        total += 0.5 * (b - a).cross(&(c - a)).norm();
        cumulative.push(total);
    }
    let mut out = Vec::with_capacity(n);
    if total <= 0.0 {
        return out;
    }
    for _ in 0..n {
        let u = rng.random::<Real>() * total;
        let k = cumulative.partition_point(|&c| c < u).min(hull.faces.len() - 1);
        let [a, b, c] = hull.faces[k].map(|i| expanded[i as usize]);
        let (mut r1, mut r2) = (rng.random::<Real>(), rng.random::<Real>());
        if r1 + r2 > 1.0 {
            r1 = 1.0 - r1;
            r2 = 1.0 - r2;
        }
        let point = a + (b - a) * r1 + (c - a) * r2;
        let normal = (b - a).cross(&(c - a)).try_normalize(1e-18).unwrap_or_else(Vector3::z);
        out.push(Candidate { point, normal });
    }
    out
}

/// The hand point placed on the sampled hull point and the palm-outward direction, both in the
/// base frame at the open hand.
fn hand_anchor(hand: &Hand, mode: ContactMode, params: &InitParams) -> (Vector3<Real>, Vector3<Real>) {
    let model = hand.model();
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), hand.preshape_qpos(), &mut st);
    let (palm, outward) = hand.palm();
    let palm_pose = st.link_pose(palm);
    let mcp = hand.index_mcp().translation.vector;
    let palm_centre = 0.5 * (palm_pose.translation.vector + mcp);
    let tips = hand.mode_contacts(mode);
    let mut pads = Vector3::zeros();
    for &k in tips {
        let tip = &hand.fingertips()[k];
        pads += (st.link_pose(tip.link) * tip.point).coords;
    }
    if !tips.is_empty() {
        pads /= tips.len() as Real;
    } else {
        pads = palm_centre;
    }
    let anchor = palm_centre + params.anchor_to_fingertips * (pads - palm_centre);
    (anchor, palm_pose.rotation * outward.into_inner())
}

/// Base pose that puts `anchor` on `c.point` with the palm facing into the object, rolled by
/// `roll` about the approach direction.
fn place(anchor: &Vector3<Real>, outward: &Vector3<Real>, c: &Candidate, roll: Real) -> Isometry3<Real> {
    let approach = -c.normal;
    let align = UnitQuaternion::rotation_between(outward, &approach)
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&perpendicular(outward), std::f64::consts::PI));
    let rot = UnitQuaternion::from_axis_angle(&Unit::new_normalize(approach), roll) * align;
    Isometry3::from_parts(Translation3::from(c.point - rot * anchor), rot)
}

fn perpendicular(v: &Vector3<Real>) -> Unit<Vector3<Real>> {
    let other = if v.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    Unit::new_normalize(v.cross(&other))
}

/// Summed penetration (metres) of the hand's spheres into the object and the table with the
/// base at `base` and joints `q`; 0 when the hand is clear of both.
pub fn open_hand_penetration(hand: &Hand, base: &Isometry3<Real>, q: &[Real], geo: &SceneGeometry) -> Real {
    penetration(hand, base, q, geo, &mut hand.model().new_state())
}

/// [`open_hand_penetration`] in the scratch state `st` (of `hand`'s model): the probes of one
/// placement share one.
fn penetration(
    hand: &Hand,
    base: &Isometry3<Real>,
    q: &[Real],
    geo: &SceneGeometry,
    st: &mut KinematicState,
) -> Real {
    let model = hand.model();
    model.forward(base, q, st);
    model.update_spheres(st);
    let mut pen = 0.0;
    for (s, c) in model.spheres().iter().zip(st.sphere_centers()) {
        let (d, _) = geo.sdf_gradient(&c.coords);
        pen += (s.radius - d).max(0.0) + (s.radius - c.z).max(0.0);
    }
    pen
}

fn jitter(base: &Isometry3<Real>, params: &InitParams, rng: &mut ChaCha8Rng) -> Isometry3<Real> {
    let mut g = || {
        // Box–Muller normal deviate.
        let u1: Real = rng.random::<Real>().max(1e-300);
        let u2: Real = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let dt = Vector3::new(g(), g(), g()) * params.jitter_translation;
    let dr = Vector3::new(g(), g(), g()) * params.jitter_rotation;
    let rot = UnitQuaternion::from_scaled_axis(dr) * base.rotation;
    Isometry3::from_parts(Translation3::from(base.translation.vector + dt), rot)
}

/// Picks a collision-free placement among candidates for one hand (the least-colliding one if
/// none is free), trying them in random order.
fn pick(
    hand: &Hand,
    mode: ContactMode,
    geo: &SceneGeometry,
    params: &InitParams,
    cands: &[Candidate],
    rng: &mut ChaCha8Rng,
) -> (usize, Isometry3<Real>) {
    let (anchor, outward) = hand_anchor(hand, mode, params);
    let q = hand.preshape_qpos();
    let mut best = (Real::INFINITY, 0, Isometry3::identity());
    let start = rng.random_range(0..cands.len().max(1));
    let mut st = hand.model().new_state();
    for off in 0..cands.len() {
        let i = (start + off) % cands.len();
        let roll = rng.random_range(0.0..2.0 * std::f64::consts::PI);
        let base = jitter(&place(&anchor, &outward, &cands[i], roll), params, rng);
        let pen = penetration(hand, &base, q, geo, &mut st);
        if pen < best.0 {
            best = (pen, i, base);
        }
        if pen == 0.0 {
            break;
        }
    }
    (best.1, best.2)
}

/// Step of [`back_off`], metres.
pub const BACKOFF_STEP: Real = 0.005;

/// Moves `base` back against the way its palm faces, in steps of [`BACKOFF_STEP`] up to `max`
/// metres, until the hand at joints `q` is clear of the object and the table
/// ([`open_hand_penetration`] 0). Returns the first clear pose, else the least-penetrating one
/// seen (the given pose when none is better); the rotation is kept.
///
/// A learned wrist is where a closed hand held the object, so the open hand there often reaches
/// into it; the optimizer starts far better from just outside.
pub fn back_off(
    hand: &Hand,
    base: &Isometry3<Real>,
    q: &[Real],
    geo: &SceneGeometry,
    max: Real,
) -> Isometry3<Real> {
    let mut st = hand.model().new_state();
    let mut best = (penetration(hand, base, q, geo, &mut st), *base);
    if best.0 == 0.0 || max <= 0.0 {
        return *base;
    }
    let back = -(base.rotation * hand.palm_outward_in_base());
    let steps = (max / BACKOFF_STEP + 1e-9).floor() as u32;
    for k in 1..=steps {
        let moved = Isometry3::from_parts(
            Translation3::from(base.translation.vector + back * (BACKOFF_STEP * k as Real)),
            base.rotation,
        );
        let pen = penetration(hand, &moved, q, geo, &mut st);
        if pen < best.0 {
            best = (pen, moved);
        }
        if pen == 0.0 {
            break;
        }
    }
    best.1
}

/// Initial placements from given base poses (the learned prior's wrists): jittered, open hands,
/// each backed off out of the object and the table ([`back_off`], at most
/// `params.given_backoff`).
pub fn given_initial(
    hands: &[&Hand],
    bases: &[Isometry3<Real>],
    geo: &SceneGeometry,
    params: &InitParams,
    rng: &mut ChaCha8Rng,
) -> Vec<HandPlacement> {
    hands
        .iter()
        .zip(bases)
        .map(|(h, b)| {
            let q = h.preshape_qpos();
            let base = back_off(h, &jitter(b, params, rng), q, geo, params.given_backoff);
            HandPlacement { base, q: q.to_vec() }
        })
        .collect()
}

/// Initial placements for the attempt's hands (right first).
pub fn sample_initial(
    hands: &[&Hand],
    mode: ContactMode,
    geo: &SceneGeometry,
    params: &InitParams,
    rng: &mut ChaCha8Rng,
) -> Vec<HandPlacement> {
    let cands = hull_candidates(geo, params.distance, params.candidates.max(1), rng);
    if cands.is_empty() {
        return hands
            .iter()
            .map(|h| HandPlacement {
                base: Isometry3::translation(geo.com.x, geo.com.y, geo.com.z + 0.1),
                q: h.preshape_qpos().to_vec(),
            })
            .collect();
    }
    let (ri, right) = pick(hands[0], mode, geo, params, &cands, rng);
    let mut out = vec![HandPlacement { base: right, q: hands[0].preshape_qpos().to_vec() }];
    if let Some(left_hand) = hands.get(1) {
        // Mirror the right point's xy about the mean xy of the candidates, keep z; the nearest
        // candidate (on the far side) hosts the left hand, oriented by its own normal.
        let mean: Vector3<Real> = cands.iter().map(|c| c.point).sum::<Vector3<Real>>() / cands.len() as Real;
        let p = cands[ri].point;
        let mirrored = Point3::new(2.0 * mean.x - p.x, 2.0 * mean.y - p.y, p.z);
        let mut order: Vec<usize> = (0..cands.len()).collect();
        order.sort_by(|&a, &b| {
            let da = (cands[a].point - mirrored.coords).norm_squared();
            let db = (cands[b].point - mirrored.coords).norm_squared();
            da.total_cmp(&db).then(a.cmp(&b))
        });
        let near: Vec<Candidate> = order.iter().take(8).map(|&i| cands[i]).collect();
        let (_, left) = pick(left_hand, mode, geo, params, &near, rng);
        out.push(HandPlacement { base: left, q: left_hand.preshape_qpos().to_vec() });
    }
    out
}
