//! `models/<name>/model.yaml`: the schema, its loader and its validation.
//!
//! The schema is documented for users in `models/README.md`. Every error names the file,
//! the line and column, the field path and the offending value.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_saphyr::Spanned;

use crate::expr;

mod checks;
mod constraints;
mod names;
mod scalar;
pub use constraints::{ConstraintSpec, OnlineSpec, TaskParams, check_names, check_table};
use constraints::{RawConstraint, RawParam, RawTaskParams};
pub use names::{
    PYTHON_KEYWORDS, RESERVED_TASKS, RUST_KEYWORDS, is_identifier, module_name_problem,
};
pub use scalar::{RawWeight, Scalar};

/// One problem found in a `model.yaml`, with where it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// The YAML file.
    pub file: PathBuf,
    /// 1-based line, 0 when unknown.
    pub line: usize,
    /// 1-based column, 0 when unknown.
    pub column: usize,
    /// Dotted field path, e.g. `bounds.state.min[2]`.
    pub field: String,
    /// What is wrong, naming the value.
    pub message: String,
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}: ", self.file.display(), self.line, self.column)?;
        if !self.field.is_empty() {
            write!(f, "field `{}`: ", self.field)?;
        }
        f.write_str(&self.message)
    }
}

/// Why a `model.yaml` was rejected: every problem found, not just the first.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// The file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The YAML is malformed or does not match the schema, or values are inconsistent.
    #[error("{}", .0.iter().map(ToString::to_string).collect::<Vec<_>>().join("\n"))]
    Invalid(Vec<Diagnostic>),
}

