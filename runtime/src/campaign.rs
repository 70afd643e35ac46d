//! Robustness campaigns: many seeded runs per controller, their table (`campaign.csv`), an
//! aggregate (`campaign.json`), the worst-case error envelope (`envelope.csv`) and plots;
//! shards of a campaign merge into exactly the unsharded result.
//!
//! The aggregate is computed from the rows sorted by (controller, seed), the same way for
//! a run and for a merge, and every number is written in Rust's shortest round-trip form,
//! so that `campaign-merge` of shards reproduces an unsharded `campaign.json` byte for byte.
//!
//! **Trust.** Every output records its [`CampaignSpec`] (all settings that change results)
//! and its hash; a merge refuses shards whose specs differ, a missing or duplicated shard and
//! a shard whose rows are not exactly its seeds (a truncated file), naming each. Outputs are
//! written into a sibling `<out>.partial/` and renamed into place as one set, so a failure
//! leaves the previous set whole. A campaign journals each finished run in
//! `<out>.partial/journal.jsonl`; `--resume` continues a killed campaign from it, and the
//! result is byte-identical to an uninterrupted one.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::sim::{Summary, quantile};

mod files;
mod shards;
use files::io;
pub use files::{FILES, JOURNAL, check_out, staging_dir, write};
pub use shards::{Journal, JournalEntry, Shard, merge, read_shard};

/// The columns of `campaign.csv`, in order.
pub const COLUMNS: [&str; 20] = [
    "seed",
    "controller",
    "final_pos_err",
    "rms_pos_err",
    "total_cost",
    "max_state_violation",
    "max_input_violation",
    "solves",
    "solve_median_s",
    "solve_p99_s",
    "solve_max_s",
    "terminal_slack_used",
    "fallbacks",
    "predictions",
    "contained",
    "worst_deviation_ratio",
    "bad_measurements",
    "guarantee_holds",
    "samples",
    "max_hard_constraint_violation",
];

/// One run of a campaign.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct CampaignRow {
    /// Seed.
    pub seed: u64,
    /// Controller name.
    pub controller: String,
    /// The summary metrics (as in `summary.json`).
    pub values: [f64; 18],
    /// ‖p − p^T‖ per sample (for the envelope; not in the CSV).
    pub pos_err: Vec<f64>,
}

impl CampaignRow {
    /// The row of a run's summary and position error.
    pub fn new(summary: &Summary, pos_err: Vec<f64>) -> Self {
        let contained = (summary.containment * summary.predictions as f64).round();
        CampaignRow {
            seed: summary.seed,
            controller: summary.controller.clone(),
            values: [
                summary.final_pos_err,
                summary.rms_pos_err,
                summary.total_cost,
                summary.max_state_violation,
                summary.max_input_violation,
                summary.solves as f64,
                summary.solve_time_s.median,
                summary.solve_time_s.p99,
                summary.solve_time_s.max,
                summary.terminal_slack_used as f64,
                summary.fallbacks as f64,
                summary.predictions as f64,
                contained,
                summary.worst_deviation_ratio,
                summary.bad_measurements as f64,
                summary
                    .guarantee
                    .map_or(f64::NAN, |g| f64::from(u8::from(g.holds))),
                pos_err.len() as f64,
                summary
                    .constraints
                    .values()
                    .filter(|c| c.kind == "hard")
                    .map(|c| c.max_violation)
                    .fold(0.0, f64::max),
            ],
            pos_err,
        }
    }

    fn value(&self, column: &str) -> f64 {
        COLUMNS
            .iter()
            .position(|c| *c == column)
            .and_then(|i| i.checked_sub(2))
            .map_or(f64::NAN, |i| self.values[i])
    }
}

