//! Shared helpers of smooth-mpc's integration tests.

use nalgebra::{SMatrix, SVector};

/// SplitMix64: the seeded generator of every randomized test (same stream everywhere).
pub struct Rng(pub u64);

impl Rng {
    /// Next value in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A uniform point of the box `[lo, hi]`.
    pub fn in_box<const N: usize>(&mut self, lo: &[f64; N], hi: &[f64; N]) -> SVector<f64, N> {
        SVector::<f64, N>::from_fn(|i, _| lo[i] + self.next_f64() * (hi[i] - lo[i]))
    }
}

/// Asserts `|actual - expected| <= abs + rel * |expected|` entrywise, naming the entry.
///
/// # Panics
/// When any entry is outside the tolerance (this is a test helper).
pub fn assert_close<const R: usize, const C: usize>(
    actual: &SMatrix<f64, R, C>,
    expected: &SMatrix<f64, R, C>,
    rel: f64,
    abs: f64,
    what: &str,
) {
    for c in 0..C {
        for r in 0..R {
            let (a, e) = (actual[(r, c)], expected[(r, c)]);
            assert!(
                (a - e).abs() <= abs + rel * e.abs(),
                "{what}: entry ({r}, {c}) = {a}, expected {e} (rel {rel}, abs {abs})"
            );
        }
    }
}

/// Spectral norm (largest singular value).
pub fn spectral<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> f64 {
    let d = nalgebra::DMatrix::from_fn(R, C, |r, c| m[(r, c)]);
    d.singular_values().max()
}
