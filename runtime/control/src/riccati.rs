//! Structure-exploiting interior-point solver of OCP 2 (Eq. 31–32): Mehrotra
//! predictor–corrector, each Newton step one backward Riccati recursion over the stages.
//!
//! It solves the problem of [`crate::qp`]'s layout contract for `initial = equality` and
//! `input = nominal` (what the smooth controller and OCP 1's SQP use):
//!
//! ```text
//! min  Σ_{k<N} ‖x_k − r_k‖²_Q + ‖v_k‖²_R + ‖x_N − x^T‖²_P + w σ
//! s.t. x₀ = x̂,  x_{k+1} = A_k x_k + B_k v_k + c_k,
//!      x̲_k ≤ x_k ≤ x̄_k (bounded states, k ≥ 1),  u̲_k ≤ v_k ≤ ū_k (bounded inputs),
//!      ‖L(x_N − x^T)‖ ≤ ε + σ,  σ ≥ 0          (terminal cone and its slack)
//! ```
//!
//! Inequalities are `Gz + s = b`, `s ∈ K`, with multipliers `λ ∈ K`; the box and σ rows
//! are the nonnegative orthant, the terminal row a second-order cone with Nesterov–Todd
//! scaling W (`W λ = W⁻¹ s = λ̃`). Eliminating `Δs`, `Δλ` leaves a stage-wise QP in
//! `Δz` whose Hessian is the cost's plus `GᵀW⁻²G` — diagonal on the boxes, one dense
//! (nx + 1)² block on (x_N, σ) — and the dynamics as equalities: one Riccati recursion
//! (N Cholesky factorisations of nu × nu) solves it exactly, instead of a sparse LDLᵀ of
//! the whole KKT matrix.
//!
//! The states of every iterate are the rollout of its inputs (x₀ = x̂, then the dynamics),
//! so the equalities hold exactly and the recursion needs no P_k beyond the next stage.
//! A solve stops on the largest single complementarity product (HPIPM's rule,
//! [`GapMeasure::Largest`]), which asks the same of every stage at any horizon, so the
//! iteration count does not grow with N; the fraction of a step to the boundary moves to 1
//! as the affine step succeeds; and a direction whose u/σ stationarity rows are left
//! inexact by the conditioning of an active terminal cone and slack (W⁻² spans ~1/μ) is
//! refined on the same factors ([`RiccatiSolver::solve`] to the full tolerances there).
//!
//! Everything is preallocated in [`RiccatiSolver::new`]; a solve
//! allocates nothing and never panics (non-finite data or a non-positive pivot is a
//! [`RiccatiStatus::NumericalError`]). The steps of an iteration are `#[inline(never)]`,
//! so that a profile (`cargo xtask bench-peers`) names them; each is a pass over all
//! stages, so the call costs nothing measurable.

#![allow(non_snake_case)]

use nalgebra::{SMatrix, SVector};

use crate::qp::{Ocp2Data, Ocp2Structure};

/// Relative residual and gap that an iterate must reach to be returned as
/// [`RiccatiStatus::AlmostSolved`] (Clarabel's reduced tolerance).
pub const REDUCED_TOLERANCE: f64 = 5e-5;

/// Iterative refinement of a direction stops once its Newton residual is below this,
/// relative to 1 + the cost gradient's magnitude (a tenth of the default `tol_feas`).
const REFINE_BELOW: f64 = 1e-9;

/// At most this many refinement solves per direction.
const MAX_REFINEMENTS: usize = 2;

/// Settings of [`RiccatiSolver`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RiccatiSettings {
    /// Iteration limit.
    pub max_iter: u32,
    /// Feasibility tolerance: primal residuals relative to 1 + the data's magnitude, dual
    /// ones to 1 + the cost gradient's.
    pub tol_feas: f64,
    /// Absolute tolerance on the complementarity gap sᵀλ.
    pub tol_gap_abs: f64,
    /// Relative tolerance on sᵀλ / |objective|.
    pub tol_gap_rel: f64,
    /// Fraction of the distance to the cone boundary a step may take while far from
    /// convergence; it moves towards 1 (at most 1 − (1 − it)/100) as the affine step's
    /// predicted gap μ_aff/μ falls.
    pub step_fraction: f64,
    /// What the gap tolerances measure.
    pub gap_measure: GapMeasure,
}

/// The complementarity measure that [`RiccatiSettings::tol_gap_abs`] and
/// [`RiccatiSettings::tol_gap_rel`] bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GapMeasure {
    /// The largest product of one row, s_iλ_i (the terminal cone's sᵀλ as one row): the
    /// ∞-norm of the complementarity residual that HPIPM (acados' Riccati interior-point
    /// solver) stops on. It asks the same accuracy of every stage whatever the horizon, so
    /// the iteration count does not grow with N.
    Largest,
    /// The whole sᵀλ (Clarabel's and ECOS's measure), a bound on the objective's
    /// suboptimality. It is a sum over the ≈ 2(nx + nu)N rows, so the same tolerance asks a
    /// per-row accuracy that shrinks like 1/N: more iterations at long horizons.
    Total,
}

impl Default for RiccatiSettings {
    /// Clarabel's default tolerances (1e-8) on HPIPM's per-row gap
    /// ([`GapMeasure::Largest`]), 50 iterations, steps of 0.99.
    fn default() -> Self {
        RiccatiSettings {
            max_iter: 50,
            tol_feas: 1e-8,
            tol_gap_abs: 1e-8,
            tol_gap_rel: 1e-8,
            step_fraction: 0.99,
            gap_measure: GapMeasure::Largest,
        }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RiccatiStatus {
    /// Converged to the tolerances.
    Solved,
    /// Stopped by rounding before the tolerances, at an iterate within
    /// [`REDUCED_TOLERANCE`] (which is the one returned).
    AlmostSolved,
    /// The iteration limit was reached first (e.g. an infeasible problem).
    MaxIterations,
    /// Non-finite data or iterate, or a Riccati pivot that is not positive.
    NumericalError,
}

impl RiccatiStatus {
    /// Solved or almost solved: the plan is usable.
    pub fn solved(self) -> bool {
        matches!(self, RiccatiStatus::Solved | RiccatiStatus::AlmostSolved)
    }
}

/// Errors building the solver.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RiccatiError {
    /// Only `initial = equality`, `input = nominal` layouts are supported.
    #[error("the Riccati solver needs `initial = equality` and `input = nominal`")]
    Structure,
    /// The structure's dims are not (NX, NU) or a bound index is out of range.
    #[error("structure dims ({nx}, {nu}) or its bound indices do not fit ({NX}, {NU})", NX = .expected.0, NU = .expected.1)]
    Dims {
        /// Structure's nx.
        nx: usize,
        /// Structure's nu.
        nu: usize,
        /// The solver's (NX, NU).
        expected: (usize, usize),
    },
    /// A horizon of 0.
    #[error("the horizon must be at least 1")]
    Horizon,
}

/// One box: slack and multiplier of the upper and the lower row, per component.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Bounds<const D: usize> {
    su: SVector<f64, D>,
    sl: SVector<f64, D>,
    lu: SVector<f64, D>,
    ll: SVector<f64, D>,
}

