//! One Newton step of the interior-point method: residuals and complementarity targets,
//! the backward Riccati factorisation, the direction (forward rollout), its iterative
//! refinement, the recovery of slacks and multipliers, the step length and the step.

#![allow(non_snake_case)]

use nalgebra::{SMatrix, SVector};

use super::cone::{NtScaling, Soc};
use super::kernel::{self, CostToGo, Dynamics, StageCost};
use super::{Factorisation, MAX_REFINEMENTS, RiccatiSolver, bytes};
use super::{boxes, small};
use crate::model::WeightedHessian;
use crate::qp::Ocp2Data;

/// The right-hand side of a Newton system (`direction` reads it).
pub(super) struct Rhs<const NX: usize, const NU: usize> {
    /// Complementarity targets r_c of the box rows (the layout of [`super::boxes`]).
    pub(super) rc: Vec<f64>,
    pub(super) rc_sig: f64,
    pub(super) rc_soc: Soc<NX>,
    /// Inequality residuals r_i of the box rows (the dynamics' r_p is 0: the states are
    /// always the rollout of the inputs).
    pub(super) ri: Vec<f64>,
    pub(super) ri_sig: f64,
    pub(super) ri_soc: Soc<NX>,
    /// Stationarity residuals r_d.
    pub(super) rdx: Vec<SVector<f64, NX>>,
    pub(super) rdu: Vec<SVector<f64, NU>>,
    pub(super) rd_sig: f64,
    /// Stationarity residuals r_ξ of the soft general rows' slacks.
    pub(super) rxi: Vec<f64>,
}

impl<const NX: usize, const NU: usize> Rhs<NX, NU> {
    /// All residuals and targets zero: the Newton system of a sensitivity.
    pub(super) fn clear(&mut self) {
        self.rc.fill(0.0);
        self.ri.fill(0.0);
        for v in &mut self.rdx {
            *v = SVector::zeros();
        }
        for v in &mut self.rdu {
            *v = SVector::zeros();
        }
        self.rxi.fill(0.0);
        (self.rc_sig, self.ri_sig, self.rd_sig) = (0.0, 0.0, 0.0);
        (self.rc_soc, self.ri_soc) = (Soc::zeros(), Soc::zeros());
    }

    pub(super) fn bytes(&self) -> usize {
        bytes(&self.rc) + bytes(&self.ri) + bytes(&self.rdx) + bytes(&self.rdu) + bytes(&self.rxi)
    }

    pub(super) fn zeros(n: usize, rows: usize, slacks: usize) -> Self {
        Rhs {
            rc: vec![0.0; rows],
            rc_sig: 0.0,
            rc_soc: Soc::zeros(),
            ri: vec![0.0; rows],
            ri_sig: 0.0,
            ri_soc: Soc::zeros(),
            rdx: vec![SVector::zeros(); n + 1],
            rdu: vec![SVector::zeros(); n],
            rd_sig: 0.0,
            rxi: vec![0.0; slacks],
        }
    }
}

/// Storage of a Newton direction, swapped with the solver's own (no copy).
pub(super) struct Direction<const NX: usize, const NU: usize> {
    pub(super) dx: Vec<SVector<f64, NX>>,
    pub(super) du: Vec<SVector<f64, NU>>,
    pub(super) dnu: Vec<SVector<f64, NX>>,
    pub(super) dsigma: f64,
    /// Δs, Δλ of the box rows.
    pub(super) ds: Vec<f64>,
    pub(super) dl: Vec<f64>,
    pub(super) ds_sig: f64,
    pub(super) dl_sig: f64,
    pub(super) dsc: Soc<NX>,
    pub(super) dlc: Soc<NX>,
    /// Δξ of the soft general rows' slacks.
    pub(super) dxi: Vec<f64>,
}

