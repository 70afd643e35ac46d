//! The paper's tasks (Section 4.1): reach a point, or track Eq. 45's quarter circle and line.

use nalgebra::SVector;
use smooth_mpc_generated::DynamicsModel;

/// What the endpoint should do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Task<const NPOS: usize> {
    /// Move to a fixed point and stay (the paper: (2, 6), 6 s).
    Reach {
        /// Target endpoint position.
        target: SVector<f64, NPOS>,
    },
    /// Eq. 45: a quarter circle of radius 2 about (2, 4) for 2.4 s, then a line to (3, 7)
    /// over 1.6 s; held at its end afterwards. Planar models only.
    Track,
}

impl<const NPOS: usize> Task<NPOS> {
    /// The reference endpoint at time `t`.
    pub fn reference(&self, t: f64) -> SVector<f64, NPOS> {
        match self {
            Task::Reach { target } => *target,
            Task::Track => {
                let t = t.clamp(0.0, 4.0);
                let (x, y) = if t <= 2.4 {
                    let a = -std::f64::consts::PI - std::f64::consts::PI / 4.8 * t;
                    (2.0 + 2.0 * a.cos(), 4.0 + 2.0 * a.sin())
                } else {
                    (2.0 + (t - 2.4) / 1.6, 6.0 + (t - 2.4) / 1.6)
                };
                SVector::from_fn(|i, _| {
                    if i == 0 {
                        x
                    } else if i == 1 {
                        y
                    } else {
                        0.0
                    }
                })
            }
        }
    }

    /// The paper's run length for the task [s].
    pub fn default_duration(&self) -> f64 {
        match self {
            Task::Reach { .. } => 6.0,
            Task::Track => 4.0,
        }
    }

    /// Name used in files (`reach`, `track`).
    pub fn name(&self) -> &'static str {
        match self {
            Task::Reach { .. } => "reach",
            Task::Track => "track",
        }
    }
}

/// The reachable endpoint closest to `target` and its distance: projected Levenberg–Marquardt
/// on ‖endpoint(x) − target‖² over the bounded, non-endpoint states (the joints), from a
/// grid of 3 starts per joint (and the initial state). Set-up code, not the control loop.
pub fn closest_reachable<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    target: &SVector<f64, NPOS>,
) -> (SVector<f64, NPOS>, f64) {
    let joints: Vec<usize> = (0..NX)
        .filter(|i| !M::POSITION_STATES.is_some_and(|p| p.contains(i)))
        .collect();
    let clamp = |x: &mut SVector<f64, NX>| {
        for &i in &joints {
            x[i] = x[i].clamp(M::STATE_MIN[i], M::STATE_MAX[i]);
        }
    };
    let mut starts = vec![SVector::<f64, NX>::from(M::INITIAL_STATE)];
    let n = joints.len().min(6);
    for code in 0..3usize.pow(n as u32) {
        let mut x = SVector::<f64, NX>::from(M::INITIAL_STATE);
        let mut c = code;
        for &i in joints.iter().take(n) {
            let f = [0.15, 0.5, 0.85][c % 3];
            c /= 3;
            x[i] = M::STATE_MIN[i] + f * (M::STATE_MAX[i] - M::STATE_MIN[i]);
        }
        starts.push(x);
    }
    let mut best = (M::endpoint(&starts[0]), f64::INFINITY);
    for mut x in starts {
        let mut lambda = 1e-3;
        let mut r = M::endpoint(&x) - target;
        for _ in 0..200 {
            let jac = M::endpoint_jac(&x);
            // Normal equations on the joint columns, with LM damping.
            let mut g = nalgebra::DMatrix::<f64>::zeros(joints.len(), joints.len());
            let mut rhs = nalgebra::DVector::<f64>::zeros(joints.len());
            for (a, &i) in joints.iter().enumerate() {
                rhs[a] = -jac.column(i).dot(&r);
                for (b, &j) in joints.iter().enumerate() {
                    g[(a, b)] = jac.column(i).dot(&jac.column(j));
                }
                g[(a, a)] += lambda * (1.0 + g[(a, a)]);
            }
            let Some(step) = g.lu().solve(&rhs) else {
                break;
            };
            let mut trial = x;
            for (a, &i) in joints.iter().enumerate() {
                trial[i] += step[a];
            }
            clamp(&mut trial);
            let rt = M::endpoint(&trial) - target;
            if rt.norm() < r.norm() {
                let gain = r.norm() - rt.norm();
                x = trial;
                r = rt;
                lambda = (lambda * 0.3).max(1e-12);
                if gain < 1e-14 {
                    break;
                }
            } else {
                lambda *= 10.0;
                if lambda > 1e12 {
                    break;
                }
            }
        }
        if r.norm() < best.1 {
            best = (M::endpoint(&x), r.norm());
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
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
}
