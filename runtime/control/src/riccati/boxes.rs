//! The box rows x̲ ≤ x ≤ x̄, u̲ ≤ v ≤ ū of one stage: slacks and multipliers of the upper
//! and lower rows, their residuals and targets, and the fused passes over them.

use nalgebra::SVector;

/// One box: slack and multiplier of the upper and the lower row, per component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Bounds<const D: usize> {
    pub(super) su: SVector<f64, D>,
    pub(super) sl: SVector<f64, D>,
    pub(super) lu: SVector<f64, D>,
    pub(super) ll: SVector<f64, D>,
}

impl<const D: usize> Bounds<D> {
    pub(super) fn zeros() -> Self {
        Bounds {
            su: SVector::zeros(),
            sl: SVector::zeros(),
            lu: SVector::zeros(),
            ll: SVector::zeros(),
        }
    }

    /// self += α o.
    pub(super) fn axpy(&mut self, alpha: f64, o: &Self) {
        self.su += o.su * alpha;
        self.sl += o.sl * alpha;
        self.lu += o.lu * alpha;
        self.ll += o.ll * alpha;
    }

    /// The box's sᵀλ after a step of α along `d`.
    pub(super) fn gap_along(&self, d: &Self, alpha: f64) -> f64 {
        (self.su + d.su * alpha).dot(&(self.lu + d.lu * alpha))
            + (self.sl + d.sl * alpha).dot(&(self.ll + d.ll * alpha))
    }

    /// The largest step ≤ `cap` along `d` that keeps the slacks and multipliers of the
    /// bounded components (`mask`) ≥ 0.
    pub(super) fn step_bound(&self, d: &Self, mask: &SVector<f64, D>, cap: f64) -> f64 {
        // Branch-free: every ratio is computed and selected (a select, not a jump, per
        // component: the signs of the steps are what a branch predictor cannot learn).
        let ratio = |a: f64, s: f64, ds: f64| {
            let r = -s / ds;
            if ds < 0.0 && r < a { r } else { a }
        };
        let mut a = cap;
        for i in 0..D {
            let mut b = ratio(a, self.su[i], d.su[i]);
            b = ratio(b, self.sl[i], d.sl[i]);
            b = ratio(b, self.lu[i], d.lu[i]);
            b = ratio(b, self.ll[i], d.ll[i]);
            a = if mask[i] > 0.0 { b } else { a };
        }
        a
    }

    /// The box's Δs = −r_i − GΔz and Δλ = (−r_c − λΔs)/s (λΔs + sΔλ = −r_c) for its
    /// residual `r`, targets `rc` and the step `dz` of its bounded components.
    pub(super) fn recovered(
        &self,
        r: &BoxResidual<D>,
        rc: &BoxResidual<D>,
        dz: &SVector<f64, D>,
    ) -> Self {
        let su = -r.upper - dz;
        let sl = -r.lower + dz;
        Bounds {
            lu: safe_div(&(-rc.upper - self.lu.component_mul(&su)), &self.su),
            ll: safe_div(&(-rc.lower - self.ll.component_mul(&sl)), &self.sl),
            su,
            sl,
        }
    }

    /// GᵀW⁻²G of the box: a row with G = ±e_i adds W⁻² = λ/s to the diagonal.
    pub(super) fn w2(&self) -> SVector<f64, D> {
        safe_div(&self.lu, &self.su) + safe_div(&self.ll, &self.sl)
    }

    /// GᵀW⁻²(r_i + W d) of the box for residual `r` and targets `rc`: per row
    /// (λ r_i − r_c)/s, upper minus lower.
    pub(super) fn reduced(&self, r: &BoxResidual<D>, rc: &BoxResidual<D>) -> SVector<f64, D> {
        safe_div(&(self.lu.component_mul(&r.upper) - rc.upper), &self.su)
            - safe_div(&(self.ll.component_mul(&r.lower) - rc.lower), &self.sl)
    }
}

/// Per-component values of one box's upper and lower rows: residuals r_i = Gz + s − b or
/// complementarity targets r_c.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct BoxResidual<const D: usize> {
    pub(super) upper: SVector<f64, D>,
    pub(super) lower: SVector<f64, D>,
}

impl<const D: usize> BoxResidual<D> {
    pub(super) fn zeros() -> Self {
        BoxResidual {
            upper: SVector::zeros(),
            lower: SVector::zeros(),
        }
    }
}

/// a / b componentwise, 0 where b is 0 (unbounded components carry s = λ = 0).
pub(super) fn safe_div<const D: usize>(
    a: &SVector<f64, D>,
    b: &SVector<f64, D>,
) -> SVector<f64, D> {
    a.zip_map(b, |x, y| if y == 0.0 { 0.0 } else { x / y })
}
