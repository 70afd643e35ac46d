//! The `smpc` command line as a library: [`Cli`] (its clap definition), [`run`] (one
//! command), one module per command, and what `simulate`, `run` and `campaign` share:
//! [`prepare`] (the checked task, budget and settings, built by the library's
//! `for_model` / `validate`) and [`run_controller`] (one simulated run of a controller).
//!
//! This is the application layer (it reports with `anyhow`, in the words of the command
//! line's flags); two front ends drive it: the `smpc` binary and the Python package
//! (`python/`), whose exceptions therefore carry the same messages.

pub mod args;
pub mod campaign;
pub mod check;
pub mod demo;
pub mod models;
pub mod mujoco;
pub mod plant_sim;
pub mod run;
pub mod simulate;

use crate::controller::retarget::TaskSchedule;
use crate::controller::smooth::{MAX_TIGHTENING, SmoothController, SmoothSettings};
use crate::controller::{AnyController, ControllerKind, ControllerSettings};
use crate::model::DynamicsModel;
use crate::plant::{Plant, PlantSettings};
use crate::settings::SettingsError;
use crate::sim::{Run, simulate_retargeted};
use crate::task::{ParamSchedule, Task};
use anyhow::{Context as _, Result, bail};
use nalgebra::SVector;

use args::{CommonArgs, ControllerArg, DisturbanceArgs};

/// `smpc`: its subcommands and their arguments.
#[derive(clap::Parser, Debug)]
#[command(name = "smpc", version, about = "Robust tube-based smooth MPC")]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub cmd: Cmd,
}

/// The commands of `smpc`.
#[derive(clap::Subcommand, Debug)]
pub enum Cmd {
    /// List the built-in models with their dims.
    Models,
    /// The paper's two simulations: reach and track × ideal, time-triggered, smooth on
    /// three_link_planar; a table on stdout and every run's files under `DIR/<task>/<controller>`.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "out/demo")]
        out: std::path::PathBuf,
        /// Also record every run into this MCAP file (topics `/<task>/<controller>/…`).
        #[arg(long)]
        mcap: Option<std::path::PathBuf>,
    },
    /// Simulate one closed-loop run and write trajectory.csv, summary.json and the plots.
    Simulate(simulate::SimArgs),
    /// Run the smooth controller in real time (solver on its own thread) against the
    /// simulator or a UDP plant; the files of `simulate` plus latency.csv and a histogram.
    Run(run::RunArgs),
    /// Play the robot for `smpc run --plant udp://ADDR`: the model simulated behind a UDP
    /// socket.
    PlantSim(plant_sim::PlantSimArgs),
    /// Many seeded runs per controller in parallel: campaign.csv, campaign.json,
    /// envelope.csv and plots (J distribution, worst error envelope).
    Campaign(campaign::CampaignArgs),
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

/// Runs one command.
///
/// # Errors
/// The command's error, in the words of its flags.
pub fn run(cli: &Cli) -> Result<()> {
    match &cli.cmd {
        Cmd::Models => {
            models::main();
            Ok(())
        }
        Cmd::Demo { out, mcap } => demo::main(out, mcap.as_deref()),
        Cmd::Simulate(a) => simulate::main(a),
        Cmd::Run(a) => run::main(a),
        Cmd::PlantSim(a) => plant_sim::main(a),
        Cmd::Campaign(a) => campaign::main(a),
        Cmd::CampaignMerge { shards, out } => campaign::merge(shards, out),
        Cmd::Check { model, json, m } => check::main(model, *json, *m),
    }
}

/// The Python interpreter that has the `smooth_mpc` package and the pins:
/// `$SMPC_PYTHON`, else the project's `.venv` (`cargo xtask venv`) when it exists, else
/// `python3`.
pub fn python() -> std::path::PathBuf {
    if let Some(p) = std::env::var_os("SMPC_PYTHON") {
        return p.into();
    }
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    if venv.exists() {
        return venv;
    }
    "python3".into()
}

