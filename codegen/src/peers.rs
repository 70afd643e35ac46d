//! `cargo xtask bench-peers`: the aggregation and the Markdown report of the peer
//! comparison (the measurements are made by `runtime/src/bin/smpc-peers.rs` and
//! `bench/peers.py`; the xtask runs them in alternating rounds, see `bench/README.md`).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Deserialize;

/// Relative objective gap to the reference above which a time is not reported.
pub const MAX_OBJECTIVE_GAP: f64 = 1e-6;

/// One solver's results on one problem set in one round (what both halves write).
#[derive(Debug, Clone, Deserialize)]
pub struct Timing {
    /// Solver and its settings.
    pub solver: String,
    /// Problem set: `ocp2_all_bounds`, `ocp2`, `ocp2_qp` or `ocp1`.
    pub problem: String,
    /// Solve times \[s\].
    pub times: Vec<f64>,
    /// Objective per instance.
    pub objectives: Vec<f64>,
    /// Iterations per instance.
    pub iterations: Vec<u32>,
    /// Instances not solved.
    pub failures: usize,
}

/// One line of the report: a solver on a problem set, over all rounds.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Solver.
    pub solver: String,
    /// Problem set.
    pub problem: String,
    /// Median solve time over every solve of every round \[s\].
    pub median_s: f64,
    /// Solves timed.
    pub samples: usize,
    /// Mean iterations per instance.
    pub iterations: f64,
    /// Instances not solved (any round).
    pub failures: usize,
    /// Largest relative objective gap to the reference over the instances (None for the
    /// reference itself or when the instance counts differ).
    pub gap: Option<f64>,
}

impl Row {
    /// The time may be reported: every instance solved, at the reference's optimum.
    pub fn valid(&self) -> bool {
        self.failures == 0 && self.gap.is_none_or(|g| g <= MAX_OBJECTIVE_GAP)
    }
}

/// The reference (solver, problem) each problem set's objectives are checked against:
/// Clarabel-rs with its defaults (tolerance 1e-8) for the QPs — the all-bounds
/// formulation has the same optimum as `ocp2`, which checks that the dropped rows were
/// inactive — and the project's SQP for OCP 1.
pub fn reference(problem: &str) -> (&'static str, &'static str) {
    match problem {
        "ocp2_qp" => ("clarabel-rs defaults", "ocp2_qp"),
        "ocp1" => ("smooth-mpc SQP (Riccati QPs)", "ocp1"),
        _ => ("clarabel-rs defaults", "ocp2"),
    }
}

/// Merges the rounds (times of the same solver and problem pooled, objectives and
/// iterations from the first round) and checks each against its reference.
pub fn aggregate(rounds: &[Vec<Timing>]) -> Vec<Row> {
    let mut merged: Vec<Timing> = Vec::new();
    for t in rounds.iter().flatten() {
        match merged
            .iter_mut()
            .find(|m| m.solver == t.solver && m.problem == t.problem)
        {
            Some(m) => {
                m.times.extend_from_slice(&t.times);
                m.failures += t.failures;
            }
            None => merged.push(t.clone()),
        }
    }
    let objectives: BTreeMap<(String, String), Vec<f64>> = merged
        .iter()
        .map(|m| ((m.solver.clone(), m.problem.clone()), m.objectives.clone()))
        .collect();
    merged
        .into_iter()
        .map(|m| {
            let (rs, rp) = reference(&m.problem);
            let gap = if m.solver == rs && m.problem == rp {
                None
            } else {
                objectives
                    .get(&(rs.to_owned(), rp.to_owned()))
                    .filter(|r| r.len() == m.objectives.len())
                    .map(|r| {
                        r.iter()
                            .zip(&m.objectives)
                            .map(|(a, b)| (a - b).abs() / a.abs().max(1.0))
                            .fold(0.0, f64::max)
                    })
                    .or(Some(f64::INFINITY))
            };
            let mut times = m.times.clone();
            times.sort_by(f64::total_cmp);
            Row {
                median_s: times.get(times.len() / 2).copied().unwrap_or(f64::NAN),
                samples: times.len(),
                iterations: m.iterations.iter().map(|&i| f64::from(i)).sum::<f64>()
                    / m.iterations.len().max(1) as f64,
                failures: m.failures,
                gap,
                solver: m.solver,
                problem: m.problem,
            }
        })
        .collect()
}

