//! One QP of the SQP: the Riccati solver, the fallback from the Lagrangian Hessian to the
//! cost's, Clarabel as the backup; the reports.

use super::*;

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Ocp1Solver<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// The QP at the current linearisation: its solution into the trial buffers, its slack
    /// and the largest dynamics multiplier; the Riccati solver first (with the cost's
    /// Hessian again when the Lagrangian's does not factor), Clarabel when that does not
    /// converge. With `keep`, its dynamics multipliers become the next Hessian's weights.
    pub(super) fn solve_qp(
        &mut self,
        qp_iterations: &mut u32,
        keep: bool,
    ) -> Result<(f64, f64), QpStatus> {
        let n = self.horizon();
        self.last_qp_by_riccati = false;
        let warm = match self.qp_shift {
            Some(shift) if self.settings.warm_start => Some(shift),
            _ => None,
        };
        let riccati_iterations =
            |e: &OcpEngine<NX, NU, L>| e.riccati().map_or(0, |r| r.iterations());
        if let Some(mut status) = self.engine.solve_riccati(&self.data, warm) {
            *qp_iterations += riccati_iterations(&self.engine);
            if !status.solved()
                && self
                    .data
                    .stage_hessians
                    .iter()
                    .any(|h| h.h != WeightedHessian::zeros())
            {
                self.hessian_fallbacks += 1;
                for h in &mut self.data.stage_hessians {
                    *h = StageHessian::zero();
                }
                self.hessian_age.fill(STALE);
                status = self
                    .engine
                    .solve_riccati(&self.data, None)
                    .unwrap_or(status);
                *qp_iterations += riccati_iterations(&self.engine);
            }
            self.last_qp_by_riccati = status.solved();
            self.qp_shift = status.solved().then_some(0);
            if let (true, Some(r)) = (status.solved(), self.engine.riccati()) {
                self.trial_x.copy_from_slice(self.engine.states());
                self.trial_u.copy_from_slice(self.engine.inputs());
                // The multipliers of an iterate stopped by rounding short of the tolerances
                // are not the QP's (1e13 to 1e17 on the cart-pole's swing-up, where the
                // merit's μ then made every step fail): they leave μ as it was.
                let lam = if status == crate::riccati::RiccatiStatus::Solved {
                    if keep {
                        self.nu.copy_from_slice(r.dynamics_multipliers());
                        self.nu_valid = true;
                    }
                    // The merit penalises the dynamics and the hard rows alike: μ above
                    // both kinds of multiplier.
                    let rows = r.row_multipliers()[self.cons.offset()..]
                        .iter()
                        .fold(0.0f64, |m, v| m.max(v.abs()));
                    r.dynamics_multipliers()
                        .iter()
                        .fold(rows, |m, v| m.max(v.amax()))
                } else {
                    if keep {
                        self.nu_valid = false;
                    }
                    0.0
                };
                return Ok((self.engine.slack(), lam));
            }
            self.backup_solves += 1;
        }
        // Clarabel's QP has the cost's Hessian only (and its multipliers another sign).
        if keep {
            self.nu_valid = false;
        }
        let status = self.engine.solve_clarabel(&self.data);
        *qp_iterations += self.engine.clarabel().map_or(0, QpSolver::iterations);
        if status != QpStatus::Solved {
            return Err(status);
        }
        self.trial_x.copy_from_slice(self.engine.states());
        self.trial_u.copy_from_slice(self.engine.inputs());
        let sigma_qp = self.engine.slack();
        // Dynamics multipliers: the zero-cone rows after the initial equality.
        let lam = self.engine.clarabel().map_or(0.0, |s| {
            s.duals()[NX..NX + n * NX]
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()))
        });
        Ok((sigma_qp, lam))
    }

    /// ∇J(z)·d with d = (trial − current).
    pub(super) fn cost_directional(&self, sigma_qp: f64) -> f64 {
        let d = &self.data;
        let n = self.us.len();
        let mut g = 0.0;
        for k in 0..n {
            let e = self.xs[k] - d.x_ref[k];
            g += 2.0 * e.component_mul(&d.q).dot(&(self.trial_x[k] - self.xs[k]));
            g += 2.0
                * (self.us[k] - d.u_ref[k])
                    .component_mul(&d.r)
                    .dot(&(self.trial_u[k] - self.us[k]));
        }
        let e = self.xs[n] - d.x_ref[n];
        g += 2.0 * (d.terminal_p * e).dot(&(self.trial_x[n] - self.xs[n]));
        if self.slack_col.is_some() {
            g += d.slack_weight * (sigma_qp - self.sigma);
        }
        if !self.cons.is_empty() {
            // The soft rows' cost: its linearised model at the QP point less its value
            // here (the model is convex, so this bounds the slope from above).
            let mut slacks = self.engine.row_slacks().iter();
            let (mut at_qp, mut row) = (0.0, 0);
            for block in &self.engine.structure().linear {
                for _ in 0..block.rows {
                    if block.soft
                        && let (Some(xi), Some(r)) = (slacks.next(), self.data.linear.get(row))
                    {
                        at_qp += r.l1 * xi + r.l2 * xi * xi;
                    }
                    row += 1;
                }
            }
            g += at_qp - self.cons.violation::<M, NPOS>(&self.xs, &self.us).soft_cost;
        }
        g
    }

    pub(super) fn report(
        &self,
        status: Ocp1Status,
        iterations: usize,
        qp_iterations: u32,
        step: f64,
    ) -> Ocp1Report {
        Ocp1Report {
            defect: self.defect_l1(&self.xs, &self.us).1,
            ..self.report_without_defect(status, iterations, qp_iterations, step)
        }
    }

    /// [`Self::report`] with the defect left NaN, for the caller to fill.
    pub(super) fn report_without_defect(
        &self,
        status: Ocp1Status,
        iterations: usize,
        qp_iterations: u32,
        step: f64,
    ) -> Ocp1Report {
        Ocp1Report {
            status,
            iterations,
            qp_iterations,
            defect: f64::NAN,
            step,
            cost: self.cost(&self.xs, &self.us, self.sigma),
        }
    }
}
