//! Fixed-size dense products of the recursion's per-stage math, in the axpy form: a column
//! of X·M is a sum of X's columns, so the innermost loop runs down a contiguous column
//! (vectorised over its rows) rather than along a dot product, whose strict left-to-right
//! sum cannot be. Each entry is still summed in the order of the inner index, from 0, so
//! the result is the one a dot product gives, bit for bit: no reassociation.
//!
//! The transposed products (Aᵀv, BᵀP B) take the transposed matrix (stored once per solve,
//! `StageT`), for the same reason.

use nalgebra::{ArrayStorage, SMatrix, SVector};

/// X·M (X: R × S, M: S × C).
#[inline(always)]
pub(super) fn mul<const R: usize, const S: usize, const C: usize>(
    x: &SMatrix<f64, R, S>,
    m: &SMatrix<f64, S, C>,
) -> SMatrix<f64, R, C> {
    let mut y = [[0.0; R]; C];
    for (yj, mj) in y.iter_mut().zip(&m.data.0) {
        for (xs, &c) in x.data.0.iter().zip(mj) {
            for (yi, &xi) in yj.iter_mut().zip(xs) {
                *yi += xi * c;
            }
        }
    }
    SMatrix::from_array_storage(ArrayStorage(y))
}

/// X·v (X: R × S).
#[inline(always)]
pub(super) fn mul_vec<const R: usize, const S: usize>(
    x: &SMatrix<f64, R, S>,
    v: &SVector<f64, S>,
) -> SVector<f64, R> {
    mul(x, v)
}

/// X − Y·Yᵀ (X: R × R, Y: R × C), the whole square (the lower triangle is what the
/// recursion reads; a whole column vectorises, a part of one does not), each entry
/// X_ij − Σ_c Y_ic Y_jc in the order of c.
#[inline(always)]
pub(super) fn sub_outer<const R: usize, const C: usize>(
    x: &SMatrix<f64, R, R>,
    y: &SMatrix<f64, R, C>,
) -> SMatrix<f64, R, R> {
    let mut out = x.data.0;
    for (j, oj) in out.iter_mut().enumerate() {
        for yc in &y.data.0 {
            let c = yc[j];
            for (o, &yi) in oj.iter_mut().zip(yc) {
                *o -= yi * c;
            }
        }
    }
    SMatrix::from_array_storage(ArrayStorage(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m<const R: usize, const C: usize>(seed: f64) -> SMatrix<f64, R, C> {
        SMatrix::from_fn(|i, j| ((i * 7 + j * 3) as f64 * seed).sin())
    }

    /// The axpy form gives the dot products' sums bit for bit.
    #[test]
    fn the_axpy_products_are_the_dot_products() {
        let (x, y) = (m::<5, 5>(1.3), m::<5, 3>(0.7));
        let p = mul(&x.transpose(), &y);
        for i in 0..5 {
            for j in 0..3 {
                let mut s = 0.0;
                for r in 0..5 {
                    s += x[(r, i)] * y[(r, j)];
                }
                assert_eq!(p[(i, j)].to_bits(), s.to_bits(), "({i}, {j})");
            }
        }
        let v = SVector::<f64, 3>::new(0.3, -1.1, 2.0);
        assert_eq!(mul_vec(&y, &v), y * v);
        let d = sub_outer(&x, &y);
        for j in 0..5 {
            for i in 0..5 {
                let mut s = x[(i, j)];
                for c in 0..3 {
                    s -= y[(i, c)] * y[(j, c)];
                }
                assert_eq!(d[(i, j)].to_bits(), s.to_bits(), "({i}, {j})");
            }
        }
    }
}
