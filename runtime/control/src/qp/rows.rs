//! General linear constraint blocks of the OCP description: rows `c·x_k + d·u_k ≤ b` of
//! one stage, hard, or soft with a slack ξ ≥ 0 of cost `l1·ξ + l2·ξ²` (acados' `C, D, ug`
//! with `zu, Zu`): a workspace plane, a linearised obstacle, an output bound.
//!
//! The pattern (which stage, how many rows, hard or soft) is the structure's
//! ([`super::LinearBlock`], in [`super::Ocp2Structure::linear`]); the values are the data's
//! ([`LinearRow`], in [`super::Ocp2Data::linear`], block after block, row after row), and
//! change from solve to solve. Both solvers read the same rows: the Riccati solver adds
//! each row's `gᵀ W g` to its stage's Hessian (a soft row's slack eliminated row by row),
//! the Clarabel layout writes them as nonnegative-cone rows with ξ as variables after σ.

use nalgebra::SVector;

/// The values of one row `c·x + d·u ≤ upper` (soft: `c·x + d·u − ξ ≤ upper`, ξ ≥ 0, cost
/// `l1·ξ + l2·ξ²`; the weights are read only where the block is soft).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearRow<const NX: usize, const NU: usize> {
    /// The row's state coefficients.
    pub c: SVector<f64, NX>,
    /// The row's input coefficients (ignored at stage N).
    pub d: SVector<f64, NU>,
    /// Its upper bound.
    pub upper: f64,
    /// The slack's linear weight (an exact penalty where it exceeds the row's multiplier).
    pub l1: f64,
    /// The slack's quadratic weight.
    pub l2: f64,
}

impl<const NX: usize, const NU: usize> LinearRow<NX, NU> {
    /// The row 0 ≤ 0 (what [`super::Ocp2Data::new`] fills a structure's rows with).
    #[must_use]
    pub fn zero() -> Self {
        LinearRow {
            c: SVector::zeros(),
            d: SVector::zeros(),
            upper: 0.0,
            l1: 0.0,
            l2: 0.0,
        }
    }

    /// `c·x + d·u`.
    #[must_use]
    #[inline(always)]
    pub fn value(&self, x: &SVector<f64, NX>, u: Option<&SVector<f64, NU>>) -> f64 {
        self.c.dot(x) + u.map_or(0.0, |u| self.d.dot(u))
    }
}
