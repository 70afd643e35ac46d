//! OCP 1 (Eq. 9–10): the nonlinear OCP, discretised by multiple shooting with the plant's
//! RK4 map F (sub-steps within each sample), solved by SQP whose QPs have OCP 2's structure
//! (initial equality, boxes, terminal cone with slack). Their Hessian is the Lagrangian's:
//! the cost's plus Σₖ ∇²(νₖᵀF) at the iterate, the exact curvature of the RK4 step weighted
//! by the last QP's dynamics multipliers ([`crate::dynamics::rk4_with_hessian`]), for a
//! model that gives its second derivatives (every generated one); else, and at a cold
//! start, the Gauss–Newton Hessian. Each QP is solved by the Riccati interior-point solver
//! of [`crate::riccati`] (again with the cost's Hessian when the Lagrangian's does not
//! factor, counted in [`Ocp1Solver::hessian_fallbacks`]), and by Clarabel on the OCP 2
//! layout of [`crate::qp`] when that does not converge (counted in
//! [`Ocp1Solver::backup_solves`]).
//!
//! Each SQP iteration linearises F at the current iterate with its exact Jacobians
//! (forward differentiation through the RK4 stages with the generated ∂f/∂x, ∂f/∂u), solves
//! the QP in absolute variables, and takes a step along the difference with a backtracking
//! line search on the ℓ1 merit φ(z) = J(z) + μ Σₖ‖x_{k+1} − F(x_k, u_k)‖₁, μ kept above
//! twice the largest dynamics multiplier, a second-order correction and a watchdog
//! ([`Ocp1Solver::solve`]). It stops when the dynamics defect and the SQP step are both
//! below tolerance (at a zero step the QP's KKT conditions are the NLP's, so these are the
//! primal and stationarity parts of the KKT residual), or the defect is and the full step
//! changes J by no more than the QPs' accuracy (a step left in a flat direction).

use crate::dynamics::{RK4_SUBSTEPS, rk4_with_hessian};
use crate::model::{DynamicsModel, WeightedHessian};
use nalgebra::SVector;

use crate::constraints::ConstraintRows;
use crate::engine::OcpEngine;
use crate::qp::{
    Ocp2Data, Ocp2Layout, QpSolver, QpStatus, SolverSetupError, StageHessian, default_settings,
};
use crate::riccati::{RiccatiSettings, Vectors};

mod qp_step;
mod rti;
mod sqp;

/// Predicted merit decrease, relative to 1 + |merit|, below which a point whose line search
/// fails counts as stationary: a hundred times the QPs' duality-gap tolerance
/// ([`QP_TOLERANCE`]), the accuracy to which their objective is known.
pub const STATIONARY_DECREASE: f64 = 1e-8;

/// Gap and feasibility tolerance of OCP 1's QPs (Clarabel's default is 1e-8); tighter, so
/// that SQP steps are not dominated by interior-point inaccuracy near convergence.
pub const QP_TOLERANCE: f64 = 1e-10;

/// The Riccati solver's settings for OCP 1's QPs: `tolerance` ([`QP_TOLERANCE`] in the
/// SQP) on every residual, and OCP 1's choice of instructions.
fn riccati_settings(tolerance: f64, vectors: Vectors) -> RiccatiSettings {
    RiccatiSettings {
        tol_feas: tolerance,
        tol_gap_abs: tolerance,
        tol_gap_rel: tolerance,
        vectors,
        ..RiccatiSettings::default()
    }
}

fn qp_settings() -> clarabel::solver::DefaultSettings<f64> {
    let mut s = default_settings();
    s.tol_gap_abs = QP_TOLERANCE;
    s.tol_gap_rel = QP_TOLERANCE;
    s.tol_feas = QP_TOLERANCE;
    s
}

/// The age of a stage Hessian that is not there (zero, or a stage the shift appended).
const STALE: usize = usize::MAX;

