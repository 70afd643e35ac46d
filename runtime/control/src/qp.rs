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

use crate::model::WeightedHessian;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{SMatrix, SVector};

/// The structure a QP is specialised for (what `qp_layout!` takes as arguments).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ocp2Structure {
    /// States.
    pub nx: usize,
    /// Inputs.
    pub nu: usize,
    /// Horizon N.
    pub n: usize,
    /// Bounded states, sorted.
    pub state_bounds: Vec<usize>,
    /// Bounded inputs, sorted.
    pub input_bounds: Vec<usize>,
    /// Terminal ellipsoid as a second-order cone.
    pub terminal: bool,
    /// Exact-penalty slack on the terminal cone.
    pub terminal_slack: bool,
    /// `‖x₀ − x̂‖ ≤ r` instead of `x₀ = x̂`.
    pub initial_cone: bool,
    /// ū = K x + v instead of ū = v.
    pub feedback: bool,
}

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
        }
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

/// A QP built at run time by [`assemble`] (the reference for `qp_layout!`).
#[derive(Debug, Clone)]
pub struct AssembledQp {
    /// P, upper triangle.
    pub p: CscMatrix<f64>,
    /// A.
    pub a: CscMatrix<f64>,
    /// q.
    pub q: Vec<f64>,
    /// b.
    pub b: Vec<f64>,
    /// Cones.
    pub cones: Vec<SupportedConeT<f64>>,
}

impl AssembledQp {
    /// ½zᵀPz + qᵀz (P stored as its upper triangle): Clarabel's objective at `z`.
    pub fn objective(&self, z: &[f64]) -> f64 {
        let mut quad = 0.0;
        for col in 0..self.p.n {
            for idx in self.p.colptr[col]..self.p.colptr[col + 1] {
                let row = self.p.rowval[idx];
                let term = self.p.nzval[idx] * z[row] * z[col];
                quad += if row == col { 0.5 * term } else { term };
            }
        }
        quad + self.q.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
    }
}

impl QpProblem for AssembledQp {
    fn n_var(&self) -> usize {
        self.p.n
    }
    fn n_con(&self) -> usize {
        self.a.m
    }
    fn p_colptr(&self) -> &[usize] {
        &self.p.colptr
    }
    fn p_rowind(&self) -> &[usize] {
        &self.p.rowval
    }
    fn a_colptr(&self) -> &[usize] {
        &self.a.colptr
    }
    fn a_rowind(&self) -> &[usize] {
        &self.a.rowval
    }
    fn p_values(&self) -> &Vec<f64> {
        &self.p.nzval
    }
    fn a_values(&self) -> &Vec<f64> {
        &self.a.nzval
    }
    fn q(&self) -> &Vec<f64> {
        &self.q
    }
    fn b(&self) -> &Vec<f64> {
        &self.b
    }
    fn cones(&self) -> Vec<SupportedConeT<f64>> {
        self.cones.clone()
    }
}

/// A layout whose structure is known only at run time: built once by [`assemble`], then
/// every fill writes the values in place through precomputed CSC slots (no allocation;
/// the `qp_layout!` types are the faster, fully unrolled path).
#[derive(Debug, Clone)]
pub struct DynamicLayout<const NX: usize, const NU: usize> {
    structure: Ocp2Structure,
    qp: AssembledQp,
    a_slot: Vec<usize>,
    p_slot: Vec<usize>,
}

impl<const NX: usize, const NU: usize> DynamicLayout<NX, NU> {
    /// A layout for `structure` (its dims must be NX, NU).
    ///
    /// # Errors
    /// [`QpError`] when the structure does not fit NX, NU.
    pub fn new(structure: Ocp2Structure) -> Result<Self, QpError> {
        let data = Ocp2Data::<NX, NU>::new(structure.n);
        let qp = assemble(&structure, &data)?;
        let mut sink = Collect::default();
        emit(&structure, &data, &mut sink);
        Ok(DynamicLayout {
            a_slot: slots(&sink.a),
            p_slot: slots(&sink.p),
            structure,
            qp,
        })
    }
}

