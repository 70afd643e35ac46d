//! Tests of `smooth_mpc_control::tube` on the built-in models (integration tests: the
//! models implement this crate's trait, see Cargo.toml).

use nalgebra::{SMatrix, SVector};
use smooth_mpc_control::dynamics::discretise;
use smooth_mpc_control::tube::*;
use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};

#[test]
fn controllable_double_integrator_is_stabilised() {
    let dt = 0.1;
    let a = SMatrix::<f64, 2, 2>::new(1.0, dt, 0.0, 1.0);
    let b = SMatrix::<f64, 2, 1>::new(0.5 * dt * dt, dt);
    let q = SMatrix::<f64, 2, 2>::identity();
    let r = SMatrix::<f64, 1, 1>::new(0.1);
    let settings = LqrSettings {
        redundancy_weight: 0.0,
        ..LqrSettings::default()
    };
    let l = lqr(&a, &b, &q, &r, &settings);
    assert!(l.converged && l.rank == 2);
    assert!(l.closed_loop_radius < 1.0);
    // P solves the DARE: P = Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA.
    let s = r + b.transpose() * l.p * b;
    let res = q + a.transpose() * l.p * a
        - a.transpose() * l.p * b * s.try_inverse().expect("spd") * b.transpose() * l.p * a
        - l.p;
    assert!(
        res.norm() < 1e-9 * l.p.norm(),
        "DARE residual {}",
        res.norm()
    );
}

#[test]
fn the_arm_has_two_uncontrollable_directions_handled_explicitly() {
    let x = SVector::<f64, 5>::from(arm::INITIAL_STATE);
    let u = SVector::<f64, 3>::zeros();
    let d = discretise::<Arm, 5, 3, 2>(&x, &u, arm::SAMPLE_PERIOD);
    let q = SMatrix::<f64, 5, 5>::from_diagonal(&SVector::from(
        arm::STATE_WEIGHTS.map(|w| w.unwrap_or(0.0)),
    ));
    let r = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from(
        arm::INPUT_WEIGHTS.map(|w| w.unwrap_or(0.0)),
    ));
    let settings = LqrSettings {
        complement_first: vec![0, 1],
        ..LqrSettings::default()
    };
    let l = lqr(&d.a, &d.b, &q, &r, &settings);
    assert_eq!(
        l.rank, 3,
        "controllable subspace = range(B): the joint motions"
    );
    assert!(
        (l.uncontrollable_radius - 1.0).abs() < 1e-9,
        "the consistency defect is neutral: {}",
        l.uncontrollable_radius
    );
    assert!(l.converged);
    // With the redundancy weight the closed loop is strictly stable on 𝒞 …
    assert!(l.closed_loop_radius < 1.0, "{}", l.closed_loop_radius);
    // … and K ignores the consistency defect ξ = p − FK(θ): a pure endpoint offset.
    let xi = SVector::<f64, 5>::new(0.3, -0.2, 0.0, 0.0, 0.0);
    assert!(
        (l.k * xi).norm() < 1e-12,
        "K reacts to the uncorrectable defect: {}",
        l.k * xi
    );
    // A joint error (with its endpoint motion) decays under A + BK.
    let e0 = d.b * SVector::<f64, 3>::new(0.3, -0.2, 0.1);
    let mut e = e0;
    for _ in 0..200 {
        e = (d.a + d.b * l.k) * e;
    }
    assert!(
        e.norm() < 1e-2 * e0.norm(),
        "{} -> {} (radius {})",
        e0.norm(),
        e.norm(),
        l.closed_loop_radius
    );
    // Without the redundancy weight, self-motion is neutral: |λ| = 1 on 𝒞.
    let bare = lqr(
        &d.a,
        &d.b,
        &q,
        &r,
        &LqrSettings {
            redundancy_weight: 0.0,
            ..settings
        },
    );
    assert!(
        (bare.closed_loop_radius - 1.0).abs() < 1e-6,
        "{}",
        bare.closed_loop_radius
    );
}

fn arm_design() -> (TubeDesign<5, 3>, SMatrix<f64, 5, 5>, TubeSpec) {
    let x = SVector::<f64, 5>::from(arm::INITIAL_STATE);
    let (_, a, b) = smooth_mpc_control::dynamics::rk4_with_jacobians::<Arm, 5, 3, 2>(
        &x,
        &SVector::zeros(),
        arm::SAMPLE_PERIOD,
        4,
    );
    let spec = TubeSpec {
        m: 4,
        n: 30,
        dt: arm::SAMPLE_PERIOD,
        eta: arm::DISTURBANCE_BOUND,
        initial_cone: false,
    };
    let d = design::<Arm, 5, 3, 2>(&a, &b, &spec);
    let phi = a + b * d.lqr.k;
    (d, phi, spec)
}

