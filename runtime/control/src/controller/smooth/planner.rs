//! The OCP 2 solve of Algorithm 2 (Eq. 31–32): the job that travels between the control
//! loop and the solver, and the planner that owns the solvers (Riccati first, Clarabel the
//! backup).

use super::*;

/// One OCP 2 job: the request (due sample, x̂, r_m, the plan to linearise along) and the
/// answer, preallocated once and moved between the control loop and the solver.
#[derive(Debug, Clone, PartialEq)]
pub struct Job<const NX: usize, const NU: usize, const NPOS: usize> {
    /// A new task for the planner, and the tube designed at its goal (set by
    /// [`Retarget::set_task`] while the planner is on the worker thread; taken by the solve).
    pub retask: Option<Box<(Task<NX, NU, NPOS>, TubeDesign<NX, NU>)>>,
    /// Sample the answer is for.
    pub due: usize,
    /// Predicted state at `due`.
    pub x_hat: SVector<f64, NX>,
    /// Radius of the predicted set.
    pub r_m: f64,
    /// The plan being applied (linearisation trajectory, shifted to `due`).
    pub basis: Plan<NX, NU>,
    /// The answer (start = `due`).
    pub answer: Plan<NX, NU>,
    /// How the solve went.
    pub outcome: SolveOutcome,
}

impl<const NX: usize, const NU: usize, const NPOS: usize> Job<NX, NU, NPOS> {
    /// An empty job of horizon `n`.
    pub fn new(n: usize) -> Self {
        Job {
            retask: None,
            due: 0,
            x_hat: SVector::zeros(),
            r_m: 0.0,
            basis: Plan::zeros(n),
            answer: Plan::zeros(n),
            outcome: SolveOutcome::default(),
        }
    }
}

/// The OCP 2 solve of Algorithm 2 (Eq. 31–32) with layout `L`.
///
/// OCP 2 goes to the engine ([`OcpEngine`]): the Riccati interior-point solver
/// ([`crate::riccati`]); when that does not converge, the same QP filled into `L` and
/// solved by Clarabel (counted in [`Planner::backup_solves`]). Layouts with the initial
/// cone use Clarabel only. The Clarabel solver is built at the first solve either way, so
/// that a later backup solve allocates nothing.
pub struct Planner<M, L, const NX: usize, const NU: usize, const NPOS: usize> {
    pub(super) settings: SmoothSettings,
    pub(super) task: Task<NX, NU, NPOS>,
    pub(super) engine: OcpEngine<NX, NU, L>,
    pub(super) data: Ocp2Data<NX, NU>,
    pub(super) tube: TubeDesign<NX, NU>,
    /// The trajectory of the last linearisation (the shifted plan, its tail rolled out).
    pub(super) lin: Plan<NX, NU>,
    /// The candidate of recursive feasibility: from x̂, the shifted plan under its tube
    /// feedback on the linearised dynamics (inputs clamped to U).
    pub(super) candidate: Plan<NX, NU>,
    /// The model's constraint rows of OCP 2 (linearised at the plan, tightened by the tube).
    pub(super) cons: crate::constraints::ConstraintRows<NX, NU>,
    /// (A function pointer's marker: the planner moves to a worker thread whatever `M` is.)
    pub(super) _model: std::marker::PhantomData<fn() -> M>,
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Planner<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// The QP of the last solve (its pattern and values).
    pub fn qp(&self) -> &L {
        self.engine.layout()
    }

    /// The data of the last solve (linearisation, references, tightened bounds).
    pub fn data(&self) -> &Ocp2Data<NX, NU> {
        &self.data
    }

    /// Solves that the Riccati solver did not converge on and Clarabel answered instead.
    pub fn backup_solves(&self) -> usize {
        self.engine.backups()
    }

    /// The warm Clarabel solver, once the first solve has built it.
    pub fn qp_solver(&self) -> Option<&crate::qp::QpSolver> {
        self.engine.clarabel()
    }

