//! One Newton step of the interior-point method: residuals and complementarity targets,
//! the backward Riccati factorisation, the direction (forward rollout), its iterative
//! refinement, the recovery of slacks and multipliers, the step length and the step.

#![allow(non_snake_case)]

use nalgebra::{SMatrix, SVector};

use super::boxes::BoxResidual;
use super::cone::{NtScaling, Soc};
use super::{Bounds, MAX_REFINEMENTS, RiccatiSolver, bytes};
use crate::qp::Ocp2Data;

/// The right-hand side of a Newton system (`direction` reads it).
pub(super) struct Rhs<const NX: usize, const NU: usize> {
    /// Complementarity targets r_c of the upper and lower box rows.
    pub(super) rcx: Vec<BoxResidual<NX>>,
    pub(super) rcu: Vec<BoxResidual<NU>>,
    pub(super) rc_sig: f64,
    pub(super) rc_soc: Soc<NX>,
    /// Inequality residuals r_i (the dynamics' r_p is 0: the states are always the
    /// rollout of the inputs).
    pub(super) rix: Vec<BoxResidual<NX>>,
    pub(super) riu: Vec<BoxResidual<NU>>,
    pub(super) ri_sig: f64,
    pub(super) ri_soc: Soc<NX>,
    /// Stationarity residuals r_d.
    pub(super) rdx: Vec<SVector<f64, NX>>,
    pub(super) rdu: Vec<SVector<f64, NU>>,
    pub(super) rd_sig: f64,
}

impl<const NX: usize, const NU: usize> Rhs<NX, NU> {
    /// All residuals and targets zero: the Newton system of a sensitivity.
    pub(super) fn clear(&mut self) {
        for v in self.rcx.iter_mut().chain(self.rix.iter_mut()) {
            *v = BoxResidual::zeros();
        }
        for v in self.rcu.iter_mut().chain(self.riu.iter_mut()) {
            *v = BoxResidual::zeros();
        }
        for v in &mut self.rdx {
            *v = SVector::zeros();
        }
        for v in &mut self.rdu {
            *v = SVector::zeros();
        }
        (self.rc_sig, self.ri_sig, self.rd_sig) = (0.0, 0.0, 0.0);
        (self.rc_soc, self.ri_soc) = (Soc::zeros(), Soc::zeros());
    }

    pub(super) fn bytes(&self) -> usize {
        bytes(&self.rcx)
            + bytes(&self.rcu)
            + bytes(&self.rix)
            + bytes(&self.riu)
            + bytes(&self.rdx)
            + bytes(&self.rdu)
    }

    pub(super) fn zeros(n: usize) -> Self {
        Rhs {
            rcx: vec![BoxResidual::zeros(); n + 1],
            rcu: vec![BoxResidual::zeros(); n],
            rc_sig: 0.0,
            rc_soc: Soc::zeros(),
            rix: vec![BoxResidual::zeros(); n + 1],
            riu: vec![BoxResidual::zeros(); n],
            ri_sig: 0.0,
            ri_soc: Soc::zeros(),
            rdx: vec![SVector::zeros(); n + 1],
            rdu: vec![SVector::zeros(); n],
            rd_sig: 0.0,
        }
    }
}

/// Storage of a Newton direction, swapped with the solver's own (no copy).
pub(super) struct Direction<const NX: usize, const NU: usize> {
    pub(super) dx: Vec<SVector<f64, NX>>,
    pub(super) du: Vec<SVector<f64, NU>>,
    pub(super) dnu: Vec<SVector<f64, NX>>,
    pub(super) dsigma: f64,
    pub(super) dxb: Vec<Bounds<NX>>,
    pub(super) dub: Vec<Bounds<NU>>,
    pub(super) ds_sig: f64,
    pub(super) dl_sig: f64,
    pub(super) dsc: Soc<NX>,
    pub(super) dlc: Soc<NX>,
}

impl<const NX: usize, const NU: usize> Direction<NX, NU> {
    pub(super) fn bytes(&self) -> usize {
        bytes(&self.dx) + bytes(&self.du) + bytes(&self.dnu) + bytes(&self.dxb) + bytes(&self.dub)
    }