/// A duration in ns, µs, ms or s.
pub fn fmt_time(s: f64) -> String {
    if !s.is_finite() {
        "-".to_owned()
    } else if s >= 1.0 {
        format!("{s:.2} s")
    } else if s >= 1e-3 {
        format!("{:.2} ms", s * 1e3)
    } else if s >= 1e-6 {
        format!("{:.1} µs", s * 1e6)
    } else {
        format!("{:.0} ns", s * 1e9)
    }
}

/// The self costs of a callgrind profile (`callgrind_annotate --auto=no` output), merged
/// by function over the source files their code was inlined from, and the total.
pub fn callgrind_self_costs(annotate_output: &str) -> (BTreeMap<String, u64>, u64) {
    let mut total = 0u64;
    let mut by: BTreeMap<String, u64> = BTreeMap::new();
    for line in annotate_output.lines() {
        let line = line.trim();
        let Some((count, rest)) = line.split_once(' ') else {
            continue;
        };
        let Ok(count) = count.replace(',', "").parse::<u64>() else {
            continue;
        };
        let Some((_, name)) = rest.split_once(')') else {
            continue;
        };
        let name = name.trim();
        if name.starts_with("PROGRAM TOTALS") {
            total = count;
            continue;
        }
        if name.starts_with("events annotated") || name.starts_with('<') {
            continue;
        }
        let function = name.split_once(':').map_or(name, |(_, f)| f);
        let function = function.split(" [").next().unwrap_or(function).trim();
        // Call counts ("(800x)") are not part of the name.
        let function = match function.rsplit_once(" (") {
            Some((f, count)) if count.ends_with("x)") => f,
            _ => function,
        };
        *by.entry(function.to_owned()).or_default() += count;
    }
    (by, total)
}

/// The largest self costs of `long` minus `short` (two profiles of the same program that
/// differ only in how many timed passes they make, so that one-time set-up cancels):
/// (function, instructions, share of the difference's total), and that total.
pub fn callgrind_top_difference(
    long: &str,
    short: &str,
    top: usize,
) -> (Vec<(String, u64, f64)>, u64) {
    let (l, lt) = callgrind_self_costs(long);
    let (s, st) = callgrind_self_costs(short);
    let total = lt.saturating_sub(st);
    let mut v: Vec<(String, u64, f64)> = l
        .into_iter()
        .map(|(f, c)| {
            let d = c.saturating_sub(s.get(&f).copied().unwrap_or(0));
            let share = if total > 0 {
                d as f64 / total as f64
            } else {
                0.0
            };
            (f, d, share)
        })
        .collect();
    v.sort_by_key(|e| std::cmp::Reverse(e.1));
    v.truncate(top);
    (v, total)
}

/// The machine and the run, for the report's header.
#[derive(Debug, Clone, Default)]
pub struct RunInfo {
    /// `date -u` of the run.
    pub date: String,
    /// CPU model (/proc/cpuinfo).
    pub cpu: String,
    /// Cores the process may use.
    pub cores: usize,
    /// The level-2 cache of cpu0 (sysfs `cache/index*/size` of level 2), if known.
    pub l2_cache: Option<String>,
    /// Peer versions (JSON object from `peers.py versions`).
    pub versions: String,
    /// Rounds and passes per round.
    pub rounds: usize,
    /// Passes over the instances per round.
    pub reps: usize,
    /// OCP 2 instances per problem set.
    pub instances: usize,
}

/// Problem sets as the report names them.
fn problem_name(p: &str) -> &str {
    match p {
        "ocp2_all_bounds" => "OCP 2, every state bounded",
        "ocp2" => "OCP 2 (the controller's)",
        "ocp2_qp" => "OCP 2 without terminal cone (pure QP)",
        "ocp1" => "OCP 1 (nonlinear, from x₀)",
        other => other,
    }
}

