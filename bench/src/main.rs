//! The Rust half of `cargo xtask bench-peers` (the xtask runs it; see `bench/README.md`).
//!
//! - `peers export DIR`: runs the smooth controller on the paper's reach task (no
//!   disturbance) and writes every OCP 2 it solves, in each formulation of [`FORMULATIONS`],
//!   and the cold OCP 1 of the initial state, to `DIR/problems.json`.
//! - `peers time DIR ROUND REPS [ONLY]`: solves each problem of `DIR/problems.json` REPS
//!   times with the project's solvers (only the one whose "solver problem" is ONLY, if given) and
//!   writes the times and objectives to `DIR/rust-ROUND.json`.
//! - `peers track DIR` / `peers reach DIR`: the paper's track (reach) task in closed loop
//!   (the controllers' total_cost and warm solve times, the reference, the OCP 1 data) to
//!   `DIR/track.json` (`DIR/reach.json`), for `bench/nmpc_track.py`.
//! - `peers memory`: the smooth controller's heap bytes after set-up and its first OCP 2,
//!   as JSON on stdout.
//! - `peers scaling DIR REPS`: OCP 2 solve time against the horizon, `DIR/scaling.json` and
//!   the log-log plot `DIR/scaling.png/.svg`.
//!
//! Times are of the solve call alone, after a value-only update of the warm solver object
//! (the update and the QP fill are benchmarked by `cargo bench --bench qp`).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, SupportedConeT};
use serde::{Deserialize, Serialize};
use smooth_mpc_runtime::controller::Controller;
use smooth_mpc_runtime::controller::ideal::IdealController;
use smooth_mpc_runtime::controller::smooth::{SmoothController, SmoothSettings};
use smooth_mpc_runtime::model::ModelOps;

use smooth_mpc_runtime::models::three_link_planar::{self as arm, Model as Arm};
use smooth_mpc_runtime::ocp::Ocp1Solver;
use smooth_mpc_runtime::plant::{Disturbance, PlantSettings};
use smooth_mpc_runtime::qp::{self, AssembledQp, Ocp2Data, Ocp2Structure, QpSolver, QpStatus};
use smooth_mpc_runtime::riccati::{GapMeasure, RiccatiSettings, RiccatiSolver};
use smooth_mpc_runtime::settings::IdealSettings;
use smooth_mpc_tests::{CountingAllocator, arm as fixtures};

mod scaling;
mod track;
use scaling::{median, scaling};
use track::track;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator::new();

/// OCP 2 formulations exported: name, what it is, and its structure.
const FORMULATIONS: [(&str, &str); 3] = [
    (
        "ocp2_all_bounds",
        "OCP 2 as written: every state bounded (the endpoint's workspace box too)",
    ),
    (
        "ocp2",
        "OCP 2 of the controller: no rows for the endpoint box (‖p‖ ≤ L1+L2+L3 < its bound)",
    ),
    (
        "ocp2_qp",
        "OCP 2 of the controller without the terminal cone: a pure QP (OSQP's class)",
    ),
];

fn structure(name: &str) -> Ocp2Structure {
    let all: Vec<usize> = (0..arm::NX).collect();
    let free = arm::POSITION_STATES.map(|p| p.to_vec()).unwrap_or_default();
    Ocp2Structure {
        nx: arm::NX,
        nu: arm::NU,
        n: arm::N_HORIZON,
        state_bounds: if name == "ocp2_all_bounds" {
            all
        } else {
            all.into_iter().filter(|i| !free.contains(i)).collect()
        },
        input_bounds: (0..arm::NU).collect(),
        terminal: name != "ocp2_qp",
        terminal_slack: name != "ocp2_qp",
        initial_cone: false,
        feedback: false,
        linear: Vec::new(),
        stage_costs: false,
    }
}

/// A sparse matrix in CSC form.
#[derive(Serialize, Deserialize)]
struct Csc {
    m: usize,
    n: usize,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    nzval: Vec<f64>,
}

impl Csc {
    fn of(c: &CscMatrix<f64>) -> Self {
        Csc {
            m: c.m,
            n: c.n,
            colptr: c.colptr.clone(),
            rowval: c.rowval.clone(),
            nzval: c.nzval.clone(),
        }
    }
    fn to_clarabel(&self) -> CscMatrix<f64> {
        CscMatrix::new(
            self.m,
            self.n,
            self.colptr.clone(),
            self.rowval.clone(),
            self.nzval.clone(),
        )
    }
}

