//! cargo xtask bench-peers: the OCP 1 and OCP 2 comparison with the peer solvers (fatrop,
//! HPIPM, acados, Clarabel) run side by side, and its results table.

use super::*;

pub(super) fn bench_peers(
    root: &std::path::Path,
    rounds: usize,
    reps: usize,
    profile: bool,
) -> Result<()> {
    use smooth_mpc_codegen::peers::{self, RunInfo, Timing};
    use std::fmt::Write as _;
    if rounds == 0 || reps == 0 {
        bail!("--rounds and --reps must be at least 1");
    }
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let py = venv::ensure(root)?;
    eprintln!("==> building smpc-peers and smpc (release)");
    output(
        Command::new(&cargo)
            .args([
                "build",
                "--release",
                "-p",
                "smooth-mpc-bench",
                "-p",
                "smooth-mpc-runtime",
                "--bin",
                "smpc-peers",
                "--bin",
                "smpc",
            ])
            .current_dir(root),
        "cargo build",
    )?;
    let release = root.join("target").join("release");
    let peers_bin = release.join("smpc-peers");
    let script = root.join("bench").join("peers.py");
    let dir = root.join("target").join("peers");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let d = dir.display().to_string();
    output(
        Command::new(&peers_bin).args(["export", &d]),
        "peers export",
    )?;
    let mut all = Vec::new();
    for r in 0..rounds {
        eprintln!("==> round {} of {rounds}: Rust, then Python", r + 1);
        let (rs, reps_s) = (r.to_string(), reps.to_string());
        output(
            Command::new(&peers_bin).args(["time", &d, &rs, &reps_s]),
            "peers time",
        )?;
        output(
            Command::new(&py)
                .arg(&script)
                .args(["time", &d, &rs, &reps_s]),
            "bench/peers.py time",
        )?;
        let mut round: Vec<Timing> = read_json(&dir.join(format!("rust-{r}.json")))?;
        round.extend(read_json::<Vec<Timing>>(
            &dir.join(format!("python-{r}.json")),
        )?);
        all.push(round);
    }
    let rows = peers::aggregate(&all);
    let bench = root.join("bench");
    eprintln!("==> scaling in N");
    output(
        Command::new(&peers_bin).args(["scaling", &bench.display().to_string(), &reps.to_string()]),
        "peers scaling",
    )?;
    let scaling: Vec<peers::Scaling> = read_json(&bench.join("scaling.json"))?;
    eprintln!("==> memory");
    let footprint: serde_json::Value = serde_json::from_str(&output(
        Command::new(&peers_bin).arg("memory"),
        "peers memory",
    )?)?;
    let rss: serde_json::Value = serde_json::from_str(&output(
        Command::new(&py).arg(&script).args([
            "memory",
            &release.join("smpc").display().to_string(),
            &dir.join("demo").display().to_string(),
        ]),
        "bench/peers.py memory",
    )?)?;
    let mut track_md = String::new();
    for (task, nmpc) in [("track", "nmpc.json"), ("reach", "nmpc-reach.json")] {
        eprintln!("==> the {task} task in closed loop against IPOPT and fatrop NMPC loops");
        output(
            Command::new(&peers_bin).args([task, &d]),
            &format!("peers {task}"),
        )?;
        output(
            Command::new(&py)
                .arg(root.join("bench").join("nmpc_track.py"))
                .args([&d, task]),
            "bench/nmpc_track.py",
        )?;
        track_md += &peers::track_markdown(
            &read_json(&dir.join(format!("{task}.json")))?,
            &read_json(&dir.join(nmpc))?,
        );
    }
    let versions = output(
        Command::new(&py).arg(&script).arg("versions"),
        "bench/peers.py versions",
    )?;
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".to_owned());
    let info = RunInfo {
        date: output(
            Command::new("date").args(["-u", "+%Y-%m-%d %H:%M UTC"]),
            "date",
        )
        .unwrap_or_default()
        .trim()
        .to_owned(),
        cpu,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        l2_cache: l2_cache(),
        versions: versions.trim().to_owned(),
        rounds,
        reps,
        instances: all
            .first()
            .and_then(|r| r.iter().find(|t| t.problem == "ocp2"))
            .map_or(0, |t| t.objectives.len()),
    };
    let mut profile_md = String::new();
    let have_valgrind = Command::new("valgrind")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !profile {
        profile_md.push_str("Skipped (`--no-profile`).\n");
    } else if !have_valgrind {
        eprintln!("==> profile skipped: valgrind is not installed");
        profile_md.push_str("Skipped: valgrind is not installed on this machine.\n");
    } else {
        eprintln!("==> callgrind profiles");
        for (label, only, toggle) in [
            (
                "Clarabel-rs with the controller's settings",
                "clarabel-rs tuned (the controller's) ocp2",
                "*QpSolver*solve*",
            ),
            (
                "smooth-mpc Riccati IPM",
                "smooth-mpc Riccati IPM ocp2",
                "*RiccatiSolver*solve*",
            ),
        ] {
            let name = if toggle.contains("Qp") {
                "clarabel"
            } else {
                "riccati"
            };
            let mut annotated = Vec::new();
            for passes in ["1", "3"] {
                let out_file = dir.join(format!("callgrind-{name}-{passes}.out"));
                output(
                    Command::new("valgrind")
                        .arg("--tool=callgrind")
                        .arg(format!("--callgrind-out-file={}", out_file.display()))
                        .arg(format!("--toggle-collect={toggle}"))
                        .arg(&peers_bin)
                        .args(["time", &d, "99", passes, only]),
                    "valgrind",
                )?;
                annotated.push(output(
                    Command::new("callgrind_annotate")
                        .arg("--auto=no")
                        .arg(&out_file),
                    "callgrind_annotate",
                )?);
            }
            let (top, total) = peers::callgrind_top_difference(&annotated[1], &annotated[0], 6);
            let solves = 2 * info.instances;
            let _ = writeln!(
                profile_md,
                "\n**{label}**: {total} instructions in {solves} OCP 2 solve calls, {} per solve: the profile of 3 timed passes minus that of 1, so that the untimed first pass and any set-up cancel (`valgrind --tool=callgrind --toggle-collect='{toggle}' target/release/smpc-peers time target/peers 99 <passes> \"{only}\"`, `callgrind_annotate --auto=no`):\n\n| function (self cost) | instructions | share |\n|---|---|---|",
                total / solves.max(1) as u64
            );
            for (f, c, share) in top {
                let _ = writeln!(
                    profile_md,
                    "| `{}` | {c} | {:.1} % |",
                    f.replace('|', "\\|"),
                    share * 100.0
                );
            }
        }
    }
    let mut md = results_markdown(&info, &rows, &scaling, &footprint, &rss, &profile_md);
    md.push_str(&track_md);
    let path = bench.join("RESULTS.md");
    std::fs::write(&path, &md).with_context(|| format!("writing {}", path.display()))?;
    println!("{md}");
    eprintln!("wrote {}", path.display());
    if let Some(r) = rows.iter().find(|r| !r.valid()) {
        eprintln!(
            "note: {} on {} did not reach the reference optimum (gap {:?}, {} failures); its time is not reported",
            r.solver, r.problem, r.gap, r.failures
        );
    }
    Ok(())
}

