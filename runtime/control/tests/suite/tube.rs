//! Tests of `smooth_mpc_control::tube` on the built-in models (integration tests: the
//! models implement this crate's trait, see Cargo.toml).

use nalgebra::{SMatrix, SVector};
use smooth_mpc_control::dynamics::discretise;
use smooth_mpc_control::model::ModelOps;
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
    let (_, a, b) = Arm::rk4_with_jacobians(&x, &SVector::zeros(), arm::SAMPLE_PERIOD, 4);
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
    let (_, a, b) = Arm::rk4_with_jacobians(&x, &SVector::zeros(), arm::SAMPLE_PERIOD, 4);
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

#[test]
fn the_closed_loop_invariant_is_the_smallest_fixed_point() {
    // r = φ r + c r² + w̄ at the returned radius, and the recursion from 0 climbs to it.
    for (phi, c, w) in [(0.5, 2.0, 0.01), (0.9, 0.0, 0.02), (0.2, 10.0, 1e-3)] {
        let r = closed_loop_invariant(phi, c, w);
        assert!(r.is_finite() && r > 0.0);
        assert!(
            (phi * r + c * r * r + w - r).abs() <= 1e-12 * r,
            "({phi}, {c}, {w}): {r}"
        );
        let mut x = 0.0;
        for _ in 0..10_000 {
            x = phi * x + c * x * x + w;
            assert!(x <= r * (1.0 + 1e-12), "{x} above {r}");
        }
        assert!((x - r).abs() <= 1e-9 * r, "{x} does not approach {r}");
    }
    // None when the linear part does not contract, or the remainder outgrows it.
    assert!(closed_loop_invariant(1.0, 0.0, 0.1).is_infinite());
    assert!(closed_loop_invariant(0.5, 1.0, 0.1).is_infinite()); // 0.25 < 4·0.1
    assert!(closed_loop_invariant(f64::NAN, 0.0, 0.1).is_infinite());
}

#[test]
fn the_p_norm_invariant_holds_against_an_adversary() {
    // A double integrator under its LQR gain: non-normal (‖Φ‖₂ > 1) but contracting in
    // the P-norm; the 2-norm radius returned is the largest ball inside the P-invariant set,
    // and errors started on that set's boundary, pushed by the disturbance and the
    // remainder along the worst direction found, never leave the set.
    let dt = 0.1;
    let a = SMatrix::<f64, 2, 2>::new(1.0, dt, 0.0, 1.0);
    let b = SMatrix::<f64, 2, 1>::new(0.5 * dt * dt, dt);
    let l = lqr(
        &a,
        &b,
        &SMatrix::identity(),
        &SMatrix::<f64, 1, 1>::new(0.1),
        &LqrSettings {
            redundancy_weight: 0.0,
            ..LqrSettings::default()
        },
    );
    let phi = a + b * l.k;
    assert!(norm2(&phi) > 1.0, "the test needs a non-normal Φ");
    let (c, w) = (0.01, 1e-4);
    assert!(closed_loop_invariant(norm2(&phi), c, w).is_infinite());
    let r = invariant_in_p_norm(&phi, &l.p, c, w).expect("P ≻ 0");
    assert!(r.is_finite() && r > 0.0);
    let pn = |e: &SVector<f64, 2>| (e.transpose() * l.p * e)[(0, 0)].sqrt();
    let lmax = l.p.symmetric_eigenvalues().max();
    let s = r * lmax.sqrt();
    let mut rng = smooth_mpc_control::rng::SplitMix64::new(3);
    let mut after_ten = 0.0f64;
    for _ in 0..200 {
        let th = rng.next_f64() * std::f64::consts::TAU;
        let dir = SVector::<f64, 2>::new(th.cos(), th.sin());
        let mut e = dir * (s / pn(&dir));
        for step in 0..50 {
            if step == 10 {
                after_ten = after_ten.max(pn(&e) / s);
            }
            let next = phi * e;
            // Push along the P-gradient of the next point, the worst direction.
            let g = l.p * next;
            let g = g / g.norm().max(1e-300);
            e = next + g * (w + c * e.norm_squared());
            assert!(
                pn(&e) <= s * (1.0 + 1e-9),
                "left the invariant set: {}",
                pn(&e) / s
            );
        }
    }
    // The adversary keeps the error near the boundary (the bound is not slack).
    assert!(after_ten > 0.5, "{after_ten}");
    // A singular P (an uncontrollable direction) has no invariant ball.
    assert!(
        invariant_in_p_norm(&phi, &SMatrix::<f64, 2, 2>::new(1.0, 0.0, 0.0, 0.0), c, w).is_none()
    );
}

