//! The lift-test protocol: initial checks, pregrasp → grasp → squeeze → lift → hold, with
//! per-step divergence and self-collision checks, and the verdict; and DexGraspBench's
//! force-closure test after the same initial checks.

use hugs_hand::Side;
use hugs_mujoco::mujoco_rs::prelude::*;
use hugs_schemas::{ContactMode, FailureReason, GraspRow, HandPose};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::{Protocol, Real, SimError};

use super::assembly::side_name;
use super::{ContactSummary, LiftScene, Owner, Phase, SimData, SimOutcome, TOUCH_DISTANCE, Touch};

impl LiftScene {
    /// The hand poses of `row` for this scene's slots, checked: present, of the right length,
    /// finite, with unit-normalizable quaternions.
    pub(super) fn poses<'r>(&self, row: &'r GraspRow) -> Result<Vec<&'r HandPose>, String> {
        let mut out = Vec::new();
        for slot in &self.slots {
            let pose = match slot.side {
                Side::Right => row.right.as_ref(),
                Side::Left => row.left.as_ref(),
            }
            .ok_or_else(|| format!("the row has no {} hand", side_name(slot.side)))?;
            for (what, q) in [
                ("pregrasp", &pose.pregrasp_qpos),
                ("grasp", &pose.grasp_qpos),
                ("squeeze", &pose.squeeze_qpos),
            ] {
                if q.len() != slot.dof {
                    return Err(format!("{what} joints: {} values for a hand of {}", q.len(), slot.dof));
                }
                if q.iter().any(|v| !v.is_finite()) {
                    return Err(format!("{what} joints are not finite"));
                }
            }
            for (what, w) in [
                ("pregrasp", &pose.pregrasp_wrist),
                ("grasp", &pose.grasp_wrist),
                ("squeeze", &pose.squeeze_wrist),
            ] {
                let qn = (w[3] * w[3] + w[4] * w[4] + w[5] * w[5] + w[6] * w[6]).sqrt();
                if w.iter().any(|v| !v.is_finite()) || !(0.5..=2.0).contains(&qn) {
                    return Err(format!("{what} wrist pose {w:?} is not a pose"));
                }
            }
            out.push(pose);
        }
        let expect_left = self.slots.iter().any(|s| s.side == Side::Left);
        let expect_right = self.slots.iter().any(|s| s.side == Side::Right);
        if (row.left.is_some() && !expect_left) || (row.right.is_some() && !expect_right) {
            return Err("the row has a hand this scene does not".into());
        }
        Ok(out)
    }

    /// Sets qpos (and ctrl) of the hands to a phase's wrist poses and joints, the object at its
    /// scene pose, velocities zero; runs `mj_forward`.
    pub(super) fn set_state(
        &self,
        data: &mut SimData,
        wrists: &[[Real; 7]],
        joints: &[&[Real]],
        reference: Option<&[[Real; 6]]>,
    ) {
        data.reset();
        let qpos = data.qpos_mut();
        let p = self.object_pose.translation.vector;
        let q = self.object_pose.rotation.quaternion();
        qpos[self.object_qpos..self.object_qpos + 7].copy_from_slice(&[p.x, p.y, p.z, q.w, q.i, q.j, q.k]);
        let mut ctrl_values = Vec::new();
        for (k, slot) in self.slots.iter().enumerate() {
            let base = base_coordinates(&wrists[k], &slot.root_offset, reference.map(|r| &r[k]));
            qpos[slot.base_qpos..slot.base_qpos + 6].copy_from_slice(&base);
            for (j, adr) in slot.joint_qpos.iter().enumerate() {
                if let Some(a) = adr {
                    qpos[*a] = joints[k][j];
                }
            }
            ctrl_values.push(base);
        }
        let ctrl = data.ctrl_mut();
        for (k, slot) in self.slots.iter().enumerate() {
            ctrl[slot.base_ctrl..slot.base_ctrl + 6].copy_from_slice(&ctrl_values[k]);
            for (j, c) in slot.joint_ctrl.iter().enumerate() {
                if let Some(c) = c {
                    ctrl[*c] = joints[k][j];
                }
            }
        }
        data.forward();
    }

    /// Contacts of the current state: (largest hand–object or hand–hand penetration, largest
    /// penetration between links of one hand).
    pub(super) fn penetrations(&self, data: &SimData) -> (Real, Real) {
        let s = self.contacts(data);
        (s.cross, s.own)
    }

    /// What the contacts of the current state say.
    pub(super) fn contacts(&self, data: &SimData) -> ContactSummary {
        let mut s = ContactSummary::default();
        for c in data.contact() {
            let a = self.geom_owner[c.geom[0] as usize];
            let b = self.geom_owner[c.geom[1] as usize];
            match (a, b) {
                (Owner::Hand(_), Owner::Object) | (Owner::Object, Owner::Hand(_)) => s.object_held = true,
                (Owner::World, Owner::Object) | (Owner::Object, Owner::World) => s.object_on_table = true,
                _ => {}
            }
            let depth = -c.dist;
            if depth <= 0.0 {
                continue;
            }
            match (a, b) {
                (Owner::Hand(i), Owner::Hand(j)) if i == j => s.own = s.own.max(depth),
                (Owner::Hand(_), Owner::Hand(_))
                | (Owner::Hand(_), Owner::Object)
                | (Owner::Object, Owner::Hand(_)) => s.cross = s.cross.max(depth),
                _ => {}
            }
        }
        s
    }

    pub(super) fn pose_of(&self, data: &SimData, body: usize) -> Isometry3<Real> {
        let p = data.xpos()[body];
        let q = data.xquat()[body];
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
        )
    }

    /// Sets the ctrl of every hand to `a + t (b − a)` (base and joints).
    pub(super) fn set_ctrl(&self, data: &mut SimData, a: &[Vec<Real>], b: &[Vec<Real>], t: Real) {
        let ctrl = data.ctrl_mut();
        for (k, slot) in self.slots.iter().enumerate() {
            for i in 0..6 {
                ctrl[slot.base_ctrl + i] = a[k][i] + t * (b[k][i] - a[k][i]);
            }
            for (j, c) in slot.joint_ctrl.iter().enumerate() {
                if let Some(c) = c {
                    ctrl[*c] = a[k][6 + j] + t * (b[k][6 + j] - a[k][6 + j]);
                }
            }
        }
    }

    /// Runs the lift test of one grasp row (docs/design.md §7):
    ///
    /// 1. invalid input (missing hand, wrong joint count, non-finite values) → `invalid-input`;
    /// 2. at the grasp and at the pregrasp configuration, hand–object or hand–hand penetration
    ///    over `max_initial_penetration` → `initial-penetration`; links of one hand penetrating
    ///    each other over `self_collision_depth` → `self-collision`; with `grasp_check`, at the
    ///    grasp a hand geom deeper than `max_grasp_penetration` in the object (MuJoCo's geom
    ///    distance) → `initial-penetration`, and fewer than `min_grasp_tips` of a hand's active
    ///    fingertips within [`TOUCH_DISTANCE`] of it ([`LiftScene::touches`]) → `no-contact`;
    /// 3. from the pregrasp state the position targets move to the grasp (`close_s`), to the
    ///    squeeze (`squeeze_s`), then the bases rise by `lift_height` (`lift_s`) and hold
    ///    (`hold_s`); self collision at any step ends the test (`self-collision`), and a non-finite
    ///    or exploding state or a MuJoCo warning ends it as `unstable`; once the lift has begun,
    ///    an object that has rested on the table untouched by any hand for `drop_exit_s` ends it
    ///    as `dropped` (the metrics are those of that step);
    /// 4. the object must have risen at least `min_lift_fraction · lift_height` (else `dropped`),
    ///    and its pose relative to the (right) palm may differ from the one at the grasp
    ///    configuration by less than `max_position_deviation` (else `slipped`) and
    ///    `max_rotation_deviation_deg` (else `rotated`).
    ///
    /// With `protocol = "force-closure"` steps 3 and 4 are the force-closure test's
    /// instead (six pushes from a fresh start; see [`crate::FcTest`]).
    ///
    /// `data` comes from this scene's [`LiftScene::new_data`] (with `solver_own_warm_start`,
    /// another scene's data panics).
    pub fn run(&self, data: &mut SimData, row: &GraspRow) -> SimOutcome {
        self.run_observed(data, row, &mut |_, _| {})
    }

    /// [`LiftScene::run`], calling `observe(phase, data)` at the end of each simulated phase
    /// (0 close, 1 squeeze, 2 lift, 3 hold) and at the step that ends the test early: for
    /// diagnostics and recordings.
    pub fn run_observed(
        &self,
        data: &mut SimData,
        row: &GraspRow,
        observe: &mut dyn FnMut(usize, &SimData),
    ) -> SimOutcome {
        let c = &self.config;
        let poses = match self.poses(row) {
            Ok(p) => p,
            Err(why) => {
                tracing::debug!(scene = self.scene_id, attempt = row.attempt_index, "invalid input: {why}");
                return SimOutcome::failed(FailureReason::InvalidInput);
            }
        };
        let wrists =
            |f: fn(&HandPose) -> [Real; 7]| -> Vec<[Real; 7]> { poses.iter().map(|p| f(p)).collect() };
        let pre_w = wrists(|p| p.pregrasp_wrist);
        let grasp_w = wrists(|p| p.grasp_wrist);
        let squeeze_w = wrists(|p| p.squeeze_wrist);
        let pre_q: Vec<&[Real]> = poses.iter().map(|p| p.pregrasp_qpos.as_slice()).collect();
        let grasp_q: Vec<&[Real]> = poses.iter().map(|p| p.grasp_qpos.as_slice()).collect();
        let squeeze_q: Vec<&[Real]> = poses.iter().map(|p| p.squeeze_qpos.as_slice()).collect();

        // Targets per phase: [base(6), joints..] per hand; Euler angles unwrapped against the
        // pregrasp's so that interpolation takes the short way.
        let pre_base: Vec<[Real; 6]> =
            pre_w.iter().zip(&self.slots).map(|(w, s)| base_coordinates(w, &s.root_offset, None)).collect();
        let target = |w: &[[Real; 7]], q: &[&[Real]], lift: Real| -> Vec<Vec<Real>> {
            w.iter()
                .zip(q)
                .zip(pre_base.iter().zip(&self.slots))
                .map(|((w, q), (r, slot))| {
                    let mut lifted = *w;
                    lifted[2] += lift;
                    let mut b = base_coordinates(&lifted, &slot.root_offset, Some(r)).to_vec();
                    b.extend_from_slice(q);
                    b
                })
                .collect()
        };
        let t_pre = target(&pre_w, &pre_q, 0.0);
        let t_grasp = target(&grasp_w, &grasp_q, 0.0);
        let t_squeeze = target(&squeeze_w, &squeeze_q, 0.0);
        let t_lift = target(&squeeze_w, &squeeze_q, c.lift_height);

        // Initial checks at the grasp, then at the pregrasp configuration.
        self.set_state(data, &grasp_w, &grasp_q, Some(&pre_base));
        let (cross_g, own_g) = self.penetrations(data);
        let touches = if c.grasp_check { self.touches(data, row.mode) } else { Vec::new() };
        let palm0 = self.pose_of(data, self.slots[0].palm);
        let object0 = self.pose_of(data, self.object_body);
        let relative0 = palm0.inverse() * object0;
        self.set_state(data, &pre_w, &pre_q, None);
        let (cross_p, own_p) = self.penetrations(data);
        let initial = cross_g.max(cross_p);
        let mut outcome = SimOutcome::failed(FailureReason::InitialPenetration);
        outcome.initial_penetration_m = Some(initial);
        if initial > c.max_initial_penetration {
            return outcome;
        }
        if own_g.max(own_p) > c.self_collision_depth {
            outcome.failure = Some(FailureReason::SelfCollision);
            return outcome;
        }
        let deepest = touches.iter().map(|t| t.penetration).fold(0.0, Real::max);
        if deepest > c.max_grasp_penetration {
            outcome.initial_penetration_m = Some(initial.max(deepest));
            return outcome;
        }
        if !touches.iter().all(|t| t.fingertips_touch(c.min_grasp_tips)) {
            outcome.failure = Some(FailureReason::NoContact);
            return outcome;
        }
        if c.protocol == Protocol::ForceClosure {
            return self.push_test(data, (&pre_w, &pre_q), [&t_pre, &t_grasp, &t_squeeze], outcome, observe);
        }
        let z0 = data.xpos()[self.object_body][2];

        let phases: [Phase<'_>; 4] = [
            (&t_pre, &t_grasp, c.close_s),
            (&t_grasp, &t_squeeze, c.squeeze_s),
            (&t_squeeze, &t_lift, c.lift_s),
            (&t_lift, &t_lift, c.hold_s),
        ];
        let mut steps = 0u32;
        // The last Newton solution (before noslip), the next step's warm start.
        let mut newton_qacc = Vec::new();
        // Steps since the object last touched a hand or left the table, during the lift and hold.
        let mut resting = 0u32;
        let mut rested = false;
        let rest_limit = (c.drop_exit_s / c.timestep).round() as u32;
        'phases: for (phase, (a, b, duration)) in phases.into_iter().enumerate() {
            let n = (duration / c.timestep).round().max(1.0) as u32;
            for i in 1..=n {
                self.set_ctrl(data, a, b, Real::from(i) / Real::from(n));
                self.step(data, &mut newton_qacc);
                steps += 1;
                let contacts = self.contacts(data);
                if let Some(reason) = self.check_step(data, &contacts) {
                    observe(phase, data);
                    outcome.failure = Some(reason);
                    outcome.sim_time_s = data.time();
                    outcome.steps = steps;
                    return outcome;
                }
                if phase >= 2 && rest_limit > 0 {
                    resting = if contacts.object_on_table && !contacts.object_held { resting + 1 } else { 0 };
                    if resting >= rest_limit {
                        // Dropped: the hand only rises and holds from here on.
                        rested = true;
                        observe(phase, data);
                        break 'phases;
                    }
                }
            }
            observe(phase, data);
        }
        outcome.sim_time_s = data.time();
        outcome.steps = steps;
        let palm = self.pose_of(data, self.slots[0].palm);
        let object = self.pose_of(data, self.object_body);
        let relative = palm.inverse() * object;
        let lift = object.translation.vector.z - z0;
        let dp = (relative.translation.vector - relative0.translation.vector).norm();
        let dr = relative0.rotation.angle_to(&relative.rotation).to_degrees();
        outcome.lift_height_m = Some(lift);
        outcome.position_deviation_m = Some(dp);
        outcome.rotation_deviation_deg = Some(dr);
        outcome.failure = if rested || lift < c.min_lift_fraction * c.lift_height {
            Some(FailureReason::Dropped)
        } else if dp >= c.max_position_deviation {
            Some(FailureReason::Slipped)
        } else if dr >= c.max_rotation_deviation_deg {
            Some(FailureReason::Rotated)
        } else {
            None
        };
        outcome.success = outcome.failure.is_none();
        outcome
    }

    /// The force-closure test (`protocol = "force-closure"`, [`crate::FcTest`]), after the same
    /// initial checks as the lift: for each of the six directions ±x, ±y, ±z in turn, from the
    /// pregrasp state (`pre`: wrists and joints) the targets move to the grasp (`close_s`) and
    /// the squeeze (`squeeze_s`) as in the lift, then a force of `force` newtons along the
    /// direction pushes the object for `push_s` with the targets held; every `check_s` (and at
    /// the end) the object must be within `max_position_deviation` and
    /// `max_rotation_deviation_deg` of its start pose in the world (else `slipped` or `rotated`,
    /// and the test ends). The divergence and self-collision checks of every step are the lift's.
    /// The root is held by the base's position servos, not a weld: under 1 N they yield well under
    /// a millimetre. `observe` is called with 0 (close), 1 (squeeze) and 2 (push) of each
    /// direction.
    fn push_test(
        &self,
        data: &mut SimData,
        pre: (&[[Real; 7]], &[&[Real]]),
        targets: [&[Vec<Real>]; 3],
        mut outcome: SimOutcome,
        observe: &mut dyn FnMut(usize, &SimData),
    ) -> SimOutcome {
        const DIRECTIONS: [[Real; 3]; 6] = [
            [-1.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, -1.0],
            [0.0, 0.0, 1.0],
        ];
        let c = &self.config;
        let fc = &c.fc;
        let start = self.pose_of(data, self.object_body);
        let steps_of = |s: Real| (s / c.timestep).round().max(1.0) as u32;
        let check_every = steps_of(fc.check_s);
        let (mut steps, mut time, mut worst) = (0u32, 0.0, (0.0, 0.0));
        for direction in DIRECTIONS {
            self.set_state(data, pre.0, pre.1, None);
            let mut newton_qacc = Vec::new();
            let phases: [Phase<'_>; 3] = [
                (targets[0], targets[1], fc.close_s),
                (targets[1], targets[2], fc.squeeze_s),
                (targets[2], targets[2], fc.push_s),
            ];
            for (phase, (a, b, duration)) in phases.into_iter().enumerate() {
                if phase == 2 {
                    let push = &mut data.xfrc_applied_mut()[self.object_body];
                    for (f, d) in push.iter_mut().zip(direction) {
                        *f = fc.force * d;
                    }
                }
                let n = steps_of(duration);
                for i in 1..=n {
                    self.set_ctrl(data, a, b, Real::from(i) / Real::from(n));
                    self.step(data, &mut newton_qacc);
                    steps += 1;
                    let failure = self.check_step(data, &self.contacts(data)).or_else(|| {
                        if phase < 2 || (i % check_every != 0 && i != n) {
                            return None;
                        }
                        let now = self.pose_of(data, self.object_body);
                        let dp = (now.translation.vector - start.translation.vector).norm();
                        let dr = start.rotation.angle_to(&now.rotation).to_degrees();
                        worst = (Real::max(worst.0, dp), Real::max(worst.1, dr));
                        if dp >= c.max_position_deviation {
                            Some(FailureReason::Slipped)
                        } else if dr >= c.max_rotation_deviation_deg {
                            Some(FailureReason::Rotated)
                        } else {
                            None
                        }
                    });
                    if failure.is_some() {
                        observe(phase, data);
                        outcome.failure = failure;
                        outcome.position_deviation_m = Some(worst.0);
                        outcome.rotation_deviation_deg = Some(worst.1);
                        outcome.sim_time_s = time + data.time();
                        outcome.steps = steps;
                        return outcome;
                    }
                }
                observe(phase, data);
            }
            time += data.time();
        }
        outcome.failure = None;
        outcome.success = true;
        outcome.position_deviation_m = Some(worst.0);
        outcome.rotation_deviation_deg = Some(worst.1);
        outcome.sim_time_s = time;
        outcome.steps = steps;
        outcome
    }

    /// One simulation step as the protocol takes it: with `solver_own_warm_start`, the main
    /// solver warm-started from `newton_qacc`, its last solution before the noslip pass
    /// ([`hugs_mujoco::SplitStep`]; empty after the state was set anew), else `mj_step`. Returns the
    /// main solver's iterations.
    pub fn step(&self, data: &mut SimData, newton_qacc: &mut Vec<Real>) -> u32 {
        if self.config.solver_own_warm_start {
            self.split.step(data, newton_qacc)
        } else {
            data.step();
            hugs_mujoco::solver_iterations(data.ffi())
        }
    }

    /// Per-step checks: diverged state or MuJoCo warning → unstable; self collision.
    pub(super) fn check_step(&self, data: &SimData, contacts: &ContactSummary) -> Option<FailureReason> {
        let warned = data.warning().iter().any(|w| w.number > 0);
        if warned {
            return Some(FailureReason::Unstable);
        }
        let max_speed = self.config.max_speed;
        if data.qpos().iter().any(|v| !v.is_finite())
            || data.qvel().iter().any(|v| v.is_nan() || v.abs() > max_speed)
        {
            return Some(FailureReason::Unstable);
        }
        (contacts.own > self.config.self_collision_depth).then_some(FailureReason::SelfCollision)
    }

    /// Puts `data` in phase `phase` (0 pregrasp, 1 grasp, 2 squeeze) of `row`: hands at that
    /// phase's wrist poses and joints (targets equal), the object at its scene pose, at rest,
    /// after `mj_forward`.
    pub fn set_phase(&self, data: &mut SimData, row: &GraspRow, phase: usize) -> Result<(), SimError> {
        let poses = self.poses(row).map_err(|message| SimError::Row {
            scene: row.scene_id.clone(),
            attempt: row.attempt_index,
            message,
        })?;
        let phase = phase.min(2);
        let wrists: Vec<[Real; 7]> =
            poses.iter().map(|p| [p.pregrasp_wrist, p.grasp_wrist, p.squeeze_wrist][phase]).collect();
        let joints: Vec<&[Real]> = poses
            .iter()
            .map(|p| [&p.pregrasp_qpos, &p.grasp_qpos, &p.squeeze_qpos][phase].as_slice())
            .collect();
        self.set_state(data, &wrists, &joints, None);
        Ok(())
    }

    /// Hand–object contacts of the current state: (hand body name, penetration depth).
    pub fn object_contacts(&self, data: &SimData) -> Vec<(String, Real)> {
        let mut out = Vec::new();
        for c in data.contact() {
            let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
            let hand_geom = match (self.geom_owner[a], self.geom_owner[b]) {
                (Owner::Hand(_), Owner::Object) => a,
                (Owner::Object, Owner::Hand(_)) => b,
                _ => continue,
            };
            let body = self.model.geom_bodyid()[hand_geom] as usize;
            let name = self.model.id_to_name(MjtObjBase::mjOBJ_BODY, body).unwrap_or("?").to_string();
            out.push((name, -c.dist));
        }
        out
    }

    /// What touches the object in the current state, per hand (in the order of the scene's
    /// hands), by MuJoCo's own geom distance (`mj_geomDistance`) between each collision geom of
    /// the hand and each convex piece: how many of the hand's bodies are within
    /// [`TOUCH_DISTANCE`] of the object (or in it), how many of those are the bodies of `mode`'s
    /// active fingertips, and the deepest penetration (0 when none penetrates).
    pub fn touches(&self, data: &mut SimData, mode: ContactMode) -> Vec<Touch> {
        let collides: Vec<bool> = self
            .model
            .geom_contype()
            .iter()
            .zip(self.model.geom_conaffinity())
            .map(|(t, a)| *t != 0 || *a != 0)
            .collect();
        let object: Vec<usize> = (0..self.geom_owner.len())
            .filter(|&g| collides[g] && self.geom_owner[g] == Owner::Object)
            .collect();
        let mut bodies: Vec<Vec<i32>> = vec![Vec::new(); self.slots.len()];
        let mut out: Vec<Touch> = self
            .slots
            .iter()
            .map(|s| Touch { active: s.tips[mode as usize].len(), ..Touch::default() })
            .collect();
        for (g, (owner, collides)) in self.geom_owner.iter().zip(&collides).enumerate() {
            let Owner::Hand(h) = *owner else { continue };
            if !collides {
                continue;
            }
            let d = object
                .iter()
                .map(|&o| data.geom_distance(g, o, TOUCH_DISTANCE, None))
                .fold(TOUCH_DISTANCE, Real::min);
            if d < TOUCH_DISTANCE {
                let body = self.model.geom_bodyid()[g];
                if !bodies[h].contains(&body) {
                    bodies[h].push(body);
                    out[h].bodies += 1;
                    out[h].tips += usize::from(self.slots[h].tips[mode as usize].contains(&body));
                }
                out[h].penetration = out[h].penetration.max(-d);
            }
        }
        out
    }

    /// Contacts between links of one hand in the current state: (body, body, penetration depth).
    pub fn self_contacts(&self, data: &SimData) -> Vec<(String, String, Real)> {
        let name = |g: usize| {
            let body = self.model.geom_bodyid()[g] as usize;
            self.model.id_to_name(MjtObjBase::mjOBJ_BODY, body).unwrap_or("?").to_string()
        };
        data.contact()
            .iter()
            .filter_map(|c| {
                let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
                match (self.geom_owner[a], self.geom_owner[b]) {
                    (Owner::Hand(i), Owner::Hand(j)) if i == j => Some((name(a), name(b), -c.dist)),
                    _ => None,
                }
            })
            .collect()
    }

    /// World pose of the body named `name` in `data` (after `mj_forward` or a step).
    pub fn body_pose(&self, data: &SimData, name: &str) -> Option<Isometry3<Real>> {
        let id = self.model.name_to_id(MjtObjBase::mjOBJ_BODY, name)?;
        Some(self.pose_of(data, id))
    }

    /// The qpos and ctrl of a phase of `row`, for keyframes.
    pub(super) fn key_state(&self, row: &GraspRow, phase: usize) -> Result<(Vec<Real>, Vec<Real>), SimError> {
        let mut data = self.new_data();
        self.set_phase(&mut data, row, phase)?;
        Ok((data.qpos().to_vec(), data.ctrl().to_vec()))
    }
}

/// Base joint coordinates `[x, y, z, yaw, pitch, roll]` that put the base (wrist) frame at `w`
/// (`[x, y, z, qw, qx, qy, qz]`). The joints sit in the root body after its description offset
/// O, so they must realize M = O⁻¹ W O: translation M.t, rotation Rz(yaw) Ry(pitch) Rx(roll) (the
/// order of the hinges). Angles are shifted by whole turns towards `reference`, when given.
pub(super) fn base_coordinates(
    w: &[Real; 7],
    offset: &Isometry3<Real>,
    reference: Option<&[Real; 6]>,
) -> [Real; 6] {
    let m = offset.inverse() * hugs_hand::pose_from_xyzq(w) * offset;
    let (roll, pitch, yaw) = m.rotation.euler_angles();
    let t = m.translation.vector;
    let mut out = [t.x, t.y, t.z, yaw, pitch, roll];
    if let Some(r) = reference {
        for i in 3..6 {
            let turns = ((r[i] - out[i]) / std::f64::consts::TAU).round();
            out[i] += turns * std::f64::consts::TAU;
        }
    }
    out
}