fn results_markdown(
    info: &smooth_mpc_codegen::peers::RunInfo,
    rows: &[smooth_mpc_codegen::peers::Row],
    scaling: &[smooth_mpc_codegen::peers::Scaling],
    footprint: &serde_json::Value,
    rss: &serde_json::Value,
    profile: &str,
) -> String {
    use smooth_mpc_codegen::peers;
    use std::fmt::Write as _;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# smooth-mpc: benchmark results\n\nRegenerated by `cargo xtask bench-peers` (do not edit): {}, {} ({} cores available, L2 cache {} per core), peers {}.\n",
        info.date,
        info.cpu,
        info.cores,
        info.l2_cache.as_deref().unwrap_or("unknown"),
        info.versions
    );
    let _ = writeln!(
        md,
        "## The paper's problem, side by side\n\nThe {} OCP 2 instances are the QPs the smooth controller solves in the paper's reach run (three-link arm, N = 30, nx = 5, nu = 3, m = 4, no disturbance), exported once (`target/peers/problems.json`); OCP 1 is the nonlinear problem from the initial state (multiple shooting, RK4 with 4 sub-steps, solved from the zero-input rollout). {} rounds, each the Rust solvers then the Python ones, {} passes over the instances per solver and round; a QP solver object is set up once and given value-only updates; the time is the solve call's alone (Python: `time.perf_counter` around it). A time is reported only when the solver solved every instance and its objective is within {:.0e} (relative) of the reference's on each: Clarabel-rs with its defaults (tolerance 1e-8) for the QPs, the project's SQP for OCP 1.\n",
        info.instances,
        info.rounds,
        info.reps,
        peers::MAX_OBJECTIVE_GAP
    );
    md.push_str(&peers::peer_table(rows));
    md.push_str("\nFormulations: *every state bounded* is OCP 2 as written (the endpoint's ±8 box too); *the controller's* drops the endpoint rows, which cannot be active (‖p‖ ≤ L1 + L2 + L3 = 7.63 < 8; the objective agrees with the all-bounds one, checked above); the *pure QP* drops the terminal cone so that OSQP can take it. Clarabel's settings steps on OCP 2 are the rows from *defaults* through *tuned* (no equilibration, no iterative refinement, tolerance 1e-7: `runtime/control/src/qp.rs`, `ocp2_settings`); the controller solves OCP 2 with the Riccati solver (`runtime/control/src/riccati/`) and keeps tuned Clarabel as its backup.\n");
    let _ = writeln!(
        md,
        "\n## OCP 2 against the horizon\n\nnx = 5, nu = 3, the `qp` bench's data (`bench/scaling.json`; log-log plot `bench/scaling.png`, `bench/scaling.svg`, dashed: linear growth through the Riccati solver's N = 30 point): the arm linearised at a fixed configuration, its endpoint driven from (0, 4) to (1, 5), which it reaches and holds by stage 21, so that from N = 30 on a longer horizon adds stages at rest and N changes the problem's size only. The *paper's target (2, 6)* rows are the same with the farther target: at N = 30 still on the way, from N ≈ 35 with a braking arc, so its problem changes between N = 30 and 100. 8 instances, 20 timed passes after an untimed one; iterations are the mean over the 8. A cell whose objective differs from the default Riccati solve's by more than 1e-6 (relative) says so.\n"
    );
    md.push_str(&peers::scaling_table(scaling));
    md.push_str("\nTime per stage and iteration is the Riccati solver's median divided by N and its mean iterations; beside it, the bytes a solve works through (`RiccatiSolver::workspace_bytes` plus the instance's stage data), to hold against the L2 cache above.\n");
    let bytes = |v: &serde_json::Value| {
        v.as_u64().map_or_else(
            || "-".to_owned(),
            |b| format!("{:.1} KiB", b as f64 / 1024.0),
        )
    };
    let _ = writeln!(
        md,
        "\n## Memory\n\n| what | bytes |\n|---|---|\n| peak resident memory of `smpc demo` (getrusage of the child) | {} |\n| smooth controller's heap after set-up (counting allocator) | {} |\n| … after its first OCP 2 (the Clarabel backup built) | {} |\n| the controller value itself (stack) | {} B |",
        rss["peak_rss_bytes"].as_u64().map_or_else(
            || "-".to_owned(),
            |b| format!("{:.1} MiB", b as f64 / 1048576.0)
        ),
        bytes(&footprint["controller_after_setup_bytes"]),
        bytes(&footprint["controller_after_first_ocp2_bytes"]),
        footprint["controller_inline_bytes"]
    );
    let _ = writeln!(md, "\n## Profile of one OCP 2 solve\n{profile}");
    md
}