    /// self += o.
    pub(super) fn add(&mut self, o: &Self) {
        for (v, w) in self.dx.iter_mut().zip(&o.dx) {
            *v += w;
        }
        for (v, w) in self.du.iter_mut().zip(&o.du) {
            *v += w;
        }
        for (v, w) in self.dnu.iter_mut().zip(&o.dnu) {
            *v += w;
        }
        for (v, w) in self.dxb.iter_mut().zip(&o.dxb) {
            v.axpy(1.0, w);
        }
        for (v, w) in self.dub.iter_mut().zip(&o.dub) {
            v.axpy(1.0, w);
        }
        self.dsigma += o.dsigma;
        self.ds_sig += o.ds_sig;
        self.dl_sig += o.dl_sig;
        self.dsc = self.dsc.axpy(1.0, &o.dsc);
        self.dlc = self.dlc.axpy(1.0, &o.dlc);
    }

    pub(super) fn zeros(n: usize) -> Self {
        Direction {
            dx: vec![SVector::zeros(); n + 1],
            du: vec![SVector::zeros(); n],
            dnu: vec![SVector::zeros(); n],
            dsigma: 0.0,
            dxb: vec![Bounds::zeros(); n + 1],
            dub: vec![Bounds::zeros(); n],
            ds_sig: 0.0,
            dl_sig: 0.0,
            dsc: Soc::zeros(),
            dlc: Soc::zeros(),
        }
    }
}

impl<const NX: usize, const NU: usize> RiccatiSolver<NX, NU> {
    /// Residuals r_i (inequalities; the dynamics hold exactly), r_d (stationarity) and
    /// the gap sᵀλ, and its largest single product. Returns (‖r_i‖∞, ‖r_d‖∞, sᵀλ, the
    /// largest s_iλ_i).
    #[inline(never)]
    pub(super) fn residuals(&mut self, d: &Ocp2Data<NX, NU>) -> (f64, f64, f64, f64) {
        let n = self.n;
        let mut res_p: f64 = 0.0;
        let mut res_d: f64 = 0.0;
        let mut gap = 0.0;
        let mut largest: f64 = 0.0;
        for k in 1..=n {
            let b = &self.it.xb[k];
            let r = BoxResidual {
                upper: (self.it.x[k] + b.su - d.x_max[k]).component_mul(&self.xmask),
                lower: (-self.it.x[k] + b.sl + d.x_min[k]).component_mul(&self.xmask),
            };
            res_p = res_p.max(r.upper.amax()).max(r.lower.amax());
            self.rhs.rix[k] = r;
            let (pu, pl) = (b.su.component_mul(&b.lu), b.sl.component_mul(&b.ll));
            gap += pu.sum() + pl.sum();
            largest = largest.max(pu.max()).max(pl.max());
            let q = if k < n {
                (self.it.x[k] - d.x_ref[k]).component_mul(&d.q) * 2.0
            } else {
                d.terminal_p * (self.it.x[n] - d.x_ref[n]) * 2.0
            };
            let mut next = if k < n {
                d.a[k].transpose() * self.it.nu[k]
            } else {
                SVector::zeros()
            };
            if let Some(h) = d.stage_hessians.get(k) {
                next += h.gradient(&self.it.x[k], &self.it.u[k]).0;
            }
            self.rhs.rdx[k] = q + next - self.it.nu[k - 1] + b.lu - b.ll;
        }
        for k in 0..n {
            let b = &self.it.ub[k];
            let r = BoxResidual {
                upper: (self.it.u[k] + b.su - d.u_max[k]).component_mul(&self.umask),
                lower: (-self.it.u[k] + b.sl + d.u_min[k]).component_mul(&self.umask),
            };
            res_p = res_p.max(r.upper.amax()).max(r.lower.amax());
            self.rhs.riu[k] = r;
            let (pu, pl) = (b.su.component_mul(&b.lu), b.sl.component_mul(&b.ll));
            gap += pu.sum() + pl.sum();
            largest = largest.max(pu.max()).max(pl.max());
            self.rhs.rdu[k] = (self.it.u[k] - d.u_ref[k]).component_mul(&d.r) * 2.0
                + d.b[k].transpose() * self.it.nu[k]
                + b.lu
                - b.ll;
            if let Some(h) = d.stage_hessians.get(k) {
                self.rhs.rdu[k] += h.gradient(&self.it.x[k], &self.it.u[k]).1;
            }
        }
        self.rhs.rd_sig = 0.0;
        if self.slack {
            // Row σ ≥ 0: s = σ; residual −σ + s.
            self.rhs.ri_sig = self.it.s_sig - self.it.sigma;
            res_p = res_p.max(self.rhs.ri_sig.abs());
            gap += self.it.s_sig * self.it.l_sig;
            largest = largest.max(self.it.s_sig * self.it.l_sig);
            self.rhs.rd_sig = d.slack_weight - self.it.l_sig;
        }
        if self.terminal {
            // s_c = (ε + σ, L(x_N − x^T)); residual s_c − that.
            self.rhs.ri_soc = Soc {
                t: self.it.sc.t - d.eps - self.it.sigma,
                v: self.it.sc.v - d.terminal_factor * (self.it.x[n] - d.x_ref[n]),
            };
            res_p = res_p
                .max(self.rhs.ri_soc.t.abs())
                .max(self.rhs.ri_soc.v.amax());
            gap += self.it.sc.dot(&self.it.lc);
            largest = largest.max(self.it.sc.dot(&self.it.lc));
            self.rhs.rdx[n] -= d.terminal_factor.transpose() * self.it.lc.v;
            if self.slack {
                self.rhs.rd_sig -= self.it.lc.t;
            }
        }
        for k in 1..=n {
            res_d = res_d.max(self.rhs.rdx[k].amax());
        }
        for k in 0..n {
            res_d = res_d.max(self.rhs.rdu[k].amax());
        }
        res_d = res_d.max(self.rhs.rd_sig.abs());
        (res_p, res_d, gap, largest)
    }

