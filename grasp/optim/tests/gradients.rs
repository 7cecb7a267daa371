//! Every energy term's gradient (chained through the SDF, its Hessian, the QP and the hand
//! Jacobians) matches central finite differences of the same energy, for Shadow and LEAP,
//! single-hand and bimanual.

use hugs_hand::Hand;
use hugs_optim::{Energy, OptimConfig, SceneGeometry, Slot, Stage, Weights};
use hugs_schemas::ContactMode;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn scene(object: &str, scale: f64) -> SceneGeometry {
    SceneGeometry::builtin(object, 0, scale, &OptimConfig::default().grid).expect("built-in scene")
}

/// A configuration where every term is active: the hand's palm near the object, fingers half
/// closed, the base low enough that some spheres touch the table.
fn slot<'a>(
    hand: &'a Hand,
    mode: ContactMode,
    geo: &SceneGeometry,
    seed: u64,
    offset: Vector3<f64>,
) -> Slot<'a> {
    let model = hand.model();
    let mut q = hand.open_qpos().to_vec();
    let rq = model.random_qpos(seed);
    for (j, v) in q.iter_mut().enumerate() {
        *v = 0.5 * *v + 0.5 * rq[j];
    }
    hand.project_feasible(&mut q);
    let (palm, _) = hand.palm();
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), &q, &mut st);
    let palm_at = st.link_pose(palm).translation.vector;
    let rot = UnitQuaternion::from_euler_angles(0.3 + seed as f64 * 0.1, -0.2, 0.7);
    let base = Isometry3::from_parts(Translation3::from(geo.com + offset - rot * palm_at), rot);
    Slot::new(hand, mode, base, q)
}

