//! The bi-level optimizer: energies with analytic gradients through the hand Jacobians, Adam on
//! wrist poses and joints, staged contact targets, pregrasp / grasp / squeeze.

use std::time::Instant;

use hugs_hand::{Hands, pose_from_xyzq, pose_to_xyzq};
use hugs_schemas::{ContactMode, GraspRow, HandPose, PriorMethod};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{OptimConfig, SqueezeBalance, Stage};
use crate::energy::{Energy, Slot, Terms};
use crate::fc::FcContact;
use crate::geometry::{SceneGeometry, stable_hash};
use crate::init::{HandPlacement, given_initial, sample_initial};
use crate::{OptimError, Real};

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
            let (d, _) = geo.sdf_gradient(&c);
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
                    let (_, g) = geo.sdf_gradient(&x);
                    FcContact { p: (x - geo.com) / geo.half_diagonal, n: -g / g.norm().max(1e-12) }
                })
                .collect();
            let total = force * fcc.len() as Real;
            let weight = geo.mass * GRAVITY;
            match crate::fc::squeeze_forces(&fcc, &config.fc, total, weight) {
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
            return Err(OptimError::RowHands { given: list.len() });
        }
    };
    let mut slots: Vec<Slot<'_>> = list
        .iter()
        .zip(&poses)
        .map(|(h, p)| Slot::new(h, mode, pose_from_xyzq(&p.grasp_wrist), p.grasp_qpos.clone()))
        .collect();
    for s in slots.iter_mut() {
        if s.q.len() != s.hand.model().dof() {
            return Err(OptimError::JointCount {
                hand: s.hand.name().to_string(),
                given: s.q.len(),
                dof: s.hand.model().dof(),
            });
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
    let cpu_start = hugs_schemas::thread_cpu_seconds();
    let list = hands.list();
    if mode.is_bimanual() != (list.len() == 2) {
        return Err(OptimError::HandCount { mode, given: list.len() });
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
                return Err(OptimError::InitialWrists { given: bases.len(), hands: list.len() });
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
        return Err(OptimError::NoInitialization);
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
        // targets as for one hand converges less often.)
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
    for (s, (b, q)) in slots.iter_mut().zip(&grasp) {
        s.base = *b;
        s.q.clone_from(q);
        s.hand.model().forward(&s.base, &s.q, &mut s.state);
    }
    // The grasp settled on the surface as MuJoCo's geoms see it (each active finger alone,
    // opening towards the pregrasp or closing towards the squeeze).
    if config.settle_depth >= 0.0 {
        let pressed = squeezes(&slots, geo, config);
        for ((s, (_, pq)), sq) in slots.iter_mut().zip(&pregrasp).zip(&pressed) {
            let settled = crate::settle::settle_hand(
                s.hand,
                &s.contacts,
                &s.base,
                &s.q,
                pq,
                sq,
                geo,
                config.settle_depth,
            );
            s.q = settled;
        }
    }
    let grasp: Vec<(Isometry3<Real>, Vec<Real>)> = snapshot(&slots);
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
    let hand: Vec<&str> = list.iter().map(|h| h.name()).collect();
    let hand = hand.join("+");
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
        optimize_cpu_s: hugs_schemas::thread_cpu_seconds() - cpu_start,
        ..GraspRow::new("", "", "", &key.scene_id, key.attempt, seed, &hand, mode, PriorMethod::HeurFix)
    };
    Ok(Attempt { row, quality, converged, qp_solves: energy.qp_solves() - solves0, initial_energy })
}
