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

/// The columns of `campaign.csv`, in order.
pub const COLUMNS: [&str; 19] = [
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
];

/// One run of a campaign.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct CampaignRow {
    /// Seed.
    pub seed: u64,
    /// Controller name.
    pub controller: String,
    /// The summary metrics (as in `summary.json`).
    pub values: [f64; 17],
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
}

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
    /// The task as asked for (`--goal`, `--reference` with its contents' hash, `--start`),
    /// empty for a named task.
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

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CampaignError + '_ {
    move |source| CampaignError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn write_aside(path: &Path, text: &str) -> Result<(), CampaignError> {
    crate::output::write_aside(path, text).map_err(io(path))
}

/// The files of a campaign's output directory.
pub const FILES: [&str; 7] = [
    "campaign.csv",
    "campaign.json",
    "envelope.csv",
    "j_distribution.png",
    "j_distribution.svg",
    "error_envelope.png",
    "error_envelope.svg",
];

/// The journal of a campaign in progress, in its staging directory.
pub const JOURNAL: &str = "journal.jsonl";

/// Where the outputs for `out` are staged: the sibling `<out>.partial/`.
pub fn staging_dir(out: &Path) -> std::path::PathBuf {
    let mut name = out
        .file_name()
        .map(std::ffi::OsStr::to_os_string)
        .unwrap_or_else(|| "campaign".into());
    name.push(".partial");
    out.with_file_name(name)
}

/// Refuses an `out` that holds anything but a campaign's files (replacing it would lose
/// them).
///
/// # Errors
/// [`CampaignError::Mismatch`] naming the first foreign entry.
pub fn check_out(out: &Path) -> Result<(), CampaignError> {
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let name = e.file_name();
        if !FILES.iter().any(|f| name == *f) {
            return Err(CampaignError::Mismatch(format!(
                "--out {} holds `{}`, which is not a campaign's file: give an empty directory or one a campaign wrote (it is replaced as a whole)",
                out.display(),
                name.to_string_lossy()
            )));
        }
    }
    Ok(())
}

/// Moves the staged set into `out` as one: the old set aside, the new one in, the old one
/// removed (a reader sees the old set or the new one, never a mix). `out` has passed
/// [`check_out`] ([`write`] checks it before staging anything).
fn commit(staging: &Path, out: &Path) -> Result<(), CampaignError> {
    let mut old = staging.as_os_str().to_os_string();
    old.push(".old");
    let old = std::path::PathBuf::from(old);
    if out.exists() {
        let _ = std::fs::remove_dir_all(&old);
        std::fs::rename(out, &old).map_err(io(out))?;
    }
    std::fs::rename(staging, out).map_err(io(out))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io(&old))?;
    }
    Ok(())
}

/// Writes `campaign.csv`, `envelope.csv`, `campaign.json` and the plots into `dir`: into
/// its staging directory first ([`staging_dir`]; a journal there is removed), then moved
/// into place as one set.
///
/// # Errors
/// [`CampaignError`] naming the file; `dir` is then as it was.
pub fn write(
    dir: &Path,
    rows: &mut [CampaignRow],
    envelope: &[Vec<f64>],
    order: &[String],
    spec: CampaignSpec,
    dt: f64,
) -> Result<Aggregate, CampaignError> {
    crate::plot::check_font()?;
    check_out(dir)?;
    let out = dir;
    let staging = staging_dir(out);
    std::fs::create_dir_all(&staging).map_err(io(&staging))?;
    let dir = staging.as_path();
    let agg = aggregate(rows, order, spec);
    let mut csv = COLUMNS.join(",");
    csv.push('\n');
    for r in rows.iter() {
        let _ = write!(csv, "{},{}", r.seed, r.controller);
        for v in &r.values {
            let _ = write!(csv, ",{v}");
        }
        csv.push('\n');
    }
    write_aside(&dir.join("campaign.csv"), &csv)?;
    let mut env = String::from("t");
    for c in order {
        let _ = write!(env, ",{c}");
    }
    env.push('\n');
    let len = envelope.iter().map(Vec::len).max().unwrap_or(0);
    for k in 0..len {
        let _ = write!(env, "{}", k as f64 * dt);
        for e in envelope {
            let _ = write!(env, ",{}", e.get(k).copied().unwrap_or(f64::NAN));
        }
        env.push('\n');
    }
    write_aside(&dir.join("envelope.csv"), &env)?;
    write_aside(
        &dir.join("campaign.json"),
        &(serde_json::to_string_pretty(&agg)? + "\n"),
    )?;
    let costs: Vec<(String, Vec<f64>)> = order
        .iter()
        .map(|c| {
            (
                c.clone(),
                rows.iter()
                    .filter(|r| &r.controller == c)
                    .map(|r| r.value("total_cost"))
                    .collect(),
            )
        })
        .collect();
    crate::plot::write_cdf(
        dir,
        "j_distribution",
        "total cost J over the runs",
        "J",
        &costs,
    )?;
    let t: Vec<f64> = (0..len).map(|k| k as f64 * dt).collect();
    let series: Vec<(String, Vec<f64>)> = order
        .iter()
        .cloned()
        .zip(envelope.iter().cloned())
        .collect();
    crate::plot::write_lines(
        dir,
        "error_envelope",
        "worst position error over the runs",
        "max |p - p_ref| [m]",
        &t,
        &series,
    )?;
    let journal = dir.join(JOURNAL);
    if journal.exists() {
        std::fs::remove_file(&journal).map_err(io(&journal))?;
    }
    commit(dir, out)?;
    Ok(agg)
}

