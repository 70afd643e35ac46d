//! Tests of `smooth_mpc_control::task` on the built-in models (integration tests: the
//! models implement this crate's trait, see Cargo.toml).

use nalgebra::SVector;
use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::task::*;
use smooth_mpc_generated::three_link_planar::Model as Arm;
use smooth_mpc_generated::ur5_locked::Model as Ur5;

#[test]
fn track_is_continuous_and_starts_at_the_initial_endpoint() {
    let t: Task<2> = Task::Track;
    let p0 = t.reference(0.0);
    assert!(
        (p0 - SVector::<f64, 2>::new(0.0, 4.0)).norm() < 1e-12,
        "{p0}"
    );
    let a = t.reference(2.4 - 1e-9);
    let b = t.reference(2.4 + 1e-9);
    assert!((a - b).norm() < 1e-6 && (a - SVector::<f64, 2>::new(2.0, 6.0)).norm() < 1e-6);
    assert!((t.reference(4.0) - SVector::<f64, 2>::new(3.0, 7.0)).norm() < 1e-12);
}

#[test]
fn reachable_targets_are_found_and_unreachable_ones_measured() {
    // The paper's target (2, 6) is reachable; Eq. 45's end (3, 7) is not.
    let (_, d) = closest_reachable::<Arm, 5, 3, 2>(&SVector::from([2.0, 6.0]));
    assert!(d < 1e-6, "{d}");
    let (p, d) = closest_reachable::<Arm, 5, 3, 2>(&SVector::from([3.0, 7.0]));
    assert!(d > 0.2 && d < 0.3, "{d} at {p}");
    // Any FK point of the UR5 is reachable; a point inside its box may not be.
    let mut x = SVector::<f64, 6>::from(Ur5::INITIAL_STATE);
    x[3] = 0.8;
    x[4] = 1.2;
    x[5] = 0.3;
    let (_, d) = closest_reachable::<Ur5, 6, 3, 3>(&Ur5::endpoint(&x));
    assert!(d < 1e-6, "{d}");
    let (_, d) = closest_reachable::<Ur5, 6, 3, 3>(&SVector::from([0.3, 0.4, 0.5]));
    assert!(d > 0.05, "{d}");
}
