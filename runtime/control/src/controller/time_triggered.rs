//! Time-triggered MPC (Algorithm 1 with computation delay): OCP 1 is solved from the state
//! sampled at t_k, and its answer becomes available m samples later, at t_k + mδ, when the
//! next solve starts from the state sampled then. Until an answer arrives the previous input
//! is held; the answer's first input is then applied (late) and held for m samples.
//!
//! The switching is Algorithm 2's (`Switch`, the one the smooth controller runs): a job
//! ([`TtJob`]: the sampled state and its time) goes to the solver at a switch sample and its
//! answer is taken over at the due sample. [`Controller::step`] solves it on the same
//! thread; the real-time scheduler, through [`SolvesAhead`], on its worker thread, so the
//! loop never waits on OCP 1.

use crate::model::DynamicsModel;
use nalgebra::SVector;

use super::ahead::{AheadJob, AheadSolver, SolvesAhead};
use super::ideal::Ideal;
use super::smooth::{SolveOutcome, Switch};
use super::{Action, Controller, Failure, PlanView, Retarget, RetargetError, SLACK_USED};
use crate::ocp::Ocp1Settings;
use crate::qp::{DynamicLayout, Ocp2Layout};
use crate::settings::{SetupError, TimeTriggeredSettings};
use crate::task::Task;

/// One OCP 1 job of the time-triggered controller: the state sampled at `t` (the request)
/// and the plan's first input with its outcome (the answer), preallocated once and moved
/// between the loop and the solver.
#[derive(Debug, Clone, PartialEq)]
pub struct TtJob<const NX: usize, const NU: usize, const NPOS: usize> {
    /// A new task for the solver (set by [`Retarget::set_task`] while the solver is on the
    /// worker thread; taken by the solve).
    pub retask: Option<Box<Task<NX, NU, NPOS>>>,
    /// Fault injection: this solve fails.
    pub inject_failure: bool,
    /// Sample the answer is for (m after the request).
    pub due: usize,
    /// Time of the sampled state \[s\].
    pub t: f64,
    /// The sampled state OCP 1 starts from.
    pub x: SVector<f64, NX>,
    /// The plan's first input, in the input box.
    pub u: SVector<f64, NU>,
    /// The plan's states (stage 0 at the request's sample).
    pub plan: Vec<SVector<f64, NX>>,
    /// How the solve went.
    pub outcome: SolveOutcome,
}

