//! The closed-loop simulator: a controller driving the [`Plant`] for one task, with the
//! metrics of DESIGN.md §4 (position error, stage cost, violations, solve times).

use nalgebra::SVector;
use serde::Serialize;
use smooth_mpc_generated::DynamicsModel;

use crate::controller::{Controller, Guarantee};
use crate::plant::{Plant, PlantError};
use crate::task::Task;

/// One sample of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Row<const NX: usize, const NU: usize, const NPOS: usize> {
    /// Time [s].
    pub t: f64,
    /// State at t.
    pub x: SVector<f64, NX>,
    /// Input applied over [t, t + δ).
    pub u: SVector<f64, NU>,
    /// Endpoint at t.
    pub pos: SVector<f64, NPOS>,
    /// Reference endpoint at t.
    pub reference: SVector<f64, NPOS>,
    /// ‖p(t) − p^T(t)‖.
    pub pos_err: f64,
    /// 0.1‖p − p^T‖² + 0.01‖u‖² with the model's weights (the paper's J terms).
    pub stage_cost: f64,
    /// Wall time of a solve that ended at this sample.
    pub solve_time: Option<f64>,
}

/// Solve-time statistics [s].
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
    /// Model.
    pub model: String,
    /// Task.
    pub task: String,
    /// Controller.
    pub controller: String,
    /// Disturbance seed.
    pub seed: u64,
    /// ‖p − p^T‖ at the end.
    pub final_pos_err: f64,
    /// RMS of ‖p − p^T‖ over the samples.
    pub rms_pos_err: f64,
    /// Σ stage costs.
    pub total_cost: f64,
    /// Largest amount by which a state bound was exceeded (0 if none).
    pub max_state_violation: f64,
    /// Largest amount by which an input bound was exceeded (0 if none).
    pub max_input_violation: f64,
    /// Number of solves that finished.
    pub solves: usize,
    /// Their wall times.
    pub solve_time_s: SolveTimes,
    /// Samples whose answer was not ready (real-time runs; 0 in simulation).
    pub deadline_misses: usize,
    /// Solves that used the terminal slack.
    pub terminal_slack_used: usize,
    /// Solves that failed and fell back.
    pub fallbacks: usize,
    /// Predicted sets checked against the real state (smooth controller).
    pub predictions: usize,
    /// Fraction of them that contained the real state (1 when none were made).
    pub containment: f64,
    /// Largest ‖x − x̂‖ / r_m seen.
    pub worst_deviation_ratio: f64,
    /// The robust guarantee (smooth controller; `null` for the others).
    pub guarantee: Option<Guarantee>,
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct Run<const NX: usize, const NU: usize, const NPOS: usize> {
    /// Every sample.
    pub rows: Vec<Row<NX, NU, NPOS>>,
    /// The summary.
    pub summary: Summary,
}

/// Quantile of sorted data (nearest rank).
fn quantile(sorted: &[f64], q: f64) -> f64 {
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

/// Runs `controller` on `plant` for `task` over `duration` seconds.
///
/// # Errors
/// [`PlantError`] when the plant state becomes non-finite (the run stops there).
pub fn simulate<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    controller: &mut C,
    plant: &mut Plant<M, NX, NU, NPOS>,
    task: &Task<NPOS>,
    duration: f64,
    seed: u64,
) -> Result<Run<NX, NU, NPOS>, PlantError>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    let dt = M::SAMPLE_PERIOD;
    let samples = (duration / dt).round() as usize;
    let q = SVector::<f64, NX>::from(M::STATE_WEIGHTS.map(|w| w.unwrap_or(0.0)));
    let r = SVector::<f64, NU>::from(M::INPUT_WEIGHTS.map(|w| w.unwrap_or(0.0)));
    let qpos = M::POSITION_STATES.map_or(0.1, |p| q[p[0]]);
    let mut rows = Vec::with_capacity(samples + 1);
    let (mut slack, mut fallbacks, mut times) = (0, 0, Vec::new());
    let (mut xv, mut uv) = (0.0f64, 0.0f64);
    let (mut predictions, mut contained, mut worst) = (0usize, 0usize, 0.0f64);
    let mut pending: Option<(usize, SVector<f64, NX>, f64)> = None;
    for k in 0..=samples {
        let t = k as f64 * dt;
        let x = *plant.state();
        if let Some((due, x_hat, r)) = pending
            && due == k
        {
            let ratio = (x - x_hat).norm() / r.max(1e-300);
            predictions += 1;
            contained += usize::from(ratio <= 1.0);
            worst = worst.max(ratio);
            pending = None;
        }
        let reference = task.reference(t);
        let pos = position::<M, NX, NU, NPOS>(&x);
        let e = pos - reference;
        let (u, solve_time) = if k < samples {
            let a = controller.step(k, t, &x);
            slack += usize::from(a.slack_used);
            fallbacks += usize::from(a.fallback);
            if let Some(s) = a.solve_time {
                times.push(s);
            }
            if let Some(p) = controller.prediction()
                && p.0 > k
            {
                pending = Some(p);
            }
            (a.u, a.solve_time)
        } else {
            (SVector::zeros(), None)
        };
        for i in 0..NX {
            xv = xv.max(M::STATE_MIN[i] - x[i]).max(x[i] - M::STATE_MAX[i]);
        }
        for j in 0..NU {
            uv = uv.max(M::INPUT_MIN[j] - u[j]).max(u[j] - M::INPUT_MAX[j]);
        }
        let stage_cost = qpos * e.norm_squared() + u.component_mul(&u).dot(&r);
        rows.push(Row {
            t,
            x,
            u,
            pos,
            reference,
            pos_err: e.norm(),
            stage_cost,
            solve_time,
        });
        if k < samples {
            plant.step(&u, dt)?;
        }
    }
    times.sort_by(f64::total_cmp);
    let n = rows.len() as f64;
    let summary = Summary {
        model: M::NAME.to_owned(),
        task: task.name().to_owned(),
        controller: controller.name().to_owned(),
        seed,
        final_pos_err: rows.last().map_or(0.0, |r| r.pos_err),
        rms_pos_err: (rows.iter().map(|r| r.pos_err * r.pos_err).sum::<f64>() / n).sqrt(),
        total_cost: rows.iter().map(|r| r.stage_cost).sum(),
        max_state_violation: xv.max(0.0),
        max_input_violation: uv.max(0.0),
        solves: times.len(),
        solve_time_s: SolveTimes {
            median: quantile(&times, 0.5),
            p99: quantile(&times, 0.99),
            max: times.last().copied().unwrap_or(0.0),
        },
        deadline_misses: 0,
        terminal_slack_used: slack,
        fallbacks,
        predictions,
        containment: if predictions == 0 {
            1.0
        } else {
            contained as f64 / predictions as f64
        },
        worst_deviation_ratio: worst,
        guarantee: controller.guarantee(),
    };
    Ok(Run { rows, summary })
}
