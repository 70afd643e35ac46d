//! `ModelOps::rk4` (the step without Jacobians, used by OCP 1's merit function, its shift
//! and the predictors) gives the state of `rk4_with_jacobians` bit for bit, on every
//! built-in model at random points of its box and inputs of its input box.

use nalgebra::SVector;
use smooth_mpc_control::dynamics::RK4_SUBSTEPS;
use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::rng::SplitMix64;

/// A point of the model's box and input box (unbounded rows: a unit range around 0).
fn random_point<M, const NX: usize, const NU: usize, const NPOS: usize>(
    rng: &mut SplitMix64,
) -> (SVector<f64, NX>, SVector<f64, NU>)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let mut within = |lo: f64, hi: f64| {
        let (lo, hi) = if (hi - lo).is_finite() {
            (lo, hi)
        } else {
            (-1.0, 1.0)
        };
        lo + (hi - lo) * rng.next_f64()
    };
    let x = SVector::<f64, NX>::from_fn(|i, _| within(M::STATE_MIN[i], M::STATE_MAX[i]));
    let u = SVector::<f64, NU>::from_fn(|j, _| within(M::INPUT_MIN[j], M::INPUT_MAX[j]));
    (x, u)
}

fn same_state<M, const NX: usize, const NU: usize, const NPOS: usize>(seed: u64)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let mut rng = SplitMix64::new(seed);
    for _ in 0..200 {
        let (x, u) = random_point::<M, NX, NU, NPOS>(&mut rng);
        for substeps in [1, RK4_SUBSTEPS] {
            let (want, _, _) = M::rk4_with_jacobians(&x, &u, M::SAMPLE_PERIOD, substeps);
            let have = M::rk4(&x, &u, M::SAMPLE_PERIOD, substeps);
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

/// `rk4_with_hessian` against central differences of the exact Jacobians: the Hessian of
/// νᵀF at z is d/dz (Aᵀν, Bᵀν); its successor and Jacobians are `rk4_with_jacobians`'s bit
/// for bit; the Hessian is symmetric.
fn hessian_matches_differences<M, const NX: usize, const NU: usize, const NPOS: usize>(
    seed: u64,
) -> f64
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let mut rng = SplitMix64::new(seed);
    let dt = M::SAMPLE_PERIOD;
    let mut worst: f64 = 0.0;
    for _ in 0..40 {
        let (x, u) = random_point::<M, NX, NU, NPOS>(&mut rng);
        let nu = SVector::<f64, NX>::from_fn(|_, _| -100.0 + 200.0 * rng.next_f64());
        let (xn, a, b, h) = smooth_mpc_control::dynamics::rk4_with_hessian::<M, NX, NU, NPOS>(
            &x,
            &u,
            &nu,
            dt,
            RK4_SUBSTEPS,
        )
        .expect("a generated model has second derivatives");
        let (xw, aw, bw) = M::rk4_with_jacobians(&x, &u, dt, RK4_SUBSTEPS);
        assert!(
            xn.iter()
                .zip(xw.iter())
                .all(|(p, q)| p.to_bits() == q.to_bits())
        );
        assert!(
            a.iter()
                .zip(aw.iter())
                .all(|(p, q)| p.to_bits() == q.to_bits())
        );
        assert!(
            b.iter()
                .zip(bw.iter())
                .all(|(p, q)| p.to_bits() == q.to_bits())
        );
        // Column j of the Hessian: the central difference of the gradient (Aᵀν, Bᵀν).
        let grad = |x: &SVector<f64, NX>, u: &SVector<f64, NU>| {
            let (_, a, b) = M::rk4_with_jacobians(x, u, dt, RK4_SUBSTEPS);
            (a.transpose() * nu, b.transpose() * nu)
        };
        let scale = 1.0 + h.xx.amax().max(h.ux.amax()).max(h.uu.amax());
        for j in 0..NX + NU {
            let e = 1e-5;
            let (mut xp, mut up, mut xm, mut um) = (x, u, x, u);
            if j < NX {
                xp[j] += e;
                xm[j] -= e;
            } else {
                up[j - NX] += e;
                um[j - NX] -= e;
            }
            let (gxp, gup) = grad(&xp, &up);
            let (gxm, gum) = grad(&xm, &um);
            let (dx, du) = ((gxp - gxm) / (2.0 * e), (gup - gum) / (2.0 * e));
            for i in 0..NX {
                let have = if j < NX {
                    h.xx[(i, j)]
                } else {
                    h.ux[(j - NX, i)]
                };
                worst = worst.max((have - dx[i]).abs() / scale);
            }
            for i in 0..NU {
                let have = if j < NX {
                    h.ux[(i, j)]
                } else {
                    h.uu[(i, j - NX)]
                };
                worst = worst.max((have - du[i]).abs() / scale);
            }
        }
        assert!(
            (h.xx - h.xx.transpose()).amax() <= 1e-12 * scale,
            "{}: H_xx not symmetric",
            M::NAME
        );
        assert!(
            (h.uu - h.uu.transpose()).amax() <= 1e-12 * scale,
            "{}: H_uu not symmetric",
            M::NAME
        );
    }
    assert!(
        worst <= 1e-6,
        "{}: Hessian off its differences by {worst:.2e} (relative)",
        M::NAME
    );
    worst
}

#[test]
fn rk4_hessian_is_the_derivative_of_the_weighted_jacobians() {
    use smooth_mpc_generated as g;
    let worst = [
        hessian_matches_differences::<g::three_link_planar::Model, 5, 3, 2>(11),
        hessian_matches_differences::<g::ur5_locked::Model, 6, 3, 3>(12),
        hessian_matches_differences::<g::cart_pole::Model, 4, 1, 2>(13),
        hessian_matches_differences::<g::unicycle::Model, 3, 2, 2>(14),
        hessian_matches_differences::<g::torque_arm::Model, 4, 2, 2>(15),
        hessian_matches_differences::<g::planar_quadrotor::Model, 6, 2, 2>(16),
    ];
    println!("largest relative difference per model: {worst:?}");
}

/// A model without second derivatives (the trait's default) gives no Hessian, so the SQP
/// keeps Gauss–Newton for it.
#[test]
fn a_model_without_second_derivatives_gives_no_hessian() {
    struct Plain;
    impl DynamicsModel<1, 1, 1> for Plain {
        const NAME: &'static str = "plain";
        const SAMPLE_PERIOD: f64 = 0.1;
        const N_HORIZON: usize = 5;
        const STATE_NAMES: [&'static str; 1] = ["x"];
        const INPUT_NAMES: [&'static str; 1] = ["u"];
        const STATE_MIN: [f64; 1] = [-1.0];
        const STATE_MAX: [f64; 1] = [1.0];
        const INPUT_MIN: [f64; 1] = [-1.0];
        const INPUT_MAX: [f64; 1] = [1.0];
        const STATE_WEIGHTS: [Option<f64>; 1] = [Some(1.0)];
        const INPUT_WEIGHTS: [Option<f64>; 1] = [Some(1.0)];
        const DISTURBANCE_BOUND: f64 = 0.0;
        const POSITION_STATES: Option<[usize; 1]> = Some([0]);
        const INITIAL_STATE: [f64; 1] = [0.0];
        const BOUNDS: smooth_mpc_control::model::ModelBounds =
            smooth_mpc_control::model::ModelBounds {
                l1: smooth_mpc_control::model::CertifiedBound {
                    certified: 1.0,
                    sampled: 1.0,
                },
                l2: smooth_mpc_control::model::CertifiedBound {
                    certified: 1.0,
                    sampled: 1.0,
                },
                eta_r: smooth_mpc_control::model::CertifiedBound {
                    certified: 2.0,
                    sampled: 2.0,
                },
            };
        fn f(x: &SVector<f64, 1>, u: &SVector<f64, 1>) -> SVector<f64, 1> {
            SVector::from([x[0] * x[0] + u[0]])
        }
        fn jac_x(x: &SVector<f64, 1>, _: &SVector<f64, 1>) -> nalgebra::SMatrix<f64, 1, 1> {
            nalgebra::SMatrix::from([[2.0 * x[0]]])
        }
        fn jac_u(_: &SVector<f64, 1>, _: &SVector<f64, 1>) -> nalgebra::SMatrix<f64, 1, 1> {
            nalgebra::SMatrix::from([[1.0]])
        }
        fn endpoint(x: &SVector<f64, 1>) -> SVector<f64, 1> {
            *x
        }
        fn endpoint_jac(_: &SVector<f64, 1>) -> nalgebra::SMatrix<f64, 1, 1> {
            nalgebra::SMatrix::identity()
        }
    }
    let one = SVector::<f64, 1>::from([0.5]);
    assert!(
        smooth_mpc_control::dynamics::rk4_with_hessian::<Plain, 1, 1, 1>(&one, &one, &one, 0.1, 4)
            .is_none()
    );
}

/// `jac_x_times` (the generated models' product through ∂f/∂x's structural nonzeros, or
/// the dense default) is the dense product a·S, entry for entry, at random points and S.
fn jac_x_times_is_dense<M, const NX: usize, const NU: usize, const NPOS: usize>(seed: u64)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let mut rng = SplitMix64::new(seed);
    for _ in 0..200 {
        let (x, u) = random_point::<M, NX, NU, NPOS>(&mut rng);
        let a = M::jac_x(&x, &u);
        let s = nalgebra::SMatrix::<f64, NX, 7>::from_fn(|_, _| 4.0 * rng.next_f64() - 2.0);
        let (have, want) = (M::jac_x_times(&a, &s), a * s);
        for (h, w) in have.iter().zip(want.iter()) {
            // The same value; a zero's sign may differ (a sum without its 0·s terms).
            assert!(h == w, "{}: {h:e} against {w:e} at x = {x:?}", M::NAME);
        }
    }
}

#[test]
fn jac_x_times_is_the_dense_product() {
    use smooth_mpc_generated as g;
    jac_x_times_is_dense::<g::three_link_planar::Model, 5, 3, 2>(11);
    jac_x_times_is_dense::<g::ur5_locked::Model, 6, 3, 3>(12);
    jac_x_times_is_dense::<g::cart_pole::Model, 4, 1, 2>(13);
    jac_x_times_is_dense::<g::unicycle::Model, 3, 2, 2>(14);
    jac_x_times_is_dense::<g::torque_arm::Model, 4, 2, 2>(15);
    jac_x_times_is_dense::<g::planar_quadrotor::Model, 6, 2, 2>(16);
    jac_x_times_is_dense::<g::panda::Model, 10, 7, 3>(17);
}