/// The peer table: every row, its median, iterations, objective gap, and the ratio to
/// the project's solve of the same problem (the Riccati solver for OCP 2, the SQP for
/// OCP 1) and to the controller's OCP 2 solve.
pub fn peer_table(rows: &[Row]) -> String {
    let project = |problem: &str| {
        let solver = if problem == "ocp1" {
            "smooth-mpc SQP (Riccati QPs)"
        } else {
            "smooth-mpc Riccati IPM"
        };
        rows.iter()
            .find(|r| r.solver == solver && r.problem == problem && r.valid())
            .map(|r| r.median_s)
    };
    let controller = project("ocp2");
    let mut out = String::from(
        "| problem | solver | median solve | iterations | objective gap | × the project on this problem | × the controller's OCP 2 |\n|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let gap = match r.gap {
            None => "reference".to_owned(),
            Some(g) if g.is_finite() => format!("{g:.1e}"),
            Some(_) => "n/a".to_owned(),
        };
        let (time, ratio, vs_ctrl) = if r.valid() {
            let ratio = |base: Option<f64>| {
                base.map_or_else(|| "-".to_owned(), |b| format!("{:.1}", r.median_s / b))
            };
            (
                fmt_time(r.median_s),
                ratio(project(&r.problem)),
                ratio(controller),
            )
        } else {
            (
                format!("not reported ({} failed, gap {gap})", r.failures),
                "-".to_owned(),
                "-".to_owned(),
            )
        };
        let _ = writeln!(
            out,
            "| {} | {} | {time} | {:.1} | {gap} | {ratio} | {vs_ctrl} |",
            problem_name(&r.problem),
            r.solver,
            r.iterations
        );
    }
    out
}

/// One scaling measurement (from `peers scaling`).
#[derive(Debug, Clone, Deserialize)]
pub struct Scaling {
    /// Solver.
    pub solver: String,
    /// Horizon.
    pub n: usize,
    /// Median solve time \[s\].
    pub median_s: f64,
    /// Mean iterations.
    pub mean_iterations: f64,
    /// Worst relative objective gap to the reference solve of the same instances.
    #[serde(default)]
    pub max_objective_gap: f64,
    /// The solver's workspace plus the stage data a solve reads \[bytes\] (Riccati rows).
    #[serde(default)]
    pub memory_bytes: Option<usize>,
}

/// Objective gaps above this are flagged in the scaling table (the peer table's check).
pub const SCALING_GAP_FLAG: f64 = 1e-6;

