//! The bi-level optimizer: energies with analytic gradients through the hand Jacobians, Adam on
//! wrist poses and joints, staged contact targets, pregrasp / grasp / squeeze.

use std::time::Instant;

use hugs_hand::{Hand, KinematicState, pose_from_xyzq, pose_to_xyzq};
use hugs_schemas::{ContactMode, GraspRow, HandPose, PriorMethod};
use nalgebra::{Isometry3, Matrix3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{OptimConfig, SqueezeBalance, Stage};
use crate::fc::{FcContact, FcEval, ForceClosure, pure_forces};
use crate::geometry::{SceneGeometry, stable_hash};
use crate::init::{HandPlacement, given_initial, sample_initial};
use crate::{OptimError, Real};

/// The hands of an attempt: one (single-hand modes) or a right and a left (bimanual).
#[derive(Debug, Clone, Copy)]
pub enum Hands<'a> {
    /// One hand (right or left, as its config says).
    Single(&'a Hand),
    /// Right and left.
    Both(&'a Hand, &'a Hand),
}

impl<'a> Hands<'a> {
    /// The hands as a list, right first.
    pub fn list(&self) -> Vec<&'a Hand> {
        match *self {
            Hands::Single(h) => vec![h],
            Hands::Both(r, l) => vec![r, l],
        }
    }
}

/// Identifies one attempt; together with the config it determines the output bit for bit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttemptKey {
    /// Run seed.
    pub run_seed: u64,
    /// Scene id.
    pub scene_id: String,
    /// Attempt index within the scene.
    pub attempt: u32,
}

impl AttemptKey {
    /// The attempt's own seed, a stable hash of (run seed, scene id, attempt index).
    pub fn seed(&self) -> u64 {
        stable_hash(&[&self.run_seed.to_le_bytes(), self.scene_id.as_bytes(), &self.attempt.to_le_bytes()])
    }
}

/// Energy terms at one configuration (weighted, as optimized).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Terms {
    /// Weighted force-closure Φ.
    pub force_closure: Real,
    /// Weighted contact-distance energy.
    pub contact_distance: Real,
    /// Weighted pad-alignment energy.
    pub contact_alignment: Real,
    /// Weighted hand–object penetration energy.
    pub penetration: Real,
    /// Weighted self and hand–hand penetration energy.
    pub self_penetration: Real,
    /// Weighted table energy.
    pub table: Real,
    /// Joint-limit violation (sum of squares, radians²; 0 after projection).
    pub joint_limits: Real,
    /// Unweighted Φ (bimanual: Φ_global + Φ_right + Φ_left).
    pub phi: Real,
    /// Unweighted Φ of all active contacts together (bimanual: Φ_global).
    pub phi_global: Real,
}

impl Terms {
    /// Sum of the weighted terms.
    pub fn total(&self) -> Real {
        self.force_closure
            + self.contact_distance
            + self.contact_alignment
            + self.penetration
            + self.self_penetration
            + self.table
    }
}

/// One hand's variables and buffers.
#[derive(Debug, Clone)]
pub struct Slot<'a> {
    /// The hand.
    pub hand: &'a Hand,
    /// Wrist (base) pose.
    pub base: Isometry3<Real>,
    /// Joint vector.
    pub q: Vec<Real>,
    /// Active fingertips (indices into `hand.fingertips()`).
    pub contacts: Vec<usize>,
    /// Gradient: [translation 3, rotation 3 (left perturbation), joints].
    pub grad: Vec<Real>,
    state: KinematicState,
}

impl<'a> Slot<'a> {
    /// A slot at `base` with joints `q` and the contacts of `mode`.
    pub fn new(hand: &'a Hand, mode: ContactMode, base: Isometry3<Real>, q: Vec<Real>) -> Self {
        let dof = hand.model().dof();
        Slot {
            hand,
            base,
            q,
            contacts: hand.mode_contacts(mode).to_vec(),
            grad: vec![0.0; 6 + dof],
            state: hand.model().new_state(),
        }
    }

    /// Kinematic state after the last evaluation.
    pub fn state(&self) -> &KinematicState {
        &self.state
    }

    /// Adds the gradient `g` of a world point `x` on link `link`.
    fn add_point_grad(&mut self, link: usize, x: &Vector3<Real>, g: &Vector3<Real>) {
        let t = self.base.translation.vector;
        self.grad[0] += g.x;
        self.grad[1] += g.y;
        self.grad[2] += g.z;
        let r = (x - t).cross(g);
        self.grad[3] += r.x;
        self.grad[4] += r.y;
        self.grad[5] += r.z;
        let model = self.hand.model();
        for j in model.chain(link) {
            let (o, a) = model.joint_axis_world(&self.state, j);
            let col = match model.joints()[j].kind {
                hugs_hand::JointKind::Hinge => a.cross(&(x - o.coords)),
                hugs_hand::JointKind::Slide => a,
            };
            self.grad[6 + j] += col.dot(g);
        }
    }
}

