//! The interior-point iteration of the Riccati solver (Mehrotra's predictor–corrector on
//! OCP 2): cold and warm solves, the convergence measure, the best iterate kept, and the
//! starting points.

use super::*;

impl<const NX: usize, const NU: usize> RiccatiSolver<NX, NU> {
    /// Solves OCP 2 for `d` from a cold start; the solution is in [`Self::states`],
    /// [`Self::inputs`], [`Self::slack`].
    pub fn solve(&mut self, d: &Ocp2Data<NX, NU>) -> RiccatiStatus {
        self.iterations = 0;
        let status = self.solve_from(d, None);
        self.warm_ready = status.solved();
        status
    }

    /// Solves OCP 2 for `d` from the last solve's answer moved `shift` stages on (the
    /// plan shifted as a receding horizon does: RTI's next QP), its slacks and multipliers
    /// kept at least [`WARM_MARGIN`] inside their cones; from a cold start when the last
    /// solve did not succeed, `shift` is not below the horizon, or the warm start does not
    /// converge (counted in [`Self::warm_failures`]; [`Self::iterations`] then counts
    /// both).
    pub fn solve_warm(&mut self, d: &Ocp2Data<NX, NU>, shift: usize) -> RiccatiStatus {
        self.iterations = 0;
        if self.warm_ready && shift < self.n {
            let status = self.solve_from(d, Some(shift));
            if status.solved() {
                return status;
            }
            self.warm_failures += 1;
        }
        let status = self.solve_from(d, None);
        self.warm_ready = status.solved();
        status
    }

    /// Warm starts ([`Self::solve_warm`]) that did not converge, since the solver was built.
    pub fn warm_failures(&self) -> usize {
        self.warm_failures
    }

    /// The interior-point iterations from a cold start (`warm = None`) or from the last
    /// answer shifted.
    pub(super) fn solve_from(
        &mut self,
        d: &Ocp2Data<NX, NU>,
        warm: Option<usize>,
    ) -> RiccatiStatus {
        let first = self.iterations;
        self.cost = f64::NAN;
        self.last_k0 = None;

        if !self.fits(d)
            || !match warm {
                None => self.initialise(d),
                Some(shift) => self.shifted_start(d, shift),
            }
        {
            return RiccatiStatus::NumericalError;
        }
        self.set_transposes(d);
        let (scale, gscale) = self.data_scale(d);
        let mut best = f64::INFINITY;
        let mut end = RiccatiStatus::MaxIterations;
        // The step taken since the residuals were last formed anew (`residuals`).
        let mut stepped = None;
        for it in 0..self.settings.max_iter {
            self.iterations = first + it;
            let cost = self.objective(d);
            let mut m = self.measure(d, stepped, scale, gscale, cost);
            if stepped.is_some() && self.converged(&m) {
                // Only residuals formed anew from the iterate certify a solution.
                m = self.measure(d, None, scale, gscale, cost);
            }
            let Measure {
                feas,
                gap,
                rel_gap,
                total,
                ..
            } = m;
            if !(feas.is_finite() && rel_gap.is_finite()) {
                end = RiccatiStatus::NumericalError;
                break;
            }
            let merit = feas.max(rel_gap.min(gap));
            if merit < best {
                best = merit;
                // Only an iterate within the reduced tolerances is ever returned.
                if merit <= REDUCED_TOLERANCE {
                    self.keep_best(cost);
                }
            } else if merit > 1e3 * best {
                // Rounding has taken over (the iterate drifts away): stop.
                break;
            }
            if self.converged(&m) {
                self.cost = cost;
                return RiccatiStatus::Solved;
            }
            let Some(alpha) = self.newton_step(d, total / self.m_deg, gscale) else {
                end = RiccatiStatus::NumericalError;
                break;
            };
            stepped = Some(alpha);
            self.iterations = first + it + 1;
        }
        // The best iterate, if it meets the reduced tolerances (Clarabel's "almost solved").
        if best <= REDUCED_TOLERANCE {
            self.restore_best();
            return RiccatiStatus::AlmostSolved;
        }
        self.cost = self.objective(d);
        end
    }

