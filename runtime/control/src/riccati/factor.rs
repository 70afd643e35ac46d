//! The factorisation of a Newton system: the reduced Hessian (the cost's, the boxes' and the
//! general rows' GᵀW⁻²G, the terminal cone's) and the backward Riccati recursion of its
//! matrices, shared by the predictor's and the corrector's directions.

#![allow(non_snake_case)]

use nalgebra::{SMatrix, SVector};

use super::kernel::{self, CostToGo, Dynamics, StageCost};
use super::{Factorisation, RiccatiSolver};
use crate::model::WeightedHessian;
use crate::qp::Ocp2Data;

impl<const NX: usize, const NU: usize> RiccatiSolver<NX, NU> {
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
}