/// Why campaign files cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// I/O.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// A campaign file is malformed.
    #[error("{path}:{line}: {message}")]
    Format {
        /// The file.
        path: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// Shards that do not fit together.
    #[error("{0}")]
    Mismatch(String),
    /// Serialising the aggregate.
    #[error("serialising campaign.json: {0}")]
    Json(#[from] serde_json::Error),
    /// A plot.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
}

/// Mean, median, 95th percentile and largest value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

fn spread(values: impl Iterator<Item = f64>) -> Spread {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    let n = v.len().max(1) as f64;
    Spread {
        mean: v.iter().sum::<f64>() / n,
        p50: quantile(&v, 0.5),
        p95: quantile(&v, 0.95),
        max: v.last().copied().unwrap_or(0.0),
    }
}

/// The aggregate of one controller.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerAggregate {
    /// Runs.
    pub runs: usize,
    /// Total cost J.
    pub total_cost: Spread,
    /// RMS position error.
    pub rms_pos_err: Spread,
    /// Runs with any state or input violation.
    pub runs_with_violation: usize,
    /// Largest state violation over the runs.
    pub max_state_violation: f64,
    /// Largest input violation over the runs.
    pub max_input_violation: f64,
    /// Predicted sets that contained the real state / all checked (1 when none).
    pub containment_rate: f64,
    /// Predicted sets checked.
    pub predictions: usize,
    /// Largest ‖x − x̂‖ / r_m over the runs.
    pub worst_deviation_ratio: f64,
    /// Solves that used the terminal slack.
    pub terminal_slack_uses: usize,
    /// Solves that failed, where the controller's fallback ran.
    pub fallbacks: usize,
    /// Non-finite measurements replaced by the prediction.
    pub bad_measurements: usize,
    /// Runs whose robust guarantee was void (smooth; 0 for the others).
    pub guarantee_void_runs: usize,
    /// Runs in which the plant violated a hard named constraint of the model by more than
    /// [`CONSTRAINT_TOLERANCE`].
    pub runs_with_constraint_violation: usize,
    /// The largest violation of a hard named constraint over the runs.
    pub max_hard_constraint_violation: f64,
}

/// A hard named constraint's violation (its g) above which a run counts in
/// `runs_with_constraint_violation`: the solvers' tolerance, not a physical margin.
pub const CONSTRAINT_TOLERANCE: f64 = 1e-6;

/// What a campaign ran: every setting that changes its rows (shards of one campaign
/// agree on all of it but `shard`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct CampaignSpec {
    /// The smpc version that ran it.
    pub smpc_version: String,
    /// Model name.
    pub model: String,
    /// Task name.
    pub task: String,
    /// The task as asked for (`--goal`, `--reference` with its contents' hash, `--start`,
    /// `--goal-at`), empty for a named task.
    pub task_args: String,
    /// The controllers, in campaign order.
    pub controllers: Vec<String>,
    /// The first seed (`--seed`).
    pub first_seed: u64,
    /// Reach target, if given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<Vec<f64>>,
    /// Disturbance profile.
    pub disturbance: String,
    /// The plant's disturbance bound η.
    pub eta: f64,
    /// The model's declared η (the tube's).
    pub declared_eta: f64,
    /// Computation budget m.
    pub delay_steps: usize,
    /// Horizon N.
    pub horizon: usize,
    /// Where OCP 2 linearises.
    pub linearise: String,
    /// Run length \[s\].
    pub duration_s: f64,
    /// Runs per controller (of the whole campaign).
    pub runs: u64,
    /// Simulator faults.
    pub faults: smooth_mpc_control::sim::Faults,
    /// `i/n` of a sharded run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<String>,
}

/// FNV-1a 64 of `bytes`, as 16 hex digits (a fingerprint against accidents, not attacks).
pub fn fnv1a64(bytes: &[u8]) -> String {
    let h = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    });
    format!("{h:016x}")
}

impl CampaignSpec {
    /// FNV-1a 64 of the spec's JSON without `shard` (hex): equal for the shards of one
    /// campaign and for the campaign they merge into.
    pub fn hash(&self) -> String {
        let mut whole = self.clone();
        whole.shard = None;
        fnv1a64(serde_json::to_string(&whole).unwrap_or_default().as_bytes())
    }

    /// The shard `(i, n)` (1/1 when unsharded).
    ///
    /// # Errors
    /// A `shard` that is not `i/n`.
    pub fn shard_index(&self) -> Result<(u64, u64), String> {
        let Some(s) = &self.shard else {
            return Ok((1, 1));
        };
        let bad = || format!("shard `{s}` is not i/n");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (i, n): (u64, u64) = (i.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
        if i == 0 || i > n {
            return Err(bad());
        }
        Ok((i, n))
    }
}

/// `campaign.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Aggregate {
    /// What was run.
    pub spec: CampaignSpec,
    /// [`CampaignSpec::hash`] of it.
    pub spec_hash: String,
    /// Seeds covered, as ranges.
    pub seeds: Vec<(u64, u64)>,
    /// Per controller.
    pub controllers: BTreeMap<String, ControllerAggregate>,
}