impl<const NX: usize, const NU: usize> Ocp2Layout<NX, NU> for DynamicLayout<NX, NU> {
    fn fill_from(&mut self, d: &Ocp2Data<NX, NU>) {
        // The structure was checked in `new`; data of another horizon are ignored (the
        // solvers size them from the structure).
        if d.horizon() != self.structure.n {
            return;
        }
        let mut sink = Scatter {
            qp: &mut self.qp,
            a_slot: &self.a_slot,
            p_slot: &self.p_slot,
            ia: 0,
            ip: 0,
            ib: 0,
        };
        emit(&self.structure, d, &mut sink);
    }
    fn layout_structure(&self) -> Ocp2Structure {
        self.structure.clone()
    }
}

impl<const NX: usize, const NU: usize> QpProblem for DynamicLayout<NX, NU> {
    fn n_var(&self) -> usize {
        self.qp.n_var()
    }
    fn n_con(&self) -> usize {
        self.qp.n_con()
    }
    fn p_colptr(&self) -> &[usize] {
        self.qp.p_colptr()
    }
    fn p_rowind(&self) -> &[usize] {
        self.qp.p_rowind()
    }
    fn a_colptr(&self) -> &[usize] {
        self.qp.a_colptr()
    }
    fn a_rowind(&self) -> &[usize] {
        self.qp.a_rowind()
    }
    fn p_values(&self) -> &Vec<f64> {
        self.qp.p_values()
    }
    fn a_values(&self) -> &Vec<f64> {
        self.qp.a_values()
    }
    fn q(&self) -> &Vec<f64> {
        self.qp.q()
    }
    fn b(&self) -> &Vec<f64> {
        self.qp.b()
    }
    fn cones(&self) -> Vec<SupportedConeT<f64>> {
        self.qp.cones()
    }
}

/// Why a structure and data do not fit together.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum QpError {
    /// Data built for another horizon.
    #[error("stage data has horizon {found}, the structure needs {expected}")]
    Horizon {
        /// Structure's N.
        expected: usize,
        /// Data's N.
        found: usize,
    },
    /// A dimension of the structure differs from the data's.
    #[error("structure has {what} = {expected}, the data {found}")]
    Dim {
        /// Which dimension.
        what: &'static str,
        /// Structure's value.
        expected: usize,
        /// Data's value.
        found: usize,
    },
    /// A bound index is out of range.
    #[error("{what} index {index} out of range 0..{dim}")]
    BoundIndex {
        /// Which list.
        what: &'static str,
        /// The index.
        index: usize,
        /// The dimension.
        dim: usize,
    },
}

/// Builds the QP of the layout above from scratch (triplets, then CSC), for any
/// structure: the straightforward reference that the specialised types are tested
/// against, and what a user whose structure is known only at run time uses.
///
/// # Errors
/// [`QpError`] when `d` does not fit `s`.
pub fn assemble<const NX: usize, const NU: usize>(
    s: &Ocp2Structure,
    d: &Ocp2Data<NX, NU>,
) -> Result<AssembledQp, QpError> {
    if s.nx != NX {
        return Err(QpError::Dim {
            what: "nx",
            expected: s.nx,
            found: NX,
        });
    }
    if s.nu != NU {
        return Err(QpError::Dim {
            what: "nu",
            expected: s.nu,
            found: NU,
        });
    }
    if d.horizon() != s.n
        || d.x_ref.len() != s.n + 1
        || d.u_ref.len() != s.n
        || d.x_min.len() != s.n + 1
        || d.u_min.len() != s.n
    {
        return Err(QpError::Horizon {
            expected: s.n,
            found: d.horizon(),
        });
    }
    for (what, list, dim) in [
        ("state_bounds", &s.state_bounds, NX),
        ("input_bounds", &s.input_bounds, NU),
    ] {
        if let Some(&index) = list.iter().find(|&&i| i >= dim) {
            return Err(QpError::BoundIndex { what, index, dim });
        }
    }
    let mut sink = Collect::default();
    let (n_var, rows) = emit(s, d, &mut sink);
    Ok(AssembledQp {
        p: csc(n_var, n_var, sink.p),
        a: csc(rows, n_var, sink.a),
        q: sink.q,
        b: sink.b,
        cones: sink.cones,
    })
}

