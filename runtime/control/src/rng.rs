//! Seeded random numbers: SplitMix64, the same stream on every platform.

use nalgebra::SVector;

/// SplitMix64 (Steele, Lea, Flood 2014): small, fast, and reproducible from a seed.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// Next raw 64-bit value.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.next_f64(); // (0, 1]
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    /// A uniformly distributed unit vector.
    pub fn unit<const N: usize>(&mut self) -> SVector<f64, N> {
        loop {
            let v = SVector::<f64, N>::from_fn(|_, _| self.normal());
            let n = v.norm();
            if n > 1e-12 {
                return v / n;
            }
        }
    }

    /// A point uniformly distributed in the ball of radius `r`.
    pub fn in_ball<const N: usize>(&mut self, r: f64) -> SVector<f64, N> {
        let radius = r * self.next_f64().powf(1.0 / N as f64);
        self.unit::<N>() * radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ball_samples_stay_inside_and_fill_it() {
        let mut g = SplitMix64::new(1);
        let mut outer = 0;
        for _ in 0..10_000 {
            let v = g.in_ball::<5>(0.2);
            assert!(v.norm() <= 0.2 + 1e-15);
            if v.norm() > 0.2 * 0.5f64.powf(0.2) {
                outer += 1;
            }
        }
        // Half the volume of a 5-ball lies beyond radius 0.5^(1/5) r.
        assert!((4_700..5_300).contains(&outer), "{outer}");
    }

    #[test]
    fn same_seed_same_stream() {
        let (mut a, mut b) = (SplitMix64::new(42), SplitMix64::new(42));
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }
}
