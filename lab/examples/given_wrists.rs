//! What starting from given wrists (the learned prior's path) does with perfect wrists: per mode,
//! heuristic attempts on built-in objects are lift-tested, and every grasp that held becomes the
//! given wrist(s) of a new attempt (another seed), as a pose head that reproduced validated
//! grasps exactly would give them (bimanual wrists pushed back 10 cm, as the prior does; the
//! optimizer backs each off until the open hand is clear, as it does the prior's), and
//! again with the wrists moved at random in the index-MCP frame (σ per axis 1 cm and 0.15 rad,
//! then 3 cm and 0.4 rad), as a less exact one would. Each cell: attempts, converged, lift-test successes.
//!
//! ```text
//! cargo run --release -p hugs-lab --example given_wrists -- [--objects N] [--attempts K]
//! ```
//!
//! `N` (default 12) built-in objects, evenly spaced in name order, their most probable stable
//! pose; `K` (default 4) heuristic attempts per object, mode and scale.
#[path = "../../grasp/sim/tests/common.rs"]
mod common;

use std::sync::Mutex;

use hugs_hand::{Hands, pose_from_xyzq};
use hugs_optim::{AttemptKey, Energy, OptimConfig, SceneGeometry, optimize_attempt, optimize_attempt_from};
use hugs_schemas::{ContactMode, HandPose};
use hugs_sim::{LiftScene, SimConfig};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[derive(Default, Clone, Copy)]
struct Tally {
    attempts: usize,
    converged: usize,
    success: usize,
}

impl Tally {
    fn count(&mut self, converged: bool, success: bool) {
        self.attempts += 1;
        self.converged += usize::from(converged);
        self.success += usize::from(success);
    }

    fn add(&mut self, other: &Tally) {
        self.attempts += other.attempts;
        self.converged += other.converged;
        self.success += other.success;
    }
}

fn pct(a: usize, n: usize) -> String {
    format!("{:.0} %", 100.0 * a as f64 / n.max(1) as f64)
}

/// "attempts / converged / held".
fn cell(t: &Tally) -> String {
    format!("{} / {} / {}", t.attempts, pct(t.converged, t.attempts), pct(t.success, t.attempts))
}