impl<const D: usize> Bounds<D> {
    fn zeros() -> Self {
        Bounds {
            su: SVector::zeros(),
            sl: SVector::zeros(),
            lu: SVector::zeros(),
            ll: SVector::zeros(),
        }
    }

    /// self += α o.
    fn axpy(&mut self, alpha: f64, o: &Self) {
        self.su += o.su * alpha;
        self.sl += o.sl * alpha;
        self.lu += o.lu * alpha;
        self.ll += o.ll * alpha;
    }

    /// The box's sᵀλ after a step of α along `d`.
    fn gap_along(&self, d: &Self, alpha: f64) -> f64 {
        (self.su + d.su * alpha).dot(&(self.lu + d.lu * alpha))
            + (self.sl + d.sl * alpha).dot(&(self.ll + d.ll * alpha))
    }

    /// The largest step ≤ `cap` along `d` that keeps the slacks and multipliers of the
    /// bounded components (`mask`) ≥ 0.
    fn step_bound(&self, d: &Self, mask: &SVector<f64, D>, cap: f64) -> f64 {
        let mut a = cap;
        let mut ratio = |s: f64, ds: f64| {
            if ds < 0.0 {
                a = a.min(-s / ds);
            }
        };
        for i in 0..D {
            if mask[i] > 0.0 {
                ratio(self.su[i], d.su[i]);
                ratio(self.sl[i], d.sl[i]);
                ratio(self.lu[i], d.lu[i]);
                ratio(self.ll[i], d.ll[i]);
            }
        }
        a
    }

    /// The box's Δs = −r_i − GΔz and Δλ = (−r_c − λΔs)/s (λΔs + sΔλ = −r_c) for its
    /// residual `r`, targets `rc` and the step `dz` of its bounded components.
    fn recovered(&self, r: &BoxResidual<D>, rc: &BoxResidual<D>, dz: &SVector<f64, D>) -> Self {
        let su = -r.upper - dz;
        let sl = -r.lower + dz;
        Bounds {
            lu: safe_div(&(-rc.upper - self.lu.component_mul(&su)), &self.su),
            ll: safe_div(&(-rc.lower - self.ll.component_mul(&sl)), &self.sl),
            su,
            sl,
        }
    }

    /// GᵀW⁻²G of the box: a row with G = ±e_i adds W⁻² = λ/s to the diagonal.
    fn w2(&self) -> SVector<f64, D> {
        safe_div(&self.lu, &self.su) + safe_div(&self.ll, &self.sl)
    }

    /// GᵀW⁻²(r_i + W d) of the box for residual `r` and targets `rc`: per row
    /// (λ r_i − r_c)/s, upper minus lower.
    fn reduced(&self, r: &BoxResidual<D>, rc: &BoxResidual<D>) -> SVector<f64, D> {
        safe_div(&(self.lu.component_mul(&r.upper) - rc.upper), &self.su)
            - safe_div(&(self.ll.component_mul(&r.lower) - rc.lower), &self.sl)
    }
}

/// Per-component values of one box's upper and lower rows: residuals r_i = Gz + s − b or
/// complementarity targets r_c.
#[derive(Debug, Clone, Copy, PartialEq)]
struct BoxResidual<const D: usize> {
    upper: SVector<f64, D>,
    lower: SVector<f64, D>,
}

impl<const D: usize> BoxResidual<D> {
    fn zeros() -> Self {
        BoxResidual {
            upper: SVector::zeros(),
            lower: SVector::zeros(),
        }
    }
}

/// A point of the second-order cone {(t, v) : ‖v‖ ≤ t}.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Soc<const D: usize> {
    t: f64,
    v: SVector<f64, D>,
}

impl<const D: usize> Soc<D> {
    fn zeros() -> Self {
        Soc {
            t: 0.0,
            v: SVector::zeros(),
        }
    }
    fn e() -> Self {
        Soc {
            t: 1.0,
            v: SVector::zeros(),
        }
    }
    fn det(&self) -> f64 {
        self.t * self.t - self.v.norm_squared()
    }
    fn dot(&self, o: &Self) -> f64 {
        self.t * o.t + self.v.dot(&o.v)
    }
    /// The Jordan product x ∘ y = (xᵀy, x_t y_v + y_t x_v).
    fn jordan(&self, o: &Self) -> Self {
        Soc {
            t: self.dot(o),
            v: o.v * self.t + self.v * o.t,
        }
    }
    /// d with self ∘ d = r (self in the interior).
    fn jordan_div(&self, r: &Self) -> Self {
        let det = self.det();
        let t = (self.t * r.t - self.v.dot(&r.v)) / det;
        Soc {
            t,
            v: (r.v - self.v * t) / self.t,
        }
    }
    fn scaled(&self, a: f64) -> Self {
        Soc {
            t: a * self.t,
            v: self.v * a,
        }
    }
    fn axpy(&self, a: f64, o: &Self) -> Self {
        Soc {
            t: self.t + a * o.t,
            v: self.v + o.v * a,
        }
    }
    /// The largest α ≤ `cap` with self + α d in the cone (self in the interior).
    fn max_step(&self, d: &Self, cap: f64) -> f64 {
        let a = d.det();
        let b = 2.0 * (self.t * d.t - self.v.dot(&d.v));
        let c = self.det();
        let mut alpha = cap;
        if d.t < 0.0 {
            alpha = alpha.min(-self.t / d.t);
        }
        // Smallest positive root of aα² + bα + c (c > 0).
        let disc = b * b - 4.0 * a * c;
        if a.abs() <= 1e-14 * (b.abs() + c) {
            if b < 0.0 {
                alpha = alpha.min(-c / b);
            }
        } else if disc >= 0.0 {
            let sq = disc.sqrt();
            let q = -0.5 * (b + b.signum() * sq);
            for root in [q / a, c / q] {
                if root > 0.0 && root.is_finite() {
                    alpha = alpha.min(root);
                }
            }
        }
        alpha.max(0.0)
    }
}

/// Nesterov–Todd scaling of the second-order cone: W = η [w₀ w₁ᵀ; w₁ I + w₁w₁ᵀ/(1 + w₀)].
#[derive(Debug, Clone, Copy, PartialEq)]
struct NtScaling<const D: usize> {
    eta: f64,
    w0: f64,
    w1: SVector<f64, D>,
}

