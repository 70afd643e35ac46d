//! Run recordings as MCAP (`--mcap FILE` on `simulate`, `run` and `demo`), for Foxglove and
//! the ROS 2 tooling: one JSON-encoded channel per quantity, each with a JSON Schema, so the
//! plots and the plan show without configuration.
//!
//! Channels (under `PREFIX`, empty for one run, `/<task>/<controller>` in `demo`'s file):
//!
//! | topic | one message per | fields |
//! |---|---|---|
//! | `PREFIX/state` | row of trajectory.csv (samples + 1) | `t`, `k`, `x` {state: value}, `endpoint` {x, y, z}, `pos_err`, `stage_cost` |
//! | `PREFIX/reference` | row | `t`, `k`, `endpoint` {x, y, z}, `x_ref` {state: value} |
//! | `PREFIX/input` | sample (the last row applies none) | `t`, `k`, `u` {input: value} |
//! | `PREFIX/solver` | sample | `t`, `k`, `solve_time_s` (null: no solve ended), `slack_used`, `fallback`, `failure` |
//! | `PREFIX/plan` | sample with a plan | `t`, `k`, `start_k`, `start_t`, `dt`, `x` [{state: value}, …] |
//! | `PREFIX/predicted_set` | sample with a prediction (smooth) | `t`, `k`, `for_k`, `for_t`, `x_hat` {state: value}, `radius` |
//! | `PREFIX/constraints` | row, for a model with named path constraints or online parameters | `t`, `k`, `g` {constraint: g}, `parameters` {name: value} (true values then) |
//!
//! Timestamps (log and publish time) are the samples' model time `t` in nanoseconds. Numbers
//! are written in Rust's shortest round-trip form, so they read back as the run's values
//! (those of trajectory.csv) exactly. The file is written aside and renamed into place.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use serde_json::{Map, Value, json};
use smooth_mpc_control::model::DynamicsModel;

use crate::sim::Run;

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file could not be created, written or renamed.
    #[error("--mcap {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("--mcap {path}: {source}")]
    Mcap {
        /// The path.
        path: String,
        /// The writer's error.
        source: mcap::McapError,
    },
    /// The run was not logged (its plans and predicted sets are missing).
    #[error("--mcap {0}: the run has no log of its plans (run it with a log horizon)")]
    NoLog(String),
}

/// The topics of one run, without their prefix.
pub const TOPICS: [&str; 6] = [
    "state",
    "reference",
    "input",
    "solver",
    "plan",
    "predicted_set",
];

fn named(names: &[&str], v: impl Iterator<Item = f64>) -> Value {
    Value::Object(
        names
            .iter()
            .zip(v)
            .map(|(n, x)| ((*n).to_owned(), json!(x)))
            .collect::<Map<_, _>>(),
    )
}

fn object_schema(props: &[(&str, Value)]) -> Value {
    let properties: Map<String, Value> = props
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect();
    json!({"type": "object", "properties": properties})
}

fn numbers(names: &[&str]) -> Value {
    object_schema(
        &names
            .iter()
            .map(|n| (*n, json!({"type": "number"})))
            .collect::<Vec<_>>(),
    )
}

/// The JSON Schemas of the six channels of model `M`, in [`TOPICS`] order.
fn schemas<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>()
-> [Value; 6] {
    let num = json!({"type": "number"});
    let int = json!({"type": "integer"});
    let axes = &["x", "y", "z"][..NPOS];
    let x = numbers(&M::STATE_NAMES);
    let head = [("t", num.clone()), ("k", int.clone())];
    let with = |rest: &[(&str, Value)]| {
        let all: Vec<(&str, Value)> = head.iter().cloned().chain(rest.iter().cloned()).collect();
        object_schema(&all)
    };
    [
        with(&[
            ("x", x.clone()),
            ("endpoint", numbers(axes)),
            ("pos_err", num.clone()),
            ("stage_cost", num.clone()),
        ]),
        with(&[("endpoint", numbers(axes)), ("x_ref", x.clone())]),
        with(&[("u", numbers(&M::INPUT_NAMES))]),
        with(&[
            ("solve_time_s", json!({"type": ["number", "null"]})),
            ("slack_used", json!({"type": "boolean"})),
            ("fallback", json!({"type": "boolean"})),
            ("failure", json!({"type": ["string", "null"]})),
        ]),
        with(&[
            ("start_k", int.clone()),
            ("start_t", num.clone()),
            ("dt", num.clone()),
            ("x", json!({"type": "array", "items": x.clone()})),
        ]),
        with(&[
            ("for_k", int),
            ("for_t", num.clone()),
            ("x_hat", x),
            ("radius", num),
        ]),
    ]
}

