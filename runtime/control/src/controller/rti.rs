//! The real-time-iteration controller (acados' RTI scheme on OCP 1, Eq. 9–10, with the
//! advanced step): one SQP iteration per sample instead of an SQP to convergence — the
//! ideal controller in [`Ideal::real_time_iteration`] mode.
//!
//! * Preparation phase, run once the input is sent and before the next state is measured
//!   ([`crate::ocp::Ocp1Solver::rti_prepare`]): the next state predicted from the measured
//!   one under the applied input, the plan shifted and anchored there, linearised with the
//!   Lagrangian Hessian, one QP from the predicted state (the Riccati solver, Clarabel the
//!   backup) with its full step, and the first input's sensitivity K₀ to the state.
//! * Feedback phase, once the state x is measured ([`crate::ocp::Ocp1Solver::rti_feedback`]):
//!   u = u₀ + K₀(x − x̂) clamped to the input box — the tangential predictor of the QP from
//!   x, a few hundred flops: the latency from state to input. Without a gain (the prepared
//!   QP failed or Clarabel answered it) the feedback runs one more SQP iteration from x.
//!
//! The first sample solves OCP 1 to convergence from the ideal controller's cold starts.
//! The solve time recorded is the feedback phase's; a failed QP keeps the shifted plan
//! (counted). Loops run the preparation after each input is sent
//! ([`super::Controller::prepare`]: the simulator and [`crate::scheduler::run_direct`],
//! which `smpc run --controller rti` uses); a step without it prepares first, with the
//! same result bit for bit.

use crate::model::DynamicsModel;
use crate::settings::{IdealSettings, SetupError};
use crate::task::Task;

use super::ideal::{Ideal, IdealController};

/// The RTI controller on a layout `L`.
pub type Rti<M, L, const NX: usize, const NU: usize, const NPOS: usize> = Ideal<M, L, NX, NU, NPOS>;

/// The RTI controller on a run-time layout: what [`for_model`] builds.
pub type RtiController<M, const NX: usize, const NU: usize, const NPOS: usize> =
    IdealController<M, NX, NU, NPOS>;

/// The RTI controller of model `M` for `task`, with the ideal controller's settings
/// (horizon and OCP 1).
///
/// # Errors
/// Settings out of range, or a structure the layout cannot hold.
pub fn for_model<M, const NX: usize, const NU: usize, const NPOS: usize>(
    task: Task<NX, NU, NPOS>,
    settings: IdealSettings,
) -> Result<RtiController<M, NX, NU, NPOS>, SetupError>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    Ok(IdealController::<M, NX, NU, NPOS>::for_model(task, settings)?.real_time_iteration())
}
