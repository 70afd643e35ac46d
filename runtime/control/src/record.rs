//! What a closed loop records, shared by the simulator ([`crate::sim`]) and the real-time
//! scheduler ([`crate::scheduler`]): per-sample rows, the run summary of `summary.json`, and
//! the preallocated [`Recorder`] both loops fill.

use crate::model::DynamicsModel;
use nalgebra::SVector;
use serde::Serialize;

use crate::controller::{Guarantee, Prediction};
use crate::task::Task;

/// One sample of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Row<const NX: usize, const NU: usize, const NPOS: usize> {
    /// Time \[s\].
    pub t: f64,
    /// State at t.
    pub x: SVector<f64, NX>,
    /// Input applied over [t, t + δ).
    pub u: SVector<f64, NU>,
    /// Endpoint at t.
    pub pos: SVector<f64, NPOS>,
    /// Reference endpoint at t.
    pub reference: SVector<f64, NPOS>,
    /// Reference state x_ref(t).
    pub x_ref: SVector<f64, NX>,
    /// ‖p(t) − p^T(t)‖.
    pub pos_err: f64,
    /// The task's error at t ([`Task::error`]: the endpoint's, or the named states').
    pub error: f64,
    /// ‖x − x_ref‖²_Q + ‖u − u_ref‖²_R with the model's weights (the controllers' stage
    /// cost; for the paper's arm 0.1‖p − p^T‖² + 0.01‖u‖², its J terms). The last row has
    /// no input and counts the state term only.
    pub stage_cost: f64,
    /// Wall time of a solve that ended at this sample.
    pub solve_time: Option<f64>,
    /// Wall time of the preparation phase run for this sample (RTI).
    pub preparation_time: Option<f64>,
    /// Whether that solve used the terminal slack.
    pub slack_used: bool,
    /// Why that solve failed (the documented fallback was applied), if it did.
    pub failure: Option<crate::controller::Failure>,
}

/// What a run logs beyond its rows, for a recording (`--mcap`): each sample's plan and
/// predicted set. Preallocated by [`Recorder::with_log`]; nothing is allocated per sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunLog<const NX: usize> {
    /// Per sample with an input, in order: (sample of the plan's stage 0, index of its
    /// first state in [`RunLog::states`], number of states); `None` without a plan.
    pub plans: Vec<Option<(usize, usize, usize)>>,
    /// The plans' states, one after the other.
    pub states: Vec<SVector<f64, NX>>,
    /// Per sample with an input: the predicted set the controller holds after it.
    pub predictions: Vec<Option<Prediction<NX>>>,
    /// States kept per plan (the horizon N + 1; a longer plan is cut there).
    pub plan_capacity: usize,
}

impl<const NX: usize> RunLog<NX> {
    /// The plan of the `i`-th sample with an input: the sample of its stage 0 and its states.
    pub fn plan(&self, i: usize) -> Option<(usize, &[SVector<f64, NX>])> {
        let (start, at, len) = (*self.plans.get(i)?)?;
        Some((start, &self.states[at..at + len]))
    }
}

