//! Time-triggered MPC (Algorithm 1 with computation delay): OCP 1 is solved from the state
//! sampled at t_k, and its answer becomes available m samples later, at t_k + mδ, when the
//! next solve starts from the state sampled then. Until an answer arrives the previous input
//! is held; the answer's first input is then applied (late) and held for m samples.

use crate::model::DynamicsModel;
use nalgebra::SVector;

use super::ideal::Ideal;
use super::{Action, Controller, Failure, PlanView, Retarget, RetargetError, SLACK_USED};
use crate::ocp::Ocp1Settings;
use crate::qp::{DynamicLayout, Ocp2Layout, model_structure};
use crate::settings::{SetupError, TimeTriggeredSettings};
use crate::task::Task;

/// The answer of a solve in flight, applied when it is due.
#[derive(Debug, Clone, Copy)]
struct PendingAnswer<const NU: usize> {
    /// The first input of the plan.
    u: SVector<f64, NU>,
    /// Wall time of the solve \[s\].
    time: f64,
    /// The terminal slack was used.
    slack_used: bool,
    /// Why the solve failed, if it did (the held input stays).
    failure: Option<Failure>,
}

/// OCP 1 with its answer m samples late.
pub struct TimeTriggered<M, L, const NX: usize, const NU: usize, const NPOS: usize> {
    inner: Ideal<M, L, NX, NU, NPOS>,
    delay: usize,
    held: SVector<f64, NU>,
    pending: Option<PendingAnswer<NU>>,
}

/// The time-triggered controller on a run-time layout: the type
/// [`TimeTriggered::for_model`] builds.
pub type TimeTriggeredController<M, const NX: usize, const NU: usize, const NPOS: usize> =
    TimeTriggered<M, DynamicLayout<NX, NU>, NX, NU, NPOS>;

impl<M, const NX: usize, const NU: usize, const NPOS: usize>
    TimeTriggeredController<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// The time-triggered controller of model `M` for `task`, on a layout of the model's
    /// standard structure ([`model_structure`](crate::qp::model_structure)).
    ///
    /// # Errors
    /// Settings out of range, or a structure the layout cannot hold.
    pub fn for_model(
        task: Task<NX, NU, NPOS>,
        settings: TimeTriggeredSettings,
    ) -> Result<Self, SetupError> {
        settings.validate()?;
        let structure = model_structure::<M, NX, NU, NPOS>(settings.horizon);
        TimeTriggered::new(
            DynamicLayout::new(structure)?,
            task,
            settings.ocp1,
            settings.delay,
        )
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> TimeTriggered<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// A time-triggered controller whose answers arrive `delay` (= m ≥ 1) samples late.
    ///
    /// # Errors
    /// `delay` = 0 or SQP settings out of range, or a layout that does not fit OCP 1.
    pub fn new(
        layout: L,
        task: Task<NX, NU, NPOS>,
        settings: Ocp1Settings,
        delay: usize,
    ) -> Result<Self, SetupError> {
        crate::settings::check_at_least_one("delay", delay)?;
        Ok(TimeTriggered {
            inner: Ideal::new(layout, task, settings)?,
            delay,
            held: SVector::zeros(),
            pending: None,
        })
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Retarget<NX, NU, NPOS>
    for TimeTriggered<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    type Model = M;

    fn task(&self) -> &Task<NX, NU, NPOS> {
        self.inner.task()
    }

    /// The next solve plans for `task` (one in flight keeps the task it started with).
    fn set_task(&mut self, task: Task<NX, NU, NPOS>) -> Result<(), RetargetError> {
        self.inner.set_task(task)
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Controller<NX, NU>
    for TimeTriggered<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    fn name(&self) -> &'static str {
        "time-triggered"
    }

    fn inject_solve_failure(&mut self) {
        self.inner.inject_solve_failure();
    }

    fn plan_view(&self) -> Option<PlanView<'_, NX>> {
        // The plan being computed (its first input arrives m samples after its stage 0).
        self.inner.plan_view()
    }

    fn step(&mut self, k: usize, t: f64, x: &SVector<f64, NX>) -> Action<NU> {
        let mut action = Action {
            u: self.held,
            solve_time: None,
            preparation_time: None,
            slack_used: false,
            failure: None,
        };
        if k.is_multiple_of(self.delay) {
            // The answer of the solve started m samples ago arrives now.
            if let Some(p) = self.pending.take() {
                if p.failure.is_none() {
                    self.held = p.u;
                }
                action = Action {
                    u: self.held,
                    solve_time: Some(p.time),
                    preparation_time: None,
                    slack_used: p.slack_used,
                    failure: p.failure,
                };
            }
            // A new solve starts from the state sampled now; its answer is due at k + m.
            let (failure, time, sigma) = self.inner.plan(t, x);
            self.pending = Some(PendingAnswer {
                // (Clamped to the input box as the ideal controller's: an interior-point
                // answer may sit past a bound by rounding.)
                u: self.inner.applied_input(),
                time,
                slack_used: failure.is_none() && sigma > SLACK_USED,
                failure,
            });
        }
        action
    }
}
