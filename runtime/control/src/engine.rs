//! One OCP engine: the description ([`Ocp2Structure`] for the pattern, [`Ocp2Data`] for
//! the values: dynamics rows, cost, boxes, general rows hard or soft, the terminal cone)
//! solved by the Riccati interior-point solver, with Clarabel on the layout assembled
//! from the same description as its backup, so that the two paths can never disagree on
//! a layout. Clarabel also certifies what the Riccati iteration cannot: a problem with
//! no feasible point ([`EngineStatus::Infeasible`]).
//!
//! The Clarabel layout is any [`Ocp2Layout`] of the structure: the run-time
//! [`DynamicLayout`] ([`OcpEngine::new`]) or a `qp_layout!` type ([`OcpEngine::with_layout`]).
//! Every controller's QP goes through an engine: OCP 2 of the smooth controller's planner
//! ([`OcpEngine::solve`]), and each QP of OCP 1's SQP (the ideal, time-triggered and RTI
//! controllers, the smooth controller's first plan), which runs the two solvers one at a
//! time ([`OcpEngine::solve_riccati`], [`OcpEngine::solve_clarabel`]) for its own retry
//! between them (the cost's Hessian in place of the Lagrangian's).
//!
//! Everything is allocated in the constructor and at the first solve, which builds
//! Clarabel's solver even when the Riccati solver answers, so that a later backup solve
//! allocates nothing; no solve panics.

use clarabel::solver::DefaultSettings;
use nalgebra::SVector;

use crate::qp::{
    DynamicLayout, Ocp2Data, Ocp2Layout, Ocp2Structure, QpError, QpSolver, QpStatus, ocp2_settings,
};
use crate::riccati::{RiccatiSettings, RiccatiSolver, RiccatiStatus};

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
pub struct OcpEngine<const NX: usize, const NU: usize, L = DynamicLayout<NX, NU>> {
    structure: Ocp2Structure,
    riccati: Option<RiccatiSolver<NX, NU>>,
    layout: L,
    clarabel: Option<QpSolver>,
    clarabel_settings: fn() -> DefaultSettings<f64>,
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
    /// The engine of `s` (dims NX, NU) on the run-time layout, the Riccati solver with its
    /// default settings, Clarabel with OCP 2's. The Riccati solver takes every structure
    /// with `initial = equality` and `input = nominal`; others are Clarabel's alone.
    ///
    /// # Errors
    /// [`QpError`] when the structure does not fit (NX, NU) or its general blocks are out
    /// of place.
    pub fn new(s: &Ocp2Structure) -> Result<Self, QpError> {
        Self::with_layout(
            DynamicLayout::new(s.clone())?,
            RiccatiSettings::default(),
            ocp2_settings,
        )
    }
}

impl<const NX: usize, const NU: usize, L: Ocp2Layout<NX, NU>> OcpEngine<NX, NU, L> {
    /// The engine of `layout`'s structure: the Riccati solver with `riccati` (where the
    /// structure is one it solves), Clarabel with `clarabel_settings`.
    ///
    /// # Errors
    /// [`QpError`] when the structure's general blocks are out of place.
    pub fn with_layout(
        layout: L,
        riccati: RiccatiSettings,
        clarabel_settings: fn() -> DefaultSettings<f64>,
    ) -> Result<Self, QpError> {
        let s = layout.layout_structure();
        s.check_linear()?;
        let riccati = RiccatiSolver::new(&s, riccati).ok();
        Ok(OcpEngine {
            riccati,
            layout,
            clarabel: None,
            clarabel_settings,
            x: vec![SVector::zeros(); s.n + 1],
            u: vec![SVector::zeros(); s.n],
            sigma: 0.0,
            xi: vec![0.0; s.linear_slacks()],
            cost: f64::NAN,
            last: None,
            backups: 0,
            structure: s,
        })
    }

    /// Replaces the Riccati solver's settings.
    pub fn set_riccati_settings(&mut self, settings: RiccatiSettings) {
        if let Some(r) = &mut self.riccati {
            r.set_settings(settings);
        }
    }