/// One conic QP `min ½zᵀPz + qᵀz, Az + s = b, s ∈ K` (P upper triangle), cones in order.
#[derive(Serialize, Deserialize)]
struct Qp {
    p: Csc,
    q: Vec<f64>,
    a: Csc,
    b: Vec<f64>,
    /// `["zero", n]`, `["nonneg", n]`, `["soc", n]`.
    cones: Vec<(String, usize)>,
}

impl Qp {
    fn of(qp: &AssembledQp) -> Result<Self> {
        let cones = qp
            .cones
            .iter()
            .map(|c| match c {
                SupportedConeT::ZeroConeT(n) => Ok(("zero".to_owned(), *n)),
                SupportedConeT::NonnegativeConeT(n) => Ok(("nonneg".to_owned(), *n)),
                SupportedConeT::SecondOrderConeT(n) => Ok(("soc".to_owned(), *n)),
                other => bail!("cone {other:?} is not exported"),
            })
            .collect::<Result<_>>()?;
        Ok(Qp {
            p: Csc::of(&qp.p),
            q: qp.q.clone(),
            a: Csc::of(&qp.a),
            b: qp.b.clone(),
            cones,
        })
    }
    fn to_assembled(&self) -> Result<AssembledQp> {
        let cones = self
            .cones
            .iter()
            .map(|(k, n)| match k.as_str() {
                "zero" => Ok(SupportedConeT::ZeroConeT(*n)),
                "nonneg" => Ok(SupportedConeT::NonnegativeConeT(*n)),
                "soc" => Ok(SupportedConeT::SecondOrderConeT(*n)),
                other => bail!("unknown cone `{other}`"),
            })
            .collect::<Result<_>>()?;
        Ok(AssembledQp {
            p: self.p.to_clarabel(),
            a: self.a.to_clarabel(),
            q: self.q.clone(),
            b: self.b.clone(),
            cones,
        })
    }
}

/// OCP 1 (Eq. 9–10) of the paper's arm from its initial state, as data for an NLP solver:
/// multiple shooting with `substeps` RK4 steps per sample of the model in `model_py` (the
/// keys `bench/ocp1_casadi.py` reads).
#[derive(Serialize, Deserialize)]
struct Ocp1 {
    model_py: String,
    params: std::collections::BTreeMap<String, f64>,
    #[serde(rename = "N")]
    n: usize,
    dt: f64,
    substeps: usize,
    x0: Vec<f64>,
    x_ref: Vec<Vec<f64>>,
    q: Vec<f64>,
    r: Vec<f64>,
    #[serde(rename = "P")]
    terminal_p: Vec<Vec<f64>>,
    #[serde(rename = "L")]
    terminal_factor: Vec<Vec<f64>>,
    eps: f64,
    slack_weight: f64,
    state_bounds: Vec<usize>,
    x_min: Vec<Vec<f64>>,
    x_max: Vec<Vec<f64>>,
    u_min: Vec<Vec<f64>>,
    u_max: Vec<Vec<f64>>,
}

/// Everything the solvers are compared on.
#[derive(Serialize, Deserialize)]
struct Problems {
    /// Formulation name → what it is.
    formulations: Vec<(String, String)>,
    /// Formulation name → its instances (one per closed-loop OCP 2 solve).
    ocp2: Vec<(String, Vec<Qp>)>,
    ocp1: Ocp1,
}

/// One solver's results on one problem set in one round.
#[derive(Serialize, Deserialize)]
struct Timing {
    solver: String,
    problem: String,
    /// Solve times \[s\], REPS passes over the instances.
    times: Vec<f64>,
    /// Objective per instance (first pass).
    objectives: Vec<f64>,
    /// Iterations per instance (first pass).
    iterations: Vec<u32>,
    /// Instances not solved (first pass).
    failures: usize,
}

fn rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Vec<Vec<f64>> {
    (0..R)
        .map(|i| (0..C).map(|j| m[(i, j)]).collect())
        .collect()
}

