//! The smooth controller's control loop allocates nothing per sample, solves included (the
//! Riccati solver is preallocated; Clarabel, the backup, would allocate once inside each
//! warm `solve`, `qp_alloc.rs`), with the specialised `qp_layout!` type and with the
//! run-time `DynamicLayout` that `smpc` uses for any horizon; and since OCP 1's QPs are the
//! Riccati solver's too, neither does the ideal controller's (an SQP at every sample), on
//! the cart-pole.

use nalgebra::SVector;
use smooth_mpc_control::controller::Controller;
use smooth_mpc_control::controller::smooth::Smooth;
use smooth_mpc_control::plant::{Disturbance, Plant, PlantSettings};
use smooth_mpc_control::qp::{DynamicLayout, Ocp2Layout, Ocp2Structure};
use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};
use smooth_mpc_tests::CountingAllocator;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator::new();

use smooth_mpc_tests::arm::Ocp2Qp;

fn structure() -> Ocp2Structure {
    Ocp2Structure::standard((5, 3, 30), vec![2, 3, 4], vec![0, 1, 2])
}

/// The arm at its initial state under the uniform disturbance of η = 0.2 (seed 3).
fn disturbed_arm() -> Plant<Arm, 5, 3, 2> {
    Plant::<Arm, 5, 3, 2>::new(
        SVector::from(arm::INITIAL_STATE),
        PlantSettings {
            substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
            disturbance: Disturbance::Uniform,
            eta: 0.2,
            seed: 3,
        },
    )
}

/// (samples with a solve, allocations on them, allocations on the other samples, backup
/// solves).
fn count<L: Ocp2Layout<5, 3>, I: Ocp2Layout<5, 3>>(
    ocp2: L,
    ocp1: I,
) -> (usize, Vec<usize>, usize, usize) {
    let settings = smooth_mpc_tests::arm::smooth_settings();
    let task = smooth_mpc_tests::arm::track();
    let mut c = Smooth::<Arm, _, _, 5, 3, 2>::new(ocp2, ocp1, task, settings).expect("layouts");
    let mut plant = disturbed_arm();
    let dt = arm::SAMPLE_PERIOD;
    let (mut solves, mut on_solve, mut elsewhere) = (0, Vec::new(), 0);
    for k in 0..40 {
        let x = *plant.state();
        let before = GLOBAL.count_this_thread();
        let a = c.step(k, k as f64 * dt, &x);
        plant.step(&a.u, dt).expect("finite");
        let n = GLOBAL.count_this_thread() - before;
        // The first sample computes the first plan (OCP 1) and builds the solvers: set-up.
        if k < 5 {
            continue;
        }
        if a.solve_time.is_some() {
            solves += 1;
            on_solve.push(n);
        } else {
            elsewhere += n;
        }
    }
    let backups = c.planner().map_or(usize::MAX, |p| p.backup_solves());
    (solves, on_solve, elsewhere, backups)
}

#[test]
fn the_smooth_loop_allocates_nothing_per_sample() {
    for (name, (solves, on_solve, elsewhere, backups)) in [
        ("qp_layout!", count(Ocp2Qp::new(), Ocp2Qp::new())),
        (
            "DynamicLayout",
            count(
                DynamicLayout::<5, 3>::new(structure()).expect("layout"),
                DynamicLayout::<5, 3>::new(structure()).expect("layout"),
            ),
        ),
    ] {
        eprintln!(
            "{name}: {solves} solve samples, allocations there {on_solve:?}, elsewhere {elsewhere}, backup solves {backups}"
        );
        assert!(solves >= 8, "{name}: {solves}");
        assert_eq!(elsewhere, 0, "{name}: samples without a solve allocated");
        assert_eq!(backups, 0, "{name}: the Riccati solver needed Clarabel");
        assert!(
            on_solve.iter().all(|&n| n == 0),
            "{name}: a solve sample allocated: {on_solve:?}"
        );
    }
}

#[test]
fn the_ideal_loop_allocates_nothing_per_sample() {
    use smooth_mpc_control::controller::ideal::IdealController;
    use smooth_mpc_control::settings::IdealSettings;
    use smooth_mpc_control::task::Task;
    use smooth_mpc_generated::cart_pole::{self as cp, Model as CartPole};
    let task = Task::named::<CartPole>("upright").expect("the model's task");
    let mut c = IdealController::<CartPole, 4, 1, 2>::for_model(
        task,
        IdealSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("controller");
    let mut plant = Plant::<CartPole, 4, 1, 2>::new(
        SVector::from(cp::INITIAL_STATE),
        PlantSettings {
            substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
            disturbance: Disturbance::Uniform,
            eta: cp::DISTURBANCE_BOUND,
            seed: 3,
        },
    );
    let dt = cp::SAMPLE_PERIOD;
    let mut per_sample = Vec::new();
    for k in 0..40 {
        let x = *plant.state();
        let before = GLOBAL.count_this_thread();
        let a = c.step(k, k as f64 * dt, &x);
        plant.step(&a.u, dt).expect("finite");
        // The first sample makes the first plan cold and builds the solvers: set-up.
        if k > 0 {
            per_sample.push(GLOBAL.count_this_thread() - before);
        }
        assert!(a.failure.is_none(), "sample {k}: {:?}", a.failure);
    }
    eprintln!(
        "ideal cart-pole: allocations per sample {per_sample:?}, backups {}",
        c.backup_solves()
    );
    assert_eq!(c.backup_solves(), 0, "the Riccati solver needed Clarabel");
    assert!(per_sample.iter().all(|&n| n == 0), "{per_sample:?}");
}

/// Logging each sample's plan and predicted set for a recording (`--mcap`:
/// `Recorder::with_log`) allocates nothing per sample either: the rows, plans and predictions
/// go into room reserved for the run.
#[test]
fn logging_plans_for_a_recording_allocates_nothing_per_sample() {
    use smooth_mpc_control::record::Recorder;
    let settings = smooth_mpc_tests::arm::smooth_settings();
    let task = smooth_mpc_tests::arm::track();
    let mut c =
        Smooth::<Arm, _, _, 5, 3, 2>::new(Ocp2Qp::new(), Ocp2Qp::new(), task.clone(), settings)
            .expect("layouts");
    let mut plant = disturbed_arm();
    let (samples, horizon) = (40, settings.horizon);
    let mut rec = Recorder::<Arm, 5, 3, 2>::with_log(samples, horizon);
    let dt = arm::SAMPLE_PERIOD;
    let mut per_sample = Vec::with_capacity(samples);
    for k in 0..samples {
        let x = *plant.state();
        let a = c.step(k, k as f64 * dt, &x);
        let before = GLOBAL.count_this_thread();
        rec.record(k, k as f64 * dt, &x, Some(&a.u), Some(&a), &task);
        rec.log(c.plan_view(), c.prediction());
        per_sample.push(GLOBAL.count_this_thread() - before);
        plant.step(&a.u, dt).expect("finite");
    }
    assert!(
        per_sample.iter().all(|&n| n == 0),
        "allocations per sample: {per_sample:?}"
    );
    let run = rec.finish(&task, "smooth", 3, None);
    let log = run.log.expect("logged");
    assert_eq!(log.plans.len(), samples);
    for i in 0..samples {
        let (start, states) = log.plan(i).expect("a plan at every sample");
        assert!(
            start <= i && states.len() == horizon + 1,
            "sample {i}: start {start}, {} states",
            states.len()
        );
    }
    assert!(log.predictions.iter().flatten().count() > 0);
}
