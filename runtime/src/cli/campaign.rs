//! `smpc campaign` and `smpc campaign-merge`: many seeded runs per controller in parallel,
//! sharded by seed ranges, merged into the same files as an unsharded campaign.

use crate::campaign::{self, Aggregate, CampaignRow, CampaignSpec};
use crate::controller::ControllerKind;
use crate::model::DynamicsModel;
use crate::sim::FailureCount;
use anyhow::{Context, Result, bail};

use super::args::{CommonArgs, ControllerArg, Shard};
use super::{prepare, run_controller, sim_plant, warn_guarantee};

/// Arguments of `smpc campaign`.
#[derive(clap::Args, Debug, Clone)]
pub struct CampaignArgs {
    /// The arguments every simulated run takes.
    #[command(flatten)]
    pub c: CommonArgs,
    /// Controllers, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "ideal,time-triggered,smooth,rti"
    )]
    pub controllers: Vec<ControllerArg>,
    /// Runs per controller (seeds --seed .. --seed + runs).
    #[arg(long)]
    pub runs: u64,
    /// Worker threads [default: all cores].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only the i-th of n disjoint seed ranges, `i/n` (1-based).
    #[arg(long)]
    pub shard: Option<Shard>,
    /// Continue a killed campaign of the same settings from its journal
    /// (`<out>.partial/journal.jsonl`): the runs it finished are not run again, and the
    /// result is byte-identical to an uninterrupted campaign's.
    #[arg(long)]
    pub resume: bool,
    /// Where the runs go: this machine's threads, or shards run as Ray tasks by `python -m
    /// smooth_mpc.campaign` (the interpreter `$SMPC_PYTHON`, else the project's `.venv`, else
    /// `python3`, with the package installed: `cargo xtask venv`), merged into the same files.
    #[arg(long, value_enum, default_value_t = Backend::Local)]
    pub backend: Backend,
    /// The Ray cluster's address for `--backend ray` [default: a local Ray instance].
    #[arg(long)]
    pub address: Option<String>,
}

/// `--backend`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// This machine's worker threads (`--jobs`).
    Local,
    /// Shards as Ray tasks, on a local instance or the cluster at `--address`.
    Ray,
}

/// What `--goal`, `--start` and `--reference` (its contents' FNV-1a hash) asked for, for the
/// campaign's spec.
fn task_args(c: &CommonArgs) -> Result<String> {
    let mut parts = Vec::new();
    if let Some(g) = &c.goal {
        parts.push(format!("goal {:?}", g.0));
    }
    if let Some(g) = &c.start {
        parts.push(format!("start {:?}", g.0));
    }
    if let Some(p) = &c.param {
        parts.push(format!("param {:?}", p.0));
    }
    if let Some(r) = &c.parameters {
        let bytes = std::fs::read(r).with_context(|| format!("--parameters {}", r.display()))?;
        parts.push(format!(
            "parameters {} fnv1a64 {}",
            r.display(),
            campaign::fnv1a64(&bytes)
        ));
    }
    // A resumed or merged campaign must have followed the same goals.
    for at in &c.goal_at {
        parts.push(format!("goal at {} s {:?}", at.t, at.goal.0));
    }
    if let Some(r) = &c.reference {
        let bytes = std::fs::read(r).with_context(|| format!("--reference {}", r.display()))?;
        parts.push(format!(
            "reference {} fnv1a64 {}",
            r.display(),
            campaign::fnv1a64(&bytes)
        ));
    }
    Ok(parts.join("; "))
}

/// What a campaign (or one shard of it) ran: its aggregate (`campaign.json`'s figures) and
/// how long it took.
#[derive(Debug)]
pub struct CampaignOutcome {
    /// The aggregate written to `campaign.json`.
    pub aggregate: Aggregate,
    /// Runs made by this execution.
    pub ran: usize,
    /// Runs in the result (those made plus those taken from the journal).
    pub total: usize,
    /// Wall time of the runs \[s\].
    pub wall_s: f64,
    /// Worker threads.
    pub threads: usize,
    /// More solves of a controller failed than `--allow-failures` lets pass: the error the
    /// command ends with, once the files are written and the table printed.
    pub too_many_failures: Option<anyhow::Error>,
}

