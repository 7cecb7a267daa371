//! The energy the optimizer descends and its analytic gradients through the hand Jacobians:
//! force closure Φ (clarabel cone programs, envelope-theorem gradients), contact distance and pad
//! alignment, penetration of the object and the table, self and hand–hand penetration, joint
//! limits.

use std::time::Instant;

use hugs_hand::{Hand, KinematicState};
use hugs_schemas::ContactMode;
use nalgebra::{Isometry3, Matrix3, Vector3};

use crate::Real;
use crate::config::{OptimConfig, Stage};
use crate::fc::{FcContact, FcEval, ForceClosure, pure_forces};
use crate::geometry::SceneGeometry;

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
    pub(crate) state: KinematicState,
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
    /// Wall time spent per part, seconds: [QP, SDF+contacts, FK, collisions: spheres, surface
    /// points, hand overlap].
    pub profile: [f64; 6],
    /// Scratch for the surface self contacts of one hand.
    self_contacts: Vec<hugs_hand::SelfContact>,
    /// Scratch of one evaluation, kept for the next: the active contacts, their gradients
    /// (point, pad normal) and the force-closure groups.
    scratch: Scratch,
    /// Scratch of [`Energy::force_closure`]: one group's contacts as the program takes them.
    fc_contacts: Vec<FcContact>,
}

#[derive(Debug, Default)]
struct Scratch {
    contacts: Vec<ContactData>,
    grad_x: Vec<Vector3<Real>>,
    grad_n: Vec<Vector3<Real>>,
    groups: Vec<Vec<usize>>,
}

/// Width of the quadratic core of the contact-distance energy, metres.
const HUBER: Real = 0.0005;

