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

    /// The two rows of `lo ≤ x[i] ≤ hi` (`x[i] ≤ hi`, then `−x[i] ≤ −lo`): a state box as
    /// a block of general rows ([`super::LinearBlock::bounds`]), hard, or soft with
    /// [`LinearRow::weighted`]. An infinite side is the row 0 ≤ 0.
    #[must_use]
    pub fn state_bounds(i: usize, lo: f64, hi: f64) -> [Self; 2] {
        let mut e = SVector::zeros();
        e[i] = 1.0;
        Self::bounds_of(e, SVector::zeros(), lo, hi)
    }

    /// The two rows of `lo ≤ u[i] ≤ hi`, as [`LinearRow::state_bounds`].
    #[must_use]
    pub fn input_bounds(i: usize, lo: f64, hi: f64) -> [Self; 2] {
        let mut e = SVector::zeros();
        e[i] = 1.0;
        Self::bounds_of(SVector::zeros(), e, lo, hi)
    }

    fn bounds_of(c: SVector<f64, NX>, d: SVector<f64, NU>, lo: f64, hi: f64) -> [Self; 2] {
        let side = |sign: f64, bound: f64| {
            if bound.is_finite() {
                LinearRow {
                    c: c * sign,
                    d: d * sign,
                    upper: sign * bound,
                    l1: 0.0,
                    l2: 0.0,
                }
            } else {
                LinearRow::zero()
            }
        };
        [side(1.0, hi), side(-1.0, lo)]
    }

    /// The row with the slack weights `l1` (linear: an exact penalty where it exceeds the
    /// row's multiplier) and `l2` (quadratic), read where its block is soft.
    #[must_use]
    pub fn weighted(self, l1: f64, l2: f64) -> Self {
        LinearRow { l1, l2, ..self }
    }

    /// `c·x + d·u`.
    #[must_use]
    #[inline(always)]
    pub fn value(&self, x: &SVector<f64, NX>, u: Option<&SVector<f64, NU>>) -> f64 {
        self.c.dot(x) + u.map_or(0.0, |u| self.d.dot(u))
    }
}