impl<const D: usize> NtScaling<D> {
    fn new(s: &Soc<D>, l: &Soc<D>) -> Self {
        let (ds, dl) = (s.det().sqrt(), l.det().sqrt());
        let sb = Soc {
            t: s.t / ds,
            v: s.v / ds,
        };
        let lb = Soc {
            t: l.t / dl,
            v: l.v / dl,
        };
        let gamma = (0.5 * (1.0 + sb.dot(&lb))).sqrt();
        NtScaling {
            eta: (ds / dl).sqrt(),
            w0: (sb.t + lb.t) / (2.0 * gamma),
            w1: (sb.v - lb.v) / (2.0 * gamma),
        }
    }
    fn apply(&self, a: &Soc<D>) -> Soc<D> {
        let wa = self.w1.dot(&a.v);
        Soc {
            t: self.eta * (self.w0 * a.t + wa),
            v: (self.w1 * (a.t + wa / (1.0 + self.w0)) + a.v) * self.eta,
        }
    }
    fn apply_inv(&self, a: &Soc<D>) -> Soc<D> {
        let wa = self.w1.dot(&a.v);
        Soc {
            t: (self.w0 * a.t - wa) / self.eta,
            v: (self.w1 * (-a.t + wa / (1.0 + self.w0)) + a.v) / self.eta,
        }
    }
}

/// The right-hand side of a Newton system (`direction` reads it).
struct Rhs<const NX: usize, const NU: usize> {
    /// Complementarity targets r_c of the upper and lower box rows.
    rcx: Vec<BoxResidual<NX>>,
    rcu: Vec<BoxResidual<NU>>,
    rc_sig: f64,
    rc_soc: Soc<NX>,
    /// Inequality residuals r_i (the dynamics' r_p is 0: the states are always the
    /// rollout of the inputs).
    rix: Vec<BoxResidual<NX>>,
    riu: Vec<BoxResidual<NU>>,
    ri_sig: f64,
    ri_soc: Soc<NX>,
    /// Stationarity residuals r_d.
    rdx: Vec<SVector<f64, NX>>,
    rdu: Vec<SVector<f64, NU>>,
    rd_sig: f64,
}

impl<const NX: usize, const NU: usize> Rhs<NX, NU> {
    fn bytes(&self) -> usize {
        bytes(&self.rcx)
            + bytes(&self.rcu)
            + bytes(&self.rix)
            + bytes(&self.riu)
            + bytes(&self.rdx)
            + bytes(&self.rdu)
    }

    fn zeros(n: usize) -> Self {
        Rhs {
            rcx: vec![BoxResidual::zeros(); n + 1],
            rcu: vec![BoxResidual::zeros(); n],
            rc_sig: 0.0,
            rc_soc: Soc::zeros(),
            rix: vec![BoxResidual::zeros(); n + 1],
            riu: vec![BoxResidual::zeros(); n],
            ri_sig: 0.0,
            ri_soc: Soc::zeros(),
            rdx: vec![SVector::zeros(); n + 1],
            rdu: vec![SVector::zeros(); n],
            rd_sig: 0.0,
        }
    }
}

/// Storage of a Newton direction, swapped with the solver's own (no copy).
struct Direction<const NX: usize, const NU: usize> {
    dx: Vec<SVector<f64, NX>>,
    du: Vec<SVector<f64, NU>>,
    dnu: Vec<SVector<f64, NX>>,
    dsigma: f64,
    dxb: Vec<Bounds<NX>>,
    dub: Vec<Bounds<NU>>,
    ds_sig: f64,
    dl_sig: f64,
    dsc: Soc<NX>,
    dlc: Soc<NX>,
}

impl<const NX: usize, const NU: usize> Direction<NX, NU> {
    fn bytes(&self) -> usize {
        bytes(&self.dx) + bytes(&self.du) + bytes(&self.dnu) + bytes(&self.dxb) + bytes(&self.dub)
    }

    /// self += o.
    fn add(&mut self, o: &Self) {
        for (v, w) in self.dx.iter_mut().zip(&o.dx) {
            *v += w;
        }
        for (v, w) in self.du.iter_mut().zip(&o.du) {
            *v += w;
        }
        for (v, w) in self.dnu.iter_mut().zip(&o.dnu) {
            *v += w;
        }
        for (v, w) in self.dxb.iter_mut().zip(&o.dxb) {
            v.axpy(1.0, w);
        }
        for (v, w) in self.dub.iter_mut().zip(&o.dub) {
            v.axpy(1.0, w);
        }
        self.dsigma += o.dsigma;
        self.ds_sig += o.ds_sig;
        self.dl_sig += o.dl_sig;
        self.dsc = self.dsc.axpy(1.0, &o.dsc);
        self.dlc = self.dlc.axpy(1.0, &o.dlc);
    }

    fn zeros(n: usize) -> Self {
        Direction {
            dx: vec![SVector::zeros(); n + 1],
            du: vec![SVector::zeros(); n],
            dnu: vec![SVector::zeros(); n],
            dsigma: 0.0,
            dxb: vec![Bounds::zeros(); n + 1],
            dub: vec![Bounds::zeros(); n],
            ds_sig: 0.0,
            dl_sig: 0.0,
            dsc: Soc::zeros(),
            dlc: Soc::zeros(),
        }
    }
}

/// The solver: structure, preallocated iterate, directions and Riccati factors.
pub struct RiccatiSolver<const NX: usize, const NU: usize> {
    n: usize,
    settings: RiccatiSettings,
    /// 1 for bounded components, 0 otherwise.
    xmask: SVector<f64, NX>,
    umask: SVector<f64, NU>,
    terminal: bool,
    slack: bool,
    m_deg: f64,
    // Iterate.
    x: Vec<SVector<f64, NX>>,
    u: Vec<SVector<f64, NU>>,
    nu: Vec<SVector<f64, NX>>,
    sigma: f64,
    xb: Vec<Bounds<NX>>,
    ub: Vec<Bounds<NU>>,
    s_sig: f64,
    l_sig: f64,
    sc: Soc<NX>,
    lc: Soc<NX>,
    /// The direction (the affine one is kept for the corrector's targets).
    dir: Direction<NX, NU>,
    /// The Newton system's right-hand side: the iterate's residuals and targets.
    rhs: Rhs<NX, NU>,
    /// The right-hand side of an iterative-refinement solve: what the computed direction
    /// leaves of the stationarity rows the Riccati recursion solves (u and σ), else 0.
    refine: Rhs<NX, NU>,
    /// The direction being refined while its correction is solved for.
    alt: Direction<NX, NU>,
    /// λ̃ ⧵ (−r_c) of the terminal cone for the current targets (`direction`, `recover`).
    dd_soc: Soc<NX>,
    // Riccati.
    g_sig: f64,
    k: Vec<SMatrix<f64, NU, NX>>,
    kff: Vec<SVector<f64, NU>>,
    /// Cholesky factor of each stage's H_uu.
    huu_l: Vec<SMatrix<f64, NU, NU>>,
    t_xs: SVector<f64, NX>,
    t_ss: f64,
    w: NtScaling<NX>,
    best_x: Vec<SVector<f64, NX>>,
    best_u: Vec<SVector<f64, NU>>,
    best_sigma: f64,
    best_cost: f64,
    iterations: u32,
    cost: f64,
}