/// Contact data gathered in one evaluation.
#[derive(Debug)]
struct ContactData {
    slot: usize,
    link: usize,
    x: Vector3<Real>,
    /// Pad normal (into the object) in the world.
    n_tip: Vector3<Real>,
    /// The exact signed distance to the solid and its gradient (the contact-distance term: a
    /// grid cell of a large object is centimetres wide, and the pad must meet the surface MuJoCo
    /// collides, not the interpolant's).
    d: Real,
    g: Vector3<Real>,
    /// The grid's Hessian, ‖∇d‖ (floored) and the surface's inward unit normal n = −∇d/‖∇d‖
    /// (smooth across the pieces' edges, for pad alignment and the force-closure normals).
    h: Matrix3<Real>,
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
            profile: [0.0; 6],
            self_contacts: Vec::new(),
            scratch: Scratch::default(),
            fc_contacts: Vec::new(),
        }
    }

    /// The force-closure solver (its counters; recording the programs it is given).
    pub fn force_closure_mut(&mut self) -> &mut ForceClosure {
        &mut self.fc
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
        let mut terms = Terms::default();
        let t0 = Instant::now();
        move_hands(slots, config.weights.surface_penetration != 0.0, &mut terms);
        let t1 = Instant::now();
        self.profile[2] += (t1 - t0).as_secs_f64();
        let Scratch { mut contacts, mut grad_x, mut grad_n, mut groups } = std::mem::take(&mut self.scratch);
        active_contacts(slots, geo, &mut contacts);
        contact_terms(&contacts, config, stage, &mut terms, &mut grad_x, &mut grad_n);
        let t2 = Instant::now();
        self.profile[1] += (t2 - t1).as_secs_f64();
        if stage.fc_weight > 0.0 && !contacts.is_empty() {
            fc_groups(&contacts, slots.len(), &mut groups);
            self.force_closure(
                &groups,
                &contacts,
                geo,
                config,
                stage.fc_weight,
                solve_qp,
                &mut grad_x,
                &mut terms,
            );
        }
        let t3 = Instant::now();
        self.profile[0] += (t3 - t2).as_secs_f64();
        for ((c, g), gn) in contacts.iter().zip(&grad_x).zip(&grad_n) {
            slots[c.slot].add_point_grad(c.link, &c.x, g);
            if *gn != Vector3::zeros() {
                slots[c.slot].add_direction_grad(c.link, &c.n_tip, gn);
            }
        }
        self.scratch = Scratch { contacts, grad_x, grad_n, groups };
        sphere_terms(slots, geo, config, &mut terms);
        let t4 = Instant::now();
        surface_terms(slots, geo, config, &mut terms);
        let t5 = Instant::now();
        self.hand_overlap(slots, config, &mut terms);
        self.profile[3] += (t4 - t3).as_secs_f64();
        self.profile[4] += (t5 - t4).as_secs_f64();
        self.profile[5] += t5.elapsed().as_secs_f64();
        terms
    }

    /// Force closure Φ of each contact group, its weighted energy and its gradient with respect to
    /// the contact points (added to `grad_x`). The optimal forces of a group are reused while its
    /// contacts stay within the trust region of where they were solved for, unless `solve_qp`.
    #[allow(clippy::too_many_arguments)]
    fn force_closure(
        &mut self,
        groups: &[Vec<usize>],
        contacts: &[ContactData],
        geo: &SceneGeometry,
        config: &OptimConfig,
        fc_weight: Real,
        solve_qp: bool,
        grad_x: &mut [Vector3<Real>],
        terms: &mut Terms,
    ) {
        let w = &config.weights;
        if self.cache.len() != groups.len() {
            self.cache = vec![None; groups.len()];
        }
        let s = geo.half_diagonal;
        let mut fcc = std::mem::take(&mut self.fc_contacts);
        for (gi, group) in groups.iter().enumerate() {
            fcc.clear();
            fcc.extend(
                group.iter().map(|&i| FcContact { p: (contacts[i].x - geo.com) / s, n: contacts[i].n_in }),
            );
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
        self.fc_contacts = fcc;
    }

    /// Self penetration per hand, and hand–hand penetration of two: surface points of one link
    /// inside another link's real collision geometry, within the hand's clearance (the link
    /// pairs MuJoCo collides that are apart in the open hand). The sphere proxies are inscribed
    /// in the links and miss most of this, the real surface reaching 2–15 mm beyond them.
    /// Touching is allowed; overlap is not.
    fn hand_overlap(&mut self, slots: &mut [Slot<'_>], config: &OptimConfig, terms: &mut Terms) {
        let w = &config.weights;
        let inv_l2 = 1.0 / (config.length_scale * config.length_scale);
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
    }
}

/// Clears the slots' gradients, measures what is left outside the joint limits (kept by
/// projection after every step, so 0 unless the caller set joints outside them) and moves the
/// hands: forward kinematics, spheres, and the surface points where `surface_points`.
fn move_hands(slots: &mut [Slot<'_>], surface_points: bool, terms: &mut Terms) {
    for s in slots.iter_mut() {
        s.grad.iter_mut().for_each(|g| *g = 0.0);
        let model = s.hand.model();
        for (j, q) in s.q.iter().enumerate() {
            if let Some((lo, hi)) = model.joints()[j].limits {
                let v = (lo - q).max(q - hi).max(0.0);
                terms.joint_limits += v * v;
            }
        }
        model.forward(&s.base, &s.q, &mut s.state);
        model.update_spheres(&mut s.state);
        if surface_points {
            model.update_surface(&mut s.state);
        }
    }
}

/// The active fingertips of every slot, with the object's distance at their pad points, into
/// `contacts` (cleared first).
fn active_contacts(slots: &[Slot<'_>], geo: &SceneGeometry, contacts: &mut Vec<ContactData>) {
    contacts.clear();
    for (si, s) in slots.iter().enumerate() {
        for &k in &s.contacts {
            let tip = &s.hand.fingertips()[k];
            let pose = s.state.link_pose(tip.link);
            let x = (pose * tip.point).coords;
            let n_tip = pose.rotation * tip.normal.into_inner();
            let (_, grid_g, h) = geo.sdf(&x);
            let (d, g) = geo.exact_distance_gradient(&x);
            let gn = grid_g.norm().max(1e-12);
            contacts.push(ContactData {
                slot: si,
                link: tip.link,
                x,
                n_tip,
                d,
                g,
                h,
                gn,
                n_in: -grid_g / gn,
            });
        }
    }
}

/// Contact distance (pseudo-Huber in the distance beyond the stage's target, so that the pull
/// does not fade as a fingertip approaches the surface) and pad alignment (the pad normal along
/// the surface's inward normal, so that the pad, not the finger's tip or side, meets the object:
/// w (1 − n_tip · n_in)). The gradients with respect to each contact's point and pad normal go
/// to `grad_x` and `grad_n` (overwritten).
fn contact_terms(
    contacts: &[ContactData],
    config: &OptimConfig,
    stage: &Stage,
    terms: &mut Terms,
    grad_x: &mut Vec<Vector3<Real>>,
    grad_n: &mut Vec<Vector3<Real>>,
) {
    let w = &config.weights;
    grad_x.clear();
    grad_x.resize(contacts.len(), Vector3::zeros());
    grad_n.clear();
    grad_n.resize(contacts.len(), Vector3::zeros());
    for ((c, gx), gn_tip) in contacts.iter().zip(grad_x.iter_mut()).zip(grad_n.iter_mut()) {
        if w.contact_alignment > 0.0 {
            terms.contact_alignment += w.contact_alignment * (1.0 - c.n_tip.dot(&c.n_in));
            *gn_tip -= w.contact_alignment * c.n_in;
            *gx += c.normal_pullback(&(-w.contact_alignment * c.n_tip));
        }
        let e = c.d - stage.target;
        let wd = w.contact_distance * stage.contact_weight / config.length_scale;
        let root = (e * e + HUBER * HUBER).sqrt();
        terms.contact_distance += wd * (root - HUBER);
        *gx += wd * e / root * c.g;
    }
}

/// The contact groups whose force closure is measured: all contacts of one hand; for two hands
/// all of them together, the right hand's and the left hand's.
/// Into `groups` (overwritten, its vectors reused).
fn fc_groups(contacts: &[ContactData], hands: usize, groups: &mut Vec<Vec<usize>>) {
    groups.resize_with(if hands == 2 { 3 } else { 1 }, Vec::new);
    for g in groups.iter_mut() {
        g.clear();
    }
    groups[0].extend(0..contacts.len());
    if hands == 2 {
        groups[1].extend((0..contacts.len()).filter(|&i| contacts[i].slot == 0));
        groups[2].extend((0..contacts.len()).filter(|&i| contacts[i].slot == 1));
    }
}

/// The hands' spheres against the object (its SDF and, for a sphere inside it, the object's
/// surface points inside the sphere: thin parts the grid smooths out) and the table.
fn sphere_terms(slots: &mut [Slot<'_>], geo: &SceneGeometry, config: &OptimConfig, terms: &mut Terms) {
    let w = &config.weights;
    let inv_l2 = 1.0 / (config.length_scale * config.length_scale);
    for s in slots.iter_mut() {
        let model = s.hand.model();
        for (k, sphere) in model.spheres().iter().enumerate() {
            let c = s.state.sphere_centers()[k].coords;
            let r = sphere.radius;
            let (d, g) = geo.sdf_gradient(&c);
            let mut gc = Vector3::zeros();
            if d < r {
                let pen = r - d;
                terms.penetration += w.penetration * pen * pen * inv_l2;
                gc -= 2.0 * w.penetration * pen * inv_l2 * g;
                for o in &geo.points {
                    let v = o - c;
                    let dist2 = v.norm_squared();
                    if dist2 < r * r {
                        let dist = dist2.sqrt().max(1e-12);
                        let pen = r - dist;
                        terms.penetration += w.penetration * pen * pen * inv_l2 / geo.points.len() as Real;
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
}

/// The hands' surface points (on the collision geoms MuJoCo collides) inside the object or
/// below the table: the spheres are inscribed in the links, and the real surface reaches
/// millimetres beyond them where it meets the object. The depth is the solid's own (the
/// deepest piece's), not the grid's. A link whose points' bounding sphere is clear of the
/// object (by the grid, with a cell to spare) and of the table is skipped.
fn surface_terms(slots: &mut [Slot<'_>], geo: &SceneGeometry, config: &OptimConfig, terms: &mut Terms) {
    let w = &config.weights;
    if w.surface_penetration == 0.0 {
        return;
    }
    let inv_l2 = 1.0 / (config.length_scale * config.length_scale);
    for s in slots.iter_mut() {
        let model = s.hand.model();
        for link in 0..model.links().len() {
            let range = model.link_surface(link);
            if range.is_empty() {
                continue;
            }
            let (c, r) = model.link_surface_bound(link);
            let centre = (s.state.link_pose(link) * c).coords;
            let near_table = centre.z < r;
            if !near_table && geo.grid().eval(&centre).0 > r + geo.grid().cell() {
                continue;
            }
            for k in range {
                let x = s.state.surface_points()[k].coords;
                let mut gx = Vector3::zeros();
                // Exact: the grid's cells are centimetres wide on a large object.
                if let Some((d, g)) = geo.solid().inside_distance_gradient(&x) {
                    terms.penetration += w.surface_penetration * d * d * inv_l2;
                    gx += 2.0 * w.surface_penetration * d * inv_l2 * g;
                }
                if x.z < 0.0 {
                    terms.table += w.surface_penetration * x.z * x.z * inv_l2;
                    gx.z += 2.0 * w.surface_penetration * x.z * inv_l2;
                }
                if gx != Vector3::zeros() {
                    s.add_point_grad(link, &x, &gx);
                }
            }
        }
    }
}

/// Energy w·depth²/l² of a surface point `depth` = margin − distance inside another link's
/// clearance, and its gradient with respect to the point (on the point's link; the other link
/// gets the opposite).
fn overlap_penalty(c: &hugs_hand::SelfContact, margin: Real, w: Real, inv_l2: Real) -> (Real, Vector3<Real>) {
    let pen = margin - c.distance;
    (w * pen * pen * inv_l2, -2.0 * w * pen * inv_l2 * c.normal)
}
