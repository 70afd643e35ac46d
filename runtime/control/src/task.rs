//! The paper's tasks (Section 4.1): reach a point, or track Eq. 45's quarter circle and line.

use crate::model::DynamicsModel;
use nalgebra::SVector;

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

    /// The paper's run length for the task \[s\].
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

/// A reach target farther than this from every reachable endpoint is rejected \[m\].
pub const REACH_TOLERANCE: f64 = 1e-3;

/// Why a task does not suit a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskError {
    /// Eq. 45's path is planar.
    #[error("task track is the planar path of Eq. 45; model `{model}` has a {npos}-D endpoint")]
    TrackNotPlanar {
        /// The model.
        model: &'static str,
        /// Its endpoint dimension.
        npos: usize,
    },
    /// A target coordinate lies outside its endpoint state's bounds.
    #[error(
        "target: {state} = {value} lies outside the reachable box [{min}, {max}] of model `{model}`"
    )]
    OutsideBox {
        /// The model.
        model: &'static str,
        /// The endpoint state.
        state: &'static str,
        /// The coordinate.
        value: f64,
        /// The state's lower bound.
        min: f64,
        /// The state's upper bound.
        max: f64,
    },
    /// No joint configuration within the bounds reaches the target.
    #[error(
        "target {target:?} is not reachable by model `{model}` within its joint bounds: the closest reachable endpoint is {closest:?}, {distance:.4} away"
    )]
    Unreachable {
        /// The model.
        model: &'static str,
        /// The target.
        target: Vec<f64>,
        /// The closest reachable endpoint.
        closest: Vec<f64>,
        /// Its distance from the target.
        distance: f64,
    },
    /// A target with a non-finite coordinate.
    #[error("target {target:?} has a coordinate that is not a finite number")]
    NotFinite {
        /// The target.
        target: Vec<f64>,
    },
}

impl<const NPOS: usize> Task<NPOS> {
    /// The reach task to `target`, checked for model `M`: inside the endpoint states' box
    /// and within [`REACH_TOLERANCE`] of an endpoint the joints can reach
    /// ([`closest_reachable`]). Set-up code.
    ///
    /// # Errors
    /// [`TaskError::NotFinite`], [`TaskError::OutsideBox`] or [`TaskError::Unreachable`].
    pub fn reach_checked<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize>(
        target: SVector<f64, NPOS>,
    ) -> Result<Self, TaskError> {
        if target.iter().any(|v| !v.is_finite()) {
            return Err(TaskError::NotFinite {
                target: target.as_slice().to_vec(),
            });
        }
        if let Some(pos) = M::POSITION_STATES {
            for (j, &i) in pos.iter().enumerate() {
                if !(M::STATE_MIN[i]..=M::STATE_MAX[i]).contains(&target[j]) {
                    return Err(TaskError::OutsideBox {
                        model: M::NAME,
                        state: M::STATE_NAMES[i],
                        value: target[j],
                        min: M::STATE_MIN[i],
                        max: M::STATE_MAX[i],
                    });
                }
            }
        }
        let (closest, distance) = closest_reachable::<M, NX, NU, NPOS>(&target);
        if distance > REACH_TOLERANCE {
            return Err(TaskError::Unreachable {
                model: M::NAME,
                target: target.as_slice().to_vec(),
                closest: closest.as_slice().to_vec(),
                distance,
            });
        }
        Ok(Task::Reach { target })
    }

    /// Eq. 45's tracking task, checked for model `M` (a planar endpoint).
    ///
    /// # Errors
    /// [`TaskError::TrackNotPlanar`].
    pub fn track_checked<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize>()
    -> Result<Self, TaskError> {
        if NPOS == 2 {
            Ok(Task::Track)
        } else {
            Err(TaskError::TrackNotPlanar {
                model: M::NAME,
                npos: NPOS,
            })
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
