//! Closed loops on robots of other shapes than the paper's arm, each on its own goal with
//! no disturbance: an unstable underactuated one (cart-pole, upright from 0.2 rad), a
//! nonholonomic one (unicycle, a pose 2.2 m away) and a second-order one with gravity
//! (planar quadrotor, a position 1.4 m away, hovering on its thrust).
//!
//! Asserted: ideal and smooth keep every bound, no solve fails, both settle within 1e-2 of
//! the goal (the goal's units), and smooth's cost is within 5 % of ideal's. The
//! time-triggered controller is run and reported: on the unstable plants its m-sample-old
//! answers lose the plant (its failures are counted, not hidden).

use nalgebra::SVector;
use smooth_mpc_control::prelude::*;
use smooth_mpc_control::sim::{Summary, simulate};
use smooth_mpc_control::task::TaskError;
use smooth_mpc_generated::cart_pole::Model as CartPole;
use smooth_mpc_generated::planar_quadrotor::Model as Quadrotor;
use smooth_mpc_generated::torque_arm::Model as TorqueArm;
use smooth_mpc_generated::unicycle::Model as Unicycle;

/// (ideal, time-triggered, smooth) summaries of model `M` on `goal` over `seconds`.
fn three<M, const NX: usize, const NU: usize, const NPOS: usize>(
    goal: &[(&str, f64)],
    seconds: f64,
) -> [Summary; 3]
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let task = Task::<NX, NU, NPOS>::goal_checked::<M>(goal).expect("the goal is an equilibrium");
    let mut ideal = IdealController::<M, NX, NU, NPOS>::for_model(
        task.clone(),
        IdealSettings::for_model::<M, NX, NU, NPOS>(),
    )
    .expect("ideal");
    let mut tt = TimeTriggeredController::<M, NX, NU, NPOS>::for_model(
        task.clone(),
        TimeTriggeredSettings::for_model::<M, NX, NU, NPOS>(),
    )
    .expect("time-triggered");
    let mut smooth = SmoothController::<M, NX, NU, NPOS>::for_model(
        task.clone(),
        SmoothSettings::for_model::<M, NX, NU, NPOS>(),
    )
    .expect("smooth");
    [
        run::<M, _, NX, NU, NPOS>(&mut ideal, &task, seconds),
        run::<M, _, NX, NU, NPOS>(&mut tt, &task, seconds),
        run::<M, _, NX, NU, NPOS>(&mut smooth, &task, seconds),
    ]
}

/// One smooth run of `task` from its initial state with the plant disturbed by
/// `d` at the model's declared η (seed `seed`): its summary and the design's r_m.
fn disturbed<M, const NX: usize, const NU: usize, const NPOS: usize>(
    task: &Task<NX, NU, NPOS>,
    d: Disturbance,
    seed: u64,
) -> (Summary, f64)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let mut c = SmoothController::<M, NX, NU, NPOS>::for_model(
        task.clone(),
        SmoothSettings::for_model::<M, NX, NU, NPOS>(),
    )
    .expect("smooth");
    let r_m = c.tube().r_m;
    let mut plant = Plant::<M, NX, NU, NPOS>::new(
        task.initial_state(),
        PlantSettings::for_model::<M, NX, NU, NPOS>(d, M::DISTURBANCE_BOUND, seed),
    );
    let s = simulate(&mut c, &mut plant, task, task.default_duration(), seed)
        .expect("finite")
        .summary;
    (s, r_m)
}

/// The summary of `c` on `task` for `seconds` from the model's initial state.
fn run<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    c: &mut C,
    task: &Task<NX, NU, NPOS>,
    seconds: f64,
) -> Summary
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    let mut plant = Plant::<M, NX, NU, NPOS>::new(
        SVector::from(M::INITIAL_STATE),
        PlantSettings::for_model::<M, NX, NU, NPOS>(Disturbance::None, 0.0, 0),
    );
    simulate(c, &mut plant, task, seconds, 0)
        .map(|r| r.summary)
        .expect("the plant stays finite")
}

