//! The structure of OCP 2's QP (Eq. 31–32): which constraint blocks and costs a problem
//! has, and where each variable and row sits in its layout.
//!
//! This is the one description that every reader shares: `smooth-mpc-control`'s Riccati
//! solver, its run-time assembler of the Clarabel layout and its engine take an
//! [`Ocp2Structure`], and the `qp_layout!` macro validates its arguments into the same
//! type and emits the layout from the same row and column bookkeeping ([`Ocp2Structure::x_col`],
//! [`Ocp2Structure::sizes`], …). The crate has no dependencies, so that a proc macro
//! (host) and an embedded controller (target) both link it without pulling the other's
//! dependencies in.
//!
//! # Layout
//!
//! Variables `z = (x₀, v₀, x₁, v₁, …, x_{N−1}, v_{N−1}, x_N [, σ] [, ξ…])`. Rows, in
//! cone order: the zero cone (`x₀ = x̂` unless the initial cone is on, then the dynamics
//! of stages 0..N−1), the nonnegative cone (state bounds of stages 1..N, upper then
//! lower; input bounds of stages 0..N−1; `σ ≥ 0`; the general rows block after block;
//! `ξ ≥ 0`), the initial-set cone, the terminal cone. `smooth_mpc_control::qp` documents
//! each row's values.

/// The structure a QP is specialised for: what `qp_layout!` takes as arguments, what the
/// Riccati solver and the run-time assembler are built from.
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
    /// General linear rows `c·x_k + d·u_k ≤ b`, hard or soft, block by block in stage
    /// order (their values are the data's, `smooth_mpc_control::qp::Ocp2Data::linear`).
    pub linear: Vec<LinearBlock>,
    /// The layout's cost carries each stage's full quadratic term too (whole x–x, u–x and
    /// u–u blocks): a general cost Q_k, S_k, R_k that the Riccati solver and Clarabel both
    /// solve. Off, those terms are the Riccati solver's alone (OCP 1's Lagrangian
    /// curvature, which its Clarabel backup leaves out by design). Needs `feedback` off.
    pub stage_costs: bool,
}

/// One block of general rows of one stage (0 ≤ stage ≤ N; stage N's rows read x_N only).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinearBlock {
    /// The stage k whose (x_k, u_k) the rows constrain. At stage 0, x₀ = x̂ is fixed, so
    /// a row there constrains u₀ alone (its `c·x̂` is a constant).
    pub stage: usize,
    /// Rows in the block.
    pub rows: usize,
    /// Each row softened by its own slack ξ ≥ 0 (cost `l1·ξ + l2·ξ²`, the row's weights).
    pub soft: bool,
}

impl LinearBlock {
    /// A box block on `bounded` states or inputs of `stage` (x_k[i] ≤ hi and −x_k[i] ≤ −lo
    /// for each): two rows per bounded variable, in the order of
    /// `LinearRow::state_bounds`/`input_bounds` of the runtime; `soft` gives each bound its
    /// own slack (acados' `idxsbx`/`idxsbu` with `zl, zu, Zl, Zu`). The structure's own boxes
    /// (`state_bounds`, `input_bounds`) stay hard: the tube's tightening is written on them.
    #[must_use]
    pub fn bounds(stage: usize, bounded: usize, soft: bool) -> Self {
        LinearBlock {
            stage,
            rows: 2 * bounded,
            soft,
        }
    }
}

/// Why a structure cannot be laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StructureError {
    /// A general block's stage is past the horizon or before the block ahead of it.
    Linear {
        /// The block's index in the structure.
        block: usize,
        /// Its stage.
        stage: usize,
        /// N.
        horizon: usize,
    },
    /// Whole stage costs and feedback inputs together (the layout writes one or the other).
    StageCostsWithFeedback,
    /// A bound index is out of range.
    BoundIndex {
        /// Which list (`state_bounds` or `input_bounds`).
        what: &'static str,
        /// The index.
        index: usize,
        /// The dimension.
        dim: usize,
    },
}

