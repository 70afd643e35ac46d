//! The real-time ahead-solve scheduler (Algorithm 2 on a wall clock).
//!
//! The control loop runs at the wall period δ / `time_scale`; OCP 2 runs on a worker thread
//! that owns the [`Planner`]. At each sample the loop reads the state from an [`RtPlant`],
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

use crate::controller::Action;
use crate::controller::Controller;
use crate::controller::registry::AnyController;
use crate::controller::retarget::{FixedTask, Retarget, TaskSource, take_new_task};
use crate::controller::smooth::{Job, Planner, Smooth};
use crate::plant::{Plant, PlantError};
use crate::predict::StatePredictor;
use crate::qp::Ocp2Layout;
use crate::record::{Recorder, Run, SolveTimes, quantile};
use crate::task::Task;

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
struct Done<const NX: usize, const NU: usize, const NPOS: usize> {
    job: Job<NX, NU, NPOS>,
    finished: Instant,
    wall: f64,
}

fn worker<M, L, const NX: usize, const NU: usize, const NPOS: usize>(
    mut planner: Planner<M, L, NX, NU, NPOS>,
    jobs: Receiver<Job<NX, NU, NPOS>>,
    done: SyncSender<Done<NX, NU, NPOS>>,
    delay: Option<SolveDelay>,
) where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    let mut count = 0usize;
    while let Ok(mut job) = jobs.recv() {
        count += 1;
        let start = Instant::now();
        if let Some(d) = delay
            && d.every > 0
            && count.is_multiple_of(d.every)
        {
            std::thread::sleep(d.delay);
        }
        planner.solve(&mut job);
        let finished = Instant::now();
        let wall = (finished - start).as_secs_f64();
        if done
            .send(Done {
                job,
                finished,
                wall,
            })
            .is_err()
        {
            return;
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
struct LoopState<const NX: usize, const NU: usize, const NPOS: usize> {
    /// The job the loop owns while none is in flight.
    spare: Option<Job<NX, NU, NPOS>>,
    /// A job back early, waiting for its due sample.
    ready: Option<Done<NX, NU, NPOS>>,
    /// The deadline of the job in flight (moves on by m at each miss).
    in_flight: Option<usize>,
    /// The first sample at which the next job may be sent.
    next_request: usize,
    jobs_sent: usize,
    /// Consecutive misses or failed plans (safe mode past `max_misses`).
    consecutive: usize,
    /// The state safe mode level 1 holds.
    hold: Option<SVector<f64, NX>>,
    /// The last state and input, for the model's prediction of a lost state.
    predictor: StatePredictor<NX, NU>,
    /// Consecutive lost or refused states, of them refused, and the first of them.
    lost_run: usize,
    refused_run: usize,
    lost_since: usize,
    /// Where the safe input for a lost link began (this run of losses).
    safe_from: Option<usize>,
    stats: RealtimeStats,
    timing: Timing,
    solve_walls: Vec<f64>,
    /// New tasks taken and refused.
    retargets: (usize, usize),
}

impl<const NX: usize, const NU: usize, const NPOS: usize> LoopState<NX, NU, NPOS> {
    /// A loop of `samples` samples at `period` that solves every `m` samples (`n`: the
    /// plan's horizon, for the spare job; 0 for a loop without jobs).
    fn new(
        n: usize,
        m: usize,
        samples: usize,
        period: Duration,
        settings: &SchedulerSettings,
    ) -> Self {
        LoopState {
            spare: (n > 0).then(|| Job::new(n)),
            ready: None,
            in_flight: None,
            next_request: 0,
            jobs_sent: 0,
            consecutive: 0,
            hold: None,
            predictor: StatePredictor::new(SVector::zeros()),
            lost_run: 0,
            refused_run: 0,
            lost_since: 0,
            safe_from: None,
            stats: RealtimeStats {
                period_s: period.as_secs_f64(),
                time_scale: settings.time_scale,
                latency_s: stats(Vec::new()),
                solve_s: stats(Vec::new()),
                solve_slack_s: stats(Vec::new()),
                deadline_misses: 0,
                injected_delays: 0,
                safe_mode_samples: [0, 0],
                state_losses: 0,
                plant_losses: 0,
                overruns: 0,
                bad_states: 0,
                link_safe_samples: 0,
                inputs_clamped: 0,
                inputs_refused: 0,
                link: LinkStats::default(),
            },
            timing: Timing {
                latency: Vec::with_capacity(samples + 1),
                solve_slack: Vec::with_capacity(samples / m + 2),
            },
            solve_walls: Vec::with_capacity(samples / m + 2),
            retargets: (0, 0),
        }
    }

    /// The stats and timing of the run, with its record: the summary gains them.
    fn finish<P>(
        self,
        plant: &P,
        mut out: Run<NX, NU, NPOS>,
        result: Result<(), PlantIoError>,
    ) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
    where
        P: RtPlant<NX, NU>,
    {
        let LoopState {
            stats: mut rt,
            timing,
            solve_walls,
            ..
        } = self;
        rt.link = plant.link();
        rt.plant_losses = rt.link.lost;
        rt.latency_s = stats(timing.latency.clone());
        rt.solve_s = stats(solve_walls);
        rt.solve_slack_s = stats(timing.solve_slack.iter().map(|s| s.1).collect());
        out.summary.deadline_misses = rt.deadline_misses;
        out.summary.realtime = Some(rt);
        match result {
            Ok(()) => Ok((out, timing)),
            Err(error) => {
                out.summary.status = "error".to_owned();
                out.summary.error = Some(error.to_string());
                Err(Box::new(Aborted {
                    error,
                    run: Box::new(out),
                    timing,
                }))
            }
        }
    }

    /// The first state, which must be one the model can take (else the run does not start).
    fn first_state<M, P>(
        &mut self,
        plant: &mut P,
        settings: &SchedulerSettings,
    ) -> Result<SVector<f64, NX>, PlantIoError>
    where
        M: DynamicsModel<NX, NU, NPOS>,
        P: RtPlant<NX, NU>,
    {
        let x0 = plant.read(0)?;
        if !plausible::<M, NX, NU, NPOS>(&x0, settings.state_tolerance) {
            self.stats.bad_states += 1;
            return Err(PlantIoError::Protocol(format!(
                "the plant's first state {:?} is not finite or lies outside the state box: not starting",
                x0.as_slice()
            )));
        }
        self.predictor = StatePredictor::new(x0);
        Ok(x0)
    }

    /// The state of sample `k`: read and checked, or on a lost or refused state the
    /// model's prediction from the last state and input (the documented fallback, counted);
    /// [`PlantIoError::Silent`] after `max_silence` of them in a row.
    fn measure<M, P>(
        &mut self,
        plant: &mut P,
        k: usize,
        x0: &SVector<f64, NX>,
        dt: f64,
        settings: &SchedulerSettings,
    ) -> Result<SVector<f64, NX>, PlantIoError>
    where
        M: DynamicsModel<NX, NU, NPOS>,
        P: RtPlant<NX, NU>,
    {
        let read = if k == 0 { Ok(*x0) } else { plant.read(k) };
        match read {
            Ok(x) if plausible::<M, NX, NU, NPOS>(&x, settings.state_tolerance) => {
                self.lost_run = 0;
                self.refused_run = 0;
                self.safe_from = None;
                return Ok(x);
            }
            Ok(_) => {
                self.stats.bad_states += 1;
                self.refused_run += 1;
            }
            Err(PlantIoError::Lost { .. }) => self.stats.state_losses += 1,
            Err(e) => return Err(e),
        }
        if self.lost_run == 0 {
            self.lost_since = k;
        }
        self.lost_run += 1;
        if self.lost_run >= settings.max_silence {
            return Err(PlantIoError::Silent {
                samples: self.lost_run,
                lost: self.lost_run - self.refused_run,
                refused: self.refused_run,
                since: self.lost_since,
                k,
                safe_from: self.safe_from.unwrap_or(k),
            });
        }
        // (Sample 0's state is checked before the loop starts: the prediction always has
        // a state to start from.)
        Ok(self.predictor.predicted::<M, NPOS>(dt))
    }

    /// The input to send: the safe input in place of a non-finite one, then clamped to
    /// the box (both counted).
    fn checked<M>(&mut self, u: SVector<f64, NU>) -> SVector<f64, NU>
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        let u = if u.iter().all(|v| v.is_finite()) {
            u
        } else {
            self.stats.inputs_refused += 1;
            SVector::from(M::SAFE_INPUT)
        };
        let c = M::clamp_input(&u);
        self.stats.inputs_clamped += usize::from(c != u);
        c
    }

    /// Takes a finished job from the worker, if one is back; then counts a miss when the
    /// deadline of the job still in flight is this sample (a plan is expected every m
    /// samples: each deadline that passes without it is a miss).
    fn collect(
        &mut self,
        from_worker: &Receiver<Done<NX, NU, NPOS>>,
        k: usize,
        m: usize,
    ) -> Result<(), PlantIoError> {
        if self.in_flight.is_some() {
            match from_worker.try_recv() {
                Ok(d) => {
                    self.in_flight = None;
                    self.ready = Some(d);
                }
                Err(TryRecvError::Empty) => {}
                Err(TryRecvError::Disconnected) => {
                    return Err(PlantIoError::Protocol("the solver thread ended".to_owned()));
                }
            }
        }
        if let Some(deadline) = self.in_flight.as_mut()
            && *deadline == k
        {
            self.stats.deadline_misses += 1;
            self.consecutive += 1;
            *deadline += m;
        }
        Ok(())
    }

    /// Adopts the job back for a due sample ≤ `k` into the controller, recording its
    /// solve in `action` and its slack against the due time.
    fn adopt<M, L, I>(
        &mut self,
        smooth: &mut Smooth<M, L, I, NX, NU, NPOS>,
        k: usize,
        due_time: impl Fn(usize) -> Instant,
        action: &mut Action<NU>,
    ) where
        M: DynamicsModel<NX, NU, NPOS>,
        L: Ocp2Layout<NX, NU>,
        I: Ocp2Layout<NX, NU>,
    {
        let Some(d) = self.ready.take_if(|d| d.job.due <= k) else {
            return;
        };
        let Done {
            mut job,
            finished,
            wall,
        } = d;
        let due_at = due_time(job.due);
        let slack = if finished <= due_at {
            (due_at - finished).as_secs_f64()
        } else {
            -(finished - due_at).as_secs_f64()
        };
        self.timing.solve_slack.push((job.due, slack));
        self.solve_walls.push(wall);
        action.solve_time = Some(job.outcome.time);
        action.slack_used = job.outcome.slack_used;
        action.failure = job.outcome.failure;
        if smooth.adopt(&mut job) {
            self.consecutive = 0;
            self.hold = None;
        } else {
            self.consecutive += 1;
        }
        self.spare = Some(job);
    }

    /// Sends the next job (due m samples on) when none is in flight or waiting.
    #[allow(clippy::too_many_arguments)]
    fn request<M, L, I>(
        &mut self,
        smooth: &mut Smooth<M, L, I, NX, NU, NPOS>,
        to_worker: &SyncSender<Job<NX, NU, NPOS>>,
        k: usize,
        x: &SVector<f64, NX>,
        m: usize,
        samples: usize,
        delay: Option<SolveDelay>,
    ) -> Result<(), PlantIoError>
    where
        M: DynamicsModel<NX, NU, NPOS>,
        L: Ocp2Layout<NX, NU>,
        I: Ocp2Layout<NX, NU>,
    {
        if self.in_flight.is_some() || self.ready.is_some() || k < self.next_request {
            return Ok(());
        }
        let Some(mut job) = self.spare.take() else {
            return Ok(());
        };
        let due = k + m;
        smooth.prepare(k, due, x, &mut job);
        self.jobs_sent += 1;
        if let Some(d) = delay
            && d.every > 0
            && self.jobs_sent.is_multiple_of(d.every)
            && due < samples
        {
            self.stats.injected_delays += 1;
        }
        if to_worker.send(job).is_err() {
            return Err(PlantIoError::Protocol("the solver thread ended".to_owned()));
        }
        self.in_flight = Some(due);
        self.next_request = due;
        Ok(())
    }

    /// The input of sample `k`: the plan with feedback, or safe mode (level 1: tube
    /// feedback to the held plan state, saturated; level 2, or a lost link: the model's
    /// safe input), counted.
    fn input<M, L, I>(
        &mut self,
        smooth: &Smooth<M, L, I, NX, NU, NPOS>,
        k: usize,
        x: &SVector<f64, NX>,
        settings: &SchedulerSettings,
    ) -> SVector<f64, NU>
    where
        M: DynamicsModel<NX, NU, NPOS>,
        L: Ocp2Layout<NX, NU>,
        I: Ocp2Layout<NX, NU>,
    {
        let max_misses = settings.max_misses;
        if self.lost_run >= settings.max_lost {
            // The link is lost: nothing the plan says can be trusted to fit the robot.
            self.stats.link_safe_samples += 1;
            self.safe_from.get_or_insert(k);
            return SVector::from(M::SAFE_INPUT);
        }
        let n = smooth.horizon();
        let used_up = k >= smooth.plan().start + n;
        let level = if self.consecutive >= 2 * max_misses || (self.consecutive > 0 && used_up) {
            2
        } else if self.consecutive >= max_misses {
            1
        } else {
            0
        };
        let u = match level {
            0 => smooth.control(k, x),
            1 => {
                let i = (k - smooth.plan().start).min(n);
                let target = *self.hold.get_or_insert(smooth.plan().x[i]);
                let u = smooth.lqr().k * (x - target);
                M::clamp_input(&u)
            }
            _ => SVector::from(M::SAFE_INPUT),
        };
        if level > 0 {
            self.stats.safe_mode_samples[level - 1] += 1;
        }
        u
    }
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

/// Whether a measured state can be taken ([`crate::predict::plausible`]).
pub use crate::predict::plausible;

/// Runs the smooth controller on `plant` in real time for `samples` samples of the task.
///
/// # Errors
/// [`Aborted`] (a plant error other than a lost state, or [`PlantIoError::Silent`]), with
/// what the run recorded until then.
pub fn run<M, L, I, P, const NX: usize, const NU: usize, const NPOS: usize>(
    smooth: Smooth<M, L, I, NX, NU, NPOS>,
    plant: &mut P,
    task: &Task<NX, NU, NPOS>,
    samples: usize,
    seed: u64,
    settings: &SchedulerSettings,
) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
where
    M: DynamicsModel<NX, NU, NPOS> + Send,
    L: Ocp2Layout<NX, NU> + Send,
    I: Ocp2Layout<NX, NU>,
    P: RtPlant<NX, NU>,
{
    let mut fixed = FixedTask;
    run_retargeted(smooth, plant, task, samples, seed, settings, &mut fixed)
}

/// [`run`] whose task may change while the loop runs: `tasks` is polled at each sample
/// before the input is computed, and a new task goes to [`Retarget::set_task`]; its tube
/// is designed on the loop's thread and travels to the worker with the next job
/// ([`Job::retask`]), so the next plan solved is the new goal's (counted in
/// `retargets`; a plan already in flight is still applied when due, with feedback).
///
/// # Errors
/// As [`run`].
pub fn run_retargeted<M, L, I, P, const NX: usize, const NU: usize, const NPOS: usize>(
    mut smooth: Smooth<M, L, I, NX, NU, NPOS>,
    plant: &mut P,
    task: &Task<NX, NU, NPOS>,
    samples: usize,
    seed: u64,
    settings: &SchedulerSettings,
    tasks: &mut dyn TaskSource<NX, NU, NPOS>,
) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
where
    M: DynamicsModel<NX, NU, NPOS> + Send,
    L: Ocp2Layout<NX, NU> + Send,
    I: Ocp2Layout<NX, NU>,
    P: RtPlant<NX, NU>,
{
    let n = smooth.horizon();
    let m = smooth.m();
    let mut rec = recorder::<M, NX, NU, NPOS>(samples, settings);
    let mut st = LoopState::new(
        n,
        m,
        samples,
        period_of::<M, NX, NU, NPOS>(settings),
        settings,
    );
    let mut current = None;
    let result = match smooth.take_planner() {
        None => Err(PlantIoError::Protocol(
            "the controller's planner is already taken".to_owned(),
        )),
        Some(planner) => loop_on(
            &mut smooth,
            planner,
            plant,
            (task, &mut current, tasks),
            samples,
            settings,
            &mut st,
            &mut rec,
        ),
    };
    let task = current.as_ref().unwrap_or(task);
    let mut out = rec.finish(task, smooth.name(), seed, smooth.guarantee());
    (out.summary.retargets, out.summary.retargets_refused) = st.retargets;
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
/// the tasks `tasks` brings: a kind that solves ahead ([`crate::controller::ControllerKind::solves_ahead`],
/// the smooth controller) with its solver on a worker thread ([`run_retargeted`]), the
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

/// What [`direct_loop`] calls at each sample before the controller steps: it may hand the
/// controller a new task, set the one the run records and count (taken, refused).
type NewTask<'a, C, const NX: usize, const NU: usize, const NPOS: usize> =
    dyn FnMut(&mut C, usize, f64, &mut Option<Task<NX, NU, NPOS>>, &mut (usize, usize)) + 'a;

/// [`run_direct`] and [`run_direct_retargeted`].
fn direct<M, C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut P,
    task: &Task<NX, NU, NPOS>,
    (samples, seed): (usize, u64),
    settings: &SchedulerSettings,
    new_task: &mut NewTask<'_, C, NX, NU, NPOS>,
) -> Result<(Run<NX, NU, NPOS>, Timing), Box<Aborted<NX, NU, NPOS>>>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    P: RtPlant<NX, NU>,
{
    let period = period_of::<M, NX, NU, NPOS>(settings);
    let mut rec = recorder::<M, NX, NU, NPOS>(samples, settings);
    let mut st = LoopState::new(0, 1, samples, period, settings);
    let mut current = None;
    let result = direct_loop(
        controller,
        plant,
        (task, &mut current, new_task),
        samples,
        settings,
        &mut st,
        &mut rec,
    );
    let task = current.as_ref().unwrap_or(task);
    let mut out = rec.finish(task, controller.name(), seed, controller.guarantee());
    (out.summary.retargets, out.summary.retargets_refused) = st.retargets;
    st.finish(plant, out, result)
}

/// The wall-clock loop of [`run_direct`].
fn direct_loop<M, C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut P,
    (first_task, current, new_task): (
        &Task<NX, NU, NPOS>,
        &mut Option<Task<NX, NU, NPOS>>,
        &mut NewTask<'_, C, NX, NU, NPOS>,
    ),
    samples: usize,
    settings: &SchedulerSettings,
    st: &mut LoopState<NX, NU, NPOS>,
    rec: &mut Recorder<M, NX, NU, NPOS>,
) -> Result<(), PlantIoError>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    P: RtPlant<NX, NU>,
{
    let dt = M::SAMPLE_PERIOD;
    let period = settings.wall_period(dt);
    let x0 = st.first_state::<M, P>(plant, settings)?;
    let mut first = controller.first_plan(0.0, &x0);
    let t0 = Instant::now() + Duration::from_millis(1);
    for k in 0..=samples {
        let t = k as f64 * dt;
        let scheduled = t0 + period * k as u32;
        wait_until(scheduled);
        if Instant::now() > scheduled + period {
            st.stats.overruns += 1;
        }
        let x = st.measure::<M, P>(plant, k, &x0, dt, settings)?;
        if k < samples {
            new_task(controller, k, t, current, &mut st.retargets);
        }
        let task = current.as_ref().unwrap_or(first_task);
        if k == samples {
            rec.record(k, t, &x, None, None, task);
            break;
        }
        // The controller steps on every sample (on the prediction when the state was
        // lost), so that its plan stays in step with the clock.
        let mut action = controller.step(k, t, &x);
        if k == 0 {
            action.failure = action.failure.or(first.take());
        }
        if action.failure.is_some() {
            st.consecutive += 1;
        }
        if st.lost_run >= settings.max_lost {
            st.stats.link_safe_samples += 1;
            st.safe_from.get_or_insert(k);
            action.u = SVector::from(M::SAFE_INPUT);
        } else if st.consecutive >= settings.max_misses {
            st.stats.safe_mode_samples[1] += 1;
            action.u = SVector::from(M::SAFE_INPUT);
        }
        action.u = st.checked::<M>(action.u);
        plant.apply(k, &action.u)?;
        st.timing.latency.push(
            Instant::now()
                .saturating_duration_since(scheduled)
                .as_secs_f64(),
        );
        if let Some(time) = action.solve_time {
            st.solve_walls.push(time);
        }
        rec.record(k, t, &x, Some(&action.u), Some(&action), task);
        rec.predicted(controller.prediction(), k);
        rec.log(controller.plan_view(), controller.prediction());
        st.predictor.applied(x, action.u);
        controller.prepare();
        let next = scheduled + period;
        let now = Instant::now();
        let slack = if now <= next {
            (next - now).as_secs_f64()
        } else {
            -(now - next).as_secs_f64()
        };
        st.timing.solve_slack.push((k + 1, slack));
        if slack < 0.0 {
            st.stats.deadline_misses += 1;
            // (A failed sample is counted once, late or not.)
            st.consecutive += usize::from(action.failure.is_none());
        } else if action.failure.is_none() {
            st.consecutive = 0;
        }
    }
    Ok(())
}

/// The wall-clock loop of [`run`]: the worker thread, the first plan, the samples.
#[allow(clippy::too_many_arguments)]
fn loop_on<M, L, I, P, const NX: usize, const NU: usize, const NPOS: usize>(
    smooth: &mut Smooth<M, L, I, NX, NU, NPOS>,
    planner: Planner<M, L, NX, NU, NPOS>,
    plant: &mut P,
    (first_task, current, tasks): (
        &Task<NX, NU, NPOS>,
        &mut Option<Task<NX, NU, NPOS>>,
        &mut dyn TaskSource<NX, NU, NPOS>,
    ),
    samples: usize,
    settings: &SchedulerSettings,
    st: &mut LoopState<NX, NU, NPOS>,
    rec: &mut Recorder<M, NX, NU, NPOS>,
) -> Result<(), PlantIoError>
where
    M: DynamicsModel<NX, NU, NPOS> + Send,
    L: Ocp2Layout<NX, NU> + Send,
    I: Ocp2Layout<NX, NU>,
    P: RtPlant<NX, NU>,
{
    let dt = M::SAMPLE_PERIOD;
    let period = settings.wall_period(dt);
    let m = smooth.m();
    let (to_worker, jobs) = sync_channel::<Job<NX, NU, NPOS>>(1);
    let (done_tx, from_worker) = sync_channel::<Done<NX, NU, NPOS>>(1);
    let delay = settings.solve_delay;
    std::thread::scope(|scope| -> Result<(), PlantIoError> {
        scope.spawn(move || worker(planner, jobs, done_tx, delay));
        // Algorithm 2's "Require" step before the clock starts: the first plan by OCP 1
        // from the first state, which must be one the model can take.
        let x0 = st.first_state::<M, P>(plant, settings)?;
        // Its failure (counted, as the first sample's) leaves its best iterate as the plan.
        let mut first = smooth.initialise(0, 0.0, &x0);
        let t0 = Instant::now() + Duration::from_millis(1);
        let due_time = |k: usize| t0 + period * k as u32;
        for k in 0..=samples {
            let t = k as f64 * dt;
            let scheduled = due_time(k);
            wait_until(scheduled);
            if Instant::now() > scheduled + period {
                st.stats.overruns += 1;
            }
            let x = st.measure::<M, P>(plant, k, &x0, dt, settings)?;
            if k < samples {
                take_new_task(smooth, tasks, k, t, current, &mut st.retargets);
            }
            let task = current.as_ref().unwrap_or(first_task);
            if k == samples {
                rec.record(k, t, &x, None, None, task);
                break;
            }
            let mut action = Action {
                u: SVector::zeros(),
                solve_time: None,
                preparation_time: None,
                slack_used: false,
                failure: None,
            };
            // (Its time is not a solve of the loop's: only a failure is recorded.)
            if let Some((failure, _)) = first.take() {
                action.failure = failure;
            }
            st.collect(&from_worker, k, m)?;
            st.adopt(smooth, k, due_time, &mut action);
            st.request(smooth, &to_worker, k, &x, m, samples, delay)?;
            rec.predicted(smooth.prediction(), k);
            let u = st.input(smooth, k, &x, settings);
            action.u = st.checked::<M>(u);
            plant.apply(k, &action.u)?;
            st.timing.latency.push(
                Instant::now()
                    .saturating_duration_since(scheduled)
                    .as_secs_f64(),
            );
            rec.record(k, t, &x, Some(&action.u), Some(&action), task);
            rec.log(smooth.plan_view(), smooth.prediction());
            st.predictor.applied(x, action.u);
        }
        drop(to_worker);
        Ok(())
    })
}
