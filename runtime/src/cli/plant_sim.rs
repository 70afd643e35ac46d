//! `smpc plant-sim`: a plant behind a UDP socket, playing the robot for `smpc run --plant
//! udp://ADDR`: the model itself (`--engine model`) or MuJoCo (`--engine mujoco`,
//! `plants/mujoco/`).

use crate::model::DynamicsModel;
use crate::udp::ServeSettings;
use anyhow::{Context, Result, bail};

use super::args::DisturbanceArgs;

/// Arguments of `smpc plant-sim`.
#[derive(clap::Args, Debug, Clone)]
pub struct PlantSimArgs {
    /// Model name (see `smpc models`).
    #[arg(long)]
    pub model: String,
    /// Address to listen on (port 0: any free port; the address is printed).
    #[arg(long)]
    pub listen: String,
    /// Fault injection: probability of dropping each datagram, either way.
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// The plant's disturbance.
    #[command(flatten)]
    pub d: DisturbanceArgs,
    /// Exit after this many seconds without a packet.
    #[arg(long, default_value_t = 30.0)]
    pub idle: f64,
    /// No valid INPUT for this many milliseconds → the model's safe input is held
    /// [default: two sample periods].
    #[arg(long)]
    pub watchdog_ms: Option<f64>,
    /// The pre-shared key (the same file as `smpc run --key-file`).
    #[arg(long)]
    pub key_file: Option<std::path::PathBuf>,
    /// Start (and restart at each HELLO) where this named task of the model starts (its
    /// `start` in model.yaml, e.g. the cart-pole's `swing_up` hanging) [default: the
    /// model's initial state].
    #[arg(long)]
    pub task: Option<String>,
    /// What plays the robot: the model itself (RK4, `--disturbance`), or MuJoCo
    /// (`plants/mujoco/`: the same URDF, velocity servos; `--force`, `--gain-error`,
    /// `--sensor-noise`).
    #[arg(long, value_enum, default_value_t = Engine::Model)]
    pub engine: Engine,
    /// The MuJoCo plant's disturbances and servos.
    #[command(flatten)]
    pub mujoco: super::mujoco::MujocoArgs,
}

/// `--engine`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// The model's own dynamics, integrated as `simulate` does.
    Model,
    /// MuJoCo (`python -m plants.mujoco`).
    Mujoco,
}

/// The arguments of `python -m plants.mujoco` for these of `plant-sim`.
fn mujoco_flags(a: &PlantSimArgs) -> Result<Vec<String>> {
    if a.d.disturbance != super::args::DisturbanceArg::None || a.d.eta.is_some() {
        bail!(
            "--disturbance and --eta disturb the model engine; the MuJoCo plant's own are --force, --gain-error and --sensor-noise"
        );
    }
    let mut f = vec![
        format!("--model={}", a.model),
        format!("--listen={}", a.listen),
        format!("--loss={}", a.loss),
        format!("--seed={}", a.d.seed),
        format!("--idle={}", a.idle),
    ];
    if let Some(ms) = a.watchdog_ms {
        f.push(format!("--watchdog-ms={ms}"));
    }
    if let Some(k) = &a.key_file {
        f.push(format!("--key-file={}", k.display()));
    }
    if let Some(t) = &a.task {
        f.push(format!("--task={t}"));
    }
    f.extend(a.mujoco.plant_flags());
    Ok(f)
}

fn serve<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    a: &PlantSimArgs,
) -> Result<()> {
    if !(0.0..1.0).contains(&a.loss) {
        bail!("--loss {} must be a probability in [0, 1)", a.loss);
    }
    let plant = a.d.plant::<M, NX, NU, NPOS>()?;
    if !a.idle.is_finite() || a.idle <= 0.0 || a.idle > super::args::MAX_WAIT_S {
        bail!(
            "--idle {} must be a positive number of seconds up to {}",
            a.idle,
            super::args::MAX_WAIT_S
        );
    }
    let socket = std::net::UdpSocket::bind(&a.listen)
        .with_context(|| format!("--listen {}: cannot bind", a.listen))?;
    println!("listening on {}", socket.local_addr()?);
    std::io::Write::flush(&mut std::io::stdout())?;
    let watchdog_ms = a.watchdog_ms.unwrap_or(2e3 * M::SAMPLE_PERIOD);
    if !watchdog_ms.is_finite() || watchdog_ms <= 0.0 {
        bail!("--watchdog-ms {watchdog_ms} must be a positive number of milliseconds");
    }
    let start = match &a.task {
        Some(name) => Some(
            crate::task::Task::<NX, NU, NPOS>::named::<M>(name)
                .map_err(|e| anyhow::anyhow!("--task {name}: {e}"))?
                .initial_state()
                .as_slice()
                .to_vec(),
        ),
        None => None,
    };
    let key = super::link_key(a.key_file.as_deref())?;
    let settings = ServeSettings {
        plant,
        start,
        loss: a.loss,
        loss_seed: a.d.seed ^ 0x5eed,
        idle: super::args::wait_duration("--idle", a.idle)?,
        watchdog: super::args::wait_duration("--watchdog-ms (s)", watchdog_ms * 1e-3)?,
        key,
    };
    let stats = crate::udp::serve::<M, NX, NU, NPOS>(&socket, &settings)?;
    if stats.watchdog_trips > 0 {
        eprintln!(
            "warning: plant-sim: the watchdog fired {} time(s) (longest silence {:.1} ms, limit {watchdog_ms} ms): the safe input {:?} was held",
            stats.watchdog_trips,
            1e3 * stats.watchdog_latency_s,
            M::SAFE_INPUT
        );
    }
    println!(
        "plant-sim: {} datagrams received, {} dropped (loss injection), {} malformed, {} foreign, {} stale, {} ahead, {} non-finite inputs, {} clamped, {} samples simulated, {} watchdog trips ({:.1} ms), {} safe samples",
        stats.received,
        stats.dropped,
        stats.malformed,
        stats.foreign,
        stats.stale,
        stats.ahead,
        stats.non_finite,
        stats.clamped,
        stats.samples,
        stats.watchdog_trips,
        1e3 * stats.watchdog_latency_s,
        stats.safe_samples
    );
    println!("plant-sim stats: {}", serde_json::to_string(&stats)?);
    Ok(())
}

/// `smpc plant-sim`.
pub fn main(args: &PlantSimArgs) -> Result<()> {
    crate::model(&args.model)?;
    if args.engine == Engine::Mujoco {
        return super::mujoco::serve(&mujoco_flags(args)?);
    }
    args.mujoco
        .refuse("give --engine mujoco, or disturb the model engine with --disturbance")?;
    crate::models::dispatch_model!(args.model.as_str(), serve, args)
        .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.model))?
}
