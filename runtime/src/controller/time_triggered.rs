//! Time-triggered MPC (Algorithm 1 with computation delay): OCP 1 is solved from the state
//! sampled at t_k, and its answer becomes available m samples later, at t_k + mδ, when the
//! next solve starts from the state sampled then. Until an answer arrives the previous input
//! is held; the answer's first input is then applied (late) and held for m samples.

use nalgebra::SVector;
use smooth_mpc_generated::DynamicsModel;

use super::ideal::Ideal;
use super::{Action, Controller, SLACK_USED};
use crate::ocp::{Ocp1Settings, Ocp1Status};
use crate::qp::Ocp2Layout;
use crate::task::Task;

/// OCP 1 with its answer m samples late.
pub struct TimeTriggered<M, L, const NX: usize, const NU: usize, const NPOS: usize> {
    inner: Ideal<M, L, NX, NU, NPOS>,
    delay: usize,
    held: SVector<f64, NU>,
    pending: Option<(SVector<f64, NU>, f64, bool, bool)>,
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> TimeTriggered<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// A time-triggered controller whose answers arrive `delay` (= m ≥ 1) samples late.
    ///
    /// # Errors
    /// When the layout does not fit OCP 1.
    pub fn new(
        layout: L,
        task: Task<NPOS>,
        settings: Ocp1Settings,
        delay: usize,
    ) -> Result<Self, crate::ocp::Ocp1Error> {
        Ok(TimeTriggered {
            inner: Ideal::new(layout, task, settings)?,
            delay: delay.max(1),
            held: SVector::zeros(),
            pending: None,
        })
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Controller<NX, NU>
    for TimeTriggered<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    fn name(&self) -> &'static str {
        "time-triggered"
    }

    fn inject_solve_failure(&mut self) {
        self.inner.inject_solve_failure();
    }

    fn step(&mut self, k: usize, t: f64, x: &SVector<f64, NX>) -> Action<NU> {
        let mut action = Action {
            u: self.held,
            solve_time: None,
            slack_used: false,
            fallback: false,
        };
        if k.is_multiple_of(self.delay) {
            // The answer of the solve started m samples ago arrives now.
            if let Some((u, time, slack, failed)) = self.pending.take() {
                if !failed {
                    self.held = u;
                }
                action = Action {
                    u: self.held,
                    solve_time: Some(time),
                    slack_used: slack,
                    fallback: failed,
                };
            }
            // A new solve starts from the state sampled now; its answer is due at k + m.
            let (status, time, sigma) = self.inner.plan(t, x);
            let ok = matches!(status, Ocp1Status::Converged | Ocp1Status::MaxIterations);
            self.pending = Some((
                self.inner.plan_inputs()[0],
                time,
                ok && sigma > SLACK_USED,
                !ok,
            ));
        }
        action
    }
}
