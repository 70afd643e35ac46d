//! `smooth_mpc._native`: the native module under the Python package `smooth_mpc`
//! (`python/smooth_mpc/`, which adds keyword arguments, numpy/pandas results and the Ray
//! campaign over it).
//!
//! Every call goes through the same application layer as the `smpc` binary
//! ([`smooth_mpc_runtime::cli`]): the Python package turns its keyword arguments into the
//! command line's flags, which are parsed by `smpc`'s own clap definition and checked by
//! its own `prepare`, so a bad argument raises `ValueError` with the message `smpc` prints
//! (without its `error: ` prefix), and a run gives the trajectory `smpc simulate` gives.
//! Solves and runs release the GIL.
//!
//! Error mapping: bad arguments (clap's, `prepare`'s) → `ValueError`; a run that fails or
//! has more failed solves than `--allow-failures` lets pass → `RuntimeError`.

// PyO3's `#[pymodule]`, `#[pyclass]` and `#[pymethods]` expand to the FFI glue of the
// CPython API, which is `unsafe` code; this crate writes none of its own.
#![allow(unsafe_code)]

use std::marker::PhantomData;

use clap::Parser as _;
use nalgebra::SVector;
use numpy::{PyArray1, PyReadonlyArray1, PyUntypedArrayMethods as _};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use smooth_mpc_runtime::cli::campaign::CampaignArgs;
use smooth_mpc_runtime::cli::simulate::SimArgs;
use smooth_mpc_runtime::cli::{self, Cli, Cmd};
use smooth_mpc_runtime::controller::Retarget;
use smooth_mpc_runtime::model::{DynamicsModel, ModelInfo};
use smooth_mpc_runtime::plant::Plant;
use smooth_mpc_runtime::predict::{STATE_TOLERANCE, StatePredictor};

mod plant;
mod stepper;
use plant::PyPlant;
use stepper::{Retargeting, Stepper, controller_model};

/// Why a call failed, before it becomes a Python exception (built without the GIL).
#[derive(Debug)]
enum Fail {
    /// A bad argument: `ValueError`.
    Value(String),
    /// A run that failed: `RuntimeError`.
    Runtime(String),
}

impl Fail {
    fn value(e: &anyhow::Error) -> Self {
        Fail::Value(format!("{e:#}"))
    }

    fn runtime(e: &anyhow::Error) -> Self {
        Fail::Runtime(format!("{e:#}"))
    }
}

impl From<Fail> for PyErr {
    fn from(f: Fail) -> PyErr {
        match f {
            Fail::Value(m) => PyValueError::new_err(m),
            Fail::Runtime(m) => PyRuntimeError::new_err(m),
        }
    }
}

/// `smpc ARGV…` parsed by the binary's own definition; clap's message (its `error: `
/// prefix and colours removed) on failure.
fn parse(argv: &[String]) -> Result<Cli, Fail> {
    Cli::try_parse_from(std::iter::once("smpc").chain(argv.iter().map(String::as_str))).map_err(
        |e| {
            let text = e.render().to_string();
            Fail::Value(
                text.trim_end()
                    .strip_prefix("error: ")
                    .unwrap_or(text.trim_end())
                    .to_owned(),
            )
        },
    )
}

fn sim_args(argv: &[String], reference_text: Option<String>) -> Result<SimArgs, Fail> {
    match parse(argv)?.cmd {
        Cmd::Simulate(mut a) => {
            if reference_text.is_some() {
                a.c.reference = None;
                a.c.reference_text = reference_text;
            }
            Ok(a)
        }
        _ => Err(Fail::Value(
            "expected the arguments of `smpc simulate`".to_owned(),
        )),
    }
}

fn info(name: &str) -> Result<&'static ModelInfo, Fail> {
    smooth_mpc_runtime::model(name).map_err(|e| Fail::Value(e.to_string()))
}

fn dispatch<T>(name: &str, r: Option<Result<T, Fail>>) -> Result<T, Fail> {
    r.unwrap_or_else(|| Err(Fail::Value(format!("unknown model `{name}`"))))
}

// ---------------------------------------------------------------------------------------
// models, check

fn safe_input<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>() -> Vec<f64> {
    M::SAFE_INPUT.to_vec()
}

fn initial_state<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>() -> Vec<f64> {
    M::INITIAL_STATE.to_vec()
}