    #[inline(never)]
    pub(super) fn scaling(&mut self) -> bool {
        if self.terminal {
            if self.it.sc.det() <= 0.0
                || self.it.lc.det() <= 0.0
                || self.it.sc.t <= 0.0
                || self.it.lc.t <= 0.0
            {
                return false;
            }
            self.fac.w = NtScaling::new(&self.it.sc, &self.it.lc);
            return self.fac.w.eta.is_finite() && self.fac.w.w0.is_finite();
        }
        true
    }

    #[inline(never)]
    pub(super) fn affine_targets(&mut self) {
        for k in 1..=self.n {
            let b = &self.it.xb[k];
            self.rhs.rcx[k].upper = b.su.component_mul(&b.lu);
            self.rhs.rcx[k].lower = b.sl.component_mul(&b.ll);
        }
        for k in 0..self.n {
            let b = &self.it.ub[k];
            self.rhs.rcu[k].upper = b.su.component_mul(&b.lu);
            self.rhs.rcu[k].lower = b.sl.component_mul(&b.ll);
        }
        self.rhs.rc_sig = self.it.s_sig * self.it.l_sig;
        if self.terminal {
            let lt = self.fac.w.apply(&self.it.lc);
            self.rhs.rc_soc = lt.jordan(&lt);
        }
    }

    #[inline(never)]
    pub(super) fn combined_targets(&mut self, target: f64) {
        for k in 1..=self.n {
            let (b, db) = (&self.it.xb[k], &self.dir.dxb[k]);
            let m = self.xmask * target;
            self.rhs.rcx[k].upper = b.su.component_mul(&b.lu) + db.su.component_mul(&db.lu) - m;
            self.rhs.rcx[k].lower = b.sl.component_mul(&b.ll) + db.sl.component_mul(&db.ll) - m;
        }
        for k in 0..self.n {
            let (b, db) = (&self.it.ub[k], &self.dir.dub[k]);
            let m = self.umask * target;
            self.rhs.rcu[k].upper = b.su.component_mul(&b.lu) + db.su.component_mul(&db.lu) - m;
            self.rhs.rcu[k].lower = b.sl.component_mul(&b.ll) + db.sl.component_mul(&db.ll) - m;
        }
        if self.slack {
            self.rhs.rc_sig =
                self.it.s_sig * self.it.l_sig + self.dir.ds_sig * self.dir.dl_sig - target;
        }
        if self.terminal {
            let lt = self.fac.w.apply(&self.it.lc);
            let a = self.fac.w.apply_inv(&self.dir.dsc);
            let b = self.fac.w.apply(&self.dir.dlc);
            let mut r = lt.jordan(&lt).axpy(1.0, &a.jordan(&b));
            r.t -= target;
            self.rhs.rc_soc = r;
        }
    }

