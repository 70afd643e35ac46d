//! The ideal controller: OCP 1 (Eq. 9–10) solved to convergence from the sampled state and
//! applied at the same sample, as if computation took no time (the paper's "optimal").

use std::time::Instant;

use crate::model::DynamicsModel;
use nalgebra::{SMatrix, SVector};

use super::{
    Action, Controller, Failure, PlanView, Retarget, RetargetError, SLACK_USED, ocp1_failure,
};
use crate::ocp::{Ocp1Settings, Ocp1Solver};
use crate::qp::{DynamicLayout, Ocp2Layout};
use crate::settings::{IdealSettings, SetupError};
use crate::task::Task;

/// OCP 1 at every sample, no delay.
pub struct Ideal<M, L, const NX: usize, const NU: usize, const NPOS: usize> {
    ocp: Ocp1Solver<M, L, NX, NU, NPOS>,
    task: Task<NX, NU, NPOS>,
    started: bool,
    /// Gain of the stabilised first guess tried when the cold start fails.
    retry_gain: SMatrix<f64, NU, NX>,
    /// Fault injection: the next solve fails.
    fail_next: bool,
    /// One QP per sample after the first ([`super::rti`]) instead of an SQP to convergence.
    one_step: bool,
    /// RTI: the sample the preparation phase ran for ([`Controller::prepare`]).
    prepared: Option<usize>,
    /// RTI: the wall time of the last preparation phase, until the step it was for
    /// reports it ([`Action::preparation_time`]).
    preparation_time: Option<f64>,
    /// The first plan made before the clock started ([`Controller::first_plan`]), for
    /// the first sample: its failure and σ.
    first: Option<(Option<Failure>, f64)>,
    /// Sample of the last plan's stage 0.
    planned_at: usize,
}

/// The ideal controller on a run-time layout: the type [`Ideal::for_model`] builds.
pub type IdealController<M, const NX: usize, const NU: usize, const NPOS: usize> =
    Ideal<M, DynamicLayout<NX, NU>, NX, NU, NPOS>;