/// The link key of `--key-file`, or `None` with the warning that the link is
/// unauthenticated (either end).
///
/// # Errors
/// The file cannot be read or is shorter than 16 bytes.
pub fn link_key(path: Option<&std::path::Path>) -> Result<Option<crate::udp::LinkKey>> {
    let Some(path) = path else {
        eprintln!(
            "warning: the UDP link is unauthenticated (no --key-file): whoever sees its traffic can forge states and inputs; give both ends the same key file (threat model: runtime/src/udp.rs)"
        );
        return Ok(None);
    };
    let key =
        crate::udp::LinkKey::from_file(path).map_err(|e| anyhow::anyhow!("--key-file {e}"))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        if let Ok(meta) = std::fs::metadata(path)
            && meta.permissions().mode() & 0o077 != 0
        {
            eprintln!(
                "warning: --key-file {}: readable by other users (mode {:o}); `chmod 600` it",
                path.display(),
                meta.permissions().mode() & 0o777
            );
        }
    }
    Ok(Some(key))
}

/// A library settings error in the words of the command line (its flags).
pub fn flag_error(e: SettingsError) -> anyhow::Error {
    let flag = |field: &str| match field {
        "m" | "delay" => "--delay-steps".to_owned(),
        "eta" => "--eta".to_owned(),
        f => format!("--{}", f.replace('_', "-")),
    };
    match e {
        SettingsError::HorizonBelowBudget { horizon, m } => anyhow::anyhow!(
            "--horizon {horizon} is shorter than --delay-steps {m}: the plan must cover the samples it is applied for"
        ),
        SettingsError::Invalid {
            field,
            value,
            requirement,
        } => anyhow::anyhow!("{} {value} {requirement}", flag(field)),
        e => anyhow::Error::from(e),
    }
}

impl DisturbanceArgs {
    /// The plant settings of model `M` ([`PlantSettings::for_model`]), η checked.
    pub fn plant<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        &self,
    ) -> Result<PlantSettings> {
        let eta = self.eta.unwrap_or(M::DISTURBANCE_BOUND);
        let s =
            PlantSettings::for_model::<M, NX, NU, NPOS>(self.disturbance.into(), eta, self.seed);
        s.validate().map_err(flag_error)?;
        Ok(s)
    }
}

/// What `simulate`, `run` and `campaign` share: the checked task and the settings of
/// every controller, each validated by the library.
#[derive(Clone)]
pub struct Prepared<const NX: usize, const NU: usize, const NPOS: usize> {
    /// The task.
    pub task: Task<NX, NU, NPOS>,
    /// Run length \[s\].
    pub duration: f64,
    /// The plant's disturbance bound η.
    pub eta: f64,
    /// The simulated plant.
    pub plant: PlantSettings,
    /// Every controller kind's settings (the smooth controller's tube for the model's
    /// declared η).
    pub controllers: ControllerSettings,
    /// The goals of `--goal-at`, each checked.
    pub schedule: TaskSchedule<NX, NU, NPOS>,
}

impl<const NX: usize, const NU: usize, const NPOS: usize> Prepared<NX, NU, NPOS> {
    /// The computation budget m.
    pub fn m(&self) -> usize {
        self.controllers.smooth.m
    }

    /// The horizon N.
    pub fn horizon(&self) -> usize {
        self.controllers.smooth.horizon
    }

    /// The controller of `kind` for the task ([`AnyController::build`]).
    ///
    /// # Errors
    /// Its settings out of range, or a structure its layouts cannot hold.
    pub fn controller<M: DynamicsModel<NX, NU, NPOS>>(
        &self,
        kind: ControllerKind,
    ) -> Result<AnyController<M, NX, NU, NPOS>, crate::settings::SetupError> {
        AnyController::build(kind, self.task.clone(), &self.controllers)
    }
}

