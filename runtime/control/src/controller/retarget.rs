//! Goals, targets, references and parameters that change while the robot runs: each
//! controller takes a new [`Task`] between steps ([`Retarget::set_task`]) and plans for it
//! from its next solve on, its equilibrium input, terminal ingredients and (smooth) tube
//! designed anew at the new goal. The typed setters check the new goal against the model
//! exactly as the command line's `--goal`, `--target` and `--reference` do, and refuse it
//! with the same [`TaskError`] (the controller then keeps its task).

use crate::model::DynamicsModel;
use crate::task::{Task, TaskError};
use nalgebra::SVector;

/// Why a retarget was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RetargetError {
    /// The goal, target or reference does not suit the model.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// A parameter that the model does not declare online.
    #[error(
        "parameter `{name}`: model `{model}` declares no online parameters (its parameters are constants of the generated code)"
    )]
    NotOnline {
        /// The model.
        model: &'static str,
        /// The name given.
        name: String,
    },
}

/// A controller whose task can be replaced between steps.
pub trait Retarget<const NX: usize, const NU: usize, const NPOS: usize> {
    /// The controller's model.
    type Model: DynamicsModel<NX, NU, NPOS>;

    /// The task followed now.
    fn task(&self) -> &Task<NX, NU, NPOS>;

    /// Replaces the task: the next solve plans for it.
    ///
    /// # Errors
    /// A controller may refuse a task (none of today's does: the typed setters below check
    /// it first).
    fn set_task(&mut self, task: Task<NX, NU, NPOS>) -> Result<(), RetargetError>;

    /// A goal over named states (the others free), as `--goal NAME=V,…`.
    ///
    /// # Errors
    /// The goal's [`TaskError`] (unknown state, outside the box, no equilibrium).
    fn set_goal(&mut self, goal: &[(&str, f64)]) -> Result<(), RetargetError> {
        let task = Task::goal_checked::<Self::Model>(goal)?;
        self.set_task(keep_run(task, self.task()))
    }

    /// The endpoint's goal, as `--target x,y[,z]`.
    ///
    /// # Errors
    /// The target's [`TaskError`] (outside the box, not reachable).
    fn set_target(&mut self, target: &SVector<f64, NPOS>) -> Result<(), RetargetError> {
        let task = Task::reach_checked::<Self::Model>(*target)?;
        self.set_task(keep_run(task, self.task()))
    }

    /// A reference table (CSV text, header `t` then state or `endpoint_*` names; times
    /// are run times, the last row held after the table's end), as `--reference`.
    ///
    /// # Errors
    /// The table's [`TaskError`].
    fn set_reference(&mut self, csv: &str) -> Result<(), RetargetError> {
        let task = Task::reference_checked::<Self::Model>(csv)?;
        self.set_task(keep_run(task, self.task()))
    }

    /// Values of the model's online parameters, held over the horizon from the next solve
    /// on (the others keep the values they were held at, else their nominal ones; a
    /// schedule the task had is replaced), as `--param`.
    ///
    /// # Errors
    /// [`RetargetError::NotOnline`] for a model without online parameters; the values'
    /// [`TaskError::BadParameter`] (not an online parameter, outside its range).
    fn set_parameters(&mut self, values: &[(&str, f64)]) -> Result<(), RetargetError> {
        let online = <Self::Model as DynamicsModel<NX, NU, NPOS>>::ONLINE_PARAMS;
        if online.is_empty()
            && let Some(&(name, _)) = values.first()
        {
            return Err(RetargetError::NotOnline {
                model: <Self::Model as DynamicsModel<NX, NU, NPOS>>::NAME,
                name: name.to_owned(),
            });
        }
        let held = self
            .task()
            .parameters()
            .with_held::<Self::Model, NX, NU, NPOS>(values)?;
        let task: Task<NX, NU, NPOS> = self.task().clone().with_parameters(held);
        self.set_task(task)
    }
}

/// `task` with the name, start, run length and online parameters of the task it replaces
/// (what a run's record names, how long it lasts and where its obstacles are do not change
/// with the goal): what a [`TaskSource`] of new goals hands the driver.
pub fn keep_run<const NX: usize, const NU: usize, const NPOS: usize>(
    task: Task<NX, NU, NPOS>,
    old: &Task<NX, NU, NPOS>,
) -> Task<NX, NU, NPOS> {
    task.with_name(old.name())
        .with_duration(old.default_duration())
        .with_start(old.initial_state())
        .with_parameters(old.parameters().clone())
}

