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
    Linear(#[from] crate::qp::QpError),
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

    /// Solves OCP 2 for `d` from a cold start; the solution is in [`Self::states`],
    /// [`Self::inputs`], [`Self::slack`].
    pub fn solve(&mut self, d: &Ocp2Data<NX, NU>) -> RiccatiStatus {
        self.iterations = 0;
        let status = self.solve_from(d, None);
        self.warm_ready = status.solved();
        status
    }

    /// Solves OCP 2 for `d` from the last solve's answer moved `shift` stages on (the
    /// plan shifted as a receding horizon does: RTI's next QP), its slacks and multipliers
    /// kept at least [`WARM_MARGIN`] inside their cones; from a cold start when the last
    /// solve did not succeed, `shift` is not below the horizon, or the warm start does not
    /// converge (counted in [`Self::warm_failures`]; [`Self::iterations`] then counts
    /// both).
    pub fn solve_warm(&mut self, d: &Ocp2Data<NX, NU>, shift: usize) -> RiccatiStatus {
        self.iterations = 0;
        if self.warm_ready && shift < self.n {
            let status = self.solve_from(d, Some(shift));
            if status.solved() {
                return status;
            }
            self.warm_failures += 1;
        }
        let status = self.solve_from(d, None);
        self.warm_ready = status.solved();
        status
    }

    /// Warm starts ([`Self::solve_warm`]) that did not converge, since the solver was built.
    pub fn warm_failures(&self) -> usize {
        self.warm_failures
    }

    /// The interior-point iterations from a cold start (`warm = None`) or from the last
    /// answer shifted.
    fn solve_from(&mut self, d: &Ocp2Data<NX, NU>, warm: Option<usize>) -> RiccatiStatus {
        let first = self.iterations;
        self.cost = f64::NAN;
        self.last_k0 = None;

        if !self.fits(d)
            || !match warm {
                None => self.initialise(d),
                Some(shift) => self.shifted_start(d, shift),
            }
        {
            return RiccatiStatus::NumericalError;
        }
        self.set_transposes(d);
        let (scale, gscale) = self.data_scale(d);
        let mut best = f64::INFINITY;
        let mut end = RiccatiStatus::MaxIterations;
        // The step taken since the residuals were last formed anew (`residuals`).
        let mut stepped = None;
        for it in 0..self.settings.max_iter {
            self.iterations = first + it;
            let cost = self.objective(d);
            let mut m = self.measure(d, stepped, scale, gscale, cost);
            if stepped.is_some() && self.converged(&m) {
                // Only residuals formed anew from the iterate certify a solution.
                m = self.measure(d, None, scale, gscale, cost);
            }
            let Measure {
                feas,
                gap,
                rel_gap,
                total,
                ..
            } = m;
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
            if self.converged(&m) {
                self.cost = cost;
                return RiccatiStatus::Solved;
            }
            let Some(alpha) = self.newton_step(d, total / self.m_deg, gscale) else {
                end = RiccatiStatus::NumericalError;
                break;
            };
            stepped = Some(alpha);
            self.iterations = first + it + 1;
        }
        // The best iterate, if it meets the reduced tolerances (Clarabel's "almost solved").
        if best <= REDUCED_TOLERANCE {
            self.restore_best();
            return RiccatiStatus::AlmostSolved;
        }
        self.cost = self.objective(d);
        end
    }

    /// One predictor–corrector step from the iterate whose residuals `rhs` holds (μ its
    /// mean complementarity, `gscale` the cost gradient's magnitude): factor, the affine
    /// direction, the corrector's, refined, and the step along it. Returns the step α, or
    /// `None` on non-finite factors or directions (the iterate is then left as it was).
    fn newton_step(&mut self, d: &Ocp2Data<NX, NU>, mu: f64, gscale: f64) -> Option<f64> {
        if !self.scaling() || !self.factor(d) {
            return None;
        }
        self.last_k0 = self.fac.gain.first().map(|g| g.k);
        // Predictor: the affine direction.
        self.affine_targets();
        if !self.affine_direction(d) {
            return None;
        }
        let alpha_aff = self.max_step(1.0);
        let mu_aff = self.gap_after(alpha_aff) / self.m_deg;
        let centring = (mu_aff / mu).clamp(0.0, 1.0).powi(3);
        // Corrector: centring plus the second-order term of the affine direction.
        self.combined_targets(centring * mu);
        if !self.direction(d) || !self.refine_direction(d, REFINE_BELOW * (1.0 + gscale)) {
            return None;
        }
        // Fraction to the boundary: `step_fraction` while the affine step leaves much
        // of the gap, closer to 1 as it succeeds (τ → 1 as μ → 0, Wright 1997 §11), so
        // that the last iterations are not held to a 1/(1 − τ) gap reduction.
        let tau = 1.0 - (1.0 - self.settings.step_fraction) * (mu_aff / mu).clamp(0.01, 1.0);
        let alpha = (tau * self.max_step(1.0 / tau)).min(1.0);
        self.take_step(alpha, d);
        Some(alpha)
    }

    /// The residuals and the gap of the iterate, relative to the data's magnitudes `scale`
    /// (primal) and `gscale` (the cost's gradient), Clarabel's normalisation in ∞-norms,
    /// with its objective `cost`; `stepped` as in [`Self::residuals`].
    fn measure(
        &mut self,
        d: &Ocp2Data<NX, NU>,
        stepped: Option<f64>,
        scale: f64,
        gscale: f64,
        cost: f64,
    ) -> Measure {
        let (res_p, res_d, total, largest) = self.residuals(d, stepped);
        let gap = match self.settings.gap_measure {
            GapMeasure::Largest => largest,
            GapMeasure::Total => total,
        };
        Measure {
            feas: (res_p / (1.0 + scale)).max(res_d / (1.0 + gscale)),
            gap,
            rel_gap: gap.min(gap / cost.abs().max(1e-300)),
            total,
            cost,
        }
    }

    /// The settings' tolerances are met.
    fn converged(&self, m: &Measure) -> bool {
        m.feas <= self.settings.tol_feas
            && (m.gap <= self.settings.tol_gap_abs
                || m.gap <= self.settings.tol_gap_rel * m.cost.abs())
    }

    /// Every per-stage vector of `d` has the solver's horizon (the loops zip them), and
    /// there are no more stage Hessians than stages (k = 0..N−1, or none).
    fn fits(&self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        d.horizon() == n
            && d.b.len() == n
            && d.c.len() == n
            && d.x_ref.len() == n + 1
            && d.u_ref.len() == n
            && d.x_min.len() == n + 1
            && d.x_max.len() == n + 1
            && d.u_min.len() == n
            && d.u_max.len() == n
            && d.stage_hessians.len() <= n
            && d.linear.len() == self.rows.rows()
            && d.stage_linear.len() <= n + 1
    }

    /// A_kᵀ and B_kᵀ of `d` (whose horizon is the solver's).
    fn set_transposes(&mut self, d: &Ocp2Data<NX, NU>) {
        for (t, a) in self.at.iter_mut().zip(&d.a) {
            *t = a.transpose();
        }
        for (t, b) in self.bt.iter_mut().zip(&d.b) {
            *t = b.transpose();
        }
    }

    fn keep_best(&mut self, cost: f64) {
        self.best.x.copy_from_slice(&self.it.x);
        self.best.u.copy_from_slice(&self.it.u);
        self.best.sigma = self.it.sigma;
        self.best.xi.copy_from_slice(&self.it.xi);
        self.best.cost = cost;
    }

    fn restore_best(&mut self) {
        self.it.x.copy_from_slice(&self.best.x);
        self.it.u.copy_from_slice(&self.best.u);
        self.it.sigma = self.best.sigma;
        self.it.xi.copy_from_slice(&self.best.xi);
        self.cost = self.best.cost;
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
            g = g
                .max((d.x_ref[k].component_mul(&d.q) * 2.0).amax())
                .max((d.u_ref[k].component_mul(&d.r) * 2.0).amax());
        }
        g = g.max((d.terminal_p * d.x_ref[self.n] * 2.0).amax());
        for l in &d.stage_linear {
            g = g.max(l.q.amax()).max(l.r.amax());
        }
        let mut s = d.x_hat.amax();
        let bounded = |s: f64, idx: &[usize], lo: &[f64], hi: &[f64]| {
            idx.iter()
                .fold(s, |s, &i| s.max(lo[i].abs()).max(hi[i].abs()))
        };
        for k in 0..=self.n {
            s = bounded(
                s.max(d.x_ref[k].amax()),
                &self.boxes.xidx,
                d.x_min[k].as_slice(),
                d.x_max[k].as_slice(),
            );
        }
        for k in 0..self.n {
            s = bounded(
                s.max(d.c[k].amax()),
                &self.boxes.uidx,
                d.u_min[k].as_slice(),
                d.u_max[k].as_slice(),
            );
        }
        if !self.rows.is_empty() {
            let (rs, rg) = self.rows.scale(&d.linear);
            (s.max(rs), g.max(rg))
        } else {
            (s, g)
        }
    }

    /// The start: the zero-input rollout (dynamics met), slacks moved inside their cones
    /// by at least 1, multipliers at the cones' identity elements.
    #[inline(never)]
    fn initialise(&mut self, d: &Ocp2Data<NX, NU>) -> bool {
        let n = self.n;
        self.it.x[0] = d.x_hat;
        for k in 0..n {
            let mut u = SVector::zeros();
            for &i in &self.boxes.uidx {
                u[i] = (d.u_min[k][i] + d.u_max[k][i]) * 0.5;
            }
            self.it.u[k] = u;
            self.it.x[k + 1] = d.a[k] * self.it.x[k] + d.b[k] * self.it.u[k] + d.c[k];
            self.it.nu[k] = SVector::zeros();
        }
        // The box rows' b, then s = max(b − Gz, 1) and λ = 1.
        self.primal_slacks(d, 1.0);
        self.it.l.fill(1.0);
        // The terminal rows start feasible: σ (and its slack) large enough for the cone;
        // their multipliers share the slack's price w, as they do at a solution with σ = 0.
        let v = d.terminal_factor * (self.it.x[n] - d.x_ref[n]);
        let need = v.norm() + 1.0 - d.eps;
        self.it.sigma = if self.slack { need.max(1.0) } else { 0.0 };
        self.it.s_sig = self.it.sigma.max(1.0);
        let price = if self.slack {
            (0.5 * d.slack_weight).max(1.0)
        } else {
            1.0
        };
        self.it.l_sig = price;
        if self.terminal {
            self.it.sc = Soc {
                t: (d.eps + self.it.sigma).max(v.norm() + 1.0),
                v,
            };
            self.it.lc = Soc::e().scaled(price);
        }
        self.it.x.iter().all(|x| x.iter().all(|v| v.is_finite()))
    }

    /// The warm start of [`Self::solve_warm`]: the last answer's inputs, dynamics
    /// multipliers and box multipliers moved `shift` stages on (the last stage's repeated),
    /// the states their rollout from x̂ under `d`'s dynamics (which the iterates always
    /// meet), the box slacks b − Gz there, σ and the terminal cone's slack and multiplier as
    /// they were; every slack and multiplier at least [`WARM_MARGIN`] inside its cone.
    fn shifted_start(&mut self, d: &Ocp2Data<NX, NU>, shift: usize) -> bool {
        let n = self.n;
        let margin = WARM_MARGIN;
        if shift > 0 {
            shift_stages(&mut self.it.nu, shift);
            shift_stages(&mut self.it.u, shift);
            self.boxes
                .shift_rows(&mut self.it.l[..self.box_rows], shift);
            self.rows.shift_rows(&mut self.it.l, shift);
        }
        self.it.x[0] = d.x_hat;
        for k in 0..n {
            self.it.x[k + 1] = d.a[k] * self.it.x[k] + d.b[k] * self.it.u[k] + d.c[k];
        }
        self.primal_slacks(d, margin);
        for l in &mut self.it.l {
            *l = l.max(margin);
        }
        if self.slack {
            self.it.sigma = self.it.sigma.max(0.0);
            self.it.s_sig = self.it.sigma.max(margin);
            self.it.l_sig = self.it.l_sig.max(margin);
        }
        if self.terminal {
            // The cone's slack and multiplier kept too (its residual takes up the move of
            // x_N): on the arm's track task, where the cone is active at every sample, RTI
            // then needs fewer iterations than from a slack made anew from x_N.
            for c in [&mut self.it.sc, &mut self.it.lc] {
                c.t = c.t.max(c.v.norm() + margin);
            }
        }
        self.it.x.iter().all(|x| x.iter().all(|v| v.is_finite()))
            && self.it.l.iter().all(|v| v.is_finite())
    }

    /// The rows' b of `d`, the soft rows' ξ = max(g z − b, 0) + `floor`, and the slacks
    /// s = max(b − Gz, `floor`) of the iterate.
    fn primal_slacks(&mut self, d: &Ocp2Data<NX, NU>, floor: f64) {
        let n = self.n;
        for k in 1..=n {
            self.boxes
                .x(k)
                .set_bounds(&d.x_min[k], &d.x_max[k], &mut self.bnd);
        }
        for k in 0..n {
            self.boxes
                .u(k)
                .set_bounds(&d.u_min[k], &d.u_max[k], &mut self.bnd);
        }
        if !self.rows.is_empty() {
            self.rows.set_bounds(&d.linear, &mut self.bnd);
            self.rows
                .start_slacks(&d.linear, &self.it.x, &self.it.u, floor, &mut self.it.xi);
        }
        for (s, b) in self.it.s.iter_mut().zip(&self.bnd) {
            *s = -b;
        }
        self.boxes
            .add_g(&self.it.x, &self.it.u, &mut self.it.s[..self.box_rows]);
        self.rows.add_g::<NX, NU, false>(
            &d.linear,
            &self.it.x,
            &self.it.u,
            &self.it.xi,
            &mut self.it.s,
        );
        for s in &mut self.it.s {
            *s = (-*s).max(floor);
        }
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
