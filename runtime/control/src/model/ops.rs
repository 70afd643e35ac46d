//! What every model can do, written once for all of them: [`ModelOps`], a supertrait of
//! [`DynamicsModel`] implemented for every model by one blanket impl, so that generic code
//! writes `M::rk4_with_jacobians(&x, &u, dt, substeps)` where it wrote
//! `rk4_with_jacobians::<M, NX, NU, NPOS>(…)`, and the operations below carry no generic
//! header of their own.

use nalgebra::{SMatrix, SVector};

use super::DynamicsModel;
use crate::controller::{SLACK_WEIGHT, TERMINAL_RADIUS, TERMINAL_WEIGHT_FACTOR};
use crate::qp::{Ocp2Data, Ocp2Structure};
use crate::task::Task;

/// The model-level operations: integration (Eq. 13–14), the lost-measurement check, and
/// the OCP data every controller starts from. Implemented for every [`DynamicsModel`]
/// (`use smooth_mpc_control::prelude::*` brings it into scope for a concrete model).
pub trait ModelOps<const NX: usize, const NU: usize, const NPOS: usize> {
    /// The plant's RK4 step over `dt` in `substeps` steps without Jacobians: the state of
    /// [`ModelOps::rk4_with_jacobians`] bit for bit (the same stages in the same order), at
    /// the cost of the `f` evaluations alone — for what only needs the successor (OCP 1's
    /// merit and shift, predictors).
    fn rk4(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        dt: f64,
        substeps: usize,
    ) -> SVector<f64, NX>;

    /// One RK4 shooting step over `dt` and its exact Jacobians ∂F/∂x, ∂F/∂u (Eq. 13–14).
    fn rk4_with_jacobians(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        dt: f64,
        substeps: usize,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>, SMatrix<f64, NX, NU>);

    /// The RK4 step of ẋ = f(x, u) + e with the input and the disturbance e held (the
    /// simulator's [`crate::plant::Plant`]); with e = 0 the state of [`ModelOps::rk4`] bit
    /// for bit.
    fn rk4_disturbed(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        e: &SVector<f64, NX>,
        dt: f64,
        substeps: usize,
    ) -> SVector<f64, NX>;

    /// Whether a measured state is one the model can take: finite, and outside the state
    /// box by at most `tolerance` of each bounded range's width ([`crate::predict`]'s rule).
    fn plausible(x: &SVector<f64, NX>, tolerance: f64) -> bool;

    /// The standard structure of its OCPs over `horizon` stages: every input bounded,
    /// every state bounded except those the model proves inactive
    /// ([`DynamicsModel::INACTIVE_STATE_BOUNDS`]: endpoint states whose kinematics stay in
    /// their box), the terminal cone with its slack, initial equality, nominal inputs, and
    /// the rows of the model's named constraints ([`crate::constraints::blocks`]).
    fn ocp_structure(horizon: usize) -> Ocp2Structure;

    /// The OCP data shared by all controllers: weights, box bounds, and a terminal cost and
    /// ellipsoid on the weighted states (the model's free states, e.g. the paper's joint
    /// angles, are left out).
    fn base_data(d: &mut Ocp2Data<NX, NU>);

    /// Writes the task's reference over the horizon starting at `t` into `d.x_ref`, `d.u_ref`.
    fn set_reference(d: &mut Ocp2Data<NX, NU>, task: &Task<NX, NU, NPOS>, t: f64);

    /// The gain of a stabilised first guess for OCP 1: the LQR of the dynamics (over `dt`
    /// in `substeps` RK4 steps, as the controller's OCP) linearised at the task's reference
    /// at time 0 (Q: the model's weights, 10⁻³ on free states; R: its input weights), so
    /// that the rollout u_k = u_ref + K(x_k − x_ref) stays near the goal on an unstable
    /// plant where the zero-input rollout falls away; zero where the LQR fails. Set-up code.
    fn first_guess_gain(
        task: &Task<NX, NU, NPOS>,
        dt: f64,
        substeps: usize,
    ) -> SMatrix<f64, NU, NX>;
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> ModelOps<NX, NU, NPOS> for M
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    #[inline(always)]
    fn rk4(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        dt: f64,
        substeps: usize,
    ) -> SVector<f64, NX> {
        crate::dynamics::rk4_of(x, dt, substeps, |p| M::f(p, u))
    }