/// Full steps the watchdog takes without a merit decrease before it goes back
/// ([`Ocp1Solver::solve`]).
pub const WATCHDOG_STEPS: usize = 3;

/// The merit's parts at an iterate, for the step to its QP point.
#[derive(Debug, Clone, Copy)]
struct MeritPoint {
    /// J.
    j: f64,
    /// ‖defect‖₁.
    c: f64,
    /// ‖defect‖∞.
    c_inf: f64,
    /// ∇J·d.
    grad: f64,
}

impl MeritPoint {
    /// φ = J + μ‖defect‖₁ here, at penalty μ.
    fn phi(&self, mu: f64) -> f64 {
        self.j + mu * self.c
    }

    /// The merit's slope along the step to the QP point, ∇J·d − μ‖defect‖₁ (the QP's
    /// step meets the linearised dynamics).
    fn slope(&self, mu: f64) -> f64 {
        self.grad - mu * self.c
    }

    /// The merit a point at step length α must reach to be accepted: Armijo's decrease.
    fn armijo(&self, mu: f64, armijo: f64, alpha: f64) -> f64 {
        self.phi(mu) + armijo * alpha * self.slope(mu).min(0.0)
    }
}

/// The point a watchdog left, to come back to.
#[derive(Debug, Clone, Copy)]
struct Watch {
    point: MeritPoint,
    sigma: f64,
    sigma_qp: f64,
    step: f64,
    /// Relaxed steps left.
    left: usize,
}

/// SQP settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ocp1Settings {
    /// Sample period δ.
    pub dt: f64,
    /// RK4 sub-steps per sample (the same as the plant's for a faithful model).
    pub substeps: usize,
    /// Largest number of SQP iterations.
    pub max_iterations: usize,
    /// Tolerance on the largest dynamics defect.
    pub tol_defect: f64,
    /// Tolerance on the largest component of the SQP step.
    pub tol_step: f64,
    /// Armijo constant of the line search.
    pub armijo: f64,
    /// Smallest step length tried.
    pub min_alpha: f64,
    /// The QPs' Hessian: the Lagrangian's (`true`: the cost's plus the RK4 step's exact
    /// curvature weighted by the last QP's dynamics multipliers, for a model that gives
    /// its second derivatives; Newton-type convergence) or the cost's alone (`false`:
    /// Gauss–Newton, linear convergence where the multipliers are large).
    pub lagrangian_hessian: bool,
    /// With the Lagrangian Hessian, whether a full step that the merit rejects gets a
    /// second-order correction (one more QP, its dynamics constants moved by the defect the
    /// step leaves) before the watchdog. Off by default: on the arm's tasks the watchdog
    /// alone reaches the same plans (closed-loop J to 1e-13) with 9 % (track) and 18 %
    /// (reach) fewer SQP instructions, and the cart-pole's, unicycle's and torque-driven
    /// arm's closed-loop tests pass without it.
    pub second_order_correction: bool,
    /// RK4 sub-steps of the map whose curvature the Lagrangian Hessian is, ∇²(νᵀF_h) with
    /// F_h the step over δ in this many sub-steps (1 to [`RK4_SUBSTEPS`]). The dynamics,
    /// their Jacobians and so every QP's constraints keep [`Self::substeps`]: the Hessian
    /// shapes only the Newton step, not the KKT point the SQP and RTI converge to. Default
    /// 1, a quarter of the model Hessians of the full step: on the arm's tasks the same
    /// iterations and closed-loop J to 1e-13 as the full step's curvature.
    pub hessian_substeps: usize,
    /// The tolerance of RTI's one QP per sample (gap and feasibility, as [`QP_TOLERANCE`]
    /// is the SQP's): the next sample's iteration goes on from its answer, so digits past
    /// the step's own accuracy are interior-point iterations spent on nothing. Default
    /// 1e-6.
    pub rti_qp_tolerance: f64,
    /// Whether each QP the Riccati solver answers starts from its last answer, moved on as
    /// far as the plan has been since ([`crate::riccati::RiccatiSolver::solve_warm`]; a
    /// cold start when that does not converge). Default `true`: RTI's QP per sample takes
    /// 2.6–5.9× fewer interior-point iterations on the cart-pole, unicycle, torque-driven
    /// arm and quadrotor (`tests/suite/rti.rs`), and the arm's SQP 10–18 % fewer instructions.
    pub warm_start: bool,
    /// RTI recomputes each stage's Lagrangian Hessian every this many samples, and carries
    /// it over from sample to sample with the plan in between (the Jacobians and the
    /// constraints are new every sample): a staggered P-th of the stages, and the stage
    /// the shift appends, get a new one each sample. 1 recomputes them all every sample,
    /// as the SQP always does. Default 2, half the Hessians: under the arm's track
    /// campaign (uniform η = 0.2, 50 seeds) RTI's mean J is 0.29 % above the ideal
    /// controller's, against 0.15 % with every Hessian new and 0.90 % (one seed 12.8 %)
    /// with a period of 5: kept Hessians go stale where disturbances move the plan.
    pub rti_hessian_period: usize,
    /// The instructions of the linearisation (every stage's RK4 step, its Jacobians and
    /// Hessian) and of the QPs' Riccati solver: AVX2 where the CPU has it (the default),
    /// or the build's baseline; the same bits either way ([`Vectors`]).
    pub vectors: Vectors,
}

