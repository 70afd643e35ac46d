//! The loop side of a real-time run, stepped once per sample: the plan pipeline (the spare
//! job, the job in flight, the job back early), deadline misses and safe mode, the link
//! checks of each state and input, and what the run records.

use super::*;

impl<const NX: usize, const NU: usize, const NPOS: usize, J: AheadJob> LoopState<NX, NU, NPOS, J> {
    /// A loop of `samples` samples at `period` that solves every `m` samples (`n`: the
    /// plan's horizon, for the spare job; 0 for a loop without jobs).
    pub(super) fn new(
        n: usize,
        m: usize,
        samples: usize,
        period: Duration,
        settings: &SchedulerSettings,
    ) -> Self {
        LoopState {
            switch: Switch::new(n),
            jobs_sent: 0,
            consecutive: 0,
            hold: None,
            predictor: StatePredictor::new(SVector::zeros()),
            x: SVector::zeros(),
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
        }
    }

    /// The stats and timing of the run, with its record: the summary gains them.
    pub(super) fn finish<P>(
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
    pub(super) fn first_state<M, P>(
        &mut self,
        plant: &mut P,
        settings: &SchedulerSettings,
    ) -> Result<SVector<f64, NX>, PlantIoError>
    where
        M: DynamicsModel<NX, NU, NPOS>,
        P: RtPlant<NX, NU>,
    {
        let x0 = plant.read(0)?;
        if !M::plausible(&x0, settings.state_tolerance) {
            self.stats.bad_states += 1;
            return Err(PlantIoError::Protocol(format!(
                "the plant's first state {:?} is not finite or lies outside the state box: not starting",
                x0.as_slice()
            )));
        }
        self.predictor = StatePredictor::new(x0);
        Ok(x0)
    }

    /// The state of sample `k`, when `clock` says it is due: read and checked, or on a lost
    /// or refused state the model's prediction from the last state and input (the
    /// documented fallback, counted); [`PlantIoError::Silent`] after `max_silence` of them
    /// in a row. [`LoopState::applied`] later tells the predictor the input sent from it.
    pub(super) fn measure<M, P>(
        &mut self,
        plant: &mut P,
        k: usize,
        (clock, x0): (&mut WallClock, &SVector<f64, NX>),
        settings: &SchedulerSettings,
    ) -> Result<SVector<f64, NX>, PlantIoError>
    where
        M: DynamicsModel<NX, NU, NPOS>,
        P: RtPlant<NX, NU>,
    {
        clock.wait_for(k, &mut self.stats);
        let x = self.read::<M, P>(plant, k, x0, settings);
        clock.arrived(k);
        let x = x?;
        self.x = x;
        Ok(x)
    }

    /// The input `u` was sent from the state [`LoopState::measure`] gave (for the
    /// prediction of a lost state).
    pub(super) fn applied(&mut self, u: SVector<f64, NU>) {
        self.predictor.applied(self.x, u);
    }

    /// Tells the plant what sample `k` did ([`RtPlant::report`]).
    pub(super) fn report<P, C>(&self, plant: &mut P, controller: &C, k: usize, action: &Action<NU>)
    where
        P: RtPlant<NX, NU>,
        C: Controller<NX, NU>,
    {
        plant.report(&SampleReport {
            k,
            x: &self.x,
            u: &action.u,
            failed: action.failure.is_some(),
            solve_time: action.solve_time,
            plan: controller.plan_view(),
            prediction: controller.prediction(),
            stats: &self.stats,
            guarantee: controller.guarantee(),
        });
    }

    /// [`LoopState::measure`]'s reading and checks.
    fn read<M, P>(
        &mut self,
        plant: &mut P,
        k: usize,
        x0: &SVector<f64, NX>,
        settings: &SchedulerSettings,
    ) -> Result<SVector<f64, NX>, PlantIoError>
    where
        M: DynamicsModel<NX, NU, NPOS>,
        P: RtPlant<NX, NU>,
    {
        let read = if k == 0 { Ok(*x0) } else { plant.read(k) };
        match read {
            Ok(x) if M::plausible(&x, settings.state_tolerance) => {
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
        Ok(self.predictor.predicted::<M, NPOS>(M::SAMPLE_PERIOD))
    }

    /// The input to send: the safe input in place of a non-finite one, then clamped to
    /// the box (both counted).
    pub(super) fn checked<M>(&mut self, u: SVector<f64, NU>) -> SVector<f64, NU>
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

    /// Sends sample `k`'s input to the plant after [`LoopState::checked`] (the action
    /// records what was sent) and records its latency from the sample's due time.
    pub(super) fn send<M, P>(
        &mut self,
        plant: &mut P,
        k: usize,
        action: &mut Action<NU>,
        clock: &WallClock,
    ) -> Result<(), PlantIoError>
    where
        M: DynamicsModel<NX, NU, NPOS>,
        P: RtPlant<NX, NU>,
    {
        action.u = self.checked::<M>(action.u);
        plant.apply(k, &action.u)?;
        self.timing.latency.push(
            Instant::now()
                .saturating_duration_since(clock.due(k))
                .as_secs_f64(),
        );
        Ok(())
    }

    /// Takes a finished job from the worker, if one is back; then counts a miss when the
    /// deadline of the job still in flight is this sample (a plan is expected every m
    /// samples: each deadline that passes without it is a miss).
    pub(super) fn collect(
        &mut self,
        from_worker: &Receiver<Done<J>>,
        k: usize,
        m: usize,
    ) -> Result<(), PlantIoError> {
        if self.switch.in_flight().is_some() {
            match from_worker.try_recv() {
                Ok(d) => self.switch.answer(d),
                Err(TryRecvError::Empty) => {}
                Err(TryRecvError::Disconnected) => {
                    return Err(PlantIoError::Protocol("the solver thread ended".to_owned()));
                }
            }
        }
        if let Some(deadline) = self.switch.in_flight()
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
    pub(super) fn adopt<C>(
        &mut self,
        smooth: &mut C,
        k: usize,
        due_time: impl Fn(usize) -> Instant,
        action: &mut Action<NU>,
    ) where
        C: SolvesAhead<NX, NU, NPOS, Job = J>,
    {
        let Some(d) = self.switch.due(k, |d| d.job.due()) else {
            return;
        };
        let Done {
            mut job,
            finished,
            wall,
        } = d;
        let due = job.due();
        let due_at = due_time(due);
        let slack = if finished <= due_at {
            (due_at - finished).as_secs_f64()
        } else {
            -(finished - due_at).as_secs_f64()
        };
        self.timing.solve_slack.push((due, slack));
        self.solve_walls.push(wall);
        let outcome = job.outcome();
        action.solve_time = Some(outcome.time);
        action.slack_used = outcome.slack_used;
        action.failure = outcome.failure;
        if smooth.adopt_job(&mut job) {
            self.consecutive = 0;
            self.hold = None;
        } else {
            self.consecutive += 1;
        }
        self.switch.recycle(job);
    }

    /// Sends the next job (due m samples on) when none is in flight or waiting.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn request<C>(
        &mut self,
        smooth: &mut C,
        to_worker: &SyncSender<J>,
        k: usize,
        x: &SVector<f64, NX>,
        m: usize,
        samples: usize,
        delay: Option<SolveDelay>,
    ) -> Result<(), PlantIoError>
    where
        C: SolvesAhead<NX, NU, NPOS, Job = J>,
    {
        let Some((mut job, due)) = self.switch.request(k, m) else {
            return Ok(());
        };
        smooth.prepare_job(k, due, x, &mut job);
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
        Ok(())
    }

    /// The input of sample `k`: the plan with feedback, or safe mode (level 1: tube
    /// feedback to the held plan state, saturated; level 2, or a lost link: the model's
    /// safe input), counted.
    pub(super) fn input<C>(
        &mut self,
        smooth: &C,
        k: usize,
        x: &SVector<f64, NX>,
        settings: &SchedulerSettings,
    ) -> SVector<f64, NU>
    where
        C: SolvesAhead<NX, NU, NPOS>,
    {
        let max_misses = settings.max_misses;
        if self.lost_run >= settings.max_lost {
            // The link is lost: nothing the plan says can be trusted to fit the robot.
            self.stats.link_safe_samples += 1;
            self.safe_from.get_or_insert(k);
            return SVector::from(<C::Model as DynamicsModel<NX, NU, NPOS>>::SAFE_INPUT);
        }
        let used_up = smooth.plan_used_up(k);
        let level = if self.consecutive >= 2 * max_misses || (self.consecutive > 0 && used_up) {
            2
        } else if self.consecutive >= max_misses {
            1
        } else {
            0
        };
        let safe = SVector::from(<C::Model as DynamicsModel<NX, NU, NPOS>>::SAFE_INPUT);
        let u = match level {
            0 => smooth.control(k, x),
            1 => smooth.hold(k, x, &mut self.hold),
            _ => safe,
        };
        if level > 0 {
            self.stats.safe_mode_samples[level - 1] += 1;
        }
        u
    }
}
