//! The SQP of OCP 1 (Eq. 9–10): its iterations, the ℓ1 merit's line search with the
//! second-order correction and the watchdog, the linearisation of each stage.

use super::*;

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Ocp1Solver<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// Solves from the current iterate (call [`Self::cold_start`] or [`Self::shift`] first).
    ///
    /// With the Lagrangian Hessian, a full step that the merit rejects gets (with
    /// [`Ocp1Settings::second_order_correction`]) a second-order correction, and when that
    /// is rejected too (or without it), the watchdog: up to [`WATCHDOG_STEPS`]
    /// full steps are taken without a decrease, and kept when they end below the merit of
    /// the point they left; else that point is restored and its step backtracked. In a
    /// flat valley (a redundant arm's self-motion, weighted only by the inputs) the Newton
    /// step is long and its merit decrease tiny, below the ℓ1 merit's second-order rise:
    /// backtracking alone then creeps along it at α ≈ 1e-4.
    pub fn solve(&mut self) -> Ocp1Report {
        let mut mu = 1.0;
        let mut qp_iterations = 0;
        let mut last_step = f64::INFINITY;
        let mut watch: Option<Watch> = None;
        // A watchdog just went back: the next step is the backtracked one.
        let mut restored = false;
        for it in 1..=self.settings.max_iterations {
            self.linearise();
            let (sigma_qp, lam) = match self.solve_qp(&mut qp_iterations, true) {
                Ok(answer) => answer,
                Err(status) => {
                    return self.report(Ocp1Status::QpFailed(status), it, qp_iterations, last_step);
                }
            };
            self.qp_x.copy_from_slice(&self.trial_x);
            self.qp_u.copy_from_slice(&self.trial_u);
            let step = self.step_length();
            mu = f64::max(mu, 2.0 * lam + 1e-3);
            last_step = step;

            // Line search on the ℓ1 merit along d = z_qp − z.
            let here = self.merit_point(sigma_qp);
            let accepted = self.line_search(&here, mu, sigma_qp, &mut qp_iterations);
            let after_restore = std::mem::take(&mut restored);
            // The step taken: this iterate's, or after a restore the restored point's.
            let mut taken = (step, matches!(accepted, Some((_, true))));
            // The accepted point's slack; `None`: a relaxed full step.
            let kept = match (&mut watch, accepted) {
                (Some(w), found) => {
                    let found = found.map(|(sig, _)| sig);
                    let target = w.point.armijo(mu, self.settings.armijo, 1.0);
                    let below = found.is_some_and(|sig| {
                        self.merit(&self.trial_x, &self.trial_u, sig, mu) <= target
                    });
                    if below {
                        watch = None;
                        found
                    } else if w.left > 0 {
                        w.left -= 1;
                        None
                    } else {
                        // Back to the point the watchdog left, and its step backtracked.
                        let w = watch.take().expect("watching");
                        self.xs.copy_from_slice(&self.watch_x);
                        self.us.copy_from_slice(&self.watch_u);
                        self.sigma = w.sigma;
                        self.qp_x.copy_from_slice(&self.watch_qx);
                        self.qp_u.copy_from_slice(&self.watch_qu);
                        self.trial_at_qp_point();
                        restored = true;
                        taken = (w.step, false);
                        match self.backtrack(0.5, &w.point, mu, w.sigma_qp) {
                            Some(sig) => Some(sig),
                            None => {
                                // No step along the Lagrangian Hessian's direction decreases
                                // the merit from here: one Gauss–Newton iteration from the
                                // restored point (its Hessian PSD, its step a descent
                                // direction of the ℓ1 merit), the curvature back after it.
                                self.nu_valid = false;
                                self.gauss_newton_steps += 1;
                                continue;
                            }
                        }
                    }
                }
                (None, Some((sig, true))) => Some(sig),
                (None, Some((sig, false))) if !self.curvature_on() || after_restore => Some(sig),
                (None, _) if self.curvature_on() => {
                    watch = Some(Watch {
                        point: here,
                        sigma: self.sigma,
                        sigma_qp,
                        step,
                        left: WATCHDOG_STEPS - 1,
                    });
                    self.watch_x.copy_from_slice(&self.xs);
                    self.watch_u.copy_from_slice(&self.us);
                    self.watch_qx.copy_from_slice(&self.qp_x);
                    self.watch_qu.copy_from_slice(&self.qp_u);
                    self.watchdogs += 1;
                    None
                }
                (None, _) => {
                    return self.line_search_failed(&here, mu, it, qp_iterations, step);
                }
            };
            let sig = match kept {
                Some(sig) => sig,
                None => {
                    // A relaxed full step: to the QP point, whatever its merit.
                    self.trial_at_qp_point();
                    sigma_qp
                }
            };
            std::mem::swap(&mut self.xs, &mut self.trial_x);
            std::mem::swap(&mut self.us, &mut self.trial_u);
            self.sigma = sig;
            let (_, defect) = self.defect_l1(&self.xs, &self.us);
            // Stationary in the cost: the full step changes J by no more than the QPs'
            // accuracy (a step left in a flat direction, e.g. a redundant arm's
            // self-motion, is interior-point noise there: 1e-7 and more at 1e-13 in J).
            let (step, full) = (taken.0, taken.1 && watch.is_none());
            let stationary = full && here.grad.abs() <= QP_TOLERANCE * (1.0 + here.j.abs());
            if defect <= self.settings.tol_defect && (step <= self.settings.tol_step || stationary)
            {
                return self.report(Ocp1Status::Converged, it, qp_iterations, step);
            }
        }
        self.report(
            Ocp1Status::MaxIterations,
            self.settings.max_iterations,
            qp_iterations,
            last_step,
        )
    }

    /// The trial buffers back at the QP point (`qp_x`, `qp_u`).
    pub(super) fn trial_at_qp_point(&mut self) {
        self.trial_x.copy_from_slice(&self.qp_x);
        self.trial_u.copy_from_slice(&self.qp_u);
    }

    /// The largest component of the SQP step (the QP point in the trial buffers).
    pub(super) fn step_length(&self) -> f64 {
        let mut step: f64 = 0.0;
        for (t, x) in self.trial_x.iter().zip(&self.xs) {
            step = step.max((t - x).amax());
        }
        for (t, u) in self.trial_u.iter().zip(&self.us) {
            step = step.max((t - u).amax());
        }
        step
    }

    /// The merit's parts at the current iterate, for the step to the QP point.
    pub(super) fn merit_point(&self, sigma_qp: f64) -> MeritPoint {
        let j = self.cost(&self.xs, &self.us, self.sigma);
        let (c, c_inf) = self.defect_l1(&self.xs, &self.us);
        MeritPoint {
            j,
            c,
            c_inf,
            grad: self.cost_directional(sigma_qp),
        }
    }

    /// φ = J + μ‖defect‖₁ at a point.
    pub(super) fn merit(
        &self,
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
        sigma: f64,
        mu: f64,
    ) -> f64 {
        self.cost(xs, us, sigma) + mu * self.defect_l1(xs, us).0
    }

    /// The line search from the current iterate to the QP point (in the trial buffers):
    /// the full step, its second-order correction (with the Lagrangian Hessian), then
    /// backtracking. The accepted point is left in the trial buffers, its slack returned
    /// with whether it is the full (or corrected) step.
    pub(super) fn line_search(
        &mut self,
        here: &MeritPoint,
        mu: f64,
        sigma_qp: f64,
        qp_iterations: &mut u32,
    ) -> Option<(f64, bool)> {
        let phi0 = here.phi(mu);
        let accept = here.armijo(mu, self.settings.armijo, 1.0);
        let phi = self.merit(&self.trial_x, &self.trial_u, sigma_qp, mu);
        if phi <= accept || phi <= phi0 - 1e-15 * phi0.abs() {
            return Some((sigma_qp, true));
        }
        if self.settings.second_order_correction && self.curvature_on() {
            // The full Newton step rejected by the merit (the Maratos effect): one
            // second-order correction before backtracking.
            if let Some(sig) = self.second_order_correction(qp_iterations, accept, mu) {
                return Some((sig, true));
            }
        }
        self.backtrack(0.5, here, mu, sigma_qp)
            .map(|sig| (sig, false))
    }

    /// Backtracking from step length `alpha` (< 1) towards the current iterate, the trial
    /// buffers holding the QP point; Armijo on the merit.
    pub(super) fn backtrack(
        &mut self,
        alpha: f64,
        here: &MeritPoint,
        mu: f64,
        sigma_qp: f64,
    ) -> Option<f64> {
        let n = self.horizon();
        let mut alpha = alpha;
        while alpha >= self.settings.min_alpha {
            // The trial buffers hold z + 2α·d from the last try (the QP point at first):
            // halve the step in place.
            for k in 0..=n {
                self.trial_x[k] = self.xs[k] + (self.trial_x[k] - self.xs[k]) * 0.5;
            }
            for k in 0..n {
                self.trial_u[k] = self.us[k] + (self.trial_u[k] - self.us[k]) * 0.5;
            }
            let sig = self.sigma + alpha * (sigma_qp - self.sigma);
            let phi = self.merit(&self.trial_x, &self.trial_u, sig, mu);
            if phi <= here.armijo(mu, self.settings.armijo, alpha) {
                return Some(sig);
            }
            alpha *= 0.5;
        }
        None
    }

    /// No decrease at any step length from `here`: stationary or failed.
    pub(super) fn line_search_failed(
        &self,
        here: &MeritPoint,
        mu: f64,
        it: usize,
        qp_iterations: u32,
        step: f64,
    ) -> Ocp1Report {
        // At a dynamically feasible point whose predicted decrease is at the QP's own
        // accuracy, that is stationarity (the step left is interior-point noise in a flat
        // direction). (At a point that meets the dynamics, stationarity is the cost's: a
        // degenerate QP — an active bound, the terminal cone and its slack at once —
        // returns dynamics multipliers of 1e7 to 1e16, and μ times a rounding-level defect
        // then makes the merit's slope look steep; the cart-pole's swing-up had 4 line
        // searches "fail" at converged points.)
        let (phi0, dphi) = (here.phi(mu), here.slope(mu));
        let status = if here.c_inf <= self.settings.tol_defect
            && here.grad.abs().min(dphi.abs())
                <= STATIONARY_DECREASE * (1.0 + here.j.abs().min(phi0.abs()))
        {
            Ocp1Status::Converged
        } else {
            Ocp1Status::LineSearchFailed
        };
        self.report(status, it, qp_iterations, step)
    }

    /// The dynamics linearised at the current iterate (exact RK4 Jacobians, Eq. 13–14),
    /// every stage's Hessian new ([`Self::linearise_stage`]); returns the plan's largest
    /// dynamics defect |F(x_k, u_k) − x_{k+1}|, which the linearisation computes anyway.
    pub(super) fn linearise(&mut self) -> f64 {
        self.linearise_keeping(1)
    }

    vectorised!(
        /// [`Self::linearise`], keeping each stage Hessian younger than `period` samples (all
        /// new for `period` 1).
        pub(super) fn linearise_keeping / linearise_keeping_avx2 = linearise_keeping_in(&mut self, period: usize) -> f64
    );

    #[inline(always)]
    pub(super) fn linearise_keeping_in(&mut self, period: usize) -> f64 {
        let mut defect: f64 = 0.0;
        for k in 0..self.horizon() {
            defect = defect.max(self.linearise_stage(k, period));
        }
        if !self.cons.is_empty() {
            // The constraints linearised at the iterate (tightened where a tube set radii:
            // the smooth controller's first plan).
            self.cons
                .linearise::<M, NPOS>(&self.xs, &self.us, &mut self.data.linear);
        }
        defect
    }

    /// Whether the next QP has the Lagrangian Hessian: asked for, and multipliers to weigh
    /// the curvature with.
    pub(super) fn curvature_on(&self) -> bool {
        self.nu_valid && !self.data.stage_hessians.is_empty()
    }

    /// Stage `k`'s dynamics linearised at the current iterate, and with
    /// [`Ocp1Settings::lagrangian_hessian`] its curvature ∇²(νₖᵀF_h) there, F_h the step in
    /// [`Ocp1Settings::hessian_substeps`] (zero without multipliers; the setting dropped
    /// for good for a model without second derivatives).
    #[inline(always)]
    pub(super) fn linearise_stage(&mut self, k: usize, period: usize) -> f64 {
        let (dt, sub) = (self.settings.dt, self.settings.substeps);
        let (x, u) = (self.xs[k], self.us[k]);
        let (xn, a, b) = if period > 1 && self.curvature_on() && self.hessian_age[k] < period {
            // The Hessian kept (its expansion point moved to the plan's).
            let h = self.data.stage_hessians[k].h;
            self.data.stage_hessians[k] = StageHessian { h, x, u };
            M::rk4_with_jacobians(&x, &u, dt, sub)
        } else if self.curvature_on() {
            let coarse = self.settings.hessian_substeps;
            match rk4_with_hessian::<M, NX, NU, NPOS>(&x, &u, &self.nu[k], dt, coarse) {
                Some((xn, a, b, h)) => {
                    self.data.stage_hessians[k] = StageHessian { h, x, u };
                    // Staggered: a plan linearised whole counts its stage k as k mod P
                    // samples old, so that RTI's refreshes come due a P-th at a time.
                    self.hessian_age[k] = if period == 1 {
                        k % self.settings.rti_hessian_period
                    } else {
                        0
                    };
                    if coarse == sub {
                        (xn, a, b)
                    } else {
                        M::rk4_with_jacobians(&x, &u, dt, sub)
                    }
                }
                None => {
                    self.data.stage_hessians = Vec::new();
                    M::rk4_with_jacobians(&x, &u, dt, sub)
                }
            }
        } else {
            if let Some(h) = self.data.stage_hessians.get_mut(k) {
                *h = StageHessian::zero();
            }
            self.hessian_age[k] = STALE;
            M::rk4_with_jacobians(&x, &u, dt, sub)
        };
        self.data.a[k] = a;
        self.data.b[k] = b;
        self.data.c[k] = xn - a * x - b * u;
        (xn - self.xs[k + 1]).amax()
    }

    /// The second-order correction of a rejected full step: the QP again, its dynamics'
    /// constants moved by the defect F(z⁺) − x⁺ that the step z⁺ leaves (the same Jacobians
    /// and Hessian), so that its answer meets the dynamics to second order. The corrected
    /// point (in the trial buffers) and its slack when its merit is below `accept`; else
    /// `None`, with the trial buffers back at the QP point.
    pub(super) fn second_order_correction(
        &mut self,
        qp_iterations: &mut u32,
        accept: f64,
        mu: f64,
    ) -> Option<f64> {
        let (dt, sub) = (self.settings.dt, self.settings.substeps);
        self.corrections.0 += 1;
        self.qp_c.copy_from_slice(&self.data.c);
        for k in 0..self.horizon() {
            let xn = M::rk4(&self.qp_x[k], &self.qp_u[k], dt, sub);
            self.data.c[k] += xn - self.qp_x[k + 1];
        }
        let corrected = match self.solve_qp(qp_iterations, false) {
            Ok((sig, _)) => {
                let phi = self.cost(&self.trial_x, &self.trial_u, sig)
                    + mu * self.defect_l1(&self.trial_x, &self.trial_u).0;
                (phi <= accept).then_some(sig)
            }
            Err(_) => None,
        };
        self.data.c.copy_from_slice(&self.qp_c);
        if corrected.is_some() {
            self.corrections.1 += 1;
        } else {
            self.trial_at_qp_point();
        }
        corrected
    }
}
