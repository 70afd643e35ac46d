//! The model interface: what `cargo xtask codegen` generates for each robot (Assumptions 1–2).
//!
//! A generated module defines a unit type `Model` implementing [`DynamicsModel`] (dims as
//! const parameters, `f`, its Jacobians and the endpoint map at the nominal parameters)
//! and a [`ModelInfo`] for run-time listing. A hand-written model implements the same trait.

use nalgebra::{SMatrix, SVector};

mod constraints;
mod ops;
pub use constraints::{ConstraintInfo, OnlineParam, SoftWeights};
pub use ops::ModelOps;

/// A compressed-column sparsity pattern (structural nonzeros).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CscPattern {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Column pointers, `cols + 1` entries.
    pub colptr: &'static [usize],
    /// Row index of each nonzero.
    pub rowind: &'static [usize],
}

impl CscPattern {
    /// Number of structural nonzeros.
    #[must_use]
    pub const fn nnz(&self) -> usize {
        self.rowind.len()
    }

    /// Whether entry (row, col) is a structural nonzero.
    #[must_use]
    pub fn contains(&self, row: usize, col: usize) -> bool {
        col < self.cols && self.rowind[self.colptr[col]..self.colptr[col + 1]].contains(&row)
    }
}

/// A sound upper bound and the largest value sampled, so the gap shows how tight it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CertifiedBound {
    /// Proven upper bound over the constraint box.
    pub certified: f64,
    /// Largest value found by dense sampling of the box.
    pub sampled: f64,
}

/// The model constants of Assumptions 1–2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelBounds {
    /// l1 ≥ sup‖∂f/∂x‖₂ (Eq. 7).
    pub l1: CertifiedBound,
    /// l2 ≥ sup‖∂f/∂u‖₂ (Eq. 7).
    pub l2: CertifiedBound,
    /// η_R ≥ sup (Σᵢ‖∇²fᵢ‖₂²)^½ (Eq. 6).
    pub eta_r: CertifiedBound,
}

/// A task a model ships (`tasks` of its model.yaml): a goal over named states or an
/// endpoint target, with its run length; `smpc models` lists them and `--task NAME` runs one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NamedTask {
    /// Name.
    pub name: &'static str,
    /// Free text.
    pub description: &'static str,
    /// Goal values by state name (empty for a target).
    pub goal: &'static [(&'static str, f64)],
    /// Endpoint target (empty for a goal or a reference).
    pub target: &'static [f64],
    /// A reference table's CSV text, as `--reference` reads it (empty for a goal or a
    /// target).
    pub reference: &'static str,
    /// Where the run starts, by state name (empty: the model's initial state).
    pub start: &'static [(&'static str, f64)],
    /// Online parameter values held over the run, by name (empty: their nominal values).
    pub parameters: &'static [(&'static str, f64)],
    /// A parameter schedule's CSV text (`t` then online parameter names; empty: none),
    /// as `--parameters` reads it.
    pub parameter_table: &'static str,
    /// Run length \[s\].
    pub duration: f64,
}

/// Run-time description of a model.
#[derive(Debug)]
pub struct ModelInfo {
    /// Name (folder under `models/`).
    pub name: &'static str,
    /// Free text from model.yaml.
    pub description: &'static str,
    /// CasADi version that produced the IR.
    pub casadi_version: &'static str,
    /// Number of states.
    pub nx: usize,
    /// Number of inputs.
    pub nu: usize,
    /// Number of parameters.
    pub np: usize,
    /// Endpoint dimension.
    pub npos: usize,
    /// Sample period δ \[s\].
    pub sample_period: f64,
    /// Horizon N \[samples\].
    pub horizon: usize,
    /// State names.
    pub state_names: &'static [&'static str],
    /// Input names.
    pub input_names: &'static [&'static str],
    /// Parameter names.
    pub param_names: &'static [&'static str],
    /// Parameter values (model.yaml).
    pub param_values: &'static [f64],
    /// Lower state bounds.
    pub state_min: &'static [f64],
    /// Upper state bounds.
    pub state_max: &'static [f64],
    /// Lower input bounds.
    pub input_min: &'static [f64],
    /// Upper input bounds.
    pub input_max: &'static [f64],
    /// Declared disturbance bound η₁.
    pub disturbance_bound: f64,
    /// Certified l1, l2, η_R.
    pub bounds: ModelBounds,
    /// Named tasks.
    pub tasks: &'static [NamedTask],
}

/// Σᵢ wᵢ ∇²fᵢ(x, u), the curvature of wᵀf, in the blocks of z = (x, u) (Eq. 6's Hessians
/// weighted): what the SQP's Lagrangian Hessian is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightedHessian<const NX: usize, const NU: usize> {
    /// ∂²/∂x².
    pub xx: SMatrix<f64, NX, NX>,
    /// ∂²/∂u∂x.
    pub ux: SMatrix<f64, NU, NX>,
    /// ∂²/∂u².
    pub uu: SMatrix<f64, NU, NU>,
}

impl<const NX: usize, const NU: usize> WeightedHessian<NX, NU> {
    /// No curvature.
    #[must_use]
    pub fn zeros() -> Self {
        WeightedHessian {
            xx: SMatrix::zeros(),
            ux: SMatrix::zeros(),
            uu: SMatrix::zeros(),
        }
    }
}

