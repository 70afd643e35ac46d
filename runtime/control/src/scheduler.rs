//! The real-time ahead-solve scheduler (Algorithm 2 on a wall clock).
//!
//! The control loop runs at the wall period δ / `time_scale`; OCP 2 runs on a worker thread
//! that owns the [`crate::controller::smooth::Planner`]. At each sample the loop reads the state from an [`RtPlant`],
//! applies the stored plan with tube feedback at once (u = v* + K(x − x*), Eq. 30), and at a
//! switch sample hands the worker one preallocated [`Job`] (x̂, r_m, the plan) over a bounded
//! channel; the worker solves and hands the job back. No lock is held across a solve and
//! nothing is allocated per sample (the job travels; the channels are bounded arrays).
//!
//! **Deadline fallback.** A plan not back at its due sample is a *miss* (and another one at
//! each further m samples it stays away): the previous plan goes on, shifted, with feedback
//! (feasible by the tube), and the late plan is adopted, shifted, when it arrives; a failed
//! solve is handled the same way (a fallback, counted towards safe mode). After
//! [`SchedulerSettings::max_misses`] consecutive misses the loop enters **safe mode**:
//! level 1, tube feedback to hold the plan state where safe mode began,
//! u = sat(K(x − x_hold)); level 2, from 2 × `max_misses` consecutive misses or when the
//! plan is used up, the model's safe input (`safe_input` of model.yaml; zero joint velocity
//! for the velocity-driven arms). A fresh plan ends safe mode.
//!
//! **The link.** A measured state that is not finite or lies outside the state box by more
//! than [`SchedulerSettings::state_tolerance`] of the box's width is refused (counted in
//! `bad_states`) and, like a lost one, replaced by the model's prediction. After
//! [`SchedulerSettings::max_lost`] lost or refused states in a row the loop applies the safe
//! input (counted in `link_safe_samples`) until a good state comes; after
//! [`SchedulerSettings::max_silence`] in a row it stops with [`PlantIoError::Silent`]. Every
//! input is checked before it is sent: clamped to the box, the safe input in place of a
//! non-finite one (both counted). Nothing in the loop panics: plant errors end the run with
//! an error ([`Aborted`], which carries what the run recorded).
//!
//! **In-loop controllers.** [`run_direct`] runs a controller that solves between state and
//! input (the real-time iteration, the ideal controller) on the same clock, link checks and
//! records: the feedback phase before the input is sent, [`Controller::prepare`] (RTI's
//! preparation phase) after it; a sample whose work runs past the next sample's start is a
//! deadline miss, and `max_misses` of them (or failed solves) in a row send the safe input.

use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::time::{Duration, Instant};

use crate::model::DynamicsModel;
use nalgebra::SVector;

use crate::closed_loop::{self, LoopSide, NewTask, Tasks};
use crate::controller::Action;
use crate::controller::Controller;
use crate::controller::Failure;
use crate::controller::ahead::{AheadJob, AheadSolver, SolvesAhead};
use crate::controller::registry::AnyController;
use crate::controller::retarget::{FixedTask, Retarget, TaskSource, take_new_task};
use crate::controller::smooth::{Job, Switch};
use crate::plant::{Plant, PlantError};
use crate::predict::StatePredictor;
use crate::record::{Recorder, Run, SolveTimes, quantile};
use crate::task::Task;

mod ahead;
mod in_loop;
mod loop_state;
use ahead::loop_on;
use in_loop::direct;

/// Why a real-time plant could not be read or written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantIoError {
    /// The state of sample `k` did not arrive in time (the loop goes on with the model's
    /// prediction and counts it).
    #[error("state of sample {k} lost")]
    Lost {
        /// The sample.
        k: usize,
    },
    /// The plant's state is not finite.
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// The transport failed.
    #[error("plant transport: {0}")]
    Io(String),
    /// The peer answered with something else than the protocol allows.
    #[error("plant protocol: {0}")]
    Protocol(String),
    /// No valid state for `samples` samples in a row: the plant is gone, or what it sends
    /// cannot be the robot's state.
    #[error(
        "no valid state from the plant for {samples} samples in a row (samples {since}..={k}; {lost} lost, {refused} refused as not finite or outside the state box): the link is lost; the safe input was applied from sample {safe_from}"
    )]
    Silent {
        /// Consecutive lost or refused states.
        samples: usize,
        /// Of them, lost (not there in time).
        lost: usize,
        /// Of them, refused (not finite, or outside the box by more than the tolerance).
        refused: usize,
        /// The first of them.
        since: usize,
        /// The last.
        k: usize,
        /// Where the safe input began.
        safe_from: usize,
    },
}