fn vecs<const R: usize>(v: &[nalgebra::SVector<f64, R>]) -> Vec<Vec<f64>> {
    v.iter().map(|x| x.as_slice().to_vec()).collect()
}

/// The cold OCP 1 of the initial state, as the `ocp1_cold` criterion bench solves it.
fn ocp1_solver() -> Result<Ocp1Solver<Arm, fixtures::Ocp1Qp, 5, 3, 2>> {
    let mut s =
        Ocp1Solver::<Arm, _, 5, 3, 2>::new(fixtures::Ocp1Qp::new(), fixtures::ocp1_settings())?;
    Arm::base_data(&mut s.data);
    Arm::set_reference(&mut s.data, &fixtures::reach(), 0.0);
    s.data.x_hat = nalgebra::SVector::from(arm::INITIAL_STATE);
    Ok(s)
}

/// The OCP 2 data of every solve of a smooth reach run (deterministic: no disturbance).
fn reach_data() -> Result<Vec<Ocp2Data<5, 3>>> {
    let data = fixtures::ocp2_data(fixtures::reach());
    if data.is_empty() {
        bail!("the reach run solved no OCP 2");
    }
    Ok(data)
}

fn export(dir: &Path) -> Result<()> {
    let data = reach_data()?;
    let mut ocp2 = Vec::new();
    for (name, _) in FORMULATIONS {
        let s = structure(name);
        let qps = data
            .iter()
            .map(|d| {
                if name == "ocp2_all_bounds" {
                    // The endpoint rows with the model's own box, which the kinematics
                    // never leave (the controller drops them as proven inactive; the tube's
                    // tightening is for the rows it keeps).
                    let mut d = d.clone();
                    for k in 0..d.x_min.len() {
                        for i in arm::POSITION_STATES.into_iter().flatten() {
                            d.x_min[k][i] = arm::STATE_MIN[i];
                            d.x_max[k][i] = arm::STATE_MAX[i];
                        }
                    }
                    Qp::of(&qp::assemble(&s, &d)?)
                } else {
                    Qp::of(&qp::assemble(&s, d)?)
                }
            })
            .collect::<Result<Vec<_>>>()?;
        ocp2.push((name.to_owned(), qps));
    }
    let ocp1 = ocp1_problem(&ocp1_solver()?)?;
    let problems = Problems {
        formulations: FORMULATIONS
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect(),
        ocp2,
        ocp1,
    };
    std::fs::create_dir_all(dir)?;
    let path = dir.join("problems.json");
    std::fs::write(&path, serde_json::to_string(&problems)?)
        .with_context(|| format!("writing {}", path.display()))?;
    println!("{} OCP 2 instances per formulation", data.len());
    Ok(())
}

/// OCP 1 as the data `bench/ocp1_casadi.py` reads, from the solver's current data.
fn ocp1_problem(s: &Ocp1Solver<Arm, fixtures::Ocp1Qp, 5, 3, 2>) -> Result<Ocp1> {
    let d = &s.data;
    let model_py = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../models/three_link_planar/model.py")
        .canonicalize()?;
    let params = arm::Params::NOMINAL;
    let ocp1 = Ocp1 {
        model_py: model_py.display().to_string(),
        params: arm::PARAM_NAMES
            .iter()
            .map(|n| n.to_string())
            .zip([params.l1, params.l2, params.l3])
            .collect(),
        n: s.horizon(),
        dt: arm::SAMPLE_PERIOD,
        substeps: fixtures::ocp1_settings().substeps,
        x0: d.x_hat.as_slice().to_vec(),
        x_ref: vecs(&d.x_ref),
        q: d.q.as_slice().to_vec(),
        r: d.r.as_slice().to_vec(),
        terminal_p: rows(&d.terminal_p),
        terminal_factor: rows(&d.terminal_factor),
        eps: d.eps,
        slack_weight: d.slack_weight,
        state_bounds: fixtures::Ocp1Qp::structure().state_bounds,
        x_min: vecs(&d.x_min),
        x_max: vecs(&d.x_max),
        u_min: vecs(&d.u_min),
        u_max: vecs(&d.u_max),
    };
    Ok(ocp1)
}

