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

/// The wall-clock side of [`run`]: at each sample the answer due is taken over, the next
/// job sent to the worker thread, and the law applied (or safe mode's).
struct AheadSide<'a, C, P, const NX: usize, const NU: usize, const NPOS: usize>
where
    C: SolvesAhead<NX, NU, NPOS>,
{
    st: &'a mut LoopState<NX, NU, NPOS, C::Job>,
    plant: &'a mut P,
    settings: &'a SchedulerSettings,
    clock: WallClock,
    x0: SVector<f64, NX>,
    /// The first plan's outcome, for sample 0.
    first: Option<(Option<Failure>, f64)>,
    to_worker: SyncSender<C::Job>,
    from_worker: Receiver<Done<C::Job>>,
    samples: usize,
}

impl<C, P, const NX: usize, const NU: usize, const NPOS: usize> LoopSide<C, NX, NU>
    for AheadSide<'_, C, P, NX, NU, NPOS>
where
    C: SolvesAhead<NX, NU, NPOS>,
    P: RtPlant<NX, NU>,
{
    type Error = PlantIoError;

    fn measure(&mut self, k: usize) -> Result<SVector<f64, NX>, PlantIoError> {
        let at = (&mut self.clock, &self.x0);
        self.st
            .measure::<C::Model, P>(self.plant, k, at, self.settings)
    }

    fn act(
        &mut self,
        smooth: &mut C,
        k: usize,
        _t: f64,
        x: &SVector<f64, NX>,
    ) -> Result<Action<NU>, PlantIoError> {
        let mut action = Action::input(SVector::zeros());
        // (Its time is not a solve of the loop's: only a failure is recorded.)
        if let Some((failure, _)) = self.first.take() {
            action.failure = failure;
        }
        let m = smooth.budget();
        let st = &mut *self.st;
        st.collect(&self.from_worker, k, m)?;
        st.adopt(smooth, k, |j| self.clock.due(j), &mut action);
        let delay = self.settings.solve_delay;
        st.request(smooth, &self.to_worker, k, x, m, self.samples, delay)?;
        action.u = st.input(smooth, k, x, self.settings);
        Ok(action)
    }

    fn apply(&mut self, k: usize, action: &mut Action<NU>) -> Result<(), PlantIoError> {
        self.st
            .send::<C::Model, P>(self.plant, k, action, &self.clock)
    }

    fn after(&mut self, smooth: &mut C, k: usize, action: &Action<NU>) {
        self.st.applied(action.u);
        self.st.report(self.plant, smooth, k, action);
    }
}

/// The wall-clock loop of [`run`]: the first plan, the worker thread, the samples.
pub(super) fn loop_on<C, P, const NX: usize, const NU: usize, const NPOS: usize>(
    smooth: &mut C,
    plant: &mut P,
    tasks: &mut Tasks<'_, '_, C, NX, NU, NPOS>,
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
    let (to_worker, jobs) = sync_channel::<C::Job>(1);
    let (done_tx, from_worker) = sync_channel::<Done<C::Job>>(1);
    let delay = settings.solve_delay;
    // Algorithm 2's "Require" step before the clock starts: the first plan by OCP 1 from
    // the first state, which must be one the model can take. Its failure (counted, as the
    // first sample's) leaves its best iterate as the plan.
    let x0 = st.first_state::<C::Model, P>(plant, settings)?;
    let first = smooth.initialise(0, 0.0, &x0);
    // Then the solver moves to the worker thread.
    let Some(planner) = smooth.take_solver() else {
        return Err(PlantIoError::Protocol(
            "the controller's solver is already taken".to_owned(),
        ));
    };
    std::thread::scope(|scope| -> Result<(), PlantIoError> {
        scope.spawn(move || worker(planner, jobs, done_tx, delay));
        let mut side = AheadSide::<C, P, NX, NU, NPOS> {
            st,
            plant,
            settings,
            clock: WallClock::start(settings.wall_period(dt), samples, settings),
            x0,
            first,
            to_worker,
            from_worker,
            samples,
        };
        // (The side, and with it the job channel, is dropped at the end: the worker ends.)
        closed_loop::run(smooth, &mut side, samples, tasks, rec)
    })
}
