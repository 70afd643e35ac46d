//! Tasks: what the robot should do, as a reference x_ref(t), u_ref(t) for every state and
//! input and the endpoint it implies. The paper's two (Section 4.1: reach a point, track
//! Eq. 45's path) and, for any model, a goal over named states, an endpoint target and a
//! user's reference table — each checked against the model when it is made.
//!
//! Every reference is solved for the states it does not name: a goal or target by the
//! projected equilibrium solve of [`equilibrium`] (f(x, u) = 0 within the boxes, which also
//! gives the equilibrium input u_ref that R weighs u against), a moving reference row by
//! row from the previous row's solution.

pub mod equilibrium;

use crate::model::DynamicsModel;
use nalgebra::SVector;

use equilibrium::{EQUILIBRIUM_TOLERANCE, Problem};

mod checked;
mod error;
mod parameters;
pub use checked::closest_reachable;
use checked::initial;
pub use error::TaskError;
pub use parameters::ParamSchedule;

/// The reference at one time: every state, every input and the endpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference<const NX: usize, const NU: usize, const NPOS: usize> {
    /// x_ref (weighed by Q; the model's free states are ignored).
    pub x: SVector<f64, NX>,
    /// u_ref (weighed by R): the equilibrium input of a goal.
    pub u: SVector<f64, NU>,
    /// The endpoint at x_ref.
    pub endpoint: SVector<f64, NPOS>,
}

