//! Why a task does not suit a model: the errors of every checked constructor, each naming
//! the flag's value, the bound or the state it breaks.

use super::*;

/// Why a task does not suit a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskError {
    /// An online parameter's name or value that the model does not take.
    #[error("parameters: {0}")]
    BadParameter(String),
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
