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
use smooth_mpc_runtime::scheduler::{self, SchedulerSettings, SimPlant, SolveDelay, Timing};
use smooth_mpc_runtime::sim::{Faults, Summary, simulate_with};
use smooth_mpc_runtime::task::Task;
use smooth_mpc_runtime::udp::{ServeSettings, UdpPlant};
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
    /// Simulate one closed-loop run and write trajectory.csv, summary.json and the plots.
    Simulate(SimArgs),
    /// Run the smooth controller in real time (solver on its own thread) against the
    /// simulator or a UDP plant; the files of `simulate` plus latency.csv and a histogram.
    Run(RunArgs),
    /// Play the robot for `smpc run --plant udp://ADDR`: the model simulated behind a UDP
    /// socket.
    PlantSim(PlantSimArgs),
    /// Many seeded runs per controller in parallel: campaign.csv, campaign.json,
    /// envelope.csv and plots (J distribution, worst error envelope).
    Campaign(CampaignArgs),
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

/// Arguments of `smpc simulate`.
#[derive(clap::Args, Debug, Clone)]
struct SimArgs {
    /// Controller.
    #[arg(long, value_enum)]
    controller: ControllerArg,
    #[command(flatten)]
    c: CommonArgs,
}

/// Arguments of `smpc run`.
#[derive(clap::Args, Debug, Clone)]
struct RunArgs {
    #[command(flatten)]
    c: CommonArgs,
    /// Sample period δ [s] in model time [default and only value: the model's, which is
    /// generated into it].
    #[arg(long)]
    period: Option<f64>,
    /// Model time per wall time: 10 runs a 0.1 s loop every 10 ms.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// `sim` (the simulator, stepped in real time) or `udp://HOST:PORT` (`smpc plant-sim`
    /// or a robot driver speaking the protocol of `runtime/src/udp.rs`).
    #[arg(long, default_value = "sim")]
    plant: String,
    /// Run length in samples [default: --duration / δ].
    #[arg(long)]
    samples: Option<usize>,
    /// Consecutive deadline misses that enter safe mode.
    #[arg(long, default_value_t = 3)]
    max_misses: usize,
    /// Fault injection: delay every --inject-every-th solve by this many milliseconds.
    #[arg(long)]
    inject_solve_delay: Option<f64>,
    /// Which solves --inject-solve-delay hits (every N-th).
    #[arg(long, default_value_t = 5)]
    inject_every: usize,
    /// UDP: wait this long for a state before counting it lost [ms; default: 30 % of the
    /// wall period].
    #[arg(long)]
    udp_timeout_ms: Option<f64>,
}

/// Arguments of `smpc campaign`.
#[derive(clap::Args, Debug, Clone)]
struct CampaignArgs {
    #[command(flatten)]
    c: CommonArgs,
    /// Controllers, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "ideal,time-triggered,smooth"
    )]
    controllers: Vec<ControllerArg>,
    /// Runs per controller (seeds --seed .. --seed + runs).
    #[arg(long)]
    runs: u64,
    /// Worker threads [default: all cores].
    #[arg(long)]
    jobs: Option<usize>,
    /// Run only the i-th of n disjoint seed ranges, `i/n` (1-based).
    #[arg(long)]
    shard: Option<String>,
}

/// Arguments of `smpc plant-sim`.
#[derive(clap::Args, Debug, Clone)]
struct PlantSimArgs {
    /// Model name (see `smpc models`).
    #[arg(long)]
    model: String,
    /// Address to listen on (port 0: any free port; the address is printed).
    #[arg(long)]
    listen: String,
    /// Fault injection: probability of dropping each datagram, either way.
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    #[command(flatten)]
    d: DisturbanceArgs,
    /// Exit after this many seconds without a packet.
    #[arg(long, default_value_t = 30.0)]
    idle: f64,
}

