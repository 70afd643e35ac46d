//! One OCP engine: the description ([`Ocp2Structure`] for the pattern, [`Ocp2Data`] for
//! the values: dynamics rows, cost, boxes, general rows hard or soft, the terminal cone)
//! solved by the Riccati interior-point solver, with Clarabel on the layout assembled
//! from the same description as its backup, so that the two paths can never disagree on
//! a layout. Clarabel also certifies what the Riccati iteration cannot: a problem with
//! no feasible point ([`EngineStatus::Infeasible`]).
//!
//! Everything is allocated in [`OcpEngine::new`] but Clarabel's solver, built at the first
//! solve that needs it; a solve after that allocates nothing and never panics.

use nalgebra::SVector;

use crate::qp::{
    DynamicLayout, Ocp2Data, Ocp2Layout, Ocp2Structure, QpError, QpSolver, QpStatus, ocp2_settings,
};
use crate::riccati::{RiccatiSettings, RiccatiSolver};

/// Which solver answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Solver {
    /// The Riccati interior-point solver.
    Riccati,
    /// Clarabel, on the assembled layout.
    Clarabel,
}

/// How a solve of the engine ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EngineStatus {
    /// A plan, by this solver.
    Solved(Solver),
    /// No point meets the hard constraints (certified by Clarabel).
    Infeasible,
    /// Neither solver converged (numerical trouble, iteration limits).
    Failed,
}

impl EngineStatus {
    /// A plan is there.
    pub fn solved(self) -> bool {
        matches!(self, EngineStatus::Solved(_))
    }
}

/// The engine: both solvers of one structure, and the plan of the last solve.
pub struct OcpEngine<const NX: usize, const NU: usize> {
    structure: Ocp2Structure,
    riccati: Option<RiccatiSolver<NX, NU>>,
    layout: DynamicLayout<NX, NU>,
    clarabel: Option<QpSolver>,
    /// Clarabel's plan, unpacked (when it answered).
    x: Vec<SVector<f64, NX>>,
    u: Vec<SVector<f64, NU>>,
    sigma: f64,
    xi: Vec<f64>,
    cost: f64,
    last: Option<Solver>,
    backups: usize,
}

impl<const NX: usize, const NU: usize> OcpEngine<NX, NU> {
    /// The engine of `s` (dims NX, NU). The Riccati solver takes every structure with
    /// `initial = equality` and `input = nominal`; others are Clarabel's alone.
    ///
    /// # Errors
    /// [`QpError`] when the structure does not fit (NX, NU) or its general blocks are out
    /// of place.
    pub fn new(s: &Ocp2Structure) -> Result<Self, QpError> {
        s.check_linear()?;
        let layout = DynamicLayout::new(s.clone())?;
        let riccati = RiccatiSolver::new(s, RiccatiSettings::default()).ok();
        Ok(OcpEngine {
            structure: s.clone(),
            riccati,
            layout,
            clarabel: None,
            x: vec![SVector::zeros(); s.n + 1],
            u: vec![SVector::zeros(); s.n],
            sigma: 0.0,
            xi: vec![0.0; s.linear_slacks()],
            cost: f64::NAN,
            last: None,
            backups: 0,
        })
    }

    /// Replaces the Riccati solver's settings.
    pub fn set_riccati_settings(&mut self, settings: RiccatiSettings) {
        if let Some(r) = &mut self.riccati {
            r.set_settings(settings);
        }
    }

    /// Solves `d`: the Riccati solver first, Clarabel where it does not converge.
    pub fn solve(&mut self, d: &Ocp2Data<NX, NU>) -> EngineStatus {
        self.last = None;
        self.cost = f64::NAN;
        if let Some(r) = &mut self.riccati
            && r.solve(d).solved()
        {
            self.cost = r.cost();
            self.last = Some(Solver::Riccati);
            return EngineStatus::Solved(Solver::Riccati);
        }
        if self.riccati.is_some() {
            self.backups += 1;
        }
        self.layout.fill_from(d);
        let Ok(solver) = QpSolver::update_or_build(&mut self.clarabel, &self.layout, ocp2_settings)
        else {
            return EngineStatus::Failed;
        };
        match solver.solve() {
            QpStatus::Solved => {}
            QpStatus::Infeasible => return EngineStatus::Infeasible,
            QpStatus::Failed => return EngineStatus::Failed,
        }
        let z = solver.x();
        let mut at = crate::qp::read_plan(z, &mut self.x, &mut self.u);
        self.sigma = if self.structure.terminal_slack {
            at += 1;
            z[at - 1]
        } else {
            0.0
        };
        let m = self.xi.len();
        self.xi.copy_from_slice(&z[at..at + m]);
        self.cost = solver.objective() + d.cost_constant();
        self.last = Some(Solver::Clarabel);
        EngineStatus::Solved(Solver::Clarabel)
    }

    /// States x₀..x_N of the last plan.
    pub fn states(&self) -> &[SVector<f64, NX>] {
        match (&self.riccati, self.last) {
            (Some(r), Some(Solver::Riccati)) => r.states(),
            _ => &self.x,
        }
    }

    /// Inputs v₀..v_{N−1} of the last plan.
    pub fn inputs(&self) -> &[SVector<f64, NU>] {
        match (&self.riccati, self.last) {
            (Some(r), Some(Solver::Riccati)) => r.inputs(),
            _ => &self.u,
        }
    }

    /// The terminal slack σ of the last plan (0 without one).
    pub fn slack(&self) -> f64 {
        match (&self.riccati, self.last) {
            (Some(r), Some(Solver::Riccati)) => r.slack(),
            _ => self.sigma,
        }
    }

    /// The soft general rows' slacks ξ of the last plan, in row order.
    pub fn row_slacks(&self) -> &[f64] {
        match (&self.riccati, self.last) {
            (Some(r), Some(Solver::Riccati)) => r.row_slacks(),
            _ => &self.xi,
        }
    }

    /// The objective J of the last plan (constants included; NaN without a plan).
    pub fn cost(&self) -> f64 {
        self.cost
    }

    /// Solves that the Riccati solver did not converge on and Clarabel was asked.
    pub fn backups(&self) -> usize {
        self.backups
    }
}