/// Solve-time statistics \[s\].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SolveTimes {
    /// Median.
    pub median: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// `summary.json` of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// `ok`, or `error` for a run that ended early with an error: its figures cover the
    /// samples it recorded.
    pub status: String,
    /// The error that ended the run (`null` when `status` is `ok`).
    pub error: Option<String>,
    /// Model.
    pub model: String,
    /// Task.
    pub task: String,
    /// Controller.
    pub controller: String,
    /// The model's named constraints over the run, by name (left out without any).
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub constraints: std::collections::BTreeMap<String, ConstraintStats>,
    /// Disturbance seed.
    pub seed: u64,
    /// ‖p − p^T‖ at the end.
    pub final_pos_err: f64,
    /// RMS of ‖p − p^T‖ over the samples.
    pub rms_pos_err: f64,
    /// What the task's error measures: `endpoint`, or the named states.
    pub error_on: String,
    /// The task's error at the end.
    pub final_error: f64,
    /// RMS of the task's error over the samples.
    pub rms_error: f64,
    /// Σ_k ‖x_k − x_ref,k‖²_Q + ‖u_k − u_ref,k‖²_R: the same sum for every controller.
    pub total_cost: f64,
    /// Largest amount by which a state bound was exceeded (0 if none).
    pub max_state_violation: f64,
    /// Largest amount by which an input bound was exceeded (0 if none).
    pub max_input_violation: f64,
    /// Number of solves that finished.
    pub solves: usize,
    /// Their wall times.
    pub solve_time_s: SolveTimes,
    /// The wall times of the preparation phases (RTI: with the feedback's `solve_time_s`,
    /// the per-sample cost; `null` for controllers without one).
    pub preparation_time_s: Option<SolveTimes>,
    /// Samples whose answer was not ready (real-time runs; 0 in simulation).
    pub deadline_misses: usize,
    /// Solves that used the terminal slack.
    pub terminal_slack_used: usize,
    /// Solves that failed and fell back (injected failures included).
    pub fallbacks: usize,
    /// Solves that failed on their own (the `failures` not injected).
    pub failed_solves: usize,
    /// The failed solves by kind (status), each with its count and first sample.
    pub failures: Vec<FailureCount>,
    /// Predicted sets checked against the real state (smooth controller).
    pub predictions: usize,
    /// Fraction of them that contained the real state (1 when none were made).
    pub containment: f64,
    /// Largest ‖x − x̂‖ / r_m seen.
    pub worst_deviation_ratio: f64,
    /// The robust guarantee (smooth controller; `null` for the others).
    pub guarantee: Option<Guarantee>,
    /// Real-time statistics (`smpc run`; `null` in simulation).
    pub realtime: Option<RealtimeStats>,
    /// Measurements that were not finite and were replaced by the model's prediction.
    pub bad_measurements: usize,
    /// New tasks (goals) the controller took while the run went on (`--goal-at`, a
    /// [`crate::controller::retarget::TaskSource`]); from each on, the rows' error and
    /// cost are against the new goal.
    pub retargets: usize,
    /// New tasks the controller refused (it kept the task it had).
    pub retargets_refused: usize,
    /// Faults injected into the run.
    pub faults: Faults,
}

/// Failed solves of one kind in a run.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct FailureCount {
    /// The kind, e.g. `OCP 1 QpFailed(Infeasible)`, `OCP 2 Failed`, `injected failure`.
    pub kind: String,
    /// How many solves failed so.
    pub count: usize,
    /// The sample of the first.
    pub first_sample: usize,
    /// Injected by a fault (not the solver's doing).
    pub injected: bool,
}

/// Failure kinds told apart in a run; more are counted under the last one seen.
const FAILURE_KINDS: usize = 8;

/// A finished run.
#[derive(Debug, Clone)]
pub struct Run<const NX: usize, const NU: usize, const NPOS: usize> {
    /// Every sample.
    pub rows: Vec<Row<NX, NU, NPOS>>,
    /// The summary.
    pub summary: Summary,
    /// Each sample's plan and predicted set, when the loop was asked to log them.
    pub log: Option<RunLog<NX>>,
    /// The path constraints' values g at each row (row after row, one per
    /// [`DynamicsModel::PATH_CONSTRAINTS`], at the row's input and the parameters' true
    /// values then; empty without constraints).
    pub constraint_values: Vec<f64>,
    /// The online parameters' true values at each row (row after row, one per
    /// [`DynamicsModel::ONLINE_PARAMS`]).
    pub parameter_values: Vec<f64>,
}

