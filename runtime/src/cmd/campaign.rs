//! `smpc campaign` and `smpc campaign-merge`: many seeded runs per controller in parallel,
//! sharded by seed ranges, merged into the same files as an unsharded campaign.

use anyhow::{Context, Result, bail};
use smooth_mpc_runtime::campaign::{self, Aggregate, CampaignRow, CampaignSpec};
use smooth_mpc_runtime::controller::smooth::SmoothController;
use smooth_mpc_runtime::model::DynamicsModel;
use smooth_mpc_runtime::sim::FailureCount;

use super::args::{CommonArgs, ControllerArg, Shard};
use super::{prepare, run_controller, sim_plant, warn_guarantee};

/// Arguments of `smpc campaign`.
#[derive(clap::Args, Debug, Clone)]
pub struct CampaignArgs {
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

fn campaign<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    a: &CampaignArgs,
) -> Result<()> {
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
        warn_guarantee(
            &SmoothController::<M, NX, NU, NPOS>::for_model(p.task.clone(), p.smooth)?,
            p.eta,
        );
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
                let run = run_controller::<M, NX, NU, NPOS>(controller, &c, &p, &mut plant, false)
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
    print_campaign(&agg);
    // Failed solves per controller and kind over all runs: warned, and past the share an
    // error (after the files are written).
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
        super::check_failure_counts(&label, solves, &total, a.c.allow_failures)?;
    }
    println!(
        "{ran} runs in {wall:.1} s on {threads} threads ({:.1} runs/s){}; wrote {}/campaign.csv, campaign.json, envelope.csv and the plots",
        ran as f64 / wall,
        if ran < rows.len() {
            format!(", {} from the journal", rows.len() - ran)
        } else {
            String::new()
        },
        a.c.out.display()
    );
    Ok(())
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

/// `smpc campaign`.
pub fn main(args: &CampaignArgs) -> Result<()> {
    smooth_mpc_runtime::model(&args.c.model)?;
    smooth_mpc_runtime::models::dispatch_model!(args.c.model.as_str(), campaign, args)
        .ok_or_else(|| anyhow::anyhow!("unknown model `{}`", args.c.model))?
}

/// `smpc campaign-merge SHARDS… --out DIR`.
pub fn merge(shards: &[std::path::PathBuf], out: &std::path::Path) -> Result<()> {
    let dirs: Vec<&std::path::Path> = shards.iter().map(|p| p.as_path()).collect();
    let agg = campaign::merge(&dirs, out)?;
    print_campaign(&agg);
    println!("merged {} shards into {}", dirs.len(), out.display());
    Ok(())
}
