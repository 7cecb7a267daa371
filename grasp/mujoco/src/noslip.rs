//! The lift test's noslip pass without MuJoCo's dual matrix.
//!
//! MuJoCo's noslip pass (`mj_solNoSlip`, run per constraint island) is projected Gauss–Seidel
//! over the friction rows (joint friction loss, then each elliptic contact's tangential and
//! torsional rows with its normal force held) on the dual matrix `A = J M⁻¹ Jᵀ`. To have that
//! matrix MuJoCo builds the whole `efc_AR` (every row against every row) in the position stage of
//! every step, and recomputes its sparsity pattern each time: that was a fifth of a bimanual lift
//! test's time, for a pass that reads a few rows of it.
//!
//! [`NoSlip::apply`] runs the same iteration on the factor instead. With `M = Lᵀ D L` (MuJoCo's
//! `qLD`) and `Ĥ_r = D^-½ L⁻ᵀ J_rᵀ` for each friction row `r`, the entries it needs are
//! `A_rs = Ĥ_r · Ĥ_s`, and a row's residual `b_r + (A f)_r` is `b_r + Ĥ_r · u` with
//! `u = D^-½ L⁻ᵀ Jᵀ f`, which each block update moves by `Σ δf_r Ĥ_r`. `Ĥ_r` is nonzero only on
//! the dofs of `J_r`'s kinematic chains, so every product is over ~16 dofs, not `nv`. The sweep
//! order, the per-island termination, the cost-change guard and the QCQP (MuJoCo's own
//! `mju_QCQP2`/`mju_QCQP3`) are MuJoCo's; the result equals `mj_solNoSlip`'s to rounding
//! (`tests/noslip.rs` compares the two step by step).

use mujoco_rs::mujoco_c as mj;

// MuJoCo's QCQP of the elliptic cone's friction update (engine_util_solve.h, exported as MJAPI
// but not declared in mujoco.h): min ½ xᵀ A x + xᵀ b subject to Σ (x_i / d_i)² ≤ r²; 1 if the
// constraint is active.
unsafe extern "C" {
    fn mju_QCQP2(res: *mut f64, a: *const f64, b: *const f64, d: *const f64, r: f64) -> i32;
    fn mju_QCQP3(res: *mut f64, a: *const f64, b: *const f64, d: *const f64, r: f64) -> i32;
}

/// MuJoCo's `mjMINVAL`.
const MINVAL: f64 = 1e-15;

/// `n` values at `p`, or none when `n` is 0 (MuJoCo leaves the pointer of an empty array null).
///
/// # Safety
///
/// With `n > 0`, `p` points to `n` initialized values that outlive `'a` and are not written
/// through another pointer meanwhile.
unsafe fn array<'a, T>(p: *const T, n: usize) -> &'a [T] {
    if n == 0 || p.is_null() { &[] } else { unsafe { std::slice::from_raw_parts(p, n) } }
}

/// Scratch of the noslip pass, kept between steps so that a step allocates nothing once the
/// buffers have grown to the scene's largest constraint set.
#[derive(Default)]
pub struct NoSlip {
    /// `efc` row → slot of its `Ĥ` row, or `usize::MAX` (not a friction row).
    slot: Vec<usize>,
    /// `Ĥ` rows, `nv` values each (zero off their pattern).
    hat: Vec<f64>,
    /// Pattern of each slot: `pattern[pattern_at[s]..pattern_at[s + 1]]`, dof indices.
    pattern: Vec<usize>,
    pattern_at: Vec<usize>,
    /// `u = D^-½ L⁻ᵀ Jᵀ f`.
    u: Vec<f64>,
    /// Per dof: `1 / √D`.
    sqrt_inv_d: Vec<f64>,
    /// Per dof: the generation in which it was last put in a pattern.
    mark: Vec<u32>,
    generation: u32,
    /// `Jᵀ f`.
    qfrc: Vec<f64>,
}

/// Whether [`NoSlip::apply`] computes what MuJoCo's noslip pass does for `m`: elliptic cones and
/// no contact of more than four dimensions (MuJoCo's QCQP for five friction rows is not
/// exported). Otherwise the caller keeps MuJoCo's pass.
pub fn supported(m: &mj::mjModel) -> bool {
    let elliptic = m.opt.cone == mj::mjtCone::mjCONE_ELLIPTIC as i32;
    // SAFETY: geom_condim and pair_dim are model arrays of ngeom and npair entries.
    let (geoms, pairs) =
        unsafe { (array(m.geom_condim, m.ngeom as usize), array(m.pair_dim, m.npair as usize)) };
    elliptic && geoms.iter().chain(pairs).all(|&c| c <= 4)
}