/// One named constraint over a run (`summary.json`'s `constraints.<name>`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ConstraintStats {
    /// `hard` or `soft`.
    pub kind: &'static str,
    /// The largest violation max(0, g) over the plant's trajectory (terminal constraints:
    /// at its last state).
    pub max_violation: f64,
    /// The smallest margin −g (negative where violated).
    pub min_margin: f64,
    /// A soft constraint's largest slack max(0, g) (`null` for a hard one).
    pub max_slack: Option<f64>,
}

/// Quantile of sorted data (nearest rank; 0 for no data).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// The endpoint of `x`: its position states, or the endpoint map.
pub fn position<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    x: &SVector<f64, NX>,
) -> SVector<f64, NPOS> {
    match M::POSITION_STATES {
        Some(pos) => SVector::from_fn(|j, _| x[pos[j]]),
        None => M::endpoint(x),
    }
}

/// Accumulates the rows and metrics of a run sample by sample (the simulator and the
/// real-time scheduler share it); preallocated for the run's samples.
pub struct Recorder<M, const NX: usize, const NU: usize, const NPOS: usize> {
    rows: Vec<Row<NX, NU, NPOS>>,
    times: Vec<f64>,
    preparation_times: Vec<f64>,
    slack: usize,
    fallbacks: usize,
    failures: [Option<(crate::controller::Failure, usize, usize)>; FAILURE_KINDS],
    violation: (f64, f64),
    containment: (usize, usize, f64),
    pending: Option<Prediction<NX>>,
    weights: (SVector<f64, NX>, SVector<f64, NU>),
    log: Option<RunLog<NX>>,
    /// Path constraint values and parameter values per row, preallocated.
    constraint_values: Vec<f64>,
    parameter_values: Vec<f64>,
    /// Each path constraint's largest g (terminal ones are taken at the end).
    constraint_max: Vec<f64>,
    _model: std::marker::PhantomData<M>,
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> Recorder<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// A recorder for `samples + 1` rows.
    pub fn new(samples: usize) -> Self {
        let q = SVector::<f64, NX>::from(M::STATE_WEIGHTS.map(|w| w.unwrap_or(0.0)));
        let r = SVector::<f64, NU>::from(M::INPUT_WEIGHTS.map(|w| w.unwrap_or(0.0)));
        Recorder {
            rows: Vec::with_capacity(samples + 1),
            times: Vec::with_capacity(samples + 1),
            preparation_times: Vec::with_capacity(samples + 1),
            slack: 0,
            fallbacks: 0,
            failures: [None; FAILURE_KINDS],
            violation: (0.0, 0.0),
            containment: (0, 0, 0.0),
            pending: None,
            weights: (q, r),
            log: None,
            constraint_values: Vec::with_capacity((samples + 1) * M::PATH_CONSTRAINTS.len()),
            parameter_values: Vec::with_capacity((samples + 1) * M::ONLINE_PARAMS.len()),
            constraint_max: vec![f64::NEG_INFINITY; M::PATH_CONSTRAINTS.len()],
            _model: std::marker::PhantomData,
        }
    }

    /// A recorder that also logs each sample's plan (up to `horizon + 1` states) and
    /// predicted set ([`Recorder::log`]), preallocated for `samples` samples.
    pub fn with_log(samples: usize, horizon: usize) -> Self {
        let mut r = Self::new(samples);
        r.log = Some(RunLog {
            plans: Vec::with_capacity(samples),
            states: Vec::with_capacity(samples * (horizon + 1)),
            predictions: Vec::with_capacity(samples),
            plan_capacity: horizon + 1,
        });
        r
    }

    /// Logs the plan and the predicted set after a sample's input (when made by
    /// [`Recorder::with_log`]; otherwise nothing). Call once per sample with an input.
    pub fn log(
        &mut self,
        plan: Option<crate::controller::PlanView<'_, NX>>,
        prediction: Option<Prediction<NX>>,
    ) {
        let Some(log) = self.log.as_mut() else { return };
        // Within the preallocated room only (a run longer than its samples logs no more).
        if log.plans.len() == log.plans.capacity() {
            return;
        }
        let entry = plan.map(|p| {
            let len = p.x.len().min(log.plan_capacity);
            let at = log.states.len();
            log.states.extend_from_slice(&p.x[..len]);
            (p.start, at, len)
        });
        log.plans.push(entry);
        log.predictions.push(prediction);
    }