/// Checks the shared arguments against model `M` and builds every controller's settings.
pub fn prepare<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    c: &CommonArgs,
) -> Result<Prepared<NX, NU, NPOS>> {
    let mut smooth = SmoothSettings::for_model::<M, NX, NU, NPOS>();
    smooth.m = c.delay_steps;
    smooth.horizon = c.horizon.unwrap_or(M::N_HORIZON);
    if smooth.horizon > args::MAX_HORIZON {
        bail!(
            "--horizon {}: at most {} stages",
            smooth.horizon,
            args::MAX_HORIZON
        );
    }
    // The tube is designed for the model's declared bound; a plant disturbed beyond it
    // voids the guarantee (the run says so).
    smooth.linearise = c.linearise.into();
    smooth.validate().map_err(flag_error)?;
    let controllers = ControllerSettings::from_smooth(smooth);
    let plant = c.d.plant::<M, NX, NU, NPOS>()?;
    let mut task = task::<M, NX, NU, NPOS>(c)?;
    if let Some(start) = &c.start {
        let values: Vec<(&str, f64)> = start.0.iter().map(|(n, v)| (n.as_str(), *v)).collect();
        task = task.with_start_checked::<M>(&values).map_err(|e| {
            let text = e.to_string();
            anyhow::anyhow!("--start: {}", text.strip_prefix("start: ").unwrap_or(&text))
        })?;
    }
    if let Some(p) = &c.param {
        let values: Vec<(&str, f64)> = p.0.iter().map(|(n, v)| (n.as_str(), *v)).collect();
        let s = ParamSchedule::held::<M, NX, NU, NPOS>(&values).map_err(|e| {
            let text = e.to_string();
            anyhow::anyhow!(
                "--param: {}",
                text.strip_prefix("parameters: ").unwrap_or(&text)
            )
        })?;
        task = task.with_parameters(s);
    }
    if let Some(path) = &c.parameters {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("--parameters {}: cannot read it", path.display()))?;
        let s = ParamSchedule::from_csv::<M, NX, NU, NPOS>(&text).map_err(|e| {
            let text = e.to_string();
            anyhow::anyhow!(
                "--parameters {}: {}",
                path.display(),
                text.strip_prefix("parameters: ").unwrap_or(&text)
            )
        })?;
        task = task.with_parameters(s);
    }
    // A hard constraint the start violates makes every plan infeasible from the first
    // sample: refused before the run, naming it.
    smooth_mpc_control::constraints::check_start::<M, NX, NU, NPOS>(&task)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    for w in task.warnings() {
        eprintln!("warning: {w}");
    }
    let duration = c.duration.unwrap_or(task.default_duration());
    if !duration.is_finite() || duration <= 0.0 {
        bail!("--duration {duration} must be a positive number of seconds");
    }
    if duration / M::SAMPLE_PERIOD > args::MAX_SAMPLES as f64 {
        bail!(
            "--duration {duration}: {:.3e} samples of {} s, more than the {} one run may have",
            duration / M::SAMPLE_PERIOD,
            M::SAMPLE_PERIOD,
            args::MAX_SAMPLES
        );
    }
    let mut schedule = TaskSchedule::new();
    for at in &c.goal_at {
        let goal: Vec<(&str, f64)> = at.goal.0.iter().map(|(n, v)| (n.as_str(), *v)).collect();
        if at.t >= duration {
            bail!("--goal-at {}: after the run's end ({duration} s)", at.t);
        }
        schedule
            .push_goal::<M>(at.t, &goal, &task)
            .map_err(|e| anyhow::anyhow!(task_flag_error(&format!("--goal-at {}", at.t), &e)))?;
    }
    Ok(Prepared {
        task,
        duration,
        schedule,
        eta: plant.eta,
        plant,
        controllers,
    })
}

/// A refused task as `--FLAG` says it ("--target [2, 9] is not reachable…", "--task: …");
/// for `--goal` and `--goal-at T`, "--goal: model `m` has no state…" (the error's own
/// `goal: ` dropped). The Python package's setters raise the same text.
pub fn task_flag_error(flag: &str, e: &crate::task::TaskError) -> String {
    let text = e.to_string();
    let name = flag.trim_start_matches('-');
    if flag == "--goal" || flag.starts_with("--goal-at ") {
        format!("{flag}: {}", text.strip_prefix("goal: ").unwrap_or(&text))
    } else if text.starts_with(name) {
        format!("--{text}")
    } else {
        format!("{flag}: {text}")
    }
}

/// `--target` with `given` coordinates where model `M`'s endpoint has NPOS.
pub fn target_length_error<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    given: &[f64],
) -> String {
    format!(
        "--target {given:?}: expected {NPOS} finite comma-separated numbers for model `{}` (its endpoint is {NPOS}-D)",
        M::NAME
    )
}

