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
    /// Print the medians of the last `cargo bench` run (target/criterion) as Markdown tables.
    BenchTable,
    /// Everything CI runs: the venv, fmt, clippy, `cargo bench --no-run`, then `cargo test --workspace`.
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
        Cmd::BenchTable => {
            print!(
                "{}",
                bench_table(&paths.root.join("target").join("criterion"))?
            );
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