impl std::fmt::Display for StructureError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StructureError::Linear {
                block,
                stage,
                horizon,
            } => write!(
                f,
                "general constraint block {block} is at stage {stage}: the blocks must be in stage order, each at most the horizon {horizon}"
            ),
            StructureError::StageCostsWithFeedback => {
                write!(f, "`stage_costs` needs `feedback` off")
            }
            StructureError::BoundIndex { what, index, dim } => {
                write!(f, "{what} index {index} out of range 0..{dim}")
            }
        }
    }
}

impl std::error::Error for StructureError {}

/// Variable and row counts of a layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sizes {
    /// Variables.
    pub n_var: usize,
    /// Rows.
    pub n_con: usize,
    /// Zero-cone rows.
    pub n_zero: usize,
    /// Nonnegative-cone rows.
    pub n_nonneg: usize,
}

impl Ocp2Structure {
    /// The structure every built-in controller uses: these state and input bounds, the
    /// terminal cone with its slack, `x₀ = x̂`, nominal inputs, no general rows, the
    /// diagonal cost.
    pub fn standard(
        (nx, nu, n): (usize, usize, usize),
        state_bounds: Vec<usize>,
        input_bounds: Vec<usize>,
    ) -> Self {
        Ocp2Structure {
            nx,
            nu,
            n,
            state_bounds,
            input_bounds,
            terminal: true,
            terminal_slack: true,
            initial_cone: false,
            feedback: false,
            linear: Vec::new(),
            stage_costs: false,
        }
    }

    /// Checks what the layout needs: bound indices within (nx, nu), the general blocks in
    /// stage order and within the horizon, `stage_costs` without `feedback`.
    ///
    /// # Errors
    /// The first [`StructureError`] found.
    pub fn check(&self) -> Result<(), StructureError> {
        for (what, list, dim) in [
            ("state_bounds", &self.state_bounds, self.nx),
            ("input_bounds", &self.input_bounds, self.nu),
        ] {
            if let Some(&index) = list.iter().find(|&&i| i >= dim) {
                return Err(StructureError::BoundIndex { what, index, dim });
            }
        }
        self.check_linear()?;
        if self.stage_costs && self.feedback {
            return Err(StructureError::StageCostsWithFeedback);
        }
        Ok(())
    }

    /// Checks the general rows' blocks: each stage at most N, the blocks in stage order.
    ///
    /// # Errors
    /// [`StructureError::Linear`] naming the first block that is out of place.
    pub fn check_linear(&self) -> Result<(), StructureError> {
        let mut last = 0;
        for (i, b) in self.linear.iter().enumerate() {
            if b.stage > self.n || b.stage < last {
                return Err(StructureError::Linear {
                    block: i,
                    stage: b.stage,
                    horizon: self.n,
                });
            }
            last = b.stage;
        }
        Ok(())
    }

    /// Rows of all general blocks.
    pub fn linear_rows(&self) -> usize {
        self.linear.iter().map(|b| b.rows).sum()
    }

    /// Slacks ξ of the soft general rows.
    pub fn linear_slacks(&self) -> usize {
        self.linear.iter().filter(|b| b.soft).map(|b| b.rows).sum()
    }

    /// Variables of one stage, (x_k, v_k).
    pub fn stage(&self) -> usize {
        self.nx + self.nu
    }

    /// Column of x_k (k ≤ N).
    pub fn x_col(&self, k: usize) -> usize {
        k * self.stage()
    }

    /// Column of v_k (k < N).
    pub fn v_col(&self, k: usize) -> usize {
        k * self.stage() + self.nx
    }

    /// Column of σ (when the terminal slack is on; else the first ξ's).
    pub fn sigma_col(&self) -> usize {
        self.n * self.stage() + self.nx
    }

    /// Column of the first soft row's slack ξ.
    pub fn xi_col(&self) -> usize {
        self.sigma_col() + usize::from(self.terminal_slack)
    }

    /// Rows of `x₀ = x̂` (nx, or 0 with the initial cone).
    pub fn n_init_eq(&self) -> usize {
        if self.initial_cone { 0 } else { self.nx }
    }

    /// First row of stage k's dynamics.
    pub fn dyn_row(&self, k: usize) -> usize {
        self.n_init_eq() + k * self.nx
    }