/// The task of `--task`, `--target`, `--goal` or `--reference`, checked against model `M`.
pub fn task<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    c: &CommonArgs,
) -> Result<Task<NX, NU, NPOS>> {
    fn flag(flag: &'static str) -> impl Fn(crate::task::TaskError) -> anyhow::Error {
        move |e| anyhow::anyhow!(task_flag_error(flag, &e))
    }
    if let Some(g) = &c.goal {
        let goal: Vec<(&str, f64)> = g.0.iter().map(|(n, v)| (n.as_str(), *v)).collect();
        return Task::goal_checked::<M>(&goal).map_err(flag("--goal"));
    }
    if let Some(text) = &c.reference_text {
        return Task::reference_checked::<M>(text).map_err(|e| anyhow::anyhow!("reference: {e}"));
    }
    if let Some(path) = &c.reference {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("--reference {}: {e}", path.display()))?;
        return Task::reference_checked::<M>(&text)
            .map_err(|e| anyhow::anyhow!("--reference {}: {e}", path.display()));
    }
    match c.task.as_deref().unwrap_or("reach") {
        "track" => {
            if c.target.is_some() {
                bail!("--target is the reach task's; --task track follows Eq. 45's path");
            }
            Task::track_checked::<M>().map_err(flag("--task"))
        }
        "reach" => {
            let target: SVector<f64, NPOS> = match &c.target {
                Some(t) if t.0.len() == NPOS => SVector::from_fn(|i, _| t.0[i]),
                Some(t) => bail!(target_length_error::<M, NX, NU, NPOS>(&t.0)),
                None if M::NAME == "three_link_planar" => SVector::from_fn(|i, _| [2.0, 6.0][i]),
                None => bail!(
                    "--task reach on model `{}` needs --target ({NPOS} numbers), or give --goal NAME=VALUE",
                    M::NAME
                ),
            };
            Task::reach_checked::<M>(target).map_err(flag("--target"))
        }
        other => {
            if c.target.is_some() {
                bail!("--target is the reach task's; --task {other} brings its own goal");
            }
            Task::named::<M>(other).map_err(|e| anyhow::anyhow!("--task {other}: {e}"))
        }
    }
}

/// A run whose failed solves exceed this share of its solves ends with a non-zero exit
/// (after its files are written), unless `--allow-failures`.
pub const MAX_FAILED_SHARE: f64 = 0.05;

/// One warning line per failure kind of the run; an error when the share of failed solves
/// (injected ones left out) exceeds [`MAX_FAILED_SHARE`] and `allow` is not set.
///
/// # Errors
/// Too many failed solves.
pub fn check_failures(s: &crate::sim::Summary, allow: bool) -> Result<()> {
    let label = format!("{} {} {}", s.model, s.task, s.controller);
    check_failure_counts(&label, s.solves, &s.failures, allow)
}

/// [`check_failures`] for `solves` solves with `failures` (a run, or a campaign's runs of
/// one controller), `label` naming them.
///
/// # Errors
/// Too many failed solves.
pub fn check_failure_counts(
    label: &str,
    solves: usize,
    failures: &[crate::sim::FailureCount],
    allow: bool,
) -> Result<()> {
    for f in failures {
        eprintln!(
            "warning: {label}: {} solve(s) failed with {}, the first at sample {}; the documented fallback was applied",
            f.count, f.kind, f.first_sample
        );
    }
    // Injected failures are the user's experiment, not the solver's: warned, not limited.
    let failed: usize = failures
        .iter()
        .filter(|f| !f.injected)
        .map(|f| f.count)
        .sum();
    let share = failed as f64 / solves.max(1) as f64;
    if failed > 0 && share > MAX_FAILED_SHARE && !allow {
        bail!(
            "{label}: {failed} of {solves} solves failed ({:.1} %, more than the {:.0} % allowed); the files are written; pass --allow-failures to accept it",
            100.0 * share,
            100.0 * MAX_FAILED_SHARE
        );
    }
    Ok(())
}