    /// One predictor–corrector step from the iterate whose residuals `rhs` holds (μ its
    /// mean complementarity, `gscale` the cost gradient's magnitude): factor, the affine
    /// direction, the corrector's, refined, and the step along it. Returns the step α, or
    /// `None` on non-finite factors or directions (the iterate is then left as it was).
    pub(super) fn newton_step(
        &mut self,
        d: &Ocp2Data<NX, NU>,
        mu: f64,
        gscale: f64,
    ) -> Option<f64> {
        if !self.scaling() || !self.factor(d) {
            return None;
        }
        self.last_k0 = self.fac.gain.first().map(|g| g.k);
        // Predictor: the affine direction.
        self.affine_targets();
        if !self.affine_direction(d) {
            return None;
        }
        let alpha_aff = self.max_step(1.0);
        let mu_aff = self.gap_after(alpha_aff) / self.m_deg;
        let centring = (mu_aff / mu).clamp(0.0, 1.0).powi(3);
        // Corrector: centring plus the second-order term of the affine direction.
        self.combined_targets(centring * mu);
        if !self.direction(d) || !self.refine_direction(d, REFINE_BELOW * (1.0 + gscale)) {
            return None;
        }
        // Fraction to the boundary: `step_fraction` while the affine step leaves much
        // of the gap, closer to 1 as it succeeds (τ → 1 as μ → 0, Wright 1997 §11), so
        // that the last iterations are not held to a 1/(1 − τ) gap reduction.
        let tau = 1.0 - (1.0 - self.settings.step_fraction) * (mu_aff / mu).clamp(0.01, 1.0);
        let alpha = (tau * self.max_step(1.0 / tau)).min(1.0);
        self.take_step(alpha, d);
        Some(alpha)
    }

    /// The residuals and the gap of the iterate, relative to the data's magnitudes `scale`
    /// (primal) and `gscale` (the cost's gradient), Clarabel's normalisation in ∞-norms,
    /// with its objective `cost`; `stepped` as in [`Self::residuals`].
    pub(super) fn measure(
        &mut self,
        d: &Ocp2Data<NX, NU>,
        stepped: Option<f64>,
        scale: f64,
        gscale: f64,
        cost: f64,
    ) -> Measure {
        let (res_p, res_d, total, largest) = self.residuals(d, stepped);
        let gap = match self.settings.gap_measure {
            GapMeasure::Largest => largest,
            GapMeasure::Total => total,
        };
        Measure {
            feas: (res_p / (1.0 + scale)).max(res_d / (1.0 + gscale)),
            gap,
            rel_gap: gap.min(gap / cost.abs().max(1e-300)),
            total,
            cost,
        }
    }

    /// The settings' tolerances are met.
    pub(super) fn converged(&self, m: &Measure) -> bool {
        m.feas <= self.settings.tol_feas
            && (m.gap <= self.settings.tol_gap_abs
                || m.gap <= self.settings.tol_gap_rel * m.cost.abs())
    }

    /// Every per-stage vector of `d` has the solver's horizon (the loops zip them), and
    /// there are no more stage Hessians than stages (k = 0..N−1, or none).
    pub(super) fn fits(&self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        d.horizon() == n
            && d.b.len() == n
            && d.c.len() == n
            && d.x_ref.len() == n + 1
            && d.u_ref.len() == n
            && d.x_min.len() == n + 1
            && d.x_max.len() == n + 1
            && d.u_min.len() == n
            && d.u_max.len() == n
            && d.stage_hessians.len() <= n
            && d.linear.len() == self.rows.rows()
            && d.stage_linear.len() <= n + 1
    }

