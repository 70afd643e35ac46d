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
//! Files by concept: `boxes` (the flat layout of the box rows, bounded components only,
//! and the element-wise passes over them), `rows` (the general rows `c·x + d·u ≤ b`, hard
//! or soft, and their slacks), `cone` (the terminal second-order cone and its
//! Nesterov–Todd scaling), `kernel` (one stage of the square-root Riccati factorisation),
//! `residuals` (residuals, scalings, complementarity targets), `factor` (the
//! factorisation's passes), `newton` (the direction, its refinement and the step); this
//! file holds the settings, the solver's state grouped by lifetime (iterate, factors, best
//! iterate) and the predictor–corrector loop.
//!
//! Everything is preallocated in [`RiccatiSolver::new`]; a solve
//! allocates nothing and never panics (non-finite data or a non-positive pivot is a
//! [`RiccatiStatus::NumericalError`]). The steps of an iteration are `#[inline(never)]`,
//! so that a profile (`cargo xtask bench-peers`) names them; each is a pass over all
//! stages, so the call costs nothing measurable. Each is built twice, for the baseline
//! instructions and for AVX2, and a solver runs the AVX2 build where the CPU has it
//! ([`Vectors`]): the same bits, in 31 % fewer instructions on the arm's OCP 2 (with the
//! products of `small`).

#![allow(non_snake_case)]

use nalgebra::{SMatrix, SVector};

use crate::qp::{Ocp2Data, Ocp2Structure};

mod ipm;

mod boxes;
mod cone;
mod factor;
mod kernel;
mod newton;
mod residuals;
mod rows;
mod small;

use boxes::BoxLayout;
use cone::{NtScaling, Soc};
use kernel::Gain;
use newton::{Direction, Rhs};
use rows::RowLayout;

/// Relative residual and gap that an iterate must reach to be returned as
/// [`RiccatiStatus::AlmostSolved`] (Clarabel's reduced tolerance).
pub const REDUCED_TOLERANCE: f64 = 5e-5;

/// Iterative refinement of a direction stops once its Newton residual is below this,
/// relative to 1 + the cost gradient's magnitude (a tenth of the default `tol_feas`).
const REFINE_BELOW: f64 = 1e-9;

/// At most this many refinement solves per direction.
const MAX_REFINEMENTS: usize = 2;

/// How far inside their cones [`RiccatiSolver::solve_warm`] moves the last answer's
/// slacks and multipliers (the converged ones sit within the tolerance of the boundary,
/// where the first Newton steps could barely move).
pub const WARM_MARGIN: f64 = 1e-2;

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
    /// How the backward recursion carries the cost-to-go's Hessian (HPIPM's `ric_alg`).
    pub factorisation: Factorisation,
    /// Which vector instructions the iteration's steps run with.
    pub vectors: Vectors,
}

/// The vector instructions of a solve's steps ([`RiccatiSettings::vectors`]). Both give
/// the same bits: AVX2 is used without fused multiply-adds, so every product and sum is
/// rounded as in the baseline build, only computed four lanes at a time with three-operand
/// instructions (the baseline x86-64 build has SSE2 alone: two lanes, two operands, aligned
/// memory operands, and so about half the instructions of a stage spent on copies and
/// loads). Measured on the arm's OCP 2 in `cargo xtask bench-peers`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Vectors {
    /// AVX2 where the CPU has it (x86-64, detected once when the solver is built or its
    /// settings set), else the build's baseline.
    Detected,
    /// The build's baseline instructions (on x86-64 without a `target-cpu`: SSE2).
    Baseline,
}

impl Vectors {
    /// Whether the AVX2 steps run on this CPU.
    pub(crate) fn avx2(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            self == Vectors::Detected && std::arch::is_x86_feature_detected!("avx2")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }
}