/// A real-time run that ended with an error, with what it recorded up to then.
#[derive(Debug, thiserror::Error)]
#[error("{error}")]
pub struct Aborted<const NX: usize, const NU: usize, const NPOS: usize> {
    /// What ended it.
    pub error: PlantIoError,
    /// The samples recorded, its summary with `status` `error` and the message.
    pub run: Box<Run<NX, NU, NPOS>>,
    /// Their timing.
    pub timing: Timing,
}

/// A plant the real-time loop drives: the simulator stepped in real time, a UDP peer, or a
/// robot driver.
pub trait RtPlant<const NX: usize, const NU: usize> {
    /// The state at sample `k` (may block up to the plant's own timeout).
    ///
    /// # Errors
    /// [`PlantIoError::Lost`] when it did not arrive in time; others end the run.
    fn read(&mut self, k: usize) -> Result<SVector<f64, NX>, PlantIoError>;
    /// Applies `u` over [t_k, t_{k+1}).
    ///
    /// # Errors
    /// [`PlantIoError`] when the plant cannot take it.
    fn apply(&mut self, k: usize, u: &SVector<f64, NU>) -> Result<(), PlantIoError>;
    /// What the link counted so far (lost, late, duplicate and refused states).
    fn link(&self) -> LinkStats {
        LinkStats::default()
    }
    /// What the loop did at a sample, once its input is sent (a link that publishes it to
    /// tools: a ROS 2 node's plan, predicted set and diagnostics). It must not block: the
    /// next sample waits for it.
    fn report(&mut self, report: &SampleReport<'_, NX, NU>) {
        let _ = report;
    }
}

/// What [`RtPlant::report`] is told after each sample's input is sent.
#[derive(Debug, Clone, Copy)]
pub struct SampleReport<'a, const NX: usize, const NU: usize> {
    /// The sample.
    pub k: usize,
    /// Its state (measured, or the prediction of a lost one).
    pub x: &'a SVector<f64, NX>,
    /// The input sent.
    pub u: &'a SVector<f64, NU>,
    /// The solve that ended at this sample failed (its fallback ran).
    pub failed: bool,
    /// The wall time of the solve that ended at this sample \[s\], if one did.
    pub solve_time: Option<f64>,
    /// The controller's plan now, when it has one.
    pub plan: Option<crate::controller::PlanView<'a, NX>>,
    /// The set the controller predicts a coming sample's state in, when it predicts one.
    pub prediction: Option<crate::controller::Prediction<NX>>,
    /// The loop's counts so far (misses, safe mode, lost and refused states).
    pub stats: &'a RealtimeStats,
    /// The controller's robust guarantee, when it has one.
    pub guarantee: Option<crate::controller::Guarantee>,
}

pub use crate::record::LinkStats;

/// The simulator of [`crate::plant`] as a real-time plant: each `apply` integrates one
/// sample period of model time.
pub struct SimPlant<M, const NX: usize, const NU: usize, const NPOS: usize> {
    /// The simulated plant.
    pub plant: Plant<M, NX, NU, NPOS>,
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> RtPlant<NX, NU>
    for SimPlant<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    fn read(&mut self, _k: usize) -> Result<SVector<f64, NX>, PlantIoError> {
        Ok(*self.plant.state())
    }
    fn apply(&mut self, _k: usize, u: &SVector<f64, NU>) -> Result<(), PlantIoError> {
        self.plant.step(u, M::SAMPLE_PERIOD)?;
        Ok(())
    }
}

/// An artificial delay added to some solves (fault injection).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveDelay {
    /// Extra wall time before the solve.
    pub delay: Duration,
    /// Every `every`-th job (1-based: jobs every, 2·every, …) is delayed.
    pub every: usize,
}