    /// A_kᵀ and B_kᵀ of `d` (whose horizon is the solver's).
    pub(super) fn set_transposes(&mut self, d: &Ocp2Data<NX, NU>) {
        for (t, a) in self.at.iter_mut().zip(&d.a) {
            *t = a.transpose();
        }
        for (t, b) in self.bt.iter_mut().zip(&d.b) {
            *t = b.transpose();
        }
    }

    pub(super) fn keep_best(&mut self, cost: f64) {
        self.best.x.copy_from_slice(&self.it.x);
        self.best.u.copy_from_slice(&self.it.u);
        self.best.sigma = self.it.sigma;
        self.best.xi.copy_from_slice(&self.it.xi);
        self.best.cost = cost;
    }

    pub(super) fn restore_best(&mut self) {
        self.it.x.copy_from_slice(&self.best.x);
        self.it.u.copy_from_slice(&self.best.u);
        self.it.sigma = self.best.sigma;
        self.it.xi.copy_from_slice(&self.best.xi);
        self.cost = self.best.cost;
    }

    /// The magnitudes of the primal data (bounds, references, x̂, c) and of the cost's
    /// gradient (2Qr, 2Px^T, w), that residuals are measured against.
    pub(super) fn data_scale(&self, d: &Ocp2Data<NX, NU>) -> (f64, f64) {
        let mut g = if self.slack {
            d.slack_weight.abs()
        } else {
            0.0
        };
        for k in 0..self.n {
            g = g
                .max((d.x_ref[k].component_mul(&d.q) * 2.0).amax())
                .max((d.u_ref[k].component_mul(&d.r) * 2.0).amax());
        }
        g = g.max((d.terminal_p * d.x_ref[self.n] * 2.0).amax());
        for l in &d.stage_linear {
            g = g.max(l.q.amax()).max(l.r.amax());
        }
        let mut s = d.x_hat.amax();
        let bounded = |s: f64, idx: &[usize], lo: &[f64], hi: &[f64]| {
            idx.iter()
                .fold(s, |s, &i| s.max(lo[i].abs()).max(hi[i].abs()))
        };
        for k in 0..=self.n {
            s = bounded(
                s.max(d.x_ref[k].amax()),
                &self.boxes.xidx,
                d.x_min[k].as_slice(),
                d.x_max[k].as_slice(),
            );
        }
        for k in 0..self.n {
            s = bounded(
                s.max(d.c[k].amax()),
                &self.boxes.uidx,
                d.u_min[k].as_slice(),
                d.u_max[k].as_slice(),
            );
        }
        if !self.rows.is_empty() {
            let (rs, rg) = self.rows.scale(&d.linear);
            (s.max(rs), g.max(rg))
        } else {
            (s, g)
        }
    }

    /// The start: the zero-input rollout (dynamics met), slacks moved inside their cones
    /// by at least 1, multipliers at the cones' identity elements.
    #[inline(never)]
    pub(super) fn initialise(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        self.it.x[0] = d.x_hat;
        for k in 0..n {
            let mut u = SVector::zeros();
            for &i in &self.boxes.uidx {
                u[i] = (d.u_min[k][i] + d.u_max[k][i]) * 0.5;
            }
            self.it.u[k] = u;
            self.it.x[k + 1] = d.a[k] * self.it.x[k] + d.b[k] * self.it.u[k] + d.c[k];
            self.it.nu[k] = SVector::zeros();
        }
        // The box rows' b, then s = max(b − Gz, 1) and λ = 1.
        self.primal_slacks(d, 1.0);
        self.it.l.fill(1.0);
        // The terminal rows start feasible: σ (and its slack) large enough for the cone;
        // their multipliers share the slack's price w, as they do at a solution with σ = 0.
        let v = d.terminal_factor * (self.it.x[n] - d.x_ref[n]);
        let need = v.norm() + 1.0 - d.eps;
        self.it.sigma = if self.slack { need.max(1.0) } else { 0.0 };
        self.it.s_sig = self.it.sigma.max(1.0);
        let price = if self.slack {
            (0.5 * d.slack_weight).max(1.0)
        } else {
            1.0
        };
        self.it.l_sig = price;
        if self.terminal {
            self.it.sc = Soc {
                t: (d.eps + self.it.sigma).max(v.norm() + 1.0),
                v,
            };
            self.it.lc = Soc::e().scaled(price);
        }
        self.it.x.iter().all(|x| x.iter().all(|v| v.is_finite()))
    }