impl<const NX: usize, const NU: usize, const NPOS: usize> AheadJob for TtJob<NX, NU, NPOS> {
    fn new(n: usize) -> Self {
        TtJob {
            retask: None,
            inject_failure: false,
            due: 0,
            t: 0.0,
            x: SVector::zeros(),
            u: SVector::zeros(),
            plan: vec![SVector::zeros(); n + 1],
            outcome: SolveOutcome::default(),
        }
    }
    fn due(&self) -> usize {
        self.due
    }
    fn outcome(&self) -> &SolveOutcome {
        &self.outcome
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> AheadSolver<TtJob<NX, NU, NPOS>>
    for Ideal<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// OCP 1 from the job's state (its new task first, if it brings one).
    fn solve(&mut self, job: &mut TtJob<NX, NU, NPOS>) {
        if let Some(task) = job.retask.take() {
            // (Ideal::set_task refuses nothing.)
            let _ = self.set_task(*task);
        }
        if std::mem::take(&mut job.inject_failure) {
            self.inject_solve_failure();
        }
        let (failure, time, sigma) = self.plan(job.t, &job.x);
        // (Clamped to the input box as the ideal controller's: an interior-point answer
        // may sit past a bound by rounding.)
        job.u = self.applied_input();
        let states = self.ocp1().states();
        let n = states.len().min(job.plan.len());
        job.plan[..n].copy_from_slice(&states[..n]);
        job.outcome = SolveOutcome {
            time,
            slack_used: failure.is_none() && sigma > SLACK_USED,
            failure,
            capped: false,
        };
    }
}

/// OCP 1 with its answer m samples late.
pub struct TimeTriggered<M, L, const NX: usize, const NU: usize, const NPOS: usize> {
    /// OCP 1's solver (moved to the scheduler's worker thread by [`SolvesAhead::take_solver`]).
    inner: Option<Ideal<M, L, NX, NU, NPOS>>,
    /// The task followed (the solver's, or the one sent to it with the next job).
    task: Task<NX, NU, NPOS>,
    /// A new task for the solver on the worker thread, sent with the next job.
    retask: Option<Box<Task<NX, NU, NPOS>>>,
    /// Algorithm 2's switching with m = `delay`.
    switch: Switch<TtJob<NX, NU, NPOS>, TtJob<NX, NU, NPOS>>,
    delay: usize,
    /// The input applied until the next answer.
    held: SVector<f64, NU>,
    /// The due sample of the last answer taken over.
    adopted_due: usize,
    /// The states of the last plan taken over, stage 0 at `plan_start` (what
    /// [`Controller::plan_view`] shows while the solver is away).
    plan: Vec<SVector<f64, NX>>,
    plan_start: Option<usize>,
    /// Fault injection while the solver is away: the next job fails.
    fail_next: bool,
    /// A first plan was made or a step was taken ([`SolvesAhead::initialise`] is for the
    /// first state only).
    started: bool,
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
    /// standard structure ([`ModelOps::ocp_structure`](crate::model::ModelOps::ocp_structure)).
    ///
    /// # Errors
    /// Settings out of range, or a structure the layout cannot hold.
    pub fn for_model(
        task: Task<NX, NU, NPOS>,
        settings: TimeTriggeredSettings,
    ) -> Result<Self, SetupError> {
        settings.validate()?;
        let structure = M::ocp_structure(settings.horizon);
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
        let n = layout.layout_structure().n;
        Ok(TimeTriggered {
            inner: Some(Ideal::new(layout, task.clone(), settings)?),
            task,
            retask: None,
            switch: Switch::new(n),
            delay,
            held: SVector::zeros(),
            adopted_due: 0,
            plan: vec![SVector::zeros(); n + 1],
            plan_start: None,
            fail_next: false,
            started: false,
        })
    }

    /// The plan's horizon N.
    fn horizon(&self) -> usize {
        self.plan.len() - 1
    }

    /// Fills `job` for the answer due at `due` from the state `x` sampled at `k`.
    fn prepare(
        &mut self,
        k: usize,
        due: usize,
        x: &SVector<f64, NX>,
        job: &mut TtJob<NX, NU, NPOS>,
    ) {
        job.due = due;
        job.t = k as f64 * M::SAMPLE_PERIOD;
        job.x = *x;
        if self.retask.is_some() {
            job.retask = self.retask.take();
        }
        job.inject_failure = std::mem::take(&mut self.fail_next);
    }

    /// The first plan before the clock starts ([`SolvesAhead::initialise`]).
    fn first(&mut self, k: usize, t: f64, x: &SVector<f64, NX>) -> Option<(Option<Failure>, f64)> {
        if self.started {
            return None;
        }
        let inner = self.inner.as_mut()?;
        self.started = true;
        let (failure, time, _) = inner.plan(t, x);
        if failure.is_none() {
            self.held = inner.applied_input();
        }
        self.adopted_due = k;
        Some((failure, time))
    }

    /// Takes over a solved job's input (the held input stays when it failed); whether it
    /// was taken.
    fn adopt(&mut self, job: &TtJob<NX, NU, NPOS>) -> bool {
        self.adopted_due = job.due;
        if job.outcome.failure.is_some() {
            return false;
        }
        self.held = job.u;
        self.plan.copy_from_slice(&job.plan);
        self.plan_start = Some(job.due - self.delay);
        true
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
        &self.task
    }