/// The plant's disturbance (simulate, run, plant-sim).
#[derive(clap::Args, Debug, Clone)]
struct DisturbanceArgs {
    /// Seed of the disturbance (plant-sim: and of the drops).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Disturbance profile.
    #[arg(long, value_enum, default_value_t = DisturbanceArg::None)]
    disturbance: DisturbanceArg,
    /// Disturbance bound eta1 [default: the model's].
    #[arg(long)]
    eta: Option<f64>,
}

impl DisturbanceArgs {
    /// The plant settings of model `M` (4 RK4 sub-steps), η checked.
    fn plant<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        &self,
    ) -> Result<PlantSettings> {
        let eta = self.eta.unwrap_or(M::DISTURBANCE_BOUND);
        if !eta.is_finite() || eta < 0.0 {
            bail!("--eta {eta} must be a finite number >= 0");
        }
        Ok(PlantSettings {
            substeps: 4,
            disturbance: match self.disturbance {
                DisturbanceArg::None => Disturbance::None,
                DisturbanceArg::Uniform => Disturbance::Uniform,
                DisturbanceArg::WorstCase => Disturbance::WorstCase,
                DisturbanceArg::Sinusoid => Disturbance::Sinusoid,
            },
            eta,
            seed: self.seed,
        })
    }
}

/// Fault injection (simulation).
#[derive(clap::Args, Debug, Clone, Default)]
struct FaultArgs {
    /// Measurement noise: the controller sees x + n, n uniform in the ball of this radius.
    #[arg(long, default_value_t = 0.0)]
    measurement_noise: f64,
    /// The measurement of this sample is NaN (replaced by the model's prediction, counted).
    #[arg(long)]
    nan_measurement_at: Option<usize>,
    /// The solve started at this sample fails (the controller's fallback runs).
    #[arg(long)]
    fail_solve_at: Option<usize>,
    /// From this sample on the actuator is stuck at its previous input.
    #[arg(long)]
    stuck_input_from: Option<usize>,
}

impl FaultArgs {
    fn faults(&self) -> Result<Faults> {
        if !self.measurement_noise.is_finite() || self.measurement_noise < 0.0 {
            bail!(
                "--measurement-noise {} must be a finite number >= 0",
                self.measurement_noise
            );
        }
        Ok(Faults {
            measurement_noise: self.measurement_noise,
            nan_measurement_at: self.nan_measurement_at,
            solve_failure_at: self.fail_solve_at,
            stuck_input_from: self.stuck_input_from,
        })
    }
}

/// Arguments shared by `simulate` and `run`.
#[derive(clap::Args, Debug, Clone)]
struct CommonArgs {
    /// Model name (see `smpc models`).
    #[arg(long)]
    model: String,
    /// Task.
    #[arg(long, value_enum)]
    task: TaskArg,
    #[command(flatten)]
    d: DisturbanceArgs,
    /// Computation budget m in samples.
    #[arg(long = "delay-steps", default_value_t = 4)]
    delay_steps: usize,
    #[command(flatten)]
    faults: FaultArgs,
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
    Sinusoid,
}

/// A reach target farther than this from every reachable endpoint is rejected [m].
const REACH_TOLERANCE: f64 = 1e-3;

/// What `simulate` and `run` share: the checked task, horizon, budget and settings.
#[derive(Clone)]
struct Prepared<const NPOS: usize> {
    task: Task<NPOS>,
    duration: f64,
    m: usize,
    eta: f64,
    structure: Ocp2Structure,
    ocp1: Ocp1Settings,
    plant: PlantSettings,
}

