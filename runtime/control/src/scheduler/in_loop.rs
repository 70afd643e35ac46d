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
    let mut tasks = Tasks::new(task, new_task);
    let result = direct_loop(
        controller, plant, &mut tasks, samples, settings, &mut st, &mut rec,
    );
    let out = closed_loop::finish(rec, &tasks, controller, seed);
    st.finish(plant, out, result)
}

/// The wall-clock side of [`run_direct`]: the controller steps between state and input,
/// prepares after the input is sent; safe mode after `max_misses` failed or late samples.
struct DirectSide<'a, M, P, const NX: usize, const NU: usize, const NPOS: usize> {
    st: &'a mut LoopState<NX, NU, NPOS>,
    plant: &'a mut P,
    settings: &'a SchedulerSettings,
    clock: WallClock,
    x0: SVector<f64, NX>,
    /// The first plan's failure, for sample 0.
    first: Option<Failure>,
    _model: std::marker::PhantomData<fn() -> M>,
}

impl<M, C, P, const NX: usize, const NU: usize, const NPOS: usize> LoopSide<C, NX, NU>
    for DirectSide<'_, M, P, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    P: RtPlant<NX, NU>,
{
    type Error = PlantIoError;

    fn measure(&mut self, k: usize) -> Result<SVector<f64, NX>, PlantIoError> {
        let at = (&mut self.clock, &self.x0);
        self.st.measure::<M, P>(self.plant, k, at, self.settings)
    }

    fn act(
        &mut self,
        controller: &mut C,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> Result<Action<NU>, PlantIoError> {
        let st = &mut *self.st;
        // The controller steps on every sample (on the prediction when the state was
        // lost), so that its plan stays in step with the clock.
        let mut action = controller.step(k, t, x);
        if k == 0 {
            action.failure = action.failure.or(self.first.take());
        }
        if action.failure.is_some() {
            st.consecutive += 1;
        }
        if st.lost_run >= self.settings.max_lost {
            st.stats.link_safe_samples += 1;
            st.safe_from.get_or_insert(k);
            action.u = SVector::from(M::SAFE_INPUT);
        } else if st.consecutive >= self.settings.max_misses {
            st.stats.safe_mode_samples[1] += 1;
            action.u = SVector::from(M::SAFE_INPUT);
        }
        if let Some(time) = action.solve_time {
            st.solve_walls.push(time);
        }
        Ok(action)
    }

    fn apply(&mut self, k: usize, action: &mut Action<NU>) -> Result<(), PlantIoError> {
        self.st.send::<M, P>(self.plant, k, action, &self.clock)
    }

    fn after(&mut self, controller: &mut C, k: usize, action: &Action<NU>) {
        let st = &mut *self.st;
        st.applied(action.u);
        controller.prepare();
        let next = self.clock.due(k + 1);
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
        st.report(self.plant, controller, k, action);
    }
}

/// The wall-clock loop of [`run_direct`].
fn direct_loop<M, C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut P,
    tasks: &mut Tasks<'_, '_, C, NX, NU, NPOS>,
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
    let x0 = st.first_state::<M, P>(plant, settings)?;
    let first = controller.first_plan(0.0, &x0);
    let mut side = DirectSide::<M, P, NX, NU, NPOS> {
        st,
        plant,
        settings,
        clock: WallClock::start(settings.wall_period(M::SAMPLE_PERIOD), samples, settings),
        x0,
        first,
        _model: std::marker::PhantomData,
    };
    closed_loop::run(controller, &mut side, samples, tasks, rec)
}