#[test]
fn stage_radii_bound_the_linear_error_and_an_adversary_attains_them() {
    let (d, phi, spec) = arm_design();
    let e0 = d.initial_error(d.r_m);
    let mut rng = smooth_mpc_control::rng::SplitMix64::new(7);
    let mut ball = |r: f64| rng.in_ball::<5>(r);
    // Random errors and disturbances inside their balls stay inside the radii.
    for _ in 0..200 {
        let mut e = ball(e0);
        for j in 0..=spec.n {
            let (rx, ru) = d.radii(j, e0);
            let u = d.lqr.k * e;
            for i in 0..5 {
                assert!(e[i].abs() <= rx[i] * (1.0 + 1e-12), "stage {j} state {i}");
            }
            for c in 0..3 {
                assert!(u[c].abs() <= ru[c] * (1.0 + 1e-12), "stage {j} input {c}");
            }
            e = phi * e + ball(d.w_bar);
        }
    }
    // The bound is tight: aligning e₀ and every w with the row attains it (state 2, θ1).
    let (j, i) = (12, 2);
    let row = |p: SMatrix<f64, 5, 5>| p.row(i).transpose();
    let mut powers = vec![SMatrix::<f64, 5, 5>::identity()];
    for _ in 0..j {
        powers.push(phi * powers.last().expect("nonempty"));
    }
    let align = |p: SMatrix<f64, 5, 5>, r: f64| row(p) * (r / row(p).norm());
    let mut e = align(powers[j], e0);
    for l in 0..j {
        e = phi * e + align(powers[j - 1 - l], d.w_bar);
    }
    let (rx, _) = d.radii(j, e0);
    assert!(
        (e[i] - rx[i]).abs() <= 1e-9 * rx[i],
        "adversary {} vs radius {}",
        e[i],
        rx[i]
    );
}

#[test]
fn the_arm_tube_for_the_declared_eta_does_not_fit_and_says_so() {
    // eta = 0.2 against |omega| <= pi/16 = 0.196: no tube fits (issue 7), the timidest K
    // is kept and the guarantee is void; with a tenth of the disturbance one fits.
    let (d, _, spec) = arm_design();
    assert!(!d.fits());
    assert!(!d.guarantee_holds());
    assert_eq!(d.r_scale, *R_SCALES.last().expect("nonempty"));
    assert!(
        d.input_fraction < FIT_INPUT_FRACTION,
        "{}",
        d.input_fraction
    );
    assert!(
        d.state_fraction > FIT_STATE_FRACTION,
        "{}",
        d.state_fraction
    );
    let x = SVector::<f64, 5>::from(arm::INITIAL_STATE);
    let (_, a, b) = smooth_mpc_control::dynamics::rk4_with_jacobians::<Arm, 5, 3, 2>(
        &x,
        &SVector::zeros(),
        arm::SAMPLE_PERIOD,
        4,
    );
    let small = design::<Arm, 5, 3, 2>(&a, &b, &TubeSpec { eta: 0.02, ..spec });
    assert!(
        small.fits(),
        "{} {}",
        small.input_fraction,
        small.state_fraction
    );
    assert!(small.r_scale < d.r_scale);
    // r_m follows its recursion with L = e^{l1 δ}(1 + δ l2 |K|).
    let (w, l) = step_constants(
        arm::BOUNDS.l1.certified,
        arm::BOUNDS.l2.certified,
        d.k_norm,
        spec.dt,
        spec.eta,
    );
    assert_eq!((w, l), (d.w_bar, d.growth));
    assert!((d.r_m_open_loop - w * (1.0 + l + l * l + l * l * l)).abs() < 1e-15);
    // r_m is the smaller of that and the closed-loop recursion at the design point.
    let c_r = remainder_constant(
        arm::BOUNDS.eta_r.certified,
        arm::BOUNDS.l1.certified,
        arm::BOUNDS.l2.certified,
        spec.dt,
    );
    assert_eq!(c_r, d.c_r);
    let phi = norm2(&(a + b * d.lqr.k));
    let closed = (0..4).fold(0.0, |r, _| closed_loop_step(r, phi, c_r, d.k_norm, w));
    assert_eq!(d.r_m, closed.min(d.r_m_open_loop));
    assert!(d.r_m <= d.r_m_open_loop);
}

#[test]
fn the_cheap_norm_bound_is_an_upper_bound() {
    let mut rng = smooth_mpc_control::rng::SplitMix64::new(7);
    for _ in 0..500 {
        let m = SMatrix::<f64, 4, 3>::from_fn(|_, _| rng.normal());
        let (exact, bound) = (norm2(&m), norm2_bound(&m));
        assert!(bound >= exact * (1.0 - 1e-12), "{bound} < {exact}");
        assert!(
            bound <= exact * 2.0,
            "{bound} vs {exact}: not even within sqrt(nm)"
        );
    }
}

#[test]
fn power_sum_matches_singular_values() {
    let phi = SMatrix::<f64, 3, 3>::new(0.9, 0.5, 0.0, -0.2, 0.7, 0.3, 0.0, 0.1, 0.5);
    assert!(spectral_radius(&phi) < 1.0);
    let (mut sum, mut term) = (0.0, SMatrix::<f64, 3, 3>::identity());
    for _ in 0..2000 {
        sum += norm2(&term);
        term = phi * term;
    }
    let ours = power_sum(&phi, 1e-12);
    assert!((ours - sum).abs() <= 1e-9 * sum, "{ours} vs {sum}");
    assert_eq!(power_sum(&(phi * 2.0), 1e-12), f64::INFINITY);
}
