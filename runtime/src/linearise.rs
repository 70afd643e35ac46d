//! Discrete linearisation (Eq. 5, 13–14): at (x̄, ū), A = ∂f/∂x, B = ∂f/∂u and the affine
//! term c = f(x̄, ū) − A x̄ − B ū of the generated model, discretised over δ by zero-order
//! hold: x⁺ = A_d x + B_d u + c_d with A_d = e^{Aδ}, B_d = Γ B, c_d = Γ c,
//! Γ = ∫₀^δ e^{As} ds — the blocks of the exponential of the augmented matrix
//! [[A, B, c], [0, 0, 0]]·δ. Computed by scaling and squaring on static matrices
//! (no allocation): a degree-[`TAYLOR_DEGREE`] Taylor series at δ/2^s with ‖A‖δ/2^s ≤ ½,
//! then Φ₂ₕ = Φₕ², Γ₂ₕ = Γₕ + ΦₕΓₕ.

use nalgebra::{SMatrix, SVector};
use smooth_mpc_generated::DynamicsModel;

/// Terms of the Taylor series at the scaled step.
pub const TAYLOR_DEGREE: usize = 12;

/// A discrete affine model x⁺ = a x + b u + c.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discrete<const NX: usize, const NU: usize> {
    /// A_d.
    pub a: SMatrix<f64, NX, NX>,
    /// B_d.
    pub b: SMatrix<f64, NX, NU>,
    /// c_d.
    pub c: SVector<f64, NX>,
}

impl<const NX: usize, const NU: usize> Discrete<NX, NU> {
    /// The successor of (x, u).
    pub fn step(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
        self.a * x + self.b * u + self.c
    }
}

/// (Φ, Γ) = (e^{Aδ}, ∫₀^δ e^{As} ds).
pub fn phi_gamma<const NX: usize>(
    a: &SMatrix<f64, NX, NX>,
    dt: f64,
) -> (SMatrix<f64, NX, NX>, SMatrix<f64, NX, NX>) {
    let norm = a.abs().row_sum().max() * dt.abs(); // ∞-norm of Aδ
    let mut s = 0u32;
    while norm / f64::from(1u32 << s.min(30)) > 0.5 && s < 60 {
        s += 1;
    }
    let h = dt / 2f64.powi(s as i32);
    let ah = a * h;
    // Φ = Σ (Ah)^k / k!, Γ = h Σ (Ah)^k / (k+1)!.
    let mut term = SMatrix::<f64, NX, NX>::identity();
    let mut phi = term;
    let mut gamma = term * h;
    for k in 1..=TAYLOR_DEGREE {
        term = term * ah / k as f64;
        phi += term;
        gamma += term * (h / (k + 1) as f64);
    }
    for _ in 0..s {
        gamma += phi * gamma;
        phi = phi * phi;
    }
    (phi, gamma)
}

/// The ZOH discretisation of the linearisation of `M` at (x̄, ū) over `dt`.
pub fn discretise<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    dt: f64,
) -> Discrete<NX, NU> {
    let (a, b) = (M::jac_x(x, u), M::jac_u(x, u));
    let c = M::f(x, u) - a * x - b * u;
    let (phi, gamma) = phi_gamma(&a, dt);
    Discrete {
        a: phi,
        b: gamma * b,
        c: gamma * c,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::integrate;
    use crate::rng::SplitMix64;
    use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};
    use smooth_mpc_generated::ur5_locked::{self as ur5, Model as Ur5};

    #[test]
    fn exponential_of_a_rotation_generator() {
        let w = 2.0;
        let a = SMatrix::<f64, 2, 2>::new(0.0, -w, w, 0.0);
        let (phi, gamma) = phi_gamma(&a, 0.7);
        let (c, s) = ((w * 0.7).cos(), (w * 0.7).sin());
        assert!((phi - SMatrix::<f64, 2, 2>::new(c, -s, s, c)).norm() < 1e-14);
        // Γ = A⁻¹(Φ − I) for invertible A.
        let expect = a.try_inverse().expect("invertible") * (phi - SMatrix::identity());
        assert!((gamma - expect).norm() < 1e-14, "{gamma} vs {expect}");
    }

    /// The linear model reproduces the RK4 step to second order: halving the step or the
    /// distance from the linearisation point divides the mismatch by about four.
    fn second_order<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        seed: u64,
    ) {
        let mut g = SplitMix64::new(seed);
        let lo = SVector::<f64, NX>::from(M::STATE_MIN);
        let hi = SVector::<f64, NX>::from(M::STATE_MAX);
        let (ulo, uhi) = (
            SVector::<f64, NU>::from(M::INPUT_MIN),
            SVector::<f64, NU>::from(M::INPUT_MAX),
        );
        for _ in 0..50 {
            let x = lo + (hi - lo).map(|w| w * (0.25 + 0.5 * g.next_f64()));
            let u = ulo + (uhi - ulo).map(|w| w * (0.25 + 0.5 * g.next_f64()));
            let dx = g.unit::<NX>() * 0.05;
            let du = g.unit::<NU>() * 0.02;
            let zero = SVector::zeros();
            // Step-size order at the linearisation point: O(δ²).
            let mismatch = |dt: f64| {
                (integrate::<M, NX, NU, NPOS>(&x, &u, &zero, dt, 50)
                    - discretise::<M, NX, NU, NPOS>(&x, &u, dt).step(&x, &u))
                .norm()
            };
            let (m1, m2) = (mismatch(0.1), mismatch(0.05));
            if m1 > 1e-12 {
                assert!(
                    m1 / m2 > 3.5,
                    "{}: mismatch ratio {} for halved step",
                    M::NAME,
                    m1 / m2
                );
            }
            // Perturbation order at a fixed step: the extra mismatch is O(|d|²) + O(δ²|d|).
            let d = discretise::<M, NX, NU, NPOS>(&x, &u, 0.1);
            let off = |s: f64| {
                let (xs, us) = (x + dx * s, u + du * s);
                (integrate::<M, NX, NU, NPOS>(&xs, &us, &zero, 0.1, 50) - d.step(&xs, &us)).norm()
            };
            let bound = M::BOUNDS.eta_r.certified;
            // ‖mismatch‖ ≤ ½ η_R δ (‖d‖ + δ‖ẋ‖)² e^{l1 δ}-style: check against a generous multiple.
            let scale = 0.1 * (dx.norm() + du.norm() + 0.1 * M::f(&x, &u).norm()).powi(2);
            assert!(
                off(1.0) <= bound * scale * 2.0 + 1e-12,
                "{}: {} > {}",
                M::NAME,
                off(1.0),
                bound * scale * 2.0
            );
        }
    }

    #[test]
    fn zoh_matches_the_rk4_step_to_second_order_three_link() {
        second_order::<Arm, { arm::NX }, { arm::NU }, { arm::NPOS }>(1);
    }

    #[test]
    fn zoh_matches_the_rk4_step_to_second_order_ur5() {
        second_order::<Ur5, { ur5::NX }, { ur5::NU }, { ur5::NPOS }>(2);
    }
}