    /// Solves the job: OCP 2 for `job.due` from x̂ with radius r_m, linearised along
    /// `job.basis` shifted to `job.due`; writes `job.answer` and `job.outcome`.
    pub fn solve(&mut self, job: &mut Job<NX, NU, NPOS>) {
        if let Some(retask) = job.retask.take() {
            (self.task, self.tube) = *retask;
        }
        let n = job.basis.v.len();
        let (dt, sub) = (self.settings.ocp1.dt, self.settings.ocp1.substeps);
        let (plan_x, plan_v) = (&job.basis.x, &job.basis.v);
        let xh = job.x_hat;
        let r_m = job.r_m;
        let due = job.due;
        // Linearisation trajectory: the current plan shifted to start at `due`, extended
        // by holding its last input.
        let shift = due.saturating_sub(job.basis.start);
        let start = Instant::now();
        let mut xl = xh;
        for j in 0..n {
            let src = shift + j;
            let ul = if src < n { plan_v[src] } else { plan_v[n - 1] };
            let (xa, ua) = match self.settings.linearise {
                Linearise::Plan => (if src <= n { plan_x[src.min(n)] } else { xl }, ul),
                Linearise::Point => (xh, plan_v[shift.min(n - 1)]),
            };
            let (xn, a, b) = M::rk4_with_jacobians(&xa, &ua, dt, sub);
            self.data.a[j] = a;
            self.data.b[j] = b;
            self.data.c[j] = xn - a * xa - b * ua;
            self.lin.x[j] = xa;
            self.lin.v[j] = ua;
            xl = xn;
        }
        self.lin.x[n] = if shift == 0 { plan_x[n] } else { xl };
        // The candidate: the real state will start at x̂, not at the plan's point, and the
        // plan's own feedback steers it back (Eq. 30); the tightening keeps room for it.
        let mut xc = xh;
        for j in 0..n {
            let kj = job.basis.gain_at(shift + j, &self.tube.lqr.k);
            let u = self.lin.v[j] + kj * (xc - self.lin.x[j]);
            let u = M::clamp_input(&u);
            self.candidate.x[j] = xc;
            self.candidate.v[j] = u;
            xc = self.data.a[j] * xc + self.data.b[j] * u + self.data.c[j];
        }
        self.candidate.x[n] = xc;
        M::set_reference(&mut self.data, &self.task, due as f64 * dt);
        self.data.x_hat = xh;
        self.data.r_init = r_m;
        // Tightened bounds per stage (Eq. 32d): the plan starts within e₀ of the real state.
        let e0 = self.tube.initial_error(r_m);
        let mut capped =
            tighten::<M, NX, NU, NPOS>(&mut self.data, &self.tube, e0, &xh, Some(&self.candidate));
        if !self.cons.is_empty() {
            // The constraints at the plan, each hard row tightened by the tube's radii of
            // its stage (and relaxed where the candidate would leave it).
            self.cons
                .set_params_from::<M, NPOS>(&self.task, due as f64 * dt, dt);
            let tube = &self.tube;
            self.cons.set_radii(|j| {
                let (rx, ru) = tube.radii(j.min(tube.horizon()), e0);
                (rx, ru)
            });
            self.cons
                .linearise::<M, NPOS>(&self.lin.x, &self.lin.v, &mut self.data.linear);
            capped |= self.cons.keep_feasible(
                &mut self.data.linear,
                &self.candidate.x,
                &self.candidate.v,
            );
        }
        job.outcome = SolveOutcome {
            time: 0.0,
            slack_used: false,
            failure: Some(Failure::Ocp2(QpStatus::Failed)),
            capped,
        };
        match self.engine.solve(&self.data) {
            EngineStatus::Solved(_) => {
                job.answer.x.copy_from_slice(self.engine.states());
                job.answer.v.copy_from_slice(self.engine.inputs());
                job.outcome.slack_used = self.engine.slack() > SLACK_USED;
            }
            failed => {
                let status = if failed == EngineStatus::Infeasible {
                    QpStatus::Infeasible
                } else {
                    QpStatus::Failed
                };
                job.outcome.failure = Some(Failure::Ocp2(status));
                job.outcome.time = start.elapsed().as_secs_f64();
                return;
            }
        }
        along_plan(
            &self.tube,
            &self.data.q,
            &self.data.r,
            &self.data.a,
            &self.data.b,
            &mut job.answer.k,
        );
        job.answer.start = due;
        job.outcome.failure = None;
        job.outcome.time = start.elapsed().as_secs_f64();
    }
}

impl<const NX: usize, const NU: usize, const NPOS: usize> crate::controller::ahead::AheadJob
    for Job<NX, NU, NPOS>
{
    fn new(n: usize) -> Self {
        Job::new(n)
    }
    fn due(&self) -> usize {
        self.due
    }
    fn outcome(&self) -> &SolveOutcome {
        &self.outcome
    }
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize>
    crate::controller::ahead::AheadSolver<Job<NX, NU, NPOS>> for Planner<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    fn solve(&mut self, job: &mut Job<NX, NU, NPOS>) {
        Planner::solve(self, job);
    }
}