/// The scaling table: time per solver and N (a cell whose objective strays more than
/// [`SCALING_GAP_FLAG`] says so), the growth from N = 30 and from N = 100 to N = 1000
/// against the horizon's growth (≤ 1 is at most linear), and the log-log slope of the
/// time over N = 30 … 1000 (1 is linear).
pub fn scaling_table(rows: &[Scaling]) -> String {
    let mut solvers: Vec<&str> = Vec::new();
    for r in rows {
        if !solvers.contains(&r.solver.as_str()) {
            solvers.push(&r.solver);
        }
    }
    let mut ns: Vec<usize> = rows.iter().map(|r| r.n).collect();
    ns.sort_unstable();
    ns.dedup();
    let get = |s: &str, n: usize| rows.iter().find(|r| r.solver == s && r.n == n);
    let mut out = String::from("| N |");
    for s in &solvers {
        let _ = write!(out, " {s} (iterations) |");
    }
    out.push_str(" Riccati time per stage and iteration (its workspace + data) |\n|---|");
    out.push_str(&"---|".repeat(solvers.len() + 1));
    out.push('\n');
    for &n in &ns {
        let _ = write!(out, "| {n} |");
        for s in &solvers {
            match get(s, n) {
                Some(r) => {
                    let _ = write!(
                        out,
                        " {} ({:.1}){} |",
                        fmt_time(r.median_s),
                        r.mean_iterations,
                        if r.max_objective_gap > SCALING_GAP_FLAG {
                            format!(" objective gap {:.1e}", r.max_objective_gap)
                        } else {
                            String::new()
                        }
                    );
                }
                None => out.push_str(" - |"),
            }
        }
        match solvers.first().and_then(|s| get(s, n)) {
            Some(r) => {
                let _ = write!(
                    out,
                    " {:.2} µs",
                    r.median_s * 1e6 / (n as f64 * r.mean_iterations)
                );
                if let Some(b) = r.memory_bytes {
                    let _ = write!(out, " ({:.2} MiB)", b as f64 / (1024.0 * 1024.0));
                }
                out.push_str(" |\n");
            }
            None => out.push_str(" - |\n"),
        }
    }
    for from in [30usize, 100] {
        let _ = write!(out, "| growth {from} → 1000 / (1000/{from}) |");
        for s in &solvers {
            match (get(s, from), get(s, 1000)) {
                (Some(a), Some(b)) => {
                    let _ = write!(
                        out,
                        " {:.2} |",
                        b.median_s / a.median_s / (1000.0 / from as f64)
                    );
                }
                _ => out.push_str(" - |"),
            }
        }
        out.push_str(" |\n");
    }
    out.push_str("| log-log slope, N = 30 … 1000 (least squares) |");
    for s in &solvers {
        let points: Vec<(f64, f64)> = ns
            .iter()
            .filter(|&&n| (30..=1000).contains(&n))
            .filter_map(|&n| get(s, n).map(|r| ((n as f64).ln(), r.median_s.ln())))
            .collect();
        match loglog_slope(&points) {
            Some(slope) => {
                let _ = write!(out, " {slope:.3} |");
            }
            None => out.push_str(" - |"),
        }
    }
    out.push_str(" |\n");
    out
}

/// The least-squares slope of y on x (None for fewer than two distinct x).
fn loglog_slope(points: &[(f64, f64)]) -> Option<f64> {
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
    let (sxy, sxx) = points.iter().fold((0.0, 0.0), |(a, b), p| {
        (a + (p.0 - mx) * (p.1 - my), b + (p.0 - mx) * (p.0 - mx))
    });
    (points.len() >= 2 && sxx > 0.0).then(|| sxy / sxx)
}

