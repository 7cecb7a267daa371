//! The force-closure program of one disturbance solved on its 6-d dual by a semismooth Newton
//! method: the fast path of [`crate::ForceClosure`], with clarabel as the reference and the
//! fallback.
//!
//! The primal (docs/design.md §6, in the notation of [`crate::fc`]) is
//!
//! ```text
//! Φ = min_{f ∈ C} ‖w − Gf‖² + ε‖f‖²,   C = { f : f_i ∈ K_i, Σ_i n_iᵀ f_i ≥ γ }
//! ```
//!
//! with K_i the friction cone of contact i. Dualizing r = w − Gf with a multiplier y ∈ ℝ⁶ leaves
//! an inner problem that is a Euclidean projection:
//!
//! ```text
//! d(y) = min_{f ∈ C, r} ‖r‖² + ε‖f‖² + 2yᵀ(w − Gf − r) = ‖r(y)‖² + ε‖f(y)‖² − ‖y − r(y)‖²
//! f(y) = Π_C(Gᵀy / ε),   r(y) = w − G f(y)
//! ```
//!
//! so d is concave and once differentiable, ∇d = 2(r − y), and since f(y) is feasible the duality
//! gap is exactly ‖y − r‖². Π_C is exact and cheap: f = Π_K(v + λN) blockwise, with λ ≥ 0 the root
//! of the piecewise-linear, nondecreasing total normal force (found by walking its breakpoints).
//! Its generalized Jacobian J (a 3 × 3 block per contact and a rank-one term while Σ nᵀf = γ
//! binds) gives the Newton matrix H = I + G J Gᵀ / ε, 6 × 6 and positive definite whatever the
//! contact count; the step is damped by a search on d's slope along it (d itself carries the
//! rounding of terms of the size of ‖Gᵀy‖²/ε). No allocation per solve once the workspace has seen
//! the contact count.
//!
//! The cone duals clarabel would return follow from the projection's own optimality: with
//! f = Π_K(u), u − f = −ζ and ζ_i in the dual cone, so the primal multipliers are 2εζ_i for the
//! cones and 2ελ for the summed-normal-force row.

use nalgebra::{Matrix6, Vector3, Vector6};

use crate::Real;
use crate::fc::{FcContact, FcSolution};

/// Newton iterations before a solve is handed to clarabel.
const MAX_ITERATIONS: usize = 50;
/// Stop when the duality gap ‖y − r‖² is below this (forces then within √(gap/ε) of the optimum).
const GAP: Real = 1e-20;
/// Slope evaluations of one line search.
const LINE_SEARCH: usize = 30;

/// The projection's state of one contact at its optimum.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Region {
    /// Strictly inside the cone: the force is u itself.
    Interior,
    /// In the polar cone: the force is zero.
    Apex,
    /// Projected onto the cone's surface: J = e eᵀ + κ b bᵀ.
    Surface { e: Vector3<Real>, b: Vector3<Real>, kappa: Real },
}

/// Per-contact data shared by the disturbances of one solve.
#[derive(Debug, Clone, Copy)]
struct Contact {
    p: Vector3<Real>,
    n: Vector3<Real>,
    /// G_i G_iᵀ with G_i = [I; [p]×].
    ggt: Matrix6<Real>,
}

/// One projection's result.
#[derive(Debug, Clone, Copy)]
struct Projected {
    f: Vector3<Real>,
    region: Region,
    /// v_i + λ n_i − f_i (= −ζ_i).
    excess: Vector3<Real>,
}

/// Outcome of a Newton solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Outcome {
    /// Converged in this many iterations.
    Solved(usize),
    /// Did not reach the gap tolerance (the caller falls back to clarabel).
    Failed,
}

/// Workspace of the Newton solver; one per [`crate::ForceClosure`].
#[derive(Debug, Clone, Default)]
pub(crate) struct DualNewton {
    contacts: Vec<Contact>,
    proj: Vec<Projected>,
    trial: Vec<Projected>,
    breaks: Vec<(Real, Real)>,
    mu: Real,
    gamma: Real,
    eps: Real,
    /// Newton iterations over all solves (for profiling).
    pub iterations: u64,
}

/// G_i = [I; [p]×], the wrench of a force at `p`.
fn wrench_matrix(p: &Vector3<Real>) -> nalgebra::Matrix6x3<Real> {
    let mut g = nalgebra::Matrix6x3::zeros();
    for a in 0..3 {
        let mut e = Vector3::zeros();
        e[a] = 1.0;
        let t = p.cross(&e);
        g[(a, a)] = 1.0;
        g[(3, a)] = t.x;
        g[(4, a)] = t.y;
        g[(5, a)] = t.z;
    }
    g
}

