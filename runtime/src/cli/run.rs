//! `smpc run`: a controller on the wall clock against the simulator or a UDP plant
//! ([`scheduler::run_any`]: the smooth one with OCP 2 on its own thread, `rti` and `ideal`
//! solving in the loop), following `--goal-at`'s goals; the files of `simulate` plus
//! `latency.csv` and a histogram.

use crate::model::DynamicsModel;
use crate::output::write_run;
use crate::scheduler::{self, SchedulerSettings, SimPlant, SolveDelay, Timing};
use crate::sim::{Faults, Summary};
use crate::udp::UdpPlant;
use anyhow::{Context, Result, bail};

use super::args::{CommonArgs, ControllerArg, PlantAddr};
use super::{prepare, sim_plant, warn_guarantee};

/// Arguments of `smpc run`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// The arguments every simulated run takes.
    #[command(flatten)]
    pub c: CommonArgs,
    /// Controller: `smooth` (Algorithm 2, OCP 2 on its own thread), `time-triggered`
    /// (OCP 1 on its own thread, its answer applied `--delay-steps` samples late), `rti`
    /// (one QP per sample in the loop: the feedback phase between state and input, the
    /// preparation phase after the input) or `ideal` (OCP 1 to convergence in the loop).
    #[arg(long, value_enum, default_value = "smooth")]
    pub controller: ControllerArg,
    /// Sample period δ in seconds of model time [default and only value: the model's, which is
    /// generated into it].
    #[arg(long)]
    pub period: Option<f64>,
    /// Model time per wall time: 10 runs a 0.1 s loop every 10 ms.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// `sim` (the simulator, stepped in real time), `udp://HOST:PORT` (`smpc plant-sim`
    /// or a robot driver speaking the protocol of `runtime/src/udp.rs`) or `mujoco` (the
    /// MuJoCo plant of `plants/mujoco/`, started on a free local port and driven over the
    /// UDP link; its statistics go to `plant.json`).
    #[arg(long, default_value = "sim")]
    pub plant: PlantAddr,
    /// The MuJoCo plant's disturbances and servos (`--plant mujoco`).
    #[command(flatten)]
    pub mujoco: super::mujoco::MujocoArgs,
    /// Run length in samples [default: --duration / δ].
    #[arg(long)]
    pub samples: Option<usize>,
    /// Also record the run as MCAP into this file (as `simulate --mcap`; timestamps are the
    /// samples' model time).
    #[arg(long)]
    pub mcap: Option<std::path::PathBuf>,
    /// Consecutive deadline misses that enter safe mode.
    #[arg(long, default_value_t = 3)]
    pub max_misses: usize,
    /// Fault injection: delay every --inject-every-th solve by this many milliseconds.
    #[arg(long)]
    pub inject_solve_delay: Option<f64>,
    /// Which solves --inject-solve-delay hits (every N-th).
    #[arg(long, default_value_t = 5)]
    pub inject_every: usize,
    /// UDP: wait this long for a state before counting it lost [ms; default: 30 % of the
    /// wall period].
    #[arg(long)]
    pub udp_timeout_ms: Option<f64>,
    /// UDP: the pre-shared key (at least 16 bytes; the same file as `plant-sim --key-file`):
    /// every packet is tagged with HMAC-SHA256 and checked. Without it the link is
    /// unauthenticated (warned), except to `--plant mujoco`, which gets a fresh key.
    #[arg(long)]
    pub key_file: Option<std::path::PathBuf>,
    /// Lost or refused states in a row that apply the model's safe input.
    #[arg(long, default_value_t = 3)]
    pub max_lost: usize,
    /// Lost or refused states in a row that end the run with an error (exit 2).
    #[arg(long, default_value_t = 10)]
    pub max_silence: usize,
    /// A measured state outside the state box by more than this fraction of the box's width
    /// is refused (non-finite ones always are).
    #[arg(long, default_value_t = 0.05)]
    pub state_tolerance: f64,
    /// Keep exit 0 when the run was overloaded (more than 5 % of its samples over their
    /// period, or in safe mode).
    #[arg(long)]
    pub allow_overload: bool,
}

/// A run is overloaded when more than this share of its samples started over their period
/// or were in safe mode (either level, or for a lost link): a warning, and exit 2 unless
/// `--allow-overload`.
pub const OVERLOAD_SHARE: f64 = 0.05;