/// Settings of the real-time loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchedulerSettings {
    /// Model time per wall time: 10 runs a 0.1 s loop every 10 ms.
    pub time_scale: f64,
    /// Consecutive misses that enter safe mode.
    pub max_misses: usize,
    /// Consecutive lost or refused states that apply the safe input.
    pub max_lost: usize,
    /// Consecutive lost or refused states that end the run with [`PlantIoError::Silent`]
    /// (more than `max_lost`).
    pub max_silence: usize,
    /// A measured state outside the state box by more than this fraction of the box's width
    /// (per state; only finiteness where the box is unbounded) is refused.
    pub state_tolerance: f64,
    /// Fault injection.
    pub solve_delay: Option<SolveDelay>,
    /// The plant sets the pace (a ROS 2 node answering each state message): the loop does
    /// not wait on its own clock, each state read is a sample (the plant's read blocks up
    /// to its timeout), and a sample's due time, from which latency and slack count, is
    /// when its state arrived. Overruns are not counted (there is no clock to overrun).
    pub paced_by_plant: bool,
    /// Some(N): log each sample's plan (up to N + 1 states) and predicted set into
    /// [`Run::log`] (for a recording, `--mcap`; preallocated, a copy of the plan's states
    /// per sample).
    pub log_horizon: Option<usize>,
}

impl SchedulerSettings {
    /// The wall time of a sample of `dt` seconds of model time.
    pub fn wall_period(&self, dt: f64) -> Duration {
        Duration::from_secs_f64(dt / self.time_scale.max(1e-9))
    }

    /// Checks every field's range: a positive finite time scale, at least one miss before
    /// safe mode, an injected delay of finite length hitting every n ≥ 1 solves.
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), crate::settings::SettingsError> {
        crate::settings::check_positive("time_scale", self.time_scale)?;
        crate::settings::check_at_least_one("max_misses", self.max_misses)?;
        crate::settings::check_at_least_one("max_lost", self.max_lost)?;
        if self.max_silence <= self.max_lost {
            return Err(crate::settings::invalid(
                "max_silence",
                self.max_silence,
                "must be more than max_lost",
            ));
        }
        crate::settings::check_positive("state_tolerance", self.state_tolerance)?;
        if let Some(d) = self.solve_delay {
            crate::settings::check_at_least_one("inject_every", d.every)?;
        }
        Ok(())
    }
}

impl Default for SchedulerSettings {
    fn default() -> Self {
        SchedulerSettings {
            time_scale: 1.0,
            max_misses: 3,
            max_lost: 3,
            max_silence: 10,
            state_tolerance: crate::predict::STATE_TOLERANCE,
            solve_delay: None,
            paced_by_plant: false,
            log_horizon: None,
        }
    }
}

pub use crate::record::RealtimeStats;

/// Per-sample timing of a real-time run (for `latency.csv` and the histogram).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Timing {
    /// Sample → input applied \[s\], per sample.
    pub latency: Vec<f64>,
    /// (due sample, due − finish \[s\]) per solve.
    pub solve_slack: Vec<(usize, f64)>,
}

fn stats(mut v: Vec<f64>) -> SolveTimes {
    v.sort_by(f64::total_cmp);
    SolveTimes {
        median: quantile(&v, 0.5),
        p99: quantile(&v, 0.99),
        max: v.last().copied().unwrap_or(0.0),
    }
}

/// What the worker thread sends back: the job and when it finished.
struct Done<J> {
    job: J,
    finished: Instant,
    wall: f64,
}

/// The loop's clock: sample k is due at t0 + k·period, or, paced by the plant
/// ([`SchedulerSettings::paced_by_plant`]), when its state arrived (a sample not yet come:
/// one period after the last that did).
struct WallClock {
    t0: Instant,
    period: Duration,
    /// Paced by the plant: the arrival of each sample's state (preallocated).
    arrivals: Option<Vec<Instant>>,
}

impl WallClock {
    /// A clock whose sample 0 is due 1 ms from now (of a run of `samples`, paced by the
    /// plant when `settings` say so).
    fn start(period: Duration, samples: usize, settings: &SchedulerSettings) -> Self {
        WallClock {
            t0: Instant::now() + Duration::from_millis(1),
            period,
            arrivals: settings
                .paced_by_plant
                .then(|| Vec::with_capacity(samples + 1)),
        }
    }

    /// When sample `k` is due.
    fn due(&self, k: usize) -> Instant {
        match &self.arrivals {
            Some(a) if k < a.len() => a[k],
            Some(a) if !a.is_empty() => a[a.len() - 1] + self.period * (k + 1 - a.len()) as u32,
            _ => self.t0 + self.period * k as u32,
        }
    }