/// G_i x = (x, p × x): the wrench of force `x` at `p`.
pub(crate) fn lift(p: &Vector3<Real>, x: &Vector3<Real>) -> Vector6<Real> {
    let t = p.cross(x);
    Vector6::new(x.x, x.y, x.z, t.x, t.y, t.z)
}

impl DualNewton {
    /// Prepares the contacts shared by the disturbances (μ > 0 and ε > 0: see
    /// [`crate::ForceClosure`] for when clarabel solves instead).
    pub(crate) fn prepare(&mut self, contacts: &[FcContact], mu: Real, gamma: Real, eps: Real) {
        self.mu = mu;
        self.gamma = gamma;
        self.eps = eps;
        self.contacts.clear();
        self.contacts.extend(contacts.iter().map(|c| {
            let g = wrench_matrix(&c.p);
            Contact { p: c.p, n: c.n, ggt: g * g.transpose() }
        }));
    }

    /// The projection of v_i = G_iᵀ y / ε onto C, into `trial` or `proj`; returns λ.
    fn project(&mut self, y: &Vector6<Real>, into_trial: bool) -> Real {
        let (mu, eps, gamma) = (self.mu, self.eps, self.gamma);
        let yf = Vector3::new(y[0], y[1], y[2]);
        let yt = Vector3::new(y[3], y[4], y[5]);
        // Each contact's normal force as a function of λ: 0 until a = α + λ reaches −μτ, then
        // slope 1/(1+μ²) until a = τ/μ, then slope 1.
        let s_mid = 1.0 / (1.0 + mu * mu);
        self.breaks.clear();
        let mut phi0 = 0.0;
        let mut slope = 0.0;
        for c in &self.contacts {
            let v = (yf + yt.cross(&c.p)) / eps;
            let alpha = c.n.dot(&v);
            let tau = (v - alpha * c.n).norm();
            let lo = -mu * tau - alpha;
            let hi = tau / mu - alpha;
            // At λ = 0⁺.
            if hi <= 0.0 {
                phi0 += alpha;
                slope += 1.0;
            } else if lo < 0.0 {
                phi0 += (alpha + mu * tau) * s_mid;
                slope += s_mid;
                self.breaks.push((hi, 1.0 - s_mid));
            } else {
                self.breaks.push((lo, s_mid));
                self.breaks.push((hi, 1.0 - s_mid));
            }
        }
        let lambda = if phi0 >= gamma {
            0.0
        } else {
            self.breaks.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            let (mut at, mut phi) = (0.0, phi0);
            let mut root = None;
            for &(b, ds) in &self.breaks {
                if slope > 0.0 && phi + slope * (b - at) >= gamma {
                    root = Some(at + (gamma - phi) / slope);
                    break;
                }
                phi += slope * (b - at);
                at = b;
                slope += ds;
            }
            // Past the last breakpoint every contact has slope 1.
            root.unwrap_or(at + (gamma - phi) / slope.max(Real::MIN_POSITIVE))
        };
        let out = if into_trial { &mut self.trial } else { &mut self.proj };
        out.clear();
        for c in &self.contacts {
            let u = (yf + yt.cross(&c.p)) / eps + lambda * c.n;
            let a = c.n.dot(&u);
            let t = u - a * c.n;
            let tau = t.norm();
            let (f, region) = if tau <= mu * a {
                (u, Region::Interior)
            } else if mu * tau <= -a {
                (Vector3::zeros(), Region::Apex)
            } else {
                let th = t / tau;
                let s = (a + mu * tau) * s_mid;
                let f = s * (c.n + mu * th);
                let e = (c.n + mu * th) * s_mid.sqrt();
                let b = c.n.cross(&th);
                (f, Region::Surface { e, b, kappa: s * mu / tau })
            };
            out.push(Projected { f, region, excess: u - f });
        }
        lambda
    }

    /// r = w − Σ G_i f_i over `proj` (or `trial`).
    fn residual(&self, w: &Vector6<Real>, trial: bool) -> Vector6<Real> {
        let proj = if trial { &self.trial } else { &self.proj };
        let mut r = *w;
        for (c, p) in self.contacts.iter().zip(proj) {
            r -= lift(&c.p, &p.f);
        }
        r
    }

    fn dual_value(&self, y: &Vector6<Real>, r: &Vector6<Real>, trial: bool) -> Real {
        let proj = if trial { &self.trial } else { &self.proj };
        r.norm_squared() + self.eps * proj.iter().map(|p| p.f.norm_squared()).sum::<Real>()
            - (y - r).norm_squared()
    }

