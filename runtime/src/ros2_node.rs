//! `smpc ros2` (a module of the `smpc` binary, not of the library, so that the library,
//! the Python package and the test binaries link no DDS stack): the controller as a ROS 2 node (`smooth-mpc-ros2`): state in on `~/state`
//! or `joint_states`, command out on `~/command`, goals on `~/goal` and `~/target`, the
//! plan, the predicted set and diagnostics for tools; each state message one sample
//! (`SchedulerSettings::paced_by_plant`). The files of `run` when it ends.

use anyhow::{Result, bail};
use smooth_mpc_ros2::{Ros2Node, Ros2Settings, StateTopic};

use smooth_mpc_runtime::cli::args::{self, CommonArgs, ControllerArg, DisturbanceArg};
use smooth_mpc_runtime::cli::run::{check_overload, kept, write_timing};
use smooth_mpc_runtime::cli::{check_failures, flag_error, prepare, warn_guarantee};
use smooth_mpc_runtime::model::DynamicsModel;
use smooth_mpc_runtime::output::write_run;
use smooth_mpc_runtime::scheduler::{self, SchedulerSettings};
use smooth_mpc_runtime::sim::{Faults, Summary};

/// Where the node reads the state.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateTopicArg {
    /// `~/state`: `std_msgs/msg/Float64MultiArray`, the full state in the model's order.
    State,
    /// `joint_states`: `sensor_msgs/msg/JointState`, positions by joint name, velocity
    /// states from `velocity`, endpoint states from the kinematics.
    #[value(name = "joint_states")]
    JointStates,
}

/// Arguments of `smpc ros2`.
#[derive(clap::Args, Debug, Clone)]
pub struct Ros2Args {
    /// The model, task, goal and horizon, as `simulate` takes them (the disturbances and
    /// faults are the real plant's, not flags).
    #[command(flatten)]
    pub c: CommonArgs,
    /// Controller: `smooth` (its answer ready ahead: the state in → command out path is
    /// the feedback law), `time-triggered`, `rti` or `ideal` (solving between state and
    /// command).
    #[arg(long, value_enum, default_value = "smooth")]
    pub controller: ControllerArg,
    /// The node's name.
    #[arg(long, default_value = "smpc")]
    pub node_name: String,
    /// The node's namespace (`/robot1`): `~/x` is `/robot1/<node>/x`, `joint_states`
    /// `/robot1/joint_states`.
    #[arg(long, default_value = "/")]
    pub namespace: String,
    /// The DDS domain [default: `ROS_DOMAIN_ID`, else 0].
    #[arg(long)]
    pub domain_id: Option<u16>,
    /// Where the state comes from.
    #[arg(long, value_enum, default_value = "state")]
    pub state_topic: StateTopicArg,
    /// The robot's joint names for the model's joint states, `STATE=JOINT,…`
    /// (`q1=panda_joint1,q2=panda_joint2`): what `joint_states` names them.
    #[arg(long, value_parser = joint_names)]
    pub joint_names: Option<JointNames>,
    /// No valid state for this long (s of wall time) → the safe input on `~/command` and a
    /// diagnostic at ERROR, again at each further timeout [default: 3 sample periods].
    #[arg(long)]
    pub state_timeout: Option<f64>,
    /// How long to wait for the plant's first state (s).
    #[arg(long, default_value_t = 30.0)]
    pub startup_timeout: f64,
    /// A JointState whose (nonzero) stamp is further than this (s) from the node's clock is
    /// stale: dropped, counted, a diagnostic at WARN [default: the state timeout].
    #[arg(long)]
    pub max_age: Option<f64>,
    /// The frame of `~/plan` and `~/predicted_set`.
    #[arg(long, default_value = "world")]
    pub frame_id: String,
    /// Model time per wall time of the plant (for the default timeouts).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Run length in samples (state messages answered or timed out) [default: --duration / δ].
    #[arg(long)]
    pub samples: Option<usize>,
    /// Consecutive deadline misses or failed solves that enter safe mode.
    #[arg(long, default_value_t = 3)]
    pub max_misses: usize,
    /// Timeouts in a row that end the node with an error (exit 2; the files are written).
    #[arg(long, default_value_t = 100)]
    pub max_silence: usize,
    /// A state outside the state box by more than this fraction of the box's width is
    /// refused (non-finite ones always are).
    #[arg(long, default_value_t = 0.05)]
    pub state_tolerance: f64,
    /// Keep exit 0 when more than 5 % of the samples were in safe mode.
    #[arg(long)]
    pub allow_overload: bool,
}

/// `--joint-names`' pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct JointNames(pub Vec<(String, String)>);

fn joint_names(s: &str) -> Result<JointNames, String> {
    s.split(',')
        .map(|p| match p.split_once('=') {
            Some((a, b)) if !a.trim().is_empty() && !b.trim().is_empty() => {
                Ok((a.trim().to_owned(), b.trim().to_owned()))
            }
            _ => Err(format!("`{p}`: expected STATE=JOINT")),
        })
        .collect::<Result<_, _>>()
        .map(JointNames)
}

/// The DDS domain: `--domain-id`, else `ROS_DOMAIN_ID`, else 0 (ROS 2 allows 0..=232).
fn domain_id(flag: Option<u16>) -> Result<u16> {
    let (id, from) = match flag {
        Some(id) => (id, "--domain-id".to_owned()),
        None => match std::env::var("ROS_DOMAIN_ID") {
            Ok(v) if !v.trim().is_empty() => (
                v.trim()
                    .parse::<u16>()
                    .map_err(|_| anyhow::anyhow!("ROS_DOMAIN_ID={v}: not a domain id (0..=232)"))?,
                format!("ROS_DOMAIN_ID={v}"),
            ),
            _ => (0, String::new()),
        },
    };
    if id > 232 {
        bail!("{from}: domain id {id} is out of ROS 2's range 0..=232");
    }
    Ok(id)
}

