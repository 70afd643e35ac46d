//! `cargo xtask …`: code generation, the pinned venv, and the full test command.

use std::path::PathBuf;
use std::process::{Command, ExitCode};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use smooth_mpc_codegen::generate::{self, Paths, Stages};
use smooth_mpc_codegen::venv;

mod bench_peers;
use bench_peers::{bench_peers, bench_table};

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
    /// Everything CI runs: the venv (with the `smooth_mpc` package), fmt, clippy over every
    /// target (the benches too), the release `smpc`, `cargo test --workspace`, then
    /// pytest over python/tests.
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
            // The release `smpc` that pytest runs, built with the wheel's packages and
            // features (no `ros2`: the wheel has no DDS stack) so that cargo reuses what
            // maturin just compiled; pytest's ROS 2 tests run the test profile's `smpc`,
            // which `cargo test` builds with the default features (`ros2`), so that the
            // DDS stack is not compiled a second time in release.
            step(
                "cargo build --release (smpc, with the wheel's features)",
                &[
                    "build",
                    "--release",
                    "--no-default-features",
                    "-p",
                    "smooth-mpc-python",
                    "-p",
                    "smooth-mpc-runtime",
                ],
                &[],
            )?;
            // (The benches are type- and borrow-checked by clippy's `--all-targets` above;
            // building their binaries as well cost the CI a minute of the test profile's
            // build. `cargo bench` builds and runs them.)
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
            // `smpc` built above (for the trajectories and messages it must equal).
            let smpc = paths.root.join("target").join("release").join("smpc");
            let smpc_ros2 = paths.root.join("target").join("debug").join("smpc");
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
                .env("SMPC_ROS2_BIN", &smpc_ros2)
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
