//! Force closure on configurations whose answer is known by hand, gradients against central
//! finite differences, and the QP optimum against an independent projected-gradient solve.

use hugs_optim::{FcContact, FcParams, ForceClosure, pure_forces};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn phi(params: FcParams, contacts: &[FcContact]) -> f64 {
    let mut fc = ForceClosure::new(params, pure_forces());
    let e = fc.solve(contacts, None);
    assert_eq!(e.failed, 0, "every QP solves");
    e.value
}

fn c(p: [f64; 3], n: [f64; 3]) -> FcContact {
    FcContact { p: Vector3::from(p), n: Vector3::from(n).normalize() }
}

/// The textbook Φ, without the product's small regularization.
fn exact() -> FcParams {
    FcParams { regularization: 0.0, ..FcParams::default() }
}

#[test]
fn antipodal_contacts_with_friction_resist_all_pure_forces() {
    let contacts = [c([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]), c([-1.0, 0.0, 0.0], [1.0, 0.0, 0.0])];
    let v = phi(exact(), &contacts);
    assert!(v < 1e-6, "Φ = {v}");
    // With the default regularization ε‖f‖² (ε = 1e-3) the value is the small force cost only.
    let v = phi(FcParams::default(), &contacts);
    assert!(v < 0.02, "regularized Φ = {v}");
}

#[test]
fn two_contacts_on_the_same_side_do_not() {
    let v = phi(exact(), &[c([1.0, 0.0, 0.2], [-1.0, 0.0, 0.0]), c([1.0, 0.0, -0.2], [-1.0, 0.0, 0.0])]);
    // They can only push towards −x: the +x disturbance is not resisted at all (Φ_j = 1).
    assert!(v > 0.99, "Φ = {v}");
}

#[test]
fn frictionless_antipodal_contacts_fail_the_tangential_directions() {
    let params = FcParams { mu: 0.0, ..exact() };
    let v = phi(params, &[c([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]), c([-1.0, 0.0, 0.0], [1.0, 0.0, 0.0])]);
    // ±x are resisted; ±y and ±z (four directions) not at all.
    assert!((v - 4.0).abs() < 1e-5, "Φ = {v}");
}

#[test]
fn three_contacts_at_120_degrees_on_a_cylinder_hold() {
    let contacts: Vec<FcContact> = (0..3)
        .map(|k| {
            let a = k as f64 * 2.0 * std::f64::consts::PI / 3.0;
            let p = [a.cos(), a.sin(), 0.0];
            c(p, [-p[0], -p[1], 0.0])
        })
        .collect();
    let v = phi(exact(), &contacts);
    assert!(v < 1e-6, "Φ = {v}");
    // Without friction three coplanar contacts cannot resist ±z.
    let v0 = phi(FcParams { mu: 0.0, ..exact() }, &contacts);
    assert!((v0 - 2.0).abs() < 1e-5, "frictionless Φ = {v0}");
}

fn random_contacts(rng: &mut ChaCha8Rng, k: usize) -> Vec<FcContact> {
    (0..k)
        .map(|_| {
            let p = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            // Mostly inward normals, perturbed.
            let n = (-p.normalize()
                + Vector3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                ))
            .normalize();
            FcContact { p, n }
        })
        .collect()
}