    /// Waits for sample `k`; counts an overrun when it is already a period late. Paced by
    /// the plant, it does not wait (the plant's read does).
    fn wait_for(&self, k: usize, stats: &mut RealtimeStats) {
        if self.arrivals.is_some() {
            return;
        }
        let scheduled = self.due(k);
        wait_until(scheduled);
        if Instant::now() > scheduled + self.period {
            stats.overruns += 1;
        }
    }

    /// Sample `k`'s state is read (paced by the plant: its due time is now).
    fn arrived(&mut self, k: usize) {
        if let Some(a) = &mut self.arrivals
            && a.len() == k
            && a.len() < a.capacity()
        {
            a.push(Instant::now());
        }
    }
}

/// Sleeps, then spins, until `t`.
fn wait_until(t: Instant) {
    loop {
        let now = Instant::now();
        if now >= t {
            return;
        }
        let left = t - now;
        if left > Duration::from_micros(300) {
            std::thread::sleep(left - Duration::from_micros(200));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// The loop side of a real-time run: the plan pipeline (spare job, job in flight, job back
/// early), the safe-mode counter and what the run records, stepped once per sample.
struct LoopState<const NX: usize, const NU: usize, const NPOS: usize, J = Job<NX, NU, NPOS>> {
    /// Algorithm 2's switching (the one the in-thread step runs too): the spare job, the
    /// deadline of the job in flight (moved on by m at each miss), the job back early.
    switch: Switch<J, Done<J>>,
    jobs_sent: usize,
    /// Consecutive misses or failed plans (safe mode past `max_misses`).
    consecutive: usize,
    /// The state safe mode level 1 holds.
    hold: Option<SVector<f64, NX>>,
    /// The last state and input, for the model's prediction of a lost state.
    predictor: StatePredictor<NX, NU>,
    /// The state of this sample (measured or predicted).
    x: SVector<f64, NX>,
    /// Consecutive lost or refused states, of them refused, and the first of them.
    lost_run: usize,
    refused_run: usize,
    lost_since: usize,
    /// Where the safe input for a lost link began (this run of losses).
    safe_from: Option<usize>,
    stats: RealtimeStats,
    timing: Timing,
    solve_walls: Vec<f64>,
}

/// The loop's recorder, logging plans when [`SchedulerSettings::log_horizon`] asks for it.
fn recorder<M, const NX: usize, const NU: usize, const NPOS: usize>(
    samples: usize,
    settings: &SchedulerSettings,
) -> Recorder<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    match settings.log_horizon {
        Some(n) => Recorder::with_log(samples, n),
        None => Recorder::new(samples),
    }
}

/// Runs a controller that solves ahead ([`SolvesAhead`]: the smooth controller) on `plant`
/// in real time for `samples` samples of the task, its solver on a worker thread.
///
/// # Errors
/// [`Aborted`] (a plant error other than a lost state, or [`PlantIoError::Silent`]), with
/// what the run recorded until then.
pub fn run<C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: C,
    plant: &mut P,
    task: &Task<NX, NU, NPOS>,
    samples: usize,
    seed: u64,
    settings: &SchedulerSettings,
) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
where
    C: SolvesAhead<NX, NU, NPOS>,
    P: RtPlant<NX, NU>,
{
    let mut fixed = FixedTask;
    run_retargeted(controller, plant, task, samples, seed, settings, &mut fixed)
}

/// [`run`] whose task may change while the loop runs: `tasks` is polled at each sample
/// before the input is computed, and a new task goes to [`Retarget::set_task`]; the smooth
/// controller designs its tube on the loop's thread and sends it to the worker with the
/// next job ([`Job::retask`]), so the next plan solved is the new goal's (counted in
/// `retargets`; a plan already in flight is still applied when due, with feedback).
///
/// # Errors
/// As [`run`].
pub fn run_retargeted<C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    mut controller: C,
    plant: &mut P,
    task: &Task<NX, NU, NPOS>,
    samples: usize,
    seed: u64,
    settings: &SchedulerSettings,
    tasks: &mut dyn TaskSource<NX, NU, NPOS>,
) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
where
    C: SolvesAhead<NX, NU, NPOS>,
    P: RtPlant<NX, NU>,
{
    let n = controller.horizon();
    let m = controller.budget();
    let mut rec = recorder::<C::Model, NX, NU, NPOS>(samples, settings);
    let mut st = LoopState::<NX, NU, NPOS, C::Job>::new(
        n,
        m,
        samples,
        period_of::<C::Model, NX, NU, NPOS>(settings),
        settings,
    );
    let mut poll = |c: &mut C, k, t, current: &mut _, counts: &mut _| {
        take_new_task(c, tasks, k, t, current, counts);
    };
    let mut tasks = Tasks::new(task, &mut poll);
    let result = loop_on(
        &mut controller,
        plant,
        &mut tasks,
        samples,
        settings,
        &mut st,
        &mut rec,
    );
    let out = closed_loop::finish(rec, &tasks, &controller, seed);
    st.finish(plant, out, result)
}