fn main() {
    hugs_mujoco::route_log_to_tracing();
    let n_objects = arg("--objects", 12);
    let k = arg("--attempts", 4) as u32;
    let (r, l) = common::shadow();
    let modes = [
        (ContactMode::SingleTwo, [0.03, 0.06]),
        (ContactMode::SingleThree, [0.04, 0.08]),
        (ContactMode::SingleFull, [0.08, 0.13]),
        (ContactMode::BothFull, [0.19, 0.30]),
    ];
    let objects: Vec<String> = hugs_scene::builtin_objects()
        .into_iter()
        .map(|o| o.id)
        .step_by(48 / n_objects.clamp(1, 48))
        .take(n_objects)
        .collect();
    let mut cells: Vec<(ContactMode, f64, &String)> = Vec::new();
    for &(mode, scales) in &modes {
        for scale in scales {
            cells.extend(objects.iter().map(|o| (mode, scale, o)));
        }
    }
    // Per (mode, scale): the heuristic attempts, then the attempts from their held wrists, exact and moved.
    let table: Mutex<Vec<(ContactMode, f64, [Tally; 4])>> = Mutex::new(Vec::new());
    cells.par_iter().for_each(|&(mode, scale, object)| {
        let f = common::fixture(object, 0, scale);
        let (hands, sim) = if mode.is_bimanual() {
            (Hands::Both(&r, &l), Hands::Both(&r, &l))
        } else {
            (Hands::Single(&r), Hands::Single(&r))
        };
        let lift = LiftScene::build(sim, &f.scene, &f.pieces, &SimConfig::default()).expect("lift scene");
        let mut data = lift.new_data();
        let base = OptimConfig::default();
        let geo = SceneGeometry::from_solid(&f.scene, &f.solid, &base.grid).expect("geometry");
        let mut energy = Energy::new(&base);
        let mut t = [Tally::default(); 4];
        for attempt in 0..k {
            let key = AttemptKey { run_seed: 0, scene_id: geo.scene_id.clone(), attempt };
            let a = optimize_attempt(hands, mode, &geo, &base, &key, &mut energy).expect("attempt");
            let out = lift.run(&mut data, &a.row);
            t[0].count(a.converged, out.success);
            if !out.success {
                continue;
            }
            let hands_of = |p: &Option<HandPose>| p.as_ref().map(|h| pose_from_xyzq(&h.grasp_wrist));
            let mut wrists: Vec<Isometry3<f64>> =
                [hands_of(&a.row.right), hands_of(&a.row.left)].into_iter().flatten().collect();
            if mode.is_bimanual() {
                for (w, h) in wrists.iter_mut().zip([&r, &l]) {
                    w.translation.vector -= w.rotation * h.palm_outward_in_base() * 0.10;
                }
            }
            for (slot, (dt, dr)) in [(0.0, 0.0), (0.01, 0.15), (0.03, 0.4)].into_iter().enumerate() {
                let moved: Vec<Isometry3<f64>> = wrists
                    .iter()
                    .enumerate()
                    .map(|(h, w)| {
                        perturb(
                            w,
                            &[&r, &l][h].index_mcp().translation.vector,
                            dt,
                            dr,
                            hugs_scene::stable_hash(&[geo.scene_id.as_bytes(), &[attempt as u8, h as u8]]),
                        )
                    })
                    .collect();
                let key = AttemptKey { run_seed: 1, scene_id: geo.scene_id.clone(), attempt };
                let b = optimize_attempt_from(hands, mode, &geo, &base, &key, &mut energy, Some(&moved))
                    .expect("attempt");
                let o = lift.run(&mut data, &b.row);
                t[slot + 1].count(b.converged, o.success);
            }
        }
        let mut table = table.lock().expect("lock");
        match table.iter_mut().find(|(m, s, _)| *m == mode && *s == scale) {
            Some((_, _, acc)) => acc.iter_mut().zip(&t).for_each(|(a, b)| a.add(b)),
            None => table.push((mode, scale, t)),
        }
    });
    let mut table = table.into_inner().expect("lock");
    table.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    println!("{} objects, {k} heuristic attempts each per mode and scale; Shadow", objects.len());
    println!(
        "| mode | half-diagonal | heuristic: attempts / converged / held | from held wrists: attempts / converged / held | moved 1 cm, 0.15 rad | moved 3 cm, 0.4 rad |"
    );
    println!("| --- | --- | --- | --- | --- | --- |");
    let mut sums = [Tally::default(); 4];
    for (mode, scale, t) in table {
        println!(
            "| {mode} | {:.0} cm | {} | {} | {} / {} | {} / {} |",
            scale * 100.0,
            cell(&t[0]),
            cell(&t[1]),
            pct(t[2].converged, t[2].attempts),
            pct(t[2].success, t[2].attempts),
            pct(t[3].converged, t[3].attempts),
            pct(t[3].success, t[3].attempts)
        );
        sums.iter_mut().zip(&t).for_each(|(a, b)| a.add(b));
    }
    println!("| all | | {} | {} | {} | {} |", cell(&sums[0]), cell(&sums[1]), cell(&sums[2]), cell(&sums[3]));
}

/// Base pose `w` moved by a deterministic pseudo-random translation (σ `dt` per axis) and
/// rotation (σ `dr` per axis, as a rotation vector) drawn from `seed`, both of the hand's
/// index-MCP frame (at `mcp` in the base frame), where the prior's wrists live: the base frame
/// of a Shadow hand is far from its fingers, and a rotation about it would move them far.
fn perturb(w: &Isometry3<f64>, mcp: &Vector3<f64>, dt: f64, dr: f64, seed: u64) -> Isometry3<f64> {
    let mut state = seed;
    let mut uniform = || {
        // splitmix64
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut gauss = || {
        let (u1, u2) = (uniform().max(1e-300), uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let t = Vector3::new(gauss(), gauss(), gauss()) * dt;
    let r = Vector3::new(gauss(), gauss(), gauss()) * dr;
    let pivot = w * nalgebra::Point3::from(*mcp);
    let rotation = UnitQuaternion::from_scaled_axis(r) * w.rotation;
    Isometry3::from_parts(Translation3::from(pivot.coords + t - rotation * mcp), rotation)
}
