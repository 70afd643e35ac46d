//! The sparse QP of OCP 2 (Eq. 31–32): layout contract, stage data, the run-time
//! reference assembler, and the warm Clarabel solver that both feed.
//!
//! # Layout (the contract `qp_layout!` and [`assemble`] both implement)
//!
//! Variables `z = (x₀, v₀, x₁, v₁, …, x_{N−1}, v_{N−1}, x_N [, σ])`.
//!
//! Clarabel solves `min ½zᵀPz + qᵀz` s.t. `Az + s = b`, `s ∈ K`. Rows, in order:
//! 1. **Zero cone**: `x₀ = x̂` (only with `initial = equality`), then for k = 0..N−1 the
//!    dynamics `x_{k+1} − Ā_k x_k − B_k v_k = c_k` (Eq. 32b, discretised), Ā = A (nominal)
//!    or A + BK (feedback).
//! 2. **Nonnegative cone**: for k = 1..N and each bounded state i, `x_k,i ≤ x̄_k,i` then
//!    `−x_k,i ≤ −x̲_k,i` (the tightened bounds of Eq. 32d); for k = 0..N−1 and each bounded
//!    input j, the same for ū_k,j (ū = v, or ū = K_k x_k + v in feedback mode); then `σ ≥ 0`
//!    when the terminal slack is on.
//! 3. **Initial-set cone** (with `initial = cone`): `(r, x̂ − x₀) ∈ SOC`, i.e. x₀ lies in
//!    the predicted set of Lemma 3 (Eq. 32a).
//! 4. **Terminal cone** (with `terminal = ellipsoid`): `(ε + σ, L(x^T − x_N)) ∈ SOC`, i.e.
//!    ‖x_N − x^T‖_P ≤ ε + σ with `LᵀL = P` (Eq. 32e); σ is the exact-penalty slack,
//!    weighted linearly by `slack_weight`.
//!
//! Cost: Σ_{k<N} ‖x_k − r_k‖²_Q + ‖ū_k‖²_R + ‖x_N − x^T‖²_P (Q, R diagonal; free
//! dimensions have weight 0 and keep their structural zero), so `P = 2·Hessian` and
//! `q = −2·Q r`. P is stored as its upper triangle; every structural zero is kept so
//! the pattern never depends on the values.

#![allow(non_snake_case)]

mod assemble;
mod clarabel;
mod rows;

pub(crate) use assemble::read_plan;
pub use assemble::{AssembledQp, DynamicLayout, QpError, assemble};
pub use clarabel::{
    OCP2_TOLERANCE, QpSolver, QpStatus, SolverSetupError, default_settings, ocp2_settings,
};
pub use rows::LinearRow;
/// The structure (the shared description, also `qp_layout!`'s): see its crate.
pub use smooth_mpc_ocp_structure::{LinearBlock, Ocp2Structure, Sizes, StructureError};
// (`StageLinear` and `StageHessian` are defined below, with the data.)

use crate::model::WeightedHessian;
use ::clarabel::solver::SupportedConeT;
use nalgebra::{SMatrix, SVector};