    /// The structure.
    pub fn structure(&self) -> &Ocp2Structure {
        &self.structure
    }

    /// The Riccati solver, when the structure has one.
    pub fn riccati(&self) -> Option<&RiccatiSolver<NX, NU>> {
        self.riccati.as_ref()
    }

    /// The Riccati solver, when the structure has one (its factors, its gains).
    pub fn riccati_mut(&mut self) -> Option<&mut RiccatiSolver<NX, NU>> {
        self.riccati.as_mut()
    }

    /// Drops the Riccati solver: every solve is Clarabel's (for comparisons, benchmarks).
    pub fn clarabel_only(&mut self) {
        self.riccati = None;
    }

    /// The Clarabel layout (its values are those of the last solve that filled it).
    pub fn layout(&self) -> &L {
        &self.layout
    }

    /// The warm Clarabel solver, once the first solve has built it.
    pub fn clarabel(&self) -> Option<&QpSolver> {
        self.clarabel.as_ref()
    }

    /// Solves `d`: the Riccati solver first, Clarabel where it does not converge.
    pub fn solve(&mut self, d: &Ocp2Data<NX, NU>) -> EngineStatus {
        if self
            .solve_riccati(d, None)
            .is_some_and(RiccatiStatus::solved)
        {
            return EngineStatus::Solved(Solver::Riccati);
        }
        if self.riccati.is_some() {
            self.backups += 1;
        }
        match self.solve_clarabel(d) {
            QpStatus::Solved => EngineStatus::Solved(Solver::Clarabel),
            QpStatus::Infeasible => EngineStatus::Infeasible,
            QpStatus::Failed => EngineStatus::Failed,
        }
    }

    /// Builds Clarabel's solver at the first solve (from `d`), so that no later backup
    /// allocates.
    fn prebuild(&mut self, d: &Ocp2Data<NX, NU>) {
        if self.clarabel.is_none() {
            self.layout.fill_from(d);
            self.clarabel = QpSolver::new(&self.layout, (self.clarabel_settings)()).ok();
        }
    }

    /// The Riccati solver alone (warm-started from its last iterate shifted by
    /// `warm_shift` stages when given); `None` when the structure has none. Its plan is
    /// the engine's when it solved.
    pub fn solve_riccati(
        &mut self,
        d: &Ocp2Data<NX, NU>,
        warm_shift: Option<usize>,
    ) -> Option<RiccatiStatus> {
        self.last = None;
        self.cost = f64::NAN;
        self.riccati.as_ref()?;
        self.prebuild(d);
        let r = self.riccati.as_mut()?;
        let status = match warm_shift {
            Some(shift) => r.solve_warm(d, shift),
            None => r.solve(d),
        };
        if status.solved() {
            self.cost = r.cost();
            self.last = Some(Solver::Riccati);
        }
        Some(status)
    }

    /// Clarabel alone, on the layout filled from `d`. Its plan (and σ, ξ) is the engine's
    /// when it solved.
    pub fn solve_clarabel(&mut self, d: &Ocp2Data<NX, NU>) -> QpStatus {
        self.last = None;
        self.cost = f64::NAN;
        self.prebuild(d);
        self.layout.fill_from(d);
        let Ok(solver) =
            QpSolver::update_or_build(&mut self.clarabel, &self.layout, self.clarabel_settings)
        else {
            return QpStatus::Failed;
        };
        let status = solver.solve();
        if status != QpStatus::Solved {
            return status;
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
        QpStatus::Solved
    }

    /// Which solver answered the last solve (`None` when neither did).
    pub fn answered_by(&self) -> Option<Solver> {
        self.last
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

    /// Solves that the Riccati solver did not converge on and Clarabel was asked
    /// ([`OcpEngine::solve`]'s; a caller of the two solvers counts its own).
    pub fn backups(&self) -> usize {
        self.backups
    }
}