fn prepare<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    c: &CommonArgs,
) -> Result<Prepared<NPOS>> {
    let m = c.delay_steps;
    let n = c.horizon.unwrap_or(M::N_HORIZON);
    if m == 0 {
        bail!("--delay-steps must be at least 1");
    }
    if n < m {
        bail!(
            "--horizon {n} is shorter than --delay-steps {m}: the plan must cover the samples it is applied for"
        );
    }
    let plant_settings = c.d.plant::<M, NX, NU, NPOS>()?;
    let eta = plant_settings.eta;
    let task = match c.task {
        TaskArg::Track if NPOS != 2 => bail!(
            "--task track is the planar path of Eq. 45; model `{}` has a {NPOS}-D endpoint",
            M::NAME
        ),
        TaskArg::Track => Task::Track,
        TaskArg::Reach => {
            let target: SVector<f64, NPOS> = match &c.target {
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
    let duration = c.duration.unwrap_or(task.default_duration());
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
    let ocp1 = Ocp1Settings {
        dt: M::SAMPLE_PERIOD,
        substeps: 4,
        ..Ocp1Settings::default()
    };
    Ok(Prepared {
        task,
        duration,
        m,
        eta,
        structure: structure(false),
        ocp1,
        plant: plant_settings,
    })
}

/// The smooth controller for `p` on run-time layouts (allocation-free after set-up).
fn smooth_controller<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    c: &CommonArgs,
    p: &Prepared<NPOS>,
) -> Result<Smooth<M, DynamicLayout<NX, NU>, DynamicLayout<NX, NU>, NX, NU, NPOS>> {
    let layout = || DynamicLayout::<NX, NU>::new(p.structure.clone()).map_err(anyhow::Error::from);
    let settings = SmoothSettings {
        m: p.m,
        // The tube is designed for the model's declared bound; a plant disturbed beyond it
        // voids the guarantee (the run says so).
        eta: M::DISTURBANCE_BOUND,
        linearise: match c.linearise {
            LineariseArg::Plan => Linearise::Plan,
            LineariseArg::Point => Linearise::Point,
        },
        ocp1: p.ocp1,
    };
    Ok(Smooth::<M, _, _, NX, NU, NPOS>::new(
        layout()?,
        layout()?,
        p.task,
        settings,
    )?)
}

/// Warns on stderr when the smooth controller's robust guarantee is void for the run: the
/// plant's η above the declared one, or a tube that does not fit / Theorem 1 failing.
fn warn_guarantee<M, L, I, const NX: usize, const NU: usize, const NPOS: usize>(
    s: &Smooth<M, L, I, NX, NU, NPOS>,
    plant_eta: f64,
) where
    M: DynamicsModel<NX, NU, NPOS>,
    L: smooth_mpc_runtime::qp::Ocp2Layout<NX, NU>,
    I: smooth_mpc_runtime::qp::Ocp2Layout<NX, NU>,
{
    let Some(g) = s.guarantee() else { return };
    if plant_eta > g.eta {
        eprintln!(
            "warning: {} smooth: the plant's disturbance bound {plant_eta} exceeds the declared {} the tube is designed for: the robust guarantee is VOID; the run goes on",
            M::NAME,
            g.eta
        );
    } else if !g.holds {
        let t = s.tube();
        eprintln!(
            "warning: {} smooth, eta = {}: the robust guarantee is VOID ({}); the run goes on and summary.json records it (see `smpc check --model {}`)",
            M::NAME,
            g.eta,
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
}

fn simulate_cmd<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SimArgs,
) -> Result<(Summary, PlotRun)> {
    let p = prepare::<M, NX, NU, NPOS>(&a.c)?;
    let mut plant = Plant::<M, NX, NU, NPOS>::new(SVector::from(M::INITIAL_STATE), p.plant);
    let run = run_controller::<M, NX, NU, NPOS>(a.controller, &a.c, &p, &mut plant, true)?;
    write_run::<M, NX, NU, NPOS>(&a.c.out, &run)?;
    let plot = plot_run(&run.summary.controller, &run);
    Ok((run.summary, plot))
}

/// One simulated run of `controller` for the prepared task, faults included; the smooth
/// controller's guarantee says when the plant's η exceeds the declared one.
fn run_controller<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    controller: ControllerArg,
    c: &CommonArgs,
    p: &Prepared<NPOS>,
    plant: &mut Plant<M, NX, NU, NPOS>,
    warn: bool,
) -> Result<smooth_mpc_runtime::sim::Run<NX, NU, NPOS>> {
    let layout = || DynamicLayout::<NX, NU>::new(p.structure.clone()).map_err(anyhow::Error::from);
    let (task, duration, seed) = (p.task, p.duration, c.d.seed);
    let faults = c.faults.faults()?;
    let mut run = match controller {
        ControllerArg::Ideal => {
            let mut c = Ideal::<M, _, NX, NU, NPOS>::new(layout()?, task, p.ocp1)?;
            simulate_with(&mut c, plant, &task, duration, seed, &faults)?
        }
        ControllerArg::TimeTriggered => {
            let mut c = TimeTriggered::<M, _, NX, NU, NPOS>::new(layout()?, task, p.ocp1, p.m)?;
            simulate_with(&mut c, plant, &task, duration, seed, &faults)?
        }
        ControllerArg::Smooth => {
            let mut c = smooth_controller::<M, NX, NU, NPOS>(c, p)?;
            if warn {
                warn_guarantee(&c, p.eta);
            }
            simulate_with(&mut c, plant, &task, duration, seed, &faults)?
        }
    };
    if let Some(g) = run.summary.guarantee.as_mut()
        && p.eta > g.eta
    {
        g.disturbance_exceeds_design = true;
        g.holds = false;
    }
    Ok(run)
}

fn run_cmd<
    M: DynamicsModel<NX, NU, NPOS> + Send,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &RunArgs,
) -> Result<Summary> {
    let p = prepare::<M, NX, NU, NPOS>(&a.c)?;
    if a.c.faults.faults()? != Faults::default() {
        bail!(
            "--measurement-noise, --nan-measurement-at, --fail-solve-at and --stuck-input-from are simulation faults (simulate, campaign); `run` injects --inject-solve-delay and the UDP plant's --loss"
        );
    }
    if let Some(period) = a.period
        && (period - M::SAMPLE_PERIOD).abs() > 1e-12
    {
        bail!(
            "--period {period}: model `{}` is generated for delta = {} s (change `sample_period` in its model.yaml and run `cargo xtask codegen {}`); use --time-scale to run faster than real time",
            M::NAME,
            M::SAMPLE_PERIOD,
            M::NAME
        );
    }
    if !a.time_scale.is_finite() || a.time_scale <= 0.0 {
        bail!("--time-scale {} must be a positive number", a.time_scale);
    }
    let wall = M::SAMPLE_PERIOD / a.time_scale;
    if wall < 1e-5 {
        bail!(
            "--time-scale {} asks for a {wall:e} s period; the loop needs at least 10 µs",
            a.time_scale
        );
    }
    let samples = match a.samples {
        Some(0) => bail!("--samples must be at least 1"),
        Some(n) => n,
        None => (p.duration / M::SAMPLE_PERIOD).round() as usize,
    };
    let solve_delay = match a.inject_solve_delay {
        None => None,
        Some(ms) if ms.is_finite() && ms >= 0.0 && a.inject_every > 0 => Some(SolveDelay {
            delay: std::time::Duration::from_secs_f64(ms * 1e-3),
            every: a.inject_every,
        }),
        Some(ms) => bail!(
            "--inject-solve-delay {ms} must be a number of milliseconds >= 0 and --inject-every >= 1"
        ),
    };
    let settings = SchedulerSettings {
        time_scale: a.time_scale,
        max_misses: a.max_misses.max(1),
        solve_delay,
    };
    let smooth = smooth_controller::<M, NX, NU, NPOS>(&a.c, &p)?;
    warn_guarantee(&smooth, p.eta);
    let (run, timing) = if a.plant == "sim" {
        let mut plant = SimPlant {
            plant: Plant::<M, NX, NU, NPOS>::new(SVector::from(M::INITIAL_STATE), p.plant),
        };
        scheduler::run(smooth, &mut plant, &p.task, samples, a.c.d.seed, &settings)?
    } else if let Some(addr) = a.plant.strip_prefix("udp://") {
        let addr: std::net::SocketAddr = std::net::ToSocketAddrs::to_socket_addrs(addr)
            .with_context(|| format!("--plant {}: not a HOST:PORT address", a.plant))?
            .next()
            .ok_or_else(|| {
                anyhow::anyhow!("--plant {}: the address resolves to nothing", a.plant)
            })?;
        let timeout = a.udp_timeout_ms.map_or(0.3 * wall, |ms| ms * 1e-3);
        if !timeout.is_finite() || timeout <= 0.0 {
            bail!("--udp-timeout-ms must be a positive number");
        }
        let mut plant =
            UdpPlant::<NX, NU>::connect(addr, std::time::Duration::from_secs_f64(timeout))?;
        let out = scheduler::run(smooth, &mut plant, &p.task, samples, a.c.d.seed, &settings);
        plant.close();
        out?
    } else {
        bail!("--plant `{}`: expected `sim` or `udp://HOST:PORT`", a.plant);
    };
    write_run::<M, NX, NU, NPOS>(&a.c.out, &run)?;
    write_timing(&a.c.out, &timing)?;
    Ok(run.summary)
}

/// `latency.csv` (one row per sample; the solve slack where a plan was taken over) and the
/// latency histogram `latency.png/.svg`.
fn write_timing(dir: &std::path::Path, timing: &Timing) -> Result<()> {
    use std::fmt::Write as _;
    let mut csv = String::from("k,latency_s,solve_slack_s\n");
    let mut slack = timing.solve_slack.iter().peekable();
    for (k, l) in timing.latency.iter().enumerate() {
        let _ = write!(csv, "{k},{l},");
        if let Some((_, s)) = slack.next_if(|(due, _)| *due == k) {
            let _ = write!(csv, "{s}");
        }
        csv.push('\n');
    }
    let tmp = dir.join(".latency.csv.tmp");
    std::fs::write(&tmp, csv).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, dir.join("latency.csv"))
        .with_context(|| format!("writing {}", dir.join("latency.csv").display()))?;
    let us: Vec<f64> = timing.latency.iter().map(|l| l * 1e6).collect();
    smooth_mpc_runtime::plot::write_histogram(
        dir,
        "latency",
        "sample -> input applied",
        "latency [µs]",
        &us,
    )?;
    Ok(())
}