/// Receives the entries of the QP in the one order [`emit`] produces them.
trait Sink {
    fn a(&mut self, row: usize, col: usize, v: f64);
    fn p(&mut self, row: usize, col: usize, v: f64);
    fn b(&mut self, v: f64);
    fn zero_q(&mut self, n: usize);
    fn q(&mut self, i: usize, v: f64);
    fn cone(&mut self, c: SupportedConeT<f64>);
}

/// Collects triplets (what [`assemble`] turns into CSC).
#[derive(Default)]
struct Collect {
    a: Vec<(usize, usize, f64)>,
    p: Vec<(usize, usize, f64)>,
    b: Vec<f64>,
    q: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

impl Sink for Collect {
    fn a(&mut self, row: usize, col: usize, v: f64) {
        self.a.push((row, col, v));
    }
    fn p(&mut self, row: usize, col: usize, v: f64) {
        self.p.push((row, col, v));
    }
    fn b(&mut self, v: f64) {
        self.b.push(v);
    }
    fn zero_q(&mut self, n: usize) {
        self.q = vec![0.0; n];
    }
    fn q(&mut self, i: usize, v: f64) {
        self.q[i] = v;
    }
    fn cone(&mut self, c: SupportedConeT<f64>) {
        self.cones.push(c);
    }
}

/// Writes the values in place through the triplet → CSC slot maps of a fixed structure
/// (what [`DynamicLayout::fill_from`] uses: no allocation).
struct Scatter<'a> {
    qp: &'a mut AssembledQp,
    a_slot: &'a [usize],
    p_slot: &'a [usize],
    ia: usize,
    ip: usize,
    ib: usize,
}

impl Sink for Scatter<'_> {
    fn a(&mut self, _: usize, _: usize, v: f64) {
        self.qp.a.nzval[self.a_slot[self.ia]] = v;
        self.ia += 1;
    }
    fn p(&mut self, _: usize, _: usize, v: f64) {
        self.qp.p.nzval[self.p_slot[self.ip]] = v;
        self.ip += 1;
    }
    fn b(&mut self, v: f64) {
        self.qp.b[self.ib] = v;
        self.ib += 1;
    }
    fn zero_q(&mut self, _: usize) {
        self.qp.q.fill(0.0);
    }
    fn q(&mut self, i: usize, v: f64) {
        self.qp.q[i] = v;
    }
    fn cone(&mut self, _: SupportedConeT<f64>) {}
}

/// Slot of each triplet (in emission order) in the CSC value array: the order [`csc`] sorts to.
fn slots(t: &[(usize, usize, f64)]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..t.len()).collect();
    order.sort_by_key(|&i| (t[i].1, t[i].0));
    let mut slot = vec![0; t.len()];
    for (pos, &i) in order.iter().enumerate() {
        slot[i] = pos;
    }
    slot
}