    /// The warm start of [`Self::solve_warm`]: the last answer's inputs, dynamics
    /// multipliers and box multipliers moved `shift` stages on (the last stage's repeated),
    /// the states their rollout from x̂ under `d`'s dynamics (which the iterates always
    /// meet), the box slacks b − Gz there, σ and the terminal cone's slack and multiplier as
    /// they were; every slack and multiplier at least [`WARM_MARGIN`] inside its cone.
    pub(super) fn shifted_start(&mut self, d: &Ocp2Data<NX, NU>, shift: usize) -> bool {
        let n = self.n;
        let margin = WARM_MARGIN;
        if shift > 0 {
            shift_stages(&mut self.it.nu, shift);
            shift_stages(&mut self.it.u, shift);
            self.boxes
                .shift_rows(&mut self.it.l[..self.box_rows], shift);
            self.rows.shift_rows(&mut self.it.l, shift);
        }
        self.it.x[0] = d.x_hat;
        for k in 0..n {
            self.it.x[k + 1] = d.a[k] * self.it.x[k] + d.b[k] * self.it.u[k] + d.c[k];
        }
        self.primal_slacks(d, margin);
        for l in &mut self.it.l {
            *l = l.max(margin);
        }
        if self.slack {
            self.it.sigma = self.it.sigma.max(0.0);
            self.it.s_sig = self.it.sigma.max(margin);
            self.it.l_sig = self.it.l_sig.max(margin);
        }
        if self.terminal {
            // The cone's slack and multiplier kept too (its residual takes up the move of
            // x_N): on the arm's track task, where the cone is active at every sample, RTI
            // then needs fewer iterations than from a slack made anew from x_N.
            for c in [&mut self.it.sc, &mut self.it.lc] {
                c.t = c.t.max(c.v.norm() + margin);
            }
        }
        self.it.x.iter().all(|x| x.iter().all(|v| v.is_finite()))
            && self.it.l.iter().all(|v| v.is_finite())
    }

    /// The rows' b of `d`, the soft rows' ξ = max(g z − b, 0) + `floor`, and the slacks
    /// s = max(b − Gz, `floor`) of the iterate.
    pub(super) fn primal_slacks(&mut self, d: &Ocp2Data<NX, NU>, floor: f64) {
        let n = self.n;
        for k in 1..=n {
            self.boxes
                .x(k)
                .set_bounds(&d.x_min[k], &d.x_max[k], &mut self.bnd);
        }
        for k in 0..n {
            self.boxes
                .u(k)
                .set_bounds(&d.u_min[k], &d.u_max[k], &mut self.bnd);
        }
        if !self.rows.is_empty() {
            self.rows.set_bounds(&d.linear, &mut self.bnd);
            self.rows
                .start_slacks(&d.linear, &self.it.x, &self.it.u, floor, &mut self.it.xi);
        }
        for (s, b) in self.it.s.iter_mut().zip(&self.bnd) {
            *s = -b;
        }
        self.boxes
            .add_g(&self.it.x, &self.it.u, &mut self.it.s[..self.box_rows]);
        self.rows.add_g::<NX, NU, false>(
            &d.linear,
            &self.it.x,
            &self.it.u,
            &self.it.xi,
            &mut self.it.s,
        );
        for s in &mut self.it.s {
            *s = (-*s).max(floor);
        }
    }
}
