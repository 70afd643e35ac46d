//! `dynamics::rk4` (the step without Jacobians, used by OCP 1's merit function, its shift
//! and the predictors) gives the state of `rk4_with_jacobians` bit for bit, on every
//! built-in model at random points of its box and inputs of its input box.

use nalgebra::SVector;
use smooth_mpc_control::dynamics::{RK4_SUBSTEPS, rk4, rk4_with_jacobians};
use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::rng::SplitMix64;

fn same_state<M, const NX: usize, const NU: usize, const NPOS: usize>(seed: u64)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let mut rng = SplitMix64::new(seed);
    let mut within = |lo: f64, hi: f64| {
        // Unbounded rows: a unit range around 0.
        let (lo, hi) = if (hi - lo).is_finite() {
            (lo, hi)
        } else {
            (-1.0, 1.0)
        };
        lo + (hi - lo) * rng.next_f64()
    };
    for _ in 0..200 {
        let x = SVector::<f64, NX>::from_fn(|i, _| within(M::STATE_MIN[i], M::STATE_MAX[i]));
        let u = SVector::<f64, NU>::from_fn(|j, _| within(M::INPUT_MIN[j], M::INPUT_MAX[j]));
        for substeps in [1, RK4_SUBSTEPS] {
            let (want, _, _) =
                rk4_with_jacobians::<M, NX, NU, NPOS>(&x, &u, M::SAMPLE_PERIOD, substeps);
            let have = rk4::<M, NX, NU, NPOS>(&x, &u, M::SAMPLE_PERIOD, substeps);
            for i in 0..NX {
                assert_eq!(
                    have[i].to_bits(),
                    want[i].to_bits(),
                    "{}: state {i} at x = {x:?}, u = {u:?}",
                    M::NAME
                );
            }
        }
    }
}

#[test]
fn rk4_is_the_state_of_rk4_with_jacobians_bit_for_bit() {
    use smooth_mpc_generated as g;
    same_state::<g::three_link_planar::Model, 5, 3, 2>(1);
    same_state::<g::ur5_locked::Model, 6, 3, 3>(2);
    same_state::<g::cart_pole::Model, 4, 1, 2>(3);
    same_state::<g::unicycle::Model, 3, 2, 2>(4);
    same_state::<g::torque_arm::Model, 4, 2, 2>(5);
    same_state::<g::planar_quadrotor::Model, 6, 2, 2>(6);
}