/// New tasks that arrive while a run goes on (a script of goal changes, a topic of a
/// robot's middleware). The closed-loop drivers ([`crate::sim::simulate_retargeted`],
/// [`crate::scheduler::run_retargeted`], [`crate::scheduler::run_direct_retargeted`]) poll
/// it once per sample, before the controller steps, and hand what comes to
/// [`Retarget::set_task`]: the step of that sample already plans for it.
pub trait TaskSource<const NX: usize, const NU: usize, const NPOS: usize> {
    /// The task to follow from sample `k` (run time `t`) on, when a new one has come.
    fn poll(&mut self, k: usize, t: f64) -> Option<Task<NX, NU, NPOS>>;
}

/// No new tasks: the run follows its first task throughout.
#[derive(Debug, Clone, Copy, Default)]
pub struct FixedTask;

impl<const NX: usize, const NU: usize, const NPOS: usize> TaskSource<NX, NU, NPOS> for FixedTask {
    fn poll(&mut self, _k: usize, _t: f64) -> Option<Task<NX, NU, NPOS>> {
        None
    }
}

/// Tasks that take over at given run times (`--goal-at T:NAME=V,…` of `smpc simulate` and
/// `smpc run`), each checked against the model when it is added, so that a run never
/// starts with a goal it would refuse later.
#[derive(Debug, Clone, Default)]
pub struct TaskSchedule<const NX: usize, const NU: usize, const NPOS: usize> {
    /// (time, task), sorted by time.
    items: Vec<(f64, Task<NX, NU, NPOS>)>,
    next: usize,
}

impl<const NX: usize, const NU: usize, const NPOS: usize> TaskSchedule<NX, NU, NPOS> {
    /// An empty schedule.
    pub fn new() -> Self {
        TaskSchedule {
            items: Vec::new(),
            next: 0,
        }
    }

    /// Adds `task` from run time `t` on (a later entry at the same time replaces the
    /// earlier one when both are due at one sample: the last added wins).
    pub fn push(&mut self, t: f64, task: Task<NX, NU, NPOS>) {
        let at = self.items.partition_point(|(s, _)| *s <= t);
        self.items.insert(at, (t, task));
    }

    /// A goal over named states from run time `t` on, checked as `--goal` is; the task's
    /// name, start and length are `base`'s (a run keeps its name and length).
    ///
    /// # Errors
    /// The goal's [`TaskError`].
    pub fn push_goal<M: DynamicsModel<NX, NU, NPOS>>(
        &mut self,
        t: f64,
        goal: &[(&str, f64)],
        base: &Task<NX, NU, NPOS>,
    ) -> Result<(), TaskError> {
        let task = Task::goal_checked::<M>(goal)?;
        self.push(t, keep_run(task, base));
        Ok(())
    }

    /// The number of tasks scheduled.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

impl<const NX: usize, const NU: usize, const NPOS: usize> TaskSource<NX, NU, NPOS>
    for TaskSchedule<NX, NU, NPOS>
{
    /// The last task whose time has come (half a microsecond early counts: run times are
    /// k·δ), once.
    fn poll(&mut self, _k: usize, t: f64) -> Option<Task<NX, NU, NPOS>> {
        let mut due = None;
        while let Some((s, _)) = self.items.get(self.next)
            && *s <= t + 5e-7
        {
            due = Some(self.next);
            self.next += 1;
        }
        due.map(|i| self.items[i].1.clone())
    }
}

/// What a driver does with a polled task: hands it to the controller and, when taken,
/// makes it the task the run records (its error and cost are against the goal followed).
/// Counts both ways in `counts` (taken, refused).
pub(crate) fn take_new_task<C, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    source: &mut dyn TaskSource<NX, NU, NPOS>,
    k: usize,
    t: f64,
    current: &mut Option<Task<NX, NU, NPOS>>,
    counts: &mut (usize, usize),
) where
    C: Retarget<NX, NU, NPOS>,
{
    if let Some(task) = source.poll(k, t) {
        match controller.set_task(task.clone()) {
            Ok(()) => {
                *current = Some(task);
                counts.0 += 1;
            }
            Err(_) => counts.1 += 1,
        }
    }
}
