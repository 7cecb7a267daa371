//! The Newton method on the force-closure duals against clarabel, the reference: the same optimum
//! (objective within 1e-6 relative, forces within 1e-5, or within what clarabel's own 1e-10 gap
//! tolerance leaves open) on thousands of random programs and on the programs real optimizations
//! pose, or a counted fallback to clarabel.

use hugs_hand::{Hand, Hands};
use hugs_optim::{
    AttemptKey, Energy, FcContact, FcEval, FcParams, FcSolver, ForceClosure, OptimConfig, SceneGeometry,
    optimize_attempt, pure_forces,
};
use hugs_schemas::ContactMode;
use nalgebra::{Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Programs compared, and how the Newton method did on them.
#[derive(Default, Debug)]
struct Tally {
    programs: usize,
    fallbacks: u64,
    worst_objective: f64,
    worst_force: f64,
    worst_gradient: f64,
    /// Disturbances where clarabel's forces are more than 1e-5 from the Newton ones, within the
    /// distance its 1e-10 gap tolerance allows from the optimum.
    clarabel_short: usize,
}

/// Solves `contacts` with both solvers (the Newton one cold, then warm-started from a nearby
/// optimum as in the optimizer) and checks they agree.
fn compare(params: FcParams, disturbances: &[Vector6<f64>], contacts: &[FcContact], tally: &mut Tally) {
    let mut reference =
        ForceClosure::new(FcParams { solver: FcSolver::Clarabel, ..params }, disturbances.to_vec());
    let mut newton =
        ForceClosure::new(FcParams { solver: FcSolver::Newton, ..params }, disturbances.to_vec());
    let want = reference.solve(contacts, None);
    if want.failed > 0 {
        // clarabel itself did not solve: nothing to hold the fast path to.
        return;
    }
    // Warm start from the optimum of contacts a millimetre-scale step away.
    let nudged: Vec<FcContact> = contacts
        .iter()
        .map(|c| FcContact { p: c.p * 1.002, n: (c.n + Vector3::new(0.003, -0.002, 0.001)).normalize() })
        .collect();
    let warm_from = newton.solve(&nudged, None);
    for warm in [None, Some(&warm_from)] {
        let before = newton.fallbacks;
        let got = newton.solve(contacts, warm);
        assert_eq!(got.failed, 0, "the fast path (or its fallback) solves what clarabel solves");
        check(&params, disturbances, &want, &got, contacts, newton.fallbacks > before, tally);
    }
    tally.fallbacks += newton.fallbacks;
}

/// Φ_j of forces `f` for disturbance `w`: ‖w − Σ G_i f_i‖² + ε‖f‖².
fn objective(params: &FcParams, w: &Vector6<f64>, contacts: &[FcContact], f: &[Vector3<f64>]) -> f64 {
    let mut r = *w * params.beta;
    for (c, f) in contacts.iter().zip(f) {
        let t = c.p.cross(f);
        r -= Vector6::new(f.x, f.y, f.z, t.x, t.y, t.z);
    }
    r.norm_squared() + params.regularization * f.iter().map(|f| f.norm_squared()).sum::<f64>()
}

fn check(
    params: &FcParams,
    disturbances: &[Vector6<f64>],
    want: &FcEval,
    got: &FcEval,
    contacts: &[FcContact],
    fell_back: bool,
    tally: &mut Tally,
) {
    tally.programs += want.solutions.len();
    let rel = (want.value - got.value).abs() / want.value.abs().max(1e-3);
    tally.worst_objective = tally.worst_objective.max(rel);
    assert!(rel <= 1e-6, "Φ {} (clarabel) against {} (Newton) at {contacts:?}", want.value, got.value);
    let mut worst_apart: f64 = 0.0;
    for ((a, b), w) in want.solutions.iter().zip(&got.solutions).zip(disturbances) {
        if fell_back {
            // Some of these disturbances were clarabel's again, started afresh: they agree with the
            // reference to its own tolerance (the objective, checked above).
            continue;
        }
        // The Newton forces are in the cones and press with at least γ, to rounding.
        let total: f64 = b.forces.iter().zip(contacts).map(|(f, c)| f.dot(&c.n)).sum();
        assert!(total >= params.gamma * (1.0 - 1e-11), "Σ nᵀf = {total} < γ at {contacts:?}");
        for (f, c) in b.forces.iter().zip(contacts) {
            let a = f.dot(&c.n);
            let over = (f - a * c.n).norm() - params.mu * a;
            assert!(over <= 1e-12 * (1.0 + f.norm()), "{f:?} {over:.1e} outside its cone at {contacts:?}");
        }
        let d = a.forces.iter().zip(&b.forces).map(|(fa, fb)| (fa - fb).norm()).fold(0.0, f64::max);
        worst_apart = worst_apart.max(d);
        if d > 1e-5 {
            // clarabel stops once its duality gap is below 1e-10 (absolute or relative): by strong
            // convexity (modulus ε) its forces can then be √(gap/ε) from the optimum, 3e-4 at
            // ε = 1e-3. The Newton forces are exactly feasible and stop at a gap of 1e-20: where the
            // two differ by more than 1e-5 they must be within that radius, and the Newton objective
            // no worse than clarabel's (which may sit 1e-10 outside the cones).
            let (pc, pn) =
                (objective(params, w, contacts, &a.forces), objective(params, w, contacts, &b.forces));
            let radius = 2.0 * (1e-10 * (1.0 + pc.abs() + w.norm_squared()) / params.regularization).sqrt();
            assert!(
                d <= radius && pn - pc <= 1e-9 * (1.0 + pc.abs()),
                "forces {d:.2e} apart (clarabel's radius {radius:.1e}), Φ_j {pc} (clarabel) against {pn} \
                 (Newton), at {contacts:?}"
            );
            tally.clarabel_short += 1;
        }
        tally.worst_force = tally.worst_force.max(d);
    }
    // The envelope-theorem gradients come from the forces and duals: they agree as the forces do.
    let tolerance = 1e-4 + 10.0 * worst_apart;
    for (ga, gb) in want.grad_p.iter().chain(&want.grad_n).zip(got.grad_p.iter().chain(&got.grad_n)) {
        let d = (ga - gb).norm() / (1.0 + ga.norm());
        if worst_apart <= 1e-5 {
            tally.worst_gradient = tally.worst_gradient.max(d);
        }
        assert!(d <= tolerance, "gradient {ga:?} (clarabel) against {gb:?} (Newton) at {contacts:?}");
    }
}

fn random_contacts(rng: &mut ChaCha8Rng, k: usize) -> Vec<FcContact> {
    (0..k)
        .map(|_| {
            let p: Vector3<f64> = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            // Inward normals perturbed by up to 60°, and now and then an arbitrary one.
            let spread = if rng.random_bool(0.1) { 3.0 } else { 0.6 };
            let jitter: Vector3<f64> = Vector3::from_fn(|_, _| rng.random_range(-spread..spread));
            FcContact { p, n: (-p.normalize() + jitter).normalize() }
        })
        .collect()
}

#[test]
fn newton_matches_clarabel_on_random_programs() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut tally = Tally::default();
    for trial in 0..1500 {
        let k = 1 + trial % 10;
        let contacts = random_contacts(&mut rng, k);
        let params = FcParams {
            mu: [0.6, 0.3, 1.0, 0.1][trial % 4],
            gamma: [1.0, 0.2, 5.0][trial % 3],
            beta: [1.0, 3.0][trial % 2],
            regularization: [1e-3, 1e-2, 1e-4][trial % 3],
            ..FcParams::default()
        };
        // The six pure forces, or six random wrenches.
        let disturbances = if trial % 5 == 4 {
            (0..6).map(|_| Vector6::from_fn(|_, _| rng.random_range(-1.0..1.0))).collect()
        } else {
            pure_forces()
        };
        compare(params, &disturbances, &contacts, &mut tally);
    }
    println!("random programs: {tally:?}");
    assert!(tally.programs >= 12_000, "{tally:?}");
    assert!(
        tally.fallbacks as f64 <= 0.01 * tally.programs as f64,
        "the Newton method hands at most 1 % of the programs to clarabel: {tally:?}"
    );
}

