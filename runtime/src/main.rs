//! `smpc`: the smooth-mpc command line ([`smooth_mpc_runtime::cli`], one module per command).

use std::process::ExitCode;

use clap::Parser as _;
use smooth_mpc_runtime::cli::{Cli, run};

fn main() -> ExitCode {
    match run(&Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