impl Slot<'_> {
    /// Adds the gradient `g` of a world direction `d` fixed to link `link`.
    fn add_direction_grad(&mut self, link: usize, d: &Vector3<Real>, g: &Vector3<Real>) {
        let r = d.cross(g);
        self.grad[3] += r.x;
        self.grad[4] += r.y;
        self.grad[5] += r.z;
        let model = self.hand.model();
        for j in model.chain(link) {
            if model.joints()[j].kind == hugs_hand::JointKind::Hinge {
                let (_, a) = model.joint_axis_world(&self.state, j);
                self.grad[6 + j] += a.cross(d).dot(g);
            }
        }
    }
}

/// Reusable evaluator of the energy (one per thread).
#[derive(Debug)]
pub struct Energy {
    fc: ForceClosure,
    /// Cached QP solutions per force-closure group (bimanual: global, right, left), with the
    /// contacts they were solved for.
    cache: Vec<Option<(FcEval, Vec<FcContact>)>>,
    /// Wall time spent per part, seconds: [QP, SDF+contacts, FK, collisions].
    pub profile: [f64; 4],
    /// Scratch for the surface self contacts of one hand.
    self_contacts: Vec<hugs_hand::SelfContact>,
}

/// Width of the quadratic core of the contact-distance energy, metres.
const HUBER: Real = 0.0005;

/// Contact data gathered in one evaluation.
struct ContactData {
    slot: usize,
    link: usize,
    x: Vector3<Real>,
    /// Pad normal (into the object) in the world.
    n_tip: Vector3<Real>,
    d: Real,
    g: Vector3<Real>,
    h: Matrix3<Real>,
    /// ‖∇d‖ (floored) and the surface's inward unit normal n = −∇d/‖∇d‖.
    gn: Real,
    n_in: Vector3<Real>,
}

impl ContactData {
    /// (dn/dx)ᵀ v for the inward normal n = −∇d/‖∇d‖: dn/dx = −(I − n̂n̂ᵀ)H/‖∇d‖ with
    /// n̂ = ∇d/‖∇d‖, so (dn/dx)ᵀ v = −H(I − n̂n̂ᵀ)v/‖∇d‖.
    fn normal_pullback(&self, v: &Vector3<Real>) -> Vector3<Real> {
        let nhat = -self.n_in;
        let proj = Matrix3::identity() - nhat * nhat.transpose();
        -(self.h * (proj * v)) / self.gn
    }
}

impl Energy {
    /// An evaluator for `config`.
    pub fn new(config: &OptimConfig) -> Self {
        Energy {
            fc: ForceClosure::new(config.fc, pure_forces()),
            cache: Vec::new(),
            profile: [0.0; 4],
            self_contacts: Vec::new(),
        }
    }

    /// QP solves so far.
    pub fn qp_solves(&self) -> u64 {
        self.fc.solves
    }

    /// Forgets cached QP solutions (a new attempt).
    pub fn reset(&mut self) {
        self.cache.clear();
    }