/// The built-in models as a JSON list (name, description, dims, names, bounds, tasks,
/// parameters, safe input, initial state).
#[pyfunction]
fn models_json() -> String {
    let list: Vec<serde_json::Value> = smooth_mpc_runtime::models::MODELS
        .iter()
        .map(|m| {
            serde_json::json!({
                "name": m.name,
                "description": m.description,
                "nx": m.nx,
                "nu": m.nu,
                "npos": m.npos,
                "horizon": m.horizon,
                "sample_period": m.sample_period,
                "disturbance_bound": m.disturbance_bound,
                "state_names": m.state_names,
                "input_names": m.input_names,
                "state_min": m.state_min,
                "state_max": m.state_max,
                "input_min": m.input_min,
                "input_max": m.input_max,
                "tasks": m.tasks.iter().map(|t| t.name).collect::<Vec<_>>(),
                "parameters": m
                    .param_names
                    .iter()
                    .zip(m.param_values)
                    .map(|(n, v)| ((*n).to_owned(), serde_json::json!(v)))
                    .collect::<serde_json::Map<_, _>>(),
                "safe_input": smooth_mpc_runtime::models::dispatch_model!(m.name, safe_input),
                "initial_state": smooth_mpc_runtime::models::dispatch_model!(m.name, initial_state),
            })
        })
        .collect();
    serde_json::Value::Array(list).to_string()
}

/// `smpc check --model MODEL --m M --json`, the same text.
#[pyfunction]
fn check_json(py: Python<'_>, model: String, m: usize) -> PyResult<String> {
    py.detach(|| {
        let report = cli::check::check_report(&model, m).map_err(|e| Fail::value(&e))?;
        serde_json::to_string_pretty(&report).map_err(|e| Fail::Runtime(e.to_string()))
    })
    .map_err(PyErr::from)
}

// ---------------------------------------------------------------------------------------
// simulate

fn simulate_model<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SimArgs,
    write: bool,
) -> Result<(String, String), Fail> {
    let p = cli::prepare::<M, NX, NU, NPOS>(&a.c).map_err(|e| Fail::value(&e))?;
    a.c.faults.faults().map_err(|e| Fail::value(&e))?;
    let mut plant = cli::sim_plant::<M, NX, NU, NPOS>(&p);
    let run = cli::run_controller::<M, NX, NU, NPOS>(
        a.controller,
        &a.c,
        &p,
        &mut plant,
        true,
        a.mcap.is_some(),
    )
    .map_err(|e| Fail::runtime(&e))?;
    if write {
        smooth_mpc_runtime::output::write_run::<M, NX, NU, NPOS>(&a.c.out, &run)
            .map_err(|e| Fail::Runtime(e.to_string()))?;
    }
    if let Some(path) = &a.mcap {
        smooth_mpc_runtime::recording::write_mcap::<M, NX, NU, NPOS>(path, &[("", &run)])
            .map_err(|e| Fail::Runtime(e.to_string()))?;
    }
    cli::check_failures(&run.summary, a.c.allow_failures).map_err(|e| Fail::runtime(&e))?;
    let summary =
        serde_json::to_string_pretty(&run.summary).map_err(|e| Fail::Runtime(e.to_string()))?;
    Ok((
        summary,
        smooth_mpc_runtime::output::trajectory_csv::<M, NX, NU, NPOS>(&run),
    ))
}

/// `smpc simulate ARGV…`: (summary.json's text, trajectory.csv's text); the run files
/// are written under `--out` only when `write`.
#[pyfunction]
#[pyo3(signature = (argv, reference_text=None, write=false))]
fn simulate(
    py: Python<'_>,
    argv: Vec<String>,
    reference_text: Option<String>,
    write: bool,
) -> PyResult<(String, String)> {
    py.detach(|| {
        let a = sim_args(&argv, reference_text)?;
        info(&a.c.model)?;
        dispatch(
            &a.c.model,
            smooth_mpc_runtime::models::dispatch_model!(
                a.c.model.as_str(),
                simulate_model,
                &a,
                write
            ),
        )
    })
    .map_err(PyErr::from)
}

// ---------------------------------------------------------------------------------------
// campaign, merge

fn read_json(dir: &std::path::Path) -> Result<String, Fail> {
    let path = dir.join("campaign.json");
    std::fs::read_to_string(&path).map_err(|e| Fail::Runtime(format!("{}: {e}", path.display())))
}

/// `smpc campaign ARGV…` without its stdout: (campaign.json's text, runs made, wall time
/// in s, threads).
#[pyfunction]
fn campaign(py: Python<'_>, argv: Vec<String>) -> PyResult<(String, usize, f64, usize)> {
    py.detach(|| {
        let a: CampaignArgs = match parse(&argv)?.cmd {
            Cmd::Campaign(a) => a,
            _ => {
                return Err(Fail::Value(
                    "expected the arguments of `smpc campaign`".into(),
                ));
            }
        };
        let o = cli::campaign::run_campaign(&a).map_err(|e| Fail::value(&e))?;
        if let Some(e) = o.too_many_failures {
            return Err(Fail::runtime(&e));
        }
        Ok((read_json(&a.c.out)?, o.ran, o.wall_s, o.threads))
    })
    .map_err(PyErr::from)
}