/// The Rust solvers timed: name, formulation, Clarabel settings.
fn rust_solvers() -> Vec<(&'static str, &'static str, DefaultSettings<f64>)> {
    let no_equil = {
        let mut s = qp::default_settings();
        s.equilibrate_enable = false;
        s
    };
    let no_refine = {
        let mut s = no_equil.clone();
        s.iterative_refinement_enable = false;
        s
    };
    vec![
        (
            "clarabel-rs defaults",
            "ocp2_all_bounds",
            qp::default_settings(),
        ),
        ("clarabel-rs defaults", "ocp2", qp::default_settings()),
        ("clarabel-rs no equilibration", "ocp2", no_equil),
        (
            "clarabel-rs no equilibration, no refinement",
            "ocp2",
            no_refine,
        ),
        (
            "clarabel-rs tuned (the controller's)",
            "ocp2",
            qp::ocp2_settings(),
        ),
        ("clarabel-rs defaults", "ocp2_qp", qp::default_settings()),
        (
            "clarabel-rs tuned (the controller's)",
            "ocp2_qp",
            qp::ocp2_settings(),
        ),
    ]
}

fn time(dir: &Path, round: usize, reps: usize, only: Option<&str>) -> Result<()> {
    let path = dir.join("problems.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let problems: Problems =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let mut out = Vec::new();
    let wanted = |name: &str, problem: &str| only.is_none_or(|o| format!("{name} {problem}") == o);
    for (name, formulation, settings) in rust_solvers() {
        if !wanted(name, formulation) {
            continue;
        }
        let Some((_, qps)) = problems.ocp2.iter().find(|(f, _)| f == formulation) else {
            bail!("{} has no formulation `{formulation}`", path.display());
        };
        let qps = qps
            .iter()
            .map(Qp::to_assembled)
            .collect::<Result<Vec<_>>>()?;
        let mut solver = QpSolver::new(&qps[0], settings)?;
        let mut t = Timing {
            solver: name.to_owned(),
            problem: formulation.to_owned(),
            times: Vec::with_capacity(reps * qps.len()),
            objectives: Vec::new(),
            iterations: Vec::new(),
            failures: 0,
        };
        // One untimed pass first: Clarabel finishes its set-up in the first solve.
        for qp in &qps {
            solver.update(qp)?;
            solver.solve();
        }
        for rep in 0..reps {
            for qp in &qps {
                solver.update(qp)?;
                let start = Instant::now();
                let status = solver.solve();
                t.times.push(start.elapsed().as_secs_f64());
                if rep == 0 {
                    t.objectives.push(solver.objective());
                    t.iterations.push(solver.iterations());
                    t.failures += usize::from(status != QpStatus::Solved);
                }
            }
        }
        out.push(t);
    }
    // The Riccati solver works on the stage data, not the matrices: regenerate them and
    // check that they are the exported problems, bit for bit.
    let riccati_wanted = ["ocp2", "ocp2_qp"]
        .iter()
        .any(|f| wanted("smooth-mpc Riccati IPM", f));
    let data = if riccati_wanted {
        reach_data()?
    } else {
        Vec::new()
    };
    for (formulation, terminal) in [("ocp2", true), ("ocp2_qp", false)] {
        let name = "smooth-mpc Riccati IPM";
        if !wanted(name, formulation) {
            continue;
        }
        let Some((_, qps)) = problems.ocp2.iter().find(|(f, _)| f == formulation) else {
            bail!("{} has no formulation `{formulation}`", path.display());
        };
        if qps.len() != data.len() {
            bail!(
                "{} is not this build's reach run: export again",
                path.display()
            );
        }
        let s = structure(formulation);
        for (d, qp) in data.iter().zip(qps) {
            let again = qp::assemble(&s, d)?;
            if again.q != qp.q
                || again.b != qp.b
                || again.a.nzval != qp.a.nzval
                || again.p.nzval != qp.p.nzval
            {
                bail!(
                    "{} is not this build's reach run: export again",
                    path.display()
                );
            }
        }
        let qps = qps
            .iter()
            .map(Qp::to_assembled)
            .collect::<Result<Vec<_>>>()?;
        let mut solver = RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default())?;
        let mut t = Timing {
            solver: name.to_owned(),
            problem: formulation.to_owned(),
            times: Vec::with_capacity(reps * data.len()),
            objectives: Vec::new(),
            iterations: Vec::new(),
            failures: 0,
        };
        let mut z = Vec::with_capacity(qps[0].q.len());
        for d in &data {
            solver.solve(d);
        }
        for rep in 0..reps {
            for (d, qp) in data.iter().zip(&qps) {
                let start = Instant::now();
                let status = solver.solve(d);
                t.times.push(start.elapsed().as_secs_f64());
                if rep == 0 {
                    z.clear();
                    for k in 0..s.n {
                        z.extend(solver.states()[k].iter());
                        z.extend(solver.inputs()[k].iter());
                    }
                    z.extend(solver.states()[s.n].iter());
                    if terminal {
                        z.push(solver.slack());
                    }
                    t.objectives.push(qp.objective(&z));
                    t.iterations.push(solver.iterations());
                    t.failures += usize::from(!status.solved());
                }
            }
        }
        out.push(t);
    }
    // OCP 1 by SQP from the zero-input rollout, to convergence: its QPs by the Riccati
    // solver (the controllers'), and by Clarabel alone, side by side.
    for (name, clarabel) in [
        ("smooth-mpc SQP (Riccati QPs)", false),
        ("smooth-mpc SQP (Clarabel QPs)", true),
    ] {
        if !wanted(name, "ocp1") {
            continue;
        }
        let mut s = ocp1_solver()?;
        if clarabel {
            s.clarabel_only();
        }
        let mut t = Timing {
            solver: name.to_owned(),
            problem: "ocp1".to_owned(),
            times: Vec::new(),
            objectives: Vec::new(),
            iterations: Vec::new(),
            failures: 0,
        };
        for rep in 0..reps.div_ceil(10).max(2) {
            s.cold_start();
            let start = Instant::now();
            let report = s.solve();
            t.times.push(start.elapsed().as_secs_f64());
            if rep == 0 {
                t.objectives.push(report.cost);
                t.iterations.push(report.iterations as u32);
                t.failures +=
                    usize::from(report.status != smooth_mpc_runtime::ocp::Ocp1Status::Converged);
            }
        }
        out.push(t);
    }
    write_timings(dir, round, &out)
}