fn campaign_cmd<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &CampaignArgs,
) -> Result<()> {
    use rayon::prelude::*;
    use smooth_mpc_runtime::campaign::{self, CampaignRow};
    let p = prepare::<M, NX, NU, NPOS>(&a.c)?;
    a.c.faults.faults()?;
    if a.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let (i, n) = match &a.shard {
        None => (1, 1),
        Some(s) => {
            let parsed = s.split_once('/').and_then(|(i, n)| {
                Some((i.trim().parse::<u64>().ok()?, n.trim().parse::<u64>().ok()?))
            });
            match parsed {
                Some((i, n)) if n >= 1 && (1..=n).contains(&i) => (i, n),
                _ => bail!("--shard `{s}`: expected i/n with 1 <= i <= n"),
            }
        }
    };
    let mut controllers: Vec<ControllerArg> = Vec::new();
    for c in &a.controllers {
        if !controllers.contains(c) {
            controllers.push(*c);
        }
    }
    let order: Vec<String> = controllers.iter().map(|c| c.name().to_owned()).collect();
    if controllers.contains(&ControllerArg::Smooth) {
        // Once for the campaign: what the tube says (the runs are quiet).
        warn_guarantee(&smooth_controller::<M, NX, NU, NPOS>(&a.c, &p)?, p.eta);
    }
    let seeds = campaign::shard_seeds(a.c.d.seed, a.runs, i, n);
    let jobs: Vec<(ControllerArg, u64)> = controllers
        .iter()
        .flat_map(|&c| seeds.clone().map(move |s| (c, s)))
        .collect();
    let threads = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        bail!("--jobs must be at least 1");
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("starting the worker threads")?;
    let interactive =
        std::io::IsTerminal::is_terminal(&std::io::stderr()) && std::env::var_os("CI").is_none();
    let bar = if interactive {
        indicatif::ProgressBar::new(jobs.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} runs, {elapsed} elapsed, eta {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let results: Vec<Result<CampaignRow>> = pool.install(|| {
        jobs.par_iter()
            .map(|&(controller, seed)| {
                let mut c = a.c.clone();
                c.d.seed = seed;
                let mut p = p.clone();
                p.plant.seed = seed;
                let mut plant =
                    Plant::<M, NX, NU, NPOS>::new(SVector::from(M::INITIAL_STATE), p.plant);
                let run = run_controller::<M, NX, NU, NPOS>(controller, &c, &p, &mut plant, false)
                    .with_context(|| format!("{} seed {seed}", controller.name()))?;
                bar.inc(1);
                Ok(CampaignRow::new(
                    &run.summary,
                    run.rows.iter().map(|r| r.pos_err).collect(),
                ))
            })
            .collect()
    });
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let mut rows = results.into_iter().collect::<Result<Vec<_>>>()?;
    let env = campaign::envelope(&rows, &order);
    let mut spec = std::collections::BTreeMap::new();
    spec.insert("model".to_owned(), M::NAME.to_owned());
    spec.insert("task".to_owned(), p.task.name().to_owned());
    spec.insert(
        "disturbance".to_owned(),
        format!("{:?}", a.c.d.disturbance).to_lowercase(),
    );
    spec.insert("eta".to_owned(), format!("{}", p.eta));
    spec.insert(
        "declared_eta".to_owned(),
        format!("{}", M::DISTURBANCE_BOUND),
    );
    spec.insert("delay_steps".to_owned(), format!("{}", p.m));
    spec.insert("horizon".to_owned(), format!("{}", p.structure.n));
    spec.insert("duration_s".to_owned(), format!("{}", p.duration));
    spec.insert("runs".to_owned(), format!("{}", a.runs));
    spec.insert("faults".to_owned(), format!("{:?}", a.c.faults.faults()?));
    if n > 1 {
        spec.insert("shard".to_owned(), format!("{i}/{n}"));
    }
    let agg = campaign::write(&a.c.out, &mut rows, &env, &order, spec, M::SAMPLE_PERIOD)?;
    print_campaign(&agg);
    println!(
        "{} runs in {wall:.1} s on {threads} threads ({:.1} runs/s); wrote {}/campaign.csv, campaign.json, envelope.csv and the plots",
        rows.len(),
        rows.len() as f64 / wall,
        a.c.out.display()
    );
    Ok(())
}

fn print_campaign(agg: &smooth_mpc_runtime::campaign::Aggregate) {
    println!(
        "| controller | runs | J mean | J p50 | J p95 | J max | RMS err mean | RMS err p95 | runs with violation | max viol. x | containment | worst dev/r_m | slack uses | fallbacks | guarantee void |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (name, c) in &agg.controllers {
        println!(
            "| {name} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {} | {:.2e} | {} | {} | {} | {} | {} |",
            c.runs,
            c.total_cost.mean,
            c.total_cost.p50,
            c.total_cost.p95,
            c.total_cost.max,
            c.rms_pos_err.mean,
            c.rms_pos_err.p95,
            c.runs_with_violation,
            c.max_state_violation,
            // Only the smooth controller predicts a set.
            if c.predictions > 0 {
                format!("{:.2} %", 100.0 * c.containment_rate)
            } else {
                "n/a".to_owned()
            },
            if c.predictions > 0 {
                format!("{:.3}", c.worst_deviation_ratio)
            } else {
                "n/a".to_owned()
            },
            c.terminal_slack_uses,
            c.fallbacks,
            c.guarantee_void_runs
        );
    }
}

fn plant_sim_cmd<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &PlantSimArgs,
) -> Result<()> {
    if !(0.0..1.0).contains(&a.loss) {
        bail!("--loss {} must be a probability in [0, 1)", a.loss);
    }
    let plant = a.d.plant::<M, NX, NU, NPOS>()?;
    if !a.idle.is_finite() || a.idle <= 0.0 {
        bail!("--idle {} must be a positive number of seconds", a.idle);
    }
    let socket = std::net::UdpSocket::bind(&a.listen)
        .with_context(|| format!("--listen {}: cannot bind", a.listen))?;
    println!("listening on {}", socket.local_addr()?);
    std::io::Write::flush(&mut std::io::stdout())?;
    let settings = ServeSettings {
        plant,
        loss: a.loss,
        loss_seed: a.d.seed ^ 0x5eed,
        idle: std::time::Duration::from_secs_f64(a.idle),
    };
    let stats = smooth_mpc_runtime::udp::serve::<M, NX, NU, NPOS>(&socket, &settings)?;
    println!(
        "plant-sim: {} datagrams received, {} dropped (loss injection), {} malformed, {} samples simulated",
        stats.received, stats.dropped, stats.malformed, stats.samples
    );
    Ok(())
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
                        controller,
                        c: CommonArgs {
                            model: "three_link_planar".to_owned(),
                            task,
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
                            out: out
                                .join(format!("{task:?}").to_lowercase())
                                .join(controller.name()),
                        },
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
        Cmd::Run(args) => {
            model(&args.c.model)?;
            let s = smooth_mpc_generated::dispatch_model!(args.c.model.as_str(), run_cmd, &args)
                .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.c.model))??;
            if let Some(rt) = &s.realtime {
                println!(
                    "{} {} smooth in real time ({:.3} ms period): J {:.4}, max violation state {:.2e} input {:.2e}; {} deadline misses ({} injected delays), safe mode {}+{} samples, {} states lost; latency p50 {:.1} µs p99 {:.1} µs max {:.1} µs; solve p50 {:.3} ms p99 {:.3} ms max {:.3} ms",
                    s.model,
                    s.task,
                    1e3 * rt.period_s,
                    s.total_cost,
                    s.max_state_violation,
                    s.max_input_violation,
                    rt.deadline_misses,
                    rt.injected_delays,
                    rt.safe_mode_samples[0],
                    rt.safe_mode_samples[1],
                    rt.state_losses,
                    1e6 * rt.latency_s.median,
                    1e6 * rt.latency_s.p99,
                    1e6 * rt.latency_s.max,
                    1e3 * rt.solve_s.median,
                    1e3 * rt.solve_s.p99,
                    1e3 * rt.solve_s.max
                );
            }
            println!(
                "wrote {}/trajectory.csv, summary.json, latency.csv and the plots",
                args.c.out.display()
            );
        }
        Cmd::Campaign(args) => {
            model(&args.c.model)?;
            smooth_mpc_generated::dispatch_model!(args.c.model.as_str(), campaign_cmd, &args)
                .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.c.model))??;
        }
        Cmd::CampaignMerge { shards, out } => {
            let dirs: Vec<&std::path::Path> = shards.iter().map(|p| p.as_path()).collect();
            let agg = smooth_mpc_runtime::campaign::merge(&dirs, &out)?;
            print_campaign(&agg);
            println!("merged {} shards into {}", dirs.len(), out.display());
        }
        Cmd::PlantSim(args) => {
            model(&args.model)?;
            smooth_mpc_generated::dispatch_model!(args.model.as_str(), plant_sim_cmd, &args)
                .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.model))??;
        }
        Cmd::Simulate(args) => {
            model(&args.c.model)?;
            let (summary, _) =
                smooth_mpc_generated::dispatch_model!(args.c.model.as_str(), simulate_cmd, &args)
                    .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.c.model))??;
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
                args.c.out.display()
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
