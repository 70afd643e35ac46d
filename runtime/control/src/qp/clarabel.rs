//! The warm Clarabel solver (OCP 1's QPs, OCP 2's backup) and its settings.

#![allow(non_snake_case)]

use super::QpProblem;
use ::clarabel::algebra::CscMatrix;
use ::clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus,
};

/// Result of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// Solved to Clarabel's tolerances (or the reduced ones).
    Solved,
    /// Primal or dual infeasible.
    Infeasible,
    /// Iteration or time limit, numerical trouble, or an unsolved state.
    Failed,
}

/// Why the solver could not be built or updated.
#[derive(Debug, thiserror::Error)]
pub enum SolverSetupError {
    /// Clarabel rejected the problem or settings.
    #[error("Clarabel set-up failed: {0}")]
    Setup(String),
    /// Clarabel refused a value-only update (it should never with our settings).
    #[error("Clarabel refused a data update: {0}")]
    Update(String),
}

/// Settings for OCP solves: presolve off and structural zeros kept, so that value-only
/// updates are always allowed; quiet.
pub fn default_settings() -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .build()
        .unwrap_or_default()
}

/// Duality-gap and feasibility tolerance of OCP 2 when Clarabel solves it (the Riccati
/// solver's backup; Clarabel's default is 1e-8). A bound met to 1e-7 is met: every
/// tightened bound of Eq. 32d keeps a margin of the tube radius to the real one. At 1e-6
/// the objective strays 1.4e-6 (relative) from the 1e-8 solve; at 1e-7 it stays within
/// the 1e-6 that `cargo xtask bench-peers` checks per solve.
pub const OCP2_TOLERANCE: f64 = 1e-7;

/// Clarabel settings of OCP 2 (the backup solve): [`default_settings`] without
/// equilibration (the QP is built in scaled units already: it costs a pass over the data
/// and more iterations here), without iterative refinement (about 40 % of a solve; the
/// regularised LDLᵀ is accurate enough at [`OCP2_TOLERANCE`]), and that tolerance.
/// `bench/RESULTS.md` shows each step's effect.
pub fn ocp2_settings() -> DefaultSettings<f64> {
    let mut s = default_settings();
    s.equilibrate_enable = false;
    s.iterative_refinement_enable = false;
    s.tol_gap_abs = OCP2_TOLERANCE;
    s.tol_gap_rel = OCP2_TOLERANCE;
    s.tol_feas = OCP2_TOLERANCE;
    s
}

/// A Clarabel solver built once for a pattern and reused with value-only updates.
pub struct QpSolver {
    solver: DefaultSolver<f64>,
    /// P's values as last given to Clarabel: an unchanged P (the cost weights of a
    /// closed loop) is not handed over again, which spares Clarabel's rescaling and its
    /// KKT update.
    p_values: Vec<f64>,
}

impl QpSolver {
    /// Builds the solver for `qp`'s pattern and current values.
    ///
    /// # Errors
    /// [`SolverSetupError::Setup`] when Clarabel rejects it or updates would be refused.
    pub fn new(
        qp: &impl QpProblem,
        settings: DefaultSettings<f64>,
    ) -> Result<Self, SolverSetupError> {
        let P = CscMatrix::new(
            qp.n_var(),
            qp.n_var(),
            qp.p_colptr().to_vec(),
            qp.p_rowind().to_vec(),
            qp.p_values().clone(),
        );
        let A = CscMatrix::new(
            qp.n_con(),
            qp.n_var(),
            qp.a_colptr().to_vec(),
            qp.a_rowind().to_vec(),
            qp.a_values().clone(),
        );
        let solver = DefaultSolver::new(&P, qp.q(), &A, qp.b(), &qp.cones(), settings)
            .map_err(|e| SolverSetupError::Setup(e.to_string()))?;
        if !solver.is_data_update_allowed() {
            return Err(SolverSetupError::Setup(
                "data updates would be refused".to_owned(),
            ));
        }
        Ok(QpSolver {
            solver,
            p_values: qp.p_values().clone(),
        })
    }

    /// The warm solver in `slot` with `qp`'s values, building it on first use: the one
    /// place where the controllers' "set up once, then update values" happens.
    ///
    /// # Errors
    /// As [`QpSolver::new`] and [`QpSolver::update`].
    pub(crate) fn update_or_build<'a>(
        slot: &'a mut Option<QpSolver>,
        qp: &impl QpProblem,
        settings: impl FnOnce() -> DefaultSettings<f64>,
    ) -> Result<&'a mut QpSolver, SolverSetupError> {
        match slot {
            Some(s) => {
                s.update(qp)?;
                Ok(s)
            }
            None => Ok(slot.insert(QpSolver::new(qp, settings())?)),
        }
    }

    /// Copies `qp`'s values into the solver (no allocation).
    ///
    /// # Errors
    /// [`SolverSetupError::Update`] if Clarabel refuses (a pattern mismatch).
    pub fn update(&mut self, qp: &impl QpProblem) -> Result<(), SolverSetupError> {
        let e = |e: clarabel::solver::DataUpdateError| SolverSetupError::Update(e.to_string());
        let p = qp.p_values();
        if p.as_slice() != self.p_values.as_slice() {
            self.solver.update_P(p).map_err(e)?;
            if p.len() == self.p_values.len() {
                self.p_values.copy_from_slice(p);
            }
        }
        self.solver.update_A(qp.a_values()).map_err(e)?;
        self.solver.update_q(qp.q()).map_err(e)?;
        self.solver.update_b(qp.b()).map_err(e)
    }

    /// Solves; the primal solution is [`QpSolver::x`].
    pub fn solve(&mut self) -> QpStatus {
        self.solver.solve();
        match self.solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => QpStatus::Solved,
            SolverStatus::PrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::AlmostDualInfeasible => QpStatus::Infeasible,
            _ => QpStatus::Failed,
        }
    }

    /// Primal solution of the last solve.
    pub fn x(&self) -> &[f64] {
        &self.solver.solution.x
    }

    /// Objective ½zᵀPz + qᵀz of the last solve.
    pub fn objective(&self) -> f64 {
        self.solver.solution.obj_val
    }

    /// Dual solution of the last solve, one entry per row (Clarabel's `z`).
    pub fn duals(&self) -> &[f64] {
        &self.solver.solution.z
    }

    /// Clarabel's own solve time of the last solve \[s\].
    pub fn solve_time(&self) -> f64 {
        self.solver.solution.solve_time
    }

    /// Interior-point iterations of the last solve.
    pub fn iterations(&self) -> u32 {
        self.solver.solution.iterations
    }
}