    #[inline(always)]
    fn rk4_with_jacobians(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        dt: f64,
        substeps: usize,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>, SMatrix<f64, NX, NU>) {
        crate::dynamics::rk4_forward::<M, NX, NU, NPOS>(x, u, dt, substeps, |_, _| {})
    }

    #[inline(always)]
    fn rk4_disturbed(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        e: &SVector<f64, NX>,
        dt: f64,
        substeps: usize,
    ) -> SVector<f64, NX> {
        crate::dynamics::rk4_of(x, dt, substeps, |p| M::f(p, u) + e)
    }

    fn plausible(x: &SVector<f64, NX>, tolerance: f64) -> bool {
        (0..NX).all(|i| {
            let (lo, hi) = (M::STATE_MIN[i], M::STATE_MAX[i]);
            let slack = if (hi - lo).is_finite() {
                tolerance * (hi - lo)
            } else {
                f64::INFINITY
            };
            x[i].is_finite() && x[i] >= lo - slack && x[i] <= hi + slack
        })
    }

    fn ocp_structure(horizon: usize) -> Ocp2Structure {
        let mut s = Ocp2Structure::standard(
            (NX, NU, horizon),
            (0..NX).filter(|&i| !M::INACTIVE_STATE_BOUNDS[i]).collect(),
            (0..NU).collect(),
        );
        s.linear
            .extend(crate::constraints::blocks::<M, NX, NU, NPOS>(horizon));
        s
    }

    fn base_data(d: &mut Ocp2Data<NX, NU>) {
        let n = d.horizon();
        d.q = SVector::from(M::STATE_WEIGHTS.map(|w| w.unwrap_or(0.0)));
        d.r = SVector::from(M::INPUT_WEIGHTS.map(|w| w.unwrap_or(0.0)));
        for k in 0..=n {
            d.x_min[k] = SVector::from(M::STATE_MIN);
            d.x_max[k] = SVector::from(M::STATE_MAX);
        }
        for k in 0..n {
            d.u_min[k] = SVector::from(M::INPUT_MIN);
            d.u_max[k] = SVector::from(M::INPUT_MAX);
        }
        let mut p = SMatrix::<f64, NX, NX>::zeros();
        let mut l = SMatrix::<f64, NX, NX>::zeros();
        // On the weighted states (for the paper's arm: its endpoint states).
        for i in (0..NX).filter(|&i| d.q[i] > 0.0) {
            p[(i, i)] = TERMINAL_WEIGHT_FACTOR * d.q[i];
            l[(i, i)] = 1.0;
        }
        d.terminal_p = p;
        d.terminal_factor = l;
        d.eps = TERMINAL_RADIUS;
        d.slack_weight = SLACK_WEIGHT;
    }

    fn set_reference(d: &mut Ocp2Data<NX, NU>, task: &Task<NX, NU, NPOS>, t: f64) {
        let n = d.horizon();
        for k in 0..=n {
            let r = task.reference(t + k as f64 * M::SAMPLE_PERIOD);
            d.x_ref[k] = r.x;
            if k < n {
                d.u_ref[k] = r.u;
            }
        }
    }

    fn first_guess_gain(
        task: &Task<NX, NU, NPOS>,
        dt: f64,
        substeps: usize,
    ) -> SMatrix<f64, NU, NX> {
        let r = task.reference(0.0);
        let (_, a, b) = M::rk4_with_jacobians(&r.x, &r.u, dt, substeps);
        let q = SMatrix::<f64, NX, NX>::from_diagonal(&SVector::from(
            M::STATE_WEIGHTS.map(|w| w.unwrap_or(0.0).max(1e-3)),
        ));
        let rr = SMatrix::<f64, NU, NU>::from_diagonal(&SVector::from(
            M::INPUT_WEIGHTS.map(|w| w.unwrap_or(0.0).max(1e-6)),
        ));
        let k = crate::tube::lqr(&a, &b, &q, &rr, &crate::tube::LqrSettings::default()).k;
        if k.iter().all(|v| v.is_finite()) {
            k
        } else {
            SMatrix::zeros()
        }
    }
}
