//! The terminal set ‖L(x_N − x^T)‖ ≤ ε + σ as a second-order cone: its Jordan algebra and
//! the Nesterov–Todd scaling W (W λ = W⁻¹ s).

use nalgebra::SVector;

/// A point of the second-order cone {(t, v) : ‖v‖ ≤ t}.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Soc<const D: usize> {
    pub(super) t: f64,
    pub(super) v: SVector<f64, D>,
}

impl<const D: usize> Soc<D> {
    pub(super) fn zeros() -> Self {
        Soc {
            t: 0.0,
            v: SVector::zeros(),
        }
    }
    pub(super) fn e() -> Self {
        Soc {
            t: 1.0,
            v: SVector::zeros(),
        }
    }
    pub(super) fn det(&self) -> f64 {
        self.t * self.t - self.v.norm_squared()
    }
    pub(super) fn dot(&self, o: &Self) -> f64 {
        self.t * o.t + self.v.dot(&o.v)
    }
    /// The Jordan product x ∘ y = (xᵀy, x_t y_v + y_t x_v).
    pub(super) fn jordan(&self, o: &Self) -> Self {
        Soc {
            t: self.dot(o),
            v: o.v * self.t + self.v * o.t,
        }
    }
    /// d with self ∘ d = r (self in the interior).
    pub(super) fn jordan_div(&self, r: &Self) -> Self {
        let det = self.det();
        let t = (self.t * r.t - self.v.dot(&r.v)) / det;
        Soc {
            t,
            v: (r.v - self.v * t) / self.t,
        }
    }
    pub(super) fn scaled(&self, a: f64) -> Self {
        Soc {
            t: a * self.t,
            v: self.v * a,
        }
    }
    pub(super) fn axpy(&self, a: f64, o: &Self) -> Self {
        Soc {
            t: self.t + a * o.t,
            v: self.v + o.v * a,
        }
    }
    /// The largest α ≤ `cap` with self + α d in the cone (self in the interior).
    pub(super) fn max_step(&self, d: &Self, cap: f64) -> f64 {
        let a = d.det();
        let b = 2.0 * (self.t * d.t - self.v.dot(&d.v));
        let c = self.det();
        let mut alpha = cap;
        if d.t < 0.0 {
            alpha = alpha.min(-self.t / d.t);
        }
        // Smallest positive root of aα² + bα + c (c > 0).
        let disc = b * b - 4.0 * a * c;
        if a.abs() <= 1e-14 * (b.abs() + c) {
            if b < 0.0 {
                alpha = alpha.min(-c / b);
            }
        } else if disc >= 0.0 {
            let sq = disc.sqrt();
            let q = -0.5 * (b + b.signum() * sq);
            for root in [q / a, c / q] {
                if root > 0.0 && root.is_finite() {
                    alpha = alpha.min(root);
                }
            }
        }
        alpha.max(0.0)
    }
}

/// Nesterov–Todd scaling of the second-order cone: W = η [w₀ w₁ᵀ; w₁ I + w₁w₁ᵀ/(1 + w₀)].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct NtScaling<const D: usize> {
    pub(super) eta: f64,
    pub(super) w0: f64,
    pub(super) w1: SVector<f64, D>,
}

impl<const D: usize> NtScaling<D> {
    pub(super) fn new(s: &Soc<D>, l: &Soc<D>) -> Self {
        let (ds, dl) = (s.det().sqrt(), l.det().sqrt());
        let sb = Soc {
            t: s.t / ds,
            v: s.v / ds,
        };
        let lb = Soc {
            t: l.t / dl,
            v: l.v / dl,
        };
        let gamma = (0.5 * (1.0 + sb.dot(&lb))).sqrt();
        NtScaling {
            eta: (ds / dl).sqrt(),
            w0: (sb.t + lb.t) / (2.0 * gamma),
            w1: (sb.v - lb.v) / (2.0 * gamma),
        }
    }
    pub(super) fn apply(&self, a: &Soc<D>) -> Soc<D> {
        let wa = self.w1.dot(&a.v);
        Soc {
            t: self.eta * (self.w0 * a.t + wa),
            v: (self.w1 * (a.t + wa / (1.0 + self.w0)) + a.v) * self.eta,
        }
    }
    pub(super) fn apply_inv(&self, a: &Soc<D>) -> Soc<D> {
        let wa = self.w1.dot(&a.v);
        Soc {
            t: (self.w0 * a.t - wa) / self.eta,
            v: (self.w1 * (-a.t + wa / (1.0 + self.w0)) + a.v) / self.eta,
        }
    }
}
