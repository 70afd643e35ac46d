//! The real-time iteration of OCP 1 (acados' RTI with the advanced step): the preparation
//! phase, the feedback phase and its gain K₀.

use super::*;

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Ocp1Solver<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// Real-time iteration, preparation phase (acados' RTI with the advanced step), run
    /// before the next state is measured, with `data`'s reference already set for the next
    /// sample: the state predicted from the last measured one under the input applied
    /// (the plan's stage 0, [`Self::rti_feedback`] leaves them there), the plan shifted by
    /// one sample and anchored at that prediction, the dynamics linearised along it (with
    /// the Lagrangian Hessian), one QP from the predicted state and its full step, and the
    /// first input's sensitivity to the state, K₀ (`RiccatiSolver::initial_gain`).
    /// Everything but the correction for the prediction's error, which is the feedback.
    pub fn rti_prepare(&mut self) -> Ocp1Report {
        let predicted = M::rk4(
            &self.xs[0],
            &self.us[0],
            self.settings.dt,
            self.settings.substeps,
        );
        self.shift_plan(1);
        self.data.x_hat = predicted;
        self.rti_gain = None;
        let report = self.at_rti_tolerance(|s| {
            let report = s.rti_iteration();
            if report.status == Ocp1Status::MaxIterations
                && s.last_qp_by_riccati
                && let Some(r) = s.engine.riccati_mut()
            {
                s.rti_gain = r.initial_gain(&s.data);
            }
            report
        });
        self.rti_prepared = Some(report);
        report
    }

    /// Real-time iteration, feedback phase, with `x` the measured state: the prepared
    /// plan's first input corrected by the tangential predictor, u₀ + K₀(x − x̂), clamped
    /// to the input box, and the plan's stage 0 set to (x, u) — a few hundred flops, the
    /// latency from state to input. Without a prepared gain (the prepared QP failed or
    /// Clarabel answered it, or no preparation ran for this state), one more SQP iteration
    /// from `x` instead: the plan anchored at `x`, linearised and one QP (RTI without the
    /// advanced step, at the cost of a whole QP in the latency). Status
    /// [`Ocp1Status::MaxIterations`] (one iteration, by design) or the QP's failure, when
    /// the shifted plan is kept.
    pub fn rti_feedback(&mut self, x: &SVector<f64, NX>) -> Ocp1Report {
        let prepared = self.rti_prepared.take();
        if let (Some(report), Some(k0)) = (prepared, self.rti_gain.take()) {
            let u = self.us[0] + k0 * (x - self.data.x_hat);
            self.us[0] = SVector::from_fn(|j, _| {
                let v = u[j].clamp(self.data.u_min[0][j], self.data.u_max[0][j]);
                if v.is_finite() { v } else { self.us[0][j] }
            });
            self.xs[0] = *x;
            self.data.x_hat = *x;
            return report;
        }
        self.data.x_hat = *x;
        if prepared.is_none() {
            // Not prepared for this state: the plan shifted as a preparation would.
            self.shift_plan(1);
        }
        self.at_rti_tolerance(Self::rti_iteration)
    }

    /// The first input of the prepared QP solved again from `x` (the same linearisation,
    /// Hessian and reference; only x₀ differs): what the feedback phase approximates to
    /// first order, for measuring the predictor's error. The plan is left as it is;
    /// `None` when the QP fails.
    pub fn rti_exact_input(&mut self, x: &SVector<f64, NX>) -> Option<SVector<f64, NU>> {
        self.rti_prepared?;
        let predicted = self.data.x_hat;
        self.data.x_hat = *x;
        let mut qp_iterations = 0;
        let answer = self.at_rti_tolerance(|s| {
            s.solve_qp(&mut qp_iterations, false)
                .ok()
                .map(|_| s.trial_u[0])
        });
        self.data.x_hat = predicted;
        answer
    }

    /// K₀ of the prepared step (`None` before a preparation, or without one).
    pub fn rti_gain(&self) -> Option<nalgebra::SMatrix<f64, NU, NX>> {
        self.rti_gain
    }

    /// Drops the prepared step's gain (it was prepared for another sample): the feedback
    /// phase then solves its QP from the state.
    pub(crate) fn rti_forget_gain(&mut self) {
        self.rti_gain = None;
    }

    /// One RTI step from `data.x_hat`: the plan anchored there, linearised, one QP and
    /// its full step (no line search: the next sample's iteration goes on from it).
    pub(super) fn rti_iteration(&mut self) -> Ocp1Report {
        self.anchor();
        let defect = self.linearise_keeping(self.settings.rti_hessian_period);
        let mut qp_iterations = 0;
        let (status, step) = match self.solve_qp(&mut qp_iterations, true) {
            Ok((sigma_qp, _)) => {
                let step = self.step_length();
                std::mem::swap(&mut self.xs, &mut self.trial_x);
                std::mem::swap(&mut self.us, &mut self.trial_u);
                self.sigma = sigma_qp;
                (Ocp1Status::MaxIterations, step)
            }
            Err(status) => (Ocp1Status::QpFailed(status), 0.0),
        };
        Ocp1Report {
            defect,
            ..self.report_without_defect(status, 1, qp_iterations, step)
        }
    }

    /// `f` with the Riccati solver at [`Ocp1Settings::rti_qp_tolerance`] (RTI's QP and its
    /// K₀), then back at the SQP's [`QP_TOLERANCE`] (Clarabel, the backup, keeps that).
    pub(super) fn at_rti_tolerance<R>(&mut self, f: impl FnOnce(&mut Self) -> R) -> R {
        let set = |s: &mut Self, tolerance: f64| {
            s.engine
                .set_riccati_settings(riccati_settings(tolerance, s.settings.vectors));
        };
        set(self, self.settings.rti_qp_tolerance);
        let answer = f(self);
        set(self, QP_TOLERANCE);
        answer
    }
}