/// A model as a type: dims as const parameters, functions at the nominal parameters.
/// Each generated model module defines `Model` implementing it.
pub trait DynamicsModel<const NX: usize, const NU: usize, const NPOS: usize>:
    ModelOps<NX, NU, NPOS>
{
    /// Model name.
    const NAME: &'static str;
    /// Sample period δ \[s\].
    const SAMPLE_PERIOD: f64;
    /// Horizon N.
    const N_HORIZON: usize;
    /// State names.
    const STATE_NAMES: [&'static str; NX];
    /// Input names.
    const INPUT_NAMES: [&'static str; NU];
    /// Lower state bounds.
    const STATE_MIN: [f64; NX];
    /// Upper state bounds.
    const STATE_MAX: [f64; NX];
    /// Lower input bounds.
    const INPUT_MIN: [f64; NU];
    /// Upper input bounds.
    const INPUT_MAX: [f64; NU];
    /// State weights (`None`: free).
    const STATE_WEIGHTS: [Option<f64>; NX];
    /// Input weights (`None`: free).
    const INPUT_WEIGHTS: [Option<f64>; NU];
    /// Declared disturbance bound η₁.
    const DISTURBANCE_BOUND: f64;
    /// Endpoint states, if the position is part of the state.
    const POSITION_STATES: Option<[usize; NPOS]>;
    /// Initial state.
    const INITIAL_STATE: [f64; NX];
    /// The input a fail-safe applies when the controller cannot be trusted (link lost,
    /// measurements refused, solver missing): `safe_input` of model.yaml, inside the input
    /// box; zero unless declared (zero velocity for a velocity-driven robot).
    const SAFE_INPUT: [f64; NU] = [0.0; NU];
    /// Certified l1, l2, η_R.
    const BOUNDS: ModelBounds;
    /// States whose bounds are proven inactive over the box (the OCPs leave out only these
    /// rows; none by default).
    const INACTIVE_STATE_BOUNDS: [bool; NX] = [false; NX];
    /// Named tasks (none unless the model declares them).
    const TASKS: &'static [NamedTask] = &[];
    /// ẋ = f(x, u).
    fn f(x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX>;

    /// `u` clamped to the input box: the one clamp that every controller and loop applies
    /// before an input leaves it.
    fn clamp_input(u: &SVector<f64, NU>) -> SVector<f64, NU> {
        SVector::from_fn(|j, _| u[j].clamp(Self::INPUT_MIN[j], Self::INPUT_MAX[j]))
    }
    /// ∂f/∂x.
    fn jac_x(x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SMatrix<f64, NX, NX>;
    /// ∂f/∂u.
    fn jac_u(x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SMatrix<f64, NX, NU>;
    /// (∂f/∂x)·S for `a` = [`Self::jac_x`] at some point and S of `K` columns: what every
    /// RK4 stage's sensitivities need. The generated models of a sparse ∂f/∂x (at most
    /// half its entries nonzero) sum over its structural nonzeros alone, in the dense
    /// product's order, so the same values (to the sign of a zero); the default is the
    /// dense product.
    #[inline]
    fn jac_x_times<const K: usize>(
        a: &SMatrix<f64, NX, NX>,
        s: &SMatrix<f64, NX, K>,
    ) -> SMatrix<f64, NX, K> {
        a * s
    }
    /// Endpoint position.
    fn endpoint(x: &SVector<f64, NX>) -> SVector<f64, NPOS>;
    /// ∂endpoint/∂x.
    fn endpoint_jac(x: &SVector<f64, NX>) -> SMatrix<f64, NPOS, NX>;
    /// Σᵢ wᵢ ∇²fᵢ(x, u) from the model's second derivatives (the generated models give it
    /// from their `hessians`); `None` for a model without them, whose SQP then keeps the
    /// Gauss–Newton Hessian.
    fn weighted_hessian(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        w: &SVector<f64, NX>,
    ) -> Option<WeightedHessian<NX, NU>> {
        let _ = (x, u, w);
        None
    }

    /// The online parameters (model.yaml's `{value, online: [lo, hi]}`), in the order of
    /// the `p` slices below; none by default.
    const ONLINE_PARAMS: &'static [OnlineParam] = &[];
    /// The path constraints g(x, u, p) ≤ 0, in row order; none by default.
    const PATH_CONSTRAINTS: &'static [ConstraintInfo] = &[];
    /// The terminal constraints g_N(x, p) ≤ 0, in row order; none by default.
    const TERMINAL_CONSTRAINTS: &'static [ConstraintInfo] = &[];

    /// g(x, u, p) into `out` (one entry per [`Self::PATH_CONSTRAINTS`]); `p` holds the
    /// online parameters' values ([`Self::ONLINE_PARAMS`] order; a missing one is its
    /// nominal value).
    fn path(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &[f64], out: &mut [f64]) {
        let _ = (x, u, p, out);
    }
    /// The rows of ∂g/∂x into `gx` and of ∂g/∂u into `gu` (one per path constraint).
    fn path_jacobians(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        p: &[f64],
        gx: &mut [SVector<f64, NX>],
        gu: &mut [SVector<f64, NU>],
    ) {
        let _ = (x, u, p, gx, gu);
    }
    /// g_N(x, p) into `out` (one entry per [`Self::TERMINAL_CONSTRAINTS`]).
    fn terminal(x: &SVector<f64, NX>, p: &[f64], out: &mut [f64]) {
        let _ = (x, p, out);
    }
    /// The rows of ∂g_N/∂x into `gx`.
    fn terminal_jacobians(x: &SVector<f64, NX>, p: &[f64], gx: &mut [SVector<f64, NX>]) {
        let _ = (x, p, gx);
    }
}