fn check(runs: &[Summary; 3], smooth_final: f64) {
    let [ideal, tt, smooth] = runs;
    for s in [ideal, tt, smooth] {
        eprintln!(
            "{} {}: J {:.4}, final error ({}) {:.2e}, violations x {:.1e} u {:.1e}, {} of {} solves failed",
            s.model,
            s.controller,
            s.total_cost,
            s.error_on,
            s.final_error,
            s.max_state_violation,
            s.max_input_violation,
            s.fallbacks,
            s.solves
        );
        // Failures are counted per kind, and add up.
        assert_eq!(
            s.fallbacks,
            s.failures.iter().map(|f| f.count).sum::<usize>(),
            "{}",
            s.controller
        );
    }
    for s in [ideal, smooth] {
        assert!(
            s.max_state_violation <= 1e-9,
            "{}: {}",
            s.controller,
            s.max_state_violation
        );
        assert!(
            s.max_input_violation <= 1e-9,
            "{}: {}",
            s.controller,
            s.max_input_violation
        );
        assert_eq!(s.fallbacks, 0, "{}: {:?}", s.controller, s.failures);
    }
    assert!(
        ideal.final_error <= 1e-2,
        "ideal final error {}",
        ideal.final_error
    );
    assert!(
        smooth.final_error <= smooth_final,
        "smooth final error {}",
        smooth.final_error
    );
    let ratio = smooth.total_cost / ideal.total_cost;
    assert!(ratio <= 1.05, "smooth / ideal J = {ratio}");
}

#[test]
fn each_model_ships_its_task() {
    let t = Task::<4, 1, 2>::named::<CartPole>("upright").expect("declared");
    assert_eq!((t.name(), t.default_duration()), ("upright", 4.0));
    let goal =
        Task::<4, 1, 2>::goal_checked::<CartPole>(&[("p", 0.0), ("theta", 0.0)]).expect("goal");
    assert_eq!(t.reference(0.0), goal.reference(0.0));
    let e = Task::<3, 2, 2>::named::<Unicycle>("dance").unwrap_err();
    assert_eq!(
        e.to_string(),
        "model `unicycle` has no task `dance` (tasks: reach, track, avoid, avoid_moving, park)"
    );
    assert!(Task::<6, 2, 2>::named::<Quadrotor>("fly_to").is_ok());
}

#[test]
fn a_goal_no_input_can_hold_is_refused() {
    // A pole tilted by 0.5 rad falls whatever force pushes the cart.
    let e = Task::<4, 1, 2>::goal_checked::<CartPole>(&[("theta", 0.5)]).unwrap_err();
    let text = e.to_string();
    assert!(
        text.starts_with("no input within the bounds holds model `cart_pole` at goal theta=0.5: the smallest |f(x, u)| found is"),
        "{text}"
    );
    assert!(
        matches!(e, TaskError::NoEquilibrium { residual, .. } if residual > 1.0),
        "{e:?}"
    );
    // A quadrotor tilted by 0.4 rad cannot hover either.
    let e = Task::<6, 2, 2>::goal_checked::<Quadrotor>(&[("theta", 0.4)]).unwrap_err();
    assert!(matches!(e, TaskError::NoEquilibrium { .. }), "{e}");
    // A target the torque arm cannot reach names the closest endpoint.
    let e = Task::<4, 2, 2>::reach_checked::<TorqueArm>(SVector::from([2.0, 0.0])).unwrap_err();
    assert!(
        e.to_string().starts_with("target [2.0, 0.0] is not reachable by model `torque_arm` within its bounds: the closest reachable endpoint is [1.0"),
        "{e}"
    );
}

#[test]
fn cart_pole_is_balanced_upright() {
    let runs = three::<CartPole, 4, 1, 2>(&[("p", 0.0), ("theta", 0.0)], 4.0);
    check(&runs, 1e-2);
}

#[test]
fn unicycle_parks_at_a_pose() {
    let runs = three::<Unicycle, 3, 2, 2>(&[("x", 2.0), ("y", 1.0), ("theta", 0.0)], 6.0);
    check(&runs, 1e-2);
}

#[test]
fn planar_quadrotor_flies_to_a_point_and_hovers() {
    let runs = three::<Quadrotor, 6, 2, 2>(&[("x", 1.0), ("z", 2.0)], 4.0);
    // The hover input is the equilibrium's: both rotors at mass g / 2.
    let task =
        Task::<6, 2, 2>::goal_checked::<Quadrotor>(&[("x", 1.0), ("z", 2.0)]).expect("hover");
    let u = task.reference(0.0).u;
    assert!(
        (u[0] - 0.5 * 9.81 / 2.0).abs() < 1e-9 && (u[1] - u[0]).abs() < 1e-9,
        "{u}"
    );
    check(&runs, 1e-2);
}

