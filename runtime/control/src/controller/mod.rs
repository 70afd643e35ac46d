//! Controllers (Algorithms 1–2): one trait, driven by the simulator and by the
//! real-time scheduler.
//!
//! * [`ideal::Ideal`] — OCP 1 solved to convergence at every sample, applied at once.
//! * [`time_triggered::TimeTriggered`] — the same OCP 1, its answer available m samples
//!   after the state was sampled; the previous input is held meanwhile.
//! * [`smooth::Smooth`] — Algorithm 2: the stored plan with tube feedback, OCP 2 solved
//!   ahead from the predicted set.

pub mod ahead;
pub mod ideal;
pub mod registry;
pub mod retarget;
pub mod rti;
pub mod smooth;
pub mod time_triggered;

use nalgebra::SVector;

pub use registry::{AnyController, ControllerKind, ControllerSettings};
pub use retarget::{Retarget, RetargetError};

/// What a controller did at one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action<const NU: usize> {
    /// The input applied over the next sample.
    pub u: SVector<f64, NU>,
    /// Wall time of the solve that finished at this sample, if one did \[s\].
    pub solve_time: Option<f64>,
    /// Wall time of the preparation phase run for this sample before its state was
    /// measured (RTI: linearisation, the QP from the predicted state, K₀), if one ran \[s\]:
    /// with [`Action::solve_time`] (the feedback phase) the sample's whole cost.
    pub preparation_time: Option<f64>,
    /// Whether the terminal slack of that solve was used (σ > [`SLACK_USED`]).
    pub slack_used: bool,
    /// Why that solve failed, when it did and the documented fallback was applied.
    pub failure: Option<Failure>,
}

impl<const NU: usize> Action<NU> {
    /// The input `u` with no solve finished at this sample.
    #[must_use]
    pub fn input(u: SVector<f64, NU>) -> Self {
        Action {
            u,
            solve_time: None,
            preparation_time: None,
            slack_used: false,
            failure: None,
        }
    }

    /// Whether the solve that finished at this sample failed and the fallback was applied.
    pub fn fallback(&self) -> bool {
        self.failure.is_some()
    }
}

/// Why a solve failed: its status, counted per kind in `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    /// OCP 1's SQP ended with this status (the ideal and time-triggered controllers' solves,
    /// the smooth controller's first plan).
    Ocp1(crate::ocp::Ocp1Status),
    /// OCP 2 failed in the Riccati solver and in its Clarabel backup, with Clarabel's status.
    Ocp2(crate::qp::QpStatus),
    /// Injected by a fault.
    Injected,
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Failure::Ocp1(s) => write!(f, "OCP 1 {s:?}"),
            Failure::Ocp2(s) => write!(f, "OCP 2 {s:?}"),
            Failure::Injected => f.write_str("injected failure"),
        }
    }
}

/// σ above this counts as a use of the terminal slack.
pub const SLACK_USED: f64 = 1e-6;

/// A controller of a model with NX states and NU inputs.
pub trait Controller<const NX: usize, const NU: usize> {
    /// Name (`ideal`, `rti`, `time-triggered`, `smooth`).
    fn name(&self) -> &'static str;
    /// The input for sample `k` at time `t` with measured state `x`.
    fn step(&mut self, k: usize, t: f64, x: &SVector<f64, NX>) -> Action<NU>;

    /// The predicted set made most recently (Lemma 3: the sample it is for, centre x̂,
    /// radius r_m); `None` for controllers that do not predict.
    fn prediction(&self) -> Option<Prediction<NX>> {
        None
    }

    /// The plan this controller applies or is computing (its predicted trajectory), with
    /// the sample of its stage 0; `None` before the first plan.
    fn plan_view(&self) -> Option<PlanView<'_, NX>> {
        None
    }

    /// Whether the robust guarantee holds (tube controllers); `None` for the others.
    fn guarantee(&self) -> Option<Guarantee> {
        None
    }

    /// Fault injection: the next solve this controller makes fails, and its documented
    /// fallback runs.
    fn inject_solve_failure(&mut self);

    /// The preparation phase of the next sample, run once this sample's input is sent
    /// (RTI: the plan shifted and linearised, so that [`Controller::step`] is the feedback
    /// phase alone). Controllers without one do nothing; one that needs it and was not
    /// given it runs it at the start of its next step.
    fn prepare(&mut self) {}

    /// Computes the first plan from the first state `x` at time `t` before a real-time
    /// loop's clock starts (the ideal controllers' cold OCP 1, the smooth controller's
    /// Algorithm 2 "Require" step); the first [`Controller::step`], which must be given
    /// the same state, then applies it. Returns its failure, if it failed. The simulator
    /// does not call it (its first step makes the plan, and records its solve time).
    fn first_plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Option<Failure> {
        let _ = (t, x);
        None
    }
}

/// A controller's plan: the states of its stages, stage 0 at sample `start`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanView<'a, const NX: usize> {
    /// Sample of stage 0.
    pub start: usize,
    /// The states x*₀ … x*_N.
    pub x: &'a [SVector<f64, NX>],
}

/// A predicted set {x : ‖x − x̂‖ ≤ r_m} for a sample (Lemma 3), checked for containment
/// when that sample comes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction<const NX: usize> {
    /// Sample the prediction is for.
    pub k: usize,
    /// x̂.
    pub x_hat: SVector<f64, NX>,
    /// r_m.
    pub radius: f64,
}

/// The robust guarantee of a tube controller, as written to `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Guarantee {
    /// Theorem 1 holds, the tube fits and no tightening was capped.
    pub holds: bool,
    /// Theorem 1 (33) and (34), (34) in the paper's or the closed-loop form.
    pub theorem1_holds: bool,
    /// `"certified"` or `"first-order"` ([`crate::tube::TubeKind`]): a first-order tube
    /// (no certified one fits) is a margin, never a guarantee.
    pub tube: &'static str,
    /// The tube's tightening fits the bounds.
    pub tube_fits: bool,
    /// Some tightening was capped during the run.
    pub tightening_capped: bool,
    /// η₁ the tube was designed for.
    pub eta: f64,
    /// r_m of the design.
    pub r_m: f64,
    /// The plant's disturbance bound is above the η the tube was designed for (set by the
    /// caller that knows the plant; `holds` is then false).
    pub disturbance_exceeds_design: bool,
}

/// The failure an OCP 1 status is (`None` for converged or at the iteration limit, whose
/// iterate is the best available and is applied).
pub(crate) fn ocp1_failure(status: crate::ocp::Ocp1Status) -> Option<Failure> {
    use crate::ocp::Ocp1Status;
    match status {
        Ocp1Status::Converged | Ocp1Status::MaxIterations => None,
        s => Some(Failure::Ocp1(s)),
    }
}

/// Weight of the terminal cost on the endpoint, relative to the stage weight Q.
pub const TERMINAL_WEIGHT_FACTOR: f64 = 10.0;
/// Radius ε of the terminal ellipsoid on the endpoint \[m\].
pub const TERMINAL_RADIUS: f64 = 0.1;
/// Weight of the exact-penalty terminal slack σ.
pub const SLACK_WEIGHT: f64 = 100.0;