    /// Factorises the Newton system of the current iterate: the reduced Hessian (the
    /// cost's plus GᵀW⁻²G) and its Riccati recursion, shared by predictor and corrector.
    #[inline(never)]
    pub(super) fn factor(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        // Terminal block on (x_N, σ): cost 2P, the box diagonal, the σ row, the cone.
        // Cone rows s = b − G z with G z = −M z, M(x_N, σ) = (σ, L x_N), add
        // MᵀW⁻²M with W⁻² = (2ŵŵᵀ − J)/η², ŵ = (w₀, −w₁): with a = Lᵀw₁, β = 2/η²,
        //   T_xx = B₀ + β a aᵀ,  T_xσ = −β w₀ a,  T_σσ = c₀ + β w₀²,
        //   B₀ = 2P + box + LᵀL/η²,  c₀ = λ_σ/s_σ − 1/η².
        // Near a solution with an active cone β is huge and σ takes up the cone's normal
        // direction; the Schur complement P_N = B₀ + a aᵀ β c₀ / (c₀ + β w₀²) is formed
        // in that closed form, not as T_xx − T_xσT_σxᵀ/T_σσ, which would cancel two huge
        // terms and lose the digits of P_N.
        let mut b0 = d.terminal_p * 2.0 + SMatrix::from_diagonal(&self.it.xb[n].w2());
        let mut a = SVector::<f64, NX>::zeros();
        let (mut beta, mut w0, mut c0) = (0.0, 0.0, 0.0);
        if self.terminal {
            let w = self.fac.w;
            let e2 = 1.0 / (w.eta * w.eta);
            let l = d.terminal_factor;
            a = l.transpose() * w.w1;
            beta = 2.0 * e2;
            w0 = w.w0;
            b0 += l.transpose() * l * e2;
            c0 -= e2;
        }
        let mut p_next = if self.slack {
            c0 += self.it.l_sig / self.it.s_sig;
            let t_ss = c0 + beta * w0 * w0;
            if t_ss <= 0.0 || !t_ss.is_finite() {
                return false;
            }
            self.fac.t_xs = a * (-beta * w0);
            self.fac.t_ss = t_ss;
            b0 + a * a.transpose() * (beta * c0 / t_ss)
        } else {
            self.fac.t_xs = SVector::zeros();
            self.fac.t_ss = 1.0;
            b0 + a * a.transpose() * beta
        };
        // Backward recursion of the matrices: P_k is needed only for P_{k−1} (the states
        // meet the dynamics exactly, so no P_{k+1} r_p term enters the vector recursion).
        for k in (0..n).rev() {
            let (a, b) = (&d.a[k], &d.b[k]);
            let pb = p_next;
            let pa = pb * a;
            let mut huu =
                SMatrix::from_diagonal(&(d.r * 2.0 + self.it.ub[k].w2())) + b.transpose() * pb * b;
            let mut hux = b.transpose() * pa;
            let h = d.stage_hessians.get(k);
            if let Some(h) = h {
                huu += h.h.uu;
                hux += h.h.ux;
            }
            let Some(l) = cholesky(&huu) else {
                return false;
            };
            // H_uu⁻¹ = L⁻ᵀL⁻¹: both the gain and (in `direction`) the feed-forward are then
            // two fixed-size triangular products.
            let l_inv = lower_inverse(&l);
            self.fac.k[k] = -(l_inv.transpose() * (l_inv * hux));
            self.fac.huu_l_inv[k] = l_inv;
            if k > 0 {
                let mut qk = SMatrix::from_diagonal(&(d.q * 2.0 + self.it.xb[k].w2()));
                if let Some(h) = h {
                    qk += h.h.xx;
                }
                let pk = qk + a.transpose() * pa + hux.transpose() * self.fac.k[k];
                p_next = (pk + pk.transpose()) * 0.5;
            }
        }
        // A NaN or ∞ anywhere propagates to P_1.
        p_next.iter().all(|v| v.is_finite())
    }