impl<const NX: usize, const NU: usize> Direction<NX, NU> {
    pub(super) fn bytes(&self) -> usize {
        bytes(&self.dx)
            + bytes(&self.du)
            + bytes(&self.dnu)
            + bytes(&self.ds)
            + bytes(&self.dl)
            + bytes(&self.dxi)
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
        boxes::axpy(&mut self.ds, 1.0, &o.ds);
        boxes::axpy(&mut self.dl, 1.0, &o.dl);
        boxes::axpy(&mut self.dxi, 1.0, &o.dxi);
        self.dsigma += o.dsigma;
        self.ds_sig += o.ds_sig;
        self.dl_sig += o.dl_sig;
        self.dsc = self.dsc.axpy(1.0, &o.dsc);
        self.dlc = self.dlc.axpy(1.0, &o.dlc);
    }

    pub(super) fn zeros(n: usize, rows: usize, slacks: usize) -> Self {
        Direction {
            dx: vec![SVector::zeros(); n + 1],
            du: vec![SVector::zeros(); n],
            dnu: vec![SVector::zeros(); n],
            dsigma: 0.0,
            ds: vec![0.0; rows],
            dl: vec![0.0; rows],
            ds_sig: 0.0,
            dl_sig: 0.0,
            dsc: Soc::zeros(),
            dlc: Soc::zeros(),
            dxi: vec![0.0; slacks],
        }
    }
}

impl<const NX: usize, const NU: usize> RiccatiSolver<NX, NU> {
    vectorised!(
        /// Residuals r_i (inequalities; the dynamics hold exactly), r_d (stationarity) and
        /// the gap sᵀλ, and its largest single product. Returns (‖r_i‖∞, ‖r_d‖∞, sᵀλ, the
        /// largest s_iλ_i).
        ///
        /// With `stepped = Some(α)`, the iterate is the last one moved by α along the
        /// direction the solver holds, and the residuals of the box rows and of the stages'
        /// stationarity rows (v_k; x_k for 0 < k < N) are updated instead of formed anew: every
        /// such row is linear in the iterate, so its residual becomes (1 − α)·r + α·e, with e
        /// the direction's own residual in its Newton equation, which the direction meets to
        /// rounding in all those rows but the v rows (their e is `refine.rdu`, which
        /// [`Self::refine_direction`] leaves as the final direction's). The same to rounding
        /// as forming them anew, without the stages' matrix products; the terminal rows, σ's
        /// and the cone's are formed anew either way.
        pub(super) fn residuals / residuals_avx2 = residuals_in(&mut self, d: &Ocp2Data<NX, NU>, stepped: Option<f64>) -> (f64, f64, f64, f64)
    );

