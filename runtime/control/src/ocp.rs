//! OCP 1 (Eq. 9–10): the nonlinear OCP, discretised by multiple shooting with the plant's
//! RK4 map F (sub-steps within each sample), solved by SQP whose QPs have OCP 2's structure
//! (initial equality, boxes, terminal cone with slack; the Gauss–Newton Hessian, PSD by
//! construction): each is solved by the Riccati interior-point solver of [`crate::riccati`],
//! and by Clarabel on the OCP 2 layout of [`crate::qp`] when that does not converge
//! (counted in [`Ocp1Solver::backup_solves`]).
//!
//! Each SQP iteration linearises F at the current iterate with its exact Jacobians
//! (forward differentiation through the RK4 stages with the generated ∂f/∂x, ∂f/∂u), solves
//! the QP in absolute variables, and takes a step along the difference with a backtracking
//! line search on the ℓ1 merit φ(z) = J(z) + μ Σₖ‖x_{k+1} − F(x_k, u_k)‖₁, μ kept above
//! twice the largest dynamics multiplier. It stops when the dynamics defect and the SQP
//! step are both below tolerance: at a zero step the QP's KKT conditions are the NLP's,
//! so these are the primal and stationarity parts of the KKT residual.

use crate::dynamics::{RK4_SUBSTEPS, rk4_with_jacobians};
use crate::model::DynamicsModel;
use nalgebra::SVector;

use crate::qp::{Ocp2Data, Ocp2Layout, QpSolver, QpStatus, SolverSetupError, default_settings};
use crate::riccati::{RiccatiSettings, RiccatiSolver};

/// Predicted merit decrease, relative to 1 + |merit|, below which a point whose line search
/// fails counts as stationary: a hundred times the QPs' duality-gap tolerance
/// ([`QP_TOLERANCE`]), the accuracy to which their objective is known.
pub const STATIONARY_DECREASE: f64 = 1e-8;

/// Gap and feasibility tolerance of OCP 1's QPs (Clarabel's default is 1e-8); tighter, so
/// that SQP steps are not dominated by interior-point inaccuracy near convergence.
pub const QP_TOLERANCE: f64 = 1e-10;