fn campaign<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    a: &CampaignArgs,
) -> Result<CampaignOutcome> {
    use rayon::prelude::*;
    let p = prepare::<M, NX, NU, NPOS>(&a.c)?;
    let faults = a.c.faults.faults()?;
    if a.runs == 0 || a.runs > super::args::MAX_RUNS {
        bail!(
            "--runs {} must be between 1 and {}",
            a.runs,
            super::args::MAX_RUNS
        );
    }
    let shard = a.shard.unwrap_or(Shard { index: 1, count: 1 });
    if shard.count > a.runs {
        bail!(
            "--shard {}/{} with --runs {}: more shards than runs, so some would hold none",
            shard.index,
            shard.count,
            a.runs
        );
    }
    if a.c.d.seed.checked_add(a.runs - 1).is_none() {
        bail!(
            "--seed {} with --runs {}: the last seed would overflow a 64-bit integer",
            a.c.d.seed,
            a.runs
        );
    }
    let mut controllers: Vec<ControllerArg> = Vec::new();
    for c in &a.controllers {
        if !controllers.contains(c) {
            controllers.push(*c);
        }
    }
    let order: Vec<String> = controllers.iter().map(|c| c.name().to_owned()).collect();
    if controllers.contains(&ControllerArg::Smooth) {
        // Once for the campaign: what the tube says (the runs are quiet).
        if let Some(smooth) = p.controller::<M>(ControllerKind::Smooth)?.as_smooth() {
            warn_guarantee(smooth, p.eta);
        }
    }
    let spec = CampaignSpec {
        smpc_version: env!("CARGO_PKG_VERSION").to_owned(),
        model: M::NAME.to_owned(),
        task: p.task.name().to_owned(),
        task_args: task_args(&a.c)?,
        controllers: order.clone(),
        first_seed: a.c.d.seed,
        target: a.c.target.as_ref().map(|t| t.0.clone()),
        disturbance: format!("{:?}", a.c.d.disturbance).to_lowercase(),
        eta: p.eta,
        declared_eta: M::DISTURBANCE_BOUND,
        delay_steps: p.m(),
        horizon: p.horizon(),
        linearise: format!("{:?}", a.c.linearise).to_lowercase(),
        duration_s: p.duration,
        runs: a.runs,
        faults,
        shard: (shard.count > 1).then(|| format!("{}/{}", shard.index, shard.count)),
    };
    campaign::check_out(&a.c.out)?;
    let (journal, done) = campaign::Journal::open(&a.c.out, &spec, a.resume)?;
    if a.resume {
        eprintln!(
            "resuming: {} runs journalled in {}",
            done.len(),
            campaign::staging_dir(&a.c.out).display()
        );
    }
    let seeds = campaign::shard_seeds(a.c.d.seed, a.runs, shard.index, shard.count);
    let finished: std::collections::BTreeSet<(String, u64)> = done
        .iter()
        .map(|e| (e.row.controller.clone(), e.row.seed))
        .collect();
    let jobs: Vec<(ControllerArg, u64)> = controllers
        .iter()
        .flat_map(|&c| seeds.clone().map(move |s| (c, s)))
        .filter(|(c, s)| !finished.contains(&(c.name().to_owned(), *s)))
        .collect();
    let threads = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads > super::args::MAX_JOBS {
        bail!("--jobs {threads}: at most {}", super::args::MAX_JOBS);
    }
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
    type Done = (CampaignRow, (String, usize, Vec<FailureCount>));
    let results: Vec<Result<Done>> = pool.install(|| {
        jobs.par_iter()
            .map(|&(controller, seed)| {
                let mut c = a.c.clone();
                c.d.seed = seed;
                let mut p = p.clone();
                p.plant.seed = seed;
                let mut plant = sim_plant::<M, NX, NU, NPOS>(&p);
                let run =
                    run_controller::<M, NX, NU, NPOS>(controller, &c, &p, &mut plant, false, false)
                        .with_context(|| format!("{} seed {seed}", controller.name()))?;
                bar.inc(1);
                let s = &run.summary;
                let row = CampaignRow::new(s, run.rows.iter().map(|r| r.pos_err).collect());
                journal.append(&campaign::JournalEntry {
                    row: row.clone(),
                    solves: s.solves,
                    failures: s.failures.clone(),
                })?;
                Ok((row, (s.controller.clone(), s.solves, s.failures.clone())))
            })
            .collect()
    });
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let ran = results.len();
    let resumed = done.into_iter().map(|e| {
        let name = e.row.controller.clone();
        (e.row, (name, e.solves, e.failures))
    });
    let (mut rows, outcomes): (Vec<CampaignRow>, Vec<_>) = results
        .into_iter()
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .chain(resumed)
        .unzip();
    drop(journal);
    let env = campaign::envelope(&rows, &order);
    let agg = campaign::write(&a.c.out, &mut rows, &env, &order, spec, M::SAMPLE_PERIOD)?;
    // Failed solves per controller and kind over all runs: warned, and past the share an
    // error (after the files are written and the table printed).
    let mut too_many_failures = None;
    for c in &controllers {
        let (mut solves, mut total) = (0, Vec::<FailureCount>::new());
        for (name, n, failures) in &outcomes {
            if name == c.name() {
                solves += n;
                for f in failures {
                    match total.iter_mut().find(|g| g.kind == f.kind) {
                        Some(g) => g.count += f.count,
                        None => total.push(f.clone()),
                    }
                }
            }
        }
        let label = format!("{} {} {} (campaign)", M::NAME, p.task.name(), c.name());
        if let Err(e) = super::check_failure_counts(&label, solves, &total, a.c.allow_failures) {
            too_many_failures.get_or_insert(e);
        }
    }
    Ok(CampaignOutcome {
        aggregate: agg,
        ran,
        total: rows.len(),
        wall_s: wall,
        threads,
        too_many_failures,
    })
}

