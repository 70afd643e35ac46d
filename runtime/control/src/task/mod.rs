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
    /// No state within the bounds reaches the target.
    #[error(
        "target {target:?} is not reachable by model `{model}` within its bounds: the closest reachable endpoint is {closest:?}, {distance:.4} away"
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
    /// A target or goal with a non-finite value.
    #[error("target {target:?} has a coordinate that is not a finite number")]
    NotFinite {
        /// The target.
        target: Vec<f64>,
    },
    /// A goal names a state the model does not have.
    #[error("goal: model `{model}` has no state `{name}` (states: {states})")]
    UnknownState {
        /// The model.
        model: &'static str,
        /// The name given.
        name: String,
        /// The model's states, comma-separated.
        states: String,
    },
    /// No task of that name.
    #[error("model `{model}` has no task `{name}` (tasks: {known})")]
    UnknownTask {
        /// The model.
        model: &'static str,
        /// The name given.
        name: String,
        /// The tasks it has, comma-separated.
        known: String,
    },
    /// A goal names a state twice, or not at all.
    #[error("goal: {0}")]
    BadGoal(String),
    /// A start state that is not one of the model's.
    #[error("start: {0}")]
    BadStart(String),
    /// A goal value outside its state's bounds.
    #[error("goal: {state} = {value} lies outside its bounds [{min}, {max}] of model `{model}`")]
    GoalOutsideBox {
        /// The model.
        model: &'static str,
        /// The state.
        state: &'static str,
        /// The value.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// No input within the bounds holds the robot at the goal (or target).
    #[error(
        "no input within the bounds holds model `{model}` at {at}: the smallest |f(x, u)| found is {residual:.3e} (at x = {x:?}, u = {u:?}); an equilibrium needs |f| <= {EQUILIBRIUM_TOLERANCE:e}"
    )]
    NoEquilibrium {
        /// The model.
        model: &'static str,
        /// The goal or target, as given.
        at: String,
        /// The smallest ‖f‖ found.
        residual: f64,
        /// Where.
        x: Vec<f64>,
        /// With which input.
        u: Vec<f64>,
    },
    /// Goal values for endpoint states that no state within the bounds has.
    #[error(
        "goal {goal} is not reachable by model `{model}` within its bounds: the closest reachable endpoint is {closest:?}, {distance:.4} away"
    )]
    GoalUnreachable {
        /// The model.
        model: &'static str,
        /// The goal, as given.
        goal: String,
        /// The closest endpoint found.
        closest: Vec<f64>,
        /// Its distance.
        distance: f64,
    },
    /// A reference table that is not well formed.
    #[error("reference line {line}: {message}")]
    ReferenceFormat {
        /// 1-based line of the table (1 = the header).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A reference value outside its state's bounds.
    #[error(
        "reference line {line}: {state} = {value} lies outside its bounds [{min}, {max}] of model `{model}`"
    )]
    ReferenceOutsideBox {
        /// 1-based line.
        line: usize,
        /// The model.
        model: &'static str,
        /// The state.
        state: &'static str,
        /// The value.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// A reference row no state within the bounds reaches.
    #[error(
        "reference line {line} (t = {t}): unreachable by model `{model}` within its bounds: the closest reachable endpoint is {closest:?}, {distance:.4} away (the first bad row)"
    )]
    ReferenceUnreachable {
        /// 1-based line.
        line: usize,
        /// Its time.
        t: f64,
        /// The model.
        model: &'static str,
        /// The closest endpoint found.
        closest: Vec<f64>,
        /// Its distance.
        distance: f64,
    },
}

fn initial<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>()
-> SVector<f64, NX> {
    SVector::from(M::INITIAL_STATE)
}

fn finite_or<const N: usize>(v: &SVector<f64, N>) -> Result<(), TaskError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(TaskError::NotFinite {
            target: v.as_slice().to_vec(),
        })
    }
}