/// One finished run in the journal.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct JournalEntry {
    /// Its row.
    pub row: CampaignRow,
    /// Its solves.
    pub solves: usize,
    /// Its failed solves by kind.
    pub failures: Vec<crate::sim::FailureCount>,
}

/// A campaign's journal: one JSON line per finished run after a first line with the spec
/// hash, appended and flushed as runs finish.
pub struct Journal {
    file: std::sync::Mutex<std::fs::File>,
    path: std::path::PathBuf,
}

impl Journal {
    /// Opens the journal of the campaign `spec` for `out`. With `resume`, the runs an
    /// earlier, killed campaign of the same spec journalled are returned (a last line cut
    /// by the kill is dropped); without, a journal left by a killed campaign is an error
    /// (it would be lost).
    ///
    /// # Errors
    /// [`CampaignError`]: the journal is of another campaign, damaged, or unwritable.
    pub fn open(
        out: &Path,
        spec: &CampaignSpec,
        resume: bool,
    ) -> Result<(Journal, Vec<JournalEntry>), CampaignError> {
        use std::io::Write as _;
        let staging = staging_dir(out);
        let path = staging.join(JOURNAL);
        let head = format!("{{\"spec_hash\":\"{}\"}}", spec.hash());
        let mut done = Vec::new();
        match std::fs::read_to_string(&path) {
            Ok(text) if resume => {
                let mut lines = text.split_inclusive('\n');
                if lines.next().map(str::trim_end) != Some(head.as_str()) {
                    return Err(CampaignError::Mismatch(format!(
                        "--resume: the journal {} is of another campaign (its first line is not {head}): delete it or run that campaign's settings",
                        path.display()
                    )));
                }
                let lines: Vec<&str> = lines.collect();
                for (i, line) in lines.iter().enumerate() {
                    match serde_json::from_str::<JournalEntry>(line) {
                        Ok(e) if line.ends_with('\n') => done.push(e),
                        // The kill cut the last line: that run is done again.
                        _ if i + 1 == lines.len() => {}
                        Ok(_) | Err(_) => {
                            return Err(CampaignError::Format {
                                path: path.display().to_string(),
                                line: i + 2,
                                message: "not a journal entry".to_owned(),
                            });
                        }
                    }
                }
            }
            Ok(_) => {
                return Err(CampaignError::Mismatch(format!(
                    "{} holds the journal of a campaign that did not finish: --resume continues it (or delete {})",
                    path.display(),
                    staging.display()
                )));
            }
            Err(_) => {}
        }
        std::fs::create_dir_all(&staging).map_err(io(&staging))?;
        // The journal again from what is kept (a cut last line dropped).
        let mut text = head + "\n";
        for e in &done {
            text.push_str(&serde_json::to_string(e)?);
            text.push('\n');
        }
        let mut file = std::fs::File::create(&path).map_err(io(&path))?;
        file.write_all(text.as_bytes()).map_err(io(&path))?;
        file.sync_data().map_err(io(&path))?;
        Ok((
            Journal {
                file: std::sync::Mutex::new(file),
                path,
            },
            done,
        ))
    }