    /// The Newton direction for the current targets r_c on the factorised system: the
    /// reduced gradient, the vector half of the Riccati recursion, then Δs, Δλ.
    #[inline(never)]
    pub(super) fn direction(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        let mut t_x = self.grad_x(n);
        let mut t_s = 0.0;
        if self.slack {
            // G = −1 on σ: Gᵀ W⁻²(r_i + W d) = −(λ r_i − r_c)/s.
            t_s += self.rhs.rd_sig
                - (self.it.l_sig * self.rhs.ri_sig - self.rhs.rc_sig) / self.it.s_sig;
        }
        if self.terminal {
            let w = self.fac.w;
            let l = d.terminal_factor;
            self.dd_soc = w
                .apply(&self.it.lc)
                .jordan_div(&self.rhs.rc_soc.scaled(-1.0));
            let v = w.apply_inv(&w.apply_inv(&self.rhs.ri_soc.axpy(1.0, &w.apply(&self.dd_soc))));
            // Gᵀv = −Mᵀv.
            t_x -= l.transpose() * v.v;
            if self.slack {
                t_s -= v.t;
            }
        }
        self.fac.g_sig = t_s;
        let mut pv = if self.slack {
            t_x - self.fac.t_xs * (t_s / self.fac.t_ss)
        } else {
            t_x
        };
        // Backward recursion of the vectors: p_k, the cost-to-go's gradient at Δx_k = 0.
        for k in (0..n).rev() {
            let hu = self.grad_u(k) + d.b[k].transpose() * pv;
            let l_inv = &self.fac.huu_l_inv[k];
            self.fac.kff[k] = -(l_inv.transpose() * (l_inv * hu));
            if k > 0 {
                // H_uxᵀ k_ff = −H_uxᵀ H_uu⁻¹ h_u = Kᵀ h_u.
                pv = self.grad_x(k) + d.a[k].transpose() * pv + self.fac.k[k].transpose() * hu;
            }
        }
        // Forward.
        self.dir.dx[0] = self.dx0;
        for k in 0..n {
            self.dir.du[k] = self.fac.k[k] * self.dir.dx[k] + self.fac.kff[k];
            self.dir.dx[k + 1] = d.a[k] * self.dir.dx[k] + d.b[k] * self.dir.du[k];
        }
        self.dir.dsigma = if self.slack {
            -(self.fac.t_xs.dot(&self.dir.dx[n]) + self.fac.g_sig) / self.fac.t_ss
        } else {
            0.0
        };
        self.recover(d);
        self.multipliers(d);
        self.dir.dx.iter().all(|v| v.iter().all(|x| x.is_finite()))
            && self.dir.dnu.iter().all(|v| v.iter().all(|x| x.is_finite()))
            && self.dir.dsigma.is_finite()
    }

    /// Iterative refinement of the direction: the recovery meets every Newton equation but
    /// the stationarity in v and σ exactly (dynamics by the forward pass, Δs, Δλ by
    /// `recover`, stationarity in x by `multipliers`); near a solution with the terminal
    /// cone and its slack both active, W⁻² spans ~1/μ and those rows are left with
    /// residuals far above the tolerances. Their residual is solved for on the same
    /// factors and added, until it is below `below`. False if a correction is not finite.
    #[inline(never)]
    pub(super) fn refine_direction(&mut self, d: &Ocp2Data<NX, NU>, below: f64) -> bool {
        for _ in 0..MAX_REFINEMENTS {
            if self.newton_residual(d) <= below {
                break;
            }
            std::mem::swap(&mut self.dir, &mut self.alt);
            std::mem::swap(&mut self.rhs, &mut self.refine);
            let finite = self.direction(d);
            std::mem::swap(&mut self.rhs, &mut self.refine);
            if !finite {
                return false;
            }
            self.dir.add(&self.alt);
        }
        true
    }

    /// The residuals of the direction in the stationarity rows of v and σ, into
    /// `refine` (the rest of `refine` stays 0); returns their ∞-norm.
    pub(super) fn newton_residual(&mut self, d: &Ocp2Data<NX, NU>) -> f64 {
        let mut e: f64 = 0.0;
        for k in 0..self.n {
            let db = &self.dir.dub[k];
            let mut r = self.dir.du[k].component_mul(&d.r) * 2.0
                + d.b[k].transpose() * self.dir.dnu[k]
                + db.lu
                - db.ll
                + self.rhs.rdu[k];
            if let Some(h) = d.stage_hessians.get(k) {
                r += h.h.ux * self.dir.dx[k] + h.h.uu * self.dir.du[k];
            }
            e = e.max(r.amax());
            self.refine.rdu[k] = r;
        }
        if self.slack {
            let mut r = self.rhs.rd_sig - self.dir.dl_sig;
            if self.terminal {
                r -= self.dir.dlc.t;
            }
            e = e.max(r.abs());
            self.refine.rd_sig = r;
        }
        e
    }