    /// Evaluates the energy at the slots' current variables and fills their gradients.
    /// `stage` gives the contact-distance target and the weight multipliers; `solve_qp`
    /// re-solves the QPs (otherwise the cached optimal forces are reused).
    pub fn evaluate(
        &mut self,
        slots: &mut [Slot<'_>],
        geo: &SceneGeometry,
        config: &OptimConfig,
        stage: &Stage,
        solve_qp: bool,
    ) -> Terms {
        let target = stage.target;
        let fc_weight = stage.fc_weight;
        let w = &config.weights;
        let inv_l2 = 1.0 / (config.length_scale * config.length_scale);
        let mut terms = Terms::default();
        let t0 = Instant::now();
        for s in slots.iter_mut() {
            s.grad.iter_mut().for_each(|g| *g = 0.0);
            let model = s.hand.model();
            // Joint limits are kept by projection after every step; this measures what is left
            // (it is 0 unless the caller set joints outside their limits).
            for (j, q) in s.q.iter().enumerate() {
                if let Some((lo, hi)) = model.joints()[j].limits {
                    let v = (lo - q).max(q - hi).max(0.0);
                    terms.joint_limits += v * v;
                }
            }
            model.forward(&s.base, &s.q, &mut s.state);
            model.update_spheres(&mut s.state);
            model.update_surface(&mut s.state);
        }
        let t1 = Instant::now();
        self.profile[2] += (t1 - t0).as_secs_f64();

        // Active contacts.
        let mut contacts = Vec::new();
        for (si, s) in slots.iter().enumerate() {
            for &k in &s.contacts {
                let tip = &s.hand.fingertips()[k];
                let pose = s.state.link_pose(tip.link);
                let x = (pose * tip.point).coords;
                let n_tip = pose.rotation * tip.normal.into_inner();
                let (d, g, h) = geo.sdf(&x);
                let gn = g.norm().max(1e-12);
                contacts.push(ContactData { slot: si, link: tip.link, x, n_tip, d, g, h, gn, n_in: -g / gn });
            }
        }
        // Contact distance.
        let mut grad_x: Vec<Vector3<Real>> = vec![Vector3::zeros(); contacts.len()];
        let mut grad_n: Vec<Vector3<Real>> = vec![Vector3::zeros(); contacts.len()];
        for ((c, gx), gn_tip) in contacts.iter().zip(grad_x.iter_mut()).zip(grad_n.iter_mut()) {
            // Pad alignment: the pad normal along the surface's inward normal, so the pad, not
            // the finger's tip or side, meets the object: w (1 − n_tip · n_in).
            if w.contact_alignment > 0.0 {
                terms.contact_alignment += w.contact_alignment * (1.0 - c.n_tip.dot(&c.n_in));
                *gn_tip -= w.contact_alignment * c.n_in;
                *gx += c.normal_pullback(&(-w.contact_alignment * c.n_tip));
            }
            let e = c.d - target;
            // Pseudo-Huber: linear in the distance beyond 0.5 mm, so the pull does not fade
            // as a fingertip approaches the surface.
            let wd = w.contact_distance * stage.contact_weight / config.length_scale;
            let root = (e * e + HUBER * HUBER).sqrt();
            terms.contact_distance += wd * (root - HUBER);
            *gx += wd * e / root * c.g;
        }
        let t2 = Instant::now();
        self.profile[1] += (t2 - t1).as_secs_f64();

        // Force closure: groups of contact indices.
        if fc_weight > 0.0 && !contacts.is_empty() {
            let groups: Vec<Vec<usize>> = if slots.len() == 2 {
                let all: Vec<usize> = (0..contacts.len()).collect();
                let r: Vec<usize> = (0..contacts.len()).filter(|&i| contacts[i].slot == 0).collect();
                let l: Vec<usize> = (0..contacts.len()).filter(|&i| contacts[i].slot == 1).collect();
                vec![all, r, l]
            } else {
                vec![(0..contacts.len()).collect()]
            };
            if self.cache.len() != groups.len() {
                self.cache = vec![None; groups.len()];
            }
            let s = geo.half_diagonal;
            for (gi, group) in groups.iter().enumerate() {
                let fcc: Vec<FcContact> = group
                    .iter()
                    .map(|&i| FcContact { p: (contacts[i].x - geo.com) / s, n: contacts[i].n_in })
                    .collect();
                // Reuse the cached optimal forces only while the contacts stay close to where
                // they were solved for (a trust region); otherwise re-solve.
                let close = |cached: &[FcContact]| {
                    cached.len() == fcc.len()
                        && cached.iter().zip(&fcc).all(|(a, b)| {
                            (a.p - b.p).norm() * s <= config.qp_trust_distance
                                && (a.n - b.n).norm() <= config.qp_trust_normal
                        })
                };
                let eval = match (&self.cache[gi], solve_qp) {
                    (Some((prev, cached)), false) if close(cached) => {
                        self.fc.evaluate_fixed(&fcc, &prev.solutions)
                    }
                    _ => {
                        let e = self.fc.solve(&fcc, self.cache[gi].as_ref().map(|c| &c.0));
                        self.cache[gi] = Some((e.clone(), fcc.clone()));
                        e
                    }
                };
                terms.phi += eval.value;
                if gi == 0 {
                    terms.phi_global = eval.value;
                }
                let wf = w.force_closure * fc_weight;
                terms.force_closure += wf * eval.value;
                for (slot_i, &i) in group.iter().enumerate() {
                    let via_n = contacts[i].normal_pullback(&eval.grad_n[slot_i]);
                    grad_x[i] += wf * (eval.grad_p[slot_i] / s + via_n);
                }
            }
        }
        let t3 = Instant::now();
        self.profile[0] += (t3 - t2).as_secs_f64();
        for ((c, g), gn) in contacts.iter().zip(&grad_x).zip(&grad_n) {
            slots[c.slot].add_point_grad(c.link, &c.x, g);
            if *gn != Vector3::zeros() {
                slots[c.slot].add_direction_grad(c.link, &c.n_tip, gn);
            }
        }

        // Spheres: object (SDF and surface points), table.
        for s in slots.iter_mut() {
            let model = s.hand.model();
            for (k, sphere) in model.spheres().iter().enumerate() {
                let c = s.state.sphere_centers()[k].coords;
                let r = sphere.radius;
                let (d, g, _) = geo.sdf(&c);
                let mut gc = Vector3::zeros();
                if d < r {
                    let pen = r - d;
                    terms.penetration += w.penetration * pen * pen * inv_l2;
                    gc -= 2.0 * w.penetration * pen * inv_l2 * g;
                    // Object surface points inside this sphere (thin parts the grid smooths out).
                    for o in &geo.points {
                        let v = o - c;
                        let dist2 = v.norm_squared();
                        if dist2 < r * r {
                            let dist = dist2.sqrt().max(1e-12);
                            let pen = r - dist;
                            terms.penetration +=
                                w.penetration * pen * pen * inv_l2 / geo.points.len() as Real;
                            gc += 2.0 * w.penetration * pen * inv_l2 / geo.points.len() as Real * v / dist;
                        }
                    }
                }
                if c.z < r {
                    let pen = r - c.z;
                    terms.table += w.table * pen * pen * inv_l2;
                    gc.z -= 2.0 * w.table * pen * inv_l2;
                }
                if gc != Vector3::zeros() {
                    s.add_point_grad(sphere.link, &c, &gc);
                }
            }
        }
        // Self penetration per hand: surface points of one link inside another link's real
        // collision geometry (the link pairs MuJoCo collides that are apart in the open hand).
        // The sphere proxies are inscribed in the links and miss most of this (the real
        // surface reaches 2–15 mm beyond them), so the lift test used to find fingers
        // overlapping where the proxies saw a gap. Touching is allowed; overlap is not.
        let clearance = |h: &Hand| config.self_margin.max(h.config().self_clearance);
        for s in slots.iter_mut() {
            let model = s.hand.model();
            let margin = clearance(s.hand);
            model.surface_self_contacts(&s.state, margin, &mut self.self_contacts);
            for c in &self.self_contacts {
                let (e, g) = overlap_penalty(c, margin, w.self_penetration, inv_l2);
                terms.self_penetration += e;
                s.add_point_grad(c.link, &c.point.coords, &g);
                s.add_point_grad(c.other, &c.point.coords, &(-g));
            }
        }
        // Hand–hand penetration: surface points of either hand inside the other's links.
        if slots.len() == 2 {
            let (left, right) = slots.split_at_mut(1);
            let (a, b) = (&mut left[0], &mut right[0]);
            for flip in [false, true] {
                let (p, q) = if flip { (&mut *b, &mut *a) } else { (&mut *a, &mut *b) };
                let margin = clearance(p.hand).max(clearance(q.hand));
                p.hand.model().surface_contacts_with(
                    &p.state,
                    q.hand.model(),
                    &q.state,
                    margin,
                    &mut self.self_contacts,
                );
                for c in &self.self_contacts {
                    let (e, g) = overlap_penalty(c, margin, w.self_penetration, inv_l2);
                    terms.self_penetration += e;
                    p.add_point_grad(c.link, &c.point.coords, &g);
                    q.add_point_grad(c.other, &c.point.coords, &(-g));
                }
            }
        }
        self.profile[3] += t3.elapsed().as_secs_f64();
        terms
    }
}

/// Energy w·depth²/l² of a surface point `depth` = margin − distance inside another link's
/// clearance, and its gradient with respect to the point (on the point's link; the other link
/// gets the opposite).
fn overlap_penalty(c: &hugs_hand::SelfContact, margin: Real, w: Real, inv_l2: Real) -> (Real, Vector3<Real>) {
    let pen = margin - c.distance;
    (w * pen * pen * inv_l2, -2.0 * w * pen * inv_l2 * c.normal)
}

/// Measured quality of a configuration (exact distances to the mesh).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Quality {
    /// Φ of all active contacts together from a fresh QP solve (bimanual: Φ_global; the
    /// per-hand terms shape the optimization but a large object need not be held by each hand
    /// alone).
    pub fc_residual: Real,
    /// Largest penetration of a hand sphere into the object, metres (0 if none).
    pub max_penetration: Real,
    /// Largest |distance| of an active fingertip pad point from the surface, metres.
    pub max_contact_distance: Real,
    /// Deepest point of one link of a hand inside another link of the same hand (the real
    /// collision geoms), metres (0 if none). Reported, not a convergence criterion: a grasp
    /// row has no column for it, and statistics recount convergence from the rows.
    pub max_self_penetration: Real,
}

