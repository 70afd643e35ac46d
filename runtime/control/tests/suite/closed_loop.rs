//! Closed loop on the paper's arm without disturbance: the ideal and time-triggered
//! controllers (OCP 1 by SQP) against the plant.

use nalgebra::SVector;
use smooth_mpc_control::controller::ideal::Ideal;
use smooth_mpc_control::controller::time_triggered::TimeTriggered;
use smooth_mpc_control::ocp::Ocp1Settings;
use smooth_mpc_control::plant::{Plant, PlantSettings};
use smooth_mpc_control::sim::simulate;
use smooth_mpc_control::task::Task;
use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};

smooth_mpc_generated::three_link_planar_qp_layout!(name = Ocp1Qp, horizon = 30);

fn settings() -> Ocp1Settings {
    Ocp1Settings {
        dt: arm::SAMPLE_PERIOD,
        substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
        ..Ocp1Settings::default()
    }
}

fn plant() -> Plant<Arm, 5, 3, 2> {
    Plant::new(
        SVector::from(arm::INITIAL_STATE),
        PlantSettings {
            substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
            ..PlantSettings::default()
        },
    )
}

#[test]
fn ideal_reaches_the_target_and_time_triggered_pays_for_its_delay() {
    let task = Task::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0)).expect("reachable");
    let mut ideal =
        Ideal::<Arm, _, 5, 3, 2>::new(Ocp1Qp::new(), task.clone(), settings()).expect("layout");
    let run = simulate(&mut ideal, &mut plant(), &task, 6.0, 0).expect("finite");
    let s = &run.summary;
    eprintln!("ideal: {s:?}");
    assert!(s.final_pos_err <= 1e-3, "final error {}", s.final_pos_err);
    assert_eq!(s.max_state_violation, 0.0);
    assert_eq!(s.max_input_violation, 0.0);
    assert_eq!(s.fallbacks, 0);

    let mut tt = TimeTriggered::<Arm, _, 5, 3, 2>::new(Ocp1Qp::new(), task.clone(), settings(), 4)
        .expect("layout");
    let run_tt = simulate(&mut tt, &mut plant(), &task, 6.0, 0).expect("finite");
    let t = &run_tt.summary;
    eprintln!("time-triggered: {t:?}");
    assert_eq!(t.max_state_violation, 0.0);
    assert_eq!(t.max_input_violation, 0.0);
    assert!(
        t.total_cost >= 1.2 * s.total_cost,
        "time-triggered J {} vs ideal {}",
        t.total_cost,
        s.total_cost
    );
}

smooth_mpc_generated::three_link_planar_qp_layout!(
    name = Ocp2Qp,
    horizon = 30,
    state_bounds = [2, 3, 4]
);

#[test]
fn smooth_reaches_without_violations_close_to_ideal_cost() {
    use smooth_mpc_control::controller::smooth::{Linearise, Smooth, SmoothSettings};
    let task = Task::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0)).expect("reachable");
    let s = SmoothSettings {
        horizon: arm::N_HORIZON,
        m: 4,
        eta: arm::DISTURBANCE_BOUND,
        linearise: Linearise::Plan,
        ocp1: settings(),
    };
    let mut smooth =
        Smooth::<Arm, _, _, 5, 3, 2>::new(Ocp2Qp::new(), Ocp1Qp::new(), task.clone(), s)
            .expect("layouts");
    eprintln!(
        "r_m = {}, K = {}",
        smooth.predicted_radius(),
        smooth.lqr().k
    );
    let run = simulate(&mut smooth, &mut plant(), &task, 6.0, 0).expect("finite");
    let sm = &run.summary;
    eprintln!("smooth: {sm:?}");
    let mut ideal =
        Ideal::<Arm, _, 5, 3, 2>::new(Ocp1Qp::new(), task.clone(), settings()).expect("layout");
    let id = simulate(&mut ideal, &mut plant(), &task, 6.0, 0)
        .expect("finite")
        .summary;
    eprintln!("J smooth / ideal = {}", sm.total_cost / id.total_cost);
    assert_eq!(sm.max_state_violation, 0.0);
    assert_eq!(sm.max_input_violation, 0.0);
    assert_eq!(sm.fallbacks, 0, "every OCP 2 solve succeeded");
    assert!(
        sm.total_cost <= 1.05 * id.total_cost,
        "smooth J {} vs ideal {}",
        sm.total_cost,
        id.total_cost
    );
}

fn smooth_settings() -> smooth_mpc_control::controller::smooth::SmoothSettings {
    use smooth_mpc_control::controller::smooth::{Linearise, SmoothSettings};
    SmoothSettings {
        horizon: arm::N_HORIZON,
        m: 4,
        eta: arm::DISTURBANCE_BOUND,
        linearise: Linearise::Plan,
        ocp1: settings(),
    }
}