/// Numeric data of one OCP 2: per-stage linearisation, weights, references, bounds.
///
/// Built once with [`Ocp2Data::new`] (the only allocation); overwritten every step.
#[derive(Debug, Clone, PartialEq)]
pub struct Ocp2Data<const NX: usize, const NU: usize> {
    /// A_k, k = 0..N−1 (discrete).
    pub a: Vec<SMatrix<f64, NX, NX>>,
    /// B_k.
    pub b: Vec<SMatrix<f64, NX, NU>>,
    /// Affine term c_k.
    pub c: Vec<SVector<f64, NX>>,
    /// Tube feedback K_k (used in feedback mode).
    pub k: Vec<SMatrix<f64, NU, NX>>,
    /// Diagonal of Q (0 for free dimensions).
    pub q: SVector<f64, NX>,
    /// Diagonal of R.
    pub r: SVector<f64, NU>,
    /// References r_k, k = 0..N (r_N = x^T).
    pub x_ref: Vec<SVector<f64, NX>>,
    /// Input references u_ref,k, k = 0..N−1 (the equilibrium input of a goal; R weighs
    /// u − u_ref).
    pub u_ref: Vec<SVector<f64, NU>>,
    /// Terminal weight P (symmetric).
    pub terminal_p: SMatrix<f64, NX, NX>,
    /// L with LᵀL = P, for the terminal cone.
    pub terminal_factor: SMatrix<f64, NX, NX>,
    /// Terminal radius ε.
    pub eps: f64,
    /// Predicted initial state x̂.
    pub x_hat: SVector<f64, NX>,
    /// Radius r of the initial set.
    pub r_init: f64,
    /// Tightened lower state bounds, k = 0..N (index 0 unused).
    pub x_min: Vec<SVector<f64, NX>>,
    /// Tightened upper state bounds.
    pub x_max: Vec<SVector<f64, NX>>,
    /// Tightened lower input bounds, k = 0..N−1.
    pub u_min: Vec<SVector<f64, NU>>,
    /// Tightened upper input bounds.
    pub u_max: Vec<SVector<f64, NU>>,
    /// Weight of the terminal slack σ (exact penalty).
    pub slack_weight: f64,
    /// Curvature of the dynamics per stage, k = 0..N−1, added to the cost's Hessian
    /// (OCP 1's SQP with the Lagrangian Hessian; empty: none). Read by the Riccati solver
    /// only; Clarabel's layout leaves it out.
    pub stage_hessians: Vec<StageHessian<NX, NU>>,
    /// The general rows' values, block after block of the structure's
    /// [`Ocp2Structure::linear`] (empty: none).
    pub linear: Vec<LinearRow<NX, NU>>,
    /// Linear cost terms q_kᵀx_k + r_kᵀu_k per stage, k = 0..=N (r_N unused; empty: none):
    /// with the diagonal Q, R and [`Ocp2Data::stage_hessians`], a general quadratic cost.
    pub stage_linear: Vec<StageLinear<NX, NU>>,
}

/// A stage's linear cost q·x + r·u ([`Ocp2Data::stage_linear`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageLinear<const NX: usize, const NU: usize> {
    /// q_k.
    pub q: SVector<f64, NX>,
    /// r_k.
    pub r: SVector<f64, NU>,
}

impl<const NX: usize, const NU: usize> StageLinear<NX, NU> {
    /// Its value at (x, u) (`u` `None` at stage N).
    #[must_use]
    #[inline(always)]
    pub fn value(&self, x: &SVector<f64, NX>, u: Option<&SVector<f64, NU>>) -> f64 {
        self.q.dot(x) + u.map_or(0.0, |u| self.r.dot(u))
    }
}

/// A stage's curvature term ½ (z − z̄)ᵀ H (z − z̄) in z = (x, u), added to OCP 1's QP cost
/// by the SQP with the Lagrangian Hessian: H = ∇²(νᵀF) at its iterate z̄ = (x̄, ū), the RK4
/// step's curvature weighted by the dynamics multipliers (the cost's own Hessian is the
/// diagonal weights). Not PSD in general: the Riccati recursion needs only its reduced
/// Hessians positive definite, and says so when they are not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageHessian<const NX: usize, const NU: usize> {
    /// H.
    pub h: WeightedHessian<NX, NU>,
    /// x̄.
    pub x: SVector<f64, NX>,
    /// ū.
    pub u: SVector<f64, NU>,
}

impl<const NX: usize, const NU: usize> StageHessian<NX, NU> {
    /// No curvature at z̄ = 0.
    #[must_use]
    pub fn zero() -> Self {
        StageHessian {
            h: WeightedHessian::zeros(),
            x: SVector::zeros(),
            u: SVector::zeros(),
        }
    }

    /// The gradient of the term at (x, u): (H_xx Δx + H_uxᵀ Δu, H_ux Δx + H_uu Δu).
    /// Inlined everywhere, so that the Riccati solver's AVX2 steps run it as theirs.
    #[must_use]
    #[inline(always)]
    pub fn gradient(
        &self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
    ) -> (SVector<f64, NX>, SVector<f64, NU>) {
        let (dx, du) = (x - self.x, u - self.u);
        (
            self.h.xx * dx + self.h.ux.transpose() * du,
            self.h.ux * dx + self.h.uu * du,
        )
    }