/// The campaign table (Markdown) on stdout.
fn print_campaign(agg: &Aggregate) {
    println!(
        "| controller | runs | J mean | J p50 | J p95 | J max | RMS err mean | RMS err p95 | runs with violation | max viol. x | containment | worst dev/r_m | slack uses | fallbacks | guarantee void |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let na = |c: &campaign::ControllerAggregate, v: String| {
        // Only the smooth controller predicts a set.
        if c.predictions > 0 {
            v
        } else {
            "n/a".to_owned()
        }
    };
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
            na(c, format!("{:.2} %", 100.0 * c.containment_rate)),
            na(c, format!("{:.3}", c.worst_deviation_ratio)),
            c.terminal_slack_uses,
            c.fallbacks,
            c.guarantee_void_runs
        );
    }
}

/// Runs the campaign (or the shard) of `args` and writes its files; prints nothing on
/// stdout (warnings go to stderr). Too many failed solves are in the outcome's
/// `too_many_failures`, for the caller to end with.
///
/// # Errors
/// Bad arguments, a failed run or an unwritable `--out`.
pub fn run_campaign(args: &CampaignArgs) -> Result<CampaignOutcome> {
    if args.backend == Backend::Ray {
        bail!("--backend ray is run by `smpc campaign` or `python -m smooth_mpc.campaign`");
    }
    if args.address.is_some() {
        bail!("--address is the Ray backend's: give --backend ray");
    }
    crate::model(&args.c.model)?;
    crate::models::dispatch_model!(args.c.model.as_str(), campaign, args)
        .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.c.model))?
}

/// `smpc campaign --backend ray`: this command's flags (from the process's arguments,
/// without `--backend` and `--address`) handed to `python -m smooth_mpc.campaign`.
fn on_ray(args: &CampaignArgs) -> Result<()> {
    let mut rest: Vec<std::ffi::OsString> = Vec::new();
    let mut raw = std::env::args_os()
        .skip(1)
        .skip_while(|a| a != "campaign")
        .skip(1);
    while let Some(a) = raw.next() {
        let text = a.to_string_lossy();
        if text == "--backend" || text == "--address" {
            raw.next();
        } else if !(text.starts_with("--backend=") || text.starts_with("--address=")) {
            rest.push(a);
        }
    }
    let python = super::python();
    let mut cmd = std::process::Command::new(&python);
    cmd.args(["-m", "smooth_mpc.campaign"]);
    if let Some(addr) = &args.address {
        cmd.arg(format!("--address={addr}"));
    }
    let status = cmd.args(&rest).status().with_context(|| {
        format!(
            "--backend ray: starting {} (set $SMPC_PYTHON to the venv's python with the smooth_mpc package: `cargo xtask venv`)",
            python.display()
        )
    })?;
    if !status.success() {
        bail!("--backend ray: `python -m smooth_mpc.campaign` failed ({status})");
    }
    Ok(())
}

/// `smpc campaign`: [`run_campaign`], then its table and a line of timing on stdout (or,
/// with `--backend ray`, the shards on Ray).
pub fn main(args: &CampaignArgs) -> Result<()> {
    if args.backend == Backend::Ray {
        return on_ray(args);
    }
    let o = run_campaign(args)?;
    print_campaign(&o.aggregate);
    if let Some(e) = o.too_many_failures {
        return Err(e);
    }
    println!(
        "{} runs in {:.1} s on {} threads ({:.1} runs/s){}; wrote {}/campaign.csv, campaign.json, envelope.csv and the plots",
        o.ran,
        o.wall_s,
        o.threads,
        o.ran as f64 / o.wall_s,
        if o.ran < o.total {
            format!(", {} from the journal", o.total - o.ran)
        } else {
            String::new()
        },
        args.c.out.display()
    );
    Ok(())
}

/// `smpc campaign-merge SHARDS… --out DIR`.
pub fn merge(shards: &[std::path::PathBuf], out: &std::path::Path) -> Result<()> {
    let dirs: Vec<&std::path::Path> = shards.iter().map(|p| p.as_path()).collect();
    let agg = campaign::merge(&dirs, out)?;
    print_campaign(&agg);
    println!("merged {} shards into {}", dirs.len(), out.display());
    Ok(())
}
