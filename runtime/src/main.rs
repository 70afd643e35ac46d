//! `smpc`: the smooth-mpc command line. One file per command under `cmd/`.

mod cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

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
    /// The paper's two simulations: reach and track × ideal, time-triggered, smooth on
    /// three_link_planar; a table on stdout and every run's files under `DIR/<task>/<controller>`.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "out/demo")]
        out: std::path::PathBuf,
    },
    /// Simulate one closed-loop run and write trajectory.csv, summary.json and the plots.
    Simulate(cmd::simulate::SimArgs),
    /// Run the smooth controller in real time (solver on its own thread) against the
    /// simulator or a UDP plant; the files of `simulate` plus latency.csv and a histogram.
    Run(cmd::run::RunArgs),
    /// Play the robot for `smpc run --plant udp://ADDR`: the model simulated behind a UDP
    /// socket.
    PlantSim(cmd::plant_sim::PlantSimArgs),
    /// Many seeded runs per controller in parallel: campaign.csv, campaign.json,
    /// envelope.csv and plots (J distribution, worst error envelope).
    Campaign(cmd::campaign::CampaignArgs),
    /// Merge the output directories of `campaign --shard i/n` runs into DIR (the same files
    /// as the unsharded campaign).
    CampaignMerge {
        /// Shard directories.
        #[arg(required = true)]
        shards: Vec<std::path::PathBuf>,
        /// Output directory.
        #[arg(long)]
        out: std::path::PathBuf,
    },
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
    let cli = Cli::parse();
    let result = match &cli.cmd {
        Cmd::Models => {
            cmd::models::main();
            Ok(())
        }
        Cmd::Demo { out } => cmd::demo::main(out),
        Cmd::Simulate(a) => cmd::simulate::main(a),
        Cmd::Run(a) => cmd::run::main(a),
        Cmd::PlantSim(a) => cmd::plant_sim::main(a),
        Cmd::Campaign(a) => cmd::campaign::main(a),
        Cmd::CampaignMerge { shards, out } => cmd::campaign::merge(shards, out),
        Cmd::Check { model, json, m } => cmd::check::main(model, *json, *m),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