/// `smpc campaign-merge SHARDS… --out OUT` without its stdout: campaign.json's text.
#[pyfunction]
fn merge(py: Python<'_>, shards: Vec<String>, out: String) -> PyResult<String> {
    py.detach(|| {
        let dirs: Vec<&std::path::Path> = shards.iter().map(std::path::Path::new).collect();
        let out = std::path::Path::new(&out);
        smooth_mpc_runtime::campaign::merge(&dirs, out).map_err(|e| Fail::Value(e.to_string()))?;
        read_json(out)
    })
    .map_err(PyErr::from)
}

// ---------------------------------------------------------------------------------------
// Controller

/// Failures of one kind.
#[derive(Debug, Clone)]
struct FailureKind {
    kind: String,
    count: usize,
    first_sample: usize,
}

/// What a controller did over its steps (`Controller.stats`).
#[derive(Debug, Default)]
struct Stats {
    steps: usize,
    /// Wall time of each step inside Rust (the controller's step alone) \[s\].
    step_times: Vec<f64>,
    solve_times: Vec<f64>,
    misses: usize,
    slack_uses: usize,
    fallbacks: usize,
    bad_measurements: usize,
    failures: Vec<FailureKind>,
}

/// A controller of a built-in model (see the Python class `smooth_mpc.Controller`).
#[pyclass(module = "smooth_mpc._native", name = "Controller")]
struct PyController {
    inner: Box<dyn Stepper>,
    info: &'static ModelInfo,
    kind: &'static str,
    budget: f64,
    x: Vec<f64>,
    u: Vec<f64>,
    stats: Stats,
}

/// `x` (a 1-D float array or a sequence of numbers) into `buf`, checked to have `n` finite
/// or non-finite values (non-finite ones are the caller's to handle).
fn read_vector(x: &Bound<'_, PyAny>, buf: &mut [f64], what: &str, names: &[&str]) -> PyResult<()> {
    let n = buf.len();
    let wrong = |len: usize| {
        PyValueError::new_err(format!(
            "{what} has {len} values; expected {n} ({})",
            names.join(", ")
        ))
    };
    if let Ok(a) = x.extract::<PyReadonlyArray1<'_, f64>>() {
        if a.len() != n {
            return Err(wrong(a.len()));
        }
        for (b, v) in buf.iter_mut().zip(a.as_array().iter()) {
            *b = *v;
        }
        return Ok(());
    }
    let v: Vec<f64> = x.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "{what}: expected a 1-D float array or a sequence of {n} numbers"
        ))
    })?;
    if v.len() != n {
        return Err(wrong(v.len()));
    }
    buf.copy_from_slice(&v);
    Ok(())
}

#[pymethods]
impl PyController {
    /// Builds the controller of `smpc simulate ARGV…` (its `--controller`, task and
    /// settings); `reference_text` is a reference table's CSV text.
    #[new]
    #[pyo3(signature = (argv, reference_text=None))]
    fn new(py: Python<'_>, argv: Vec<String>, reference_text: Option<String>) -> PyResult<Self> {
        let (inner, info, kind, budget) = py.detach(|| {
            let a = sim_args(&argv, reference_text)?;
            let info = info(&a.c.model)?;
            let (inner, budget) = dispatch(
                &a.c.model,
                smooth_mpc_runtime::models::dispatch_model!(
                    a.c.model.as_str(),
                    controller_model,
                    &a
                ),
            )?;
            Ok::<_, Fail>((inner, info, a.controller.name(), budget))
        })?;
        Ok(PyController {
            inner,
            info,
            kind,
            budget,
            x: vec![0.0; info.nx],
            u: vec![0.0; info.nu],
            stats: Stats::default(),
        })
    }