    /// Records sample `k` at time `t`: state `x`, input `u` applied over the next sample
    /// (`None` on the last row, recorded as zero), what the controller did, and the task's
    /// reference and error.
    pub fn record(
        &mut self,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
        u: Option<&SVector<f64, NU>>,
        action: Option<&crate::controller::Action<NU>>,
        task: &Task<NX, NU, NPOS>,
    ) {
        let r = task.reference(t);
        let zero = SVector::<f64, NU>::zeros();
        if let Some(p) = self.pending
            && p.k == k
        {
            let ratio = (x - p.x_hat).norm() / p.radius.max(1e-300);
            let c = &mut self.containment;
            c.0 += 1;
            c.1 += usize::from(ratio <= 1.0);
            c.2 = c.2.max(ratio);
            self.pending = None;
        }
        let solve_time = action.and_then(|a| a.solve_time);
        if let Some(a) = action {
            self.slack += usize::from(a.slack_used);
            self.fallbacks += usize::from(a.fallback());
            if let Some(f) = a.failure {
                self.count_failure(f, k);
            }
        }
        if let Some(s) = solve_time {
            self.times.push(s);
        }
        if let Some(s) = action.and_then(|a| a.preparation_time) {
            self.preparation_times.push(s);
        }
        for i in 0..NX {
            self.violation.0 = self
                .violation
                .0
                .max(M::STATE_MIN[i] - x[i])
                .max(x[i] - M::STATE_MAX[i]);
        }
        if let Some(u) = u {
            for j in 0..NU {
                self.violation.1 = self
                    .violation
                    .1
                    .max(M::INPUT_MIN[j] - u[j])
                    .max(u[j] - M::INPUT_MAX[j]);
            }
        }
        self.record_constraints(t, x, u.unwrap_or(&zero), task);
        let pos = position::<M, NX, NU, NPOS>(x);
        let ex = x - r.x;
        let mut stage_cost = ex.component_mul(&ex).dot(&self.weights.0);
        if let Some(u) = u {
            let eu = u - r.u;
            stage_cost += eu.component_mul(&eu).dot(&self.weights.1);
        }
        self.rows.push(Row {
            t,
            x: *x,
            u: *u.unwrap_or(&zero),
            pos,
            reference: r.endpoint,
            x_ref: r.x,
            pos_err: (pos - r.endpoint).norm(),
            error: task.error(x, &pos, &r),
            stage_cost,
            solve_time,
            preparation_time: action.and_then(|a| a.preparation_time),
            slack_used: action.is_some_and(|a| a.slack_used),
            failure: action.and_then(|a| a.failure),
        });
    }

    /// The path constraints at (x, u) with the parameters' true values at `t`, appended
    /// within the preallocated room (no allocation in the loop).
    fn record_constraints(
        &mut self,
        t: f64,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        task: &Task<NX, NU, NPOS>,
    ) {
        let (nc, np) = (M::PATH_CONSTRAINTS.len(), M::ONLINE_PARAMS.len());
        if np > 0 && self.parameter_values.len() + np <= self.parameter_values.capacity() {
            let at = self.parameter_values.len();
            self.parameter_values.resize(at + np, 0.0);
            task.parameters()
                .values_at::<M, NX, NU, NPOS>(t, &mut self.parameter_values[at..]);
        }
        if nc > 0 && self.constraint_values.len() + nc <= self.constraint_values.capacity() {
            let p_at = self.parameter_values.len().saturating_sub(np);
            let at = self.constraint_values.len();
            self.constraint_values.resize(at + nc, 0.0);
            let (p, out) = (
                &self.parameter_values[p_at..],
                &mut self.constraint_values[at..],
            );
            M::path(x, u, p, out);
            for (m, g) in self.constraint_max.iter_mut().zip(out.iter()) {
                *m = m.max(*g);
            }
        }
    }

