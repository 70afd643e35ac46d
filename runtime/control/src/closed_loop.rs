//! The closed loop, one sample at a time (Algorithms 1–2's outer loop): the one driver
//! that the simulator ([`crate::sim`]) and the real-time scheduler's two loops
//! ([`crate::scheduler::run`], [`crate::scheduler::run_direct`]) run. Each of them is a
//! [`LoopSide`]: how the state of a sample is measured, how the controller's action is
//! computed from it, how the input reaches the plant and what follows; the order of a
//! sample, the goals polled, and what is recorded are here, once.

use nalgebra::SVector;

use crate::controller::{Action, Controller};
use crate::model::DynamicsModel;
use crate::record::{Recorder, Run};
use crate::task::Task;

/// What a driver calls at each sample before the controller acts: it may hand the
/// controller a new task, set the one the run records and count (taken, refused).
pub(crate) type NewTask<'a, C, const NX: usize, const NU: usize, const NPOS: usize> =
    dyn FnMut(&mut C, usize, f64, &mut Option<Task<NX, NU, NPOS>>, &mut (usize, usize)) + 'a;

/// The tasks of a run: the first, the one followed since the last new one, the poll that
/// brings new ones, and how many were taken and refused.
pub(crate) struct Tasks<'a, 'b, C, const NX: usize, const NU: usize, const NPOS: usize> {
    /// The task the run starts with.
    pub first: &'a Task<NX, NU, NPOS>,
    /// The task followed since the last one taken (`None`: still the first).
    pub current: Option<Task<NX, NU, NPOS>>,
    /// New tasks taken, and refused.
    pub retargets: (usize, usize),
    /// Polled at each sample before the controller acts.
    pub poll: &'a mut NewTask<'b, C, NX, NU, NPOS>,
}

impl<'a, 'b, C, const NX: usize, const NU: usize, const NPOS: usize>
    Tasks<'a, 'b, C, NX, NU, NPOS>
{
    /// The tasks of a run that starts with `first` and polls `poll`.
    pub fn new(first: &'a Task<NX, NU, NPOS>, poll: &'a mut NewTask<'b, C, NX, NU, NPOS>) -> Self {
        Tasks {
            first,
            current: None,
            retargets: (0, 0),
            poll,
        }
    }

    /// The task followed now.
    pub fn followed(&self) -> &Task<NX, NU, NPOS> {
        self.current.as_ref().unwrap_or(self.first)
    }
}

/// The run `rec` recorded, its summary against the task followed last, with the tasks
/// taken and refused.
pub(crate) fn finish<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    rec: Recorder<M, NX, NU, NPOS>,
    tasks: &Tasks<'_, '_, C, NX, NU, NPOS>,
    controller: &C,
    seed: u64,
) -> Run<NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    let mut run = rec.finish(
        tasks.followed(),
        controller.name(),
        seed,
        controller.guarantee(),
    );
    (run.summary.retargets, run.summary.retargets_refused) = tasks.retargets;
    run
}

/// One kind of closed loop: the plant's side of each sample and how the controller `C` is
/// asked for its action.
pub(crate) trait LoopSide<C, const NX: usize, const NU: usize> {
    /// What ends the run.
    type Error;
    /// The state of sample `k`, as recorded (the simulator's true state; the real-time
    /// loop's measured or predicted one). A real-time side waits for the sample's time.
    ///
    /// # Errors
    /// The plant cannot be read.
    fn measure(&mut self, k: usize) -> Result<SVector<f64, NX>, Self::Error>;
    /// The controller's action at sample `k`, time `t`, from the state `x` (a side may give
    /// the controller another: a noisy or predicted one).
    ///
    /// # Errors
    /// The solver's side of the loop failed (its thread ended).
    fn act(
        &mut self,
        controller: &mut C,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> Result<Action<NU>, Self::Error>;
    /// Applies the action's input over sample `k` (a side may change it first: the link's
    /// checks, an injected fault; what it sets is what is recorded).
    ///
    /// # Errors
    /// The plant cannot take it.
    fn apply(&mut self, k: usize, action: &mut Action<NU>) -> Result<(), Self::Error>;
    /// After sample `k` is recorded: the lost-measurement predictor learns the input
    /// applied, the controller prepares the next sample.
    fn after(&mut self, controller: &mut C, k: usize, action: &Action<NU>);
}

/// Runs `samples` samples of the closed loop of `side`: at each, the state, a new task if
/// one comes, the action, the input applied, the record; the last sample (`k = samples`)
/// records the final state only.
///
/// # Errors
/// The side's, which end the run (what was recorded stays in `rec`).
pub(crate) fn run<M, C, S, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    side: &mut S,
    samples: usize,
    tasks: &mut Tasks<'_, '_, C, NX, NU, NPOS>,
    rec: &mut Recorder<M, NX, NU, NPOS>,
) -> Result<(), S::Error>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    S: LoopSide<C, NX, NU>,
{
    let dt = M::SAMPLE_PERIOD;
    for k in 0..=samples {
        let t = k as f64 * dt;
        let x = side.measure(k)?;
        if k == samples {
            rec.record(k, t, &x, None, None, tasks.followed());
            break;
        }
        (tasks.poll)(controller, k, t, &mut tasks.current, &mut tasks.retargets);
        let mut action = side.act(controller, k, t, &x)?;
        side.apply(k, &mut action)?;
        rec.record(k, t, &x, Some(&action.u), Some(&action), tasks.followed());
        rec.predicted(controller.prediction(), k);
        rec.log(controller.plan_view(), controller.prediction());
        side.after(controller, k, &action);
    }
    Ok(())
}