impl<M, const NX: usize, const NU: usize, const NPOS: usize> IdealController<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// The ideal controller of model `M` for `task`, on a layout of the model's standard
    /// structure ([`ModelOps::ocp_structure`](crate::model::ModelOps::ocp_structure)).
    ///
    /// # Errors
    /// Settings out of range, or a structure the layout cannot hold.
    pub fn for_model(
        task: Task<NX, NU, NPOS>,
        settings: IdealSettings,
    ) -> Result<Self, SetupError> {
        settings.validate()?;
        let structure = M::ocp_structure(settings.horizon);
        Ideal::new(DynamicLayout::new(structure)?, task, settings.ocp1)
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Ideal<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// An ideal controller for `task` using `layout` (initial equality, nominal inputs).
    ///
    /// # Errors
    /// SQP settings out of range, or a layout that does not fit OCP 1.
    pub fn new(
        layout: L,
        task: Task<NX, NU, NPOS>,
        settings: Ocp1Settings,
    ) -> Result<Self, SetupError> {
        settings.validate()?;
        let mut ocp = Ocp1Solver::new(layout, settings)?;
        M::base_data(&mut ocp.data);
        Ok(Ideal {
            ocp,
            retry_gain: M::first_guess_gain(&task, settings.dt, settings.substeps),
            task,
            started: false,
            fail_next: false,
            one_step: false,
            prepared: None,
            preparation_time: None,
            first: None,
            planned_at: 0,
        })
    }

    /// The real-time-iteration variant ([`super::rti`]): after the first sample, one QP per
    /// sample along the shifted plan; named `rti`.
    #[must_use]
    pub fn real_time_iteration(mut self) -> Self {
        self.one_step = true;
        self
    }

    /// OCP 1's QPs that the Riccati solver did not converge on and Clarabel answered.
    pub fn backup_solves(&self) -> usize {
        self.ocp.backup_solves()
    }

    /// OCP 1's solver, for its counters (corrections, watchdogs, Hessian fallbacks).
    pub fn ocp1(&self) -> &Ocp1Solver<M, L, NX, NU, NPOS> {
        &self.ocp
    }

    /// Solves OCP 1 from `x` at time `t`; the plan is then in the solver. Returns why it
    /// failed (if it did), the wall time and σ. The first solve is
    /// [`Ocp1Solver::solve_cold`].
    pub(crate) fn plan(&mut self, t: f64, x: &SVector<f64, NX>) -> (Option<Failure>, f64, f64) {
        let sample = (t / M::SAMPLE_PERIOD).round() as usize;
        let cold = !self.started;
        if cold || !self.one_step {
            self.ocp.set_reference(&self.task, t);
            self.ocp.data.x_hat = *x;
            if !cold {
                self.ocp.shift(1);
            }
        } else if self.prepared.take() != Some(sample) {
            // RTI's preparation phase, when the loop did not run it after the last input
            // (the clock of the feedback phase starts after it either way); for a sample
            // other than the next, the feedback solves its QP from the state itself.
            if sample == self.planned_at + 1 {
                self.prepare();
                self.prepared = None;
            } else {
                self.ocp.set_reference(&self.task, t);
                self.ocp.rti_forget_gain();
                self.preparation_time = None;
            }
        }
        self.planned_at = sample;
        self.started = true;
        let start = Instant::now();
        if std::mem::take(&mut self.fail_next) {
            // Injected failure: no solve; the shifted previous plan (at the start, the
            // zero-input rollout) stands.
            if cold {
                self.ocp.cold_start();
            }
            return (Some(Failure::Injected), start.elapsed().as_secs_f64(), 0.0);
        }
        // (`solve_cold` makes its own first guesses.)
        let report = if cold {
            self.ocp.solve_cold(&self.retry_gain)
        } else if self.one_step {
            self.ocp.rti_feedback(x)
        } else {
            self.ocp.solve()
        };
        let failure = ocp1_failure(report.status);
        (failure, start.elapsed().as_secs_f64(), self.ocp.slack())
    }

    /// The plan's first input in the input box: an interior-point answer may sit past a
    /// bound by rounding (6e-13 on the arm's track task); the plant is given it clamped.
    pub(crate) fn applied_input(&self) -> SVector<f64, NU> {
        let u = self.plan_inputs()[0];
        M::clamp_input(&u)
    }

    /// The current plan's inputs.
    pub(crate) fn plan_inputs(&self) -> &[SVector<f64, NU>] {
        self.ocp.inputs()
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Retarget<NX, NU, NPOS>
    for Ideal<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    type Model = M;

    fn task(&self) -> &Task<NX, NU, NPOS> {
        &self.task
    }

    /// The next solve plans for `task`: OCP 1's references, its equilibrium input and the
    /// stabilised first guess follow it. RTI's preparation made for the next sample under
    /// the old task is kept as its linearisation, but its QP is solved again from the
    /// measured state with the new references (the gain of the old one is dropped).
    fn set_task(&mut self, task: Task<NX, NU, NPOS>) -> Result<(), RetargetError> {
        let (dt, substeps) = (self.ocp.settings().dt, self.ocp.settings().substeps);
        self.retry_gain = M::first_guess_gain(&task, dt, substeps);
        self.task = task;
        if let Some(sample) = self.prepared {
            self.ocp
                .set_reference(&self.task, sample as f64 * M::SAMPLE_PERIOD);
            self.ocp.rti_forget_gain();
        }
        Ok(())
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Controller<NX, NU>
    for Ideal<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    fn name(&self) -> &'static str {
        if self.one_step { "rti" } else { "ideal" }
    }

    fn inject_solve_failure(&mut self) {
        self.fail_next = true;
    }

    fn plan_view(&self) -> Option<PlanView<'_, NX>> {
        self.started.then(|| PlanView {
            start: self.planned_at,
            x: self.ocp.states(),
        })
    }

    fn prepare(&mut self) {
        if self.one_step && self.started && self.prepared.is_none() {
            let next = self.planned_at + 1;
            self.ocp
                .set_reference(&self.task, next as f64 * M::SAMPLE_PERIOD);
            let start = Instant::now();
            self.ocp.rti_prepare();
            self.preparation_time = Some(start.elapsed().as_secs_f64());
            self.prepared = Some(next);
        }
    }

    fn first_plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Option<Failure> {
        if self.started {
            return None;
        }
        let (failure, _, sigma) = self.plan(t, x);
        self.first = Some((failure, sigma));
        failure
    }

    fn step(&mut self, _k: usize, t: f64, x: &SVector<f64, NX>) -> Action<NU> {
        if let Some((failure, sigma)) = self.first.take() {
            // The first plan, made before the clock started from this very state: not a
            // solve of the loop's, only its failure is recorded.
            return Action {
                u: self.applied_input(),
                solve_time: None,
                preparation_time: None,
                slack_used: failure.is_none() && sigma > SLACK_USED,
                failure,
            };
        }
        let (failure, time, sigma) = self.plan(t, x);
        // Fallback on a failed solve: the shifted previous plan's first input (at the start:
        // the first input of the last first guess tried).
        Action {
            u: self.applied_input(),
            solve_time: Some(time),
            // The preparation for this sample, by the loop after the last input or by
            // `plan` itself (none when the feedback solved its QP from the state).
            preparation_time: self.preparation_time.take(),
            slack_used: failure.is_none() && sigma > SLACK_USED,
            failure,
        }
    }
}
