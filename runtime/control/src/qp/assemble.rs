//! The reference assembler of the layout (triplets, then CSC) and the run-time layout
//! that fills its values in place.

#![allow(non_snake_case)]

use super::{
    Ocp2Data, Ocp2Layout, Ocp2Structure, QpProblem, StageHessian, StageLinear, StructureError,
};
use ::clarabel::algebra::CscMatrix;
use ::clarabel::solver::SupportedConeT;
use nalgebra::{SMatrix, SVector};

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
        let data = Ocp2Data::<NX, NU>::for_structure(&structure);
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
        // The structure was checked in `new`; data of another horizon or another count of
        // general rows are ignored (the solvers size them from the structure).
        if d.horizon() != self.structure.n || d.linear.len() != self.structure.linear_rows() {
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
#[derive(Debug, Clone, thiserror::Error, PartialEq, Eq)]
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
    /// The structure itself cannot be laid out (a bound index, a general block out of
    /// place, stage costs with feedback).
    #[error(transparent)]
    Structure(#[from] StructureError),
    /// The data's general rows are not the structure's count.
    #[error("the data has {found} general constraint rows, the structure {expected}")]
    LinearRows {
        /// Rows of the structure's blocks.
        expected: usize,
        /// Rows of the data.
        found: usize,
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
    s.check()?;
    if d.linear.len() != s.linear_rows() {
        return Err(QpError::LinearRows {
            expected: s.linear_rows(),
            found: d.linear.len(),
        });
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

/// The plan in a solution `z` of a layout that [`assemble`] wrote: stage k's x_k at
/// k·(NX + NU) with its u_k after it, x_N last. Writes `xs` (N + 1 states) and `us` (N
/// inputs, N = `us.len()`) and returns the offset after x_N, where σ follows when the
/// structure has the terminal slack, then the rows' slacks ξ: the one reader of the order
/// written here.
pub(crate) fn read_plan<const NX: usize, const NU: usize>(
    z: &[f64],
    xs: &mut [SVector<f64, NX>],
    us: &mut [SVector<f64, NU>],
) -> usize {
    let (n, stage) = (us.len(), NX + NU);
    for k in 0..n {
        xs[k] = SVector::from_column_slice(&z[k * stage..k * stage + NX]);
        us[k] = SVector::from_column_slice(&z[k * stage + NX..(k + 1) * stage]);
    }
    xs[n] = SVector::from_column_slice(&z[n * stage..n * stage + NX]);
    n * stage + NX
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
    // The columns and counts are the structure's own bookkeeping (the macro's too).
    let n = s.n;
    let x = |k: usize| s.x_col(k);
    let v = |k: usize| s.v_col(k);
    let sigma = s.sigma_col();
    // The soft general rows' slacks ξ follow σ.
    let xi0 = s.xi_col();
    let n_var = s.sizes().n_var;
    sink.zero_q(n_var);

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
    // General rows c·x_k + d·ū_k − ξ ≤ b (ū = K x + v in feedback mode), then −ξ ≤ 0.
    let mut next = d.linear.iter();
    let mut xi = xi0;
    for block in &s.linear {
        let k = block.stage;
        for _ in 0..block.rows {
            let Some(r) = next.next() else { break };
            let cx = if s.feedback && k < n {
                r.c + d.k[k].transpose() * r.d
            } else {
                r.c
            };
            for i in 0..NX {
                sink.a(row, x(k) + i, cx[i]);
            }
            if k < n {
                for j in 0..NU {
                    sink.a(row, v(k) + j, r.d[j]);
                }
            }
            if block.soft {
                sink.a(row, xi, -1.0);
                xi += 1;
            }
            sink.b(r.upper);
            row += 1;
        }
    }
    for j in xi0..n_var {
        sink.a(row, j, -1.0);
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

    // Cost: upper triangle of 2·Hessian (with `stage_costs`, each stage's whole blocks:
    // its ½(z − z̄)ᵀH(z − z̄) adds H to P and −H z̄ to q), and the linear terms.
    let no_linear = StageLinear {
        q: SVector::zeros(),
        r: SVector::zeros(),
    };
    for k in 0..n {
        let rk = SMatrix::<f64, NU, NX>::from_fn(|j, i| d.r[j] * d.k[k][(j, i)]);
        let hxx = d.k[k].transpose() * rk;
        let (gx, gv) = d.input_reference_gradient(k, s.feedback);
        let h = s.stage_costs.then(|| {
            d.stage_hessians
                .get(k)
                .copied()
                .unwrap_or_else(StageHessian::zero)
        });
        let (hx, hu) = h.map_or((SVector::zeros(), SVector::zeros()), |h| {
            h.gradient(&SVector::zeros(), &SVector::zeros())
        });
        let lin = d.stage_linear.get(k).unwrap_or(&no_linear);
        for c in 0..NX {
            if s.feedback {
                for r in 0..=c {
                    let diag = if r == c { d.q[r] } else { 0.0 };
                    sink.p(x(k) + r, x(k) + c, 2.0 * (diag + hxx[(r, c)]));
                }
            } else if let Some(h) = &h {
                for r in 0..=c {
                    let diag = if r == c { 2.0 * d.q[r] } else { 0.0 };
                    sink.p(x(k) + r, x(k) + c, diag + h.h.xx[(r, c)]);
                }
            } else {
                sink.p(x(k) + c, x(k) + c, 2.0 * d.q[c]);
            }
            sink.q(
                x(k) + c,
                -2.0 * d.q[c] * d.x_ref[k][c] + gx[c] + hx[c] + lin.q[c],
            );
        }
        for j in 0..NU {
            if s.feedback {
                for i in 0..NX {
                    sink.p(x(k) + i, v(k) + j, 2.0 * rk[(j, i)]);
                }
            }
            if let Some(h) = &h {
                for i in 0..NX {
                    sink.p(x(k) + i, v(k) + j, h.h.ux[(j, i)]);
                }
                for r in 0..=j {
                    let diag = if r == j { 2.0 * d.r[j] } else { 0.0 };
                    sink.p(v(k) + r, v(k) + j, diag + h.h.uu[(r, j)]);
                }
            } else {
                sink.p(v(k) + j, v(k) + j, 2.0 * d.r[j]);
            }
            sink.q(v(k) + j, gv[j] + hu[j] + lin.r[j]);
        }
    }
    let px = d.terminal_p * d.x_ref[n];
    let lin = d.stage_linear.get(n).unwrap_or(&no_linear);
    for c in 0..NX {
        for r in 0..=c {
            sink.p(x(n) + r, x(n) + c, 2.0 * d.terminal_p[(r, c)]);
        }
        sink.q(x(n) + c, -2.0 * px[c] + lin.q[c]);
    }
    if s.terminal_slack {
        sink.q(sigma, d.slack_weight);
    }
    let mut xi = xi0;
    let mut next = d.linear.iter();
    for block in &s.linear {
        for _ in 0..block.rows {
            let Some(r) = next.next() else { break };
            if block.soft {
                sink.p(xi, xi, 2.0 * r.l2);
                sink.q(xi, r.l1);
                xi += 1;
            }
        }
    }
    debug_assert_eq!(
        row,
        s.sizes().n_con,
        "the rows written are the structure's count"
    );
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