/// The `## The track task against an NMPC` section of `RESULTS.md`: the project's
/// closed-loop total_cost and warm solve times on the paper's track task (`smpc-peers
/// track`, `track.json`) beside CasADi NMPC loops with the same stage cost (IPOPT and
/// fatrop, `bench/nmpc_track.py`, `nmpc.json`), each J as a ratio to the best NMPC without
/// a terminal set.
pub fn track_markdown(track: &serde_json::Value, nmpc: &serde_json::Value) -> String {
    use std::fmt::Write as _;
    let samples = track["samples"].as_u64().unwrap_or(0);
    let (title, what) = if track["task"] == "reach" {
        ("reach", "the paper's reach task (target (2, 6)")
    } else {
        ("track", "the paper's track task (Eq. 45")
    };
    let mut md = format!(
        "\n## The {title} task in closed loop, against NMPC peers\n\nClosed loop on {what}, {samples} samples, no disturbance), the project's controllers as `smpc simulate --task {title}` runs them, beside CasADi NMPC loops on the same plant with the same stage cost (`bench/nmpc_track.py`: multiple shooting, RK4 of the model's `model.py`, exact Hessians; IPOPT's defaults, and fatrop on the project's OCP 1; each warm-started from the shifted solution). J is `summary.json`'s total_cost; the ratio is to the best NMPC without a terminal set. Solve times are the wall clock of each solve along the loop, the first (cold) one left out: for `ideal` the SQP to convergence, for `rti` the feedback phase (the tangential predictor u₀ + K₀(x − x̂) of the QP its preparation phase solved from the predicted state x̂), for `smooth` OCP 2 (solved ahead, off the loop's critical path); for the peers the solver call.\n\n| loop | total_cost | ratio | failed solves | solve median / p99 |\n|---|---|---|---|---|\n"
    );
    let best = nmpc
        .as_object()
        .into_iter()
        .flatten()
        .filter(|(k, _)| k.starts_with("no terminal set"))
        .filter_map(|(_, v)| v["total_cost"].as_f64())
        .fold(f64::INFINITY, f64::min);
    let times: Vec<(&str, f64, f64)> = track["solve_time_s"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|t| Some((t[0].as_str()?, t[1].as_f64()?, t[2].as_f64()?)))
        .collect();
    let ms = |m: f64, p: f64| format!("{} / {}", fmt_time(m), fmt_time(p));
    for pair in track["total_cost"].as_array().into_iter().flatten() {
        if let (Some(name), Some(j)) = (pair[0].as_str(), pair[1].as_f64()) {
            let t = times
                .iter()
                .find(|t| t.0 == name)
                .map_or("-".to_owned(), |t| ms(t.1, t.2));
            let _ = writeln!(
                md,
                "| smooth-mpc {name} | {j:.6} | {:.4} | - | {t} |",
                j / best
            );
        }
    }
    let pair = |key: &str| Some((track[key][0].as_f64()?, track[key][1].as_f64()?));
    let rti_lines = match (pair("rti_preparation_s"), pair("rti_sample_s")) {
        (Some(p), Some(s)) => format!(
            "\nRTI's preparation phase (run after each input is sent: the prediction, the shift, the linearisation with the Lagrangian Hessian, the QP and K₀) takes {} (median) / {} (p99); a whole RTI sample, feedback and preparation, {} / {}.\n",
            fmt_time(p.0),
            fmt_time(p.1),
            fmt_time(s.0),
            fmt_time(s.1)
        ),
        _ => String::new(),
    };
    for (name, v) in nmpc.as_object().into_iter().flatten() {
        let j = v["total_cost"].as_f64().unwrap_or(f64::NAN);
        let (solver, label) = match name.strip_suffix(", fatrop") {
            Some(base) => ("fatrop", base),
            None => ("ipopt", name.as_str()),
        };
        let t = match (v["solve_median_s"].as_f64(), v["solve_p99_s"].as_f64()) {
            (Some(m), Some(p)) => ms(m, p),
            _ => "-".to_owned(),
        };
        let _ = writeln!(
            md,
            "| casadi + {solver} NMPC, {label} | {j:.6} | {:.4} | {} of {} | {t} |",
            j / best,
            v["failures"],
            v["solves"]
        );
    }
    md + &rti_lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(solver: &str, problem: &str, times: &[f64], objectives: &[f64]) -> Timing {
        Timing {
            solver: solver.to_owned(),
            problem: problem.to_owned(),
            times: times.to_vec(),
            objectives: objectives.to_vec(),
            iterations: vec![10; objectives.len()],
            failures: 0,
        }
    }

    #[test]
    fn rounds_pool_and_objectives_are_checked_against_the_reference() {
        let r0 = vec![
            t("clarabel-rs defaults", "ocp2", &[3.0, 1.0], &[-100.0, 5.0]),
            t("smooth-mpc Riccati IPM", "ocp2", &[1.0], &[-100.00001, 5.0]),
            t("osqp", "ocp2", &[0.5], &[-99.0, 5.0]),
        ];
        let r1 = vec![
            t("clarabel-rs defaults", "ocp2", &[2.0], &[-100.0, 5.0]),
            t(
                "smooth-mpc Riccati IPM",
                "ocp2",
                &[2.0, 3.0],
                &[-100.0, 5.0],
            ),
        ];
        let rows = aggregate(&[r0, r1]);
        let by = |s: &str| rows.iter().find(|r| r.solver == s).expect("row");
        assert_eq!(by("clarabel-rs defaults").median_s, 2.0);
        assert_eq!(by("clarabel-rs defaults").samples, 3);
        assert_eq!(by("clarabel-rs defaults").gap, None);
        let ric = by("smooth-mpc Riccati IPM");
        assert_eq!(ric.median_s, 2.0);
        assert!(ric.gap.expect("gap") <= 1.1e-7 && ric.valid());
        // 1 % off: not reported.
        assert!(!by("osqp").valid());
        let table = peer_table(&rows);
        assert!(table.contains("not reported"), "{table}");
        assert!(table.contains("| OCP 2 (the controller's) | smooth-mpc Riccati IPM | 2.00 s"));
    }

    #[test]
    fn callgrind_self_costs_merge_over_inlined_files_and_set_up_cancels() {
        let profile = |factor: u64, solve: u64, setup: u64| {
            format!(
                "{total} (100.0%)  PROGRAM TOTALS\n\
                 Ir  file:function\n\
                 {factor} (40.00%)  /c/qdldl.rs:clarabel::qdldl::_factor (800x) [/bin/peers]\n\
                 {solve} (30.00%)  /rustc/x/zip.rs:clarabel::qdldl::solve\n\
                 10 (1.00%)  /rustc/x/arith.rs:clarabel::qdldl::_factor\n\
                 {setup} (9.00%)  /c/amd.rs:clarabel::amd\n",
                total = factor + solve + 10 + setup
            )
        };
        let (costs, total) = callgrind_self_costs(&profile(400, 300, 90));
        assert_eq!(total, 800);
        assert_eq!(costs["clarabel::qdldl::_factor"], 410);
        // Three passes against one: the set-up (amd) is the same in both and cancels.
        let (top, total) =
            callgrind_top_difference(&profile(1200, 900, 90), &profile(400, 300, 90), 2);
        assert_eq!(total, 1400);
        assert_eq!(top[0].0, "clarabel::qdldl::_factor");
        assert_eq!(top[0].1, 800);
        assert!((top[0].2 - 800.0 / 1400.0).abs() < 1e-12);
        assert_eq!(top[1].0, "clarabel::qdldl::solve");
    }

    #[test]
    fn scaling_growth_is_relative_to_the_horizon() {
        let s = |n: usize, t: f64, gap: f64| Scaling {
            solver: "smooth-mpc Riccati IPM".to_owned(),
            n,
            median_s: t,
            mean_iterations: 10.0,
            max_objective_gap: gap,
            memory_bytes: Some(n * 1024 * 1024 / 1000),
        };
        let table = scaling_table(&[
            s(30, 1e-4, 0.0),
            s(100, 1e-4 * 100.0 / 30.0, 2e-5),
            s(1000, 1e-4 * 1000.0 / 30.0 * 0.9, 1e-7),
        ]);
        assert!(
            table.contains("| growth 30 → 1000 / (1000/30) | 0.90 |"),
            "{table}"
        );
        assert!(
            table.contains("| growth 100 → 1000 / (1000/100) | 0.90 |"),
            "{table}"
        );
        // Time ∝ N^1 from 30 to 100, then 0.9× that at 1000: the slope is below 1.
        let slope = loglog_slope(&[
            ((30f64).ln(), (1e-4f64).ln()),
            ((100f64).ln(), (1e-4 * 100.0 / 30.0f64).ln()),
            ((1000f64).ln(), (1e-4 * 1000.0 / 30.0 * 0.9f64).ln()),
        ])
        .expect("three points");
        assert!(slope < 1.0 && slope > 0.95, "{slope}");
        assert!(
            table.contains(&format!(
                "| log-log slope, N = 30 … 1000 (least squares) | {slope:.3} |"
            )),
            "{table}"
        );
        assert!(table.contains(" µs (1.00 MiB) |"), "{table}");
        assert_eq!(loglog_slope(&[(1.0, 2.0), (2.0, 4.0)]), Some(2.0));
        assert_eq!(loglog_slope(&[(1.0, 2.0)]), None);
        // Only the N = 100 cell strays from the reference by more than 1e-6.
        assert_eq!(table.matches("objective gap").count(), 1, "{table}");
        assert!(table.contains("(10.0) objective gap 2.0e-5 |"), "{table}");
    }
}
