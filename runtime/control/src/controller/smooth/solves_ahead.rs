//! The smooth controller as the real-time scheduler drives it ([`SolvesAhead`]): its jobs,
//! its planner on the worker thread, and safe mode's hold law (tube feedback to the plan
//! state where safe mode began).

use super::*;
use crate::controller::ahead::SolvesAhead;

impl<M, L, I, const NX: usize, const NU: usize, const NPOS: usize> SolvesAhead<NX, NU, NPOS>
    for Smooth<M, L, I, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU> + Send,
    I: Ocp2Layout<NX, NU>,
{
    type Job = Job<NX, NU, NPOS>;
    type Solver = Planner<M, L, NX, NU, NPOS>;

    fn budget(&self) -> usize {
        self.m()
    }
    fn horizon(&self) -> usize {
        Smooth::horizon(self)
    }
    fn take_solver(&mut self) -> Option<Self::Solver> {
        self.take_planner()
    }
    fn initialise(
        &mut self,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> Option<(Option<Failure>, f64)> {
        Smooth::initialise(self, k, t, x)
    }
    fn prepare_job(&mut self, k: usize, due: usize, x: &SVector<f64, NX>, job: &mut Self::Job) {
        Smooth::prepare(self, k, due, x, job);
    }
    fn adopt_job(&mut self, job: &mut Self::Job) -> bool {
        Smooth::adopt(self, job)
    }
    fn control(&self, k: usize, x: &SVector<f64, NX>) -> SVector<f64, NU> {
        Smooth::control(self, k, x)
    }
    /// Tube feedback u = sat(K(x − x_hold)) to the plan state where safe mode began.
    fn hold(
        &self,
        k: usize,
        x: &SVector<f64, NX>,
        hold: &mut Option<SVector<f64, NX>>,
    ) -> SVector<f64, NU> {
        let i = (k - self.plan.start).min(Smooth::horizon(self));
        let target = *hold.get_or_insert(self.plan.x[i]);
        M::clamp_input(&(self.tube.lqr.k * (x - target)))
    }
    fn plan_used_up(&self, k: usize) -> bool {
        k >= self.plan.start + Smooth::horizon(self)
    }
}