impl Default for Ocp1Settings {
    fn default() -> Self {
        Ocp1Settings {
            dt: 0.1,
            substeps: RK4_SUBSTEPS,
            max_iterations: 60,
            tol_defect: 1e-9,
            tol_step: 1e-7,
            armijo: 1e-4,
            min_alpha: 1e-8,
            lagrangian_hessian: true,
            second_order_correction: false,
            hessian_substeps: 1,
            rti_qp_tolerance: 1e-6,
            warm_start: true,
            rti_hessian_period: 2,
            vectors: Vectors::Detected,
        }
    }
}

/// How an OCP 1 solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ocp1Status {
    /// KKT residual below tolerance.
    Converged,
    /// Iteration limit reached; the iterate is the best available.
    MaxIterations,
    /// A QP subproblem failed.
    QpFailed(QpStatus),
    /// No step length gave sufficient decrease.
    LineSearchFailed,
}

/// Iterations and residuals of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ocp1Report {
    /// Final status.
    pub status: Ocp1Status,
    /// SQP iterations.
    pub iterations: usize,
    /// Interior-point iterations summed over the QPs.
    pub qp_iterations: u32,
    /// Largest dynamics defect at the end; of a real-time iteration (one step, no line
    /// search), of the plan it was linearised at, which the linearisation computes at no
    /// cost (the step's own defect is the next sample's).
    pub defect: f64,
    /// Largest component of the last full SQP step.
    pub step: f64,
    /// Objective J at the end.
    pub cost: f64,
}