impl<const NX: usize, const NU: usize> RiccatiSolver<NX, NU> {
    /// A solver for `s` (`initial = equality`, `input = nominal`); all memory is
    /// allocated here.
    ///
    /// # Errors
    /// [`RiccatiError`] for another structure, dims or horizon 0.
    pub fn new(s: &Ocp2Structure, settings: RiccatiSettings) -> Result<Self, RiccatiError> {
        if s.initial_cone || s.feedback {
            return Err(RiccatiError::Structure);
        }
        if s.nx != NX
            || s.nu != NU
            || s.state_bounds.iter().any(|&i| i >= NX)
            || s.input_bounds.iter().any(|&i| i >= NU)
        {
            return Err(RiccatiError::Dims {
                nx: s.nx,
                nu: s.nu,
                expected: (NX, NU),
            });
        }
        let n = s.n;
        if n == 0 {
            return Err(RiccatiError::Horizon);
        }
        let xmask: SVector<f64, NX> =
            SVector::from_fn(|i, _| f64::from(u8::from(s.state_bounds.contains(&i))));
        let umask: SVector<f64, NU> =
            SVector::from_fn(|i, _| f64::from(u8::from(s.input_bounds.contains(&i))));
        let slack = s.terminal && s.terminal_slack;
        let m_deg = 2.0 * (n as f64 * xmask.sum() + n as f64 * umask.sum())
            + f64::from(u8::from(slack))
            + f64::from(u8::from(s.terminal));
        Ok(RiccatiSolver {
            n,
            settings,
            xmask,
            umask,
            terminal: s.terminal,
            slack,
            m_deg: m_deg.max(1.0),
            x: vec![SVector::zeros(); n + 1],
            u: vec![SVector::zeros(); n],
            nu: vec![SVector::zeros(); n],
            sigma: 0.0,
            xb: vec![Bounds::zeros(); n + 1],
            ub: vec![Bounds::zeros(); n],
            s_sig: 1.0,
            l_sig: 1.0,
            sc: Soc::e(),
            lc: Soc::e(),
            dir: Direction::zeros(n),
            rhs: Rhs::zeros(n),
            refine: Rhs::zeros(n),
            alt: Direction::zeros(n),
            dd_soc: Soc::zeros(),
            g_sig: 0.0,
            k: vec![SMatrix::zeros(); n],
            kff: vec![SVector::zeros(); n],
            huu_l: vec![SMatrix::identity(); n],
            t_xs: SVector::zeros(),
            t_ss: 0.0,
            w: NtScaling {
                eta: 1.0,
                w0: 1.0,
                w1: SVector::zeros(),
            },
            best_x: vec![SVector::zeros(); n + 1],
            best_u: vec![SVector::zeros(); n],
            best_sigma: 0.0,
            best_cost: f64::NAN,
            iterations: 0,
            cost: f64::NAN,
        })
    }

    /// Replaces the settings.
    pub fn set_settings(&mut self, settings: RiccatiSettings) {
        self.settings = settings;
    }