    #[inline(always)]
    fn residuals_in(&mut self, d: &Ocp2Data<NX, NU>, stepped: Option<f64>) -> (f64, f64, f64, f64) {
        let n = self.n;
        if let Some(alpha) = stepped {
            // r_i + α(Δs + GΔz) with Δs = −r_i − GΔz.
            let keep = 1.0 - alpha;
            for r in &mut self.rhs.ri {
                *r *= keep;
            }
        } else {
            // The box rows, flat: r_i = s − b, plus Gz stage by stage.
            for ((r, s), b) in self.rhs.ri.iter_mut().zip(&self.it.s).zip(&self.bnd) {
                *r = s - b;
            }
            self.boxes
                .add_g(&self.it.x, &self.it.u, &mut self.rhs.ri[..self.box_rows]);
            self.rows.add_g::<NX, NU, false>(
                &d.linear,
                &self.it.x,
                &self.it.u,
                &self.it.xi,
                &mut self.rhs.ri,
            );
        }
        let (mut gap, mut largest, mut res_p) =
            boxes::gap_and_residual(&self.it.s, &self.it.l, &self.rhs.ri);
        let mut res_d = match stepped {
            Some(alpha) => self.stepped_stage_residuals(alpha),
            // Box-only problems run the code without the general rows' passes.
            None if self.rows.is_empty() => self.stage_residuals::<false>(d),
            None => self.stage_residuals::<true>(d),
        };
        let it = &self.it;
        let mut r = d.terminal_p * (it.x[n] - d.x_ref[n]) * 2.0;
        if let Some(l) = d.stage_linear.get(n) {
            r += l.q;
        }
        r -= it.nu[n - 1];
        self.boxes.x(n).add_gt(&it.l, &mut r);
        if !self.rows.is_empty() {
            self.rows
                .add_gt(&d.linear, n, |_, f| it.l[f], Some(&mut r), None);
        }
        self.rhs.rdx[n] = r;
        if self.rows.slacks() > 0 {
            // The slacks' stationarity, formed anew either way (a pass over the soft rows).
            let big = self
                .rows
                .slack_residuals(&d.linear, &it.xi, &it.l, &mut self.rhs.rxi);
            res_d = res_d.max(big);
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
        res_d = res_d.max(self.rhs.rdx[n].amax());
        res_d = res_d.max(self.rhs.rd_sig.abs());
        (res_p, res_d, gap, largest)
    }

    /// The stationarity residuals of stages k < N formed from the iterate, with each
    /// stage's curvature gradient (OCP 1) formed once: r_d,v of v_k and (k ≥ 1) r_d,x of
    /// x_k. Returns their ∞-norm.
    #[inline(always)]
    fn stage_residuals<const GENERAL: bool>(&mut self, d: &Ocp2Data<NX, NU>) -> f64 {
        let (mut big_u, mut big_x) = ([0.0; NU], [0.0; NX]);
        let general = GENERAL;
        let linear = !d.stage_linear.is_empty();
        let it = &self.it;
        let stages =
            it.x.iter()
                .zip(&it.u)
                .zip(it.nu.iter().zip(&self.at).zip(&self.bt))
                .zip(self.rhs.rdx.iter_mut().zip(&mut self.rhs.rdu))
                .zip(d.x_ref.iter().zip(&d.u_ref))
                .enumerate();
        let mut nu_prev = SVector::<f64, NX>::zeros();
        for (k, ((((x, u), ((nu, at), bt)), (rdx, rdu)), (x_ref, u_ref))) in stages {
            let g = d.stage_hessians.get(k).map(|h| h.gradient(x, u));
            let lin = if linear { d.stage_linear.get(k) } else { None };
            let mut r = (u - u_ref).component_mul(&d.r) * 2.0 + small::mul_vec(bt, nu);
            if let Some(g) = &g {
                r += g.1;
            }
            if let Some(l) = lin {
                r += l.r;
            }
            self.boxes.u(k).add_gt(&it.l, &mut r);
            if general && self.rows.has(k) {
                self.rows
                    .add_gt(&d.linear, k, |_, f| it.l[f], None, Some(&mut r));
            }
            small::max_abs_into(&mut big_u, &r);
            *rdu = r;
            if k > 0 {
                let mut r = (x - x_ref).component_mul(&d.q) * 2.0 + small::mul_vec(at, nu);
                if let Some(g) = &g {
                    r += g.0;
                }
                if let Some(l) = lin {
                    r += l.q;
                }
                r -= nu_prev;
                self.boxes.x(k).add_gt(&it.l, &mut r);
                if general && self.rows.has(k) {
                    self.rows
                        .add_gt(&d.linear, k, |_, f| it.l[f], Some(&mut r), None);
                }
                small::max_abs_into(&mut big_x, &r);
                *rdx = r;
            }
            nu_prev = *nu;
        }
        small::max_of(&big_u).max(small::max_of(&big_x))
    }

    /// The stationarity residuals of stages k < N after a step α along the direction:
    /// (1 − α)·r + α·e (see [`Self::residuals`]). Returns their ∞-norm.
    #[inline(always)]
    fn stepped_stage_residuals(&mut self, alpha: f64) -> f64 {
        let n = self.n;
        let keep = 1.0 - alpha;
        let (mut big_u, mut big_x) = ([0.0; NU], [0.0; NX]);
        for (r, e) in self.rhs.rdu.iter_mut().zip(&self.refine.rdu) {
            *r = *r * keep + e * alpha;
            small::max_abs_into(&mut big_u, r);
        }
        for r in &mut self.rhs.rdx[1..n] {
            *r *= keep;
            small::max_abs_into(&mut big_x, r);
        }
        small::max_of(&big_u).max(small::max_of(&big_x))
    }

    vectorised!(
        /// The scalings of the current iterate: 1/s, λ/s (GᵀW⁻²G) and 1/λ (for the step
        /// bound) of every box row, and the terminal cone's Nesterov–Todd W. False where the
        /// cone's is not defined.
        pub(super) fn scaling / scaling_avx2 = scaling_in(&mut self) -> bool
    );

    #[inline(always)]
    fn scaling_in(&mut self) -> bool {
        let f = &mut self.fac;
        let rows = f
            .inv_s
            .iter_mut()
            .zip(&mut f.w2)
            .zip(&mut f.inv_l)
            .zip(self.it.s.iter().zip(&self.it.l));
        for (((inv, w), inv_l), (s, l)) in rows {
            *inv = 1.0 / s;
            *w = l * *inv;
            *inv_l = 1.0 / l;
        }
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

    vectorised!(
        pub(super) fn affine_targets / affine_targets_avx2 = affine_targets_in(&mut self)
    );

    #[inline(always)]
    fn affine_targets_in(&mut self) {
        for ((rc, s), l) in self.rhs.rc.iter_mut().zip(&self.it.s).zip(&self.it.l) {
            *rc = s * l;
        }
        self.rhs.rc_sig = self.it.s_sig * self.it.l_sig;
        if self.terminal {
            let lt = self.fac.w.apply(&self.it.lc);
            self.rhs.rc_soc = lt.jordan(&lt);
        }
    }

    vectorised!(
        pub(super) fn combined_targets / combined_targets_avx2 = combined_targets_in(&mut self, target: f64)
    );

    #[inline(always)]
    fn combined_targets_in(&mut self, target: f64) {
        let rows = self
            .rhs
            .rc
            .iter_mut()
            .zip(&self.it.s)
            .zip(&self.it.l)
            .zip(&self.dir.ds)
            .zip(&self.dir.dl);
        for ((((rc, s), l), ds), dl) in rows {
            *rc = s * l + ds * dl - target;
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

    vectorised!(
        /// Factorises the Newton system of the current iterate: the reduced Hessian (the
        /// cost's plus GᵀW⁻²G) and its Riccati recursion, shared by predictor and corrector.
        pub(super) fn factor / factor_avx2 = factor_in(&mut self, d: &Ocp2Data<NX, NU>) -> bool
    );

    #[inline(always)]
    fn factor_in(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        if self.rows.is_empty() {
            self.factor_with::<false>(d)
        } else {
            self.factor_with::<true>(d)
        }
    }

    /// [`Self::factor`], with the general rows' terms (`GENERAL`) or without.
    #[inline(always)]
    fn factor_with<const GENERAL: bool>(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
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
        let mut box_n = SVector::zeros();
        self.boxes.x(n).add_diag(&self.fac.w2, &mut box_n);
        let mut b0 = d.terminal_p * 2.0 + SMatrix::from_diagonal(&box_n);
        let general = GENERAL;
        if general {
            if !self.rows.weights(
                &d.linear,
                &self.fac.w2,
                &mut self.fac.big_w,
                &mut self.fac.inv_h,
            ) {
                return false;
            }
            if self.rows.has(n) {
                let mut h = WeightedHessian::zeros();
                self.rows.add_hessian(&d.linear, n, &self.fac.big_w, &mut h);
                b0 += h.xx;
            }
        }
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
        let p_n = if self.slack {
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
        // Backward recursion of the matrices (`kernel`, in the settings' form): P_k is
        // needed only for P_{k−1} (the states meet the dynamics exactly, so no P_{k+1} r_p
        // term enters the vector recursion).
        let square_root = self.settings.factorisation == Factorisation::SquareRoot;
        let mut next = CostToGo::of(&p_n, square_root);
        let mut with_rows: WeightedHessian<NX, NU>;
        for k in (0..n).rev() {
            let mut h = d.stage_hessians.get(k).map(|h| &h.h);
            if general && self.rows.has(k) {
                // The rows' Σ W g gᵀ on top of the stage's own curvature.
                with_rows = h.copied().unwrap_or_else(WeightedHessian::zeros);
                self.rows
                    .add_hessian(&d.linear, k, &self.fac.big_w, &mut with_rows);
                h = Some(&with_rows);
            }
            let mut cost = StageCost {
                r: d.r * 2.0,
                q: (k > 0).then(|| d.q * 2.0),
                h,
            };
            self.boxes.u(k).add_diag(&self.fac.w2, &mut cost.r);
            if let Some(q) = &mut cost.q {
                self.boxes.x(k).add_diag(&self.fac.w2, q);
            }
            let dynamics = Dynamics {
                a: &d.a[k],
                b: &d.b[k],
                at: &self.at[k],
                bt: &self.bt[k],
            };
            if !kernel::stage(
                &mut next,
                &dynamics,
                &cost,
                square_root,
                &mut self.fac.gain[k],
            ) {
                return false;
            }
        }
        // A NaN or ∞ anywhere propagates to P_1.
        next.is_finite()
    }

    vectorised!(
        /// The Newton direction for the current targets r_c on the factorised system: the
        /// reduced gradient, the vector half of the Riccati recursion, then Δs, Δλ.
        pub(super) fn direction / direction_avx2 = direction_in(&mut self, d: &Ocp2Data<NX, NU>) -> bool
    );

    #[inline(always)]
    fn direction_in(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        self.direction_of(d, true, true)
    }

    vectorised!(
        /// The direction for a Δx₀ alone, every residual and target zero (the sensitivity
        /// solves of [`RiccatiSolver::initial_gain`]): [`Self::direction`] without its
        /// backward pass, whose vectors are then all zero, so the feedforward terms are
        /// zero and the direction is the gains' response to Δx₀ (the same values).
        pub(super) fn sensitivity_direction / sensitivity_direction_avx2 = sensitivity_direction_in(&mut self, d: &Ocp2Data<NX, NU>) -> bool
    );

    #[inline(always)]
    fn sensitivity_direction_in(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        self.direction_of(d, true, false)
    }

    vectorised!(
        /// The predictor's direction: as [`Self::direction`] without Δν, which neither the
        /// corrector's targets nor the step bound read (the corrector's direction replaces it).
        pub(super) fn affine_direction / affine_direction_avx2 = affine_direction_in(&mut self, d: &Ocp2Data<NX, NU>) -> bool
    );

    #[inline(always)]
    fn affine_direction_in(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        self.direction_of(d, false, true)
    }

    /// The direction on the factorised system; `backward` false where every residual and
    /// target is zero, so that the backward pass's vectors would all be zero.
    #[inline(always)]
    fn direction_of(&mut self, d: &Ocp2Data<NX, NU>, multipliers: bool, backward: bool) -> bool {
        if backward {
            if self.rows.is_empty() {
                self.backward_vectors::<false>(d);
            } else {
                self.backward_vectors::<true>(d);
            }
        } else {
            self.fac.kff.fill(SVector::zeros());
            self.fac.g_sig = 0.0;
            self.dd_soc = Soc::zeros();
        }
        self.forward(d, multipliers)
    }

    /// The reduced gradient and the vector half of the Riccati recursion: the feedforward
    /// terms k_ff of every stage.
    #[inline(always)]
    fn backward_vectors<const GENERAL: bool>(&mut self, d: &Ocp2Data<NX, NU>) {
        let n = self.n;
        // GᵀW⁻²(r_i + W d) of the box rows: per row (λ r_i − r_c)/s, flat.
        let rows = self
            .red
            .iter_mut()
            .zip(&self.it.l)
            .zip(&self.rhs.ri)
            .zip(&self.rhs.rc)
            .zip(&self.fac.inv_s);
        for ((((t, l), ri), rc), inv) in rows {
            *t = (l * ri - rc) * inv;
        }
        let mut t_x = self.boxes.x(n).reduced(&self.red, &self.rhs.rdx[n]);
        let general = GENERAL;
        if general {
            self.rows.reduced::<NX, NU>(
                &self.red,
                &self.fac.w2,
                &self.rhs.rxi,
                &self.fac.inv_h,
                &mut self.fac.red_rows,
            );
            self.rows.add_gt(
                &d.linear,
                n,
                |i, _| self.fac.red_rows[i],
                Some(&mut t_x),
                None,
            );
        }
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
        // Backward recursion of the vectors: p_k, the cost-to-go's gradient at Δx_k = 0;
        // stage k = N−1..1 reads its x rows too, stage 0 only its u rows.
        let stages = self
            .bt
            .iter()
            .zip(&self.at)
            .zip(&self.fac.gain)
            .zip(&mut self.fac.kff)
            .zip(self.rhs.rdu.iter().zip(&self.rhs.rdx))
            .enumerate()
            .rev();
        for (k, ((((bt, at), g), kff), (rdu, rdx))) in stages {
            let mut hu = self.boxes.u(k).reduced(&self.red, rdu) + small::mul_vec(bt, &pv);
            let rows = general && self.rows.has(k);
            if rows {
                self.rows.add_gt(
                    &d.linear,
                    k,
                    |i, _| self.fac.red_rows[i],
                    None,
                    Some(&mut hu),
                );
            }
            *kff = -small::mul_vec(&g.huu_inv, &hu);
            if k > 0 {
                // H_uxᵀ k_ff = −H_uxᵀ H_uu⁻¹ h_u = Kᵀ h_u.
                pv = self.boxes.x(k).reduced(&self.red, rdx)
                    + small::mul_vec(at, &pv)
                    + small::mul_vec(&g.kt, &hu);
                if rows {
                    self.rows.add_gt(
                        &d.linear,
                        k,
                        |i, _| self.fac.red_rows[i],
                        Some(&mut pv),
                        None,
                    );
                }
            }
        }
    }

    /// The forward pass from Δx₀, then Δσ, Δs, Δλ (and Δν with `multipliers`); false when
    /// the direction is not finite.
    #[inline(always)]
    fn forward(&mut self, d: &Ocp2Data<NX, NU>, multipliers: bool) -> bool {
        let n = self.n;
        let mut dx = self.dx0;
        self.dir.dx[0] = dx;
        let stages = self
            .dir
            .du
            .iter_mut()
            .zip(&mut self.dir.dx[1..])
            .zip(self.fac.gain.iter().zip(&self.fac.kff))
            .zip(d.a.iter().zip(&d.b));
        for (((du, dx_next), (g, kff)), (a, b)) in stages {
            let u = small::mul_vec(&g.k, &dx) + kff;
            *du = u;
            dx = small::mul_vec(a, &dx) + small::mul_vec(b, &u);
            *dx_next = dx;
        }
        self.dir.dsigma = if self.slack {
            -(self.fac.t_xs.dot(&self.dir.dx[n]) + self.fac.g_sig) / self.fac.t_ss
        } else {
            0.0
        };
        self.recover(d);
        if multipliers {
            self.multipliers(d);
        }
        // A NaN or ∞ in any Δx_k or Δv_k reaches every entry of Δx_N (0·∞ and 0·NaN are
        // NaN: the products are all formed, zeros of A and B too), and one in any Δν_k every
        // entry of Δν_0: the ends alone tell.
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        finite(self.dir.dx[n].as_slice())
            && (!multipliers || finite(self.dir.dnu[0].as_slice()))
            && self.dir.dsigma.is_finite()
    }

    vectorised!(
        /// Iterative refinement of the direction: the recovery meets every Newton equation but
        /// the stationarity in v and σ exactly (dynamics by the forward pass, Δs, Δλ by
        /// `recover`, stationarity in x by `multipliers`); near a solution with the terminal
        /// cone and its slack both active, W⁻² spans ~1/μ and those rows are left with
        /// residuals far above the tolerances. Their residual is solved for on the same
        /// factors and added, until it is below `below`. False if a correction is not finite.
        pub(super) fn refine_direction / refine_direction_avx2 = refine_direction_in(&mut self, d: &Ocp2Data<NX, NU>, below: f64) -> bool
    );

    #[inline(always)]
    fn refine_direction_in(&mut self, d: &Ocp2Data<NX, NU>, below: f64) -> bool {
        let mut e = self.newton_residual(d);
        for _ in 0..MAX_REFINEMENTS {
            if e <= below {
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
            // The refined direction's residual, which the next residuals update reads.
            e = self.newton_residual(d);
        }
        true
    }

    /// The residuals of the direction in the stationarity rows of v and σ, into
    /// `refine` (the rest of `refine` stays 0); returns their ∞-norm.
    #[inline(always)]
    pub(super) fn newton_residual(&mut self, d: &Ocp2Data<NX, NU>) -> f64 {
        if self.rows.is_empty() {
            self.newton_residual_with::<false>(d)
        } else {
            self.newton_residual_with::<true>(d)
        }
    }

    /// [`Self::newton_residual`], with the general rows' terms (`GENERAL`) or without.
    #[inline(always)]
    fn newton_residual_with<const GENERAL: bool>(&mut self, d: &Ocp2Data<NX, NU>) -> f64 {
        let mut big = [0.0; NU];
        let general = GENERAL;
        let dir = &self.dir;
        let stages = dir
            .du
            .iter()
            .zip(&dir.dx)
            .zip(dir.dnu.iter().zip(&self.bt))
            .zip(self.rhs.rdu.iter().zip(&mut self.refine.rdu))
            .enumerate();
        for (k, (((du, dx), (dnu, bt)), (rdu, out))) in stages {
            let mut r = du.component_mul(&d.r) * 2.0 + small::mul_vec(bt, dnu) + rdu;
            self.boxes.u(k).add_gt(&dir.dl, &mut r);
            if general && self.rows.has(k) {
                self.rows
                    .add_gt(&d.linear, k, |_, f| dir.dl[f], None, Some(&mut r));
            }
            if let Some(h) = d.stage_hessians.get(k) {
                r += small::mul_vec(&h.h.ux, dx) + small::mul_vec(&h.h.uu, du);
            }
            small::max_abs_into(&mut big, &r);
            *out = r;
        }
        let mut e = small::max_of(&big);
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

    vectorised!(
        /// Δν from the unreduced stationarity in x, backwards:
        /// Δν_{k−1} = 2QΔx_k + r_d,k + GᵀΔλ_k + A_kᵀΔν_k. Equal to P_kΔx_k + p_k in exact
        /// arithmetic, but without P's λ/s ≈ λ²/μ entries, which near convergence would cost
        /// all the digits of ν.
        pub(super) fn multipliers / multipliers_avx2 = multipliers_in(&mut self, d: &Ocp2Data<NX, NU>)
    );

    #[inline(always)]
    fn multipliers_in(&mut self, d: &Ocp2Data<NX, NU>) {
        if self.rows.is_empty() {
            self.multipliers_with::<false>(d);
        } else {
            self.multipliers_with::<true>(d);
        }
    }

    /// [`Self::multipliers`], with the general rows' terms (`GENERAL`) or without.
    #[inline(always)]
    fn multipliers_with<const GENERAL: bool>(&mut self, d: &Ocp2Data<NX, NU>) {
        let n = self.n;
        let general = GENERAL;
        let mut next = d.terminal_p * self.dir.dx[n] * 2.0 + self.rhs.rdx[n];
        self.boxes.x(n).add_gt(&self.dir.dl, &mut next);
        if general {
            self.rows
                .add_gt(&d.linear, n, |_, f| self.dir.dl[f], Some(&mut next), None);
        }
        if self.terminal {
            next -= d.terminal_factor.transpose() * self.dir.dlc.v;
        }
        // Stage k = N−1..1 sets Δν_{k−1} from Δν_k (`next`).
        let dir = &mut self.dir;
        dir.dnu[n - 1] = next;
        let stages = dir.dx[1..n]
            .iter()
            .zip(&dir.du[1..])
            .zip(self.rhs.rdx[1..n].iter().zip(&self.at[1..]))
            .zip(&mut dir.dnu[..n - 1])
            .enumerate()
            .rev();
        for (j, (((dx, du), (rdx, at)), out)) in stages {
            let k = j + 1;
            let mut v = dx.component_mul(&d.q) * 2.0 + rdx + small::mul_vec(at, &next);
            self.boxes.x(k).add_gt(&dir.dl, &mut v);
            if general && self.rows.has(k) {
                self.rows
                    .add_gt(&d.linear, k, |_, f| dir.dl[f], Some(&mut v), None);
            }
            if let Some(h) = d.stage_hessians.get(k) {
                v += small::mul_vec(&h.h.xx, dx) + h.h.ux.tr_mul(du);
            }
            *out = v;
            next = v;
        }
    }

    vectorised!(
        /// Δs = −r_i − GΔz and Δλ = W⁻²(GΔz + r_i + W d) for every inequality.
        pub(super) fn recover / recover_avx2 = recover_in(&mut self, d: &Ocp2Data<NX, NU>)
    );

    #[inline(always)]
    fn recover_in(&mut self, d: &Ocp2Data<NX, NU>) {
        let n = self.n;
        // Δs = −r_i − GΔz (bit for bit −(r_i + GΔz): rounding is symmetric in sign).
        for (ds, ri) in self.dir.ds.iter_mut().zip(&self.rhs.ri) {
            *ds = -ri;
        }
        self.boxes.sub_g(
            &self.dir.dx,
            &self.dir.du,
            &mut self.dir.ds[..self.box_rows],
        );
        if !self.rows.is_empty() {
            self.rows.recover(
                &d.linear,
                (&self.dir.dx, &self.dir.du),
                (&self.rhs.ri, &self.rhs.rc, &self.rhs.rxi),
                (&self.it.l, &self.fac.inv_s, &self.fac.w2, &self.fac.inv_h),
                &mut self.dir.dxi,
                &mut self.dir.ds,
            );
        }
        // λΔs + sΔλ = −r_c.
        let rows = self
            .dir
            .dl
            .iter_mut()
            .zip(&self.dir.ds)
            .zip(&self.rhs.rc)
            .zip(&self.it.l)
            .zip(&self.fac.inv_s);
        for ((((dl, ds), rc), l), inv) in rows {
            *dl = (-rc - l * ds) * inv;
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

    vectorised!(
        /// The largest step ≤ `cap` that keeps every s and λ in its cone.
        pub(super) fn max_step / max_step_avx2 = max_step_in(&self, cap: f64) -> f64
    );

    #[inline(always)]
    fn max_step_in(&self, cap: f64) -> f64 {
        let f = &self.fac;
        let mut a = boxes::step_bound(&self.dir.ds, &f.inv_s, &self.dir.dl, &f.inv_l, cap);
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

    vectorised!(
        /// sᵀλ after a step of `alpha` along the current direction.
        pub(super) fn gap_after / gap_after_avx2 = gap_after_in(&self, alpha: f64) -> f64
    );

    #[inline(always)]
    fn gap_after_in(&self, alpha: f64) -> f64 {
        let mut g = boxes::gap_along(&self.it.s, &self.dir.ds, &self.it.l, &self.dir.dl, alpha);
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

    vectorised!(
        pub(super) fn take_step / take_step_avx2 = take_step_in(&mut self, alpha: f64, d: &Ocp2Data<NX, NU>)
    );

    #[inline(always)]
    fn take_step_in(&mut self, alpha: f64, d: &Ocp2Data<NX, NU>) {
        // x + αΔx is the rollout of v + αΔv (Δx meets the linearised dynamics with r_p =
        // 0); rolling out keeps r_p exactly 0 instead of accumulating rounding in it.
        let it = &mut self.it;
        let mut x = it.x[0];
        let stages =
            it.u.iter_mut()
                .zip(&mut it.nu)
                .zip(&mut it.x[1..])
                .zip(self.dir.du.iter().zip(&self.dir.dnu))
                .zip(d.a.iter().zip(&d.b).zip(&d.c));
        for ((((u, nu), x_next), (du, dnu)), ((a, b), c)) in stages {
            *u += du * alpha;
            *nu += dnu * alpha;
            x = small::mul_vec(a, &x) + small::mul_vec(b, u) + c;
            *x_next = x;
        }
        boxes::axpy(&mut self.it.s, alpha, &self.dir.ds);
        boxes::axpy(&mut self.it.l, alpha, &self.dir.dl);
        boxes::axpy(&mut self.it.xi, alpha, &self.dir.dxi);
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
