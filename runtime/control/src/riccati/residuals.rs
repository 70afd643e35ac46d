//! The residuals of an iterate (inequalities, stationarity and the gap, formed anew or
//! updated along a step), its scalings (1/s, λ/s, 1/λ and the terminal cone's
//! Nesterov–Todd W) and the complementarity targets of the predictor and the corrector.

#![allow(non_snake_case)]

use nalgebra::SVector;

use super::cone::{NtScaling, Soc};
use super::{RiccatiSolver, boxes, small};
use crate::qp::Ocp2Data;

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
}