impl<const NX: usize, const NU: usize, const NPOS: usize> Task<NX, NU, NPOS> {
    /// The reach task to an endpoint `target` (the paper's, for any model): the
    /// equilibrium of [`equilibrium::solve`] whose endpoint is `target`, closest to the
    /// initial state; endpoint states, if the model has them, inside their box. Run
    /// length 6 s, the paper's. Set-up code.
    ///
    /// # Errors
    /// [`TaskError::NotFinite`], [`TaskError::OutsideBox`], [`TaskError::Unreachable`] (with
    /// the closest reachable endpoint) or [`TaskError::NoEquilibrium`].
    pub fn reach_checked<M: DynamicsModel<NX, NU, NPOS>>(
        target: SVector<f64, NPOS>,
    ) -> Result<Self, TaskError> {
        finite_or(&target)?;
        let mut fixed = Vec::new();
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
                fixed.push((i, target[j]));
            }
        }
        let s = equilibrium::solve::<M, NX, NU, NPOS>(&Problem {
            fixed,
            target: Some(target),
            equilibrium: true,
            seed: initial::<M, NX, NU, NPOS>(),
            grid: true,
        });
        if s.target_distance > REACH_TOLERANCE {
            return Err(TaskError::Unreachable {
                model: M::NAME,
                target: target.as_slice().to_vec(),
                closest: M::endpoint(&s.x).as_slice().to_vec(),
                distance: s.target_distance,
            });
        }
        if s.f_residual > EQUILIBRIUM_TOLERANCE {
            return Err(no_equilibrium::<M, NX, NU, NPOS>(
                format!("target {:?}", target.as_slice()),
                &s,
            ));
        }
        Ok(Task {
            name: "reach".to_owned(),
            source: Source::Constant(Reference {
                x: s.x,
                u: s.u,
                endpoint: target,
            }),
            measure: Measure::Endpoint,
            duration: 6.0,
            warnings: Vec::new(),
            start: initial::<M, NX, NU, NPOS>(),
        })
    }

    /// A goal over named states (`theta = 0`, `x = 2, y = 1`): the states not named are
    /// free, set by the equilibrium closest to the initial state; the input is the
    /// equilibrium input. The error measures the named states. Run length 6 s.
    ///
    /// # Errors
    /// [`TaskError::UnknownState`], [`TaskError::BadGoal`], [`TaskError::NotFinite`],
    /// [`TaskError::GoalOutsideBox`] or [`TaskError::NoEquilibrium`].
    pub fn goal_checked<M: DynamicsModel<NX, NU, NPOS>>(
        goal: &[(&str, f64)],
    ) -> Result<Self, TaskError> {
        if goal.is_empty() {
            return Err(TaskError::BadGoal(
                "name at least one state, as NAME=VALUE".to_owned(),
            ));
        }
        let mut fixed = Vec::new();
        let mut mask = [false; NX];
        for &(name, value) in goal {
            let Some(i) = M::STATE_NAMES.iter().position(|s| *s == name) else {
                return Err(TaskError::UnknownState {
                    model: M::NAME,
                    name: name.to_owned(),
                    states: M::STATE_NAMES.join(", "),
                });
            };
            if mask[i] {
                return Err(TaskError::BadGoal(format!("`{name}` is named twice")));
            }
            if !value.is_finite() {
                return Err(TaskError::NotFinite {
                    target: goal.iter().map(|g| g.1).collect(),
                });
            }
            if !(M::STATE_MIN[i]..=M::STATE_MAX[i]).contains(&value) {
                return Err(TaskError::GoalOutsideBox {
                    model: M::NAME,
                    state: M::STATE_NAMES[i],
                    value,
                    min: M::STATE_MIN[i],
                    max: M::STATE_MAX[i],
                });
            }
            mask[i] = true;
            fixed.push((i, value));
        }
        let s = equilibrium::solve::<M, NX, NU, NPOS>(&Problem {
            fixed,
            target: None,
            equilibrium: true,
            seed: initial::<M, NX, NU, NPOS>(),
            grid: true,
        });
        let at = goal
            .iter()
            .map(|(n, v)| format!("{n}={v}"))
            .collect::<Vec<_>>()
            .join(",");
        if s.target_distance > REACH_TOLERANCE {
            return Err(TaskError::GoalUnreachable {
                model: M::NAME,
                goal: at,
                closest: M::endpoint(&s.x).as_slice().to_vec(),
                distance: s.target_distance,
            });
        }
        if s.f_residual > EQUILIBRIUM_TOLERANCE {
            return Err(no_equilibrium::<M, NX, NU, NPOS>(format!("goal {at}"), &s));
        }
        Ok(Task {
            name: "goal".to_owned(),
            source: Source::Constant(Reference {
                x: s.x,
                u: s.u,
                endpoint: M::endpoint(&s.x),
            }),
            measure: Measure::States(mask),
            duration: 6.0,
            warnings: Vec::new(),
            start: initial::<M, NX, NU, NPOS>(),
        })
    }

    /// Eq. 45's tracking task (a planar endpoint). For a model whose endpoint is a pair of
    /// states the path is written into them; otherwise it is solved every δ/4 for the
    /// other states (quasi-static: u_ref is the input closest to holding each point). A
    /// path that leaves the reachable set is a warning (the paper's own path ends 0.27 m
    /// outside its arm's reach). Run length 4 s.
    ///
    /// # Errors
    /// [`TaskError::TrackNotPlanar`].
    pub fn track_checked<M: DynamicsModel<NX, NU, NPOS>>() -> Result<Self, TaskError> {
        if NPOS != 2 {
            return Err(TaskError::TrackNotPlanar {
                model: M::NAME,
                npos: NPOS,
            });
        }
        let dt = M::SAMPLE_PERIOD / 4.0;
        let knots = (4.0 / dt).ceil() as usize;
        let mut ts = Vec::with_capacity(knots + 1);
        let mut refs = Vec::with_capacity(knots + 1);
        let mut seed = initial::<M, NX, NU, NPOS>();
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..=knots {
            let t = (i as f64 * dt).min(4.0);
            let target = eq45_point::<NPOS>(t);
            let fixed = M::POSITION_STATES
                .map(|pos| {
                    pos.iter()
                        .enumerate()
                        .map(|(j, &i)| (i, target[j]))
                        .collect()
                })
                .unwrap_or_default();
            let mut p = Problem {
                fixed,
                target: Some(target),
                equilibrium: false,
                seed,
                grid: false,
            };
            let mut s = equilibrium::solve::<M, NX, NU, NPOS>(&p);
            if s.target_distance > REACH_TOLERANCE {
                p.grid = true;
                s = equilibrium::solve::<M, NX, NU, NPOS>(&p);
            }
            if s.target_distance > worst.1 {
                worst = (t, s.target_distance);
            }
            seed = s.x;
            ts.push(t);
            refs.push(Reference {
                x: s.x,
                u: s.u,
                endpoint: target,
            });
        }
        let mut warnings = Vec::new();
        if worst.1 > REACH_TOLERANCE {
            warnings.push(format!(
                "task track: Eq. 45's path leaves the reach of model `{}`: {:.4} away at t = {:.3} s (the farthest point); the controller follows it as closely as it can",
                M::NAME,
                worst.1,
                worst.0
            ));
        }
        let source = match M::POSITION_STATES {
            // The paper's arm: the path exactly, the other states and u from the start.
            Some(pos) => Source::Eq45 {
                rest: Reference {
                    x: refs[0].x,
                    u: SVector::zeros(),
                    endpoint: refs[0].endpoint,
                },
                pos,
            },
            None => Source::Table { t: ts, knots: refs },
        };
        Ok(Task {
            name: "track".to_owned(),
            source,
            measure: Measure::Endpoint,
            duration: 4.0,
            warnings,
            start: initial::<M, NX, NU, NPOS>(),
        })
    }

    /// The model's task called `name` (`tasks` of its model.yaml), checked as
    /// [`Self::goal_checked`] or [`Self::reach_checked`], under its name and run length.
    ///
    /// # Errors
    /// [`TaskError::UnknownTask`], or the goal's or target's error.
    pub fn named<M: DynamicsModel<NX, NU, NPOS>>(name: &str) -> Result<Self, TaskError> {
        let Some(t) = M::TASKS.iter().find(|t| t.name == name) else {
            let mut known = vec!["reach", "track"];
            known.extend(M::TASKS.iter().map(|t| t.name));
            return Err(TaskError::UnknownTask {
                model: M::NAME,
                name: name.to_owned(),
                known: known.join(", "),
            });
        };
        let task = if !t.reference.is_empty() {
            Self::reference_checked::<M>(t.reference)?
        } else if t.goal.is_empty() {
            if t.target.len() != NPOS {
                // Codegen refuses this; a hand-written model may not.
                return Err(TaskError::BadGoal(format!(
                    "task `{}` of model `{}` has a target of {} coordinates; the endpoint has {NPOS}",
                    t.name,
                    M::NAME,
                    t.target.len()
                )));
            }
            Self::reach_checked::<M>(SVector::from_fn(|i, _| t.target[i]))?
        } else {
            Self::goal_checked::<M>(t.goal)?
        };
        let task = if t.start.is_empty() {
            task
        } else {
            task.with_start_checked::<M>(t.start)?
        };
        Ok(task.with_name(t.name).with_duration(t.duration))
    }

    /// A user's reference table: a header `t,NAME,…` naming states and/or the endpoint's
    /// coordinates (`endpoint_x`, `endpoint_y`, `endpoint_z`), one row per time (strictly
    /// increasing, from 0), linearly interpolated and held after the last row. Each row is
    /// solved for the states it does not name (from the previous row's solution). A value
    /// outside its bounds or an unreachable row is an error naming the first bad line; a
    /// state that must move faster than any input can move it is a warning. The error
    /// measures the named states (the endpoint when only it is named). Run length: the
    /// last row's time.
    ///
    /// # Errors
    /// [`TaskError::ReferenceFormat`], [`TaskError::ReferenceOutsideBox`] or
    /// [`TaskError::ReferenceUnreachable`].
    pub fn reference_checked<M: DynamicsModel<NX, NU, NPOS>>(csv: &str) -> Result<Self, TaskError> {
        const ENDPOINT: [&str; 3] = ["endpoint_x", "endpoint_y", "endpoint_z"];
        let fmt = |line: usize, message: String| TaskError::ReferenceFormat { line, message };
        let mut lines = csv
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, header)) = lines.next() else {
            return Err(fmt(
                1,
                "the table is empty (expected a header `t,NAME,...`)".to_owned(),
            ));
        };
        let cols: Vec<&str> = header.split(',').map(str::trim).collect();
        if cols.first() != Some(&"t") {
            return Err(fmt(
                1,
                format!("the first column must be `t`, not `{}`", cols[0]),
            ));
        }
        #[derive(Clone, Copy, PartialEq)]
        enum Col {
            State(usize),
            Endpoint(usize),
        }
        let mut map = Vec::new();
        for &c in &cols[1..] {
            let col = if let Some(i) = M::STATE_NAMES.iter().position(|s| *s == c) {
                Col::State(i)
            } else if let Some(j) = ENDPOINT[..NPOS].iter().position(|s| *s == c) {
                Col::Endpoint(j)
            } else {
                return Err(fmt(
                    1,
                    format!(
                        "unknown column `{c}`: model `{}` has states {} and endpoint coordinates {}",
                        M::NAME,
                        M::STATE_NAMES.join(", "),
                        ENDPOINT[..NPOS].join(", ")
                    ),
                ));
            };
            if map.contains(&col) {
                return Err(fmt(1, format!("column `{c}` appears twice")));
            }
            map.push(col);
        }
        if map.is_empty() {
            return Err(fmt(
                1,
                "name at least one state or endpoint coordinate after `t`".to_owned(),
            ));
        }
        let has_endpoint = map.iter().any(|c| matches!(c, Col::Endpoint(_)));
        let mut mask = [false; NX];
        for c in &map {
            if let Col::State(i) = c {
                mask[*i] = true;
            }
        }
        let rate = rate_bounds::<M, NX, NU, NPOS>();
        let mut ts: Vec<f64> = Vec::new();
        let mut refs: Vec<Reference<NX, NU, NPOS>> = Vec::new();
        let mut seed = initial::<M, NX, NU, NPOS>();
        let mut warnings = Vec::new();
        for (i, text) in lines {
            let line = i + 1;
            let vals: Vec<&str> = text.split(',').map(str::trim).collect();
            if vals.len() != cols.len() {
                return Err(fmt(
                    line,
                    format!("{} values, the header has {}", vals.len(), cols.len()),
                ));
            }
            let mut nums = Vec::with_capacity(vals.len());
            for (v, c) in vals.iter().zip(&cols) {
                match v.parse::<f64>() {
                    Ok(x) if x.is_finite() => nums.push(x),
                    _ => return Err(fmt(line, format!("`{c}` = `{v}` is not a finite number"))),
                }
            }
            let t = nums[0];
            if ts.is_empty() && t < 0.0 {
                return Err(fmt(line, format!("t = {t} is negative")));
            }
            if let Some(&last) = ts.last()
                && t <= last
            {
                return Err(fmt(
                    line,
                    format!("t = {t} does not increase (the row before has t = {last})"),
                ));
            }
            let mut fixed = Vec::new();
            let mut target = SVector::<f64, NPOS>::zeros();
            for (c, &v) in map.iter().zip(&nums[1..]) {
                match *c {
                    Col::State(s) => {
                        if !(M::STATE_MIN[s]..=M::STATE_MAX[s]).contains(&v) {
                            return Err(TaskError::ReferenceOutsideBox {
                                line,
                                model: M::NAME,
                                state: M::STATE_NAMES[s],
                                value: v,
                                min: M::STATE_MIN[s],
                                max: M::STATE_MAX[s],
                            });
                        }
                        fixed.push((s, v));
                    }
                    Col::Endpoint(j) => target[j] = v,
                }
            }
            let mut p = Problem {
                fixed,
                target: has_endpoint.then_some(target),
                equilibrium: false,
                seed,
                grid: refs.is_empty(),
            };
            let mut s = equilibrium::solve::<M, NX, NU, NPOS>(&p);
            if s.target_distance > REACH_TOLERANCE && !p.grid {
                p.grid = true;
                s = equilibrium::solve::<M, NX, NU, NPOS>(&p);
            }
            if s.target_distance > REACH_TOLERANCE {
                return Err(TaskError::ReferenceUnreachable {
                    line,
                    t,
                    model: M::NAME,
                    closest: M::endpoint(&s.x).as_slice().to_vec(),
                    distance: s.target_distance,
                });
            }
            if let (Some(&t0), Some(r0)) = (ts.last(), refs.last()) {
                for i in (0..NX).filter(|&i| mask[i]) {
                    let need = (s.x[i] - r0.x[i]).abs() / (t - t0);
                    if need > rate[i] * (1.0 + 1e-9) && warnings.len() < 5 {
                        warnings.push(format!(
                            "reference line {line} (t = {t}): {} must change at {need:.4}/s, faster than any input moves it within the bounds ({:.4}/s); the robot cannot follow it there",
                            M::STATE_NAMES[i],
                            rate[i]
                        ));
                    }
                }
            }
            seed = s.x;
            ts.push(t);
            refs.push(Reference {
                x: s.x,
                u: s.u,
                endpoint: if has_endpoint {
                    target
                } else {
                    M::endpoint(&s.x)
                },
            });
        }
        let Some(&end) = ts.last() else {
            return Err(fmt(2, "the table has a header but no rows".to_owned()));
        };
        let measure = if mask.iter().any(|&m| m) {
            Measure::States(mask)
        } else {
            Measure::Endpoint
        };
        Ok(Task {
            name: "reference".to_owned(),
            source: Source::Table { t: ts, knots: refs },
            measure,
            duration: end.max(M::SAMPLE_PERIOD),
            warnings,
            start: initial::<M, NX, NU, NPOS>(),
        })
    }
}

