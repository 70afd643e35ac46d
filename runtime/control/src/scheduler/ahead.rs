//! Algorithm 2 on the wall clock: the worker thread that owns the OCP 2 planner, and the
//! loop of run that hands it jobs and applies the plans.

use super::*;

fn worker<J, S: AheadSolver<J>>(
    mut planner: S,
    jobs: Receiver<J>,
    done: SyncSender<Done<J>>,
    delay: Option<SolveDelay>,
) {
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

/// The wall-clock loop of [`run`]: the worker thread, the first plan, the samples.
#[allow(clippy::too_many_arguments)]
pub(super) fn loop_on<C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    smooth: &mut C,
    planner: C::Solver,
    plant: &mut P,
    (first_task, current, tasks): (
        &Task<NX, NU, NPOS>,
        &mut Option<Task<NX, NU, NPOS>>,
        &mut dyn TaskSource<NX, NU, NPOS>,
    ),
    samples: usize,
    settings: &SchedulerSettings,
    st: &mut LoopState<NX, NU, NPOS, C::Job>,
    rec: &mut Recorder<C::Model, NX, NU, NPOS>,
) -> Result<(), PlantIoError>
where
    C: SolvesAhead<NX, NU, NPOS>,
    P: RtPlant<NX, NU>,
{
    let dt = <C::Model as DynamicsModel<NX, NU, NPOS>>::SAMPLE_PERIOD;
    let period = settings.wall_period(dt);
    let m = smooth.budget();
    let (to_worker, jobs) = sync_channel::<C::Job>(1);
    let (done_tx, from_worker) = sync_channel::<Done<C::Job>>(1);
    let delay = settings.solve_delay;
    std::thread::scope(|scope| -> Result<(), PlantIoError> {
        scope.spawn(move || worker(planner, jobs, done_tx, delay));
        // Algorithm 2's "Require" step before the clock starts: the first plan by OCP 1
        // from the first state, which must be one the model can take.
        let x0 = st.first_state::<C::Model, P>(plant, settings)?;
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
            let x = st.measure::<C::Model, P>(plant, k, &x0, dt, settings)?;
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
            action.u = st.checked::<C::Model>(u);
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