#[test]
fn newton_matches_clarabel_on_the_programs_optimizations_pose() {
    let cfg = OptimConfig {
        fc: FcParams { solver: FcSolver::Clarabel, ..FcParams::default() },
        ..Default::default()
    };
    let right = Hand::shipped("shadow-right").expect("hand");
    let left = Hand::shipped("shadow-left").expect("hand");
    let mut recorded = Vec::new();
    for (object, scale, mode) in [
        ("sphere_r30mm", 0.03, ContactMode::SingleTwo),
        ("box_90x60x30mm", 0.06, ContactMode::SingleThree),
        ("cylinder_r30_h100mm", 0.10, ContactMode::SingleFull),
        ("mug_r35_h80mm", 0.19, ContactMode::BothFull),
    ] {
        let geo = SceneGeometry::builtin(object, 0, scale, &cfg.grid).expect("built-in scene");
        let hands = if mode.is_bimanual() { Hands::Both(&right, &left) } else { Hands::Single(&right) };
        let mut energy = Energy::new(&cfg);
        energy.force_closure_mut().record();
        for attempt in 0..2 {
            let key = AttemptKey { run_seed: 3, scene_id: geo.scene_id.clone(), attempt };
            optimize_attempt(hands, mode, &geo, &cfg, &key, &mut energy).expect("attempt");
        }
        recorded.extend(energy.force_closure_mut().take_recorded());
    }
    let mut tally = Tally::default();
    // Consecutive programs of one attempt are what the warm start sees: solve each warm from the
    // previous one's optimum, and cold.
    let params = FcParams::default();
    let mut newton = ForceClosure::new(params, pure_forces());
    let mut reference = ForceClosure::new(FcParams { solver: FcSolver::Clarabel, ..params }, pure_forces());
    let mut last: Option<FcEval> = None;
    for contacts in &recorded {
        let want = reference.solve(contacts, None);
        if want.failed > 0 {
            continue;
        }
        let six = pure_forces();
        let before = newton.fallbacks;
        let warm = newton.solve(contacts, last.as_ref());
        check(&params, &six, &want, &warm, contacts, newton.fallbacks > before, &mut tally);
        let before = newton.fallbacks;
        let cold = newton.solve(contacts, None);
        check(&params, &six, &want, &cold, contacts, newton.fallbacks > before, &mut tally);
        last = Some(warm);
    }
    tally.fallbacks = newton.fallbacks;
    println!(
        "recorded programs: {} contact sets, {tally:?}, {:.1} Newton iterations a solve",
        recorded.len(),
        newton.newton_iterations() as f64 / newton.solves as f64
    );
    assert!(recorded.len() >= 200, "the attempts pose enough programs: {}", recorded.len());
    assert!(
        tally.fallbacks as f64 <= 0.01 * tally.programs as f64,
        "the Newton method hands at most 1 % of the programs to clarabel: {tally:?}"
    );
}

#[test]
fn where_the_newton_method_does_not_apply_clarabel_solves() {
    // No friction or no regularization: the dual needs ε > 0 and cones with an interior.
    let contacts = [
        FcContact { p: Vector3::new(1.0, 0.0, 0.0), n: Vector3::new(-1.0, 0.0, 0.0) },
        FcContact { p: Vector3::new(-1.0, 0.0, 0.0), n: Vector3::new(1.0, 0.0, 0.0) },
    ];
    for params in
        [FcParams { mu: 0.0, ..FcParams::default() }, FcParams { regularization: 0.0, ..FcParams::default() }]
    {
        let mut fc = ForceClosure::new(params, pure_forces());
        let e = fc.solve(&contacts, None);
        assert_eq!((e.failed, fc.newton_iterations(), fc.fallbacks), (0, 0, 0));
        assert_eq!(fc.solves, 6);
    }
}