/// The Riccati solver's settings for OCP 1's QPs: [`QP_TOLERANCE`] on every residual.
fn riccati_settings() -> RiccatiSettings {
    RiccatiSettings {
        tol_feas: QP_TOLERANCE,
        tol_gap_abs: QP_TOLERANCE,
        tol_gap_rel: QP_TOLERANCE,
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
    /// Largest dynamics defect at the end.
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
}

/// The OCP 1 solver: preallocated iterate and data, the Riccati QP solver and its warm
/// Clarabel backup.
pub struct Ocp1Solver<M, L, const NX: usize, const NU: usize, const NPOS: usize> {
    layout: L,
    /// The QPs' solver (`None` where the structure is not one it solves).
    riccati: Option<RiccatiSolver<NX, NU>>,
    /// QPs the Riccati solver did not converge on, answered by Clarabel instead.
    backup_solves: usize,
    solver: Option<QpSolver>,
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
    _model: std::marker::PhantomData<M>,
}

impl<M, L, const NX: usize, const NU: usize, const NPOS: usize> Ocp1Solver<M, L, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
{
    /// A solver for horizon `layout`'s N.
    ///
    /// # Errors
    /// [`Ocp1Error::Layout`] for a layout with an initial cone or feedback inputs.
    pub fn new(layout: L, settings: Ocp1Settings) -> Result<Self, Ocp1Error> {
        let s = layout.layout_structure();
        if s.initial_cone || s.feedback || s.nx != NX || s.nu != NU {
            return Err(Ocp1Error::Layout);
        }
        let n = s.n;
        Ok(Ocp1Solver {
            riccati: RiccatiSolver::new(&s, riccati_settings()).ok(),
            backup_solves: 0,
            layout,
            solver: None,
            data: Ocp2Data::new(n),
            xs: vec![SVector::zeros(); n + 1],
            us: vec![SVector::zeros(); n],
            sigma: 0.0,
            trial_x: vec![SVector::zeros(); n + 1],
            trial_u: vec![SVector::zeros(); n],
            settings,
            slack_col: s.terminal_slack.then_some(n * (NX + NU) + NX),
            _model: std::marker::PhantomData,
        })
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.us.len()
    }

    /// QPs that the Riccati solver did not converge on and Clarabel answered.
    pub fn backup_solves(&self) -> usize {
        self.backup_solves
    }

    /// Solves every QP with Clarabel (the backup alone): for comparisons and benchmarks.
    pub fn clarabel_only(&mut self) {
        self.riccati = None;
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

    /// Initialises the iterate with a rollout of zero input from `data.x_hat`.
    pub fn cold_start(&mut self) {
        let n = self.horizon();
        self.xs[0] = self.data.x_hat;
        for k in 0..n {
            self.us[k] = SVector::zeros();
            let xn = crate::dynamics::rk4::<M, NX, NU, NPOS>(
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
    pub fn stabilised_start(&mut self, gain: &nalgebra::SMatrix<f64, NU, NX>) {
        let n = self.horizon();
        self.xs[0] = self.data.x_hat;
        for k in 0..n {
            let u = self.data.u_ref[k] + gain * (self.xs[k] - self.data.x_ref[k]);
            self.us[k] =
                SVector::from_fn(|j, _| u[j].clamp(self.data.u_min[k][j], self.data.u_max[k][j]));
            let xn = crate::dynamics::rk4::<M, NX, NU, NPOS>(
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
    /// [`Self::stabilised_start`] with `gain`; the better of the two stays (a converged one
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
        self.xs.rotate_left(s);
        self.us.rotate_left(s);
        let last = if s < n {
            self.us[n - s - 1]
        } else {
            SVector::zeros()
        };
        for k in n - s..n {
            self.us[k] = last;
        }
        for k in n + 1 - s..=n {
            let xn = crate::dynamics::rk4::<M, NX, NU, NPOS>(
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
    }

    fn defect_l1(&self, xs: &[SVector<f64, NX>], us: &[SVector<f64, NU>]) -> (f64, f64) {
        let mut l1 = 0.0;
        let mut inf: f64 = 0.0;
        for k in 0..us.len() {
            let xn = crate::dynamics::rk4::<M, NX, NU, NPOS>(
                &xs[k],
                &us[k],
                self.settings.dt,
                self.settings.substeps,
            );
            let r = xs[k + 1] - xn;
            l1 += r.abs().sum();
            inf = inf.max(r.amax());
        }
        let r0 = xs[0] - self.data.x_hat;
        (l1 + r0.abs().sum(), inf.max(r0.amax()))
    }

    /// Solves from the current iterate (call [`Self::cold_start`] or [`Self::shift`] first).
    pub fn solve(&mut self) -> Ocp1Report {
        let n = self.horizon();
        let mut mu = 1.0;
        let mut qp_iterations = 0;
        let mut last_step = f64::INFINITY;
        for it in 1..=self.settings.max_iterations {
            self.linearise();
            let (sigma_qp, lam) = match self.solve_qp(&mut qp_iterations) {
                Ok(answer) => answer,
                Err(status) => {
                    return self.report(Ocp1Status::QpFailed(status), it, qp_iterations, last_step);
                }
            };
            let mut step: f64 = 0.0;
            for k in 0..=n {
                step = step.max((self.trial_x[k] - self.xs[k]).amax());
                if k < n {
                    step = step.max((self.trial_u[k] - self.us[k]).amax());
                }
            }
            mu = f64::max(mu, 2.0 * lam + 1e-3);
            last_step = step;

            // Line search on the ℓ1 merit along d = z_qp − z.
            let j0 = self.cost(&self.xs, &self.us, self.sigma);
            let (c0, c0_inf) = self.defect_l1(&self.xs, &self.us);
            let phi0 = j0 + mu * c0;
            let grad_d = self.cost_directional(sigma_qp);
            let dphi = grad_d - mu * c0;
            let mut alpha = 1.0;
            let accepted = loop {
                // The trial buffers hold z + 2α·d from the last try (the QP point at α = 1):
                // halve the step in place.
                if alpha < 1.0 {
                    for k in 0..=n {
                        self.trial_x[k] = self.xs[k] + (self.trial_x[k] - self.xs[k]) * 0.5;
                    }
                    for k in 0..n {
                        self.trial_u[k] = self.us[k] + (self.trial_u[k] - self.us[k]) * 0.5;
                    }
                }
                let sig = self.sigma + alpha * (sigma_qp - self.sigma);
                let phi = self.cost(&self.trial_x, &self.trial_u, sig)
                    + mu * self.defect_l1(&self.trial_x, &self.trial_u).0;
                if phi <= phi0 + self.settings.armijo * alpha * dphi.min(0.0)
                    || phi <= phi0 - 1e-15 * phi0.abs() && alpha == 1.0
                {
                    break Some(sig);
                }
                alpha *= 0.5;
                if alpha < self.settings.min_alpha {
                    break None;
                }
            };
            let Some(sig) = accepted else {
                // No decrease at any step length. At a dynamically feasible point whose
                // predicted decrease is at the QP's own accuracy, that is stationarity
                // (the step left is interior-point noise in a flat direction).
                // (At a point that meets the dynamics, stationarity is the cost's: a
                // degenerate QP — an active bound, the terminal cone and its slack at once
                // — returns dynamics multipliers of 1e7 to 1e16, and μ times a
                // rounding-level defect then makes the merit's slope look steep; the
                // cart-pole's swing-up had 4 line searches "fail" at converged points.)
                let status = if c0_inf <= self.settings.tol_defect
                    && grad_d.abs().min(dphi.abs())
                        <= STATIONARY_DECREASE * (1.0 + j0.abs().min(phi0.abs()))
                {
                    Ocp1Status::Converged
                } else {
                    Ocp1Status::LineSearchFailed
                };
                return self.report(status, it, qp_iterations, last_step);
            };
            std::mem::swap(&mut self.xs, &mut self.trial_x);
            std::mem::swap(&mut self.us, &mut self.trial_u);
            self.sigma = sig;
            let (_, defect) = self.defect_l1(&self.xs, &self.us);
            if defect <= self.settings.tol_defect && step <= self.settings.tol_step {
                return self.report(Ocp1Status::Converged, it, qp_iterations, step);
            }
        }
        self.report(
            Ocp1Status::MaxIterations,
            self.settings.max_iterations,
            qp_iterations,
            last_step,
        )
    }

    /// The dynamics linearised at the current iterate (exact RK4 Jacobians, Eq. 13–14).
    fn linearise(&mut self) {
        for k in 0..self.horizon() {
            self.linearise_stage(k);
        }
    }

    /// Stage `k`'s dynamics linearised at the current iterate.
    fn linearise_stage(&mut self, k: usize) {
        let (dt, sub) = (self.settings.dt, self.settings.substeps);
        let (xn, a, b) = rk4_with_jacobians::<M, NX, NU, NPOS>(&self.xs[k], &self.us[k], dt, sub);
        self.data.a[k] = a;
        self.data.b[k] = b;
        self.data.c[k] = xn - a * self.xs[k] - b * self.us[k];
    }

    /// Real-time iteration, preparation phase (acados' RTI), run before the next state is
    /// measured: the plan shifted by one sample ([`Self::shift`] without its re-anchoring)
    /// and the dynamics linearised along it at stages 1..N — everything that does not need
    /// the new state. [`Self::rti_feedback`] then needs only stage 0 and the QP.
    pub fn rti_prepare(&mut self) {
        self.shift_plan(1);
        for k in 1..self.horizon() {
            self.linearise_stage(k);
        }
    }

    /// Real-time iteration, feedback phase: with `data.x_hat` the measured state and
    /// `data`'s reference set for the new sample, the prepared plan anchored there
    /// (stage 0 at x̂ and linearised, the terminal slack the plan's end needs), one QP on
    /// the prepared linearisation and its full step (no line search: the next sample's
    /// iteration goes on from it). Status [`Ocp1Status::MaxIterations`] (one iteration, by
    /// design) or the QP's failure, when the iterate is kept. The same iterate as
    /// [`Self::shift`] then one QP at [`Self::linearise`]'s point, bit for bit.
    pub fn rti_feedback(&mut self) -> Ocp1Report {
        self.anchor();
        self.linearise_stage(0);
        let mut qp_iterations = 0;
        match self.solve_qp(&mut qp_iterations) {
            Ok((sigma_qp, _)) => {
                let mut step: f64 = 0.0;
                for (t, x) in self.trial_x.iter().zip(&self.xs) {
                    step = step.max((t - x).amax());
                }
                for (t, u) in self.trial_u.iter().zip(&self.us) {
                    step = step.max((t - u).amax());
                }
                std::mem::swap(&mut self.xs, &mut self.trial_x);
                std::mem::swap(&mut self.us, &mut self.trial_u);
                self.sigma = sigma_qp;
                self.report(Ocp1Status::MaxIterations, 1, qp_iterations, step)
            }
            Err(status) => self.report(Ocp1Status::QpFailed(status), 1, qp_iterations, 0.0),
        }
    }

    /// The QP at the current linearisation: its solution into the trial buffers, its slack
    /// and the largest dynamics multiplier; the Riccati solver first, Clarabel when that
    /// does not converge.
    fn solve_qp(&mut self, qp_iterations: &mut u32) -> Result<(f64, f64), QpStatus> {
        let n = self.horizon();
        if self.solver.is_none() && self.riccati.is_some() {
            // The backup is built at the first QP, so that a later backup solve allocates
            // nothing (as OCP 2's); updated only when it is used.
            self.layout.fill_from(&self.data);
            self.solver = QpSolver::new(&self.layout, qp_settings()).ok();
        }
        if let Some(r) = &mut self.riccati {
            let status = r.solve(&self.data);
            *qp_iterations += r.iterations();
            if status.solved() {
                self.trial_x.copy_from_slice(r.states());
                self.trial_u.copy_from_slice(r.inputs());
                // The multipliers of an iterate stopped by rounding short of the tolerances
                // are not the QP's (1e13 to 1e17 on the cart-pole's swing-up, where the
                // merit's μ then made every step fail): they leave μ as it was.
                let lam = if status == crate::riccati::RiccatiStatus::Solved {
                    r.dynamics_multipliers()
                        .iter()
                        .fold(0.0f64, |m, v| m.max(v.amax()))
                } else {
                    0.0
                };
                return Ok((r.slack(), lam));
            }
            self.backup_solves += 1;
        }
        self.layout.fill_from(&self.data);
        let Ok(solver) = QpSolver::update_or_build(&mut self.solver, &self.layout, qp_settings)
        else {
            return Err(QpStatus::Failed);
        };
        let status = solver.solve();
        *qp_iterations += solver.iterations();
        if status != QpStatus::Solved {
            return Err(status);
        }
        let z = solver.x();
        let stage = NX + NU;
        for k in 0..=n {
            self.trial_x[k] = SVector::from_fn(|i, _| z[k * stage + i]);
            if k < n {
                self.trial_u[k] = SVector::from_fn(|j, _| z[k * stage + NX + j]);
            }
        }
        let sigma_qp = self.slack_col.map_or(0.0, |c| z[c]);
        // Dynamics multipliers: the zero-cone rows after the initial equality.
        let lam = solver.duals()[NX..NX + n * NX]
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        Ok((sigma_qp, lam))
    }

    /// ∇J(z)·d with d = (trial − current).
    fn cost_directional(&self, sigma_qp: f64) -> f64 {
        let d = &self.data;
        let n = self.us.len();
        let mut g = 0.0;
        for k in 0..n {
            let e = self.xs[k] - d.x_ref[k];
            g += 2.0 * e.component_mul(&d.q).dot(&(self.trial_x[k] - self.xs[k]));
            g += 2.0
                * (self.us[k] - d.u_ref[k])
                    .component_mul(&d.r)
                    .dot(&(self.trial_u[k] - self.us[k]));
        }
        let e = self.xs[n] - d.x_ref[n];
        g += 2.0 * (d.terminal_p * e).dot(&(self.trial_x[n] - self.xs[n]));
        if self.slack_col.is_some() {
            g += d.slack_weight * (sigma_qp - self.sigma);
        }
        g
    }

    fn report(
        &self,
        status: Ocp1Status,
        iterations: usize,
        qp_iterations: u32,
        step: f64,
    ) -> Ocp1Report {
        Ocp1Report {
            status,
            iterations,
            qp_iterations,
            defect: self.defect_l1(&self.xs, &self.us).1,
            step,
            cost: self.cost(&self.xs, &self.us, self.sigma),
        }
    }
}
