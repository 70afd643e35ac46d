//! The closed-loop simulator: a controller driving the [`Plant`] for one task, with the
//! metrics of the README's "Run files" (position error, stage cost, violations, solve times).

use crate::model::DynamicsModel;
use nalgebra::SVector;

use crate::closed_loop::{self, LoopSide, NewTask, Tasks};
use crate::controller::retarget::{Retarget, TaskSource, take_new_task};
use crate::controller::{Action, Controller};
use crate::plant::{Plant, PlantError};
use crate::predict::{STATE_TOLERANCE, StatePredictor};
use crate::task::Task;

pub use crate::record::{
    FailureCount, Faults, Recorder, Row, Run, RunLog, SolveTimes, Summary, position, quantile,
};

/// Runs `controller` on `plant` for `task` over `duration` seconds.
///
/// # Errors
/// [`PlantError`] when the plant state becomes non-finite (the run stops there).
pub fn simulate<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut Plant<M, NX, NU, NPOS>,
    task: &Task<NX, NU, NPOS>,
    duration: f64,
    seed: u64,
) -> Result<Run<NX, NU, NPOS>, PlantError>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    simulate_with(controller, plant, task, duration, seed, &Faults::default())
}

/// [`simulate`] with injected faults. A measurement that is not finite (the NaN fault, or a
/// broken sensor) or lies outside the state box by more than
/// [`crate::predict::STATE_TOLERANCE`] of its width is never given to the controller: it
/// gets the model's prediction from the last good measurement and the input applied since,
/// and the sample is counted in `bad_measurements` (the rule of [`crate::predict`], the
/// same in every loop).
///
/// # Errors
/// [`PlantError`] when the plant state becomes non-finite (the run stops there).
pub fn simulate_with<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut Plant<M, NX, NU, NPOS>,
    task: &Task<NX, NU, NPOS>,
    duration: f64,
    seed: u64,
    faults: &Faults,
) -> Result<Run<NX, NU, NPOS>, PlantError>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    simulate_logged(controller, plant, task, duration, seed, faults, None)
}

/// [`simulate_with`] that, given `log_horizon` = Some(N), also logs each sample's plan (up
/// to N + 1 states) and predicted set into [`Run::log`] (for a recording, `--mcap`).
///
/// # Errors
/// [`PlantError`] when the plant state becomes non-finite (the run stops there).
pub fn simulate_logged<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut Plant<M, NX, NU, NPOS>,
    task: &Task<NX, NU, NPOS>,
    duration: f64,
    seed: u64,
    faults: &Faults,
    log_horizon: Option<usize>,
) -> Result<Run<NX, NU, NPOS>, PlantError>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    drive(
        controller,
        plant,
        task,
        (duration, seed),
        faults,
        log_horizon,
        &mut |_, _, _, _, _| {},
    )
}

/// [`simulate_logged`] whose task may change while the run goes on: `tasks` is polled at
/// each sample before the controller steps, and a new task is handed to
/// [`Retarget::set_task`] (counted in `retargets`, or `retargets_refused` when the
/// controller refuses it and keeps its task). The rows' error and the run's cost are
/// against the task followed at each sample.
///
/// # Errors
/// [`PlantError`] when the plant state becomes non-finite (the run stops there).
#[allow(clippy::too_many_arguments)]
pub fn simulate_retargeted<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut Plant<M, NX, NU, NPOS>,
    task: &Task<NX, NU, NPOS>,
    duration: f64,
    seed: u64,
    faults: &Faults,
    log_horizon: Option<usize>,
    tasks: &mut dyn TaskSource<NX, NU, NPOS>,
) -> Result<Run<NX, NU, NPOS>, PlantError>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU> + Retarget<NX, NU, NPOS>,
{
    drive(
        controller,
        plant,
        task,
        (duration, seed),
        faults,
        log_horizon,
        &mut |c, k, t, current, counts| take_new_task(c, tasks, k, t, current, counts),
    )
}

