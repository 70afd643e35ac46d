//! The lost-measurement rule, one for every loop (the simulator, the real-time scheduler,
//! the Python package's `Controller.step`): a measured state is taken when it is
//! [`ModelOps::plausible`](crate::model::ModelOps::plausible) — finite, and outside the state box by at most a tolerance of the box's
//! width — and otherwise never given to the controller: the model's one-sample prediction
//! (RK4, [`crate::model::ModelOps::rk4`]) from the last state taken and the input applied since
//! replaces it (before any, the task's initial state), and the loop counts it.

use nalgebra::SVector;

use crate::model::DynamicsModel;

/// The fraction of a state bound's range by which a measured state may lie outside the
/// box before it is refused (`smpc run --state-tolerance`'s default).
pub const STATE_TOLERANCE: f64 = 0.05;

/// The last state a loop took and the input it applied from it: what the model predicts
/// a lost or refused state from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatePredictor<const NX: usize, const NU: usize> {
    last: Option<(SVector<f64, NX>, SVector<f64, NU>)>,
    /// The state used before any was taken (the task's initial state).
    initial: SVector<f64, NX>,
}

impl<const NX: usize, const NU: usize> StatePredictor<NX, NU> {
    /// A predictor that knows only the task's `initial` state.
    pub fn new(initial: SVector<f64, NX>) -> Self {
        StatePredictor {
            last: None,
            initial,
        }
    }

    /// The state to give the controller for a measurement `x` (`None`: lost): `x` when it
    /// is [`ModelOps::plausible`](crate::model::ModelOps::plausible) with `tolerance`, else the prediction. The flag says whether the
    /// prediction replaced it.
    pub fn state<M, const NPOS: usize>(
        &self,
        x: Option<&SVector<f64, NX>>,
        tolerance: f64,
        dt: f64,
    ) -> (SVector<f64, NX>, bool)
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        match x {
            Some(x) if M::plausible(x, tolerance) => (*x, false),
            _ => (self.predicted::<M, NPOS>(dt), true),
        }
    }

    /// The model's prediction of the state one sample `dt` after the last one taken, under
    /// the input applied from it (the initial state before any).
    pub fn predicted<M, const NPOS: usize>(&self, dt: f64) -> SVector<f64, NX>
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        match self.last {
            Some((x, u)) => M::rk4(&x, &u, dt, crate::dynamics::RK4_SUBSTEPS),
            None => self.initial,
        }
    }

    /// The input applied from the last state taken, if one was.
    pub(crate) fn last_input(&self) -> Option<SVector<f64, NU>> {
        self.last.map(|(_, u)| u)
    }

    /// Records the state given to the controller and the input applied from it.
    pub fn applied(&mut self, x: SVector<f64, NX>, u: SVector<f64, NU>) {
        self.last = Some((x, u));
    }
}
