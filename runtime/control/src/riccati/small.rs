//! Fixed-size matrix products of the stage recursions, on nalgebra's column-major arrays
//! directly: C[:, j] = Σ_k A[:, k] B[k, j], each column a run of whole-column multiply-adds
//! in the order of k. That is nalgebra's own order (its `gemv` starts a column with
//! A[:, 0] B[0, j] and adds the others in turn), so the products are the same bits; but
//! nalgebra's generic `gemm` walks strides and checks shapes at run time, and at these
//! sizes (5 × 5, 5 × 3) it is not inlined into the stage loops: the loops here have only
//! const bounds, which unroll and vectorise in place.

use nalgebra::{ArrayStorage, SMatrix, SVector};

/// A·B.
#[inline(always)]
pub(super) fn mul<const R: usize, const K: usize, const C: usize>(
    a: &SMatrix<f64, R, K>,
    b: &SMatrix<f64, K, C>,
) -> SMatrix<f64, R, C> {
    let mut out = [[0.0; R]; C];
    for (o, bj) in out.iter_mut().zip(&b.data.0) {
        *o = column(&a.data.0, bj);
    }
    SMatrix::from_array_storage(ArrayStorage(out))
}

/// A·x.
#[inline(always)]
pub(super) fn mul_vec<const R: usize, const K: usize>(
    a: &SMatrix<f64, R, K>,
    x: &SVector<f64, K>,
) -> SVector<f64, R> {
    SVector::from_array_storage(ArrayStorage([column(&a.data.0, &x.data.0[0])]))
}

/// The running ∞-norm of a sequence of vectors, entry by entry: `big` holds the largest
/// |v_i| of each entry i so far (a NaN is not a maximum), without the chain of one scalar
/// maximum through every entry of every stage (and `amax`'s NaN branches on it); its
/// [`max_of`] is the sequence's ∞-norm, the same value as folding `amax` with `f64::max`.
#[inline(always)]
pub(super) fn max_abs_into<const D: usize>(big: &mut [f64; D], v: &SVector<f64, D>) {
    for (b, &x) in big.iter_mut().zip(&v.data.0[0]) {
        let a = x.abs();
        if a > *b {
            *b = a;
        }
    }
}

/// The largest entry of `big` (0 for none), as [`max_abs_into`] reads it.
#[inline(always)]
pub(super) fn max_of<const D: usize>(big: &[f64; D]) -> f64 {
    big.iter().fold(0.0, |m: f64, &x| if x > m { x } else { m })
}

/// Σ_k a_k x_k of the columns a_k, in the order of k (0 without columns).
#[inline(always)]
fn column<const R: usize, const K: usize>(a: &[[f64; R]; K], x: &[f64; K]) -> [f64; R] {
    let mut o = [0.0; R];
    let mut terms = a.iter().zip(x);
    if let Some((a0, &x0)) = terms.next() {
        for (oi, &ai) in o.iter_mut().zip(a0) {
            *oi = ai * x0;
        }
    }
    for (ak, &xk) in terms {
        for (oi, &ai) in o.iter_mut().zip(ak) {
            *oi += ai * xk;
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m<const R: usize, const C: usize>(seed: f64) -> SMatrix<f64, R, C> {
        SMatrix::from_fn(|i, j| {
            (seed * (1.0 + i as f64) + 0.37 * j as f64).sin()
                * 1e3_f64.powf((i + j) as f64 / 7.0 - 0.5)
        })
    }

    /// The same bits as nalgebra's products, square, wide, tall, and with one column.
    #[test]
    fn the_products_are_nalgebras_bit_for_bit() {
        fn same<const R: usize, const C: usize>(x: SMatrix<f64, R, C>, y: SMatrix<f64, R, C>) {
            for (a, b) in x.iter().zip(y.iter()) {
                assert_eq!(a.to_bits(), b.to_bits(), "{x} vs {y}");
            }
        }
        let (a5, b53, c35) = (m::<5, 5>(1.1), m::<5, 3>(2.3), m::<3, 5>(0.7));
        same(mul(&a5, &m::<5, 5>(4.1)), a5 * m::<5, 5>(4.1));
        same(mul(&a5, &b53), a5 * b53);
        same(mul(&c35, &b53), c35 * b53);
        same(mul(&b53, &c35), b53 * c35);
        let (x5, x3) = (m::<5, 1>(3.3), m::<3, 1>(5.9));
        same(mul_vec(&a5, &x5), a5 * x5);
        same(mul_vec(&b53, &x3), b53 * x3);
        same(mul_vec(&c35, &x5), c35 * x5);
    }

    /// The entry-by-entry running maximum is the sequence's ∞-norm as `amax` folded with
    /// `f64::max` gives it, with negative, zero and one-sided entries.
    #[test]
    fn the_running_maximum_is_the_infinity_norm() {
        let vs: Vec<SVector<f64, 3>> = (0..7)
            .map(|k| m::<3, 1>(0.3 + k as f64) * if k % 3 == 0 { -1.0 } else { 1.0 })
            .collect();
        for len in 0..=vs.len() {
            let mut big = [0.0; 3];
            for v in &vs[..len] {
                max_abs_into(&mut big, v);
            }
            let want = vs[..len].iter().fold(0.0_f64, |m, v| m.max(v.amax()));
            assert_eq!(max_of(&big).to_bits(), want.to_bits(), "{len} vectors");
        }
    }
}
