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
        Cmd::Check { model: name, json } => {
            let report = CheckReport::new(model(&name)?);
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", report.to_text());
            }
        }
    }
    Ok(())
}
