//! Interval arithmetic with outward rounding: the soundness of the certified bounds.
//!
//! Every operation returns an interval that contains the exact real result for all
//! arguments in the input intervals. Rust has no directed rounding, so each floating
//! result is widened outwards: by one ulp for the IEEE-exact-rounded operations
//! (`+ - * /`, `sqrt`), and by [`LIBM_ULPS`] ulps for library functions (`sin`, `exp`, ...),
//! whose error on the platforms we build for is below one ulp. A domain violation (a
//! division by an interval that contains 0, `log` of a non-positive number, ...) yields
//! the whole real line, so a bound built from it is infinite, never wrong.

use crate::ir::{Arith, Op};
use std::f64::consts::{FRAC_PI_2, PI};

/// Widening applied to library-function results, in ulps.
pub const LIBM_ULPS: u32 = 2;

/// A closed interval `[lo, hi]`; `lo = -inf, hi = inf` is "any real".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Interval {
    /// `[lo, hi]`.
    pub const fn new(lo: f64, hi: f64) -> Self {
        Interval { lo, hi }
    }

    /// The whole real line.
    pub const ENTIRE: Interval = Interval::new(f64::NEG_INFINITY, f64::INFINITY);

    /// Largest absolute value in the interval.
    pub fn mag(self) -> f64 {
        self.lo.abs().max(self.hi.abs())
    }

    /// Whether `x` lies in the interval.
    pub fn contains(self, x: f64) -> bool {
        self.lo <= x && x <= self.hi
    }

    fn widen(lo: f64, hi: f64, ulps: u32) -> Interval {
        if lo.is_nan() || hi.is_nan() {
            return Interval::ENTIRE;
        }
        let (mut l, mut h) = (lo, hi);
        for _ in 0..ulps {
            l = l.next_down();
            h = h.next_up();
        }
        Interval::new(l, h)
    }

    fn exact(lo: f64, hi: f64) -> Interval {
        Interval::widen(lo, hi, 1)
    }

    fn libm(lo: f64, hi: f64) -> Interval {
        Interval::widen(lo, hi, LIBM_ULPS)
    }

    fn mul(a: Interval, b: Interval) -> Interval {
        let p = [a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi];
        if p.iter().any(|x| x.is_nan()) {
            return Interval::ENTIRE;
        }
        let lo = p.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Interval::exact(lo, hi)
    }

    fn inv(a: Interval) -> Interval {
        if a.contains(0.0) {
            return Interval::ENTIRE;
        }
        Interval::exact(1.0 / a.hi, 1.0 / a.lo)
    }

    fn sq(a: Interval) -> Interval {
        let (l2, h2) = (a.lo * a.lo, a.hi * a.hi);
        if a.contains(0.0) {
            Interval::exact(0.0, l2.max(h2)).clamp_below(0.0)
        } else {
            Interval::exact(l2.min(h2), l2.max(h2)).clamp_below(0.0)
        }
    }

    /// Width below `w` (false for NaN ends, so a broken interval is treated as wide).
    fn narrower_than(self, w: f64) -> bool {
        self.hi - self.lo < w
    }

    fn clamp_below(self, min: f64) -> Interval {
        Interval::new(self.lo.max(min), self.hi.max(min))
    }

    fn clamp(self, min: f64, max: f64) -> Interval {
        Interval::new(self.lo.clamp(min, max), self.hi.clamp(min, max))
    }

    /// Whether some `offset + k * period` (integer k) lies in `[lo, hi]`, erring
    /// towards "yes" by a relative margin so rounding cannot hide an extremum.
    fn hits(self, offset: f64, period: f64) -> bool {
        let margin = 1e-9 * (1.0 + self.mag());
        let k = ((self.lo - margin - offset) / period).ceil();
        offset + k * period <= self.hi + margin
    }

    fn sin(a: Interval) -> Interval {
        if !a.narrower_than(2.0 * PI) {
            return Interval::new(-1.0, 1.0);
        }
        let (s1, s2) = (a.lo.sin(), a.hi.sin());
        let hi = if a.hits(FRAC_PI_2, 2.0 * PI) {
            1.0
        } else {
            s1.max(s2)
        };
        let lo = if a.hits(-FRAC_PI_2, 2.0 * PI) {
            -1.0
        } else {
            s1.min(s2)
        };
        Interval::libm(lo, hi).clamp(-1.0, 1.0)
    }

    fn cos(a: Interval) -> Interval {
        if !a.narrower_than(2.0 * PI) {
            return Interval::new(-1.0, 1.0);
        }
        let (c1, c2) = (a.lo.cos(), a.hi.cos());
        let hi = if a.hits(0.0, 2.0 * PI) {
            1.0
        } else {
            c1.max(c2)
        };
        let lo = if a.hits(PI, 2.0 * PI) {
            -1.0
        } else {
            c1.min(c2)
        };
        Interval::libm(lo, hi).clamp(-1.0, 1.0)
    }

    fn increasing(a: Interval, f: fn(f64) -> f64) -> Interval {
        Interval::libm(f(a.lo), f(a.hi))
    }

    fn powi(a: Interval, n: i32) -> Interval {
        if n == 0 {
            return Interval::new(1.0, 1.0);
        }
        if n < 0 {
            return Interval::inv(Interval::powi(a, -n));
        }
        let (l, h) = (a.lo.powi(n), a.hi.powi(n));
        // powi is a sequence of roundings: widen by one ulp per multiplication.
        let ulps = 2 * (32 - (n as u32).leading_zeros());
        if n % 2 == 1 {
            Interval::widen(l, h, ulps)
        } else if a.contains(0.0) {
            Interval::widen(0.0, l.max(h), ulps).clamp_below(0.0)
        } else {
            Interval::widen(l.min(h), l.max(h), ulps).clamp_below(0.0)
        }
    }

    fn pow(a: Interval, b: Interval) -> Interval {
        if b.lo == b.hi && b.lo.fract() == 0.0 && b.lo.abs() <= 64.0 {
            return Interval::powi(a, b.lo as i32);
        }
        if a.lo <= 0.0 {
            return Interval::ENTIRE;
        }
        // a^b = exp(b log a) for a > 0.
        let l = Interval::increasing(a, f64::ln);
        Interval::increasing(Interval::mul(b, l), f64::exp)
    }
}