/// Warns on stderr when the smooth controller's robust guarantee is void for the run: the
/// plant's η above the declared one, or a tube that does not fit / Theorem 1 failing.
pub fn warn_guarantee<M, const NX: usize, const NU: usize, const NPOS: usize>(
    s: &SmoothController<M, NX, NU, NPOS>,
    plant_eta: f64,
) where
    M: DynamicsModel<NX, NU, NPOS>,
{
    use crate::controller::Controller as _;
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
            t.void_reason().unwrap_or_else(|| format!(
                "a tightening was capped during the run (at {MAX_TIGHTENING} of a range, or short of the start or the reference)"
            )),
            M::NAME
        );
    }
}

/// Warns on stderr when a smooth run whose design guarantee held had to cap a tightening
/// (`tightening_capped`): its plans were not robust there, so the guarantee is void.
pub fn warn_capped(model: &str, summary: &crate::sim::Summary) {
    if let Some(g) = &summary.guarantee
        && g.tightening_capped
    {
        eprintln!(
            "warning: {model} smooth: the robust guarantee is VOID for this run: a tube tightening had to be capped during it (at {MAX_TIGHTENING} of a bound's half-range, or short of the start, the reference or the shifted plan), so OCP 2 was not robust there; summary.json records `tightening_capped` (see `smpc check --model {model}`)"
        );
    }
}

/// One simulated run of `controller` for the prepared task, faults included; the smooth
/// controller's guarantee says when the plant's η exceeds the declared one. With `log`,
/// each sample's plan and predicted set are logged too (for `--mcap`).
pub fn run_controller<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    controller: ControllerArg,
    c: &CommonArgs,
    p: &Prepared<NX, NU, NPOS>,
    plant: &mut Plant<M, NX, NU, NPOS>,
    warn: bool,
    log: bool,
) -> Result<Run<NX, NU, NPOS>> {
    let (duration, seed) = (p.duration, c.d.seed);
    let faults = c.faults.faults()?;
    let log = log.then_some(p.horizon());
    let mut ctrl = p.controller::<M>(controller.kind())?;
    let smooth = ctrl.as_smooth();
    if warn && let Some(s) = smooth {
        warn_guarantee(s, p.eta);
    }
    let held = smooth
        .and_then(crate::controller::Controller::guarantee)
        .is_some_and(|g| g.holds && p.eta <= g.eta);
    let mut run = simulate_retargeted(
        &mut ctrl,
        plant,
        &p.task,
        duration,
        seed,
        &faults,
        log,
        &mut p.schedule.clone(),
    )?;
    if warn && held {
        warn_capped(M::NAME, &run.summary);
    }
    if let Some(g) = run.summary.guarantee.as_mut()
        && p.eta > g.eta
    {
        g.disturbance_exceeds_design = true;
        g.holds = false;
    }
    Ok(run)
}

/// The simulated plant of model `M` at the task's initial state.
pub fn sim_plant<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    p: &Prepared<NX, NU, NPOS>,
) -> Plant<M, NX, NU, NPOS> {
    Plant::new(p.task.initial_state(), p.plant)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::FailureCount;

    fn kind(kind: &str, count: usize, injected: bool) -> FailureCount {
        FailureCount {
            kind: kind.to_owned(),
            count,
            first_sample: 3,
            injected,
        }
    }

    #[test]
    fn more_failed_solves_than_the_share_is_an_error_unless_allowed() {
        let few = [kind("OCP 1 QpFailed(Infeasible)", 1, false)];
        assert!(check_failure_counts("m t c", 20, &few, false).is_ok());
        let many = [
            kind("OCP 1 QpFailed(Infeasible)", 1, false),
            kind("OCP 1 LineSearchFailed", 1, false),
        ];
        let e = check_failure_counts("m t c", 20, &many, false).unwrap_err();
        assert_eq!(
            e.to_string(),
            "m t c: 2 of 20 solves failed (10.0 %, more than the 5 % allowed); the files are written; pass --allow-failures to accept it"
        );
        assert!(check_failure_counts("m t c", 20, &many, true).is_ok());
        // Injected failures are warned about, not limited.
        let injected = [kind("injected failure", 5, true)];
        assert!(check_failure_counts("m t c", 20, &injected, false).is_ok());
    }
}