/// The form of the backward Riccati recursion ([`RiccatiSettings::factorisation`]); both
/// give the same factors to rounding (the tests solve every closed-loop QP both ways).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Factorisation {
    /// P_{k+1} explicit: each stage forms [B A]ᵀP[B A], factors H_uu (LDLᵀ) and passes
    /// on the Schur complement: no square root and 3 divisions per stage at nu = 3,
    /// against [`Factorisation::SquareRoot`]'s 5 and 8 at nx = 5, for about the same
    /// multiply-adds. Measured side by side on the arm's OCP 2 (N = 30) when both factored
    /// H_uu by Cholesky, 5.5 % faster in the default (SSE2) build.
    Classic,
    /// P_{k+1} as its Cholesky factor L: M = Lᵀ[B A], the syrk MᵀM and the block
    /// factorisation of the (nu + nx) block (H_uu = L_u D L_uᵀ, then the Cholesky factor of
    /// the Schur complement, the next L: HPIPM's square-root form, which needs every P_k
    /// positive definite: where a Lagrangian Hessian makes one indefinite, that stage
    /// passes it on explicitly).
    SquareRoot,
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
    /// ([`GapMeasure::Largest`]), 50 iterations, steps of 0.99, the classic recursion,
    /// AVX2 where the CPU has it.
    fn default() -> Self {
        RiccatiSettings {
            max_iter: 50,
            tol_feas: 1e-8,
            tol_gap_abs: 1e-8,
            tol_gap_rel: 1e-8,
            step_fraction: 0.99,
            gap_measure: GapMeasure::Largest,
            factorisation: Factorisation::Classic,
            vectors: Vectors::Detected,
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
    /// The general rows' blocks are out of place.
    #[error(transparent)]
    Linear(#[from] crate::qp::StructureError),
}

/// The primal–dual iterate, stepped as a unit: states, inputs, dynamics multipliers, the
/// terminal slack σ, and the slacks and multipliers of the boxes, of σ ≥ 0 and of the
/// terminal cone.
struct Iterate<const NX: usize, const NU: usize> {
    x: Vec<SVector<f64, NX>>,
    u: Vec<SVector<f64, NU>>,
    nu: Vec<SVector<f64, NX>>,
    sigma: f64,
    /// Slacks and multipliers of the box rows (the layout of [`boxes`]).
    s: Vec<f64>,
    l: Vec<f64>,
    s_sig: f64,
    l_sig: f64,
    sc: Soc<NX>,
    lc: Soc<NX>,
    /// The soft general rows' slacks ξ (their rows' s and λ are in `s`, `l`).
    xi: Vec<f64>,
}

/// The factors of one Newton step's Riccati recursion (`factor` writes, `direction`
/// reads): feedback gains, Cholesky factors of H_uu, the terminal (x_N, σ) block's
/// reduced terms, the box rows' scalings and the cone's Nesterov–Todd scaling.
struct Factors<const NX: usize, const NU: usize> {
    /// 1/s of each box row.
    inv_s: Vec<f64>,
    /// 1/λ of each box row.
    inv_l: Vec<f64>,
    /// λ/s of each box row: its GᵀW⁻²G.
    w2: Vec<f64>,
    g_sig: f64,
    /// Each stage's gain K, Kᵀ and L⁻¹ of its H_uu = L Lᵀ (Cholesky).
    gain: Vec<Gain<NX, NU>>,
    kff: Vec<SVector<f64, NU>>,
    t_xs: SVector<f64, NX>,
    t_ss: f64,
    w: NtScaling<NX>,
    /// Each general row's effective weight W in the stage Hessian ([`rows`]).
    big_w: Vec<f64>,
    /// Each soft row's 1/h.
    inv_h: Vec<f64>,
    /// Each general row's red_eff for the current right-hand side (`direction`).
    red_rows: Vec<f64>,
}

/// What the stopping tests read of an iterate ([`RiccatiSolver::measure`]).
struct Measure {
    /// The larger relative residual, primal or dual.
    feas: f64,
    /// The gap of the settings' measure, and it relative to |J|.
    gap: f64,
    rel_gap: f64,
    /// The whole sᵀλ.
    total: f64,
    /// The objective J.
    cost: f64,
}

/// The best iterate within the reduced tolerances, returned as `AlmostSolved`.
struct Best<const NX: usize, const NU: usize> {
    x: Vec<SVector<f64, NX>>,
    u: Vec<SVector<f64, NU>>,
    sigma: f64,
    xi: Vec<f64>,
    cost: f64,
}

/// The solver: structure, preallocated iterate, directions and Riccati factors.
pub struct RiccatiSolver<const NX: usize, const NU: usize> {
    n: usize,
    settings: RiccatiSettings,
    /// The steps run their AVX2 build (`settings.vectors`, detected on this CPU).
    avx2: bool,
    /// Where each stage's box rows are.
    boxes: BoxLayout,
    /// Where the general rows and their slacks are (after the box rows).
    rows: RowLayout,
    /// The box rows (the flat arrays' first).
    box_rows: usize,
    /// The box rows' b (x̄_i, −x̲_i, ū_i, −u̲_i) of the data being solved.
    bnd: Vec<f64>,
    /// A_kᵀ and B_kᵀ of the data being solved (set at the start of each solve).
    at: Vec<SMatrix<f64, NX, NX>>,
    bt: Vec<SMatrix<f64, NU, NX>>,
    /// (λ r_i − r_c)/s of each box row, for the current right-hand side (`direction`).
    red: Vec<f64>,
    terminal: bool,
    slack: bool,
    m_deg: f64,
    it: Iterate<NX, NU>,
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
    fac: Factors<NX, NU>,
    best: Best<NX, NU>,
    /// K₀ of the last factorisation of the last solve (one Newton step before its answer).
    last_k0: Option<SMatrix<f64, NU, NX>>,
    /// Δx₀ of the next direction (zero but in a sensitivity solve).
    dx0: SVector<f64, NX>,
    iterations: u32,
    /// The last solve succeeded: its answer can start [`Self::solve_warm`].
    warm_ready: bool,
    warm_failures: usize,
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
        s.check_linear()?;
        let components = |v: &[usize]| {
            let mut v = v.to_vec();
            v.sort_unstable();
            v.dedup();
            v
        };
        let boxes = BoxLayout::new(n, components(&s.state_bounds), components(&s.input_bounds));
        let box_rows = boxes.rows();
        let general = RowLayout::new(n, &s.linear, box_rows);
        let (lin, soft) = (general.rows(), general.slacks());
        let rows = box_rows + general.flat_rows();
        let slack = s.terminal && s.terminal_slack;
        let m_deg = rows as f64 + f64::from(u8::from(slack)) + f64::from(u8::from(s.terminal));
        Ok(RiccatiSolver {
            n,
            settings,
            avx2: settings.vectors.avx2(),
            boxes,
            rows: general,
            box_rows,
            bnd: vec![0.0; rows],
            at: vec![SMatrix::zeros(); n],
            bt: vec![SMatrix::zeros(); n],
            red: vec![0.0; rows],
            terminal: s.terminal,
            slack,
            m_deg: m_deg.max(1.0),
            it: Iterate {
                x: vec![SVector::zeros(); n + 1],
                u: vec![SVector::zeros(); n],
                nu: vec![SVector::zeros(); n],
                sigma: 0.0,
                s: vec![0.0; rows],
                l: vec![0.0; rows],
                s_sig: 1.0,
                l_sig: 1.0,
                sc: Soc::e(),
                lc: Soc::e(),
                xi: vec![0.0; soft],
            },
            dir: Direction::zeros(n, rows, soft),
            rhs: Rhs::zeros(n, rows, soft),
            refine: Rhs::zeros(n, rows, soft),
            alt: Direction::zeros(n, rows, soft),
            dd_soc: Soc::zeros(),
            fac: Factors {
                inv_s: vec![0.0; rows],
                inv_l: vec![0.0; rows],
                w2: vec![0.0; rows],
                g_sig: 0.0,
                gain: vec![Gain::zero(); n],
                kff: vec![SVector::zeros(); n],
                t_xs: SVector::zeros(),
                t_ss: 0.0,
                w: NtScaling {
                    eta: 1.0,
                    w0: 1.0,
                    w1: SVector::zeros(),
                },
                big_w: vec![0.0; lin],
                inv_h: vec![0.0; soft],
                red_rows: vec![0.0; lin],
            },
            dx0: SVector::zeros(),
            last_k0: None,
            best: Best {
                x: vec![SVector::zeros(); n + 1],
                u: vec![SVector::zeros(); n],
                sigma: 0.0,
                xi: vec![0.0; soft],
                cost: f64::NAN,
            },
            iterations: 0,
            warm_ready: false,
            warm_failures: 0,
            cost: f64::NAN,
        })
    }

    /// Replaces the settings.
    pub fn set_settings(&mut self, settings: RiccatiSettings) {
        // RTI switches tolerances twice a sample: the CPU is asked again only when the
        // choice of instructions changes.
        if settings.vectors != self.settings.vectors {
            self.avx2 = settings.vectors.avx2();
        }
        self.settings = settings;
    }

    /// Planned states x₀..x_N of the last solve.
    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.it.x
    }

    /// Planned inputs v₀..v_{N−1} of the last solve.
    pub fn inputs(&self) -> &[SVector<f64, NU>] {
        &self.it.u
    }

    /// The slacks ξ of the soft general rows of the last solve, in row order (how far
    /// each soft row is exceeded).
    pub fn row_slacks(&self) -> &[f64] {
        &self.it.xi
    }

    /// Terminal slack σ of the last solve (0 without one).
    pub fn slack(&self) -> f64 {
        if self.slack { self.it.sigma } else { 0.0 }
    }

    /// Bytes of the solver's per-stage buffers (iterate, directions, right-hand sides,
    /// Riccati factors, best iterate): what a solve works through besides the data.
    pub fn workspace_bytes(&self) -> usize {
        self.rhs.bytes()
            + self.refine.bytes()
            + self.dir.bytes()
            + self.alt.bytes()
            + bytes(&self.it.x)
            + bytes(&self.it.u)
            + bytes(&self.it.nu)
            + bytes(&self.it.s)
            + bytes(&self.it.l)
            + bytes(&self.fac.inv_s)
            + bytes(&self.fac.inv_l)
            + bytes(&self.fac.w2)
            + bytes(&self.bnd)
            + bytes(&self.red)
            + bytes(&self.fac.gain)
            + bytes(&self.fac.kff)
            + bytes(&self.at)
            + bytes(&self.bt)
            + bytes(&self.best.x)
            + bytes(&self.best.u)
            + bytes(&self.it.xi)
            + bytes(&self.best.xi)
            + bytes(&self.fac.big_w)
            + bytes(&self.fac.inv_h)
            + bytes(&self.fac.red_rows)
    }

    /// Iterations of the last solve.
    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    /// The objective J (the cost above, constants included) at the last iterate.
    pub fn cost(&self) -> f64 {
        self.cost
    }

    /// Multipliers λ ≥ 0 of the general rows of the last solve, in row order.
    pub fn row_multipliers(&self) -> &[f64] {
        &self.it.l[self.box_rows..self.box_rows + self.rows.rows()]
    }

    /// Dynamics multipliers ν_k of x_{k+1} = A_k x_k + B_k v_k + c_k, k = 0..N−1.
    pub fn dynamics_multipliers(&self) -> &[SVector<f64, NX>] {
        &self.it.nu
    }

    /// The first input's sensitivity to the initial state at the last solve's answer,
    /// ∂u₀/∂x₀, so that u₀(x̂ + δ) ≈ u₀(x̂) + K₀δ with the active set the barrier sees there
    /// (the tangential predictor of RTI's feedback phase): the Newton system factored at
    /// the answer and solved for each unit Δx₀ with zero residuals, each solve refined as
    /// the solver's own directions are until its residual is below the settings'
    /// `tol_feas` per unit Δx₀ (with the terminal cone and its slack both active, the
    /// Riccati gain alone is up to a few per cent off: residuals of 1e-9 to 2e-4 on the
    /// arm's track task, median 3e-7; the answer itself is no closer). Call it after
    /// a solve that [`RiccatiStatus::solved`]. Where the answer sits on the terminal cone's
    /// boundary to rounding (its slack's determinant ≤ 0, so that the cone's scaling is not
    /// defined there), the K₀ of the solve's last factorisation, one Newton step before the
    /// answer with its active set; `None` when there is none. The solver's iterate is left
    /// as it was.
    pub fn initial_gain(&mut self, d: &Ocp2Data<NX, NU>) -> Option<SMatrix<f64, NU, NX>> {
        if self.n == 0 || !self.fits(d) {
            return self.last_k0;
        }
        self.set_transposes(d);
        if !self.scaling() || !self.factor(d) {
            return self.last_k0;
        }
        self.rhs.clear();
        let mut gain = SMatrix::<f64, NU, NX>::zeros();
        for j in 0..NX {
            self.dx0 = SVector::zeros();
            self.dx0[j] = 1.0;
            let direction = self.sensitivity_direction(d);
            self.dx0 = SVector::zeros();
            if !direction || !self.refine_direction(d, self.settings.tol_feas) {
                return self.last_k0;
            }
            gain.set_column(j, &self.dir.du[0]);
        }
        Some(gain)
    }

    vectorised!(
        /// The objective J at the iterate.
        fn objective / objective_avx2 = objective_in(&self, d: &Ocp2Data<NX, NU>) -> f64
    );

    #[inline(always)]
    fn objective_in(&self, d: &Ocp2Data<NX, NU>) -> f64 {
        let mut j = 0.0;
        for k in 0..self.n {
            let e = self.it.x[k] - d.x_ref[k];
            let w = self.it.u[k] - d.u_ref[k];
            j += e.component_mul(&e).dot(&d.q) + w.component_mul(&w).dot(&d.r);
            if let Some(h) = d.stage_hessians.get(k) {
                j += h.value(&self.it.x[k], &self.it.u[k]);
            }
        }
        // The linear terms (most problems have none: one test, not one per stage).
        if !d.stage_linear.is_empty() {
            for (k, l) in d.stage_linear.iter().enumerate().take(self.n + 1) {
                j += l.value(&self.it.x[k], self.it.u.get(k));
            }
        }
        let e = self.it.x[self.n] - d.x_ref[self.n];
        j += (e.transpose() * d.terminal_p * e)[(0, 0)];
        if self.slack {
            j += d.slack_weight * self.it.sigma;
        }
        if !self.rows.is_empty() {
            j += self.rows.slack_cost(&d.linear, &self.it.xi);
        }
        j
    }
}

/// `v` moved `by` stages towards its start, its last element repeated in the `by` freed.
fn shift_stages<T: Copy>(v: &mut [T], by: usize) {
    let n = v.len();
    v.copy_within(by.., 0);
    let last = v[n - 1 - by];
    v[n - by..].fill(last);
}

/// Heap bytes of a buffer.
fn bytes<T>(v: &[T]) -> usize {
    std::mem::size_of_val(v)
}

#[cfg(test)]
mod tests;