fn run<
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
        && !(period.is_finite() && (period - M::SAMPLE_PERIOD).abs() <= 1e-12)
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
    if wall > super::args::MAX_WAIT_S {
        bail!(
            "--time-scale {} asks for a {wall:e} s period; at most {} s",
            a.time_scale,
            super::args::MAX_WAIT_S
        );
    }
    if wall < 1e-5 {
        bail!(
            "--time-scale {} asks for a {wall:e} s period; the loop needs at least 10 µs",
            a.time_scale
        );
    }
    let samples = super::args::samples(a.samples, p.duration, M::SAMPLE_PERIOD)?;
    let solve_delay = match a.inject_solve_delay {
        None => None,
        Some(0.0) if a.inject_every > 0 => Some(SolveDelay {
            delay: std::time::Duration::ZERO,
            every: a.inject_every,
        }),
        Some(ms) if ms.is_finite() && ms > 0.0 && a.inject_every > 0 => Some(SolveDelay {
            delay: super::args::wait_duration("--inject-solve-delay (s)", ms * 1e-3)?,
            every: a.inject_every,
        }),
        Some(ms) => bail!(
            "--inject-solve-delay {ms} must be a number of milliseconds >= 0 and --inject-every >= 1"
        ),
    };
    let settings = SchedulerSettings {
        time_scale: a.time_scale,
        max_misses: a.max_misses,
        max_lost: a.max_lost,
        max_silence: a.max_silence,
        state_tolerance: a.state_tolerance,
        solve_delay,
        paced_by_plant: false,
        log_horizon: a.mcap.is_some().then_some(p.horizon()),
    };
    settings.validate().map_err(super::flag_error)?;
    let controller = p.controller::<M>(a.controller.kind())?;
    let mut design_held = false;
    if let Some(smooth) = controller.as_smooth() {
        warn_guarantee(smooth, p.eta);
        design_held = crate::controller::Controller::guarantee(smooth)
            .is_some_and(|g| g.holds && p.eta <= g.eta);
    }
    if a.plant != PlantAddr::Mujoco {
        a.mujoco.refuse("give --plant mujoco")?;
    }
    let mut mujoco = None;
    let outcome = match a.plant {
        PlantAddr::Sim => {
            if a.key_file.is_some() {
                bail!("--key-file keys the UDP link: it needs --plant udp://HOST:PORT or mujoco");
            }
            let mut plant = SimPlant {
                plant: sim_plant::<M, NX, NU, NPOS>(&p),
            };
            scheduler::run_any(
                controller,
                &mut plant,
                &p.task,
                (samples, a.c.d.seed),
                &settings,
                &mut p.schedule.clone(),
            )
        }
        PlantAddr::Udp(addr) => {
            let timeout = a.udp_timeout_ms.map_or(0.3 * wall, |ms| ms * 1e-3);
            let timeout = super::args::wait_duration("--udp-timeout-ms (s)", timeout)?;
            let key = super::link_key(a.key_file.as_deref())?;
            let mut plant = UdpPlant::<NX, NU>::connect(addr, timeout, key)?;
            let out = scheduler::run_any(
                controller,
                &mut plant,
                &p.task,
                (samples, a.c.d.seed),
                &settings,
                &mut p.schedule.clone(),
            );
            plant.close();
            out
        }
        PlantAddr::Mujoco => {
            // Without --key-file, a fresh key for both ends: the local link is authenticated.
            let ephemeral = match &a.key_file {
                Some(_) => None,
                None => Some(super::mujoco::EphemeralKey::new()?),
            };
            let key_file = a
                .key_file
                .as_deref()
                .or(ephemeral.as_ref().map(|k| k.path.as_path()));
            let spawned = super::mujoco::spawn(&mujoco_flags(a, key_file)?)?;
            let timeout = a.udp_timeout_ms.map_or(0.3 * wall, |ms| ms * 1e-3);
            let timeout = super::args::wait_duration("--udp-timeout-ms (s)", timeout)?;
            let key = super::link_key(key_file)?;
            let mut plant = UdpPlant::<NX, NU>::connect(spawned.addr, timeout, key)?;
            let out = scheduler::run_any(
                controller,
                &mut plant,
                &p.task,
                (samples, a.c.d.seed),
                &settings,
                &mut p.schedule.clone(),
            );
            plant.close();
            // Its failure is raised after the run's files are written.
            mujoco = Some(spawned.finish());
            out
        }
    };
    if let Some(Ok(stats)) = &mujoco {
        std::fs::create_dir_all(&a.c.out)
            .with_context(|| format!("creating {}", a.c.out.display()))?;
        let path = a.c.out.join("plant.json");
        std::fs::write(&path, serde_json::to_string_pretty(stats)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let (run, timing) =
        kept::<M, NX, NU, NPOS>(&a.c.out, outcome, |run| record::<M, NX, NU, NPOS>(a, run))?;
    if design_held {
        super::warn_capped(M::NAME, &run.summary);
    }
    write_run::<M, NX, NU, NPOS>(&a.c.out, &run)?;
    write_timing(&a.c.out, &timing)?;
    record::<M, NX, NU, NPOS>(a, &run)?;
    if let Some(Err(e)) = mujoco {
        return Err(e.context(format!(
            "the run's files are in {} (no plant.json)",
            a.c.out.display()
        )));
    }
    super::check_failures(&run.summary, a.c.allow_failures)?;
    check_overload(&run.summary, samples, a.allow_overload)?;
    Ok(run.summary)
}

/// The run of a real-time loop that ended, or the error that ended it once what it recorded
/// is written to `out` (marked as an error; `also` writes what else the run keeps, a
/// recording).
///
/// # Errors
/// The run's error, naming where its samples are.
pub fn kept<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    out: &std::path::Path,
    outcome: Result<(crate::sim::Run<NX, NU, NPOS>, Timing), Box<scheduler::Aborted<NX, NU, NPOS>>>,
    also: impl Fn(&crate::sim::Run<NX, NU, NPOS>) -> Result<()>,
) -> Result<(crate::sim::Run<NX, NU, NPOS>, Timing)> {
    let aborted = match outcome {
        Ok(done) => return Ok(done),
        Err(aborted) => aborted,
    };
    // What the run recorded is kept, marked as an error, before the error is raised.
    let rows = aborted.run.rows.len();
    let kept = write_run::<M, NX, NU, NPOS>(out, &aborted.run)
        .map_err(anyhow::Error::from)
        .and_then(|()| write_timing(out, &aborted.timing))
        .and_then(|()| also(&aborted.run));
    Err(match kept {
        Ok(()) => anyhow::anyhow!(
            "{}; the {rows} samples recorded are in {}/trajectory.csv and summary.json (status \"error\")",
            aborted.error,
            out.display()
        ),
        Err(e) => anyhow::anyhow!(
            "{}; writing the samples recorded failed too: {e:#}",
            aborted.error
        ),
    })
}

