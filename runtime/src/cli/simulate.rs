//! `smpc simulate`: one closed-loop run, its files and a one-line summary.

use crate::model::DynamicsModel;
use crate::output::{plot_run, write_run};
use crate::plot::PlotRun;
use crate::recording::write_mcap;
use crate::sim::{Run, Summary};
use anyhow::Result;

use super::args::{CommonArgs, ControllerArg};
use super::{prepare, run_controller, sim_plant};

/// Arguments of `smpc simulate`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimArgs {
    /// Controller.
    #[arg(long, value_enum)]
    pub controller: ControllerArg,
    /// The arguments every simulated run takes.
    #[command(flatten)]
    pub c: CommonArgs,
    /// Also record the run as MCAP into this file (state, input, reference, plan, predicted
    /// set and solver channels; for Foxglove; see `runtime/src/recording.rs`).
    #[arg(long)]
    pub mcap: Option<std::path::PathBuf>,
}

/// One run of model `M`: `trajectory.csv`, `summary.json` and the plots under `--out`, and
/// the `--mcap` recording; then the failure check.
pub fn simulate<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SimArgs,
) -> Result<(Summary, PlotRun)> {
    let (run, plot) = simulate_run::<M, NX, NU, NPOS>(a, a.mcap.is_some())?;
    if let Some(path) = &a.mcap {
        write_mcap::<M, NX, NU, NPOS>(path, &[("", &run)])?;
    }
    super::check_failures(&run.summary, a.c.allow_failures)?;
    Ok((run.summary, plot))
}

/// One run of model `M` and its files under `--out` (no recording, no failure check);
/// with `log`, its plans and predicted sets are logged (for a recording).
pub fn simulate_run<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SimArgs,
    log: bool,
) -> Result<(Run<NX, NU, NPOS>, PlotRun)> {
    let p = prepare::<M, NX, NU, NPOS>(&a.c)?;
    let mut plant = sim_plant::<M, NX, NU, NPOS>(&p);
    let run = run_controller::<M, NX, NU, NPOS>(a.controller, &a.c, &p, &mut plant, true, log)?;
    write_run::<M, NX, NU, NPOS>(&a.c.out, &run)?;
    let plot = plot_run(&run.summary.controller, &run);
    Ok((run, plot))
}

/// `smpc simulate`.
pub fn main(args: &SimArgs) -> Result<()> {
    crate::model(&args.c.model)?;
    let (summary, _) = crate::models::dispatch_model!(args.c.model.as_str(), simulate, args)
        .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.c.model))??;
    println!(
        "{} {} {}: final error ({}) {:.3e}, RMS error {:.4}, J {:.4}, max violation state {:.2e} input {:.2e}, {} solves (median {:.2} ms), slack {}, fallbacks {}, containment {:.1} %",
        summary.model,
        summary.task,
        summary.controller,
        summary.error_on,
        summary.final_error,
        summary.rms_error,
        summary.total_cost,
        summary.max_state_violation,
        summary.max_input_violation,
        summary.solves,
        1e3 * summary.solve_time_s.median,
        summary.terminal_slack_used,
        summary.fallbacks,
        100.0 * summary.containment
    );
    if let Some(g) = summary.guarantee {
        println!(
            "robust guarantee: {} (eta {}, r_m {:.4e})",
            if g.holds { "holds" } else { "VOID" },
            g.eta,
            g.r_m
        );
    }
    println!(
        "wrote {}/trajectory.csv, summary.json and the plots (trajectory, error, cost, inputs, states .png/.svg){}",
        args.c.out.display(),
        args.mcap
            .as_ref()
            .map_or_else(String::new, |m| format!("; the recording {}", m.display()))
    );
    Ok(())
}