fn total(energy: &mut Energy, slots: &mut [Slot<'_>], geo: &SceneGeometry, cfg: &OptimConfig) -> f64 {
    energy.reset();
    energy.evaluate(slots, geo, cfg, &Stage::new(0.004, 1.0), true).total()
}

fn check(slots: &mut Vec<Slot<'_>>, geo: &SceneGeometry, cfg: &OptimConfig, what: &str) -> usize {
    let mut energy = Energy::new(cfg);
    let e0 = total(&mut energy, slots, geo, cfg);
    let grads: Vec<Vec<f64>> = slots.iter().map(|s| s.grad.clone()).collect();
    // h = 1e-4: smaller steps show the QP solver's tolerance (about 1e-9 in Φ) as noise.
    let h = 1e-4;
    let mut nonzero = 0;
    for si in 0..slots.len() {
        let n = slots[si].grad.len();
        for v in 0..n {
            if v >= 6 && slots[si].hand.locked_joints().contains(&(v - 6)) {
                continue;
            }
            let mut vals = [0.0; 2];
            let mut cells = [Vec::new(), Vec::new()];
            for (k, sign) in [1.0, -1.0].into_iter().enumerate() {
                let mut moved = slots.clone();
                let s = &mut moved[si];
                if v < 3 {
                    s.base.translation.vector[v] += sign * h;
                } else if v < 6 {
                    let mut w = Vector3::zeros();
                    w[v - 3] = sign * h;
                    s.base.rotation = UnitQuaternion::from_scaled_axis(w) * s.base.rotation;
                } else {
                    s.q[v - 6] += sign * h;
                }
                vals[k] = total(&mut energy, &mut moved, geo, cfg);
                cells[k] = grid_cells(&moved, geo);
            }
            // The trilinear SDF's gradient (and so the contact normals) jumps across cell faces:
            // compare only where no point the energy samples changes cell.
            if cells[0] != cells[1] {
                continue;
            }
            let fd = (vals[0] - vals[1]) / (2.0 * h);
            let an = grads[si][v];
            if an.abs() > 1e-9 {
                nonzero += 1;
            }
            assert!(
                (fd - an).abs() <= 1e-4 * (1.0 + an.abs()) + 1e-6 * e0.abs(),
                "{what}: hand {si} variable {v}: FD {fd} vs analytic {an} (E = {e0})"
            );
        }
    }
    nonzero
}

/// Grid cells of every contact point and sphere centre, and the features of the links that
/// surface points are inside of (the self-penetration distance has kinks where they change).
fn grid_cells(slots: &[Slot<'_>], geo: &SceneGeometry) -> Vec<[usize; 3]> {
    let mut out = Vec::new();
    let mut contacts = Vec::new();
    for s in slots {
        s.hand.model().surface_self_contacts(s.state(), 0.0, &mut contacts);
        for c in &contacts {
            out.push([c.index, c.other, c.feature as usize]);
        }
        for t in slots {
            if !std::ptr::eq(s, t) {
                s.hand.model().surface_contacts_with(
                    s.state(),
                    t.hand.model(),
                    t.state(),
                    0.0,
                    &mut contacts,
                );
                for c in &contacts {
                    out.push([c.index, 1000 + c.other, c.feature as usize]);
                }
            }
        }
        for &k in &s.contacts {
            let tip = &s.hand.fingertips()[k];
            out.push(geo.grid().cell_of(&(s.state().link_pose(tip.link) * tip.point).coords));
        }
        for c in s.state().sphere_centers() {
            out.push(geo.grid().cell_of(&c.coords));
        }
    }
    out
}

fn only(w: &str) -> Weights {
    let mut x = Weights {
        force_closure: 0.0,
        contact_distance: 0.0,
        contact_alignment: 0.0,
        penetration: 0.0,
        surface_penetration: 0.0,
        self_penetration: 0.0,
        table: 0.0,
    };
    match w {
        "force_closure" => x.force_closure = 1.0,
        "contact_distance" => x.contact_distance = 1.0,
        "contact_alignment" => x.contact_alignment = 1.0,
        "penetration" => x.penetration = 1.0,
        "surface_penetration" => x.surface_penetration = 1.0,
        "self_penetration" => x.self_penetration = 1.0,
        "table" => x.table = 1.0,
        _ => unreachable!(),
    }
    x
}

const TERMS: [&str; 7] = [
    "force_closure",
    "contact_distance",
    "contact_alignment",
    "penetration",
    "surface_penetration",
    "self_penetration",
    "table",
];

#[test]
fn single_hand_gradients_match_finite_differences() {
    let geo = scene("box_90x60x30mm", 0.06);
    for name in ["shadow-right", "leap-right"] {
        let hand = Hand::shipped(name).expect("hand");
        for term in TERMS {
            let cfg = OptimConfig { weights: only(term), ..OptimConfig::default() };
            let mut active = 0;
            for (seed, off) in [
                (1, Vector3::new(0.0, 0.0, 0.02)),
                (2, Vector3::new(0.02, -0.01, 0.0)),
                (3, Vector3::new(0.0, 0.03, -0.01)),
            ] {
                let mut slots = vec![slot(&hand, ContactMode::SingleFull, &geo, seed, off)];
                active += check(&mut slots, &geo, &cfg, &format!("{name} {term} seed {seed}"));
            }
            // A term whose gradient is zero everywhere would pass trivially.
            if term != "self_penetration" {
                assert!(active > 0, "{name} {term}: no configuration activated the term");
            }
        }
    }
}

#[test]
fn bimanual_gradients_match_finite_differences() {
    let geo = scene("cylinder_r30_h100mm", 0.12);
    let right = Hand::shipped("shadow-right").expect("hand");
    let left = Hand::shipped("shadow-left").expect("hand");
    for term in TERMS {
        let cfg = OptimConfig { weights: only(term), ..OptimConfig::default() };
        let mut slots = vec![
            slot(&right, ContactMode::BothFull, &geo, 4, Vector3::new(0.03, 0.0, 0.0)),
            slot(&left, ContactMode::BothFull, &geo, 5, Vector3::new(-0.03, 0.01, 0.0)),
        ];
        check(&mut slots, &geo, &cfg, &format!("bimanual {term}"));
    }
}

#[test]
fn joint_limit_violation_is_measured() {
    let geo = scene("box_90x60x30mm", 0.06);
    let hand = Hand::shipped("shadow-right").expect("hand");
    let cfg = OptimConfig::default();
    let mut energy = Energy::new(&cfg);
    let mut slots = vec![slot(&hand, ContactMode::SingleTwo, &geo, 1, Vector3::new(0.0, 0.0, 0.05))];
    let j = hand.model().joint_index("rh_FFJ3").expect("joint");
    let (_, hi) = hand.model().joints()[j].limits.expect("limited");
    assert_eq!(energy.evaluate(&mut slots, &geo, &cfg, &Stage::new(0.0, 1.0), true).joint_limits, 0.0);
    slots[0].q[j] = hi + 0.1;
    let v = energy.evaluate(&mut slots, &geo, &cfg, &Stage::new(0.0, 1.0), true).joint_limits;
    assert!((v - 0.01).abs() < 1e-12, "{v}");
}