#[test]
fn track_time_triggered_pays_twenty_percent_and_smooth_is_measured() {
    use smooth_mpc_control::controller::smooth::Smooth;
    let task = Task::track_checked::<Arm>().expect("planar");
    let mut ideal =
        Ideal::<Arm, _, 5, 3, 2>::new(Ocp1Qp::new(), task.clone(), settings()).expect("layout");
    let id = simulate(&mut ideal, &mut plant(), &task, 4.0, 0)
        .expect("finite")
        .summary;
    let mut tt = TimeTriggered::<Arm, _, 5, 3, 2>::new(Ocp1Qp::new(), task.clone(), settings(), 4)
        .expect("layout");
    let t = simulate(&mut tt, &mut plant(), &task, 4.0, 0)
        .expect("finite")
        .summary;
    let mut smooth = Smooth::<Arm, _, _, 5, 3, 2>::new(
        Ocp2Qp::new(),
        Ocp1Qp::new(),
        task.clone(),
        smooth_settings(),
    )
    .expect("layouts");
    let sm = simulate(&mut smooth, &mut plant(), &task, 4.0, 0)
        .expect("finite")
        .summary;
    eprintln!(
        "track J: ideal {} smooth {} ({:.3}) time-triggered {} ({:.3})",
        id.total_cost,
        sm.total_cost,
        sm.total_cost / id.total_cost,
        t.total_cost,
        t.total_cost / id.total_cost
    );
    for s in [&id, &sm, &t] {
        assert_eq!(
            (s.max_state_violation, s.max_input_violation),
            (0.0, 0.0),
            "{}",
            s.controller
        );
    }
    assert_eq!(sm.fallbacks, 0);
    assert!(t.total_cost >= 1.20 * id.total_cost);
    assert!(
        sm.total_cost <= 1.10 * id.total_cost,
        "smooth J {} vs ideal {}",
        sm.total_cost,
        id.total_cost
    );
}

#[test]
fn smooth_under_uniform_disturbance_keeps_bounds_and_prediction() {
    use smooth_mpc_control::controller::smooth::Smooth;
    use smooth_mpc_control::plant::Disturbance;
    let task = Task::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0)).expect("reachable");
    let (mut worst, mut violations, mut contained, mut total) = (0.0f64, 0.0f64, 0usize, 0usize);
    let seeds = 50u64;
    for seed in 0..seeds {
        let mut smooth = Smooth::<Arm, _, _, 5, 3, 2>::new(
            Ocp2Qp::new(),
            Ocp1Qp::new(),
            task.clone(),
            smooth_settings(),
        )
        .expect("layouts");
        let ps = PlantSettings {
            substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
            disturbance: Disturbance::Uniform,
            eta: 0.2,
            seed,
        };
        let mut p = Plant::<Arm, 5, 3, 2>::new(SVector::from(arm::INITIAL_STATE), ps);
        let s = simulate(&mut smooth, &mut p, &task, 6.0, seed)
            .expect("finite")
            .summary;
        violations = violations
            .max(s.max_state_violation)
            .max(s.max_input_violation);
        worst = worst.max(s.worst_deviation_ratio);
        contained += (s.containment * s.predictions as f64).round() as usize;
        total += s.predictions;
    }
    eprintln!(
        "uniform eta 0.2, {seeds} seeds: max violation {violations}, containment {contained}/{total}, worst |x - x_hat| / r_m = {worst:.3}"
    );
    assert_eq!(violations, 0.0);
    assert_eq!(contained, total);
    assert!(total >= 50 * 10, "predictions were checked: {total}");
    assert!(worst > 0.0 && worst <= 1.0, "{worst}");
}

/// The second-order correction is an option of the line search (off by default): on the
/// track task it is tried and sometimes accepted, and the closed loop ends with the same J
/// as the watchdog alone reaches.
#[test]
fn the_second_order_correction_reaches_the_watchdogs_plans() {
    let task = Task::track_checked::<Arm>().expect("planar");
    let run = |correction: bool| {
        let s = Ocp1Settings {
            second_order_correction: correction,
            ..settings()
        };
        let mut ideal =
            Ideal::<Arm, _, 5, 3, 2>::new(Ocp1Qp::new(), task.clone(), s).expect("layout");
        let j = simulate(&mut ideal, &mut plant(), &task, 4.0, 0)
            .expect("finite")
            .summary;
        (j, ideal.ocp1().corrections(), ideal.ocp1().watchdogs())
    };
    let (off, c_off, w_off) = run(false);
    let (on, c_on, w_on) = run(true);
    eprintln!(
        "J {} (watchdogs {w_off:?}) vs {} with corrections {c_on:?} (watchdogs {w_on:?})",
        off.total_cost, on.total_cost
    );
    assert_eq!(c_off, (0, 0), "no correction when it is off");
    assert!(c_on.0 > 0, "the track task rejects full steps: {c_on:?}");
    assert_eq!((off.failed_solves, on.failed_solves), (0, 0));
    let rel = (on.total_cost - off.total_cost).abs() / off.total_cost;
    assert!(
        rel < 1e-8,
        "J {} vs {}: {rel:e}",
        on.total_cost,
        off.total_cost
    );
}