/// Criterion medians as Markdown: one table per group, a row per parameter, a column per
/// function, and the ratio of every other function to the first one.
pub(super) fn bench_table(dir: &std::path::Path) -> Result<String> {
    use std::collections::BTreeMap;
    use std::fmt::Write as _;
    let mut groups: BTreeMap<String, BTreeMap<String, BTreeMap<String, f64>>> = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.ends_with("new/estimates.json") {
                let rel: Vec<String> = p
                    .strip_prefix(dir)
                    .unwrap_or(&p)
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                // group/function[/param]/new/estimates.json
                let (group, function, param) = match rel.len() {
                    5 => (rel[0].clone(), rel[1].clone(), rel[2].clone()),
                    4 => (rel[0].clone(), rel[1].clone(), String::new()),
                    _ => continue,
                };
                let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p)?)?;
                if let Some(m) = v["median"]["point_estimate"].as_f64() {
                    groups
                        .entry(group)
                        .or_default()
                        .entry(function)
                        .or_default()
                        .insert(param, m);
                }
            }
        }
    }
    if groups.is_empty() {
        bail!(
            "no criterion results under {}; run `cargo bench` first",
            dir.display()
        );
    }
    let fmt_ns = |ns: f64| {
        if ns >= 1e6 {
            format!("{:.2} ms", ns / 1e6)
        } else if ns >= 1e3 {
            format!("{:.2} µs", ns / 1e3)
        } else {
            format!("{ns:.0} ns")
        }
    };
    let mut out = String::new();
    for (group, functions) in &groups {
        let names: Vec<&String> = functions.keys().collect();
        let mut params: Vec<&String> = functions.values().flat_map(|m| m.keys()).collect();
        params.sort_by_key(|p| (p.parse::<f64>().unwrap_or(f64::MAX) as u64, (*p).clone()));
        params.dedup();
        let _ = writeln!(out, "\n### {group} (median)\n");
        let mut head = String::from("| param |");
        for n in &names {
            let _ = write!(head, " {n} |");
        }
        for n in names.iter().skip(1) {
            let _ = write!(head, " {n} / {} |", names[0]);
        }
        let _ = writeln!(out, "{head}");
        let _ = writeln!(
            out,
            "|{}",
            "---|".repeat(1 + names.len() + names.len().saturating_sub(1))
        );
        for p in params {
            let mut row = format!("| {p} |");
            let vals: Vec<Option<f64>> = names
                .iter()
                .map(|n| functions[*n].get(p).copied())
                .collect();
            for v in &vals {
                let _ = write!(row, " {} |", v.map_or_else(|| "-".to_owned(), fmt_ns));
            }
            for v in vals.iter().skip(1) {
                let r = match (v, vals[0]) {
                    (Some(a), Some(b)) if b > 0.0 => format!("{:.2}", a / b),
                    _ => "-".to_owned(),
                };
                let _ = write!(row, " {r} |");
            }
            let _ = writeln!(out, "{row}");
        }
    }
    Ok(out)
}

/// The size of cpu0's level-2 cache from sysfs (e.g. "2048K"), if the kernel says.
fn l2_cache() -> Option<String> {
    (0..8).find_map(|i| {
        let dir = format!("/sys/devices/system/cpu/cpu0/cache/index{i}");
        let level = std::fs::read_to_string(format!("{dir}/level")).ok()?;
        (level.trim() == "2")
            .then(|| std::fs::read_to_string(format!("{dir}/size")).ok())
            .flatten()
            .map(|s| s.trim().to_owned())
    })
}
