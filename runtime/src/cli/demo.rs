//! `smpc demo`: the paper's two simulations (reach and track × ideal, time-triggered and
//! smooth on three_link_planar, and the real-time-iteration controller beside them), a table
//! on stdout, every run's files and comparison plots.

use crate::models::three_link_planar::Model as Arm;
use crate::output::plot_info;
use crate::plot::write_plots;
use anyhow::Result;

use super::args::{
    CommonArgs, ControllerArg, DisturbanceArg, DisturbanceArgs, FaultArgs, LineariseArg,
};
use super::simulate::{SimArgs, simulate_run};

/// `smpc demo --out DIR [--mcap FILE]`.
pub fn main(out: &std::path::Path, mcap: Option<&std::path::Path>) -> Result<()> {
    let mut rows = Vec::new();
    let mut runs = Vec::new();
    let mut plots = Vec::new();
    for task_name in ["reach", "track"] {
        let mut curves = Vec::new();
        for controller in [
            ControllerArg::Ideal,
            ControllerArg::TimeTriggered,
            ControllerArg::Smooth,
            ControllerArg::Rti,
        ] {
            let args = SimArgs {
                controller,
                c: CommonArgs {
                    model: "three_link_planar".to_owned(),
                    task: Some(task_name.to_owned()),
                    goal: None,
                    start: None,
                    param: None,
                    parameters: None,
                    goal_at: Vec::new(),
                    reference: None,
                    reference_text: None,
                    d: DisturbanceArgs {
                        seed: 0,
                        disturbance: DisturbanceArg::None,
                        eta: None,
                    },
                    faults: FaultArgs::default(),
                    delay_steps: 4,
                    horizon: None,
                    duration: None,
                    target: None,
                    linearise: LineariseArg::Plan,
                    allow_failures: false,
                    out: out.join(task_name).join(controller.name()),
                },
                mcap: None,
            };
            let (run, curve) = simulate_run::<Arm, 5, 3, 2>(&args, mcap.is_some())?;
            super::check_failures(&run.summary, args.c.allow_failures)?;
            rows.push(run.summary.clone());
            curves.push(curve);
            if mcap.is_some() {
                runs.push((format!("/{task_name}/{}", controller.name()), run));
            }
        }
        let info = plot_info::<Arm, 5, 3, 2>(&format!("three_link_planar {task_name}"));
        plots.extend(write_plots(&out.join(task_name), &info, &curves)?);
    }
    if let Some(path) = mcap {
        let all: Vec<(&str, &crate::sim::Run<5, 3, 2>)> =
            runs.iter().map(|(p, r)| (p.as_str(), r)).collect();
        crate::recording::write_mcap::<Arm, 5, 3, 2>(path, &all)?;
    }
    println!(
        "| task | controller | final err | RMS err | J | max viol. x | max viol. u | solves | median solve | p99 solve | solve time / time-triggered | median per sample |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        let tt = rows
            .iter()
            .find(|t| t.task == r.task && t.controller == "time-triggered")
            .map_or(f64::NAN, |t| t.solve_time_s.median);
        // What a sample costs the controller: RTI's preparation and feedback phases
        // together (the medians' sum), the others' one solve.
        let per_sample = r.solve_time_s.median + r.preparation_time_s.map_or(0.0, |p| p.median);
        println!(
            "| {} | {} | {:.2e} | {:.4} | {:.4} | {:.1e} | {:.1e} | {} | {:.2} ms | {:.2} ms | {:.3} | {:.3} ms |",
            r.task,
            r.controller,
            r.final_pos_err,
            r.rms_pos_err,
            r.total_cost,
            r.max_state_violation,
            r.max_input_violation,
            r.solves,
            1e3 * r.solve_time_s.median,
            1e3 * r.solve_time_s.p99,
            r.solve_time_s.median / tt,
            1e3 * per_sample
        );
    }
    println!(
        "runs written under {}; plots comparing the controllers:",
        out.display()
    );
    for p in plots
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
    {
        println!("  {}", p.display());
    }
    Ok(())
}