    /// Solves the disturbance `w` from the best of the dual points `starts` (the residual of an
    /// earlier optimum; y = 0, the optimum of a grasp in force closure as ε → 0). On success `out`
    /// holds the optimal forces and clarabel's duals.
    pub(crate) fn solve(
        &mut self,
        w: &Vector6<Real>,
        starts: &[Vector6<Real>],
        out: &mut FcSolution,
    ) -> Outcome {
        // The start with the largest dual value.
        let (mut y, mut lambda, mut r, mut d) = (Vector6::zeros(), 0.0, Vector6::zeros(), Real::NEG_INFINITY);
        for start in starts {
            let l = self.project(start, true);
            let rs = self.residual(w, true);
            let ds = self.dual_value(start, &rs, true);
            if ds > d {
                (y, lambda, r, d) = (*start, l, rs, ds);
                std::mem::swap(&mut self.proj, &mut self.trial);
            }
        }
        if !d.is_finite() {
            return Outcome::Failed;
        }
        for it in 0..MAX_ITERATIONS {
            let g = r - y;
            if !g.iter().all(|v| v.is_finite()) {
                return Outcome::Failed;
            }
            if g.norm_squared() <= GAP {
                self.write(lambda, out);
                return Outcome::Solved(it);
            }
            let h = self.newton_matrix(lambda);
            let Some(chol) = h.cholesky() else { return Outcome::Failed };
            let step = chol.solve(&g);
            // d along the step is concave, its slope φ'(t) = 2 (r(t) − y(t))ᵀ step decreasing,
            // and d(t) − d(0) ≥ t φ'(t) where φ'(t) ≥ 0: take the whole step where φ'(1) ≥ 0,
            // else search (safeguarded regula falsi; a step across a kink can overshoot by orders
            // of magnitude) for a t with φ'(t) in [0, φ'(0)/2], or keep the largest t seen with
            // φ'(t) > 0. Slopes, unlike values of d, carry no cancellation.
            let slope0 = g.dot(&step);
            if slope0 <= 0.0 {
                return Outcome::Failed;
            }
            let (mut lo, mut slope_lo) = (0.0, slope0);
            let (mut hi, mut slope_hi) = (1.0, 0.0);
            let mut t = 1.0;
            let (mut kept_lo, mut kept_hi) = (false, false);
            let mut accepted = None;
            for probe in 0..LINE_SEARCH {
                let yt = y + t * step;
                let lt = self.project(&yt, true);
                let rt = self.residual(w, true);
                let st = (rt - yt).dot(&step);
                if st >= 0.0 && (probe == 0 || st <= 0.5 * slope0) {
                    accepted = Some((yt, lt, rt));
                    break;
                }
                // Illinois: an end kept twice in a row counts half, so that a slope that falls
                // steeply just past one end does not leave the bracket shrinking by a few per cent.
                if st > 0.0 {
                    (lo, slope_lo) = (t, st);
                    if kept_hi {
                        slope_hi *= 0.5;
                    }
                    (kept_lo, kept_hi) = (false, true);
                } else {
                    (hi, slope_hi) = (t, st);
                    if kept_lo {
                        slope_lo *= 0.5;
                    }
                    (kept_lo, kept_hi) = (true, false);
                }
                t = lo + (hi - lo) * (slope_lo / (slope_lo - slope_hi)).clamp(0.01, 0.99);
            }
            let (yt, lt, rt) = match accepted {
                Some(a) => a,
                None if lo > 0.0 => {
                    let yt = y + lo * step;
                    let lt = self.project(&yt, true);
                    (yt, lt, self.residual(w, true))
                }
                None => return Outcome::Failed,
            };
            y = yt;
            lambda = lt;
            r = rt;
            std::mem::swap(&mut self.proj, &mut self.trial);
            self.iterations += 1;
        }
        Outcome::Failed
    }

    /// H = I + G J Gᵀ / ε at the current projection.
    fn newton_matrix(&self, lambda: Real) -> Matrix6<Real> {
        let mut h = Matrix6::zeros();
        // u = G D N and NᵀDN for the rank-one term of a binding Σ nᵀf = γ.
        let mut u = Vector6::zeros();
        let mut ndn = 0.0;
        for (c, p) in self.contacts.iter().zip(&self.proj) {
            match p.region {
                Region::Interior => {
                    h += c.ggt;
                    u += lift(&c.p, &c.n);
                    ndn += 1.0;
                }
                Region::Apex => {}
                Region::Surface { e, b, kappa } => {
                    let ge = lift(&c.p, &e);
                    let gb = lift(&c.p, &b);
                    h += ge * ge.transpose() + kappa * (gb * gb.transpose());
                    // D n = e (eᵀn) + κ b (bᵀn); b ⟂ n.
                    let en = e.dot(&c.n);
                    u += ge * en;
                    ndn += en * en;
                }
            }
        }
        if lambda > 0.0 && ndn > 0.0 {
            h -= (u * u.transpose()) / ndn;
        }
        h / self.eps + Matrix6::identity()
    }