    /// Planned states x₀..x_N of the last solve.
    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.x
    }

    /// Planned inputs v₀..v_{N−1} of the last solve.
    pub fn inputs(&self) -> &[SVector<f64, NU>] {
        &self.u
    }

    /// Terminal slack σ of the last solve (0 without one).
    pub fn slack(&self) -> f64 {
        if self.slack { self.sigma } else { 0.0 }
    }

    /// Bytes of the solver's per-stage buffers (iterate, directions, right-hand sides,
    /// Riccati factors, best iterate): what a solve works through besides the data.
    pub fn workspace_bytes(&self) -> usize {
        self.rhs.bytes()
            + self.refine.bytes()
            + self.dir.bytes()
            + self.alt.bytes()
            + bytes(&self.x)
            + bytes(&self.u)
            + bytes(&self.nu)
            + bytes(&self.xb)
            + bytes(&self.ub)
            + bytes(&self.k)
            + bytes(&self.kff)
            + bytes(&self.huu_l)
            + bytes(&self.best_x)
            + bytes(&self.best_u)
    }

    /// Iterations of the last solve.
    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    /// The objective J (the cost above, constants included) at the last iterate.
    pub fn cost(&self) -> f64 {
        self.cost
    }

    /// Dynamics multipliers ν_k of x_{k+1} = A_k x_k + B_k v_k + c_k, k = 0..N−1.
    pub fn dynamics_multipliers(&self) -> &[SVector<f64, NX>] {
        &self.nu
    }

    fn objective(&self, d: &Ocp2Data<NX, NU>) -> f64 {
        let mut j = 0.0;
        for k in 0..self.n {
            let e = self.x[k] - d.x_ref[k];
            j += e.component_mul(&e).dot(&d.q) + self.u[k].component_mul(&self.u[k]).dot(&d.r);
        }
        let e = self.x[self.n] - d.x_ref[self.n];
        j += (e.transpose() * d.terminal_p * e)[(0, 0)];
        if self.slack {
            j += d.slack_weight * self.sigma;
        }
        j
    }

    /// Solves OCP 2 for `d` from a cold start; the solution is in [`Self::states`],
    /// [`Self::inputs`], [`Self::slack`].
    pub fn solve(&mut self, d: &Ocp2Data<NX, NU>) -> RiccatiStatus {
        self.iterations = 0;
        self.cost = f64::NAN;
        if d.horizon() != self.n
            || d.x_ref.len() != self.n + 1
            || d.x_min.len() != self.n + 1
            || d.u_min.len() != self.n
            || !self.initialise(d)
        {
            return RiccatiStatus::NumericalError;
        }
        let (scale, gscale) = self.data_scale(d);
        let mut best = f64::INFINITY;
        let mut end = RiccatiStatus::MaxIterations;
        for it in 0..self.settings.max_iter {
            self.iterations = it;
            let (res_p, res_d, total, largest) = self.residuals(d);
            let gap = match self.settings.gap_measure {
                GapMeasure::Largest => largest,
                GapMeasure::Total => total,
            };
            let cost = self.objective(d);
            // Residuals relative to the data (Clarabel's normalisation, in ∞-norms).
            let feas = (res_p / (1.0 + scale)).max(res_d / (1.0 + gscale));
            let rel_gap = gap.min(gap / cost.abs().max(1e-300));
            if !(feas.is_finite() && rel_gap.is_finite()) {
                end = RiccatiStatus::NumericalError;
                break;
            }
            let merit = feas.max(rel_gap.min(gap));
            if merit < best {
                best = merit;
                // Only an iterate within the reduced tolerances is ever returned.
                if merit <= REDUCED_TOLERANCE {
                    self.keep_best(cost);
                }
            } else if merit > 1e3 * best {
                // Rounding has taken over (the iterate drifts away): stop.
                break;
            }
            if feas <= self.settings.tol_feas
                && (gap <= self.settings.tol_gap_abs
                    || gap <= self.settings.tol_gap_rel * cost.abs())
            {
                self.cost = cost;
                return RiccatiStatus::Solved;
            }
            let mu = total / self.m_deg;
            if !self.scaling() || !self.factor(d) {
                end = RiccatiStatus::NumericalError;
                break;
            }
            // Predictor: the affine direction.
            self.affine_targets();
            if !self.direction(d) {
                end = RiccatiStatus::NumericalError;
                break;
            }
            let alpha_aff = self.max_step(1.0);
            let mu_aff = self.gap_after(alpha_aff) / self.m_deg;
            let centring = (mu_aff / mu).clamp(0.0, 1.0).powi(3);
            // Corrector: centring plus the second-order term of the affine direction.
            self.combined_targets(centring * mu);
            if !self.direction(d) || !self.refine_direction(d, REFINE_BELOW * (1.0 + gscale)) {
                end = RiccatiStatus::NumericalError;
                break;
            }
            // Fraction to the boundary: `step_fraction` while the affine step leaves much
            // of the gap, closer to 1 as it succeeds (τ → 1 as μ → 0, Wright 1997 §11), so
            // that the last iterations are not held to a 1/(1 − τ) gap reduction.
            let tau = 1.0 - (1.0 - self.settings.step_fraction) * (mu_aff / mu).clamp(0.01, 1.0);
            let alpha = tau * self.max_step(1.0 / tau);
            self.take_step(alpha.min(1.0), d);
            self.iterations = it + 1;
        }
        // The best iterate, if it meets the reduced tolerances (Clarabel's "almost solved").
        if best <= REDUCED_TOLERANCE {
            self.restore_best();
            return RiccatiStatus::AlmostSolved;
        }
        self.cost = self.objective(d);
        end
    }

    fn keep_best(&mut self, cost: f64) {
        self.best_x.copy_from_slice(&self.x);
        self.best_u.copy_from_slice(&self.u);
        self.best_sigma = self.sigma;
        self.best_cost = cost;
    }

    fn restore_best(&mut self) {
        self.x.copy_from_slice(&self.best_x);
        self.u.copy_from_slice(&self.best_u);
        self.sigma = self.best_sigma;
        self.cost = self.best_cost;
    }

    /// The magnitudes of the primal data (bounds, references, x̂, c) and of the cost's
    /// gradient (2Qr, 2Px^T, w), that residuals are measured against.
    fn data_scale(&self, d: &Ocp2Data<NX, NU>) -> (f64, f64) {
        let mut g = if self.slack {
            d.slack_weight.abs()
        } else {
            0.0
        };
        for k in 0..self.n {
            g = g.max((d.x_ref[k].component_mul(&d.q) * 2.0).amax());
        }
        g = g.max((d.terminal_p * d.x_ref[self.n] * 2.0).amax());
        let mut s = d.x_hat.amax();
        for k in 0..=self.n {
            s = s
                .max(d.x_ref[k].amax())
                .max(d.x_min[k].component_mul(&self.xmask).amax())
                .max(d.x_max[k].component_mul(&self.xmask).amax());
        }
        for k in 0..self.n {
            s = s
                .max(d.u_min[k].component_mul(&self.umask).amax())
                .max(d.u_max[k].component_mul(&self.umask).amax())
                .max(d.c[k].amax());
        }
        (s, g)
    }

    /// The start: the zero-input rollout (dynamics met), slacks moved inside their cones
    /// by at least 1, multipliers at the cones' identity elements.
    #[inline(never)]
    fn initialise(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        self.x[0] = d.x_hat;
        for k in 0..n {
            self.u[k] = (d.u_min[k] + d.u_max[k]).component_mul(&self.umask) * 0.5;
            self.x[k + 1] = d.a[k] * self.x[k] + d.b[k] * self.u[k] + d.c[k];
            self.nu[k] = SVector::zeros();
        }
        let ones_x = self.xmask;
        for k in 1..=n {
            let b = &mut self.xb[k];
            b.su = (d.x_max[k] - self.x[k])
                .map(|v| v.max(1.0))
                .component_mul(&ones_x);
            b.sl = (self.x[k] - d.x_min[k])
                .map(|v| v.max(1.0))
                .component_mul(&ones_x);
            b.lu = ones_x;
            b.ll = ones_x;
        }
        for k in 0..n {
            let b = &mut self.ub[k];
            b.su = (d.u_max[k] - self.u[k])
                .map(|v| v.max(1.0))
                .component_mul(&self.umask);
            b.sl = (self.u[k] - d.u_min[k])
                .map(|v| v.max(1.0))
                .component_mul(&self.umask);
            b.lu = self.umask;
            b.ll = self.umask;
        }
        // The terminal rows start feasible: σ (and its slack) large enough for the cone;
        // their multipliers share the slack's price w, as they do at a solution with σ = 0.
        let v = d.terminal_factor * (self.x[n] - d.x_ref[n]);
        let need = v.norm() + 1.0 - d.eps;
        self.sigma = if self.slack { need.max(1.0) } else { 0.0 };
        self.s_sig = self.sigma.max(1.0);
        let price = if self.slack {
            (0.5 * d.slack_weight).max(1.0)
        } else {
            1.0
        };
        self.l_sig = price;
        if self.terminal {
            self.sc = Soc {
                t: (d.eps + self.sigma).max(v.norm() + 1.0),
                v,
            };
            self.lc = Soc::e().scaled(price);
        }
        self.x.iter().all(|x| x.iter().all(|v| v.is_finite()))
    }

    /// Residuals r_i (inequalities; the dynamics hold exactly), r_d (stationarity) and
    /// the gap sᵀλ, and its largest single product. Returns (‖r_i‖∞, ‖r_d‖∞, sᵀλ, the
    /// largest s_iλ_i).
    #[inline(never)]
    fn residuals(&mut self, d: &Ocp2Data<NX, NU>) -> (f64, f64, f64, f64) {
        let n = self.n;
        let mut res_p: f64 = 0.0;
        let mut res_d: f64 = 0.0;
        let mut gap = 0.0;
        let mut largest: f64 = 0.0;
        for k in 1..=n {
            let b = &self.xb[k];
            let r = BoxResidual {
                upper: (self.x[k] + b.su - d.x_max[k]).component_mul(&self.xmask),
                lower: (-self.x[k] + b.sl + d.x_min[k]).component_mul(&self.xmask),
            };
            res_p = res_p.max(r.upper.amax()).max(r.lower.amax());
            self.rhs.rix[k] = r;
            let (pu, pl) = (b.su.component_mul(&b.lu), b.sl.component_mul(&b.ll));
            gap += pu.sum() + pl.sum();
            largest = largest.max(pu.max()).max(pl.max());
            let q = if k < n {
                (self.x[k] - d.x_ref[k]).component_mul(&d.q) * 2.0
            } else {
                d.terminal_p * (self.x[n] - d.x_ref[n]) * 2.0
            };
            let next = if k < n {
                d.a[k].transpose() * self.nu[k]
            } else {
                SVector::zeros()
            };
            self.rhs.rdx[k] = q + next - self.nu[k - 1] + b.lu - b.ll;
        }
        for k in 0..n {
            let b = &self.ub[k];
            let r = BoxResidual {
                upper: (self.u[k] + b.su - d.u_max[k]).component_mul(&self.umask),
                lower: (-self.u[k] + b.sl + d.u_min[k]).component_mul(&self.umask),
            };
            res_p = res_p.max(r.upper.amax()).max(r.lower.amax());
            self.rhs.riu[k] = r;
            let (pu, pl) = (b.su.component_mul(&b.lu), b.sl.component_mul(&b.ll));
            gap += pu.sum() + pl.sum();
            largest = largest.max(pu.max()).max(pl.max());
            self.rhs.rdu[k] =
                self.u[k].component_mul(&d.r) * 2.0 + d.b[k].transpose() * self.nu[k] + b.lu - b.ll;
        }
        self.rhs.rd_sig = 0.0;
        if self.slack {
            // Row σ ≥ 0: s = σ; residual −σ + s.
            self.rhs.ri_sig = self.s_sig - self.sigma;
            res_p = res_p.max(self.rhs.ri_sig.abs());
            gap += self.s_sig * self.l_sig;
            largest = largest.max(self.s_sig * self.l_sig);
            self.rhs.rd_sig = d.slack_weight - self.l_sig;
        }
        if self.terminal {
            // s_c = (ε + σ, L(x_N − x^T)); residual s_c − that.
            self.rhs.ri_soc = Soc {
                t: self.sc.t - d.eps - self.sigma,
                v: self.sc.v - d.terminal_factor * (self.x[n] - d.x_ref[n]),
            };
            res_p = res_p
                .max(self.rhs.ri_soc.t.abs())
                .max(self.rhs.ri_soc.v.amax());
            gap += self.sc.dot(&self.lc);
            largest = largest.max(self.sc.dot(&self.lc));
            self.rhs.rdx[n] -= d.terminal_factor.transpose() * self.lc.v;
            if self.slack {
                self.rhs.rd_sig -= self.lc.t;
            }
        }
        for k in 1..=n {
            res_d = res_d.max(self.rhs.rdx[k].amax());
        }
        for k in 0..n {
            res_d = res_d.max(self.rhs.rdu[k].amax());
        }
        res_d = res_d.max(self.rhs.rd_sig.abs());
        (res_p, res_d, gap, largest)
    }

    #[inline(never)]
    fn scaling(&mut self) -> bool {
        if self.terminal {
            if self.sc.det() <= 0.0 || self.lc.det() <= 0.0 || self.sc.t <= 0.0 || self.lc.t <= 0.0
            {
                return false;
            }
            self.w = NtScaling::new(&self.sc, &self.lc);
            return self.w.eta.is_finite() && self.w.w0.is_finite();
        }
        true
    }

    #[inline(never)]
    fn affine_targets(&mut self) {
        for k in 1..=self.n {
            let b = &self.xb[k];
            self.rhs.rcx[k].upper = b.su.component_mul(&b.lu);
            self.rhs.rcx[k].lower = b.sl.component_mul(&b.ll);
        }
        for k in 0..self.n {
            let b = &self.ub[k];
            self.rhs.rcu[k].upper = b.su.component_mul(&b.lu);
            self.rhs.rcu[k].lower = b.sl.component_mul(&b.ll);
        }
        self.rhs.rc_sig = self.s_sig * self.l_sig;
        if self.terminal {
            let lt = self.w.apply(&self.lc);
            self.rhs.rc_soc = lt.jordan(&lt);
        }
    }

    #[inline(never)]
    fn combined_targets(&mut self, target: f64) {
        for k in 1..=self.n {
            let (b, db) = (&self.xb[k], &self.dir.dxb[k]);
            let m = self.xmask * target;
            self.rhs.rcx[k].upper = b.su.component_mul(&b.lu) + db.su.component_mul(&db.lu) - m;
            self.rhs.rcx[k].lower = b.sl.component_mul(&b.ll) + db.sl.component_mul(&db.ll) - m;
        }
        for k in 0..self.n {
            let (b, db) = (&self.ub[k], &self.dir.dub[k]);
            let m = self.umask * target;
            self.rhs.rcu[k].upper = b.su.component_mul(&b.lu) + db.su.component_mul(&db.lu) - m;
            self.rhs.rcu[k].lower = b.sl.component_mul(&b.ll) + db.sl.component_mul(&db.ll) - m;
        }
        if self.slack {
            self.rhs.rc_sig = self.s_sig * self.l_sig + self.dir.ds_sig * self.dir.dl_sig - target;
        }
        if self.terminal {
            let lt = self.w.apply(&self.lc);
            let a = self.w.apply_inv(&self.dir.dsc);
            let b = self.w.apply(&self.dir.dlc);
            let mut r = lt.jordan(&lt).axpy(1.0, &a.jordan(&b));
            r.t -= target;
            self.rhs.rc_soc = r;
        }
    }

    /// Factorises the Newton system of the current iterate: the reduced Hessian (the
    /// cost's plus GᵀW⁻²G) and its Riccati recursion, shared by predictor and corrector.
    #[inline(never)]
    fn factor(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        // Terminal block on (x_N, σ): cost 2P, the box diagonal, the σ row, the cone.
        // Cone rows s = b − G z with G z = −M z, M(x_N, σ) = (σ, L x_N), add
        // MᵀW⁻²M with W⁻² = (2ŵŵᵀ − J)/η², ŵ = (w₀, −w₁): with a = Lᵀw₁, β = 2/η²,
        //   T_xx = B₀ + β a aᵀ,  T_xσ = −β w₀ a,  T_σσ = c₀ + β w₀²,
        //   B₀ = 2P + box + LᵀL/η²,  c₀ = λ_σ/s_σ − 1/η².
        // Near a solution with an active cone β is huge and σ takes up the cone's normal
        // direction; the Schur complement P_N = B₀ + a aᵀ β c₀ / (c₀ + β w₀²) is formed
        // in that closed form, not as T_xx − T_xσT_σxᵀ/T_σσ, which would cancel two huge
        // terms and lose the digits of P_N.
        let mut b0 = d.terminal_p * 2.0 + SMatrix::from_diagonal(&self.xb[n].w2());
        let mut a = SVector::<f64, NX>::zeros();
        let (mut beta, mut w0, mut c0) = (0.0, 0.0, 0.0);
        if self.terminal {
            let w = self.w;
            let e2 = 1.0 / (w.eta * w.eta);
            let l = d.terminal_factor;
            a = l.transpose() * w.w1;
            beta = 2.0 * e2;
            w0 = w.w0;
            b0 += l.transpose() * l * e2;
            c0 -= e2;
        }
        let mut p_next = if self.slack {
            c0 += self.l_sig / self.s_sig;
            let t_ss = c0 + beta * w0 * w0;
            if t_ss <= 0.0 || !t_ss.is_finite() {
                return false;
            }
            self.t_xs = a * (-beta * w0);
            self.t_ss = t_ss;
            b0 + a * a.transpose() * (beta * c0 / t_ss)
        } else {
            self.t_xs = SVector::zeros();
            self.t_ss = 1.0;
            b0 + a * a.transpose() * beta
        };
        // Backward recursion of the matrices: P_k is needed only for P_{k−1} (the states
        // meet the dynamics exactly, so no P_{k+1} r_p term enters the vector recursion).
        for k in (0..n).rev() {
            let (a, b) = (&d.a[k], &d.b[k]);
            let pb = p_next;
            let pa = pb * a;
            let huu =
                SMatrix::from_diagonal(&(d.r * 2.0 + self.ub[k].w2())) + b.transpose() * pb * b;
            let hux = b.transpose() * pa;
            let Some(chol) = huu.cholesky() else {
                return false;
            };
            self.k[k] = -chol.solve(&hux);
            self.huu_l[k] = chol.l();
            if k > 0 {
                let qk = SMatrix::from_diagonal(&(d.q * 2.0 + self.xb[k].w2()));
                let pk = qk + a.transpose() * pa + hux.transpose() * self.k[k];
                p_next = (pk + pk.transpose()) * 0.5;
            }
        }
        // A NaN or ∞ anywhere propagates to P_1.
        p_next.iter().all(|v| v.is_finite())
    }

    /// The Newton direction for the current targets r_c on the factorised system: the
    /// reduced gradient, the vector half of the Riccati recursion, then Δs, Δλ.
    #[inline(never)]
    fn direction(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        let mut t_x = self.grad_x(n);
        let mut t_s = 0.0;
        if self.slack {
            // G = −1 on σ: Gᵀ W⁻²(r_i + W d) = −(λ r_i − r_c)/s.
            t_s += self.rhs.rd_sig - (self.l_sig * self.rhs.ri_sig - self.rhs.rc_sig) / self.s_sig;
        }
        if self.terminal {
            let w = self.w;
            let l = d.terminal_factor;
            self.dd_soc = w.apply(&self.lc).jordan_div(&self.rhs.rc_soc.scaled(-1.0));
            let v = w.apply_inv(&w.apply_inv(&self.rhs.ri_soc.axpy(1.0, &w.apply(&self.dd_soc))));
            // Gᵀv = −Mᵀv.
            t_x -= l.transpose() * v.v;
            if self.slack {
                t_s -= v.t;
            }
        }
        self.g_sig = t_s;
        let mut pv = if self.slack {
            t_x - self.t_xs * (t_s / self.t_ss)
        } else {
            t_x
        };
        // Backward recursion of the vectors: p_k, the cost-to-go's gradient at Δx_k = 0.
        for k in (0..n).rev() {
            let hu = self.grad_u(k) + d.b[k].transpose() * pv;
            self.kff[k] = -cholesky_solve(&self.huu_l[k], &hu);
            if k > 0 {
                // H_uxᵀ k_ff = −H_uxᵀ H_uu⁻¹ h_u = Kᵀ h_u.
                pv = self.grad_x(k) + d.a[k].transpose() * pv + self.k[k].transpose() * hu;
            }
        }
        // Forward.
        self.dir.dx[0] = SVector::zeros();
        for k in 0..n {
            self.dir.du[k] = self.k[k] * self.dir.dx[k] + self.kff[k];
            self.dir.dx[k + 1] = d.a[k] * self.dir.dx[k] + d.b[k] * self.dir.du[k];
        }
        self.dir.dsigma = if self.slack {
            -(self.t_xs.dot(&self.dir.dx[n]) + self.g_sig) / self.t_ss
        } else {
            0.0
        };
        self.recover(d);
        self.multipliers(d);
        self.dir.dx.iter().all(|v| v.iter().all(|x| x.is_finite()))
            && self.dir.dnu.iter().all(|v| v.iter().all(|x| x.is_finite()))
            && self.dir.dsigma.is_finite()
    }

    /// Iterative refinement of the direction: the recovery meets every Newton equation but
    /// the stationarity in v and σ exactly (dynamics by the forward pass, Δs, Δλ by
    /// `recover`, stationarity in x by `multipliers`); near a solution with the terminal
    /// cone and its slack both active, W⁻² spans ~1/μ and those rows are left with
    /// residuals far above the tolerances. Their residual is solved for on the same
    /// factors and added, until it is below `below`. False if a correction is not finite.
    #[inline(never)]
    fn refine_direction(&mut self, d: &Ocp2Data<NX, NU>, below: f64) -> bool {
        for _ in 0..MAX_REFINEMENTS {
            if self.newton_residual(d) <= below {
                break;
            }
            std::mem::swap(&mut self.dir, &mut self.alt);
            std::mem::swap(&mut self.rhs, &mut self.refine);
            let finite = self.direction(d);
            std::mem::swap(&mut self.rhs, &mut self.refine);
            if !finite {
                return false;
            }
            self.dir.add(&self.alt);
        }
        true
    }

    /// The residuals of the direction in the stationarity rows of v and σ, into
    /// `refine` (the rest of `refine` stays 0); returns their ∞-norm.
    fn newton_residual(&mut self, d: &Ocp2Data<NX, NU>) -> f64 {
        let mut e: f64 = 0.0;
        for k in 0..self.n {
            let db = &self.dir.dub[k];
            let r = self.dir.du[k].component_mul(&d.r) * 2.0
                + d.b[k].transpose() * self.dir.dnu[k]
                + db.lu
                - db.ll
                + self.rhs.rdu[k];
            e = e.max(r.amax());
            self.refine.rdu[k] = r;
        }
        if self.slack {
            let mut r = self.rhs.rd_sig - self.dir.dl_sig;
            if self.terminal {
                r -= self.dir.dlc.t;
            }
            e = e.max(r.abs());
            self.refine.rd_sig = r;
        }
        e
    }

    /// The reduced gradient g̃ = r_d + GᵀW⁻²(r_i + W d) of x_k (k ≥ 1), box rows only.
    fn grad_x(&self, k: usize) -> SVector<f64, NX> {
        self.rhs.rdx[k] + self.xb[k].reduced(&self.rhs.rix[k], &self.rhs.rcx[k])
    }

    /// The reduced gradient of v_k.
    fn grad_u(&self, k: usize) -> SVector<f64, NU> {
        self.rhs.rdu[k] + self.ub[k].reduced(&self.rhs.riu[k], &self.rhs.rcu[k])
    }

    /// Δν from the unreduced stationarity in x, backwards:
    /// Δν_{k−1} = 2QΔx_k + r_d,k + GᵀΔλ_k + A_kᵀΔν_k. Equal to P_kΔx_k + p_k in exact
    /// arithmetic, but without P's λ/s ≈ λ²/μ entries, which near convergence would cost
    /// all the digits of ν.
    #[inline(never)]
    fn multipliers(&mut self, d: &Ocp2Data<NX, NU>) {
        let n = self.n;
        let b = &self.dir.dxb[n];
        let mut next = d.terminal_p * self.dir.dx[n] * 2.0 + self.rhs.rdx[n] + b.lu - b.ll;
        if self.terminal {
            next -= d.terminal_factor.transpose() * self.dir.dlc.v;
        }
        self.dir.dnu[n - 1] = next;
        for k in (1..n).rev() {
            let b = &self.dir.dxb[k];
            self.dir.dnu[k - 1] = self.dir.dx[k].component_mul(&d.q) * 2.0 + self.rhs.rdx[k] + b.lu
                - b.ll
                + d.a[k].transpose() * self.dir.dnu[k];
        }
    }

    /// Δs = −r_i − GΔz and Δλ = W⁻²(GΔz + r_i + W d) for every inequality.
    #[inline(never)]
    fn recover(&mut self, d: &Ocp2Data<NX, NU>) {
        let n = self.n;
        for k in 1..=n {
            let dz = self.dir.dx[k].component_mul(&self.xmask);
            self.dir.dxb[k] = self.xb[k].recovered(&self.rhs.rix[k], &self.rhs.rcx[k], &dz);
        }
        for k in 0..n {
            let dz = self.dir.du[k].component_mul(&self.umask);
            self.dir.dub[k] = self.ub[k].recovered(&self.rhs.riu[k], &self.rhs.rcu[k], &dz);
        }
        if self.slack {
            self.dir.ds_sig = -self.rhs.ri_sig + self.dir.dsigma;
            self.dir.dl_sig = (-self.rhs.rc_sig - self.l_sig * self.dir.ds_sig) / self.s_sig;
        }
        if self.terminal {
            // Δs = −r_i − GΔz with G Δz = −(Δσ, L Δx_N).
            self.dir.dsc = Soc {
                t: -self.rhs.ri_soc.t + self.dir.dsigma,
                v: -self.rhs.ri_soc.v + d.terminal_factor * self.dir.dx[n],
            };
            // W⁻¹Δs + WΔλ = λ̃ ⧵ (−r_c), the `dd_soc` of `direction`.
            let w = self.w;
            self.dir.dlc = w.apply_inv(&self.dd_soc.axpy(-1.0, &w.apply_inv(&self.dir.dsc)));
        }
    }

    /// The largest step ≤ `cap` that keeps every s and λ in its cone.
    #[inline(never)]
    fn max_step(&self, cap: f64) -> f64 {
        let mut a = cap;
        for k in 1..=self.n {
            a = self.xb[k].step_bound(&self.dir.dxb[k], &self.xmask, a);
        }
        for k in 0..self.n {
            a = self.ub[k].step_bound(&self.dir.dub[k], &self.umask, a);
        }
        let mut ratio = |s: f64, ds: f64| {
            if ds < 0.0 {
                a = a.min(-s / ds);
            }
        };
        if self.slack {
            ratio(self.s_sig, self.dir.ds_sig);
            ratio(self.l_sig, self.dir.dl_sig);
        }
        if self.terminal {
            a = self.sc.max_step(&self.dir.dsc, a);
            a = self.lc.max_step(&self.dir.dlc, a);
        }
        a
    }

    /// sᵀλ after a step of `alpha` along the current direction.
    #[inline(never)]
    fn gap_after(&self, alpha: f64) -> f64 {
        let mut g = 0.0;
        for k in 1..=self.n {
            g += self.xb[k].gap_along(&self.dir.dxb[k], alpha);
        }
        for k in 0..self.n {
            g += self.ub[k].gap_along(&self.dir.dub[k], alpha);
        }
        if self.slack {
            g += (self.s_sig + alpha * self.dir.ds_sig) * (self.l_sig + alpha * self.dir.dl_sig);
        }
        if self.terminal {
            g += self
                .sc
                .axpy(alpha, &self.dir.dsc)
                .dot(&self.lc.axpy(alpha, &self.dir.dlc));
        }
        g
    }

    #[inline(never)]
    fn take_step(&mut self, alpha: f64, d: &Ocp2Data<NX, NU>) {
        // x + αΔx is the rollout of v + αΔv (Δx meets the linearised dynamics with r_p =
        // 0); rolling out keeps r_p exactly 0 instead of accumulating rounding in it.
        for k in 0..self.n {
            self.u[k] += self.dir.du[k] * alpha;
            self.nu[k] += self.dir.dnu[k] * alpha;
            self.x[k + 1] = d.a[k] * self.x[k] + d.b[k] * self.u[k] + d.c[k];
        }
        for k in 1..=self.n {
            self.xb[k].axpy(alpha, &self.dir.dxb[k]);
        }
        for k in 0..self.n {
            self.ub[k].axpy(alpha, &self.dir.dub[k]);
        }
        if self.slack {
            self.sigma += alpha * self.dir.dsigma;
            self.s_sig += alpha * self.dir.ds_sig;
            self.l_sig += alpha * self.dir.dl_sig;
        }
        if self.terminal {
            self.sc = self.sc.axpy(alpha, &self.dir.dsc);
            self.lc = self.lc.axpy(alpha, &self.dir.dlc);
        }
    }
}

/// Heap bytes of a buffer.
fn bytes<T>(v: &[T]) -> usize {
    std::mem::size_of_val(v)
}

/// x with L Lᵀ x = b, L lower triangular with a positive diagonal.
fn cholesky_solve<const D: usize>(l: &SMatrix<f64, D, D>, b: &SVector<f64, D>) -> SVector<f64, D> {
    let mut y = *b;
    for i in 0..D {
        for j in 0..i {
            y[i] -= l[(i, j)] * y[j];
        }
        y[i] /= l[(i, i)];
    }
    for i in (0..D).rev() {
        for j in i + 1..D {
            y[i] -= l[(j, i)] * y[j];
        }
        y[i] /= l[(i, i)];
    }
    y
}

/// a / b componentwise, 0 where b is 0 (unbounded components carry s = λ = 0).
fn safe_div<const D: usize>(a: &SVector<f64, D>, b: &SVector<f64, D>) -> SVector<f64, D> {
    a.zip_map(b, |x, y| if y == 0.0 { 0.0 } else { x / y })
}