fn no_equilibrium<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    at: String,
    s: &equilibrium::Solution<NX, NU, NPOS>,
) -> TaskError {
    TaskError::NoEquilibrium {
        model: M::NAME,
        at,
        residual: s.f_residual,
        x: s.x.as_slice().to_vec(),
        u: s.u.as_slice().to_vec(),
    }
}

/// sup |f_i| over the box X × U, estimated from 4096 seeded samples and the corners of U at
/// the box centre: how fast state i can move at most.
fn rate_bounds<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>() -> SVector<f64, NX> {
    let mut rng = crate::rng::SplitMix64::new(0x7261_7465);
    let mut best = SVector::<f64, NX>::zeros();
    let lerp = |lo: f64, hi: f64, s: f64| lo + (hi - lo) * s;
    for _ in 0..4096 {
        let x = SVector::<f64, NX>::from_fn(|i, _| {
            lerp(M::STATE_MIN[i], M::STATE_MAX[i], rng.next_f64())
        });
        let u = SVector::<f64, NU>::from_fn(|j, _| {
            if rng.next_f64() < 0.5 {
                M::INPUT_MIN[j]
            } else {
                M::INPUT_MAX[j]
            }
        });
        best = best.sup(&M::f(&x, &u).abs());
    }
    best
}

/// The reachable endpoint closest to `target` and its distance (the projected solve of
/// [`equilibrium::solve`] without the equilibrium condition). Set-up code.
pub fn closest_reachable<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    target: &SVector<f64, NPOS>,
) -> (SVector<f64, NPOS>, f64) {
    let fixed = M::POSITION_STATES
        .map(|pos| {
            pos.iter()
                .enumerate()
                .map(|(j, &i)| (i, target[j].clamp(M::STATE_MIN[i], M::STATE_MAX[i])))
                .collect()
        })
        .unwrap_or_default();
    let s = equilibrium::solve::<M, NX, NU, NPOS>(&Problem {
        fixed,
        target: Some(*target),
        equilibrium: false,
        seed: initial::<M, NX, NU, NPOS>(),
        grid: true,
    });
    (M::endpoint(&s.x), s.target_distance)
}