    /// Appends one finished run (one write of one line).
    ///
    /// # Errors
    /// [`CampaignError::Io`].
    pub fn append(&self, entry: &JournalEntry) -> Result<(), CampaignError> {
        use std::io::Write as _;
        let mut line = serde_json::to_string(entry)?;
        line.push('\n');
        let mut f = self
            .file
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        f.write_all(line.as_bytes()).map_err(io(&self.path))
    }
}

/// A shard as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Shard {
    /// Its rows.
    pub rows: Vec<CampaignRow>,
    /// The controllers, in campaign order.
    pub order: Vec<String>,
    /// The worst-error envelope, one column per controller.
    pub envelope: Vec<Vec<f64>>,
    /// What it ran.
    pub spec: CampaignSpec,
    /// Sample period of the envelope \[s\].
    pub sample_period: f64,
}

/// Reads a shard: its `campaign.csv` rows, `envelope.csv` columns and `campaign.json` spec.
///
/// # Errors
/// [`CampaignError`] naming file and line.
pub fn read_shard(dir: &Path) -> Result<Shard, CampaignError> {
    let path = dir.join("campaign.csv");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let bad = |line: usize, message: String| CampaignError::Format {
        path: path.display().to_string(),
        line,
        message,
    };
    if !text.ends_with('\n') {
        return Err(bad(
            text.lines().count(),
            "the last line does not end: the file is truncated".to_owned(),
        ));
    }
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if header != COLUMNS.join(",") {
        return Err(bad(
            1,
            format!("header `{header}` is not the campaign header"),
        ));
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != COLUMNS.len() {
            return Err(bad(
                i + 2,
                format!("{} cells, expected {}", cells.len(), COLUMNS.len()),
            ));
        }
        let seed = cells[0]
            .parse()
            .map_err(|_| bad(i + 2, format!("seed `{}` is not an integer", cells[0])))?;
        let mut values = [0.0; 17];
        for (j, v) in values.iter_mut().enumerate() {
            *v = cells[j + 2].parse().map_err(|_| {
                bad(
                    i + 2,
                    format!("{} = `{}` is not a number", COLUMNS[j + 2], cells[j + 2]),
                )
            })?;
        }
        rows.push(CampaignRow {
            seed,
            controller: cells[1].to_owned(),
            values,
            pos_err: Vec::new(),
        });
    }
    let path = dir.join("envelope.csv");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let bad = |line: usize, message: String| CampaignError::Format {
        path: path.display().to_string(),
        line,
        message,
    };
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .skip(1)
        .map(str::to_owned)
        .collect();
    let mut env = vec![Vec::new(); header.len()];
    let mut dt = 0.0;
    for (i, line) in lines.enumerate() {
        let cells: Vec<f64> = line
            .split(',')
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| bad(i + 2, format!("`{line}` is not a row of numbers")))?;
        if cells.len() != header.len() + 1 {
            return Err(bad(
                i + 2,
                format!("{} cells, expected {}", cells.len(), header.len() + 1),
            ));
        }
        if i == 1 {
            dt = cells[0];
        }
        for (e, v) in env.iter_mut().zip(&cells[1..]) {
            e.push(*v);
        }
    }
    let path = dir.join("campaign.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| CampaignError::Format {
        path: path.display().to_string(),
        line: e.line(),
        message: e.to_string(),
    })?;
    let spec: CampaignSpec =
        serde_json::from_value(v["spec"].clone()).map_err(|e| CampaignError::Format {
            path: path.display().to_string(),
            line: 0,
            message: format!("`spec`: {e}"),
        })?;
    if v["spec_hash"].as_str() != Some(spec.hash().as_str()) {
        return Err(CampaignError::Format {
            path: path.display().to_string(),
            line: 0,
            message: format!(
                "`spec_hash` {} is not the hash of its `spec` ({}): edited, or written by another smpc",
                v["spec_hash"],
                spec.hash()
            ),
        });
    }
    Ok(Shard {
        rows,
        order: header,
        envelope: env,
        spec,
        sample_period: dt,
    })
}

