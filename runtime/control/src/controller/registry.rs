//! The one registry of controller kinds: [`ControllerKind`] names them (Algorithm 1's ideal
//! and time-triggered controllers, the real-time iteration, Algorithm 2), [`ControllerSettings`]
//! holds every kind's settings and [`AnyController::build`] is the one factory that the
//! command line, the Python package, campaigns and the real-time loops use
//! ([`crate::scheduler::run_any`] drives whichever kind it is given).
//!
//! A new kind is a variant here (its name, its budget, its factory arm, its delegation
//! arm) and its module beside [`super::ideal`]; nothing else lists the kinds.

use std::str::FromStr;

use nalgebra::SVector;

use crate::controller::ideal::IdealController;
use crate::controller::retarget::{Retarget, RetargetError};
use crate::controller::rti::{self, RtiController};
use crate::controller::smooth::{SmoothController, SmoothSettings};
use crate::controller::time_triggered::TimeTriggeredController;
use crate::controller::{Action, Controller, Failure, Guarantee, PlanView, Prediction};
use crate::model::DynamicsModel;
use crate::settings::{IdealSettings, SetupError, TimeTriggeredSettings};
use crate::task::Task;

/// The controller kinds, by the names the command line and the run files use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControllerKind {
    /// OCP 1 to convergence at every sample, applied at once (no delay).
    Ideal,
    /// One SQP iteration of OCP 1 per sample (acados' real-time iteration), no delay.
    Rti,
    /// OCP 1, its answer m samples late (Algorithm 1 on a real computer).
    TimeTriggered,
    /// Algorithm 2: the plan with tube feedback, OCP 2 solved ahead.
    Smooth,
}

impl ControllerKind {
    /// Every kind, in the order of `smpc demo`'s table.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Ideal,
        ControllerKind::TimeTriggered,
        ControllerKind::Smooth,
        ControllerKind::Rti,
    ];

    /// The name (`ideal`, `rti`, `time-triggered`, `smooth`).
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Ideal => "ideal",
            ControllerKind::Rti => "rti",
            ControllerKind::TimeTriggered => "time-triggered",
            ControllerKind::Smooth => "smooth",
        }
    }

    /// The samples of computation a solve of this kind may take before its answer is
    /// applied: m for the time-triggered and smooth controllers, one sample for the
    /// controllers that solve between state and input.
    pub fn budget_samples(self, settings: &ControllerSettings) -> usize {
        match self {
            ControllerKind::Ideal | ControllerKind::Rti => 1,
            ControllerKind::TimeTriggered => settings.time_triggered.delay,
            ControllerKind::Smooth => settings.smooth.m,
        }
    }

    /// Whether its solves run ahead on a worker thread in a real-time loop (the smooth
    /// controller's OCP 2, the time-triggered controller's OCP 1: both
    /// [`crate::controller::ahead::SolvesAhead`]); the others solve in the loop, between
    /// state and input.
    pub fn solves_ahead(self) -> bool {
        matches!(self, ControllerKind::Smooth | ControllerKind::TimeTriggered)
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is no controller kind.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown controller `{0}` (controllers: ideal, rti, time-triggered, smooth)")]
pub struct UnknownController(pub String);

impl FromStr for ControllerKind {
    type Err = UnknownController;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ControllerKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownController(s.to_owned()))
    }
}

/// The settings of every controller kind, from one horizon, budget and OCP 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerSettings {
    /// The smooth controller (horizon, m, η of its tube, OCP 1 of its first plan).
    pub smooth: SmoothSettings,
    /// The ideal and RTI controllers.
    pub ideal: IdealSettings,
    /// The time-triggered controller.
    pub time_triggered: TimeTriggeredSettings,
}

impl ControllerSettings {
    /// Every kind's settings from the smooth controller's: the same horizon and OCP 1,
    /// and the time-triggered controller's delay = its budget m.
    pub fn from_smooth(smooth: SmoothSettings) -> Self {
        ControllerSettings {
            smooth,
            ideal: IdealSettings {
                horizon: smooth.horizon,
                ocp1: smooth.ocp1,
            },
            time_triggered: TimeTriggeredSettings {
                horizon: smooth.horizon,
                delay: smooth.m,
                ocp1: smooth.ocp1,
            },
        }
    }

    /// Model `M`'s defaults ([`SmoothSettings::for_model`]).
    #[must_use]
    pub fn for_model<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >() -> Self {
        Self::from_smooth(SmoothSettings::for_model::<M, NX, NU, NPOS>())
    }
}