    /// The optimal forces and clarabel's duals (cones: z0 = ζ_n/μ, z_t = tangential ζ, each times
    /// 2ε; the summed-normal-force row: 2ελ).
    fn write(&self, lambda: Real, out: &mut FcSolution) {
        out.forces.clear();
        out.cone_duals.clear();
        let two_eps = 2.0 * self.eps;
        for (c, p) in self.contacts.iter().zip(&self.proj) {
            out.forces.push(p.f);
            let zeta = -p.excess;
            let zn = zeta.dot(&c.n);
            out.cone_duals.push((two_eps * zn / self.mu, two_eps * (zeta - zn * c.n)));
        }
        out.sum_dual = two_eps * lambda;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_projection_lands_in_the_cones_with_the_normal_force_bound_met() {
        let mut dn = DualNewton::default();
        let contacts: Vec<FcContact> = (0..4)
            .map(|k| {
                let a = k as Real * 1.7;
                let p = Vector3::new(a.cos(), a.sin(), 0.3 * a.sin());
                FcContact { p, n: -p.normalize() }
            })
            .collect();
        dn.prepare(&contacts, 0.6, 1.0, 1e-3);
        for y in [Vector6::zeros(), Vector6::new(0.3, -0.2, 0.1, 0.05, 0.0, -0.4), Vector6::repeat(-1e-3)] {
            let lambda = dn.project(&y, false);
            let total: Real = dn.proj.iter().zip(&contacts).map(|(p, c)| p.f.dot(&c.n)).sum();
            assert!(total >= 1.0 - 1e-12, "Σ nᵀf = {total}");
            if lambda > 0.0 {
                assert!((total - 1.0).abs() < 1e-12, "a binding bound is met exactly: {total}");
            }
            for (p, c) in dn.proj.iter().zip(&contacts) {
                let a = p.f.dot(&c.n);
                let t = (p.f - a * c.n).norm();
                assert!(t <= 0.6 * a + 1e-12, "in the cone: ‖t‖ = {t}, a = {a}");
                // Moreau: f ⟂ ζ.
                assert!(p.f.dot(&p.excess).abs() < 1e-9 * (1.0 + p.f.norm() * p.excess.norm()));
            }
        }
    }

    #[test]
    fn the_newton_matrix_is_the_derivative_of_the_residual() {
        let mut dn = DualNewton::default();
        let mut worst: Real = 0.0;
        for trial in 0..200 {
            let k = 1 + trial % 6;
            let contacts: Vec<FcContact> = (0..k)
                .map(|i| {
                    let a = (trial * 7 + i * 3) as Real * 0.91;
                    let p = Vector3::new(a.cos(), (1.3 * a).sin(), 0.4 * (2.1 * a).cos());
                    let n = (-p.normalize() + Vector3::new(0.3 * (5.0 * a).sin(), 0.2, -0.1)).normalize();
                    FcContact { p, n }
                })
                .collect();
            dn.prepare(&contacts, 0.5, 1.0, 1e-2);
            let y = Vector6::from_fn(|r, _| ((trial * 6 + r) as Real * 1.37).sin() * 0.05);
            let w = Vector6::zeros();
            let lambda = dn.project(&y, false);
            let h = dn.newton_matrix(lambda);
            let step = 1e-7;
            for c in 0..6 {
                let mut yp = y;
                yp[c] += step;
                let mut ym = y;
                ym[c] -= step;
                dn.project(&yp, true);
                let rp = dn.residual(&w, true);
                dn.project(&ym, true);
                let rm = dn.residual(&w, true);
                // d(Gf)/dy = −dr/dy = (H − I)
                let fd = -(rp - rm) / (2.0 * step);
                let an = (h - Matrix6::identity()).column(c).into_owned();
                let err = (fd - an).norm() / (1.0 + an.norm());
                worst = worst.max(err);
                assert!(err < 1e-4, "trial {trial} column {c}: fd {fd:?} against {an:?} (λ {lambda})");
            }
        }
        println!("worst {worst:e}");
    }
}