    fn count_failure(&mut self, f: crate::controller::Failure, k: usize) {
        let slot = self
            .failures
            .iter()
            .position(|s| s.is_none_or(|(g, _, _)| g == f))
            .unwrap_or(FAILURE_KINDS - 1);
        match &mut self.failures[slot] {
            Some((_, count, _)) => *count += 1,
            empty => *empty = Some((f, 1, k)),
        }
    }

    /// A prediction to check against the state when its sample comes.
    pub fn predicted(&mut self, p: Option<Prediction<NX>>, k: usize) {
        if let Some(p) = p
            && p.k > k
        {
            self.pending = Some(p);
        }
    }

    /// The run and its summary.
    pub fn finish(
        mut self,
        task: &Task<NX, NU, NPOS>,
        controller: &str,
        seed: u64,
        guarantee: Option<Guarantee>,
    ) -> Run<NX, NU, NPOS> {
        self.times.sort_by(f64::total_cmp);
        self.preparation_times.sort_by(f64::total_cmp);
        let rows = self.rows;
        let times = self.times;
        let preparation = &self.preparation_times;
        let n = rows.len().max(1) as f64;
        let (predictions, contained, worst) = self.containment;
        let mut constraints = std::collections::BTreeMap::new();
        let stats = |info: &crate::model::ConstraintInfo, g: f64| ConstraintStats {
            kind: if info.hard() { "hard" } else { "soft" },
            max_violation: g.max(0.0),
            min_margin: -g,
            max_slack: info.soft.map(|_| g.max(0.0)),
        };
        for (info, &g) in M::PATH_CONSTRAINTS.iter().zip(&self.constraint_max) {
            if g.is_finite() {
                constraints.insert(info.name.to_owned(), stats(info, g));
            }
        }
        if let Some(last) = rows.last()
            && !M::TERMINAL_CONSTRAINTS.is_empty()
        {
            let mut p: Vec<f64> = M::ONLINE_PARAMS.iter().map(|p| p.nominal).collect();
            task.parameters().write(last.t, &mut p);
            let mut g = vec![0.0; M::TERMINAL_CONSTRAINTS.len()];
            M::terminal(&last.x, &p, &mut g);
            for (info, &g) in M::TERMINAL_CONSTRAINTS.iter().zip(&g) {
                constraints.insert(info.name.to_owned(), stats(info, g));
            }
        }
        let summary = Summary {
            constraints,
            status: "ok".to_owned(),
            error: None,
            model: M::NAME.to_owned(),
            task: task.name().to_owned(),
            controller: controller.to_owned(),
            seed,
            final_pos_err: rows.last().map_or(0.0, |r| r.pos_err),
            rms_pos_err: (rows.iter().map(|r| r.pos_err * r.pos_err).sum::<f64>() / n).sqrt(),
            error_on: match task.measure() {
                crate::task::Measure::Endpoint => "endpoint".to_owned(),
                crate::task::Measure::States(mask) => (0..NX)
                    .filter(|&i| mask[i])
                    .map(|i| M::STATE_NAMES[i])
                    .collect::<Vec<_>>()
                    .join(","),
            },
            final_error: rows.last().map_or(0.0, |r| r.error),
            rms_error: (rows.iter().map(|r| r.error * r.error).sum::<f64>() / n).sqrt(),
            total_cost: rows.iter().map(|r| r.stage_cost).sum(),
            max_state_violation: self.violation.0.max(0.0),
            max_input_violation: self.violation.1.max(0.0),
            solves: times.len(),
            solve_time_s: SolveTimes {
                median: quantile(&times, 0.5),
                p99: quantile(&times, 0.99),
                max: times.last().copied().unwrap_or(0.0),
            },
            preparation_time_s: (!preparation.is_empty()).then(|| SolveTimes {
                median: quantile(preparation, 0.5),
                p99: quantile(preparation, 0.99),
                max: preparation.last().copied().unwrap_or(0.0),
            }),
            deadline_misses: 0,
            terminal_slack_used: self.slack,
            fallbacks: self.fallbacks,
            failed_solves: self
                .failures
                .iter()
                .flatten()
                .filter(|(f, _, _)| *f != crate::controller::Failure::Injected)
                .map(|(_, count, _)| count)
                .sum(),
            failures: self
                .failures
                .iter()
                .flatten()
                .map(|&(f, count, first_sample)| FailureCount {
                    kind: f.to_string(),
                    count,
                    first_sample,
                    injected: f == crate::controller::Failure::Injected,
                })
                .collect(),
            predictions,
            containment: if predictions == 0 {
                1.0
            } else {
                contained as f64 / predictions as f64
            },
            worst_deviation_ratio: worst,
            guarantee,
            realtime: None,
            bad_measurements: 0,
            retargets: 0,
            retargets_refused: 0,
            faults: Faults::default(),
        };
        Run {
            rows,
            summary,
            log: self.log,
            constraint_values: self.constraint_values,
            parameter_values: self.parameter_values,
        }
    }
}

