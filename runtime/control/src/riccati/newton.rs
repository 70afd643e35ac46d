//! One Newton step of the interior-point method on the factorised system (`factor`, from
//! the residuals and targets of `residuals`): the direction (the vector half of the
//! recursion, the forward rollout), its iterative refinement, the recovery of slacks and
//! multipliers, the step length and the step.

#![allow(non_snake_case)]

use nalgebra::SVector;

use super::cone::Soc;
use super::{MAX_REFINEMENTS, RiccatiSolver, bytes};
use super::{boxes, small};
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
