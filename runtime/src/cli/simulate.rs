//! `smpc simulate`: one closed-loop run, its files and a one-line summary.

use crate::model::DynamicsModel;
use crate::output::{plot_run, write_run};
use crate::plot::PlotRun;
use crate::sim::Summary;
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
}

/// One run of model `M`: `trajectory.csv`, `summary.json` and the plots under `--out`.
pub fn simulate<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SimArgs,
) -> Result<(Summary, PlotRun)> {
    let p = prepare::<M, NX, NU, NPOS>(&a.c)?;
    let mut plant = sim_plant::<M, NX, NU, NPOS>(&p);
    let run = run_controller::<M, NX, NU, NPOS>(a.controller, &a.c, &p, &mut plant, true)?;
    write_run::<M, NX, NU, NPOS>(&a.c.out, &run)?;
    super::check_failures(&run.summary, a.c.allow_failures)?;
    let plot = plot_run(&run.summary.controller, &run);
    Ok((run.summary, plot))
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
        "wrote {}/trajectory.csv, summary.json and the plots (trajectory, error, cost, inputs, states .png/.svg)",
        args.c.out.display()
    );
    Ok(())
}