/// The predicted sets hold under the adversarial disturbance at the declared bound (a
/// constant push of norm η along one seeded direction, the Gronwall worst case): on the
/// quadrotor and the unicycle, whose closed-loop radius is not vacuous, for 10 seeds each.
#[test]
fn predicted_sets_contain_the_state_under_the_worst_case_disturbance() {
    fn worst<M, const NX: usize, const NU: usize, const NPOS: usize>(task: &str) -> (f64, f64)
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        let task = Task::<NX, NU, NPOS>::named::<M>(task).expect("declared");
        let (mut ratio, mut radius) = (0.0f64, 0.0f64);
        for seed in 0..10 {
            let (s, r_m) = disturbed::<M, NX, NU, NPOS>(&task, Disturbance::WorstCase, seed);
            radius = radius.max(r_m);
            assert_eq!(s.containment, 1.0, "{} seed {seed}", M::NAME);
            assert!(s.predictions > 0);
            ratio = ratio.max(s.worst_deviation_ratio);
        }
        eprintln!(
            "{}: worst |x - x_hat| / r_m = {ratio:.3} (design r_m {radius:.4})",
            M::NAME
        );
        (ratio, radius)
    }
    let (q, _) = worst::<Quadrotor, 6, 2, 2>("fly_to");
    let (u, _) = worst::<Unicycle, 3, 2, 2>("park");
    assert!(q <= 1.0 && u <= 1.0);
}

/// The torque-driven arm under gravity: its target's equilibrium input is the gravity
/// torque, which the ideal controller holds with the tip on the target. The smooth
/// controller keeps every bound with no failed solve, within 5 % of ideal's cost and
/// within 1e-2 m of the target after the task's 3 s. No certified tube fits (the box-wide
/// l1 = 650 1/s): it runs on the first-order tube at the goal, and says so.
#[test]
fn torque_arm_holds_its_tip_against_gravity() {
    let task = Task::<4, 2, 2>::named::<TorqueArm>("hold_tip").expect("declared");
    let r = task.reference(0.0);
    assert!(TorqueArm::f(&r.x, &r.u).norm() < 1e-8);
    // Gravity torque at the goal: the shoulder carries both links, the elbow one.
    assert!(r.u[0].abs() > 1.0 && r.u[1].abs() > 0.1, "{}", r.u);
    let mut ideal = IdealController::<TorqueArm, 4, 2, 2>::for_model(
        task.clone(),
        IdealSettings::for_model::<TorqueArm, 4, 2, 2>(),
    )
    .expect("ideal");
    let s = run::<TorqueArm, _, 4, 2, 2>(&mut ideal, &task, task.default_duration());
    eprintln!(
        "torque_arm ideal: J {:.4}, final error {:.2e}, {} failed",
        s.total_cost, s.final_error, s.fallbacks
    );
    assert!(s.final_error <= 1e-2, "{}", s.final_error);
    assert!(s.max_state_violation <= 1e-9 && s.max_input_violation <= 1e-9);
    assert_eq!(s.fallbacks, 0, "{:?}", s.failures);
    let ideal_cost = s.total_cost;
    let mut smooth = SmoothController::<TorqueArm, 4, 2, 2>::for_model(
        task.clone(),
        SmoothSettings::for_model::<TorqueArm, 4, 2, 2>(),
    )
    .expect("smooth");
    let s = run::<TorqueArm, _, 4, 2, 2>(&mut smooth, &task, task.default_duration());
    eprintln!(
        "torque_arm smooth: J {:.4}, final error {:.2e}, {} of {} solves failed {:?}, max violation x {:.2e}",
        s.total_cost, s.final_error, s.fallbacks, s.solves, s.failures, s.max_state_violation
    );
    assert_eq!(s.fallbacks, 0, "{:?}", s.failures);
    assert!(s.max_state_violation <= 1e-9 && s.max_input_violation <= 1e-9);
    assert!(
        s.total_cost <= 1.05 * ideal_cost,
        "{} vs {ideal_cost}",
        s.total_cost
    );
    assert!(s.final_error <= 1e-2, "{}", s.final_error);
    let g = smooth.guarantee().expect("a tube controller");
    assert_eq!(g.tube, "first-order");
    assert!(!g.holds);
    assert!(
        smooth
            .tube()
            .void_reason()
            .is_some_and(|r| r.contains("certified box-wide")),
        "{:?}",
        smooth.tube().void_reason()
    );
}

