//! Arguments shared by several commands, with clap value parsers for the typed ones
//! (targets, shards, plant addresses), and what they become in the library's types.

use crate::controller::ControllerKind;
use crate::controller::smooth::Linearise;
use crate::plant::Disturbance;
use crate::sim::Faults;
use anyhow::{Result, bail};

/// Largest `--horizon` (stages of one OCP).
pub const MAX_HORIZON: usize = 10_000;
/// Largest number of samples of one run (`--duration` / δ, `--samples`).
pub const MAX_SAMPLES: usize = 1_000_000;
/// Largest `--runs` of a campaign (per controller).
pub const MAX_RUNS: u64 = 1_000_000;
/// Largest `--jobs` of a campaign.
pub const MAX_JOBS: usize = 512;
/// Largest wall-clock period, timeout or idle time the CLI accepts \[s\].
pub const MAX_WAIT_S: f64 = 3600.0;

/// `value` seconds as a [`std::time::Duration`], or an error naming `flag` when it is not a
/// finite number in (0, [`MAX_WAIT_S`]].
///
/// # Errors
/// When `value` is out of that range.
pub fn wait_duration(flag: &str, value: f64) -> Result<std::time::Duration> {
    if !(value.is_finite() && value > 0.0 && value <= MAX_WAIT_S) {
        bail!("{flag} {value}: expected a positive number of seconds up to {MAX_WAIT_S}");
    }
    std::time::Duration::try_from_secs_f64(value)
        .map_err(|e| anyhow::anyhow!("{flag} {value}: {e}"))
}

/// A real-time run's length: `--samples` when given (1..=[`MAX_SAMPLES`]), else the run's
/// duration over the sample period `dt`.
///
/// # Errors
/// `--samples` 0 or over the limit.
pub fn samples(flag: Option<usize>, duration: f64, dt: f64) -> Result<usize> {
    match flag {
        Some(0) => bail!("--samples must be at least 1"),
        Some(n) if n > MAX_SAMPLES => bail!("--samples {n}: at most {MAX_SAMPLES}"),
        Some(n) => Ok(n),
        None => Ok((duration / dt).round() as usize),
    }
}

/// `--target x,y[,z]`: finite comma-separated numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Target(pub Vec<f64>);

impl std::str::FromStr for Target {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let v: Vec<f64> = s
            .split(',')
            .map(|c| c.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("`{s}`: expected comma-separated numbers"))?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(format!("`{s}`: expected finite comma-separated numbers"));
        }
        Ok(Target(v))
    }
}

/// `--goal NAME=VALUE[,NAME=VALUE…]`: values for named states (checked against the model
/// later).
#[derive(Debug, Clone, PartialEq)]
pub struct Goal(pub Vec<(String, f64)>);

impl std::str::FromStr for Goal {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let mut out = Vec::new();
        for part in s.split(',') {
            let Some((name, value)) = part.split_once('=') else {
                return Err(format!(
                    "`{part}`: expected NAME=VALUE (e.g. `theta=0,p=1`)"
                ));
            };
            let v: f64 = value
                .trim()
                .parse()
                .map_err(|_| format!("`{part}`: `{}` is not a number", value.trim()))?;
            if !v.is_finite() {
                return Err(format!("`{part}`: the value must be finite"));
            }
            out.push((name.trim().to_owned(), v));
        }
        Ok(Goal(out))
    }
}

/// `--goal-at SECONDS:NAME=VALUE[,NAME=VALUE…]`: a goal that takes over at a run time
/// (checked against the model later).
#[derive(Debug, Clone, PartialEq)]
pub struct GoalAt {
    /// Run time \[s\] from which the goal is followed.
    pub t: f64,
    /// The goal.
    pub goal: Goal,
}

impl std::str::FromStr for GoalAt {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let Some((t, goal)) = s.split_once(':') else {
            return Err(format!(
                "`{s}`: expected SECONDS:NAME=VALUE[,NAME=VALUE…] (e.g. `1.0:p=1,theta=0`)"
            ));
        };
        let t: f64 = t
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: `{}` is not a number of seconds", t.trim()))?;
        if !(t.is_finite() && t >= 0.0) {
            return Err(format!(
                "`{s}`: the time must be a finite number of seconds >= 0"
            ));
        }
        Ok(GoalAt {
            t,
            goal: goal.parse()?,
        })
    }
}

