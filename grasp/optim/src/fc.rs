//! Force-closure energy Φ = Σ_j Φ_j (docs/design.md §6), each Φ_j the optimum of a second-order cone
//! program, and its gradient with respect to the contact positions and normals by the envelope
//! theorem (the derivative of the Lagrangian at the optimum). Each program is solved by a
//! semismooth Newton method on its 6-d dual ([`crate::fc_newton`]), warm-started from the last
//! optimum of the same disturbance; clarabel solves where that method does not apply (no friction,
//! no regularization or normals that are not unit vectors: the dual needs ε > 0 and cones with an
//! interior) or does not converge, and is the reference the tests hold the fast path to.
//!
//! For disturbance wrench w_j = β t_j and contacts i with position p_i (relative to the centre of
//! mass, divided by the half-diagonal) and inward unit normal n_i:
//!
//! ```text
//! Φ_j = min_f ‖w_j − Σ_i G_i f_i‖² + ε‖f‖²   G_i = [I; [p_i]×]
//!       s.t. ‖(I − n_i n_iᵀ) f_i‖ ≤ μ n_iᵀ f_i     (friction cone, one 4-d second-order cone)
//!            Σ_i n_iᵀ f_i ≥ γ                       (the fingers must press)
//! ```
//!
//! In clarabel's form `min ½xᵀPx + qᵀx, Ax + s = b, s ∈ K`: P = 2(GᵀG + εI), q = −2Gᵀw, and the cone rows
//! s_i = [μ nᵀf; (I − nnᵀ)f] (A = −[μ nᵀ; I − nnᵀ], b = 0), s_0 = Σ nᵀf − γ (A = −[nᵀ…], b = −γ).
//! With the optimal primal f* and dual z*, dΦ/dθ = ∂(‖w − Gf*‖²)/∂θ + z*ᵀ(∂A/∂θ) f*.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{Vector3, Vector6};

use crate::Real;
use crate::fc_newton::{DualNewton, Outcome, lift};

/// Parameters of the force-closure QP.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FcParams {
    /// Coulomb friction coefficient μ of the cones.
    pub mu: Real,
    /// Lower bound γ on the summed normal force.
    pub gamma: Real,
    /// Magnitude β of the disturbance wrench.
    pub beta: Real,
    /// Tikhonov term ε‖f‖² added to each Φ_j: makes the optimal forces unique and bounded
    /// (without it the optimum can carry large cancelling forces, which makes Φ jump as soon as
    /// the contacts move between two solves).
    pub regularization: Real,
    /// Which solver solves each program (clarabel is the reference, and what runs recorded
    /// before the Newton method solved with).
    pub solver: FcSolver,
}

/// The solver of the force-closure programs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FcSolver {
    /// Semismooth Newton on the dual, warm-started; clarabel where it does not apply or fails.
    #[default]
    Newton,
    /// clarabel's interior-point method for every program.
    Clarabel,
}

impl Default for FcParams {
    fn default() -> Self {
        // μ a little below the simulator's sliding friction (0.8), so an optimized grasp keeps a
        // margin in MuJoCo; β = γ = 1 as in BODex.
        FcParams { mu: 0.6, gamma: 1.0, beta: 1.0, regularization: 1e-3, solver: FcSolver::Newton }
    }
}

/// The six pure-force disturbances ±x, ±y, ±z (the default set).
pub fn pure_forces() -> Vec<Vector6<Real>> {
    let mut v = Vec::with_capacity(6);
    for k in 0..3 {
        for s in [1.0, -1.0] {
            let mut w = Vector6::zeros();
            w[k] = s;
            v.push(w);
        }
    }
    v
}

/// One contact of the QP: normalized position and inward unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FcContact {
    /// Position relative to the centre of mass, divided by the half-diagonal.
    pub p: Vector3<Real>,
    /// Unit normal pointing into the object (the direction fingers push).
    pub n: Vector3<Real>,
}

/// Optimal forces and duals of one disturbance, kept to evaluate the surrogate between solves.
#[derive(Debug, Clone, Default)]
pub struct FcSolution {
    /// Per contact, the optimal force.
    pub forces: Vec<Vector3<Real>>,
    /// Per contact, the cone dual (z0, z_t).
    pub cone_duals: Vec<(Real, Vector3<Real>)>,
    /// Dual of the summed-normal-force row.
    pub sum_dual: Real,
}