#[test]
fn gradients_match_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let params = FcParams::default();
    let mut fc = ForceClosure::new(params, pure_forces());
    let mut checked = 0;
    for trial in 0..100 {
        let k = 2 + trial % 4;
        let contacts = random_contacts(&mut rng, k);
        let e = fc.solve(&contacts, None);
        // Φ is not differentiable where a contact force sits at its cone's apex in some
        // disturbance's optimum (the active set changes there): skip those instances.
        let at_apex = e.solutions.iter().any(|s| s.forces.iter().any(|f| f.norm() < 1e-4));
        if e.failed > 0 || at_apex {
            continue;
        }
        // Central differences with h = 1e-5 (at 1e-6 the solver's 1e-10 tolerance shows as noise).
        let h = 1e-5;
        for i in 0..k {
            for a in 0..3 {
                for which in 0..2 {
                    let mut plus = contacts.clone();
                    let mut minus = contacts.clone();
                    if which == 0 {
                        plus[i].p[a] += h;
                        minus[i].p[a] -= h;
                    } else {
                        plus[i].n[a] += h;
                        minus[i].n[a] -= h;
                    }
                    let fd = (fc.solve(&plus, None).value - fc.solve(&minus, None).value) / (2.0 * h);
                    let an = if which == 0 { e.grad_p[i][a] } else { e.grad_n[i][a] };
                    assert!(
                        (fd - an).abs() <= 2e-4 * (1.0 + an.abs()),
                        "trial {trial}, contact {i}, {} axis {a}: FD {fd} vs analytic {an} (Φ = {})",
                        if which == 0 { "position" } else { "normal" },
                        e.value
                    );
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 400, "only {checked} derivatives checked");
}

/// Projection onto {f : ‖f − (n·f)n‖ ≤ μ n·f}.
fn project_cone(f: Vector3<f64>, n: &Vector3<f64>, mu: f64) -> Vector3<f64> {
    let x = n.dot(&f);
    let y = f - x * n;
    let ny = y.norm();
    if ny <= mu * x {
        return f;
    }
    if mu * ny <= -x {
        return Vector3::zeros();
    }
    let a = (x + mu * ny) / (1.0 + mu * mu);
    a * n + if ny > 0.0 { a * mu * y / ny } else { Vector3::zeros() }
}

/// Independent solver: FISTA with the exact projection onto (cones ∩ half-space) by Dykstra.
fn pgd_phi(params: FcParams, contacts: &[FcContact]) -> f64 {
    let k = contacts.len();
    let wrench = |f: &[Vector3<f64>]| {
        let mut force = Vector3::zeros();
        let mut torque = Vector3::zeros();
        for (c, fi) in contacts.iter().zip(f) {
            force += fi;
            torque += c.p.cross(fi);
        }
        (force, torque)
    };
    let project = |f: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
        let mut x: Vec<Vector3<f64>> = f.to_vec();
        let mut p = vec![Vector3::zeros(); k];
        let mut q = vec![Vector3::zeros(); k];
        let nn: f64 = k as f64; // Σ‖n_i‖²
        for _ in 0..300 {
            let y: Vec<Vector3<f64>> =
                (0..k).map(|i| project_cone(x[i] + p[i], &contacts[i].n, params.mu)).collect();
            for i in 0..k {
                p[i] += x[i] - y[i];
            }
            let z: Vec<Vector3<f64>> = (0..k).map(|i| y[i] + q[i]).collect();
            let s: f64 = (0..k).map(|i| contacts[i].n.dot(&z[i])).sum();
            let new: Vec<Vector3<f64>> = if s >= params.gamma {
                z.clone()
            } else {
                (0..k).map(|i| z[i] + contacts[i].n * ((params.gamma - s) / nn)).collect()
            };
            for i in 0..k {
                q[i] += y[i] - new[i];
            }
            x = new;
        }
        x
    };
    let mut total = 0.0;
    for t in pure_forces() {
        let w = t * params.beta;
        let (wf, wt) = (Vector3::new(w[0], w[1], w[2]), Vector3::new(w[3], w[4], w[5]));
        // Lipschitz constant of ∇‖w − Gf‖² = 2‖G‖²; bound ‖G‖² by the Frobenius norm.
        let l = 2.0 * contacts.iter().map(|c| 3.0 + 2.0 * c.p.norm_squared()).sum::<f64>()
            + 2.0 * params.regularization;
        let mut f: Vec<Vector3<f64>> = contacts.iter().map(|c| c.n * (params.gamma / k as f64)).collect();
        let mut yv = f.clone();
        let mut tk: f64 = 1.0;
        for _ in 0..3000 {
            let (force, torque) = wrench(&yv);
            let (rf, rt) = (wf - force, wt - torque);
            let grad: Vec<Vector3<f64>> = contacts
                .iter()
                .zip(&yv)
                .map(|(c, fi)| -2.0 * (rf + rt.cross(&c.p)) + 2.0 * params.regularization * fi)
                .collect();
            let step: Vec<Vector3<f64>> = (0..k).map(|i| yv[i] - grad[i] / l).collect();
            let next = project(&step);
            let tn = (1.0 + (1.0 + 4.0 * tk * tk).sqrt()) / 2.0;
            yv = (0..k).map(|i| next[i] + (next[i] - f[i]) * ((tk - 1.0) / tn)).collect();
            f = next;
            tk = tn;
        }
        let (force, torque) = wrench(&f);
        total += (wf - force).norm_squared()
            + (wt - torque).norm_squared()
            + params.regularization * f.iter().map(|x| x.norm_squared()).sum::<f64>();
    }
    total
}

#[test]
fn qp_optimum_matches_an_independent_projected_gradient_solve() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let params = FcParams::default();
    for trial in 0..6 {
        let contacts = random_contacts(&mut rng, 2 + trial % 3);
        let ours = phi(params, &contacts);
        let theirs = pgd_phi(params, &contacts);
        // The projected-gradient value is an upper bound that converges from above.
        assert!(ours <= theirs + 1e-6, "trial {trial}: clarabel {ours} above PGD {theirs}");
        assert!(
            (ours - theirs).abs() < 1e-3 * (1.0 + ours),
            "trial {trial}: clarabel {ours} vs PGD {theirs}"
        );
    }
}

