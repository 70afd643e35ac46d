//! `cargo xtask …`: code generation, the pinned venv, and the full test command.

use std::path::PathBuf;
use std::process::{Command, ExitCode};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use smooth_mpc_codegen::generate::{self, Paths, Stages};
use smooth_mpc_codegen::venv;

#[derive(Parser)]
#[command(name = "cargo xtask", about = "smooth-mpc developer tasks")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Generate `generated/` from `models/<name>/{model.yaml, model.py}`.
    Codegen {
        /// Models to generate (folder names under models/).
        names: Vec<String>,
        /// Generate every model under models/.
        #[arg(long)]
        all: bool,
        /// Write nothing; fail with a diff when the checked-in files differ.
        #[arg(long)]
        check: bool,
        /// Skip the CasADi stage and emit Rust from the checked-in IR.
        #[arg(long)]
        rust_only: bool,
        /// Folder of model folders [default: <workspace>/models].
        #[arg(long)]
        models: Option<PathBuf>,
        /// Where to write: a generated crate (a folder with Cargo.toml) or a module folder
        /// inside a crate's `src/` (e.g. `my_robot/src/robots`: `mod.rs`, `<name>.rs`,
        /// `ir/<name>.json`) [default: <workspace>/generated].
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Create (or update) the project-local venv with the pinned CasADi, and build and
    /// install the Python package `smooth_mpc` (python/) into it.
    Venv,
    /// Print the medians of the last `cargo bench` run (target/criterion) as Markdown tables.
    BenchTable,
    /// The peer comparison: the paper's OCP 2 and OCP 1 solved by the project and by
    /// CasADi + IPOPT, Clarabel-Python and OSQP-Python in alternating rounds, the scaling
    /// in N, memory and a callgrind profile; writes and prints `bench/RESULTS.md`.
    BenchPeers {
        /// Rounds (each: the Rust solvers, then the Python ones).
        #[arg(long, default_value_t = 5)]
        rounds: usize,
        /// Passes over the OCP 2 instances per round and solver.
        #[arg(long, default_value_t = 20)]
        reps: usize,
        /// Skip the callgrind profile (it is also skipped, and said so, without valgrind).
        #[arg(long)]
        no_profile: bool,
    },
    /// Everything CI runs: the venv (with the `smooth_mpc` package), fmt, clippy, `cargo
    /// bench --no-run`, `cargo test --workspace`, then pytest over python/tests.
    Test {
        /// Extra arguments for `cargo test`.
        #[arg(trailing_var_arg = true)]
        args: Vec<String>,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let mut paths = Paths::workspace();
    match cli.cmd {
        Cmd::Codegen {
            names,
            all,
            check,
            rust_only,
            models,
            out,
        } => {
            if models.is_some() || out.is_some() {
                paths = Paths::user(
                    models.as_deref().unwrap_or(&paths.models),
                    out.as_deref().unwrap_or(&paths.out),
                )?;
            }
            let names = match (all, names.is_empty()) {
                (true, true) => generate::list_models(&paths.models)?,
                (false, false) => names,
                (true, false) => bail!("give model names or --all, not both"),
                (false, true) => bail!(
                    "name a model or pass --all (models: {})",
                    generate::list_models(&paths.models)?.join(", ")
                ),
            };
            // Validate every model.yaml before anything slow (the venv, CasADi) runs.
            for n in &names {
                generate::load_spec(&paths, n)?;
            }
            let start = std::time::Instant::now();
            let stages = if rust_only {
                Stages::RustOnly
            } else {
                Stages::Full
            };
            let python = match stages {
                Stages::Full => Some(venv::ensure(&paths.root)?),
                Stages::RustOnly => None,
            };
            let files = generate::generate(&paths, &names, stages, python.as_deref())?;
            if check {
                generate::check_with(&paths, &files)?;
                eprintln!("generated code is fresh ({} files)", files.len());
            } else {
                generate::write_all(&paths.out, &files)?;
                eprintln!(
                    "wrote {} files under {} in {:.2} s",
                    files.len(),
                    paths.out.display(),
                    start.elapsed().as_secs_f64()
                );
            }
            Ok(())
        }
        Cmd::BenchTable => {
            print!(
                "{}",
                bench_table(&paths.root.join("target").join("criterion"))?
            );
            Ok(())
        }
        Cmd::BenchPeers {
            rounds,
            reps,
            no_profile,
        } => bench_peers(&paths.root, rounds, reps, !no_profile),
        Cmd::Venv => {
            let py = venv::ensure(&paths.root)?;
            let wheel = venv::ensure_package(&paths.root, &py)?;
            eprintln!("installed {} into the venv", wheel.display());
            println!("{}", py.display());
            Ok(())
        }
        Cmd::Test { args } => {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
            let py = venv::ensure(&paths.root)?;
            let wheel = venv::ensure_package(&paths.root, &py)?;
            eprintln!("==> installed {}", wheel.display());
            let step = |what: &str, a: &[&str], extra: &[String]| -> Result<()> {
                eprintln!(
                    "==> cargo {}",
                    a.iter()
                        .chain(extra.iter().map(String::as_str).collect::<Vec<_>>().iter())
                        .copied()
                        .collect::<Vec<_>>()
                        .join(" ")
                );
                let status = Command::new(&cargo)
                    .args(a)
                    .args(extra)
                    .current_dir(&paths.root)
                    .env("SMPC_PYTHON", &py)
                    .status()
                    .with_context(|| format!("starting {what}"))?;
                if !status.success() {
                    bail!("{what} failed ({status})");
                }
                Ok(())
            };
            step("rustfmt", &["fmt", "--all", "--", "--check"], &[])?;
            step(
                "clippy",
                &[
                    "clippy",
                    "--workspace",
                    "--all-targets",
                    "--",
                    "-D",
                    "warnings",
                ],
                &[],
            )?;
            // The benches must build (release); they run with `cargo bench`.
            step(
                "cargo bench --no-run",
                &["bench", "--workspace", "--no-run"],
                &[],
            )?;
            // The test suite: stdout is echoed line by line and its `test result:` lines
            // are summed, so the run ends with one plain total (the last binary cargo
            // reports is often a doc-test target with 0 tests). `--no-fail-fast`: a failing
            // test binary does not hide the results of the others.
            eprintln!(
                "==> cargo test --workspace --no-fail-fast {}",
                args.join(" ")
            );
            let mut child = Command::new(&cargo)
                .args(["test", "--workspace", "--no-fail-fast"])
                .args(&args)
                .current_dir(&paths.root)
                .env("SMPC_PYTHON", &py)
                .stdout(std::process::Stdio::piped())
                .spawn()
                .context("starting cargo test")?;
            let mut totals = [0u64; 3];
            if let Some(out) = child.stdout.take() {
                for line in std::io::BufRead::lines(std::io::BufReader::new(out)) {
                    let line = line?;
                    println!("{line}");
                    if let Some(rest) = line.strip_prefix("test result: ") {
                        for (k, what) in ["passed", "failed", "ignored"].iter().enumerate() {
                            totals[k] += count_before(rest, what);
                        }
                    }
                }
            }
            let status = child.wait()?;
            if !status.success() {
                println!(
                    "summary: {} passed, {} failed, {} skipped (pytest not run)",
                    totals[0], totals[1], totals[2]
                );
                bail!("the test suite failed ({status})");
            }
            // The Python package's tests: against the wheel just installed and the release
            // `smpc` (for the trajectories and messages it must equal).
            step(
                "cargo build --release --bin smpc",
                &[
                    "build",
                    "--release",
                    "-p",
                    "smooth-mpc-runtime",
                    "--bin",
                    "smpc",
                ],
                &[],
            )?;
            let smpc = paths.root.join("target").join("release").join("smpc");
            eprintln!("==> python -m pytest python/tests");
            let mut child = Command::new(&py)
                .args([
                    "-m",
                    "pytest",
                    "-p",
                    "no:cacheprovider",
                    "-rs",
                    "python/tests",
                ])
                .current_dir(&paths.root)
                .env("SMPC_BIN", &smpc)
                .env("SMPC_PYTHON", &py)
                .stdout(std::process::Stdio::piped())
                .spawn()
                .context("starting pytest")?;
            let mut closing = String::new();
            if let Some(out) = child.stdout.take() {
                for line in std::io::BufRead::lines(std::io::BufReader::new(out)) {
                    let line = line?;
                    println!("{line}");
                    if line.starts_with('=') && line.contains(" in ") {
                        closing = line;
                    }
                }
            }
            let py_status = child.wait()?;
            let py_counts = pytest_counts(&closing);
            for (t, p) in totals.iter_mut().zip(py_counts) {
                *t += p;
            }
            println!(
                "summary: {} passed, {} failed, {} skipped (pytest: {} passed, {} failed, {} skipped)",
                totals[0], totals[1], totals[2], py_counts[0], py_counts[1], py_counts[2]
            );
            if !py_status.success() || py_counts[0] == 0 {
                bail!("the Python tests failed ({py_status}): {closing}");
            }
            Ok(())
        }
    }
}

/// The number just before ` {what}` in a `test result:` line (`ok. 6 passed; 0 failed; ...`).
fn count_before(line: &str, what: &str) -> u64 {
    line.split(';')
        .filter_map(|part| {
            part.trim()
                .trim_start_matches("ok. ")
                .trim_start_matches("FAILED. ")
                .strip_suffix(what)
        })
        .find_map(|n| n.trim().parse().ok())
        .unwrap_or(0)
}

/// Passed, failed (failures and errors) and skipped of pytest's closing line
/// (`===== 9 passed, 1 skipped in 3.2s =====`).
fn pytest_counts(line: &str) -> [u64; 3] {
    let mut c = [0u64; 3];
    let words: Vec<&str> = line
        .split([',', ' ', '='])
        .filter(|w| !w.is_empty())
        .collect();
    for w in words.windows(2) {
        let Ok(n) = w[0].parse::<u64>() else { continue };
        match w[1] {
            "passed" => c[0] += n,
            "failed" | "error" | "errors" => c[1] += n,
            "skipped" | "xfailed" | "deselected" => c[2] += n,
            _ => {}
        }
    }
    c
}

/// Runs `cmd`, failing with its stderr; returns its stdout.
fn output(cmd: &mut Command, what: &str) -> Result<String> {
    let out = cmd.output().with_context(|| format!("starting {what}"))?;
    if !out.status.success() {
        bail!(
            "{what} failed ({}):\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn bench_peers(root: &std::path::Path, rounds: usize, reps: usize, profile: bool) -> Result<()> {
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
fn bench_table(dir: &std::path::Path) -> Result<String> {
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

#[cfg(test)]
mod tests {
    use super::pytest_counts;

    #[test]
    fn pytest_closing_lines_are_counted() {
        assert_eq!(
            pytest_counts("============ 9 passed, 1 skipped in 3.21s ============"),
            [9, 0, 1]
        );
        assert_eq!(
            pytest_counts("==== 2 failed, 7 passed, 1 error in 10.00s ===="),
            [7, 3, 0]
        );
        assert_eq!(pytest_counts("no tests ran in 0.01s"), [0, 0, 0]);
    }
}