/// Φ, its gradients and the per-disturbance solutions.
#[derive(Debug, Clone, Default)]
pub struct FcEval {
    /// Σ_j Φ_j.
    pub value: Real,
    /// dΦ/dp_i (normalized positions).
    pub grad_p: Vec<Vector3<Real>>,
    /// dΦ/dn_i.
    pub grad_n: Vec<Vector3<Real>>,
    /// One solution per disturbance.
    pub solutions: Vec<FcSolution>,
    /// Disturbances whose QP did not reach `Solved`/`AlmostSolved` (their last solution is kept).
    pub failed: usize,
}

/// Solves the force-closure QPs. Reuses its buffers; one per thread.
#[derive(Debug, Clone)]
pub struct ForceClosure {
    params: FcParams,
    disturbances: Vec<Vector6<Real>>,
    newton: DualNewton,
    /// Solves run so far (for profiling).
    pub solves: u64,
    /// Of those, the ones the Newton method handed to clarabel (it did not converge).
    pub fallbacks: u64,
    /// The contact sets solved while recording ([`ForceClosure::record`]).
    recorded: Option<Vec<Vec<FcContact>>>,
}

fn settings() -> DefaultSettings<Real> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .max_iter(60)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .build()
        .expect("static clarabel settings are valid")
}

/// One contact group's program in clarabel's form; the disturbances change only q.
struct ClarabelQp {
    g: Vec<[Real; 6]>,
    p: CscMatrix<Real>,
    a: CscMatrix<Real>,
    b: Vec<Real>,
    cones: Vec<SupportedConeT<Real>>,
    solver: Option<DefaultSolver<Real>>,
}

impl ClarabelQp {
    fn new(params: &FcParams, contacts: &[FcContact]) -> Self {
        let k = contacts.len();
        let nv = 3 * k;
        // G (6 × 3k) and P = 2 GᵀG, upper triangle in CSC.
        let mut g = vec![[0.0; 6]; nv];
        for (i, c) in contacts.iter().enumerate() {
            for a in 0..3 {
                let mut e = Vector3::zeros();
                e[a] = 1.0;
                let t = c.p.cross(&e);
                g[3 * i + a] = [e.x, e.y, e.z, t.x, t.y, t.z];
            }
        }
        let dot6 = |a: &[Real; 6], b: &[Real; 6]| a.iter().zip(b).map(|(x, y)| x * y).sum::<Real>();
        let mut colptr = Vec::with_capacity(nv + 1);
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        colptr.push(0);
        for col in 0..nv {
            for row in 0..=col {
                rowval.push(row);
                let reg = if row == col { params.regularization } else { 0.0 };
                nzval.push(2.0 * (dot6(&g[row], &g[col]) + reg));
            }
            colptr.push(rowval.len());
        }
        let p = CscMatrix::new(nv, nv, colptr, rowval, nzval);
        // A: row 0 the summed normal force, then 4 rows per contact.
        let m = 1 + 4 * k;
        let mut colptr = Vec::with_capacity(nv + 1);
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        colptr.push(0);
        for (i, c) in contacts.iter().enumerate() {
            let n = c.n;
            for a in 0..3 {
                rowval.push(0);
                nzval.push(-n[a]);
                rowval.push(1 + 4 * i);
                nzval.push(-params.mu * n[a]);
                for r in 0..3 {
                    let proj = if r == a { 1.0 } else { 0.0 } - n[r] * n[a];
                    rowval.push(2 + 4 * i + r);
                    nzval.push(-proj);
                }
                colptr.push(rowval.len());
            }
        }
        let a = CscMatrix::new(m, nv, colptr, rowval, nzval);
        let mut b = vec![0.0; m];
        b[0] = -params.gamma;
        let mut cones = vec![SupportedConeT::NonnegativeConeT(1)];
        cones.extend((0..k).map(|_| SupportedConeT::SecondOrderConeT(4)));
        ClarabelQp { g, p, a, b, cones, solver: None }
    }