    /// The next solve plans for `task` (one in flight keeps the task it started with); while
    /// the solver is on the scheduler's worker thread the task travels with the next job
    /// ([`TtJob::retask`]).
    fn set_task(&mut self, task: Task<NX, NU, NPOS>) -> Result<(), RetargetError> {
        match &mut self.inner {
            Some(inner) => inner.set_task(task.clone())?,
            None => self.retask = Some(Box::new(task.clone())),
        }
        self.task = task;
        Ok(())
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
        match &mut self.inner {
            Some(inner) => inner.inject_solve_failure(),
            None => self.fail_next = true,
        }
    }

    fn plan_view(&self) -> Option<PlanView<'_, NX>> {
        match &self.inner {
            // The plan being computed (its first input arrives m samples after its stage 0).
            Some(inner) => inner.plan_view(),
            // The last plan taken over from the worker thread.
            None => self.plan_start.map(|start| PlanView {
                start,
                x: &self.plan,
            }),
        }
    }

    /// The first plan before a real-time loop's clock starts ([`SolvesAhead::initialise`]).
    fn first_plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Option<Failure> {
        self.first(0, t, x).and_then(|(failure, _)| failure)
    }

    fn step(&mut self, k: usize, _t: f64, x: &SVector<f64, NX>) -> Action<NU> {
        self.started = true;
        let mut action = Action::input(self.held);
        // The answer of the solve started m samples ago arrives now (on failure the held
        // input stays) ...
        if let Some(job) = self.switch.due(k, |j| j.due) {
            self.adopt(&job);
            action = Action {
                u: self.held,
                solve_time: Some(job.outcome.time),
                preparation_time: None,
                slack_used: job.outcome.slack_used,
                failure: job.outcome.failure,
            };
            self.switch.recycle(job);
        }
        // ... and a new solve starts from the state sampled now; its answer is due at k + m.
        if let Some(mut inner) = self.inner.take() {
            if let Some((mut job, due)) = self.switch.request(k, self.delay) {
                self.prepare(k, due, x, &mut job);
                inner.solve(&mut job);
                self.switch.answer(job);
            }
            self.inner = Some(inner);
        }
        action
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> SolvesAhead<NX, NU, NPOS>
    for TimeTriggered<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU> + Send,
{
    type Job = TtJob<NX, NU, NPOS>;
    type Solver = Ideal<M, L, NX, NU, NPOS>;

    fn budget(&self) -> usize {
        self.delay
    }
    fn horizon(&self) -> usize {
        TimeTriggered::horizon(self)
    }
    fn take_solver(&mut self) -> Option<Self::Solver> {
        self.inner.take()
    }
    /// The first plan, by OCP 1 from the first state before the clock starts (once, while
    /// the solver is here): its first input is held from sample `k` until the first
    /// answer solved ahead is due, m samples on.
    fn initialise(
        &mut self,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> Option<(Option<Failure>, f64)> {
        self.first(k, t, x)
    }
    fn prepare_job(&mut self, k: usize, due: usize, x: &SVector<f64, NX>, job: &mut Self::Job) {
        self.prepare(k, due, x, job);
    }
    fn adopt_job(&mut self, job: &mut Self::Job) -> bool {
        self.adopt(job)
    }
    fn control(&self, _k: usize, _x: &SVector<f64, NX>) -> SVector<f64, NU> {
        self.held
    }
    /// The model's safe input: the time-triggered controller has no feedback law to hold a
    /// state with, and a stale input held past its m samples is no safer.
    fn hold(
        &self,
        _k: usize,
        _x: &SVector<f64, NX>,
        _hold: &mut Option<SVector<f64, NX>>,
    ) -> SVector<f64, NU> {
        SVector::from(M::SAFE_INPUT)
    }
    /// The held input is the answer for m samples from its due sample.
    fn plan_used_up(&self, k: usize) -> bool {
        k >= self.adopted_due + self.delay
    }
}