fn write_timings(dir: &Path, round: usize, out: &[Timing]) -> Result<()> {
    let path = dir.join(format!("rust-{round}.json"));
    std::fs::write(&path, serde_json::to_string(out)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Heap bytes the smooth controller holds after set-up and after its first OCP 2 (which
/// builds the Clarabel solver), and what one more closed-loop run allocates net.
fn memory() -> Result<()> {
    let before = GLOBAL.live_bytes();
    let mut c = fixtures::smooth(fixtures::reach());
    let setup = GLOBAL.live_bytes() - before;
    let mut plant = fixtures::plant(PlantSettings {
        substeps: smooth_mpc_runtime::dynamics::RK4_SUBSTEPS,
        ..PlantSettings::default()
    });
    let dt = arm::SAMPLE_PERIOD;
    let mut k = 0;
    while c.planner().is_none_or(|p| p.qp_solver().is_none()) && k < 100 {
        let x = *plant.state();
        let a = c.step(k, k as f64 * dt, &x);
        plant.step(&a.u, dt)?;
        k += 1;
    }
    // The plant keeps its state inline: what is live now is the controller's.
    let after_first = GLOBAL.live_bytes() - before;
    let json = serde_json::json!({
        "controller_after_setup_bytes": setup,
        "controller_after_first_ocp2_bytes": after_first,
        "controller_inline_bytes": std::mem::size_of_val(&c),
        "samples_to_first_ocp2": k,
    });
    println!("{json}");
    Ok(())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .as_slice()
    {
        ["export", dir] => export(Path::new(dir)),
        ["time", dir, round, reps, only @ ..] => time(
            Path::new(dir),
            round.parse().context("ROUND")?,
            reps.parse().context("REPS")?,
            only.first().copied(),
        ),
        ["memory"] => memory(),
        ["track", dir] => track(Path::new(dir), "track"),
        ["reach", dir] => track(Path::new(dir), "reach"),
        ["scaling", dir, reps] => scaling(Path::new(dir), reps.parse().context("REPS")?),
        _ => bail!(
            "usage: peers export DIR | peers time DIR ROUND REPS [ONLY] | peers memory | peers scaling DIR REPS | peers track DIR | peers reach DIR"
        ),
    }
}