/// Merges shard directories into `out` (the same files as an unsharded campaign).
///
/// # Errors
/// [`CampaignError`] when a shard is unreadable or truncated, shards differ in what they
/// ran, a shard is missing or given twice, or a shard's rows are not exactly its seeds.
pub fn merge(dirs: &[&Path], out: &Path) -> Result<Aggregate, CampaignError> {
    let mut all = Vec::new();
    let mut indices: BTreeMap<u64, &Path> = BTreeMap::new();
    let mut count: Option<u64> = None;
    let mut order: Option<Vec<String>> = None;
    let mut spec: Option<CampaignSpec> = None;
    let mut envelope: Vec<Vec<f64>> = Vec::new();
    let mut dt = 0.0;
    for d in dirs {
        let Shard {
            rows,
            order: o,
            envelope: env,
            spec: mut s,
            sample_period: step,
        } = read_shard(d)?;
        let (i, n) = s
            .shard_index()
            .map_err(|e| CampaignError::Mismatch(format!("{}: campaign.json: {e}", d.display())))?;
        if count.is_some_and(|c| c != n) {
            return Err(CampaignError::Mismatch(format!(
                "{} is shard {i}/{n}, the first shard given is of {} shards",
                d.display(),
                count.unwrap_or(0)
            )));
        }
        count = Some(n);
        if let Some(first) = indices.insert(i, d) {
            return Err(CampaignError::Mismatch(format!(
                "shard {i}/{n} is given twice: {} and {}",
                first.display(),
                d.display()
            )));
        }
        // Exactly its seeds for each controller: a truncated or hand-cut file is refused.
        let seeds = shard_seeds(s.first_seed, s.runs, i, n);
        for c in &s.controllers {
            let got: Vec<u64> = rows
                .iter()
                .filter(|r| &r.controller == c)
                .map(|r| r.seed)
                .collect();
            let want: Vec<u64> = seeds.clone().collect();
            if got != want {
                let missing: Vec<u64> = want.iter().filter(|w| !got.contains(w)).copied().collect();
                return Err(CampaignError::Mismatch(format!(
                    "{}: shard {i}/{n} has {} runs of {c}, expected {} (seeds {}..{}){}",
                    d.display(),
                    got.len(),
                    want.len(),
                    seeds.start,
                    seeds.end,
                    match missing.first() {
                        Some(m) => format!("; seed {m} is missing ({} in all)", missing.len()),
                        None => String::from("; seeds out of order or outside the shard"),
                    }
                )));
            }
        }
        if rows.iter().any(|r| !s.controllers.contains(&r.controller)) {
            return Err(CampaignError::Mismatch(format!(
                "{}: campaign.csv has rows of a controller its spec does not name",
                d.display()
            )));
        }
        s.shard = None;
        match (&order, &spec) {
            (Some(o0), Some(s0)) => {
                if o0 != &o || s0 != &s {
                    return Err(CampaignError::Mismatch(format!(
                        "{} ran another campaign (controllers {o:?}, spec {s:?}) than the first shard ({o0:?}, {s0:?})",
                        d.display()
                    )));
                }
            }
            _ => {
                order = Some(o.clone());
                spec = Some(s);
                envelope = vec![Vec::new(); o.len()];
            }
        }
        if step > 0.0 {
            dt = step;
        }
        for (e, new) in envelope.iter_mut().zip(env) {
            if e.len() < new.len() {
                e.resize(new.len(), 0.0);
            }
            for (a, b) in e.iter_mut().zip(new) {
                *a = a.max(b);
            }
        }
        all.extend(rows);
    }
    let n = count.unwrap_or(0);
    let missing: Vec<String> = (1..=n)
        .filter(|i| !indices.contains_key(i))
        .map(|i| format!("{i}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(CampaignError::Mismatch(format!(
            "shard(s) {} missing: a merge needs all {n} shards",
            missing.join(", ")
        )));
    }
    let order = order.unwrap_or_default();
    let mut seen = std::collections::BTreeSet::new();
    for r in &all {
        if !seen.insert((r.controller.clone(), r.seed)) {
            return Err(CampaignError::Mismatch(format!(
                "seed {} of {} is in more than one shard",
                r.seed, r.controller
            )));
        }
    }
    write(
        out,
        &mut all,
        &envelope,
        &order,
        spec.unwrap_or_default(),
        dt,
    )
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