/// Errors setting up the solver.
#[derive(Debug, thiserror::Error)]
pub enum Ocp1Error {
    /// The layout has an initial cone or feedback inputs; OCP 1 needs `x₀ = x̂` and `ū = v`.
    #[error("OCP 1 needs a layout with `initial = equality` and `input = nominal`")]
    Layout,
    /// Clarabel rejected the QP.
    #[error(transparent)]
    Solver(#[from] SolverSetupError),
    /// A setting out of range ([`Ocp1Settings::validate`]).
    #[error(transparent)]
    Settings(#[from] crate::error::SettingsError),
    /// The layout lacks the model's constraint rows.
    #[error(transparent)]
    ConstraintRows(#[from] crate::constraints::MissingRows),
}

/// The OCP 1 solver: preallocated iterate and data, the Riccati QP solver and its warm
/// Clarabel backup.
pub struct Ocp1Solver<M, L, const NX: usize, const NU: usize, const NPOS: usize> {
    /// The QPs' engine: the Riccati solver (where the structure is one it solves), the
    /// warm Clarabel backup on the layout `L`.
    engine: OcpEngine<NX, NU, L>,
    /// QPs the Riccati solver did not converge on, answered by Clarabel instead.
    backup_solves: usize,
    /// Whether the linearisation runs its AVX2 build ([`Ocp1Settings::vectors`]).
    avx2: bool,
    /// The problem: weights, references, bounds, terminal set, `x_hat` = x₀. The
    /// dynamics fields are overwritten by the SQP.
    pub data: Ocp2Data<NX, NU>,
    xs: Vec<SVector<f64, NX>>,
    us: Vec<SVector<f64, NU>>,
    sigma: f64,
    trial_x: Vec<SVector<f64, NX>>,
    trial_u: Vec<SVector<f64, NU>>,
    settings: Ocp1Settings,
    slack_col: Option<usize>,
    /// The dynamics multipliers of the last QP solved to tolerance, shifted with the plan:
    /// the weights of the Lagrangian Hessian; `nu_valid` false when there are none (a cold
    /// start, a QP answered by the backup), when the next QP has the cost's Hessian.
    nu: Vec<SVector<f64, NX>>,
    nu_valid: bool,
    /// The QP point of the current iterate (the line search, its correction and the
    /// watchdog come back to it).
    qp_x: Vec<SVector<f64, NX>>,
    qp_u: Vec<SVector<f64, NU>>,
    /// The iterate a watchdog left and its QP point.
    watch_x: Vec<SVector<f64, NX>>,
    watch_u: Vec<SVector<f64, NU>>,
    watch_qx: Vec<SVector<f64, NX>>,
    watch_qu: Vec<SVector<f64, NU>>,
    /// Watchdogs started.
    watchdogs: usize,
    /// Gauss–Newton iterations taken where the Lagrangian Hessian's step found no decrease.
    gauss_newton_steps: usize,
    /// The model's constraint rows: linearised at each iterate, in the merit.
    cons: ConstraintRows<NX, NU>,
    /// Whether the last QP was the Riccati solver's (its factors are the QP's).
    last_qp_by_riccati: bool,
    /// Stages the plan has moved since the Riccati solver's last answer (`None`: no answer
    /// to start from, as after a first guess): the shift of the next QP's warm start.
    qp_shift: Option<usize>,
    /// Samples since each stage's Lagrangian Hessian was computed ([`STALE`]: it has none),
    /// moved with the plan ([`Ocp1Settings::rti_hessian_period`]).
    hessian_age: Vec<usize>,
    /// RTI: the prepared step's report, and its K₀ for the feedback phase.
    rti_prepared: Option<Ocp1Report>,
    rti_gain: Option<nalgebra::SMatrix<f64, NU, NX>>,
    /// The QP's dynamics constants, kept while the correction's QP moves them.
    qp_c: Vec<SVector<f64, NX>>,
    /// QPs whose Lagrangian Hessian made the Riccati solver fail, solved again with the
    /// cost's.
    hessian_fallbacks: usize,
    /// Second-order corrections tried, and accepted.
    corrections: (usize, usize),
    /// (A function pointer's marker: the solver moves to a worker thread whatever `M` is.)
    _model: std::marker::PhantomData<fn() -> M>,
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Ocp1Solver<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// A solver for horizon `layout`'s N.
    ///
    /// # Errors
    /// [`Ocp1Error::Layout`] for a layout with an initial cone or feedback inputs,
    /// [`Ocp1Error::Settings`] for settings out of range.
    pub fn new(layout: L, settings: Ocp1Settings) -> Result<Self, Ocp1Error> {
        settings.validate()?;
        let s = layout.layout_structure();
        if s.initial_cone || s.feedback || s.nx != NX || s.nu != NU {
            return Err(Ocp1Error::Layout);
        }
        let n = s.n;
        let cons = ConstraintRows::new::<M, NPOS>(&s)?;
        let mut data = Ocp2Data::for_structure(&s);
        if settings.lagrangian_hessian {
            data.stage_hessians = vec![StageHessian::zero(); n];
        }
        Ok(Ocp1Solver {
            engine: OcpEngine::with_layout(
                layout,
                riccati_settings(QP_TOLERANCE, settings.vectors),
                qp_settings,
            )
            .map_err(|_| Ocp1Error::Layout)?,
            avx2: settings.vectors.avx2(),
            backup_solves: 0,
            data,
            xs: vec![SVector::zeros(); n + 1],
            us: vec![SVector::zeros(); n],
            sigma: 0.0,
            trial_x: vec![SVector::zeros(); n + 1],
            trial_u: vec![SVector::zeros(); n],
            settings,
            slack_col: s.terminal_slack.then_some(n * (NX + NU) + NX),
            nu: vec![SVector::zeros(); n],
            nu_valid: false,
            qp_x: vec![SVector::zeros(); n + 1],
            qp_u: vec![SVector::zeros(); n],
            qp_c: vec![SVector::zeros(); n],
            watch_x: vec![SVector::zeros(); n + 1],
            watch_u: vec![SVector::zeros(); n],
            watch_qx: vec![SVector::zeros(); n + 1],
            watch_qu: vec![SVector::zeros(); n],
            watchdogs: 0,
            gauss_newton_steps: 0,
            cons,
            last_qp_by_riccati: false,
            qp_shift: None,
            hessian_age: vec![STALE; n],
            rti_prepared: None,
            rti_gain: None,
            hessian_fallbacks: 0,
            corrections: (0, 0),
            _model: std::marker::PhantomData,
        })
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.us.len()
    }

    /// The solver's settings.
    pub fn settings(&self) -> &Ocp1Settings {
        &self.settings
    }

    /// QPs that the Riccati solver did not converge on and Clarabel answered.
    pub fn backup_solves(&self) -> usize {
        self.backup_solves
    }

    /// QPs whose Lagrangian Hessian the Riccati solver could not factor (a reduced Hessian
    /// not positive definite), solved again with the cost's Hessian.
    pub fn hessian_fallbacks(&self) -> usize {
        self.hessian_fallbacks
    }

    /// Second-order corrections tried after a rejected full step, and how many of them
    /// the line search accepted.
    pub fn corrections(&self) -> (usize, usize) {
        self.corrections
    }

    /// Watchdogs started (full steps taken after a failed line search).
    pub fn watchdogs(&self) -> usize {
        self.watchdogs
    }

    /// Gauss–Newton iterations taken because no step along the Lagrangian Hessian's
    /// direction decreased the merit (after its watchdog went back).
    pub fn gauss_newton_steps(&self) -> usize {
        self.gauss_newton_steps
    }

    /// Solves every QP with Clarabel (the backup alone): for comparisons and benchmarks.
    pub fn clarabel_only(&mut self) {
        self.engine.clarabel_only();
    }

    /// Planned states x₀..x_N of the last solve.
    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.xs
    }

    /// Planned inputs u₀..u_{N−1} of the last solve.
    pub fn inputs(&self) -> &[SVector<f64, NU>] {
        &self.us
    }

    /// Terminal slack σ of the last solve.
    pub fn slack(&self) -> f64 {
        self.sigma
    }

    /// The references of `task` over the horizon from time `t` (`data.x_ref`, `data.u_ref`)
    /// and each stage's online parameters from its schedule.
    pub fn set_reference(&mut self, task: &crate::task::Task<NX, NU, NPOS>, t: f64) {
        M::set_reference(&mut self.data, task, t);
        self.cons
            .set_params_from::<M, NPOS>(task, t, self.settings.dt);
    }

    /// The model's constraint rows (their parameters, their last linearisation).
    pub fn constraint_rows(&self) -> &ConstraintRows<NX, NU> {
        &self.cons
    }

    /// The model's constraint rows, to set their tightening ([`ConstraintRows::set_radii`]).
    pub fn constraint_rows_mut(&mut self) -> &mut ConstraintRows<NX, NU> {
        &mut self.cons
    }

    /// How far the current plan violates the model's constraints.
    pub fn constraint_violation(&self) -> crate::constraints::Violation {
        self.cons.violation::<M, NPOS>(&self.xs, &self.us)
    }

    /// Initialises the iterate with a rollout of zero input from `data.x_hat`.
    pub fn cold_start(&mut self) {
        let n = self.horizon();
        self.nu_valid = false;
        self.qp_shift = None;
        self.xs[0] = self.data.x_hat;
        for k in 0..n {
            self.us[k] = SVector::zeros();
            let xn = M::rk4(
                &self.xs[k],
                &self.us[k],
                self.settings.dt,
                self.settings.substeps,
            );
            self.xs[k + 1] = xn;
        }
        self.sigma = self.feasible_slack(0.0);
    }

    /// A first guess that does not fall away on an unstable plant: the rollout from x̂ of
    /// u_k = u_ref,k + K(x_k − x_ref,k), clamped to U (K from
    /// [`crate::controller::first_guess_gain`]). The retry after a failed cold start.
    pub(crate) fn stabilised_start(&mut self, gain: &nalgebra::SMatrix<f64, NU, NX>) {
        let n = self.horizon();
        self.nu_valid = false;
        self.qp_shift = None;
        self.xs[0] = self.data.x_hat;
        for k in 0..n {
            let u = self.data.u_ref[k] + gain * (self.xs[k] - self.data.x_ref[k]);
            self.us[k] =
                SVector::from_fn(|j, _| u[j].clamp(self.data.u_min[k][j], self.data.u_max[k][j]));
            let xn = M::rk4(
                &self.xs[k],
                &self.us[k],
                self.settings.dt,
                self.settings.substeps,
            );
            self.xs[k + 1] = if xn.iter().all(|v| v.is_finite()) {
                xn
            } else {
                self.xs[k]
            };
        }
        self.sigma = self.feasible_slack(0.0);
    }

    /// A solve from no previous plan: from [`Self::cold_start`] and again from
    /// `stabilised_start` with `gain`; the better of the two stays (a converged one
    /// over one that is not, else the lower cost). On an unstable plant the zero-input
    /// rollout falls away and the SQP follows it to a far worse local plan, converged or
    /// not (a cart-pole 0.2 rad from upright, whose pole may swing round: the zero-input
    /// plan drops the pole and swings it back up, J 1661 against 7.87).
    pub fn solve_cold(&mut self, gain: &nalgebra::SMatrix<f64, NU, NX>) -> Ocp1Report {
        self.cold_start();
        let first = self.solve();
        self.stabilised_start(gain);
        let second = self.solve();
        let usable =
            |r: &Ocp1Report| matches!(r.status, Ocp1Status::Converged | Ocp1Status::MaxIterations);
        let converged = |r: &Ocp1Report| r.status == Ocp1Status::Converged;
        let better = match (usable(&first), usable(&second)) {
            (_, false) => false,
            (false, true) => true,
            (true, true) => match (converged(&first), converged(&second)) {
                (false, true) => true,
                (true, false) => false,
                _ => second.cost < first.cost,
            },
        };
        if better {
            second
        } else {
            // Deterministic: the first solve again.
            self.cold_start();
            self.solve()
        }
    }

    /// The smallest σ ≥ `at_least` for which the iterate satisfies the terminal cone, so
    /// that the iterate is feasible for every linear constraint (the merit function only
    /// measures the dynamics; the line search keeps convex constraints satisfied).
    fn feasible_slack(&self, at_least: f64) -> f64 {
        if self.slack_col.is_none() {
            return 0.0;
        }
        let n = self.horizon();
        let need =
            (self.data.terminal_factor * (self.xs[n] - self.data.x_ref[n])).norm() - self.data.eps;
        at_least.max(need).max(0.0)
    }

    /// Shifts the last plan by `steps` samples (warm start for the next solve), keeping
    /// the last input, and re-anchors it at `data.x_hat`.
    pub fn shift(&mut self, steps: usize) {
        self.shift_plan(steps);
        self.anchor();
    }

    /// The plan moved on by `steps` samples, its tail extended by holding the last input
    /// (its stage 0 is then the old plan's stage `steps`, not yet the measured state).
    fn shift_plan(&mut self, steps: usize) {
        let n = self.horizon();
        let s = steps.min(n);
        self.qp_shift = self.qp_shift.map(|k| k + s);
        if !self.data.stage_hessians.is_empty() {
            self.data.stage_hessians.rotate_left(s);
        }
        self.hessian_age.rotate_left(s);
        for (k, age) in self.hessian_age.iter_mut().enumerate() {
            *age = if k + s < n {
                age.saturating_add(s)
            } else {
                STALE
            };
        }
        self.xs.rotate_left(s);
        self.us.rotate_left(s);
        self.nu.rotate_left(s);
        let last_nu = if s < n {
            self.nu[n - s - 1]
        } else {
            SVector::zeros()
        };
        for k in n - s..n {
            self.nu[k] = last_nu;
        }
        let last = if s < n {
            self.us[n - s - 1]
        } else {
            SVector::zeros()
        };
        for k in n - s..n {
            self.us[k] = last;
        }
        for k in n + 1 - s..=n {
            let xn = M::rk4(
                &self.xs[k - 1],
                &self.us[k - 1],
                self.settings.dt,
                self.settings.substeps,
            );
            self.xs[k] = xn;
        }
    }

    /// Stage 0 at `data.x_hat`, and the slack the plan's end needs under `data`'s reference.
    fn anchor(&mut self) {
        self.xs[0] = self.data.x_hat;
        self.sigma = self.feasible_slack(self.sigma);
    }

    fn cost(&self, xs: &[SVector<f64, NX>], us: &[SVector<f64, NU>], sigma: f64) -> f64 {
        let d = &self.data;
        let n = us.len();
        let mut j = 0.0;
        for k in 0..n {
            let e = xs[k] - d.x_ref[k];
            let w = us[k] - d.u_ref[k];
            j += e.component_mul(&e).dot(&d.q) + w.component_mul(&w).dot(&d.r);
        }
        let e = xs[n] - d.x_ref[n];
        j + (e.transpose() * d.terminal_p * e)[(0, 0)]
            + if self.slack_col.is_some() {
                d.slack_weight * sigma
            } else {
                0.0
            }
            + if self.cons.is_empty() {
                0.0
            } else {
                self.cons.violation::<M, NPOS>(xs, us).soft_cost
            }
    }

    /// The ℓ1 and ℓ∞ norms of the plan's infeasibility: its dynamics defect and, with
    /// hard model constraints, their violations max(0, g) (the merit's penalty term).
    fn defect_l1(&self, xs: &[SVector<f64, NX>], us: &[SVector<f64, NU>]) -> (f64, f64) {
        let (mut l1, mut inf) = if self.cons.is_empty() {
            (0.0, 0.0f64)
        } else {
            let v = self.cons.violation::<M, NPOS>(xs, us);
            (v.hard_l1, v.hard_max.max(0.0))
        };
        for k in 0..us.len() {
            let xn = M::rk4(&xs[k], &us[k], self.settings.dt, self.settings.substeps);
            let r = xs[k + 1] - xn;
            l1 += r.abs().sum();
            inf = inf.max(r.amax());
        }
        let r0 = xs[0] - self.data.x_hat;
        (l1 + r0.abs().sum(), inf.max(r0.amax()))
    }
}