/// Issue 14's disturbed figure: on each of the four new robots, for its own task, 50 seeds
/// of the uniform disturbance at the model's declared η — the smooth controller keeps every
/// bound, no solve fails, the real state is inside every predicted set, and its r_m is
/// finite.
#[test]
fn smooth_keeps_every_bound_under_the_declared_uniform_disturbance() {
    fn seeds<M, const NX: usize, const NU: usize, const NPOS: usize>(task: &str)
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        let task = Task::<NX, NU, NPOS>::named::<M>(task).expect("declared");
        let (mut worst, mut ratio, mut r_m) = (0.0f64, 0.0f64, 0.0f64);
        for seed in 0..50 {
            let (s, radius) = disturbed::<M, NX, NU, NPOS>(&task, Disturbance::Uniform, seed);
            r_m = radius;
            assert_eq!(s.fallbacks, 0, "{} seed {seed}: {:?}", M::NAME, s.failures);
            assert_eq!(s.containment, 1.0, "{} seed {seed}", M::NAME);
            worst = worst.max(s.max_state_violation).max(s.max_input_violation);
            ratio = ratio.max(s.worst_deviation_ratio);
        }
        eprintln!(
            "{}: 50 uniform seeds, worst violation {worst:.2e}, worst |x - x_hat| / r_m {ratio:.3}, r_m {r_m:.4e}",
            M::NAME
        );
        assert!(worst <= 1e-9, "{}: violation {worst}", M::NAME);
        assert!(r_m.is_finite() && r_m > 0.0, "{}: r_m {r_m}", M::NAME);
    }
    seeds::<CartPole, 4, 1, 2>("upright");
    seeds::<CartPole, 4, 1, 2>("swing_up");
    seeds::<Unicycle, 3, 2, 2>("park");
    seeds::<Quadrotor, 6, 2, 2>("fly_to");
    seeds::<TorqueArm, 4, 2, 2>("hold_tip");
}