    /// The reduced gradient g̃ = r_d + GᵀW⁻²(r_i + W d) of x_k (k ≥ 1), box rows only.
    pub(super) fn grad_x(&self, k: usize) -> SVector<f64, NX> {
        self.rhs.rdx[k] + self.it.xb[k].reduced(&self.rhs.rix[k], &self.rhs.rcx[k])
    }

    /// The reduced gradient of v_k.
    pub(super) fn grad_u(&self, k: usize) -> SVector<f64, NU> {
        self.rhs.rdu[k] + self.it.ub[k].reduced(&self.rhs.riu[k], &self.rhs.rcu[k])
    }

    /// Δν from the unreduced stationarity in x, backwards:
    /// Δν_{k−1} = 2QΔx_k + r_d,k + GᵀΔλ_k + A_kᵀΔν_k. Equal to P_kΔx_k + p_k in exact
    /// arithmetic, but without P's λ/s ≈ λ²/μ entries, which near convergence would cost
    /// all the digits of ν.
    #[inline(never)]
    pub(super) fn multipliers(&mut self, d: &Ocp2Data<NX, NU>) {
        let n = self.n;
        let b = &self.dir.dxb[n];
        let mut next = d.terminal_p * self.dir.dx[n] * 2.0 + self.rhs.rdx[n] + b.lu - b.ll;
        if self.terminal {
            next -= d.terminal_factor.transpose() * self.dir.dlc.v;
        }
        self.dir.dnu[n - 1] = next;
        for k in (1..n).rev() {
            let b = &self.dir.dxb[k];
            self.dir.dnu[k - 1] = self.dir.dx[k].component_mul(&d.q) * 2.0 + self.rhs.rdx[k] + b.lu
                - b.ll
                + d.a[k].transpose() * self.dir.dnu[k];
            if let Some(h) = d.stage_hessians.get(k) {
                self.dir.dnu[k - 1] +=
                    h.h.xx * self.dir.dx[k] + h.h.ux.transpose() * self.dir.du[k];
            }
        }
    }

    /// Δs = −r_i − GΔz and Δλ = W⁻²(GΔz + r_i + W d) for every inequality.
    #[inline(never)]
    pub(super) fn recover(&mut self, d: &Ocp2Data<NX, NU>) {
        let n = self.n;
        for k in 1..=n {
            let dz = self.dir.dx[k].component_mul(&self.xmask);
            self.dir.dxb[k] = self.it.xb[k].recovered(&self.rhs.rix[k], &self.rhs.rcx[k], &dz);
        }
        for k in 0..n {
            let dz = self.dir.du[k].component_mul(&self.umask);
            self.dir.dub[k] = self.it.ub[k].recovered(&self.rhs.riu[k], &self.rhs.rcu[k], &dz);
        }
        if self.slack {
            self.dir.ds_sig = -self.rhs.ri_sig + self.dir.dsigma;
            self.dir.dl_sig = (-self.rhs.rc_sig - self.it.l_sig * self.dir.ds_sig) / self.it.s_sig;
        }
        if self.terminal {
            // Δs = −r_i − GΔz with G Δz = −(Δσ, L Δx_N).
            self.dir.dsc = Soc {
                t: -self.rhs.ri_soc.t + self.dir.dsigma,
                v: -self.rhs.ri_soc.v + d.terminal_factor * self.dir.dx[n],
            };
            // W⁻¹Δs + WΔλ = λ̃ ⧵ (−r_c), the `dd_soc` of `direction`.
            let w = self.fac.w;
            self.dir.dlc = w.apply_inv(&self.dd_soc.axpy(-1.0, &w.apply_inv(&self.dir.dsc)));
        }
    }