/// Emits every entry of the QP for (s, d) into `sink`; returns (variables, rows). The
/// structure and data must have been checked by [`assemble`]'s checks.
fn emit<S: Sink, const NX: usize, const NU: usize>(
    s: &Ocp2Structure,
    d: &Ocp2Data<NX, NU>,
    sink: &mut S,
) -> (usize, usize) {
    let n = s.n;
    let stage = NX + NU;
    let x = |k: usize| k * stage;
    let v = |k: usize| k * stage + NX;
    let n_var = n * stage + NX + usize::from(s.terminal_slack);
    sink.zero_q(n_var);
    let sigma = n * stage + NX;

    // Constraint rows, appended in cone order.
    let mut row = 0usize;
    if !s.initial_cone {
        for i in 0..NX {
            sink.a(row, x(0) + i, 1.0);
            sink.b(d.x_hat[i]);
            row += 1;
        }
    }
    for k in 0..n {
        let abar = if s.feedback {
            d.a[k] + d.b[k] * d.k[k]
        } else {
            d.a[k]
        };
        for r in 0..NX {
            sink.a(row, x(k + 1) + r, 1.0);
            for c in 0..NX {
                sink.a(row, x(k) + c, -abar[(r, c)]);
            }
            for c in 0..NU {
                sink.a(row, v(k) + c, -d.b[k][(r, c)]);
            }
            sink.b(d.c[k][r]);
            row += 1;
        }
    }
    sink.cone(SupportedConeT::ZeroConeT(row));
    let nonneg_start = row;
    for k in 1..=n {
        for &i in &s.state_bounds {
            sink.a(row, x(k) + i, 1.0);
            sink.b(d.x_max[k][i]);
            sink.a(row + 1, x(k) + i, -1.0);
            sink.b(-d.x_min[k][i]);
            row += 2;
        }
    }
    for k in 0..n {
        for &j in &s.input_bounds {
            for (sign, bound) in [(1.0, d.u_max[k][j]), (-1.0, -d.u_min[k][j])] {
                sink.a(row, v(k) + j, sign);
                if s.feedback {
                    for i in 0..NX {
                        sink.a(row, x(k) + i, sign * d.k[k][(j, i)]);
                    }
                }
                sink.b(bound);
                row += 1;
            }
        }
    }
    if s.terminal_slack {
        sink.a(row, sigma, -1.0);
        sink.b(0.0);
        row += 1;
    }
    if row > nonneg_start {
        sink.cone(SupportedConeT::NonnegativeConeT(row - nonneg_start));
    }
    if s.initial_cone {
        sink.b(d.r_init);
        for i in 0..NX {
            sink.a(row + 1 + i, x(0) + i, 1.0);
            sink.b(d.x_hat[i]);
        }
        row += NX + 1;
        sink.cone(SupportedConeT::SecondOrderConeT(NX + 1));
    }
    if s.terminal {
        if s.terminal_slack {
            sink.a(row, sigma, -1.0);
        }
        sink.b(d.eps);
        let lx = d.terminal_factor * d.x_ref[n];
        for r in 0..NX {
            for c in 0..NX {
                sink.a(row + 1 + r, x(n) + c, d.terminal_factor[(r, c)]);
            }
            sink.b(lx[r]);
        }
        row += NX + 1;
        sink.cone(SupportedConeT::SecondOrderConeT(NX + 1));
    }

    // Cost: upper triangle of 2·Hessian.
    for k in 0..n {
        let rk = SMatrix::<f64, NU, NX>::from_fn(|j, i| d.r[j] * d.k[k][(j, i)]);
        let hxx = d.k[k].transpose() * rk;
        let (gx, gv) = d.input_reference_gradient(k, s.feedback);
        for c in 0..NX {
            if s.feedback {
                for r in 0..=c {
                    let diag = if r == c { d.q[r] } else { 0.0 };
                    sink.p(x(k) + r, x(k) + c, 2.0 * (diag + hxx[(r, c)]));
                }
            } else {
                sink.p(x(k) + c, x(k) + c, 2.0 * d.q[c]);
            }
            sink.q(x(k) + c, -2.0 * d.q[c] * d.x_ref[k][c] + gx[c]);
        }
        for j in 0..NU {
            if s.feedback {
                for i in 0..NX {
                    sink.p(x(k) + i, v(k) + j, 2.0 * rk[(j, i)]);
                }
            }
            sink.p(v(k) + j, v(k) + j, 2.0 * d.r[j]);
            sink.q(v(k) + j, gv[j]);
        }
    }
    let px = d.terminal_p * d.x_ref[n];
    for c in 0..NX {
        for r in 0..=c {
            sink.p(x(n) + r, x(n) + c, 2.0 * d.terminal_p[(r, c)]);
        }
        sink.q(x(n) + c, -2.0 * px[c]);
    }
    if s.terminal_slack {
        sink.q(sigma, d.slack_weight);
    }
    (n_var, row)
}

/// CSC from triplets, keeping every entry given (explicit zeros included).
fn csc(m: usize, n: usize, mut t: Vec<(usize, usize, f64)>) -> CscMatrix<f64> {
    t.sort_by_key(|&(r, c, _)| (c, r));
    let mut colptr = vec![0usize; n + 1];
    for &(_, c, _) in &t {
        colptr[c + 1] += 1;
    }
    for c in 0..n {
        colptr[c + 1] += colptr[c];
    }
    let rowval = t.iter().map(|&(r, _, _)| r).collect();
    let nzval = t.iter().map(|&(_, _, v)| v).collect();
    CscMatrix::new(m, n, colptr, rowval, nzval)
}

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
    pub fn update_or_build<'a>(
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