/// A task that is a reference table (`models/cart_pole/shuttle.csv`, named in model.yaml):
/// the cart 1 m along the track and back with the pole upright. Ideal and smooth follow it
/// with every bound kept and no failed solve, both end within 1e-2 of the table's end, and
/// smooth's cost is within 5 % of ideal's.
#[test]
fn cart_pole_follows_its_shuttle_reference() {
    let task = Task::<4, 1, 2>::named::<CartPole>("shuttle").expect("declared");
    assert!(!task.is_constant());
    assert_eq!(task.default_duration(), 9.0);
    // Linear between the table's rows: half way up the ramp at t = 2.25 s.
    assert!((task.reference(2.25).x[0] - 0.5).abs() < 1e-12);
    let mut ideal = IdealController::<CartPole, 4, 1, 2>::for_model(
        task.clone(),
        IdealSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("ideal");
    let mut smooth = SmoothController::<CartPole, 4, 1, 2>::for_model(
        task.clone(),
        SmoothSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("smooth");
    let runs = [
        run::<CartPole, _, 4, 1, 2>(&mut ideal, &task, task.default_duration()),
        run::<CartPole, _, 4, 1, 2>(&mut smooth, &task, task.default_duration()),
    ];
    for s in &runs {
        eprintln!(
            "cart_pole shuttle {}: J {:.4}, final error {:.2e}, rms {:.3}",
            s.controller, s.total_cost, s.final_error, s.rms_error
        );
        assert_eq!(s.fallbacks, 0, "{}: {:?}", s.controller, s.failures);
        assert!(s.max_state_violation <= 1e-9 && s.max_input_violation <= 1e-9);
        assert!(s.final_error <= 1e-2, "{}: {}", s.controller, s.final_error);
    }
    let ratio = runs[1].total_cost / runs[0].total_cost;
    assert!(ratio <= 1.05, "smooth / ideal J = {ratio}");
}

/// The cart-pole's swing-up (`swing_up`: from hanging, 0.14 rad off the symmetric saddle,
/// to upright over the centre in 8 s): ideal and smooth keep every bound, no solve fails,
/// both end within 1e-2 of upright, and smooth's cost is within 5 % of ideal's (0.25 %
/// here; with the angle bounded at ±π, hanging sat on the bound and smooth was 11.9 %
/// above ideal, its plans cut in half).
#[test]
fn cart_pole_swings_up_from_hanging() {
    let task = Task::<4, 1, 2>::named::<CartPole>("swing_up").expect("declared");
    assert_eq!(task.initial_state()[1], 3.0);
    let run_from = |c: &mut dyn FnMut(&mut Plant<CartPole, 4, 1, 2>) -> Summary| {
        let mut plant = Plant::<CartPole, 4, 1, 2>::new(
            task.initial_state(),
            PlantSettings::for_model::<CartPole, 4, 1, 2>(Disturbance::None, 0.0, 0),
        );
        c(&mut plant)
    };
    let mut ideal = IdealController::<CartPole, 4, 1, 2>::for_model(
        task.clone(),
        IdealSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("ideal");
    let mut smooth = SmoothController::<CartPole, 4, 1, 2>::for_model(
        task.clone(),
        SmoothSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("smooth");
    let d = task.default_duration();
    let runs = [
        run_from(&mut |p| {
            simulate(&mut ideal, p, &task, d, 0)
                .expect("finite")
                .summary
        }),
        run_from(&mut |p| {
            simulate(&mut smooth, p, &task, d, 0)
                .expect("finite")
                .summary
        }),
    ];
    for s in &runs {
        eprintln!(
            "cart_pole swing_up {}: J {:.4}, final error {:.2e}",
            s.controller, s.total_cost, s.final_error
        );
        assert_eq!(s.fallbacks, 0, "{}: {:?}", s.controller, s.failures);
        assert!(s.max_state_violation <= 1e-9 && s.max_input_violation <= 1e-9);
        assert!(s.final_error <= 1e-2, "{}: {}", s.controller, s.final_error);
    }
    let ratio = runs[1].total_cost / runs[0].total_cost;
    assert!(ratio <= 1.05, "smooth / ideal J = {ratio}");
}

/// The ideal controller's undisturbed closed loop on a named task (from its start), its
/// Lagrangian Hessian from the RK4 map in `hessian_substeps`.
fn ideal_with_hessian_substeps<M, const NX: usize, const NU: usize, const NPOS: usize>(
    name: &str,
    hessian_substeps: usize,
) -> Summary
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let task = Task::<NX, NU, NPOS>::named::<M>(name).expect("the model's task");
    let mut settings = IdealSettings::for_model::<M, NX, NU, NPOS>();
    settings.ocp1.hessian_substeps = hessian_substeps;
    let mut ideal =
        IdealController::<M, NX, NU, NPOS>::for_model(task.clone(), settings).expect("ideal");
    let mut plant = Plant::<M, NX, NU, NPOS>::new(
        task.initial_state(),
        PlantSettings::for_model::<M, NX, NU, NPOS>(Disturbance::None, 0.0, 0),
    );
    simulate(&mut ideal, &mut plant, &task, task.default_duration(), 0)
        .map(|r| r.summary)
        .expect("the plant stays finite")
}

/// The Hessian shapes the SQP's steps, not the KKT point they converge to: its
/// one-sub-step approximation (the default) ends the closed loop with the full step's J.
#[test]
fn the_one_sub_step_hessian_reaches_the_full_steps_plans() {
    let full = smooth_mpc_control::dynamics::RK4_SUBSTEPS;
    fn both<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
        name: &str,
    ) -> (String, Summary, Summary) {
        (
            format!("{} {name}", M::NAME),
            ideal_with_hessian_substeps::<M, NX, NU, NPOS>(name, 1),
            ideal_with_hessian_substeps::<M, NX, NU, NPOS>(
                name,
                smooth_mpc_control::dynamics::RK4_SUBSTEPS,
            ),
        )
    }
    for (name, coarse, exact) in [
        both::<CartPole, 4, 1, 2>("swing_up"),
        both::<Unicycle, 3, 2, 2>("park"),
        both::<TorqueArm, 4, 2, 2>("hold_tip"),
        both::<Quadrotor, 6, 2, 2>("fly_to"),
    ] {
        let rel = (coarse.total_cost / exact.total_cost - 1.0).abs();
        eprintln!(
            "{name}: J {} (1 sub-step) vs {} ({full}), {rel:.1e} relative",
            coarse.total_cost, exact.total_cost
        );
        assert_eq!(
            (coarse.failed_solves, exact.failed_solves),
            (0, 0),
            "{name}"
        );
        assert!(rel <= 1e-6, "{name}: {rel:e}");
    }
}
