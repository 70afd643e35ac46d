//! `smpc`: the smooth-mpc command line.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use smooth_mpc_runtime::check::CheckReport;
use smooth_mpc_runtime::{model, models};

#[derive(Parser)]
#[command(name = "smpc", version, about = "Robust tube-based smooth MPC")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// List the built-in models with their dims.
    Models,
    /// Print the model constants the theory depends on (l1, l2, eta_R, ...).
    Check {
        /// Model name (see `smpc models`).
        #[arg(long)]
        model: String,
        /// One JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Computation budget m in samples (for r_m and Theorem 1).
        #[arg(long, default_value_t = 4)]
        m: usize,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn check_with_tube<
    M: smooth_mpc_generated::DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    info: &'static smooth_mpc_generated::ModelInfo,
    m: usize,
) -> CheckReport {
    CheckReport::with_tube::<M, NX, NU, NPOS>(info, m)
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Models => {
            println!(
                "{:<20} {:>3} {:>3} {:>4} {:>3} {:>7}  description",
                "model", "nx", "nu", "npos", "N", "delta"
            );
            for m in models::MODELS {
                println!(
                    "{:<20} {:>3} {:>3} {:>4} {:>3} {:>7}  {}",
                    m.name,
                    m.nx,
                    m.nu,
                    m.npos,
                    m.horizon,
                    m.sample_period,
                    m.description.split(':').next().unwrap_or_default()
                );
            }
        }
        Cmd::Check {
            model: name,
            json,
            m,
        } => {
            let info = model(&name)?;
            if m == 0 {
                anyhow::bail!("--m must be at least 1");
            }
            let report =
                smooth_mpc_generated::dispatch_model!(name.as_str(), check_with_tube, info, m)
                    .ok_or_else(|| anyhow::anyhow!("unknown model `{name}`"))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", report.to_text());
            }
        }
    }
    Ok(())
}