impl<const NX: usize, const NU: usize, const NPOS: usize> Reference<NX, NU, NPOS> {
    fn lerp(&self, other: &Self, s: f64) -> Self {
        Reference {
            x: self.x + (other.x - self.x) * s,
            u: self.u + (other.u - self.u) * s,
            endpoint: self.endpoint + (other.endpoint - self.endpoint) * s,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Source<const NX: usize, const NU: usize, const NPOS: usize> {
    /// A goal: one reference for all time.
    Constant(Reference<NX, NU, NPOS>),
    /// Eq. 45 written into the endpoint states `pos`; the other states and u from `rest`.
    Eq45 {
        rest: Reference<NX, NU, NPOS>,
        pos: [usize; NPOS],
    },
    /// Knots at times `t` (increasing), linearly interpolated, held after the last.
    Table {
        t: Vec<f64>,
        knots: Vec<Reference<NX, NU, NPOS>>,
    },
}

/// What a task's error (`final_error`, `rms_error` of `summary.json`) measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Measure<const NX: usize> {
    /// ‖endpoint(x) − endpoint_ref‖ (reach, track, targets).
    Endpoint,
    /// ‖x − x_ref‖ over the states marked true (goals, state references).
    States([bool; NX]),
}

/// What the robot should do, checked against its model: the reference over time, what
/// its error measures, the default run length, and the warnings found when it was made.
#[derive(Debug, Clone, PartialEq)]
pub struct Task<const NX: usize, const NU: usize, const NPOS: usize> {
    name: String,
    source: Source<NX, NU, NPOS>,
    measure: Measure<NX>,
    duration: f64,
    warnings: Vec<String>,
    start: SVector<f64, NX>,
    params: ParamSchedule,
}

/// The paper's Eq. 45: a quarter circle of radius 2 about (2, 4) for 2.4 s, then a line
/// to (3, 7) over 1.6 s; held at its end afterwards.
pub fn eq45(t: f64) -> (f64, f64) {
    let t = t.clamp(0.0, 4.0);
    if t <= 2.4 {
        let a = -std::f64::consts::PI - std::f64::consts::PI / 4.8 * t;
        (2.0 + 2.0 * a.cos(), 4.0 + 2.0 * a.sin())
    } else {
        (2.0 + (t - 2.4) / 1.6, 6.0 + (t - 2.4) / 1.6)
    }
}

fn eq45_point<const NPOS: usize>(t: f64) -> SVector<f64, NPOS> {
    let (x, y) = eq45(t);
    SVector::from_fn(|i, _| [x, y].get(i).copied().unwrap_or(0.0))
}

impl<const NX: usize, const NU: usize, const NPOS: usize> Task<NX, NU, NPOS> {
    /// The reference at time `t`. No allocation (the control loop calls it).
    pub fn reference(&self, t: f64) -> Reference<NX, NU, NPOS> {
        match &self.source {
            Source::Constant(r) => *r,
            Source::Eq45 { rest, pos } => {
                let p = eq45_point::<NPOS>(t);
                let mut r = *rest;
                for (j, &i) in pos.iter().enumerate() {
                    r.x[i] = p[j];
                }
                r.endpoint = p;
                r
            }
            Source::Table { t: ts, knots } => {
                let i = ts.partition_point(|&s| s <= t);
                if i == 0 {
                    knots[0]
                } else if i == ts.len() {
                    knots[i - 1]
                } else {
                    let s = (t - ts[i - 1]) / (ts[i] - ts[i - 1]);
                    knots[i - 1].lerp(&knots[i], s)
                }
            }
        }
    }

    /// The endpoint reference at time `t`.
    pub fn endpoint_reference(&self, t: f64) -> SVector<f64, NPOS> {
        self.reference(t).endpoint
    }

    /// The task's error at state `x` (endpoint `p`) against the reference `r`.
    pub fn error(
        &self,
        x: &SVector<f64, NX>,
        p: &SVector<f64, NPOS>,
        r: &Reference<NX, NU, NPOS>,
    ) -> f64 {
        match &self.measure {
            Measure::Endpoint => (p - r.endpoint).norm(),
            Measure::States(mask) => (0..NX)
                .filter(|&i| mask[i])
                .map(|i| (x[i] - r.x[i]).powi(2))
                .sum::<f64>()
                .sqrt(),
        }
    }

    /// What the error measures.
    pub fn measure(&self) -> Measure<NX> {
        self.measure
    }

    /// Whether the reference is one point for all time (dual mode may then switch to the
    /// terminal law).
    pub fn is_constant(&self) -> bool {
        matches!(self.source, Source::Constant(_))
    }

    /// The run length the task was made for \[s\].
    pub fn default_duration(&self) -> f64 {
        self.duration
    }

    /// The same task with another default run length.
    #[must_use]
    pub fn with_duration(mut self, seconds: f64) -> Self {
        self.duration = seconds;
        self
    }

    /// The state the run starts from: the model's initial state unless the task sets one
    /// ([`Task::with_start_checked`]).
    pub fn initial_state(&self) -> SVector<f64, NX> {
        self.start
    }

    /// The same task started from another state: `values` over state names, the states
    /// not named from the model's initial state, the endpoint states (where the endpoint
    /// is a state) recomputed from the kinematics. A cart-pole's swing-up starts hanging.
    ///
    /// # Errors
    /// [`TaskError::BadStart`] for an unknown state, a state named twice, a value that is
    /// not finite or lies outside its bounds, or an endpoint state.
    pub fn with_start_checked<M: DynamicsModel<NX, NU, NPOS>>(
        mut self,
        values: &[(&str, f64)],
    ) -> Result<Self, TaskError> {
        let mut x = initial::<M, NX, NU, NPOS>();
        let mut named = [false; NX];
        for &(name, value) in values {
            let Some(i) = M::STATE_NAMES.iter().position(|s| *s == name) else {
                return Err(TaskError::BadStart(format!(
                    "model `{}` has no state `{name}` (states: {})",
                    M::NAME,
                    M::STATE_NAMES.join(", ")
                )));
            };
            if std::mem::replace(&mut named[i], true) {
                return Err(TaskError::BadStart(format!("`{name}` is named twice")));
            }
            if !value.is_finite() || value < M::STATE_MIN[i] || value > M::STATE_MAX[i] {
                return Err(TaskError::BadStart(format!(
                    "{name} = {value} lies outside its bounds [{}, {}] of model `{}`",
                    M::STATE_MIN[i],
                    M::STATE_MAX[i],
                    M::NAME
                )));
            }
            x[i] = value;
        }
        if let Some(pos) = M::POSITION_STATES {
            let p = M::endpoint(&x);
            for (j, &i) in pos.iter().enumerate() {
                if named[i] {
                    return Err(TaskError::BadStart(format!(
                        "`{}` is an endpoint state, set by the kinematics: name the joints instead",
                        M::STATE_NAMES[i]
                    )));
                }
                x[i] = p[j];
            }
        }
        self.start = x;
        Ok(self)
    }

    /// The same task under another name (a model's named task).
    #[must_use]
    pub fn with_name(mut self, name: &str) -> Self {
        name.clone_into(&mut self.name);
        self
    }

    /// The same task starting from `x` (a running task's own start, checked when it was
    /// made).
    #[must_use]
    pub(crate) fn with_start(mut self, x: SVector<f64, NX>) -> Self {
        self.start = x;
        self
    }

    /// The online parameters over the run (nominal unless set).
    pub fn parameters(&self) -> &ParamSchedule {
        &self.params
    }

    /// The same task with these online parameters.
    #[must_use]
    pub fn with_parameters(mut self, params: ParamSchedule) -> Self {
        self.params = params;
        self
    }

    /// Name used in files (`reach`, `track`, `goal`, `reference`, or a model's task).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// What was found when the task was checked and does not stop it (a reference that
    /// leaves the reachable set, or moves a state faster than any input can).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }
}

/// A target or goal farther than this from every reachable point is rejected (the unit
/// of the endpoint or of the goal's states).
pub const REACH_TOLERANCE: f64 = 1e-3;