/// The wall period of model `M`'s loop.
fn period_of<M, const NX: usize, const NU: usize, const NPOS: usize>(
    settings: &SchedulerSettings,
) -> Duration
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    settings.wall_period(M::SAMPLE_PERIOD)
}

/// Runs a controller of any kind on `plant` in real time for `samples` samples, following
/// the tasks `tasks` brings: a kind that solves ahead ([`crate::controller::ControllerKind::solves_ahead`]:
/// the smooth and time-triggered controllers) with its solver on a worker thread ([`run_retargeted`]), the
/// others in the loop ([`run_direct_retargeted`]).
///
/// # Errors
/// As [`run`].
pub fn run_any<M, P, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: AnyController<M, NX, NU, NPOS>,
    plant: &mut P,
    task: &Task<NX, NU, NPOS>,
    (samples, seed): (usize, u64),
    settings: &SchedulerSettings,
    tasks: &mut dyn TaskSource<NX, NU, NPOS>,
) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
where
    M: DynamicsModel<NX, NU, NPOS> + Send,
    P: RtPlant<NX, NU>,
{
    match controller {
        AnyController::Smooth(s) => run_retargeted(*s, plant, task, samples, seed, settings, tasks),
        AnyController::TimeTriggered(c) => {
            run_retargeted(c, plant, task, samples, seed, settings, tasks)
        }
        mut c => run_direct_retargeted::<M, _, _, NX, NU, NPOS>(
            &mut c, plant, task, samples, seed, settings, tasks,
        ),
    }
}

/// Runs a controller that solves inside the loop — the real-time iteration (`rti`: one QP
/// per sample) or the ideal controller — on `plant` in real time for `samples` samples.
///
/// Before the clock starts, [`Controller::first_plan`] makes the first plan from the first
/// state. At each sample the state is read and checked (as in [`run`]),
/// [`Controller::step`] computes the input (RTI: the feedback phase alone), the input is
/// checked and sent, and then [`Controller::prepare`] runs the next sample's preparation
/// phase. The latency recorded is state → input sent; the slack of a sample is the time
/// left of its period after its step and preparation, and a sample with none left is a
/// deadline miss (the next state is read late). A failed solve applies the controller's
/// own fallback (counted); after [`SchedulerSettings::max_misses`] failed or late samples
/// in a row the model's safe input is sent (safe mode level 2) until a sample is on time
/// with a good solve; a lost link sends it as in [`run`].
///
/// # Errors
/// [`Aborted`] (a plant error other than a lost state, or [`PlantIoError::Silent`]), with
/// what the run recorded until then.
pub fn run_direct<M, C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut P,
    task: &Task<NX, NU, NPOS>,
    samples: usize,
    seed: u64,
    settings: &SchedulerSettings,
) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    P: RtPlant<NX, NU>,
{
    direct::<M, C, P, NX, NU, NPOS>(
        controller,
        plant,
        task,
        (samples, seed),
        settings,
        &mut |_, _, _, _, _| {},
    )
}

/// [`run_direct`] whose task may change while the loop runs: `tasks` is polled at each
/// sample before the controller steps, and a new task goes to [`Retarget::set_task`]
/// (counted in `retargets`).
///
/// # Errors
/// As [`run_direct`].
pub fn run_direct_retargeted<M, C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut P,
    task: &Task<NX, NU, NPOS>,
    samples: usize,
    seed: u64,
    settings: &SchedulerSettings,
    tasks: &mut dyn TaskSource<NX, NU, NPOS>,
) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU> + Retarget<NX, NU, NPOS>,
    P: RtPlant<NX, NU>,
{
    direct::<M, C, P, NX, NU, NPOS>(
        controller,
        plant,
        task,
        (samples, seed),
        settings,
        &mut |c, k, t, current, counts| take_new_task(c, tasks, k, t, current, counts),
    )
}
