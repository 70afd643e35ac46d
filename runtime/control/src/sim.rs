//! The closed-loop simulator: a controller driving the [`Plant`] for one task, with the
//! metrics of the README's "Run files" (position error, stage cost, violations, solve times).

use crate::model::DynamicsModel;
use nalgebra::SVector;

use crate::controller::Controller;
use crate::controller::retarget::{Retarget, TaskSource, take_new_task};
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
        &mut |_, _, _, _| {},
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
    let mut counts = (0, 0);
    let mut run = drive(
        controller,
        plant,
        task,
        (duration, seed),
        faults,
        log_horizon,
        &mut |c, k, t, current| take_new_task(c, tasks, k, t, current, &mut counts),
    )?;
    (run.summary.retargets, run.summary.retargets_refused) = counts;
    Ok(run)
}

/// What a driver calls at each sample before the controller steps: it may hand the
/// controller a new task and set the one the run records.
type NewTask<'a, C, const NX: usize, const NU: usize, const NPOS: usize> =
    dyn FnMut(&mut C, usize, f64, &mut Option<Task<NX, NU, NPOS>>) + 'a;

/// The closed loop of the simulator.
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
    let mut current: Option<Task<NX, NU, NPOS>> = None;
    let dt = M::SAMPLE_PERIOD;
    let samples = (duration / dt).round() as usize;
    let mut rec = match log_horizon {
        Some(n) => Recorder::<M, NX, NU, NPOS>::with_log(samples, n),
        None => Recorder::<M, NX, NU, NPOS>::new(samples),
    };
    let mut noise = crate::rng::SplitMix64::new(seed ^ 0x006d_6561_7375_7265);
    let mut predictor = StatePredictor::<NX, NU>::new(first_task.initial_state());
    let mut stuck: Option<SVector<f64, NU>> = None;
    let mut bad = 0usize;
    for k in 0..=samples {
        let t = k as f64 * dt;
        let x = *plant.state();
        if k < samples {
            new_task(controller, k, t, &mut current);
        }
        let task = current.as_ref().unwrap_or(first_task);
        if k == samples {
            rec.record(k, t, &x, None, None, task);
            break;
        }
        let mut seen = x;
        if faults.measurement_noise > 0.0 {
            seen += noise.in_ball::<NX>(faults.measurement_noise);
        }
        if faults.nan_measurement_at == Some(k) {
            seen[0] = f64::NAN;
        }
        let (seen, replaced) = predictor.state::<M, NPOS>(Some(&seen), STATE_TOLERANCE, dt);
        bad += usize::from(replaced);
        if faults.solve_failure_at == Some(k) {
            controller.inject_solve_failure();
        }
        let mut a = controller.step(k, t, &seen);
        if faults.stuck_input_from.is_some_and(|s| k >= s) {
            a.u = *stuck.get_or_insert(predictor.last_input().unwrap_or(a.u));
        }
        rec.record(k, t, &x, Some(&a.u), Some(&a), task);
        rec.predicted(controller.prediction(), k);
        rec.log(controller.plan_view(), controller.prediction());
        predictor.applied(seen, a.u);
        plant.step(&a.u, dt)?;
        controller.prepare();
    }
    let task = current.as_ref().unwrap_or(first_task);
    let mut run = rec.finish(task, controller.name(), seed, controller.guarantee());
    run.summary.bad_measurements = bad;
    run.summary.faults = *faults;
    Ok(run)
}