/// Writes `runs` (each with its topic prefix: `""`, or `/<task>/<controller>`) of model `M`
/// into the MCAP file `path`.
///
/// # Errors
/// [`RecordingError`] naming the file; a run without its log.
pub fn write_mcap<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    path: &Path,
    runs: &[(&str, &Run<NX, NU, NPOS>)],
) -> Result<(), RecordingError> {
    let shown = path.display().to_string();
    let name = path
        .file_name()
        .map_or_else(|| "run.mcap".into(), |n| n.to_string_lossy());
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let result = write_to::<M, NX, NU, NPOS>(&tmp, &shown, runs).and_then(|()| {
        std::fs::rename(&tmp, path).map_err(|source| RecordingError::Io {
            path: shown.clone(),
            source,
        })
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

fn write_to<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    file: &Path,
    shown: &str,
    runs: &[(&str, &Run<NX, NU, NPOS>)],
) -> Result<(), RecordingError> {
    let io = |source| RecordingError::Io {
        path: shown.to_owned(),
        source,
    };
    let mc = |source| RecordingError::Mcap {
        path: shown.to_owned(),
        source,
    };
    let out = std::fs::File::create(file).map_err(io)?;
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .library(format!("smooth-mpc {}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(out))
        .map_err(mc)?;
    let kinds = [
        "State",
        "Reference",
        "Input",
        "Solver",
        "Plan",
        "PredictedSet",
    ];
    let mut schema_ids = [0u16; 6];
    for ((id, kind), schema) in schema_ids
        .iter_mut()
        .zip(kinds)
        .zip(schemas::<M, NX, NU, NPOS>())
    {
        *id = w
            .add_schema(
                &format!("smooth_mpc.{}.{kind}", M::NAME),
                "jsonschema",
                schema.to_string().as_bytes(),
            )
            .map_err(mc)?;
    }
    let names = |v: Vec<&'static str>| -> Value {
        let props: Map<String, Value> = v
            .into_iter()
            .map(|n| (n.to_owned(), json!({"type": "number"})))
            .collect();
        json!({"type": "object", "properties": props})
    };
    let constrained = !M::PATH_CONSTRAINTS.is_empty() || !M::ONLINE_PARAMS.is_empty();
    let constraint_schema = if constrained {
        let schema = object_schema(&[
            ("t", json!({"type": "number"})),
            ("k", json!({"type": "integer"})),
            (
                "g",
                names(M::PATH_CONSTRAINTS.iter().map(|c| c.name).collect()),
            ),
            (
                "parameters",
                names(M::ONLINE_PARAMS.iter().map(|p| p.name).collect()),
            ),
        ]);
        Some(
            w.add_schema(
                &format!("smooth_mpc.{}.Constraints", M::NAME),
                "jsonschema",
                schema.to_string().as_bytes(),
            )
            .map_err(mc)?,
        )
    } else {
        None
    };
    let dt = M::SAMPLE_PERIOD;
    let axes = &["x", "y", "z"][..NPOS];
    for (prefix, run) in runs {
        let log = run
            .log
            .as_ref()
            .ok_or(RecordingError::NoLog(shown.to_owned()))?;
        let mut channels = [0u16; 6];
        let meta = BTreeMap::from([
            ("model".to_owned(), M::NAME.to_owned()),
            ("task".to_owned(), run.summary.task.clone()),
            ("controller".to_owned(), run.summary.controller.clone()),
        ]);
        for ((c, topic), schema) in channels.iter_mut().zip(TOPICS).zip(schema_ids) {
            *c = w
                .add_channel(schema, &format!("{prefix}/{topic}"), "json", &meta)
                .map_err(mc)?;
        }
        let constraint_channel = match constraint_schema {
            Some(schema) => Some(
                w.add_channel(schema, &format!("{prefix}/constraints"), "json", &meta)
                    .map_err(mc)?,
            ),
            None => None,
        };
        let mut constraint_seq = 0u32;
        let mut seq = [0u32; 6];
        let mut put = |w: &mut mcap::Writer<BufWriter<std::fs::File>>,
                       which: usize,
                       t: f64,
                       v: Value|
         -> Result<(), RecordingError> {
            let time = (t * 1e9).round().max(0.0) as u64;
            seq[which] += 1;
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channels[which],
                    sequence: seq[which],
                    log_time: time,
                    publish_time: time,
                },
                v.to_string().as_bytes(),
            )
            .map_err(mc)
        };
        let last = run.rows.len().saturating_sub(1);
        let (nc, np) = (M::PATH_CONSTRAINTS.len(), M::ONLINE_PARAMS.len());
        for (k, r) in run.rows.iter().enumerate() {
            let t = r.t;
            if let Some(channel) = constraint_channel {
                let g = run
                    .constraint_values
                    .get(k * nc..(k + 1) * nc)
                    .unwrap_or(&[]);
                let p = run
                    .parameter_values
                    .get(k * np..(k + 1) * np)
                    .unwrap_or(&[]);
                let v = json!({"t": t, "k": k,
                    "g": named(&M::PATH_CONSTRAINTS.iter().map(|c| c.name).collect::<Vec<_>>(), g.iter().copied()),
                    "parameters": named(&M::ONLINE_PARAMS.iter().map(|p| p.name).collect::<Vec<_>>(), p.iter().copied())});
                let time = (t * 1e9).round().max(0.0) as u64;
                constraint_seq += 1;
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence: constraint_seq,
                        log_time: time,
                        publish_time: time,
                    },
                    v.to_string().as_bytes(),
                )
                .map_err(mc)?;
            }
            put(
                &mut w,
                0,
                t,
                json!({"t": t, "k": k, "x": named(&M::STATE_NAMES, r.x.iter().copied()),
                       "endpoint": named(axes, r.pos.iter().copied()),
                       "pos_err": r.pos_err, "stage_cost": r.stage_cost}),
            )?;
            put(
                &mut w,
                1,
                t,
                json!({"t": t, "k": k, "endpoint": named(axes, r.reference.iter().copied()),
                       "x_ref": named(&M::STATE_NAMES, r.x_ref.iter().copied())}),
            )?;
            if k == last {
                break;
            }
            put(
                &mut w,
                2,
                t,
                json!({"t": t, "k": k, "u": named(&M::INPUT_NAMES, r.u.iter().copied())}),
            )?;
            put(
                &mut w,
                3,
                t,
                json!({"t": t, "k": k, "solve_time_s": r.solve_time, "slack_used": r.slack_used,
                       "fallback": r.failure.is_some(),
                       "failure": r.failure.map(|f| f.to_string())}),
            )?;
            if let Some((start, states)) = log.plan(k) {
                let x: Vec<Value> = states
                    .iter()
                    .map(|s| named(&M::STATE_NAMES, s.iter().copied()))
                    .collect();
                put(
                    &mut w,
                    4,
                    t,
                    json!({"t": t, "k": k, "start_k": start, "start_t": start as f64 * dt,
                           "dt": dt, "x": x}),
                )?;
            }
            if let Some(Some(p)) = log.predictions.get(k) {
                put(
                    &mut w,
                    5,
                    t,
                    json!({"t": t, "k": k, "for_k": p.k, "for_t": p.k as f64 * dt,
                           "x_hat": named(&M::STATE_NAMES, p.x_hat.iter().copied()),
                           "radius": p.radius}),
                )?;
            }
        }
    }
    w.finish().map_err(mc)?;
    let inner = w.into_inner();
    inner
        .into_inner()
        .map_err(|e| io(e.into_error()))?
        .sync_all()
        .map_err(io)?;
    Ok(())
}
