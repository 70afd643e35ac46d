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
        /// The generated crate to write [default: <workspace>/generated].
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Create (or update) the project-local venv with the pinned CasADi.
    Venv,
    /// Everything CI runs: fmt, clippy, the venv, then `cargo test --workspace`.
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
            if let Some(m) = models {
                paths.models = m;
            }
            if let Some(o) = out {
                paths.out = o;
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
                generate::check(&paths.out, &files)?;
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
        Cmd::Venv => {
            let py = venv::ensure(&paths.root)?;
            println!("{}", py.display());
            Ok(())
        }
        Cmd::Test { args } => {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
            let py = venv::ensure(&paths.root)?;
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
            // The test suite: stdout is echoed line by line and its `test result:` lines
            // are summed, so the run ends with one plain total (the last binary cargo
            // reports is often a doc-test target with 0 tests).
            eprintln!("==> cargo test --workspace {}", args.join(" "));
            let mut child = Command::new(&cargo)
                .args(["test", "--workspace"])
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
            println!(
                "summary: {} passed, {} failed, {} skipped",
                totals[0], totals[1], totals[2]
            );
            if !status.success() {
                bail!("the test suite failed ({status})");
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
