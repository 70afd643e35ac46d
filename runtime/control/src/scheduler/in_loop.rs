//! The controllers that solve in the loop (RTI, ideal) on the wall clock: the feedback
//! phase between state and input, the preparation after it.

use super::*;

/// [`run_direct`] and [`run_direct_retargeted`].
pub(super) fn direct<M, C, P, const NX: usize, const NU: usize, const NPOS: usize>(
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
