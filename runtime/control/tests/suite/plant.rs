//! Tests of `smooth_mpc_control::plant` on the built-in models (integration tests: the
//! models implement this crate's trait, see Cargo.toml).

use nalgebra::SVector;
use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::model::ModelOps;
use smooth_mpc_control::plant::*;
use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};

#[test]
fn rk4_is_fourth_order() {
    let x0 = SVector::<f64, 5>::from(arm::INITIAL_STATE);
    let u = SVector::<f64, 3>::new(0.15, -0.1, 0.19);
    let e = SVector::zeros();
    // A long interval, so truncation (not rounding) dominates the error.
    let exact = Arm::rk4_disturbed(&x0, &u, &e, 4.0, 4000);
    let err = |n| (Arm::rk4_disturbed(&x0, &u, &e, 4.0, n) - exact).norm();
    let (e1, e2) = (err(4), err(8));
    assert!(
        e1 / e2 > 12.0,
        "halving h divides the error by {} (expected ~16)",
        e1 / e2
    );
}

#[test]
fn joint_angles_integrate_the_input_and_the_endpoint_follows() {
    let x0 = SVector::<f64, 5>::from(arm::INITIAL_STATE);
    let u = SVector::<f64, 3>::new(0.1, -0.05, 0.02);
    let mut p = Plant::<Arm, 5, 3, 2>::new(x0, PlantSettings::default());
    for _ in 0..10 {
        p.step(&u, 0.1).expect("finite");
    }
    let x = p.state();
    for j in 0..3 {
        assert!((x[2 + j] - x0[2 + j] - u[j]).abs() < 1e-12);
    }
    let fk = Arm::endpoint(x);
    assert!(
        (fk - x.fixed_rows::<2>(0)).norm() < 1e-9,
        "p drifted from FK(theta) without disturbance"
    );
}

#[test]
fn disturbances_respect_the_bound_and_the_seed() {
    let x0 = SVector::<f64, 5>::from(arm::INITIAL_STATE);
    let u = SVector::<f64, 3>::zeros();
    for profile in [
        Disturbance::Uniform,
        Disturbance::WorstCase,
        Disturbance::Sinusoid,
    ] {
        let s = PlantSettings {
            disturbance: profile,
            eta: 0.2,
            seed: 7,
            ..PlantSettings::default()
        };
        let (mut a, mut b) = (
            Plant::<Arm, 5, 3, 2>::new(x0, s),
            Plant::<Arm, 5, 3, 2>::new(x0, s),
        );
        for _ in 0..50 {
            a.step(&u, 0.1).expect("finite");
            b.step(&u, 0.1).expect("finite");
            assert!(a.last_disturbance().norm() <= 0.2 + 1e-15);
            assert_eq!(a.state(), b.state());
        }
        // With u = 0 the state moves by exactly the integrated disturbance.
        assert!((a.state() - x0).norm() > 0.0);
    }
}

#[test]
fn a_non_finite_input_is_an_error_not_a_panic() {
    let x0 = SVector::<f64, 5>::from(arm::INITIAL_STATE);
    let mut p = Plant::<Arm, 5, 3, 2>::new(x0, PlantSettings::default());
    let bad = SVector::<f64, 3>::new(f64::NAN, 0.0, 0.0);
    assert!(matches!(
        p.step(&bad, 0.1),
        Err(PlantError::NonFinite { .. })
    ));
    assert_eq!(p.state(), &x0);
}