impl NoSlip {
    /// The noslip pass of `d`'s constraint stage, after the main solver: `m.opt.noslip_iterations`
    /// sweeps (or fewer, by `m.opt.noslip_tolerance`) over the friction rows of each island, then
    /// `qfrc_constraint = Jᵀ f` and `qacc = qacc_smooth + M⁻¹ qfrc_constraint` as MuJoCo's
    /// `mj_dualFinish`. `efc_state` keeps the main solver's states.
    ///
    /// # Safety
    ///
    /// `d` is valid for `m` and its constraint stage has run (`efc_*`, `qLD`, `qacc_smooth`,
    /// the islands, `efc_b`); [`supported`] holds for `m`.
    pub unsafe fn apply(&mut self, m: &mj::mjModel, d: &mut mj::mjData) {
        let nv = m.nv as usize;
        let nefc = d.nefc as usize;
        if nefc == 0 {
            return;
        }
        // SAFETY (for every slice below): MuJoCo's documented array sizes for this mjData and
        // mjModel: efc arrays nefc, dof arrays nv, qLD and the M pattern nC, contacts ncon, the
        // island maps nisland and nefc; the Jacobian nJ (sparse) or nefc × nv (dense).
        let s = |p: *const f64, n: usize| unsafe { array(p, n) };
        let si = |p: *const i32, n: usize| unsafe { array(p, n) };
        let n_c = m.nC as usize;
        let sparse = unsafe { mj::mj_isSparse(m) } != 0;
        let efc_type = si(d.efc_type, nefc);
        let efc_id = si(d.efc_id, nefc);
        let efc_r = s(d.efc_R, nefc);
        let efc_b = s(d.efc_b, nefc);
        let floss = s(d.efc_frictionloss, nefc);
        let contacts = unsafe { array(d.contact, d.ncon as usize) };
        let qld = s(d.qLD, n_c);
        let m_rownnz = si(m.M_rownnz, nv);
        let m_rowadr = si(m.M_rowadr, nv);
        let m_colind = si(m.M_colind, n_c);
        let parent = si(m.dof_parentid, nv);
        let (ne, nf) = (d.ne as usize, d.nf as usize);
        const ELLIPTIC: i32 = mj::mjtConstraint::mjCNSTR_CONTACT_ELLIPTIC as i32;

        // The friction rows: [ne, ne + nf) and the rows after each elliptic contact's normal.
        self.slot.clear();
        self.slot.resize(nefc, usize::MAX);
        let mut friction_rows = 0;
        for i in ne..ne + nf {
            self.slot[i] = friction_rows;
            friction_rows += 1;
        }
        let mut i = ne + nf;
        while i < nefc {
            if efc_type[i] == ELLIPTIC {
                let dim = contacts[efc_id[i] as usize].dim as usize;
                for r in i + 1..i + dim {
                    self.slot[r] = friction_rows;
                    friction_rows += 1;
                }
                i += dim;
            } else {
                i += 1;
            }
        }

        // Ĥ of each friction row, on the closure of its Jacobian pattern under dof parents.
        self.hat.clear();
        self.hat.resize(friction_rows * nv, 0.0);
        self.pattern.clear();
        self.pattern_at.clear();
        self.mark.resize(nv, 0);
        let qld_diag_inv = s(d.qLDiagInv, nv);
        self.sqrt_inv_d.clear();
        self.sqrt_inv_d.extend(qld_diag_inv.iter().map(|x| x.sqrt()));
        for (r, &slot) in self.slot.iter().enumerate() {
            if slot == usize::MAX {
                continue;
            }
            self.generation = self.generation.wrapping_add(1);
            if self.generation == 0 {
                self.mark.fill(0);
                self.generation = 1;
            }
            let start = self.pattern.len();
            self.pattern_at.push(start);
            let h = &mut self.hat[slot * nv..(slot + 1) * nv];
            let mut add = |dof: usize, value: f64, pattern: &mut Vec<usize>, mark: &mut [u32]| {
                h[dof] = value;
                let mut j = dof as i32;
                while j >= 0 && mark[j as usize] != self.generation {
                    mark[j as usize] = self.generation;
                    pattern.push(j as usize);
                    j = parent[j as usize];
                }
            };
            if sparse {
                let (adr, nnz) =
                    unsafe { (*d.efc_J_rowadr.add(r) as usize, *d.efc_J_rownnz.add(r) as usize) };
                let cols = si(unsafe { d.efc_J_colind.add(adr) }, nnz);
                let vals = s(unsafe { d.efc_J.add(adr) }, nnz);
                for (&c, &v) in cols.iter().zip(vals) {
                    add(c as usize, v, &mut self.pattern, &mut self.mark);
                }
            } else {
                let vals = s(unsafe { d.efc_J.add(r * nv) }, nv);
                for (c, &v) in vals.iter().enumerate() {
                    if v != 0.0 {
                        add(c, v, &mut self.pattern, &mut self.mark);
                    }
                }
            }
            // x ← D^-½ L⁻ᵀ x, children before parents (dof indices grow down the tree).
            let pattern = &mut self.pattern[start..];
            pattern.sort_unstable_by(|a, b| b.cmp(a));
            for &i in pattern.iter() {
                let xi = h[i];
                if xi == 0.0 {
                    continue;
                }
                let adr = m_rowadr[i] as usize;
                for a in adr..adr + m_rownnz[i] as usize - 1 {
                    h[m_colind[a] as usize] -= qld[a] * xi;
                }
            }
            for &i in pattern.iter() {
                h[i] *= self.sqrt_inv_d[i];
            }
        }
        self.pattern_at.push(self.pattern.len());

        // u = D^-½ L⁻ᵀ Jᵀ f.
        self.qfrc.resize(nv, 0.0);
        self.u.resize(nv, 0.0);
        unsafe {
            mj::mj_mulJacTVec(m, d, self.qfrc.as_mut_ptr(), d.efc_force);
            mj::mj_solveM2(m, d, self.u.as_mut_ptr(), self.qfrc.as_ptr(), self.sqrt_inv_d.as_ptr(), 1);
        }

        // The sweeps, per island as MuJoCo runs them when its islands are on.
        let islands = d.nisland as usize;
        let island_on = m.opt.disableflags & mj::mjtDisableBit::mjDSBL_ISLAND as i32 == 0;
        let force = unsafe { std::slice::from_raw_parts_mut(d.efc_force, nefc) };
        let diag_m = |dof: usize| unsafe { *d.M.add((m_rowadr[dof] + m_rownnz[dof] - 1) as usize) };
        let ctx = Sweep {
            nv,
            hat: &self.hat,
            pattern: &self.pattern,
            pattern_at: &self.pattern_at,
            slot: &self.slot,
            efc_type,
            efc_id,
            efc_r,
            efc_b,
            floss,
            contacts,
            iterations: m.opt.noslip_iterations,
            tolerance: m.opt.noslip_tolerance,
        };
        if island_on && islands > 0 {
            for k in 0..islands {
                let (ne, nf, n, adr) = unsafe {
                    (
                        *d.island_ne.add(k) as usize,
                        *d.island_nf.add(k) as usize,
                        *d.island_nefc.add(k) as usize,
                        *d.island_iefcadr.add(k) as usize,
                    )
                };
                let list = si(unsafe { d.map_iefc2efc.add(adr) }, n);
                let (inv, dofadr) =
                    unsafe { (*d.island_nv.add(k) as usize, *d.island_idofadr.add(k) as usize) };
                let dofs = si(unsafe { d.map_idof2dof.add(dofadr) }, inv);
                let trace: f64 = dofs.iter().map(|&j| diag_m(j as usize)).sum();
                ctx.run(force, &mut self.u, |c| list[c] as usize, ne, nf, n, 1.0 / trace.max(MINVAL));
            }
        } else {
            let trace: f64 = (0..nv).map(diag_m).sum();
            ctx.run(force, &mut self.u, |c| c, ne, nf, nefc, 1.0 / trace.max(MINVAL));
        }

        // MuJoCo's mj_dualFinish.
        unsafe {
            mj::mj_mulJacTVec(m, d, d.qfrc_constraint, d.efc_force);
            mj::mj_solveM(m, d, d.qacc, d.qfrc_constraint, 1);
        }
        let qacc = unsafe { std::slice::from_raw_parts_mut(d.qacc, nv) };
        for (a, s) in qacc.iter_mut().zip(s(d.qacc_smooth, nv)) {
            *a += s;
        }
    }
}