/// `--shard i/n`: the i-th of n disjoint seed ranges, 1 ≤ i ≤ n.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 1-based index.
    pub index: u64,
    /// Number of shards.
    pub count: u64,
}

impl std::str::FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let parsed = s.split_once('/').and_then(|(i, n)| {
            Some((i.trim().parse::<u64>().ok()?, n.trim().parse::<u64>().ok()?))
        });
        match parsed {
            Some((index, count)) if count >= 1 && (1..=count).contains(&index) => {
                Ok(Shard { index, count })
            }
            _ => Err(format!("`{s}`: expected i/n with 1 <= i <= n")),
        }
    }
}

/// `--plant sim|mujoco|udp://HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PlantAddr {
    /// The simulator, stepped in real time.
    Sim,
    /// A UDP peer speaking the protocol of `runtime/src/udp.rs`.
    Udp(std::net::SocketAddr),
    /// The MuJoCo plant, started for the run (`plants/mujoco/`).
    Mujoco,
}

impl std::str::FromStr for PlantAddr {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if s == "sim" {
            return Ok(PlantAddr::Sim);
        }
        if s == "mujoco" {
            return Ok(PlantAddr::Mujoco);
        }
        let Some(addr) = s.strip_prefix("udp://") else {
            return Err(format!(
                "`{s}`: expected `sim`, `mujoco` or `udp://HOST:PORT`"
            ));
        };
        std::net::ToSocketAddrs::to_socket_addrs(addr)
            .map_err(|e| format!("{s}: not a HOST:PORT address ({e})"))?
            .next()
            .map(PlantAddr::Udp)
            .ok_or_else(|| format!("{s}: the address resolves to nothing"))
    }
}

/// The plant's disturbance (simulate, run, plant-sim).
#[derive(clap::Args, Debug, Clone)]
pub struct DisturbanceArgs {
    /// Seed of the disturbance (plant-sim: and of the drops).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Disturbance profile.
    #[arg(long, value_enum, default_value_t = DisturbanceArg::None)]
    pub disturbance: DisturbanceArg,
    /// Disturbance bound eta1 [default: the model's].
    #[arg(long)]
    pub eta: Option<f64>,
}

/// Fault injection (simulation).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct FaultArgs {
    /// Measurement noise: the controller sees x + n, n uniform in the ball of this radius.
    #[arg(long, default_value_t = 0.0)]
    pub measurement_noise: f64,
    /// The measurement of this sample is NaN (replaced by the model's prediction, counted).
    #[arg(long)]
    pub nan_measurement_at: Option<usize>,
    /// The solve started at this sample fails (the controller's fallback runs).
    #[arg(long)]
    pub fail_solve_at: Option<usize>,
    /// From this sample on the actuator is stuck at its previous input.
    #[arg(long)]
    pub stuck_input_from: Option<usize>,
}