#[test]
fn squeeze_forces_cancel_a_thumb_against_two_fingers_and_carry_the_weight() {
    // A thumb on the +x face pressing −x, two fingers on the −x face pressing +x, a box of
    // half-diagonal 1 (normalized positions); the ε‖f‖² term leaves a few mN unbalanced. Equal pushes would leave a net force of one finger's
    // push toward +x; the balanced squeeze gives the thumb as much as both fingers together.
    let contacts = [
        c([0.5, 0.0, 0.0], [-1.0, 0.0, 0.0]),
        c([-0.5, 0.3, 0.0], [1.0, 0.0, 0.0]),
        c([-0.5, -0.3, 0.0], [1.0, 0.0, 0.0]),
    ];
    for weight in [0.0, 3.0] {
        let f =
            hugs_optim::fc::squeeze_forces(&contacts, &FcParams::default(), 18.0, weight).expect("solved");
        let net: Vector3<f64> = f.iter().sum();
        assert!(
            (net - Vector3::new(0.0, 0.0, weight)).norm() < 1e-2,
            "net force {net:?} for weight {weight}"
        );
        let torque: Vector3<f64> = contacts.iter().zip(&f).map(|(c, f)| c.p.cross(f)).sum();
        assert!(torque.norm() < 1e-2, "net torque {torque:?}");
        let normal: Vec<f64> = contacts.iter().zip(&f).map(|(c, f)| c.n.dot(f)).collect();
        assert!((normal.iter().sum::<f64>() - 18.0).abs() < 1e-2, "summed normal force {normal:?}");
        assert!((normal[0] - 9.0).abs() < 1e-2 && (normal[1] - 4.5).abs() < 1e-2, "shares {normal:?}");
        for (c, f) in contacts.iter().zip(&f) {
            let fn_ = c.n.dot(f);
            assert!((f - c.n * fn_).norm() <= 0.6 * fn_ + 1e-6, "{f:?} outside the friction cone");
        }
    }
    // Two contacts on the same side cannot carry anything: the solve still answers, with a net
    // force it could not cancel.
    let same = [c([0.5, 0.0, 0.0], [-1.0, 0.0, 0.0]), c([0.5, 0.2, 0.0], [-1.0, 0.0, 0.0])];
    let f = hugs_optim::fc::squeeze_forces(&same, &FcParams::default(), 12.0, 0.0).expect("solved");
    assert!(f.iter().sum::<Vector3<f64>>().norm() > 10.0);
}