    /// The largest step ≤ `cap` that keeps every s and λ in its cone.
    #[inline(never)]
    pub(super) fn max_step(&self, cap: f64) -> f64 {
        let mut a = cap;
        for k in 1..=self.n {
            a = self.it.xb[k].step_bound(&self.dir.dxb[k], &self.xmask, a);
        }
        for k in 0..self.n {
            a = self.it.ub[k].step_bound(&self.dir.dub[k], &self.umask, a);
        }
        let mut ratio = |s: f64, ds: f64| {
            if ds < 0.0 {
                a = a.min(-s / ds);
            }
        };
        if self.slack {
            ratio(self.it.s_sig, self.dir.ds_sig);
            ratio(self.it.l_sig, self.dir.dl_sig);
        }
        if self.terminal {
            a = self.it.sc.max_step(&self.dir.dsc, a);
            a = self.it.lc.max_step(&self.dir.dlc, a);
        }
        a
    }

    /// sᵀλ after a step of `alpha` along the current direction.
    #[inline(never)]
    pub(super) fn gap_after(&self, alpha: f64) -> f64 {
        let mut g = 0.0;
        for k in 1..=self.n {
            g += self.it.xb[k].gap_along(&self.dir.dxb[k], alpha);
        }
        for k in 0..self.n {
            g += self.it.ub[k].gap_along(&self.dir.dub[k], alpha);
        }
        if self.slack {
            g += (self.it.s_sig + alpha * self.dir.ds_sig)
                * (self.it.l_sig + alpha * self.dir.dl_sig);
        }
        if self.terminal {
            g += self
                .it
                .sc
                .axpy(alpha, &self.dir.dsc)
                .dot(&self.it.lc.axpy(alpha, &self.dir.dlc));
        }
        g
    }

    #[inline(never)]
    pub(super) fn take_step(&mut self, alpha: f64, d: &Ocp2Data<NX, NU>) {
        // x + αΔx is the rollout of v + αΔv (Δx meets the linearised dynamics with r_p =
        // 0); rolling out keeps r_p exactly 0 instead of accumulating rounding in it.
        for k in 0..self.n {
            self.it.u[k] += self.dir.du[k] * alpha;
            self.it.nu[k] += self.dir.dnu[k] * alpha;
            self.it.x[k + 1] = d.a[k] * self.it.x[k] + d.b[k] * self.it.u[k] + d.c[k];
        }
        for k in 1..=self.n {
            self.it.xb[k].axpy(alpha, &self.dir.dxb[k]);
        }
        for k in 0..self.n {
            self.it.ub[k].axpy(alpha, &self.dir.dub[k]);
        }
        if self.slack {
            self.it.sigma += alpha * self.dir.dsigma;
            self.it.s_sig += alpha * self.dir.ds_sig;
            self.it.l_sig += alpha * self.dir.dl_sig;
        }
        if self.terminal {
            self.it.sc = self.it.sc.axpy(alpha, &self.dir.dsc);
            self.it.lc = self.it.lc.axpy(alpha, &self.dir.dlc);
        }
    }
}

/// The lower Cholesky factor L of a symmetric positive definite `m` (L Lᵀ = m; only the
/// lower triangle of `m` is read), by fixed-size loops; `None` when a pivot is not
/// positive and finite.
fn cholesky<const D: usize>(m: &SMatrix<f64, D, D>) -> Option<SMatrix<f64, D, D>> {
    let mut l = SMatrix::<f64, D, D>::zeros();
    for j in 0..D {
        let mut d = m[(j, j)];
        for c in 0..j {
            d -= l[(j, c)] * l[(j, c)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let ljj = d.sqrt();
        l[(j, j)] = ljj;
        for i in j + 1..D {
            let mut v = m[(i, j)];
            for c in 0..j {
                v -= l[(i, c)] * l[(j, c)];
            }
            l[(i, j)] = v / ljj;
        }
    }
    Some(l)
}

/// L⁻¹ of a lower triangular L with a positive diagonal (itself lower triangular).
fn lower_inverse<const D: usize>(l: &SMatrix<f64, D, D>) -> SMatrix<f64, D, D> {
    let mut x = SMatrix::<f64, D, D>::zeros();
    for j in 0..D {
        x[(j, j)] = 1.0 / l[(j, j)];
        for i in j + 1..D {
            let mut v = 0.0;
            for c in j..i {
                v -= l[(i, c)] * x[(c, j)];
            }
            x[(i, j)] = v / l[(i, i)];
        }
    }
    x
}