type SVec<T> = Spanned<Vec<Spanned<T>>>;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    name: Spanned<String>,
    #[serde(default)]
    description: String,
    sample_period: Spanned<Scalar>,
    horizon: Spanned<i64>,
    #[serde(default)]
    parameters: BTreeMap<String, Spanned<RawParam>>,
    #[serde(default)]
    constraints: BTreeMap<String, Spanned<RawConstraint>>,
    states: SVec<String>,
    inputs: SVec<String>,
    bounds: RawBounds,
    weights: RawWeights,
    disturbance_bound: Spanned<Scalar>,
    #[serde(default)]
    endpoint: Option<RawEndpoint>,
    initial_state: SVec<Scalar>,
    #[serde(default)]
    safe_input: Option<SVec<Scalar>>,
    #[serde(default)]
    tasks: BTreeMap<String, Spanned<RawTask>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTask {
    #[serde(default)]
    description: String,
    #[serde(default)]
    goal: Option<BTreeMap<String, Spanned<Scalar>>>,
    #[serde(default)]
    target: Option<SVec<Scalar>>,
    #[serde(default)]
    reference: Option<Spanned<String>>,
    #[serde(default)]
    start: Option<BTreeMap<String, Spanned<Scalar>>>,
    #[serde(default)]
    parameters: Option<Spanned<RawTaskParams>>,
    duration: Spanned<Scalar>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBounds {
    state: RawBox,
    input: RawBox,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBox {
    min: SVec<Scalar>,
    max: SVec<Scalar>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWeights {
    state: SVec<RawWeight>,
    input: SVec<RawWeight>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEndpoint {
    states: SVec<String>,
}

/// The bound entry that takes its value from model.py's `limits(p)` (a URDF's joint limits).
pub const URDF_BOUND: &str = "urdf";

/// model.py's `limits(p)`: state or input name → [lower, upper].
pub type ModelLimits = BTreeMap<String, [f64; 2]>;

/// A validated model description: every expression evaluated, every dimension checked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelSpec {
    /// Model name (the folder name under `models/`).
    pub name: String,
    /// Free text.
    pub description: String,
    /// Sample period δ in seconds.
    pub sample_period: f64,
    /// Prediction horizon N in samples.
    pub horizon: usize,
    /// Parameters by name, sorted by name (the order of the CasADi parameter vector);
    /// an online parameter's value is its nominal one.
    pub parameters: Vec<(String, f64)>,
    /// The online parameters (`{value, online: [lo, hi]}`), in parameter order.
    pub online: Vec<OnlineSpec>,
    /// model.yaml's `constraints`: how each named constraint of model.py is kept (a name
    /// model.py defines but this leaves out is hard).
    pub constraints: Vec<ConstraintSpec>,
    /// State names.
    pub states: Vec<String>,
    /// Input names.
    pub inputs: Vec<String>,
    /// Lower state bounds.
    pub state_min: Vec<f64>,
    /// Upper state bounds.
    pub state_max: Vec<f64>,
    /// Lower input bounds.
    pub input_min: Vec<f64>,
    /// Upper input bounds.
    pub input_max: Vec<f64>,
    /// State weights; `None` is a free dimension.
    pub state_weights: Vec<Option<f64>>,
    /// Input weights; `None` is a free dimension.
    pub input_weights: Vec<Option<f64>>,
    /// Bound η₁ on the external disturbance, ‖e(t)‖ ≤ η₁.
    pub disturbance_bound: f64,
    /// Indices of the states that carry the endpoint position (empty: it is not a state).
    pub position_states: Vec<usize>,
    /// Initial state; `None` entries are endpoint states filled in from `endpoint(x0)`.
    pub initial_state: Vec<Option<f64>>,
    /// The input a fail-safe applies when the controller cannot be trusted (the link is lost,
    /// the solver keeps missing): `safe_input` of model.yaml, zero by default (zero velocity
    /// for a velocity-driven robot), inside the input box.
    pub safe_input: Vec<f64>,
    /// The model's named tasks, sorted by name.
    pub tasks: Vec<TaskSpec>,
    /// Some bound is `urdf` (model.py's `limits(p)`): until resolved with the limits
    /// ([`parse_with_limits`]), those bounds are infinite.
    pub bounds_from_model: bool,
}

/// A named task of `model.yaml`: a goal over named states, an endpoint target, or a
/// reference table (a CSV file beside `model.yaml`, as `smpc --reference` reads it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskSpec {
    /// Name (`smpc … --task NAME`).
    pub name: String,
    /// Free text.
    pub description: String,
    /// Goal values by state index.
    pub goal: Vec<(usize, f64)>,
    /// Endpoint target (its length is checked against the endpoint once it is known).
    pub target: Vec<f64>,
    /// The reference table's text (empty for a goal or a target); its header was checked
    /// here, its rows are checked against the model when the task is made.
    pub reference: String,
    /// Where the run starts, by state index (empty: the model's initial state).
    pub start: Vec<(usize, f64)>,
    /// Its online parameters' values or schedule (none: their nominal values).
    pub parameters: TaskParams,
    /// Run length \[s\].
    pub duration: f64,
    /// The line of the task in `model.yaml` (for later errors).
    pub line: usize,
}

impl ModelSpec {
    /// Number of states.
    pub fn nx(&self) -> usize {
        self.states.len()
    }
    /// Number of inputs.
    pub fn nu(&self) -> usize {
        self.inputs.len()
    }
    /// Number of parameters.
    pub fn np(&self) -> usize {
        self.parameters.len()
    }
}

struct Ctx<'a> {
    file: &'a Path,
    /// Where files named in the YAML (reference tables) are read from.
    dir: &'a Path,
    diags: Vec<Diagnostic>,
}

/// Loads and validates `path`; `expected_name` is the folder name the file lives in.
///
/// # Errors
/// [`SpecError::Invalid`] with every problem found, each naming line, field and value.
pub fn load(path: &Path, expected_name: &str) -> Result<ModelSpec, SpecError> {
    let text = std::fs::read_to_string(path).map_err(|source| SpecError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_in(
        &text,
        path,
        path.parent().unwrap_or_else(|| Path::new(".")),
        expected_name,
    )
}

/// Parses and validates YAML text (see [`load`]).
///
/// # Errors
/// As [`load`].
pub fn parse(text: &str, path: &Path, expected_name: &str) -> Result<ModelSpec, SpecError> {
    parse_in(
        text,
        path,
        path.parent().unwrap_or_else(|| Path::new(".")),
        expected_name,
    )
}

/// [`parse`] with the files the YAML names (reference tables) read from `dir`, while
/// diagnostics name `path` as given (a path relative to the workspace, say).
///
/// # Errors
/// As [`load`].
pub fn parse_in(
    text: &str,
    path: &Path,
    dir: &Path,
    expected_name: &str,
) -> Result<ModelSpec, SpecError> {
    parse_with_limits(text, path, dir, expected_name, None)
}

/// [`parse_in`] with the `urdf` bound entries filled from `limits` (model.py's
/// `limits(p)`, which the CasADi stage records in the IR); with `None` they are unbounded
/// and [`ModelSpec::bounds_from_model`] says that they must be resolved.
///
/// # Errors
/// As [`load`], and a `urdf` entry whose state or input `limits` does not bound.
pub fn parse_with_limits(
    text: &str,
    path: &Path,
    dir: &Path,
    expected_name: &str,
    limits: Option<&ModelLimits>,
) -> Result<ModelSpec, SpecError> {
    let raw: RawModel = serde_saphyr::from_str(text).map_err(|e| {
        let (line, column) = e
            .location()
            .map_or((0, 0), |l| (l.line() as usize, l.column() as usize));
        SpecError::Invalid(vec![Diagnostic {
            file: path.to_owned(),
            line,
            column,
            field: String::new(),
            message: first_line_message(&e.to_string()),
        }])
    })?;
    let mut cx = Ctx {
        file: path,
        dir,
        diags: Vec::new(),
    };

    if raw.name.value != expected_name {
        cx.err(
            &raw.name,
            "name",
            format!(
                "`{}` differs from the folder name `{expected_name}`",
                raw.name.value
            ),
        );
    }
    if let Some(problem) = module_name_problem(&raw.name.value) {
        cx.err(&raw.name, "name", problem);
    }
    let mut vars = BTreeMap::new();
    let mut parameters = Vec::new();
    let mut online = Vec::new();
    // Generated `Params` fields are the lower-cased names: two names that fold together
    // (acados' `M` and `m`) would be one field.
    let mut fields: BTreeMap<String, String> = BTreeMap::new();
    for (k, v) in &raw.parameters {
        let field = format!("parameters.{k}");
        if !is_identifier(k) || matches!(k.as_str(), "pi" | "e") {
            cx.err(
                v,
                &field,
                format!("`{k}` is not a valid parameter name (ASCII letters, digits, `_`, not starting with a digit; not `pi` or `e`)"),
            );
            continue;
        }
        let lower = k.to_ascii_lowercase();
        if PYTHON_KEYWORDS.contains(&k.as_str()) {
            cx.err(
                v,
                &field,
                format!("`{k}` is a Python keyword, so `model.py` cannot read it as `p.{k}`; rename it (e.g. `{lower}_`)"),
            );
            continue;
        }
        if RUST_KEYWORDS.contains(&lower.as_str()) {
            cx.err(
                v,
                &field,
                format!("`{k}` becomes the Rust field `Params::{lower}`, and `{lower}` is a Rust keyword; rename it (e.g. `{lower}_`)"),
            );
            continue;
        }
        if let Some(other) = fields.get(&lower) {
            cx.err(
                v,
                &field,
                format!("`{k}` and `{other}` both become the Rust field `Params::{lower}` (fields are lower-cased); rename one (e.g. `{lower}_cart`, `{lower}_pole`)"),
            );
            continue;
        }
        fields.insert(lower, k.clone());
        // Parameters may use constants but not each other, so their order never matters.
        let (value, range) = match &v.value {
            RawParam::Constant(c) => (c.clone(), None),
            RawParam::Online { value, online } => (value.clone(), Some(online)),
        };
        let value = Spanned {
            value,
            referenced: v.referenced,
            defined: v.defined,
        };
        if let Some(x) = cx.scalar(&value, &field, &BTreeMap::new()) {
            if let Some(range) = range
                && let Some((min, max)) = cx.online_range(v, k, x, range)
            {
                online.push(OnlineSpec {
                    name: k.clone(),
                    index: parameters.len(),
                    min,
                    max,
                });
            }
            vars.insert(k.clone(), x);
            parameters.push((k.clone(), x));
        }
    }
    if !cx.diags.is_empty() {
        // Every later expression may use the parameters: report only the root cause.
        return Err(SpecError::Invalid(cx.diags));
    }
    let sample_period = cx.scalar(&raw.sample_period, "sample_period", &vars);
    if let Some(d) = sample_period
        && d <= 0.0
    {
        cx.err(
            &raw.sample_period,
            "sample_period",
            format!("{d} must be > 0"),
        );
    }
    let horizon = raw.horizon.value;
    if horizon < 1 {
        cx.err(&raw.horizon, "horizon", format!("{horizon} must be >= 1"));
    }
    let disturbance_bound = cx.scalar(&raw.disturbance_bound, "disturbance_bound", &vars);
    if let Some(e) = disturbance_bound
        && e < 0.0
    {
        cx.err(
            &raw.disturbance_bound,
            "disturbance_bound",
            format!("{e} must be >= 0"),
        );
    }

    let states = cx.names(&raw.states, "states");
    let inputs = cx.names(&raw.inputs, "inputs");
    let state_min = cx.bound_vector(
        &raw.bounds.state.min,
        "bounds.state.min",
        &states,
        "state",
        &vars,
        limits,
        0,
    );
    let state_max = cx.bound_vector(
        &raw.bounds.state.max,
        "bounds.state.max",
        &states,
        "state",
        &vars,
        limits,
        1,
    );
    let input_min = cx.bound_vector(
        &raw.bounds.input.min,
        "bounds.input.min",
        &inputs,
        "input",
        &vars,
        limits,
        0,
    );
    let input_max = cx.bound_vector(
        &raw.bounds.input.max,
        "bounds.input.max",
        &inputs,
        "input",
        &vars,
        limits,
        1,
    );
    let urdf = Scalar::Expr(URDF_BOUND.to_owned());
    let bounds_from_model = [
        &raw.bounds.state.min,
        &raw.bounds.state.max,
        &raw.bounds.input.min,
        &raw.bounds.input.max,
    ]
    .iter()
    .any(|v| v.value.iter().any(|s| s.value == urdf));
    if let (Some(lo), Some(hi)) = (&state_min, &state_max) {
        cx.min_max(&raw.bounds.state, "bounds.state", &states, lo, hi);
    }
    if let (Some(lo), Some(hi)) = (&input_min, &input_max) {
        cx.min_max(&raw.bounds.input, "bounds.input", &inputs, lo, hi);
    }
    let state_weights = cx.weights(&raw.weights.state, "weights.state", &states, "state", &vars);
    let input_weights = cx.weights(&raw.weights.input, "weights.input", &inputs, "input", &vars);

    let mut position_states = Vec::new();
    if let Some(ep) = &raw.endpoint {
        for (i, n) in ep.states.value.iter().enumerate() {
            match states.iter().position(|s| *s == n.value) {
                Some(k) if !position_states.contains(&k) => position_states.push(k),
                Some(_) => cx.err(
                    n,
                    format!("endpoint.states[{i}]"),
                    format!("`{}` listed twice", n.value),
                ),
                None => cx.err(
                    n,
                    format!("endpoint.states[{i}]"),
                    format!(
                        "`{}` is not a state (states: {})",
                        n.value,
                        states.join(", ")
                    ),
                ),
            }
        }
        if ep.states.value.is_empty() {
            cx.err(
                &ep.states,
                "endpoint.states",
                "must list at least one state (or omit `endpoint`)",
            );
        }
    }

    let mut initial_state = Vec::new();
    if raw.initial_state.value.len() != states.len() {
        cx.err(
            &raw.initial_state,
            "initial_state",
            format!(
                "expected {} values (one per state: {}), got {}",
                states.len(),
                states.join(", "),
                raw.initial_state.value.len()
            ),
        );
    } else {
        for (i, s) in raw.initial_state.value.iter().enumerate() {
            let field = format!("initial_state[{i}]");
            if s.value == Scalar::Expr("endpoint".to_owned()) {
                if position_states.contains(&i) {
                    initial_state.push(None);
                } else {
                    cx.err(
                        s,
                        &field,
                        format!(
                            "`endpoint` is allowed only for endpoint states, not `{}`",
                            states[i]
                        ),
                    );
                }
                continue;
            }
            match cx.scalar(s, &field, &vars) {
                Some(x) => {
                    if let (Some(lo), Some(hi)) = (&state_min, &state_max)
                        && !(lo[i]..=hi[i]).contains(&x)
                    {
                        cx.err(
                            s,
                            &field,
                            format!(
                                "{x} for `{}` lies outside its bounds [{}, {}]",
                                states[i], lo[i], hi[i]
                            ),
                        );
                    }
                    initial_state.push(Some(x));
                }
                None => initial_state.push(None),
            }
        }
    }

    let safe_input = cx.safe_input(
        raw.safe_input.as_ref(),
        &raw.inputs,
        &inputs,
        input_min.as_deref().zip(input_max.as_deref()),
        &vars,
    );

    let tasks = cx.tasks(&raw.tasks, &states, &vars, &online);
    let constraints = cx.constraints(&raw.constraints, &vars);

    if !cx.diags.is_empty() {
        return Err(SpecError::Invalid(cx.diags));
    }
    // Every `None` below was reported above, so these are all present.
    let (Some(sample_period), Some(disturbance_bound)) = (sample_period, disturbance_bound) else {
        return Err(missing(path));
    };
    let (Some(state_min), Some(state_max), Some(input_min), Some(input_max)) =
        (state_min, state_max, input_min, input_max)
    else {
        return Err(missing(path));
    };
    let (Some(state_weights), Some(input_weights)) = (state_weights, input_weights) else {
        return Err(missing(path));
    };
    Ok(ModelSpec {
        name: raw.name.value,
        description: raw.description,
        sample_period,
        horizon: usize::try_from(horizon).unwrap_or(1),
        parameters,
        online,
        constraints,
        states,
        inputs,
        state_min,
        state_max,
        input_min,
        input_max,
        state_weights,
        input_weights,
        disturbance_bound,
        position_states,
        initial_state,
        safe_input,
        tasks,
        bounds_from_model,
    })
}

fn missing(path: &Path) -> SpecError {
    SpecError::Invalid(vec![Diagnostic {
        file: path.to_owned(),
        line: 0,
        column: 0,
        field: String::new(),
        message: "internal: a value was missing without a diagnostic".to_owned(),
    }])
}

/// serde-saphyr's message is `error: line L column C: message` followed by a source
/// snippet; we print our own `file:line:col` prefix, so keep the message and the snippet.
fn first_line_message(full: &str) -> String {
    let mut lines = full.lines();
    let first = lines.next().unwrap_or_default();
    let msg = first
        .split_once(": ")
        .and_then(|(_, rest)| rest.split_once(": ").map(|(_, m)| m))
        .unwrap_or(first);
    let snippet: Vec<&str> = lines
        .filter(|l| !l.trim_start().starts_with("-->"))
        .collect();
    if snippet.is_empty() {
        msg.to_owned()
    } else {
        format!("{msg}\n{}", snippet.join("\n"))
    }
}