/// The simulator's side of the closed loop: the plant integrated over each sample, the
/// faults injected, a bad measurement replaced by the model's prediction.
struct SimSide<'a, M, C, const NX: usize, const NU: usize, const NPOS: usize> {
    plant: &'a mut Plant<M, NX, NU, NPOS>,
    faults: &'a Faults,
    noise: crate::rng::SplitMix64,
    predictor: StatePredictor<NX, NU>,
    /// What the controller was given at this sample.
    seen: SVector<f64, NX>,
    stuck: Option<SVector<f64, NU>>,
    /// Measurements replaced.
    bad: usize,
    _controller: std::marker::PhantomData<fn(&mut C)>,
}

impl<M, C, const NX: usize, const NU: usize, const NPOS: usize> LoopSide<C, NX, NU>
    for SimSide<'_, M, C, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    type Error = PlantError;

    fn measure(&mut self, _k: usize) -> Result<SVector<f64, NX>, PlantError> {
        Ok(*self.plant.state())
    }

    fn act(
        &mut self,
        controller: &mut C,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> Result<Action<NU>, PlantError> {
        let mut seen = *x;
        if self.faults.measurement_noise > 0.0 {
            seen += self.noise.in_ball::<NX>(self.faults.measurement_noise);
        }
        if self.faults.nan_measurement_at == Some(k) {
            seen[0] = f64::NAN;
        }
        let (seen, replaced) =
            self.predictor
                .state::<M, NPOS>(Some(&seen), STATE_TOLERANCE, M::SAMPLE_PERIOD);
        self.bad += usize::from(replaced);
        self.seen = seen;
        if self.faults.solve_failure_at == Some(k) {
            controller.inject_solve_failure();
        }
        Ok(controller.step(k, t, &seen))
    }

    fn apply(&mut self, k: usize, a: &mut Action<NU>) -> Result<(), PlantError> {
        if self.faults.stuck_input_from.is_some_and(|s| k >= s) {
            a.u = *self
                .stuck
                .get_or_insert(self.predictor.last_input().unwrap_or(a.u));
        }
        self.plant.step(&a.u, M::SAMPLE_PERIOD).map(|_| ())
    }

    fn after(&mut self, controller: &mut C, _k: usize, a: &Action<NU>) {
        self.predictor.applied(self.seen, a.u);
        controller.prepare();
    }
}

/// The closed loop of the simulator ([`closed_loop::run`] on the [`SimSide`]).
fn drive<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut Plant<M, NX, NU, NPOS>,
    first_task: &Task<NX, NU, NPOS>,
    (duration, seed): (f64, u64),
    faults: &Faults,
    log_horizon: Option<usize>,
    new_task: &mut NewTask<'_, C, NX, NU, NPOS>,
) -> Result<Run<NX, NU, NPOS>, PlantError>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    let samples = (duration / M::SAMPLE_PERIOD).round() as usize;
    let mut rec = match log_horizon {
        Some(n) => Recorder::<M, NX, NU, NPOS>::with_log(samples, n),
        None => Recorder::<M, NX, NU, NPOS>::new(samples),
    };
    let mut side = SimSide::<M, C, NX, NU, NPOS> {
        plant,
        faults,
        noise: crate::rng::SplitMix64::new(seed ^ 0x006d_6561_7375_7265),
        predictor: StatePredictor::new(first_task.initial_state()),
        seen: SVector::zeros(),
        stuck: None,
        bad: 0,
        _controller: std::marker::PhantomData,
    };
    let mut tasks = Tasks::new(first_task, new_task);
    closed_loop::run(controller, &mut side, samples, &mut tasks, &mut rec)?;
    let mut run = closed_loop::finish(rec, &tasks, controller, seed);
    run.summary.bad_measurements = side.bad;
    run.summary.faults = *faults;
    Ok(run)
}
