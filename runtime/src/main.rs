//! `smpc`: the smooth-mpc command line.

use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use nalgebra::SVector;
use smooth_mpc_generated::DynamicsModel;
use smooth_mpc_runtime::check::CheckReport;
use smooth_mpc_runtime::controller::Controller;
use smooth_mpc_runtime::controller::ideal::Ideal;
use smooth_mpc_runtime::controller::smooth::{Linearise, Smooth, SmoothSettings};
use smooth_mpc_runtime::controller::time_triggered::TimeTriggered;
use smooth_mpc_runtime::ocp::Ocp1Settings;
use smooth_mpc_runtime::output::{plot_info, plot_run, write_run};
use smooth_mpc_runtime::plant::{Disturbance, Plant, PlantSettings};
use smooth_mpc_runtime::plot::{PlotRun, write_plots};
use smooth_mpc_runtime::qp::{DynamicLayout, Ocp2Structure};
use smooth_mpc_runtime::sim::{Summary, simulate};
use smooth_mpc_runtime::task::Task;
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
    /// The paper's two simulations: reach and track × ideal, time-triggered, smooth on
    /// three_link_planar; a table on stdout and every run's files under DIR/<task>/<controller>.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "out/demo")]
        out: std::path::PathBuf,
    },
    /// Simulate one closed-loop run and write trajectory.csv and summary.json.
    Simulate(SimArgs),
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

