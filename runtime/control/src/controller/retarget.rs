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
    /// The controller's OCP 2 solver runs on the scheduler's worker thread, which does not
    /// take a new task yet.
    #[error(
        "the controller's OCP 2 solver is on a worker thread; retarget it before the loop starts"
    )]
    PlannerAway,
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
    /// [`RetargetError::PlannerAway`] for a smooth controller whose OCP 2 solver is on
    /// the scheduler's worker thread.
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

    /// Values of the model's online parameters. No model declares any yet (the
    /// parameters of `model.yaml` are constants of the generated code), so every name is
    /// refused.
    ///
    /// # Errors
    /// [`RetargetError::NotOnline`] naming the first parameter.
    fn set_parameters(&mut self, values: &[(&str, f64)]) -> Result<(), RetargetError> {
        match values.first() {
            Some(&(name, _)) => Err(RetargetError::NotOnline {
                model: <Self::Model as DynamicsModel<NX, NU, NPOS>>::NAME,
                name: name.to_owned(),
            }),
            None => Ok(()),
        }
    }
}

/// `task` with the name, start and run length of the task it replaces (what a run's
/// record names and how long it lasts do not change with the goal).
fn keep_run<const NX: usize, const NU: usize, const NPOS: usize>(
    task: Task<NX, NU, NPOS>,
    old: &Task<NX, NU, NPOS>,
) -> Task<NX, NU, NPOS> {
    task.with_name(old.name())
        .with_duration(old.default_duration())
        .with_start(old.initial_state())
}
