//! Bench binary: ns per call of FK + Jacobians of all contact points (one Shadow configuration)
//! and of the sphere-proxy self-collision query.
//!
//! Run: `cargo bench -p hugs-hand --bench hand_bench`

#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Instant;

use hugs_hand::{ContactFrames, Hand};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

fn time_ns(iters: u32, mut f: impl FnMut()) -> f64 {
    for _ in 0..iters / 10 {
        f();
    }
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..iters {
            f();
        }
        best = best.min(t.elapsed().as_nanos() as f64 / iters as f64);
    }
    best
}

fn main() -> Result<(), hugs_hand::HandError> {
    for name in ["shadow-right", "leap-right"] {
        let hand = Hand::shipped(name)?;
        let model = hand.model();
        let mut q = hand.open_qpos().to_vec();
        for (j, v) in q.iter_mut().enumerate() {
            if let Some((lo, hi)) = model.joints()[j].limits {
                *v = lo + (hi - lo) * (0.3 + 0.4 * ((j * 7 % 11) as f64 / 11.0));
            }
        }
        let base = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.2),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let contacts = hand.fingertips();
        let mut st = model.new_state();
        let mut frames = ContactFrames::new(contacts.len(), model.dof());
        let fk_jac = time_ns(200_000, || {
            model.forward(black_box(&base), black_box(&q), &mut st);
            model.contact_frames(&st, contacts, &mut frames);
            black_box(&frames);
        });
        let fk_only = time_ns(200_000, || {
            model.forward(black_box(&base), black_box(&q), &mut st);
            black_box(&st);
        });
        model.forward(&base, &q, &mut st);
        let selfc = time_ns(200_000, || {
            black_box(model.self_collision(black_box(&mut st)));
        });
        let spheres = time_ns(200_000, || {
            model.update_spheres(&mut st);
            black_box(&st);
        });
        let surface = time_ns(50_000, || {
            model.update_surface(&mut st);
            black_box(&st);
        });
        model.update_surface(&mut st);
        let mut found = Vec::new();
        let surface_self = time_ns(20_000, || {
            black_box(model.surface_self_contacts(black_box(&st), 0.0, &mut found));
        });
        let t = std::time::Instant::now();
        let loads = 5;
        for _ in 0..loads {
            black_box(Hand::shipped(name)?);
        }
        let load_ms = t.elapsed().as_secs_f64() * 1e3 / loads as f64;
        println!(
            "{name}: {} surface points, {} surface pairs | surface points to world {:.0} ns | surface self collision {:.0} ns ({} points inside another link) | loading the hand {:.0} ms",
            model.surface_points().len(),
            model.surface_pairs().len(),
            surface,
            surface_self,
            found.len(),
            load_ms
        );
        println!(
            "{name}: dof {}, {} contacts, {} spheres, {} self pairs | FK {:.0} ns | FK + contact Jacobians (points + normals) {:.0} ns | self-collision {:.0} ns | all spheres to world (for hand-object queries) {:.0} ns",
            model.dof(),
            contacts.len(),
            model.spheres().len(),
            model.self_pairs().len(),
            fk_only,
            fk_jac,
            selfc,
            spheres
        );
    }
    Ok(())
}