/// The arguments of `python -m plants.mujoco` for `run --plant mujoco` (its address is
/// added by [`super::mujoco::spawn`]).
fn mujoco_flags(a: &RunArgs, key_file: Option<&std::path::Path>) -> Result<Vec<String>> {
    if a.c.d.disturbance != super::args::DisturbanceArg::None || a.c.d.eta.is_some() {
        bail!(
            "--disturbance and --eta disturb the simulator; the MuJoCo plant's own are --force, --gain-error and --sensor-noise"
        );
    }
    if a.c.start.is_some() {
        bail!("--start: the MuJoCo plant starts where the task starts (--task)");
    }
    let mut f = vec![
        format!("--model={}", a.c.model),
        format!("--seed={}", a.c.d.seed),
        // It ends with the run's BYE; this only bounds a controller that vanished.
        "--idle=10".to_owned(),
    ];
    if let Some(t) = &a.c.task {
        f.push(format!("--task={t}"));
    }
    if let Some(k) = key_file {
        f.push(format!("--key-file={}", k.display()));
    }
    f.extend(a.mujoco.plant_flags());
    Ok(f)
}

/// [`OVERLOAD_SHARE`]: warns, and fails unless `allow`.
pub fn check_overload(s: &Summary, samples: usize, allow: bool) -> Result<()> {
    let Some(rt) = &s.realtime else {
        return Ok(());
    };
    let safe = rt.safe_mode_samples[0] + rt.safe_mode_samples[1] + rt.link_safe_samples;
    let limit = OVERLOAD_SHARE * samples as f64;
    let (over, safe_over) = (rt.overruns as f64 > limit, safe as f64 > limit);
    if !(over || safe_over) {
        return Ok(());
    }
    let what = format!(
        "{} {}: overloaded: {} of {samples} samples started over their period and {safe} were in safe mode ({} deadline misses, {} states lost, {} refused); more than {:.0} % is an overload",
        s.model,
        s.task,
        rt.overruns,
        rt.deadline_misses,
        rt.state_losses,
        rt.bad_states,
        100.0 * OVERLOAD_SHARE
    );
    eprintln!("warning: {what}");
    if !allow {
        bail!("{what} (--allow-overload keeps exit 0)");
    }
    Ok(())
}

/// `latency.csv` (one row per sample; the solve slack where a plan was taken over) and the
/// The `--mcap` recording of `run`, when asked for.
fn record<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    a: &RunArgs,
    run: &crate::sim::Run<NX, NU, NPOS>,
) -> Result<()> {
    if let Some(path) = &a.mcap {
        crate::recording::write_mcap::<M, NX, NU, NPOS>(path, &[("", run)])?;
    }
    Ok(())
}

/// latency histogram `latency.png/.svg`.
pub fn write_timing(dir: &std::path::Path, timing: &Timing) -> Result<()> {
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
    crate::output::write_aside(&dir.join("latency.csv"), &csv)
        .with_context(|| format!("writing {}", dir.join("latency.csv").display()))?;
    let us: Vec<f64> = timing.latency.iter().map(|l| l * 1e6).collect();
    crate::plot::write_histogram(
        dir,
        "latency",
        "sample -> input applied",
        "latency [µs]",
        &us,
    )?;
    Ok(())
}

/// `smpc run`.
pub fn main(args: &RunArgs) -> Result<()> {
    crate::model(&args.c.model)?;
    let s = crate::models::dispatch_model!(args.c.model.as_str(), run, args)
        .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.c.model))??;
    if let Some(rt) = &s.realtime {
        println!(
            "{} {} {} in real time ({:.3} ms period): J {:.4}, max violation state {:.2e} input {:.2e}; {} deadline misses ({} injected delays), safe mode {}+{} samples, {} states lost; latency p50 {:.1} µs p99 {:.1} µs max {:.1} µs; solve p50 {:.3} ms p99 {:.3} ms max {:.3} ms",
            s.model,
            s.task,
            s.controller,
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
    Ok(())
}