/// Arguments of `smpc simulate`.
#[derive(clap::Args, Debug, Clone)]
struct SimArgs {
    /// Model name (see `smpc models`).
    #[arg(long)]
    model: String,
    /// Task.
    #[arg(long, value_enum)]
    task: TaskArg,
    /// Controller.
    #[arg(long, value_enum)]
    controller: ControllerArg,
    /// Disturbance seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Disturbance profile.
    #[arg(long, value_enum, default_value_t = DisturbanceArg::None)]
    disturbance: DisturbanceArg,
    /// Disturbance bound eta1 [default: the model's].
    #[arg(long)]
    eta: Option<f64>,
    /// Computation budget m in samples.
    #[arg(long = "delay-steps", default_value_t = 4)]
    delay_steps: usize,
    /// Horizon N [default: the model's].
    #[arg(long)]
    horizon: Option<usize>,
    /// Run length [s] [default: 6 for reach, 4 for track].
    #[arg(long)]
    duration: Option<f64>,
    /// Reach target `x,y[,z]` [default for planar models: 2,6].
    #[arg(long)]
    target: Option<String>,
    /// Where OCP 2 linearises the dynamics (smooth controller): along the shifted plan, or
    /// once at the predicted point (the paper's Eq. 32b).
    #[arg(long, value_enum, default_value_t = LineariseArg::Plan)]
    linearise: LineariseArg,
    /// Output directory.
    #[arg(long)]
    out: std::path::PathBuf,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum LineariseArg {
    Plan,
    Point,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum TaskArg {
    Reach,
    Track,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum ControllerArg {
    Ideal,
    TimeTriggered,
    Smooth,
}

impl ControllerArg {
    /// The name used on the command line and in the run files.
    fn name(self) -> &'static str {
        match self {
            ControllerArg::Ideal => "ideal",
            ControllerArg::TimeTriggered => "time-triggered",
            ControllerArg::Smooth => "smooth",
        }
    }
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum DisturbanceArg {
    None,
    Uniform,
    WorstCase,
}

/// A reach target farther than this from every reachable endpoint is rejected [m].
const REACH_TOLERANCE: f64 = 1e-3;

fn simulate_cmd<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SimArgs,
) -> Result<(Summary, PlotRun)> {
    let m = a.delay_steps;
    let n = a.horizon.unwrap_or(M::N_HORIZON);
    if m == 0 {
        bail!("--delay-steps must be at least 1");
    }
    if n < m {
        bail!(
            "--horizon {n} is shorter than --delay-steps {m}: the plan must cover the samples it is applied for"
        );
    }
    let eta = a.eta.unwrap_or(M::DISTURBANCE_BOUND);
    if !eta.is_finite() || eta < 0.0 {
        bail!("--eta {eta} must be a finite number >= 0");
    }
    let task = match a.task {
        TaskArg::Track if NPOS != 2 => bail!(
            "--task track is the planar path of Eq. 45; model `{}` has a {NPOS}-D endpoint",
            M::NAME
        ),
        TaskArg::Track => Task::Track,
        TaskArg::Reach => {
            let target: SVector<f64, NPOS> = match &a.target {
                Some(t) => {
                    let v: Vec<f64> = t
                        .split(',')
                        .map(|c| c.trim().parse::<f64>())
                        .collect::<Result<_, _>>()
                        .with_context(|| {
                            format!("--target `{t}`: expected {NPOS} comma-separated numbers")
                        })?;
                    if v.len() != NPOS || v.iter().any(|x| !x.is_finite()) {
                        bail!(
                            "--target `{t}`: expected {NPOS} finite comma-separated numbers for model `{}`",
                            M::NAME
                        );
                    }
                    SVector::from_fn(|i, _| v[i])
                }
                None if NPOS == 2 => SVector::from_fn(|i, _| [2.0, 6.0][i]),
                None => bail!("--task reach on model `{}` needs --target x,y,z", M::NAME),
            };
            if let Some(pos) = M::POSITION_STATES {
                for (j, &i) in pos.iter().enumerate() {
                    if !(M::STATE_MIN[i]..=M::STATE_MAX[i]).contains(&target[j]) {
                        bail!(
                            "--target: {} = {} lies outside the reachable box [{}, {}] of model `{}`",
                            M::STATE_NAMES[i],
                            target[j],
                            M::STATE_MIN[i],
                            M::STATE_MAX[i],
                            M::NAME
                        );
                    }
                }
            }
            let (closest, distance) =
                smooth_mpc_runtime::task::closest_reachable::<M, NX, NU, NPOS>(&target);
            if distance > REACH_TOLERANCE {
                bail!(
                    "--target {:?} is not reachable by model `{}` within its joint bounds: the closest reachable endpoint is {:?}, {distance:.4} away",
                    target.as_slice(),
                    M::NAME,
                    closest.as_slice()
                );
            }
            Task::Reach { target }
        }
    };
    let duration = a.duration.unwrap_or(task.default_duration());
    if !duration.is_finite() || duration <= 0.0 {
        bail!("--duration {duration} must be a positive number of seconds");
    }
    let free: Vec<usize> = M::POSITION_STATES.map(|p| p.to_vec()).unwrap_or_default();
    let structure = |initial_cone: bool| Ocp2Structure {
        nx: NX,
        nu: NU,
        n,
        m,
        state_bounds: (0..NX).filter(|i| !free.contains(i)).collect(),
        input_bounds: (0..NU).collect(),
        terminal: true,
        terminal_slack: true,
        initial_cone,
        feedback: false,
    };
    let layout = || DynamicLayout::<NX, NU>::new(structure(false)).map_err(anyhow::Error::from);
    let ocp1 = Ocp1Settings {
        dt: M::SAMPLE_PERIOD,
        substeps: 4,
        ..Ocp1Settings::default()
    };
    let plant_settings = PlantSettings {
        substeps: 4,
        disturbance: match a.disturbance {
            DisturbanceArg::None => Disturbance::None,
            DisturbanceArg::Uniform => Disturbance::Uniform,
            DisturbanceArg::WorstCase => Disturbance::WorstCase,
        },
        eta,
        seed: a.seed,
    };
    let mut plant = Plant::<M, NX, NU, NPOS>::new(SVector::from(M::INITIAL_STATE), plant_settings);
    let run = match a.controller {
        ControllerArg::Ideal => {
            let mut c = Ideal::<M, _, NX, NU, NPOS>::new(layout()?, task, ocp1)?;
            simulate(&mut c, &mut plant, &task, duration, a.seed)?
        }
        ControllerArg::TimeTriggered => {
            let mut c = TimeTriggered::<M, _, NX, NU, NPOS>::new(layout()?, task, ocp1, m)?;
            simulate(&mut c, &mut plant, &task, duration, a.seed)?
        }
        ControllerArg::Smooth => {
            let settings = SmoothSettings {
                m,
                eta: M::DISTURBANCE_BOUND.max(eta),
                linearise: match a.linearise {
                    LineariseArg::Plan => Linearise::Plan,
                    LineariseArg::Point => Linearise::Point,
                },
                ocp1,
            };
            let mut c = Smooth::<M, _, _, NX, NU, NPOS>::new(layout()?, layout()?, task, settings)?;
            if let Some(g) = c.guarantee()
                && !g.holds
            {
                let t = c.tube();
                eprintln!(
                    "warning: {} smooth, eta = {}: the robust guarantee is VOID ({}); the run goes on and summary.json records it (see `smpc check --model {}`)",
                    M::NAME,
                    settings.eta,
                    if !g.theorem1_holds {
                        "Theorem 1's condition (34) or A+BK stability fails".to_owned()
                    } else {
                        format!(
                            "the tube wants {:.2} of an input range and {:.2} of a joint range; tightening is capped at {}",
                            t.input_fraction,
                            t.state_fraction,
                            smooth_mpc_runtime::controller::smooth::MAX_TIGHTENING
                        )
                    },
                    M::NAME
                );
            }
            simulate(&mut c, &mut plant, &task, duration, a.seed)?
        }
    };
    write_run::<M, NX, NU, NPOS>(&a.out, &run)?;
    let plot = plot_run(&run.summary.controller, &run);
    Ok((run.summary, plot))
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
        Cmd::Demo { out } => {
            let mut rows = Vec::new();
            let mut plots = Vec::new();
            for task in [TaskArg::Reach, TaskArg::Track] {
                let mut curves = Vec::new();
                for controller in [
                    ControllerArg::Ideal,
                    ControllerArg::TimeTriggered,
                    ControllerArg::Smooth,
                ] {
                    let args = SimArgs {
                        model: "three_link_planar".to_owned(),
                        task,
                        controller,
                        seed: 0,
                        disturbance: DisturbanceArg::None,
                        eta: None,
                        delay_steps: 4,
                        horizon: None,
                        duration: None,
                        target: None,
                        linearise: LineariseArg::Plan,
                        out: out
                            .join(format!("{task:?}").to_lowercase())
                            .join(controller.name()),
                    };
                    let (summary, curve) =
                        simulate_cmd::<smooth_mpc_generated::three_link_planar::Model, 5, 3, 2>(
                            &args,
                        )?;
                    rows.push(summary);
                    curves.push(curve);
                }
                let dir = out.join(format!("{task:?}").to_lowercase());
                let info = plot_info::<smooth_mpc_generated::three_link_planar::Model, 5, 3, 2>(
                    &format!("three_link_planar {}", format!("{task:?}").to_lowercase()),
                );
                plots.extend(write_plots(&dir, &info, &curves)?);
            }
            println!(
                "| task | controller | final err | RMS err | J | max viol. x | max viol. u | solves | median solve | p99 solve | solve time / time-triggered |"
            );
            println!("|---|---|---|---|---|---|---|---|---|---|---|");
            for r in &rows {
                let tt = rows
                    .iter()
                    .find(|t| t.task == r.task && t.controller == "time-triggered")
                    .map_or(f64::NAN, |t| t.solve_time_s.median);
                println!(
                    "| {} | {} | {:.2e} | {:.4} | {:.4} | {:.1e} | {:.1e} | {} | {:.2} ms | {:.2} ms | {:.3} |",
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
                    r.solve_time_s.median / tt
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
        }
        Cmd::Simulate(args) => {
            model(&args.model)?;
            let (summary, _) =
                smooth_mpc_generated::dispatch_model!(args.model.as_str(), simulate_cmd, &args)
                    .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.model))??;
            println!(
                "{} {} {}: final error {:.3e}, RMS error {:.4}, J {:.4}, max violation state {:.2e} input {:.2e}, {} solves (median {:.2} ms), slack {}, fallbacks {}, containment {:.1} %",
                summary.model,
                summary.task,
                summary.controller,
                summary.final_pos_err,
                summary.rms_pos_err,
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
                    "robust guarantee: {} (eta {}, r_m {:.4})",
                    if g.holds { "holds" } else { "VOID" },
                    g.eta,
                    g.r_m
                );
            }
            println!(
                "wrote {}/trajectory.csv, summary.json and the plots (trajectory, error, cost, inputs .png/.svg)",
                args.out.display()
            );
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