/// Sorts rows by (controller order, seed) and computes the aggregate.
pub fn aggregate(rows: &mut [CampaignRow], order: &[String], spec: CampaignSpec) -> Aggregate {
    let rank = |c: &str| order.iter().position(|o| o == c).unwrap_or(usize::MAX);
    rows.sort_by_key(|r| (rank(&r.controller), r.seed));
    let spec_hash = spec.hash();
    let mut controllers = BTreeMap::new();
    for name in order {
        let rs: Vec<&CampaignRow> = rows.iter().filter(|r| &r.controller == name).collect();
        if rs.is_empty() {
            continue;
        }
        let sum = |c: &str| rs.iter().map(|r| r.value(c)).sum::<f64>();
        let max = |c: &str| rs.iter().map(|r| r.value(c)).fold(0.0f64, f64::max);
        let predictions = sum("predictions");
        controllers.insert(
            name.clone(),
            ControllerAggregate {
                runs: rs.len(),
                total_cost: spread(rs.iter().map(|r| r.value("total_cost"))),
                rms_pos_err: spread(rs.iter().map(|r| r.value("rms_pos_err"))),
                runs_with_violation: rs
                    .iter()
                    .filter(|r| {
                        r.value("max_state_violation") > 0.0 || r.value("max_input_violation") > 0.0
                    })
                    .count(),
                max_state_violation: max("max_state_violation"),
                max_input_violation: max("max_input_violation"),
                containment_rate: if predictions > 0.0 {
                    sum("contained") / predictions
                } else {
                    1.0
                },
                predictions: predictions as usize,
                worst_deviation_ratio: max("worst_deviation_ratio"),
                terminal_slack_uses: sum("terminal_slack_used") as usize,
                fallbacks: sum("fallbacks") as usize,
                bad_measurements: sum("bad_measurements") as usize,
                guarantee_void_runs: rs
                    .iter()
                    .filter(|r| r.value("guarantee_holds") == 0.0)
                    .count(),
                runs_with_constraint_violation: rs
                    .iter()
                    .filter(|r| r.value("max_hard_constraint_violation") > CONSTRAINT_TOLERANCE)
                    .count(),
                max_hard_constraint_violation: max("max_hard_constraint_violation"),
            },
        );
    }
    let mut seeds: Vec<u64> = rows.iter().map(|r| r.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    let mut ranges: Vec<(u64, u64)> = Vec::new();
    for s in seeds {
        match ranges.last_mut() {
            Some(r) if r.1 + 1 == s => r.1 = s,
            _ => ranges.push((s, s)),
        }
    }
    Aggregate {
        spec,
        spec_hash,
        seeds: ranges,
        controllers,
    }
}

/// The seeds of shard `i` of `n` (1-based) of a campaign of `runs` runs from `first`:
/// contiguous, disjoint, together exactly first..first + runs.
pub fn shard_seeds(first: u64, runs: u64, i: u64, n: u64) -> std::ops::Range<u64> {
    let (i, n) = (u128::from(i.clamp(1, n.max(1)) - 1), u128::from(n.max(1)));
    // In 128 bits: runs · i cannot overflow (and the quotients are at most `runs`).
    let at = |k: u128| first.saturating_add((u128::from(runs) * k / n) as u64);
    at(i)..at(i + 1)
}

/// The per-sample worst error of each controller: `order` columns of max ‖p − p^T‖.
pub fn envelope(rows: &[CampaignRow], order: &[String]) -> Vec<Vec<f64>> {
    order
        .iter()
        .map(|c| {
            let mut env: Vec<f64> = Vec::new();
            for r in rows.iter().filter(|r| &r.controller == c) {
                if env.len() < r.pos_err.len() {
                    env.resize(r.pos_err.len(), 0.0);
                }
                for (e, v) in env.iter_mut().zip(&r.pos_err) {
                    *e = e.max(*v);
                }
            }
            env
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_seeds() {
        for (runs, n) in [(10u64, 3u64), (1000, 3), (7, 7), (5, 8)] {
            let mut all: Vec<u64> = (1..=n).flat_map(|i| shard_seeds(100, runs, i, n)).collect();
            all.sort_unstable();
            assert_eq!(all, (100..100 + runs).collect::<Vec<_>>(), "{runs} / {n}");
        }
    }
}