    /// Solves for disturbance `w` (re-using the last solver with a new q, else a fresh one);
    /// `None` when neither reaches `Solved`/`AlmostSolved`.
    fn solve(&mut self, w: &Vector6<Real>, solves: &mut u64) -> Option<FcSolution> {
        let q: Vec<Real> =
            self.g.iter().map(|col| -2.0 * (0..6).map(|r| col[r] * w[r]).sum::<Real>()).collect();
        let solved = |s: &DefaultSolver<Real>| {
            matches!(s.solution.status, SolverStatus::Solved | SolverStatus::AlmostSolved)
        };
        let mut ok = false;
        if let Some(s) = self.solver.as_mut()
            && s.update_q(&q).is_ok()
        {
            s.solve();
            *solves += 1;
            ok = solved(s);
        }
        if !ok {
            self.solver = DefaultSolver::new(&self.p, &q, &self.a, &self.b, &self.cones, settings()).ok();
            if let Some(s) = self.solver.as_mut() {
                s.solve();
                *solves += 1;
                ok = solved(s);
            }
        }
        let s = self.solver.as_ref().filter(|_| ok)?;
        let (x, z) = (&s.solution.x, &s.solution.z);
        let k = self.g.len() / 3;
        Some(FcSolution {
            forces: (0..k).map(|i| Vector3::new(x[3 * i], x[3 * i + 1], x[3 * i + 2])).collect(),
            cone_duals: (0..k)
                .map(|i| {
                    let o = 1 + 4 * i;
                    (z[o], Vector3::new(z[o + 1], z[o + 2], z[o + 3]))
                })
                .collect(),
            sum_dual: z[0],
        })
    }
}

