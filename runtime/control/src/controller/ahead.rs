//! Controllers that solve ahead (Algorithm 2), as the real-time scheduler drives them: the
//! loop prepares a job from the sampled state at a switch sample, a solver answers it on
//! the scheduler's worker thread by the job's due sample, and the loop takes the answer
//! over then (`controller::smooth::Switch` is the switching, one place for the
//! in-thread step and the scheduler). A new kind that solves ahead implements
//! [`SolvesAhead`] and [`crate::scheduler::run_retargeted`] runs it.

use nalgebra::SVector;

use super::smooth::SolveOutcome;
use super::{Controller, Failure, Retarget};

/// One solve's request and answer, preallocated and moved between the loop and the solver.
pub trait AheadJob {
    /// An empty job of horizon `n`.
    fn new(n: usize) -> Self;
    /// The sample its answer is for.
    fn due(&self) -> usize;
    /// How its solve went.
    fn outcome(&self) -> &SolveOutcome;
}

/// What answers jobs (on the scheduler's worker thread).
pub trait AheadSolver<J> {
    /// Solves `job`, writing its answer and outcome.
    fn solve(&mut self, job: &mut J);
}

/// A controller that solves ahead: the smooth controller (OCP 2) and the time-triggered
/// controller (OCP 1, its answer m samples late).
pub trait SolvesAhead<const NX: usize, const NU: usize, const NPOS: usize>:
    Controller<NX, NU> + Retarget<NX, NU, NPOS>
{
    /// Its jobs.
    type Job: AheadJob + Send;
    /// Its solver, moved out to the worker thread.
    type Solver: AheadSolver<Self::Job> + Send;
    /// Samples per plan, m (a job is due m samples after its request).
    fn budget(&self) -> usize;
    /// The plan's horizon N (the jobs' size).
    fn horizon(&self) -> usize;
    /// Moves the solver out (`None` once taken).
    fn take_solver(&mut self) -> Option<Self::Solver>;
    /// The first plan from the first state at sample `k` before the clock starts (once):
    /// why it failed, and its wall time.
    fn initialise(
        &mut self,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> Option<(Option<Failure>, f64)>;
    /// Fills `job` for the answer due at `due` from the state `x` sampled at `k`.
    fn prepare_job(&mut self, k: usize, due: usize, x: &SVector<f64, NX>, job: &mut Self::Job);
    /// Takes over a solved job's answer (when it did not fail); whether the plan changed.
    fn adopt_job(&mut self, job: &mut Self::Job) -> bool;
    /// The law applied at sample `k` in state `x` while plans arrive.
    fn control(&self, k: usize, x: &SVector<f64, NX>) -> SVector<f64, NU>;
    /// Safe mode level 1 at sample `k`: feedback to a state held since it began (`hold`,
    /// set at its first sample), saturated.
    fn hold(
        &self,
        k: usize,
        x: &SVector<f64, NX>,
        hold: &mut Option<SVector<f64, NX>>,
    ) -> SVector<f64, NU>;
    /// Whether the current plan has no sample left at `k`.
    fn plan_used_up(&self, k: usize) -> bool;
}