/// What one island's sweeps read.
struct Sweep<'a> {
    nv: usize,
    hat: &'a [f64],
    pattern: &'a [usize],
    pattern_at: &'a [usize],
    slot: &'a [usize],
    efc_type: &'a [i32],
    efc_id: &'a [i32],
    efc_r: &'a [f64],
    efc_b: &'a [f64],
    floss: &'a [f64],
    contacts: &'a [mj::mjContact],
    iterations: i32,
    tolerance: f64,
}

impl Sweep<'_> {
    fn hat(&self, row: usize) -> (&[f64], &[usize]) {
        let s = self.slot[row];
        (&self.hat[s * self.nv..(s + 1) * self.nv], &self.pattern[self.pattern_at[s]..self.pattern_at[s + 1]])
    }

    /// `Ĥ_a · Ĥ_b` (rows of one contact or the same row: the same pattern).
    fn a(&self, a: usize, b: usize) -> f64 {
        let (ha, pattern) = self.hat(a);
        let (hb, _) = self.hat(b);
        pattern.iter().map(|&j| ha[j] * hb[j]).sum()
    }

    /// The residual `b_r + (A f)_r` without the row's own regularization (MuJoCo's
    /// `residual(…, flg_subR = 1)`).
    fn residual(&self, u: &[f64], row: usize) -> f64 {
        let (h, pattern) = self.hat(row);
        self.efc_b[row] + pattern.iter().map(|&j| h[j] * u[j]).sum::<f64>()
    }

    fn moved(&self, u: &mut [f64], row: usize, delta: f64) {
        if delta != 0.0 {
            let (h, pattern) = self.hat(row);
            for &j in pattern {
                u[j] += delta * h[j];
            }
        }
    }

    /// MuJoCo's `solNoSlip` over the island whose `c`-th constraint is `efc(c)`.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        force: &mut [f64],
        u: &mut [f64],
        efc: impl Fn(usize) -> usize,
        ne: usize,
        nf: usize,
        nefc: usize,
        scale: f64,
    ) {
        const ELLIPTIC: i32 = mj::mjtConstraint::mjCNSTR_CONTACT_ELLIPTIC as i32;
        for iter in 0..self.iterations.max(0) {
            let mut improvement = 0.0;
            if iter == 0 {
                improvement +=
                    (0..nefc).map(|c| 0.5 * force[efc(c)].powi(2) * self.efc_r[efc(c)]).sum::<f64>();
            }
            // Dry friction.
            for c in ne..ne + nf {
                let i = efc(c);
                let res = self.residual(u, i);
                let old = force[i];
                let a = self.a(i, i).max(MINVAL);
                force[i] = (force[i] - res / a).clamp(-self.floss[i], self.floss[i]);
                let delta = force[i] - old;
                improvement -= 0.5 * delta * delta * a + delta * res;
                self.moved(u, i, delta);
            }
            // Contact friction, each contact's normal force held.
            let mut c = ne + nf;
            while c < nefc {
                let i = efc(c);
                if self.efc_type[i] != ELLIPTIC {
                    c += 1;
                    continue;
                }
                let con = &self.contacts[self.efc_id[i] as usize];
                let dim = con.dim as usize;
                let n = dim - 1;
                let mut res = [0.0; 3];
                let mut old = [0.0; 3];
                let mut ac = [0.0; 9];
                for j in 0..n {
                    res[j] = self.residual(u, i + 1 + j);
                    old[j] = force[i + 1 + j];
                    for k in 0..n {
                        ac[j * n + k] = self.a(i + 1 + j, i + 1 + k);
                    }
                    ac[j * n + j] = ac[j * n + j].max(1e-10);
                }
                let mut bc = [0.0; 3];
                for j in 0..n {
                    bc[j] = res[j] - (0..n).map(|k| ac[j * n + k] * old[k]).sum::<f64>();
                }
                let normal = force[i];
                let mut v = [0.0; 3];
                if normal >= MINVAL {
                    // SAFETY: n is 2 or 3 (supported: dim ≤ 4); the buffers hold n, n × n and 5.
                    let active = unsafe {
                        if n == 2 {
                            mju_QCQP2(v.as_mut_ptr(), ac.as_ptr(), bc.as_ptr(), con.friction.as_ptr(), normal)
                        } else {
                            mju_QCQP3(v.as_mut_ptr(), ac.as_ptr(), bc.as_ptr(), con.friction.as_ptr(), normal)
                        }
                    };
                    if active != 0 {
                        let s: f64 = (0..n).map(|j| v[j] * v[j] / (con.friction[j] * con.friction[j])).sum();
                        let scale = (normal * normal / s.max(MINVAL)).sqrt();
                        for x in &mut v[..n] {
                            *x *= scale;
                        }
                    }
                }
                // MuJoCo's costChange: keep the update only if it lowers the cost.
                let mut delta = [0.0; 3];
                for j in 0..n {
                    delta[j] = v[j] - old[j];
                }
                let mut change: f64 = (0..n).map(|j| delta[j] * res[j]).sum();
                change += 0.5
                    * (0..n)
                        .map(|j| delta[j] * (0..n).map(|k| ac[j * n + k] * delta[k]).sum::<f64>())
                        .sum::<f64>();
                if change > 1e-10 {
                    change = 0.0;
                } else {
                    for j in 0..n {
                        force[i + 1 + j] = v[j];
                        self.moved(u, i + 1 + j, delta[j]);
                    }
                }
                improvement -= change;
                c += dim;
            }
            if improvement * scale < self.tolerance {
                break;
            }
        }
    }
}