#[test]
fn the_first_order_disturbance_gain_bounds_the_integral_of_the_flow() {
    use smooth_mpc_generated::torque_arm::Model as TorqueArm;
    let task = smooth_mpc_control::task::Task::<4, 2, 2>::named::<TorqueArm>("hold_tip")
        .expect("declared");
    let goal = task.reference(0.0);
    let dt = 0.05;
    let b = StepBounds::first_order::<TorqueArm, 4, 2, 2>(&goal.x, &goal.u, dt);
    assert_eq!(b.kind, TubeKind::FirstOrder);
    assert_eq!(b.eta_r, 0.0);
    assert_eq!(b.remainder(dt), 0.0);
    // ∫₀^δ ‖e^{As}‖ ds by a fine midpoint rule lies below the bound, which lies below the
    // crude δ e^{‖A‖δ}.
    use smooth_mpc_control::model::DynamicsModel as _;
    let a = TorqueArm::jac_x(&goal.x, &goal.u);
    let ad = nalgebra::DMatrix::from_fn(4, 4, |i, j| a[(i, j)]);
    let n = 4000;
    let h = dt / n as f64;
    let fine: f64 = (0..n)
        .map(|i| (&ad * ((i as f64 + 0.5) * h)).exp().singular_values().max() * h)
        .sum();
    assert!(
        b.disturbance_gain >= fine,
        "{} < {fine}",
        b.disturbance_gain
    );
    assert!(
        b.disturbance_gain <= dt * (b.l1 * dt).exp(),
        "{}",
        b.disturbance_gain
    );
    assert!(
        b.disturbance_gain <= 1.2 * fine,
        "{} vs {fine}: loose",
        b.disturbance_gain
    );
    // The certified constants of the same model are the box-wide ones.
    let c = StepBounds::certified::<TorqueArm, 4, 2, 2>(dt);
    assert_eq!(c.kind, TubeKind::Certified);
    assert!(c.l1 > 10.0 * b.l1, "box-wide {} vs local {}", c.l1, b.l1);
}

#[test]
fn no_certified_tube_fits_the_cart_pole_and_the_first_order_one_is_named() {
    use smooth_mpc_generated::cart_pole::Model as CartPole;
    let task =
        smooth_mpc_control::task::Task::<4, 1, 2>::named::<CartPole>("upright").expect("declared");
    let goal = task.reference(0.0);
    let spec = TubeSpec {
        m: 4,
        n: 40,
        dt: 0.05,
        eta: 0.01,
        initial_cone: false,
    };
    let (_, a, b) = CartPole::rk4_with_jacobians(&goal.x, &goal.u, spec.dt, 4);
    let certified = design::<CartPole, 4, 1, 2>(&a, &b, &spec);
    assert!(!certified.fits());
    assert_eq!(certified.bounds.kind, TubeKind::Certified);
    let d = design_at::<CartPole, 4, 1, 2>(&spec, 4, &goal.x, &goal.u);
    assert_eq!(d.bounds.kind, TubeKind::FirstOrder);
    assert!(d.fits());
    assert!(!d.guarantee_holds());
    assert!(d.r_m < certified.r_m, "{} vs {}", d.r_m, certified.r_m);
    let why = d.void_reason().expect("void");
    assert!(why.contains("first-order tube"), "{why}");
}