impl ForceClosure {
    /// A solver for `params` and the disturbance wrenches (unit directions, scaled by β).
    pub fn new(params: FcParams, disturbances: Vec<Vector6<Real>>) -> Self {
        ForceClosure {
            params,
            disturbances,
            newton: DualNewton::default(),
            solves: 0,
            fallbacks: 0,
            recorded: None,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &FcParams {
        &self.params
    }

    /// From now on keeps every contact set [`ForceClosure::solve`] is given (the programs real
    /// optimizations pose, for the solver tests and benchmark).
    pub fn record(&mut self) {
        self.recorded.get_or_insert_with(Vec::new);
    }

    /// The contact sets recorded so far; recording goes on.
    pub fn take_recorded(&mut self) -> Vec<Vec<FcContact>> {
        self.recorded.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// Newton iterations run so far (for profiling).
    pub fn newton_iterations(&self) -> u64 {
        self.newton.iterations
    }

    /// Whether the Newton method solves these contacts' programs: it needs friction, the
    /// regularization, at least one contact and unit normals (clarabel's rows are defined for any
    /// n, which the finite-difference tests use).
    fn newton_applies(&self, contacts: &[FcContact]) -> bool {
        self.params.solver == FcSolver::Newton
            && self.params.mu > 0.0
            && self.params.regularization > 0.0
            && !contacts.is_empty()
            && contacts.iter().all(|c| (c.n.norm_squared() - 1.0).abs() <= 1e-9)
    }

    /// Solves every disturbance's QP for `contacts` and returns Φ with its exact gradients.
    /// `previous` (same contact count) warm-starts the Newton method and supplies the solution
    /// kept for a disturbance whose solve fails.
    pub fn solve(&mut self, contacts: &[FcContact], previous: Option<&FcEval>) -> FcEval {
        let k = contacts.len();
        let p = self.params;
        if let Some(r) = self.recorded.as_mut() {
            r.push(contacts.to_vec());
        }
        let newton = self.newton_applies(contacts);
        if newton {
            self.newton.prepare(contacts, p.mu, p.gamma, p.regularization);
        }
        let mut clarabel: Option<ClarabelQp> = None;
        let mut out = FcEval {
            value: 0.0,
            grad_p: vec![Vector3::zeros(); k],
            grad_n: vec![Vector3::zeros(); k],
            solutions: Vec::with_capacity(self.disturbances.len()),
            failed: 0,
        };
        let previous = |j: usize| previous.and_then(|p| p.solutions.get(j)).filter(|s| s.forces.len() == k);
        for j in 0..self.disturbances.len() {
            let w = self.disturbances[j] * p.beta;
            let mut sol = None;
            if newton {
                // The dual optimum is the residual w − Gf: start from the best of zero (a grasp
                // in force closure), the residual of an even press at a few scales, and that of
                // this disturbance's last forces at the new contacts.
                let mut even = w;
                contacts.iter().for_each(|c| even -= lift(&c.p, &(c.n * (p.gamma / k as Real))));
                let mut starts =
                    [Vector6::zeros(), even, even * 0.1, even * 0.01, even * 0.001, Vector6::zeros()];
                let mut n = 5;
                if let Some(prev) = previous(j) {
                    starts[5] = w;
                    contacts.iter().zip(&prev.forces).for_each(|(c, f)| starts[5] -= lift(&c.p, f));
                    n = 6;
                }
                let mut s = FcSolution::default();
                self.solves += 1;
                match self.newton.solve(&w, &starts[..n], &mut s) {
                    Outcome::Solved(_) => sol = Some(s),
                    Outcome::Failed => self.fallbacks += 1,
                }
            }
            if sol.is_none() {
                sol =
                    clarabel.get_or_insert_with(|| ClarabelQp::new(&p, contacts)).solve(&w, &mut self.solves);
            }
            let sol = sol.unwrap_or_else(|| {
                out.failed += 1;
                previous(j).cloned().unwrap_or_else(|| FcSolution {
                    forces: contacts.iter().map(|c| c.n * (p.gamma / k as Real)).collect(),
                    cone_duals: vec![(0.0, Vector3::zeros()); k],
                    sum_dual: 0.0,
                })
            });
            self.accumulate(contacts, &w, &sol, &mut out);
            out.solutions.push(sol);
        }
        out
    }

    /// Φ and its gradients for fixed forces and duals (the surrogate used between solves; equal
    /// to [`ForceClosure::solve`]'s value and gradient where the solutions are optimal).
    pub fn evaluate_fixed(&self, contacts: &[FcContact], solutions: &[FcSolution]) -> FcEval {
        let k = contacts.len();
        let mut out = FcEval {
            value: 0.0,
            grad_p: vec![Vector3::zeros(); k],
            grad_n: vec![Vector3::zeros(); k],
            solutions: Vec::new(),
            failed: 0,
        };
        for (t, sol) in self.disturbances.iter().zip(solutions) {
            let w = t * self.params.beta;
            self.accumulate(contacts, &w, sol, &mut out);
        }
        out
    }

    fn accumulate(&self, contacts: &[FcContact], w: &Vector6<Real>, sol: &FcSolution, out: &mut FcEval) {
        // Residual r = w − Σ G_i f_i.
        let mut rf = Vector3::new(w[0], w[1], w[2]);
        let mut rt = Vector3::new(w[3], w[4], w[5]);
        for (c, f) in contacts.iter().zip(&sol.forces) {
            rf -= f;
            rt -= c.p.cross(f);
        }
        out.value += rf.norm_squared()
            + rt.norm_squared()
            + self.params.regularization * sol.forces.iter().map(|f| f.norm_squared()).sum::<Real>();
        let mu = self.params.mu;
        for (i, (c, f)) in contacts.iter().zip(&sol.forces).enumerate() {
            // d‖r‖²/dp_i = −2 d(r_τ · (p_i × f_i))/dp_i = −2 f_i × r_τ.
            out.grad_p[i] -= 2.0 * f.cross(&rt);
            // Lagrangian terms zᵀ A(n) f.
            let (z0, zt) = sol.cone_duals[i];
            let nf = c.n.dot(f);
            out.grad_n[i] += -mu * z0 * f + nf * zt + zt.dot(&c.n) * f - sol.sum_dual * f;
        }
    }
}

/// The squeeze forces (N) of `contacts` (positions normalized as for Φ): the friction-cone forces
/// (`params.mu`) with summed normal force at least `total_normal` whose net wrench on the object
/// best matches lifting its weight (`weight` N upward through the centre of mass; 0 for a pure
/// grip), the smallest such forces (the ε‖f‖² term, `params.regularization`). `None` when the
/// solve fails.
pub fn squeeze_forces(
    contacts: &[FcContact],
    params: &FcParams,
    total_normal: Real,
    weight: Real,
) -> Option<Vec<Vector3<Real>>> {
    let params = FcParams { gamma: total_normal, beta: 1.0, ..*params };
    let mut w = Vector6::zeros();
    w[2] = weight;
    let eval = ForceClosure::new(params, vec![w]).solve(contacts, None);
    let sol = eval.solutions.into_iter().next()?;
    (eval.failed == 0 && sol.forces.iter().all(|f| f.iter().all(|v| v.is_finite()))).then_some(sol.forces)
}