    /// First row of stage k's state bounds (1 ≤ k ≤ N).
    pub fn xb_row(&self, k: usize) -> usize {
        self.n_zero() + (k - 1) * 2 * self.state_bounds.len()
    }

    /// First row of stage k's input bounds (k < N).
    pub fn ub_row(&self, k: usize) -> usize {
        self.n_zero() + self.n * 2 * self.state_bounds.len() + k * 2 * self.input_bounds.len()
    }

    /// Row of `σ ≥ 0` (when the terminal slack is on; else the first general row's).
    pub fn slack_row(&self) -> usize {
        self.n_zero() + self.n * 2 * (self.state_bounds.len() + self.input_bounds.len())
    }

    /// Row of the first general row.
    pub fn linear_row(&self) -> usize {
        self.slack_row() + usize::from(self.terminal_slack)
    }

    /// First row of the initial-set cone.
    pub fn soc_init_row(&self) -> usize {
        let s = self.sizes();
        s.n_zero + s.n_nonneg
    }

    /// First row of the terminal cone.
    pub fn soc_term_row(&self) -> usize {
        self.soc_init_row() + if self.initial_cone { self.nx + 1 } else { 0 }
    }

    fn n_zero(&self) -> usize {
        self.n_init_eq() + self.n * self.nx
    }

    /// Variable and row counts.
    pub fn sizes(&self) -> Sizes {
        let n_var = self.xi_col() + self.linear_slacks();
        let n_zero = self.n_zero();
        let n_nonneg = self.n * 2 * (self.state_bounds.len() + self.input_bounds.len())
            + usize::from(self.terminal_slack)
            + self.linear_rows()
            + self.linear_slacks();
        let cone = |on: bool| if on { self.nx + 1 } else { 0 };
        Sizes {
            n_var,
            n_con: n_zero + n_nonneg + cone(self.initial_cone) + cone(self.terminal),
            n_zero,
            n_nonneg,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s() -> Ocp2Structure {
        Ocp2Structure {
            nx: 2,
            nu: 1,
            n: 3,
            state_bounds: vec![0, 1],
            input_bounds: vec![0],
            terminal: true,
            terminal_slack: true,
            initial_cone: false,
            feedback: false,
            linear: vec![
                LinearBlock {
                    stage: 1,
                    rows: 2,
                    soft: true,
                },
                LinearBlock {
                    stage: 3,
                    rows: 1,
                    soft: false,
                },
            ],
            stage_costs: false,
        }
    }

    /// The counts, derived by hand from the layout above.
    #[test]
    fn sizes_by_hand() {
        let s = s();
        // z = 3 stages of (x, v) = 9, x_3 = 2, σ, two ξ.
        assert_eq!(s.sizes().n_var, 9 + 2 + 1 + 2);
        // x₀ = x̂ (2) + dynamics 3·2.
        assert_eq!(s.sizes().n_zero, 8);
        // state bounds 3·2·2, input 3·2, σ, 3 general rows, 2 ξ ≥ 0.
        assert_eq!(s.sizes().n_nonneg, 12 + 6 + 1 + 3 + 2);
        assert_eq!(s.sizes().n_con, 8 + 24 + 3);
        assert_eq!(s.linear_row(), 8 + 12 + 6 + 1);
        assert_eq!(s.xi_col(), 12);
        assert_eq!(s.soc_term_row(), 8 + 24);
    }

    #[test]
    fn checks_name_the_first_problem() {
        let mut bad = s();
        bad.linear[1].stage = 0;
        assert_eq!(
            bad.check(),
            Err(StructureError::Linear {
                block: 1,
                stage: 0,
                horizon: 3
            })
        );
        let mut bad = s();
        bad.input_bounds = vec![1];
        assert_eq!(
            bad.check().map_err(|e| e.to_string()),
            Err("input_bounds index 1 out of range 0..1".to_owned())
        );
        let mut bad = s();
        bad.feedback = true;
        bad.stage_costs = true;
        assert_eq!(bad.check(), Err(StructureError::StageCostsWithFeedback));
        assert_eq!(s().check(), Ok(()));
    }
}