/// Result of one attempt.
#[derive(Debug, Clone)]
pub struct Attempt {
    /// The grasp row (simulation columns empty).
    pub row: GraspRow,
    /// Measured quality at the grasp.
    pub quality: Quality,
    /// Whether the grasp meets the config's thresholds.
    pub converged: bool,
    /// QP solves used.
    pub qp_solves: u64,
    /// Total energy (grasp stage weights, contact target 0) at the initialization.
    pub initial_energy: Real,
}

#[derive(Debug, Clone)]
struct Adam {
    m: Vec<Real>,
    v: Vec<Real>,
    t: i32,
}

impl Adam {
    fn new(n: usize) -> Self {
        Adam { m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    /// Returns the step for gradient `g` and per-coordinate rates `lr`.
    fn step(&mut self, g: &[Real], lr: &[Real], out: &mut [Real]) {
        const B1: Real = 0.9;
        const B2: Real = 0.999;
        self.t += 1;
        let c1 = 1.0 - B1.powi(self.t);
        let c2 = 1.0 - B2.powi(self.t);
        for i in 0..g.len() {
            self.m[i] = B1 * self.m[i] + (1.0 - B1) * g[i];
            self.v[i] = B2 * self.v[i] + (1.0 - B2) * g[i] * g[i];
            out[i] = -lr[i] * (self.m[i] / c1) / ((self.v[i] / c2).sqrt() + 1e-12);
        }
    }
}

/// Runs `iters` Adam iterations on `slots`.
#[allow(clippy::too_many_arguments)]
fn run_stage(
    energy: &mut Energy,
    slots: &mut [Slot<'_>],
    adams: &mut [Adam],
    geo: &SceneGeometry,
    config: &OptimConfig,
    stage: &Stage,
    range: std::ops::Range<u32>,
    total: u32,
) {
    let wrist_scale = stage.wrist_rate;
    let r = &config.rates;
    let mut step = Vec::new();
    let mut lr = Vec::new();
    for it in range {
        let every = if slots.len() == 2 { config.bimanual_qp_every } else { config.qp_every };
        let solve = it % every.max(1) == 0;
        let terms = energy.evaluate(slots, geo, config, stage, solve);
        if it % 25 == 0 {
            tracing::trace!(
                it,
                target = stage.target,
                phi = terms.phi,
                dist = terms.contact_distance,
                pen = terms.penetration,
                selfp = terms.self_penetration,
                table = terms.table,
                "iteration"
            );
        }
        let decay = r.final_fraction.powf(it as Real / total.max(1) as Real);
        for (s, adam) in slots.iter_mut().zip(adams.iter_mut()) {
            let n = s.grad.len();
            lr.clear();
            lr.extend([r.translation * wrist_scale * decay; 3]);
            lr.extend([r.rotation * wrist_scale * decay; 3]);
            lr.extend(std::iter::repeat_n(r.joints * decay, n - 6));
            for &j in s.hand.locked_joints() {
                s.grad[6 + j] = 0.0;
            }
            step.resize(n, 0.0);
            adam.step(&s.grad, &lr, &mut step);
            s.base.translation.vector += Vector3::new(step[0], step[1], step[2]);
            let dr = UnitQuaternion::from_scaled_axis(Vector3::new(step[3], step[4], step[5]));
            s.base.rotation = dr * s.base.rotation;
            s.base.rotation.renormalize();
            for (q, d) in s.q.iter_mut().zip(&step[6..]) {
                *q += d;
            }
            s.hand.project_feasible(&mut s.q);
        }
    }
}

/// Exact quality of the slots' configuration (a fresh evaluation at contact target 0).
pub fn measure(
    energy: &mut Energy,
    slots: &mut [Slot<'_>],
    geo: &SceneGeometry,
    config: &OptimConfig,
) -> Quality {
    energy.reset();
    let terms = energy.evaluate(slots, geo, config, &Stage::new(0.0, 1.0), true);
    quality(&terms, slots, geo)
}

/// Exact penetration and contact distances of the slots as last evaluated into `terms`.
fn quality(terms: &Terms, slots: &[Slot<'_>], geo: &SceneGeometry) -> Quality {
    let mut q = Quality { fc_residual: terms.phi_global, ..Quality::default() };
    for s in slots.iter() {
        for (k, sphere) in s.hand.model().spheres().iter().enumerate() {
            let c = s.state.sphere_centers()[k].coords;
            let (d, _, _) = geo.sdf(&c);
            // Only spheres near the surface need the exact distance.
            if d < sphere.radius + 0.01 {
                let pen = sphere.radius - geo.exact_distance(&c);
                if pen > 0.001 {
                    tracing::trace!(link = s.hand.model().links()[sphere.link].name, pen, "penetration");
                }
                q.max_penetration = q.max_penetration.max(pen);
            }
        }
        let model = s.hand.model();
        let mut contacts = Vec::new();
        let depth = model.surface_self_contacts(&s.state, 0.0, &mut contacts);
        q.max_self_penetration = q.max_self_penetration.max(depth);
        for &k in &s.contacts {
            let tip = &s.hand.fingertips()[k];
            let x = (s.state.link_pose(tip.link) * tip.point).coords;
            let d = geo.exact_distance(&x);
            tracing::trace!(tip = tip.name, d, "contact");
            q.max_contact_distance = q.max_contact_distance.max(d.abs());
        }
    }
    q
}

/// Squeeze joints of every slot at its grasp (its kinematic state up to date): q + Σ_k J_kᵀ f_k /
/// kp over the slot's active fingertips k, the joint offsets at which the hand's position
/// actuators (gain kp) push fingertip k into the object with force f_k, made feasible. Locked
/// joints stay. The forces follow the config's [`SqueezeBalance`] (bimanual: its own setting):
/// F = `squeeze_force` along each pad normal, or from the friction-cone forces with a summed
/// normal force of F per fingertip that best carry the object's weight, solved over all hands'
/// contacts together (their normal shares along the pad normals, or the forces themselves).
/// Where that solve fails the equal forces are used.
fn squeezes(slots: &[Slot<'_>], geo: &SceneGeometry, config: &OptimConfig) -> Vec<Vec<Real>> {
    let force = config.squeeze_force;
    let balance = if slots.len() == 2 { config.bimanual_squeeze_balance } else { config.squeeze_balance };
    let frames: Vec<(Vec<hugs_hand::ContactPoint>, hugs_hand::ContactFrames)> = slots
        .iter()
        .map(|slot| {
            let hand = slot.hand;
            let contacts: Vec<_> = slot.contacts.iter().map(|&k| hand.fingertips()[k].clone()).collect();
            let mut f = hugs_hand::ContactFrames::new(contacts.len(), hand.model().dof());
            hand.model().contact_frames(slot.state(), &contacts, &mut f);
            (contacts, f)
        })
        .collect();
    let pads: Vec<Vector3<Real>> = frames.iter().flat_map(|(c, f)| f.normals[..c.len()].to_vec()).collect();
    let equal = || pads.iter().map(|n| n * force).collect::<Vec<_>>();
    let all: Vec<Vector3<Real>> = match balance {
        SqueezeBalance::Equal => equal(),
        SqueezeBalance::Balanced | SqueezeBalance::Lift => {
            let fcc: Vec<FcContact> = frames
                .iter()
                .flat_map(|(c, f)| f.points[..c.len()].iter().map(|p| p.coords))
                .map(|x| {
                    let (_, g, _) = geo.sdf(&x);
                    FcContact { p: (x - geo.com) / geo.half_diagonal, n: -g / g.norm().max(1e-12) }
                })
                .collect();
            let total = force * fcc.len() as Real;
            let weight = geo.mass * GRAVITY;
            match crate::fc::squeeze_forces(&fcc, config.fc.mu, config.fc.regularization, total, weight) {
                Some(f) if balance == SqueezeBalance::Lift => f,
                Some(f) => {
                    f.iter().zip(&fcc).zip(&pads).map(|((f, c), pad)| pad * c.n.dot(f).max(0.0)).collect()
                }
                None => equal(),
            }
        }
    };
    let mut it = all.into_iter();
    let forces: Vec<Vec<Vector3<Real>>> =
        frames.iter().map(|(c, _)| it.by_ref().take(c.len()).collect()).collect();
    slots
        .iter()
        .zip(frames.iter().zip(&forces))
        .map(|(slot, ((_, frames), forces))| {
            let hand = slot.hand;
            let kp = hand.finger_kp();
            let mut q = slot.q.clone();
            for (k, f) in forces.iter().enumerate() {
                let tau = frames.point_jacobians[k].transpose() * f;
                for (j, t) in tau.iter().enumerate() {
                    if !hand.locked_joints().contains(&j) {
                        q[j] += t / kp;
                    }
                }
            }
            hand.project_feasible(&mut q);
            q
        })
        .collect()
}

/// Standard gravity, m/s² (MuJoCo's default).
const GRAVITY: Real = 9.81;

/// Recomputes a row's squeeze joints from its grasp with `config`'s squeeze settings (the same
/// function [`optimize_attempt`] uses), for comparing squeeze settings on the same grasps.
pub fn squeeze_row(
    hands: Hands<'_>,
    mode: ContactMode,
    geo: &SceneGeometry,
    config: &OptimConfig,
    row: &mut GraspRow,
) -> Result<(), OptimError> {
    let list = hands.list();
    let poses: Vec<&mut HandPose> = match (list.len(), row.right.as_mut(), row.left.as_mut()) {
        (2, Some(r), Some(l)) => vec![r, l],
        (1, Some(r), None) | (1, None, Some(r)) => vec![r],
        _ => {
            return Err(OptimError::Input(format!(
                "the row's hands do not match the {} hand(s) given",
                list.len()
            )));
        }
    };
    let mut slots: Vec<Slot<'_>> = list
        .iter()
        .zip(&poses)
        .map(|(h, p)| Slot::new(h, mode, pose_from_xyzq(&p.grasp_wrist), p.grasp_qpos.clone()))
        .collect();
    for s in slots.iter_mut() {
        if s.q.len() != s.hand.model().dof() {
            return Err(OptimError::Input(format!(
                "{} joints for {}'s {}",
                s.q.len(),
                s.hand.name(),
                s.hand.model().dof()
            )));
        }
        s.hand.model().forward(&s.base, &s.q, &mut s.state);
    }
    for (p, q) in poses.into_iter().zip(squeezes(&slots, geo, config)) {
        p.squeeze_qpos = q;
    }
    Ok(())
}

/// Runs one attempt: heuristic initialization, optimization, pregrasp/grasp/squeeze.
pub fn optimize_attempt(
    hands: Hands<'_>,
    mode: ContactMode,
    geo: &SceneGeometry,
    config: &OptimConfig,
    key: &AttemptKey,
    energy: &mut Energy,
) -> Result<Attempt, OptimError> {
    optimize_attempt_from(hands, mode, geo, config, key, energy, None)
}

/// [`optimize_attempt`] from given initial base poses (one per hand, right first: the learned
/// prior's wrists), jittered for each probe; `None`: the heuristic initialization.
pub fn optimize_attempt_from(
    hands: Hands<'_>,
    mode: ContactMode,
    geo: &SceneGeometry,
    config: &OptimConfig,
    key: &AttemptKey,
    energy: &mut Energy,
    initial: Option<&[Isometry3<Real>]>,
) -> Result<Attempt, OptimError> {
    let start = Instant::now();
    let list = hands.list();
    if mode.is_bimanual() != (list.len() == 2) {
        return Err(OptimError::Input(format!(
            "mode {mode} needs {} hand(s), got {}",
            if mode.is_bimanual() { 2 } else { 1 },
            list.len()
        )));
    }
    let seed = key.seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    energy.reset();
    let solves0 = energy.qp_solves();
    let n = config.iterations.max(1);
    let first = config.stages.first().copied().unwrap_or_else(|| Stage::new(0.0, 1.0));
    let probes = if mode.is_bimanual() { config.init.bimanual_probes } else { config.init.probes }.max(1);
    let probe_iters = if probes > 1 {
        config.init.probe_iterations.min(((first.until * n as Real).round() as u32).min(n))
    } else {
        0
    };
    // Probes: several initializations, each run for a few iterations of the first stage; the
    // attempt continues from the one with the lowest energy (all from the attempt's own seed).
    let mut best: Option<(Real, Real, Vec<Slot<'_>>, Vec<Adam>)> = None;
    for _ in 0..probes {
        let placements: Vec<HandPlacement> = match initial {
            Some(bases) if bases.len() == list.len() => {
                given_initial(&list, bases, geo, &config.init, &mut rng)
            }
            Some(bases) => {
                return Err(OptimError::Input(format!(
                    "{} initial wrist pose(s) for {} hand(s)",
                    bases.len(),
                    list.len()
                )));
            }
            None => sample_initial(&list, mode, geo, &config.init, &mut rng),
        };
        let mut slots: Vec<Slot<'_>> = list
            .iter()
            .zip(placements)
            .map(|(h, p)| {
                let mut q = p.q;
                for (j, v) in q.iter_mut().enumerate() {
                    if !h.locked_joints().contains(&j) {
                        *v += rng.random_range(-config.init.jitter_joints..=config.init.jitter_joints);
                    }
                }
                h.project_feasible(&mut q);
                Slot::new(h, mode, p.base, q)
            })
            .collect();
        energy.reset();
        let e_init = energy.evaluate(&mut slots, geo, config, &Stage::new(0.0, 1.0), true).total();
        energy.reset();
        let mut adams: Vec<Adam> = slots.iter().map(|s| Adam::new(s.grad.len())).collect();
        let mode_stage = if mode.is_bimanual() { config.bimanual_grasp } else { first };
        run_stage(energy, &mut slots, &mut adams, geo, config, &mode_stage, 0..probe_iters, n);
        energy.reset();
        let e = energy.evaluate(&mut slots, geo, config, &mode_stage, true).total();
        if best.as_ref().is_none_or(|b| e < b.0) {
            best = Some((e, e_init, slots, adams));
        }
    }
    let Some((_, initial_energy, mut slots, mut adams)) = best else {
        return Err(OptimError::Input("no initialization".into()));
    };
    energy.reset();
    let snapshot = |slots: &[Slot<'_>]| -> Vec<(Isometry3<Real>, Vec<Real>)> {
        slots.iter().map(|s| (s.base, s.q.clone())).collect()
    };
    let (pregrasp, grasp);
    let mut iterations = n + probe_iters * (probes as u32 - 1);
    if !mode.is_bimanual() {
        let mut begin = probe_iters;
        let mut pre = None;
        let stages = &config.stages;
        for (si, stage) in stages.iter().enumerate() {
            let end = ((stage.until * n as Real).round() as u32).clamp(begin, n);
            run_stage(energy, &mut slots, &mut adams, geo, config, stage, begin..end, n);
            if si + 2 == stages.len() {
                pre = Some(snapshot(&slots));
            }
            begin = end;
        }
        grasp = snapshot(&slots);
        pregrasp = pre.unwrap_or_else(|| grasp.clone());
    } else {
        // Bimanual: the in-contact grasp first, then the pregrasp from it. (Staging the grasp
        // targets as for one hand measured worse: 35 % against 51 % converged.)
        run_stage(energy, &mut slots, &mut adams, geo, config, &config.bimanual_grasp, probe_iters..n, n);
        grasp = snapshot(&slots);
        let extra = ((config.bimanual_pregrasp_fraction * n as Real).round() as u32).max(1);
        let mut adams2: Vec<Adam> = slots.iter().map(|s| Adam::new(s.grad.len())).collect();
        let pre_stage =
            Stage { fc_weight: 0.0, wrist_rate: 0.0, ..Stage::new(config.pregrasp_distance, 1.0) };
        run_stage(energy, &mut slots, &mut adams2, geo, config, &pre_stage, 0..extra, extra);
        pregrasp = snapshot(&slots);
        iterations += extra;
        for (s, (b, q)) in slots.iter_mut().zip(&grasp) {
            s.base = *b;
            s.q.clone_from(q);
        }
    }
    // Final energies and exact quality at the grasp.
    energy.reset();
    let terms = energy.evaluate(&mut slots, geo, config, &Stage::new(0.0, 1.0), true);
    let quality = quality(&terms, &slots, geo);
    let converged =
        config.thresholds.met(quality.fc_residual, quality.max_penetration, quality.max_contact_distance);
    let mut poses = Vec::new();
    for (i, (_, sq)) in slots.iter().zip(squeezes(&slots, geo, config)).enumerate() {
        let (pb, pq) = &pregrasp[i];
        let (gb, gq) = &grasp[i];
        poses.push(HandPose {
            pregrasp_wrist: pose_to_xyzq(pb),
            grasp_wrist: pose_to_xyzq(gb),
            squeeze_wrist: pose_to_xyzq(gb),
            pregrasp_qpos: pq.clone(),
            grasp_qpos: gq.clone(),
            squeeze_qpos: sq,
        });
    }
    let (right, left) = match (hands, poses.len()) {
        (Hands::Both(..), 2) => {
            let l = poses.pop();
            (poses.pop(), l)
        }
        (Hands::Single(h), _) if h.side() == hugs_hand::Side::Left => (None, poses.pop()),
        _ => (poses.pop(), None),
    };
    let family = list[0].name().split('-').next().unwrap_or(list[0].name()).to_string();
    let row = GraspRow {
        right,
        left,
        energy_total: terms.total(),
        energy_force_closure: terms.force_closure,
        energy_contact_distance: terms.contact_distance + terms.contact_alignment,
        energy_penetration: terms.penetration,
        energy_self_penetration: terms.self_penetration,
        energy_table: terms.table,
        energy_joint_limits: terms.joint_limits,
        fc_residual: quality.fc_residual,
        max_penetration_m: quality.max_penetration,
        max_contact_distance_m: quality.max_contact_distance,
        iterations,
        optimize_time_s: start.elapsed().as_secs_f64(),
        ..GraspRow::new("", "", "", &key.scene_id, key.attempt, seed, &family, mode, PriorMethod::HeurFix)
    };
    Ok(Attempt { row, quality, converged, qp_solves: energy.qp_solves() - solves0, initial_energy })
}