    /// The term's value at (x, u).
    #[must_use]
    #[inline(always)]
    pub fn value(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> f64 {
        let (gx, gu) = self.gradient(x, u);
        0.5 * ((x - self.x).dot(&gx) + (u - self.u).dot(&gu))
    }
}

impl<const NX: usize, const NU: usize> Ocp2Data<NX, NU> {
    /// Zeroed data for horizon `n`.
    pub fn new(n: usize) -> Self {
        Ocp2Data {
            a: vec![SMatrix::zeros(); n],
            b: vec![SMatrix::zeros(); n],
            c: vec![SVector::zeros(); n],
            k: vec![SMatrix::zeros(); n],
            q: SVector::zeros(),
            r: SVector::zeros(),
            x_ref: vec![SVector::zeros(); n + 1],
            u_ref: vec![SVector::zeros(); n],
            terminal_p: SMatrix::zeros(),
            terminal_factor: SMatrix::zeros(),
            eps: 0.0,
            x_hat: SVector::zeros(),
            r_init: 0.0,
            x_min: vec![SVector::zeros(); n + 1],
            x_max: vec![SVector::zeros(); n + 1],
            u_min: vec![SVector::zeros(); n],
            u_max: vec![SVector::zeros(); n],
            slack_weight: 0.0,
            stage_hessians: Vec::new(),
            linear: Vec::new(),
            stage_linear: Vec::new(),
        }
    }

    /// Zeroed data for `s`: its horizon, and a zero row for each of its general rows.
    pub fn for_structure(s: &Ocp2Structure) -> Self {
        let mut d = Self::new(s.n);
        d.linear = vec![LinearRow::zero(); s.linear_rows()];
        d
    }

    /// The horizon the data was built for.
    pub fn horizon(&self) -> usize {
        self.a.len()
    }

    /// Σ_{k<N} (r_kᵀQr_k + u_ref,kᵀRu_ref,k) + x^TᵀPx^T: what OCP 2's J adds to the QP's
    /// ½zᵀPz + qᵀz (the QP leaves out the constant terms of the tracking cost).
    pub fn cost_constant(&self) -> f64 {
        let n = self.horizon();
        let mut c = (self.x_ref[n].transpose() * self.terminal_p * self.x_ref[n])[(0, 0)];
        for r in &self.x_ref[..n] {
            c += r.component_mul(r).dot(&self.q);
        }
        for u in &self.u_ref {
            c += u.component_mul(u).dot(&self.r);
        }
        // ½ z̄ᵀHz̄ of each stage term ½(z − z̄)ᵀH(z − z̄), for a layout that carries them.
        for h in &self.stage_hessians {
            c += h.value(&SVector::zeros(), &SVector::zeros());
        }
        c
    }

    /// The linear cost of stage k's input variable, −2R u_ref,k, and what it adds to the
    /// state's, −2K_kᵀR u_ref,k when the input is u = v + K_k x (feedback mode).
    pub fn input_reference_gradient(
        &self,
        k: usize,
        feedback: bool,
    ) -> (SVector<f64, NX>, SVector<f64, NU>) {
        let gv = self.u_ref[k].component_mul(&self.r) * -2.0;
        let gx = if feedback {
            self.k[k].transpose() * gv
        } else {
            SVector::zeros()
        };
        (gx, gv)
    }
}

/// A QP in Clarabel's form with a fixed pattern; implemented by `qp_layout!` types and
/// by [`AssembledQp`].
pub trait QpProblem {
    /// Variables.
    fn n_var(&self) -> usize;
    /// Rows.
    fn n_con(&self) -> usize;
    /// Column pointers of P's upper triangle.
    fn p_colptr(&self) -> &[usize];
    /// Row indices of P.
    fn p_rowind(&self) -> &[usize];
    /// Column pointers of A.
    fn a_colptr(&self) -> &[usize];
    /// Row indices of A.
    fn a_rowind(&self) -> &[usize];
    /// Values of P in pattern order.
    fn p_values(&self) -> &Vec<f64>;
    /// Values of A in pattern order.
    fn a_values(&self) -> &Vec<f64>;
    /// Linear cost.
    fn q(&self) -> &Vec<f64>;
    /// Right-hand side.
    fn b(&self) -> &Vec<f64>;
    /// The cones, in row order.
    fn cones(&self) -> Vec<SupportedConeT<f64>>;
}

/// A QP layout for OCP 2 data of dims (NX, NU): what `qp_layout!` types implement, so
/// that solvers (OCP 1's SQP, the smooth controller) are generic over the layout.
pub trait Ocp2Layout<const NX: usize, const NU: usize>: QpProblem {
    /// Writes all values from `d` (no allocation for `qp_layout!` types).
    fn fill_from(&mut self, d: &Ocp2Data<NX, NU>);
    /// The structure of the layout.
    fn layout_structure(&self) -> Ocp2Structure;
}