    /// The input for sample `k` at time `t` from the measured state `x`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        k: usize,
        t: f64,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        if !t.is_finite() {
            return Err(PyValueError::new_err(format!(
                "t = {t}: expected a finite time"
            )));
        }
        read_vector(x, &mut self.x, "x", self.info.state_names)?;
        let (inner, xs, us) = (&mut self.inner, &self.x, &mut self.u);
        let (s, took) = py.detach(|| {
            let started = std::time::Instant::now();
            let s = inner.step(k, t, xs, us);
            (s, started.elapsed().as_secs_f64())
        });
        let st = &mut self.stats;
        st.steps += 1;
        st.step_times.push(took);
        if let Some(time) = s.solve_time {
            st.solve_times.push(time);
            if time > self.budget {
                st.misses += 1;
            }
        }
        st.slack_uses += usize::from(s.slack_used);
        st.bad_measurements += usize::from(s.bad_measurement);
        if let Some(kind) = s.failure {
            st.fallbacks += 1;
            match st.failures.iter_mut().find(|f| f.kind == kind) {
                Some(f) => f.count += 1,
                None => st.failures.push(FailureKind {
                    kind,
                    count: 1,
                    first_sample: k,
                }),
            }
        }
        Ok(PyArray1::from_slice(py, &self.u))
    }

    /// The preparation phase of the next sample, once this sample's input is sent.
    fn prepare(&mut self, py: Python<'_>) {
        let inner = &mut self.inner;
        py.detach(|| inner.prepare());
    }

    /// The last predicted set: (sample, centre, radius), or None.
    fn prediction<'py>(&self, py: Python<'py>) -> Option<(usize, Bound<'py, PyArray1<f64>>, f64)> {
        self.inner
            .prediction()
            .map(|(k, x, r)| (k, PyArray1::from_slice(py, &x), r))
    }

    /// The robust guarantee as JSON (summary.json's `guarantee`), or None.
    fn guarantee_json(&self) -> Option<String> {
        self.inner.guarantee_json()
    }

    /// The statistics so far as JSON.
    fn stats_json(&self) -> String {
        let s = &self.stats;
        serde_json::json!({
            "steps": s.steps,
            "solves": s.solve_times.len(),
            "solve_times_s": s.solve_times,
            "step_times_s": s.step_times,
            "budget_s": self.budget,
            "misses": s.misses,
            "slack_uses": s.slack_uses,
            "fallbacks": s.fallbacks,
            "bad_measurements": s.bad_measurements,
            "failures": s.failures.iter().map(|f| serde_json::json!({
                "kind": f.kind, "count": f.count, "first_sample": f.first_sample
            })).collect::<Vec<_>>(),
        })
        .to_string()
    }

    /// The next solve fails (fault injection); the documented fallback runs.
    fn inject_solve_failure(&mut self) {
        self.inner.inject_solve_failure();
    }

    /// A goal over named states from the next solve on (`ValueError` with `smpc --goal`'s
    /// message when refused; the controller then keeps its task).
    fn set_goal(&mut self, py: Python<'_>, goal: Vec<(String, f64)>) -> PyResult<()> {
        let inner = &mut self.inner;
        py.detach(|| inner.retarget(Retargeting::Goal(&goal)))
            .map_err(PyValueError::new_err)
    }

    /// The endpoint's goal from the next solve on.
    fn set_target(&mut self, py: Python<'_>, target: Vec<f64>) -> PyResult<()> {
        let inner = &mut self.inner;
        py.detach(|| inner.retarget(Retargeting::Target(&target)))
            .map_err(PyValueError::new_err)
    }

    /// A reference table (CSV text) from the next solve on.
    fn set_reference(&mut self, py: Python<'_>, csv: String) -> PyResult<()> {
        let inner = &mut self.inner;
        py.detach(|| inner.retarget(Retargeting::Reference(&csv)))
            .map_err(PyValueError::new_err)
    }

    /// Values of online parameters held over the horizon from the next solve on
    /// (`ValueError` for a name that is not one or a value outside its range).
    fn set_parameters(&mut self, values: Vec<(String, f64)>) -> PyResult<()> {
        self.inner
            .retarget(Retargeting::Parameters(&values))
            .map_err(PyValueError::new_err)
    }

    /// The model's state names, in order.
    #[getter]
    fn state_names(&self) -> Vec<&'static str> {
        self.info.state_names.to_vec()
    }

    /// The model's input names, in order.
    #[getter]
    fn input_names(&self) -> Vec<&'static str> {
        self.info.input_names.to_vec()
    }

    /// `ideal`, `rti`, `time-triggered` or `smooth`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind
    }

    /// The model's name.
    #[getter]
    fn model(&self) -> &'static str {
        self.info.name
    }

    /// The sample period δ \[s\].
    #[getter]
    fn sample_period(&self) -> f64 {
        self.info.sample_period
    }
}

/// The native module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(models_json, m)?)?;
    m.add_function(wrap_pyfunction!(check_json, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(campaign, m)?)?;
    m.add_function(wrap_pyfunction!(merge, m)?)?;
    m.add_class::<PyController>()?;
    m.add_class::<PyPlant>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
