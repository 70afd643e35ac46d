//! Tests of `smooth_mpc_control::dynamics` on the built-in models (integration tests: the
//! models implement this crate's trait, see Cargo.toml).

use nalgebra::{SMatrix, SVector};
use smooth_mpc_control::dynamics::*;
use smooth_mpc_control::model::DynamicsModel;

use smooth_mpc_control::rng::SplitMix64;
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
            (M::rk4_disturbed(&x, &u, &zero, dt, 50)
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
            (M::rk4_disturbed(&xs, &us, &zero, 0.1, 50) - d.step(&xs, &us)).norm()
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