impl FaultArgs {
    /// The simulator's faults, checked.
    pub fn faults(&self) -> Result<Faults> {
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

/// Arguments shared by `simulate`, `run` and `campaign`.
#[derive(clap::Args, Debug, Clone)]
pub struct CommonArgs {
    /// Model name (see `smpc models`).
    #[arg(long)]
    pub model: String,
    /// Task: `reach`, `track` (Eq. 45) or one of the model's named tasks (`smpc models`)
    /// [default: reach, or the goal / reference given].
    #[arg(long, conflicts_with_all = ["goal", "reference"])]
    pub task: Option<String>,
    /// A goal over named states, `NAME=VALUE[,NAME=VALUE…]`; the states not named are set
    /// by the equilibrium closest to the initial state.
    #[arg(long, conflicts_with_all = ["target", "reference"])]
    pub goal: Option<Goal>,
    /// A new goal from a run time on, `SECONDS:NAME=VALUE[,NAME=VALUE…]` (repeatable): the
    /// controller takes it at the first sample at or after SECONDS, as the library's
    /// `Retarget::set_goal` or Python's `Controller.set_goal` would, and the run's error
    /// and cost are against it from there (`retargets` in summary.json). Each goal is
    /// checked as `--goal` is before the run starts.
    #[arg(long = "goal-at", value_name = "SECONDS:GOAL")]
    pub goal_at: Vec<GoalAt>,
    /// Start the run from this state instead of the model's initial state (or the task's
    /// own `start`): `NAME=VALUE[,NAME=VALUE…]`, the states not named from the model's
    /// initial state.
    #[arg(long)]
    pub start: Option<Goal>,
    /// Online parameters held over the run, `NAME=VALUE[,NAME=VALUE…]` (the model's
    /// `{value, online: [lo, hi]}` parameters, e.g. an obstacle's centre; `smpc models`
    /// lists them), in place of the task's own.
    #[arg(long = "param", conflicts_with = "parameters")]
    pub param: Option<Goal>,
    /// A schedule of online parameters (CSV): `t` then online parameter names, linearly
    /// interpolated and held after its end; the controller previews it over its horizon,
    /// the plant and the run files use the value at each time.
    #[arg(long)]
    pub parameters: Option<std::path::PathBuf>,
    /// A reference table (CSV): `t` and state names and/or `endpoint_x`, `endpoint_y`,
    /// `endpoint_z`, linearly interpolated and held after its end.
    #[arg(long, conflicts_with = "target")]
    pub reference: Option<std::path::PathBuf>,
    /// A reference table given as text rather than a file (the Python package's
    /// `reference=` array); not a flag. Its errors are named `reference`.
    #[arg(skip)]
    pub reference_text: Option<String>,
    /// The plant's disturbance.
    #[command(flatten)]
    pub d: DisturbanceArgs,
    /// Computation budget m in samples.
    #[arg(long = "delay-steps", default_value_t = 4)]
    pub delay_steps: usize,
    /// Injected faults.
    #[command(flatten)]
    pub faults: FaultArgs,
    /// Horizon N [default: the model's].
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Run length in seconds [default: the task's: 6 for reach and goals, 4 for track, a
    /// reference's last time].
    #[arg(long)]
    pub duration: Option<f64>,
    /// Reach target `x,y[,z]` [default for planar models: 2,6].
    #[arg(long)]
    pub target: Option<Target>,
    /// Where OCP 2 linearises the dynamics (smooth controller): along the shifted plan, or
    /// once at the predicted point (the paper's Eq. 32b).
    #[arg(long, value_enum, default_value_t = LineariseArg::Plan)]
    pub linearise: LineariseArg,
    /// Exit 0 even when more than `MAX_FAILED_SHARE` (5 %) of the solves failed (each
    /// failure kind is still warned about).
    #[arg(long)]
    pub allow_failures: bool,
    /// Output directory.
    #[arg(long)]
    pub out: std::path::PathBuf,
}

/// `--linearise`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineariseArg {
    /// Along the shifted plan.
    Plan,
    /// Once at the predicted point.
    Point,
}

impl From<LineariseArg> for Linearise {
    fn from(a: LineariseArg) -> Self {
        match a {
            LineariseArg::Plan => Linearise::Plan,
            LineariseArg::Point => Linearise::Point,
        }
    }
}

/// `--controller`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerArg {
    /// OCP 1 to convergence, no delay.
    Ideal,
    /// One SQP iteration (one QP) of OCP 1 per sample along the shifted plan (acados'
    /// real-time iteration), no delay.
    Rti,
    /// OCP 1, its answer m samples late.
    TimeTriggered,
    /// Algorithm 2.
    Smooth,
}

impl ControllerArg {
    /// The library's kind (the one registry: [`ControllerKind`]).
    pub fn kind(self) -> ControllerKind {
        match self {
            ControllerArg::Ideal => ControllerKind::Ideal,
            ControllerArg::Rti => ControllerKind::Rti,
            ControllerArg::TimeTriggered => ControllerKind::TimeTriggered,
            ControllerArg::Smooth => ControllerKind::Smooth,
        }
    }

    /// The name used on the command line and in the run files.
    pub fn name(self) -> &'static str {
        self.kind().name()
    }
}

/// `--disturbance`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisturbanceArg {
    /// None.
    None,
    /// Uniform in the ball.
    Uniform,
    /// Bang-bang.
    WorstCase,
    /// A sinusoid.
    Sinusoid,
}

impl From<DisturbanceArg> for Disturbance {
    fn from(a: DisturbanceArg) -> Self {
        match a {
            DisturbanceArg::None => Disturbance::None,
            DisturbanceArg::Uniform => Disturbance::Uniform,
            DisturbanceArg::WorstCase => Disturbance::WorstCase,
            DisturbanceArg::Sinusoid => Disturbance::Sinusoid,
        }
    }
}