/// Real-time statistics of a run (in `summary.json` under `realtime`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RealtimeStats {
    /// Wall period \[s\].
    pub period_s: f64,
    /// Model time per wall time.
    pub time_scale: f64,
    /// Sample → input applied \[s\].
    pub latency_s: SolveTimes,
    /// Solve wall times \[s\] (worker, including injected delays).
    pub solve_s: SolveTimes,
    /// Due time − finish time of each solve \[s\] (negative: late).
    pub solve_slack_s: SolveTimes,
    /// Plan deadlines (due sample, then every m samples) passed without the plan.
    pub deadline_misses: usize,
    /// Jobs given an injected delay whose due sample lay inside the run.
    pub injected_delays: usize,
    /// Samples spent in safe mode, levels 1 and 2.
    pub safe_mode_samples: [usize; 2],
    /// Samples whose state was lost (the model's prediction was used).
    pub state_losses: usize,
    /// Losses the plant counted.
    pub plant_losses: usize,
    /// Samples whose wall start was later than scheduled by more than a period.
    pub overruns: usize,
    /// Measured states refused (not finite, or outside the state box by more than the
    /// tolerance): the model's prediction was used, as for a lost one.
    pub bad_states: usize,
    /// Samples in safe mode because `max_lost` states in a row were lost or refused (the
    /// model's safe input).
    pub link_safe_samples: usize,
    /// Inputs clamped to the input box before they were sent.
    pub inputs_clamped: usize,
    /// Inputs not finite, replaced by the safe input before they were sent.
    pub inputs_refused: usize,
    /// What the link counted (UDP; zeros for the simulator).
    pub link: LinkStats,
}

/// What a plant link counted on the controller's side (in `summary.json` under
/// `realtime.link`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct LinkStats {
    /// States that did not arrive within the timeout.
    pub lost: usize,
    /// States that came after their sample had been given up.
    pub late: usize,
    /// States of a sample already taken again (duplicates, replays): dropped.
    pub duplicates: usize,
    /// Datagrams dropped unread: not a packet, not made with the key, not of this session,
    /// or of a sample not asked for.
    pub refused: usize,
}

/// Faults injected into a simulated run, each off by default.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct Faults {
    /// Measurement noise: the controller sees x + n with n uniform in the ball of this radius.
    pub measurement_noise: f64,
    /// The measurement of this sample is NaN.
    pub nan_measurement_at: Option<usize>,
    /// The solve started at this sample fails (the controller's fallback runs).
    pub solve_failure_at: Option<usize>,
    /// From this sample on, the actuator is stuck at the input it applied before.
    pub stuck_input_from: Option<usize>,
}