impl crate::ir::Finite for Interval {
    fn finite(&self) -> bool {
        self.lo.is_finite() && self.hi.is_finite()
    }
}

impl Arith for Interval {
    fn from_f64(v: f64) -> Self {
        Interval::new(v, v)
    }

    fn apply(op: Op, a: Interval, b: Interval) -> Interval {
        match op {
            Op::Assign => a,
            Op::Add => Interval::exact(a.lo + b.lo, a.hi + b.hi),
            Op::Sub => Interval::exact(a.lo - b.hi, a.hi - b.lo),
            Op::Mul => Interval::mul(a, b),
            Op::Div => Interval::mul(a, Interval::inv(b)),
            Op::Inv => Interval::inv(a),
            Op::Neg => Interval::new(-a.hi, -a.lo),
            Op::Sq => Interval::sq(a),
            Op::Twice => Interval::new(2.0 * a.lo, 2.0 * a.hi),
            Op::Sqrt if a.lo >= 0.0 => Interval::exact(a.lo.sqrt(), a.hi.sqrt()).clamp_below(0.0),
            Op::Sin => Interval::sin(a),
            Op::Cos => Interval::cos(a),
            Op::Tan => {
                let poles = Interval::new(a.lo, a.hi).hits(FRAC_PI_2, PI);
                if poles || !a.narrower_than(PI) {
                    Interval::ENTIRE
                } else {
                    Interval::increasing(a, f64::tan)
                }
            }
            Op::Asin if a.lo >= -1.0 && a.hi <= 1.0 => {
                Interval::increasing(a, f64::asin).clamp(-FRAC_PI_2.next_up(), FRAC_PI_2.next_up())
            }
            Op::Acos if a.lo >= -1.0 && a.hi <= 1.0 => Interval::libm(a.hi.acos(), a.lo.acos()),
            Op::Atan => Interval::increasing(a, f64::atan),
            Op::Exp => Interval::increasing(a, f64::exp).clamp_below(0.0),
            Op::Log if a.lo > 0.0 => Interval::increasing(a, f64::ln),
            Op::Pow | Op::Constpow => Interval::pow(a, b),
            Op::Fabs => {
                if a.contains(0.0) {
                    Interval::new(0.0, a.mag())
                } else {
                    Interval::new(a.lo.abs().min(a.hi.abs()), a.mag())
                }
            }
            Op::Sinh => Interval::increasing(a, f64::sinh),
            Op::Cosh => {
                let m = a.mag().cosh();
                let lo = if a.contains(0.0) {
                    1.0
                } else {
                    a.lo.abs().min(a.hi.abs()).cosh()
                };
                Interval::libm(lo, m).clamp_below(1.0)
            }
            Op::Tanh => Interval::increasing(a, f64::tanh).clamp(-1.0, 1.0),
            Op::Fmin => Interval::new(a.lo.min(b.lo), a.hi.min(b.hi)),
            Op::Fmax => Interval::new(a.lo.max(b.lo), a.hi.max(b.hi)),
            Op::Sqrt | Op::Asin | Op::Acos | Op::Log => Interval::ENTIRE,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const UNARY: [Op; 15] = [
        Op::Sin,
        Op::Cos,
        Op::Tan,
        Op::Exp,
        Op::Sq,
        Op::Atan,
        Op::Sinh,
        Op::Cosh,
        Op::Tanh,
        Op::Fabs,
        Op::Neg,
        Op::Twice,
        Op::Sqrt,
        Op::Log,
        Op::Inv,
    ];

    #[test]
    fn every_op_encloses_its_point_values() {
        let mut g = crate::bounds::SplitMix64(7);
        for _ in 0..20_000 {
            let c = 8.0 * g.next_f64() - 4.0;
            let w = 3.0 * g.next_f64() * g.next_f64();
            let a = Interval::new(c - w, c + w);
            let b = Interval::new(c * 0.5 - 0.1, c * 0.5 + 0.7);
            for t in [0.0, 0.25, 0.5, 0.9, 1.0] {
                let x = (a.lo + t * (a.hi - a.lo)).clamp(a.lo, a.hi);
                let y = (b.lo + (1.0 - t) * (b.hi - b.lo)).clamp(b.lo, b.hi);
                for op in UNARY {
                    let v = f64::apply(op, x, 0.0);
                    if v.is_finite() {
                        let r = Interval::apply(op, a, a);
                        assert!(r.contains(v), "{op:?} {a:?} at {x}: {v} not in {r:?}");
                    }
                }
                for op in [
                    Op::Add,
                    Op::Sub,
                    Op::Mul,
                    Op::Div,
                    Op::Fmin,
                    Op::Fmax,
                    Op::Pow,
                ] {
                    let v = f64::apply(op, x, y);
                    if v.is_finite() {
                        let r = Interval::apply(op, a, b);
                        assert!(
                            r.contains(v),
                            "{op:?} {a:?} {b:?} at {x},{y}: {v} not in {r:?}"
                        );
                    }
                }
                for n in [-3.0, -2.0, 2.0, 3.0, 4.0, 0.5] {
                    let v = x.powf(n);
                    if v.is_finite() {
                        let r = Interval::apply(Op::Constpow, a, Interval::new(n, n));
                        assert!(r.contains(v), "x^{n} {a:?} at {x}: {v} not in {r:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn trig_ranges_are_tight_and_catch_extrema() {
        let r = Interval::apply(Op::Sin, Interval::new(0.0, PI), Interval::ENTIRE);
        assert!(r.hi >= 1.0 && r.lo <= 0.0 && r.lo > -1e-15);
        let r = Interval::apply(Op::Cos, Interval::new(FRAC_PI_2, PI), Interval::ENTIRE);
        assert!(r.lo == -1.0 && r.hi < 1e-15);
        assert_eq!(
            Interval::apply(Op::Div, Interval::new(1.0, 2.0), Interval::new(-1.0, 1.0)),
            Interval::ENTIRE
        );
        assert_eq!(
            Interval::apply(Op::Log, Interval::new(-1.0, 2.0), Interval::ENTIRE),
            Interval::ENTIRE
        );
    }
}