fn node<
    M: DynamicsModel<NX, NU, NPOS> + Send,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &Ros2Args,
) -> Result<Summary> {
    let p = prepare::<M, NX, NU, NPOS>(&a.c)?;
    if a.c.faults.faults()? != Faults::default()
        || a.c.d.disturbance != DisturbanceArg::None
        || a.c.d.eta.is_some()
    {
        bail!(
            "--disturbance, --eta and the simulation faults disturb the simulator; `ros2` drives the plant on the topics"
        );
    }
    if !a.c.goal_at.is_empty() {
        bail!("--goal-at: `ros2` takes new goals on ~/goal and ~/target while it runs");
    }
    if !(a.time_scale.is_finite() && a.time_scale > 0.0) {
        bail!("--time-scale {} must be a positive number", a.time_scale);
    }
    let period = M::SAMPLE_PERIOD / a.time_scale;
    let state_timeout =
        args::wait_duration("--state-timeout", a.state_timeout.unwrap_or(3.0 * period))?;
    let settings = Ros2Settings {
        node_name: a.node_name.clone(),
        namespace: a.namespace.clone(),
        domain_id: domain_id(a.domain_id)?,
        state_topic: match a.state_topic {
            StateTopicArg::State => StateTopic::State,
            StateTopicArg::JointStates => StateTopic::JointStates,
        },
        state_timeout,
        startup_timeout: args::wait_duration("--startup-timeout", a.startup_timeout)?,
        joint_names: a.joint_names.clone().map(|j| j.0).unwrap_or_default(),
        frame_id: a.frame_id.clone(),
        max_age: match a.max_age {
            Some(s) => args::wait_duration("--max-age", s)?,
            None => state_timeout,
        },
    };
    let samples = args::samples(a.samples, p.duration, M::SAMPLE_PERIOD)?;
    let loop_settings = SchedulerSettings {
        time_scale: a.time_scale,
        max_misses: a.max_misses,
        // The timeout is the silence that sends the safe input: at the first one.
        max_lost: 1,
        max_silence: a.max_silence,
        state_tolerance: a.state_tolerance,
        paced_by_plant: true,
        ..SchedulerSettings::default()
    };
    loop_settings.validate().map_err(flag_error)?;
    settings.check::<M, NX, NU, NPOS>()?;
    let controller = p.controller::<M>(a.controller.kind())?;
    if let Some(smooth) = controller.as_smooth() {
        warn_guarantee(smooth, p.eta);
    }
    // (Everything checked: only now does the node join the network.)
    smooth_mpc_ros2::log_warnings();
    let ros = Ros2Node::new(settings)?;
    let state_name = match a.state_topic {
        StateTopicArg::State => ros.dds_name("~/state"),
        StateTopicArg::JointStates => ros.dds_name("joint_states"),
    };
    let command_name = ros.dds_name("~/command");
    let (mut plant, mut goals) = ros.split::<M, NX, NU, NPOS>(&p.task)?;
    eprintln!(
        "smpc ros2: {} on {state_name} → {command_name}, waiting for the first state (trusted network only: DDS traffic is not authenticated)",
        M::NAME,
    );
    let outcome = scheduler::run_any(
        controller,
        &mut plant,
        &p.task,
        (samples, a.c.d.seed),
        &loop_settings,
        &mut goals,
    );
    let (run, timing) = kept::<M, NX, NU, NPOS>(&a.c.out, outcome, |_| Ok(()))?;
    write_run::<M, NX, NU, NPOS>(&a.c.out, &run)?;
    write_timing(&a.c.out, &timing)?;
    if goals.refused() > 0 || plant.dropped_commands() > 0 {
        eprintln!(
            "smpc ros2: {} goals, targets or parameters refused; {} commands dropped (send window full)",
            goals.refused(),
            plant.dropped_commands()
        );
    }
    check_failures(&run.summary, a.c.allow_failures)?;
    check_overload(&run.summary, samples, a.allow_overload)?;
    Ok(run.summary)
}

/// `smpc ros2`.
pub fn main(args: &Ros2Args) -> Result<()> {
    smooth_mpc_runtime::model(&args.c.model)?;
    let s = smooth_mpc_runtime::models::dispatch_model!(args.c.model.as_str(), node, args)
        .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.c.model))??;
    if let Some(rt) = &s.realtime {
        println!(
            "{} {} {} over ROS 2: J {:.4}, {} deadline misses, safe mode {}+{} samples, {} states lost, {} refused; state in → command out p50 {:.1} µs p99 {:.1} µs max {:.1} µs",
            s.model,
            s.task,
            s.controller,
            s.total_cost,
            rt.deadline_misses,
            rt.safe_mode_samples[0],
            rt.safe_mode_samples[1] + rt.link_safe_samples,
            rt.state_losses,
            rt.bad_states + rt.link.refused,
            1e6 * rt.latency_s.median,
            1e6 * rt.latency_s.p99,
            1e6 * rt.latency_s.max,
        );
    }
    println!(
        "wrote {}/trajectory.csv, summary.json, latency.csv and the plots",
        args.c.out.display()
    );
    Ok(())
}