/// A controller of any kind for model `M`: the one type the loops, the command line and the
/// Python package hold.
#[allow(clippy::large_enum_variant)]
pub enum AnyController<M, const NX: usize, const NU: usize, const NPOS: usize>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// [`ControllerKind::Ideal`].
    Ideal(IdealController<M, NX, NU, NPOS>),
    /// [`ControllerKind::Rti`].
    Rti(RtiController<M, NX, NU, NPOS>),
    /// [`ControllerKind::TimeTriggered`].
    TimeTriggered(TimeTriggeredController<M, NX, NU, NPOS>),
    /// [`ControllerKind::Smooth`].
    Smooth(Box<SmoothController<M, NX, NU, NPOS>>),
}

/// `$body` with `$c` bound to the controller inside whichever variant `$self` is (`mut`:
/// mutably).
macro_rules! each {
    ($self:expr, $c:ident => $body:expr) => {
        match $self {
            AnyController::Ideal($c) => $body,
            AnyController::Rti($c) => $body,
            AnyController::TimeTriggered($c) => $body,
            AnyController::Smooth(boxed) => {
                let $c = &**boxed;
                $body
            }
        }
    };
    (mut $self:expr, $c:ident => $body:expr) => {
        match $self {
            AnyController::Ideal($c) => $body,
            AnyController::Rti($c) => $body,
            AnyController::TimeTriggered($c) => $body,
            AnyController::Smooth(boxed) => {
                let $c = &mut **boxed;
                $body
            }
        }
    };
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> AnyController<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// The controller of `kind` for `task`, on layouts of the model's standard structure.
    ///
    /// # Errors
    /// The kind's settings out of range, or a structure its layouts cannot hold.
    pub fn build(
        kind: ControllerKind,
        task: Task<NX, NU, NPOS>,
        settings: &ControllerSettings,
    ) -> Result<Self, SetupError> {
        Ok(match kind {
            ControllerKind::Ideal => {
                AnyController::Ideal(IdealController::for_model(task, settings.ideal)?)
            }
            ControllerKind::Rti => {
                AnyController::Rti(rti::for_model::<M, NX, NU, NPOS>(task, settings.ideal)?)
            }
            ControllerKind::TimeTriggered => AnyController::TimeTriggered(
                TimeTriggeredController::for_model(task, settings.time_triggered)?,
            ),
            ControllerKind::Smooth => AnyController::Smooth(Box::new(SmoothController::for_model(
                task,
                settings.smooth,
            )?)),
        })
    }

    /// Its kind.
    pub fn kind(&self) -> ControllerKind {
        match self {
            AnyController::Ideal(_) => ControllerKind::Ideal,
            AnyController::Rti(_) => ControllerKind::Rti,
            AnyController::TimeTriggered(_) => ControllerKind::TimeTriggered,
            AnyController::Smooth(_) => ControllerKind::Smooth,
        }
    }

    /// The smooth controller, when it is one.
    pub fn as_smooth(&self) -> Option<&SmoothController<M, NX, NU, NPOS>> {
        match self {
            AnyController::Smooth(s) => Some(s),
            _ => None,
        }
    }
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> Controller<NX, NU>
    for AnyController<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    fn name(&self) -> &'static str {
        each!(self, c => Controller::name(c))
    }

    fn step(&mut self, k: usize, t: f64, x: &SVector<f64, NX>) -> Action<NU> {
        each!(mut self, c => Controller::step(c, k, t, x))
    }

    fn prediction(&self) -> Option<Prediction<NX>> {
        each!(self, c => Controller::prediction(c))
    }

    fn plan_view(&self) -> Option<PlanView<'_, NX>> {
        each!(self, c => Controller::plan_view(c))
    }

    fn guarantee(&self) -> Option<Guarantee> {
        each!(self, c => Controller::guarantee(c))
    }

    fn inject_solve_failure(&mut self) {
        each!(mut self, c => Controller::inject_solve_failure(c));
    }

    fn prepare(&mut self) {
        each!(mut self, c => Controller::prepare(c));
    }

    fn first_plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Option<Failure> {
        each!(mut self, c => Controller::first_plan(c, t, x))
    }
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> Retarget<NX, NU, NPOS>
    for AnyController<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    type Model = M;

    fn task(&self) -> &Task<NX, NU, NPOS> {
        each!(self, c => Retarget::task(c))
    }

    fn set_task(&mut self, task: Task<NX, NU, NPOS>) -> Result<(), RetargetError> {
        each!(mut self, c => Retarget::set_task(c, task))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_is_found_by_its_name_and_no_other_name_is() {
        for k in ControllerKind::ALL {
            assert_eq!(k.name().parse::<ControllerKind>(), Ok(k));
            assert_eq!(k.to_string(), k.name());
        }
        let e = "mpc".parse::<ControllerKind>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown controller `mpc` (controllers: ideal, rti, time-triggered, smooth)"
        );
    }
}
