//! The real-time-iteration controller (one QP per sample along the shifted plan) against
//! the ideal one (an SQP to convergence per sample), undisturbed, on robots of four shapes:
//! the same closed loop to within 1 % of J, 0 violations, 0 failed solves, the goal reached.

use nalgebra::SVector;
use smooth_mpc_control::controller::Controller;
use smooth_mpc_control::controller::ideal::IdealController;
use smooth_mpc_control::controller::rti;
use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::plant::{Disturbance, Plant, PlantSettings};
use smooth_mpc_control::settings::IdealSettings;
use smooth_mpc_control::sim::{Summary, simulate};
use smooth_mpc_control::task::Task;
use smooth_mpc_generated::cart_pole::Model as CartPole;
use smooth_mpc_generated::planar_quadrotor::Model as Quadrotor;
use smooth_mpc_generated::torque_arm::Model as TorqueArm;
use smooth_mpc_generated::unicycle::Model as Unicycle;

fn run<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    c: &mut C,
    task: &Task<NX, NU, NPOS>,
) -> Summary
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    run_logged::<M, C, NX, NU, NPOS>(c, task).summary
}

/// The undisturbed closed loop of `c` on `task` from its start, every row kept.
fn run_logged<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    c: &mut C,
    task: &Task<NX, NU, NPOS>,
) -> smooth_mpc_control::record::Run<NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
{
    let mut plant = Plant::<M, NX, NU, NPOS>::new(
        task.initial_state(),
        PlantSettings::for_model::<M, NX, NU, NPOS>(Disturbance::None, 0.0, 0),
    );
    simulate(c, &mut plant, task, task.default_duration(), 0).expect("the plant stays finite")
}

fn rti_follows_ideal<M, const NX: usize, const NU: usize, const NPOS: usize>(name: &str)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let task = Task::<NX, NU, NPOS>::named::<M>(name).expect("the model's task");
    let settings = IdealSettings::for_model::<M, NX, NU, NPOS>();
    let mut ideal =
        IdealController::<M, NX, NU, NPOS>::for_model(task.clone(), settings).expect("ideal");
    let mut rti = rti::for_model::<M, NX, NU, NPOS>(task.clone(), settings).expect("rti");
    let i = run::<M, _, NX, NU, NPOS>(&mut ideal, &task);
    let r = run::<M, _, NX, NU, NPOS>(&mut rti, &task);
    eprintln!(
        "{} {name}: J ideal {:.4} rti {:.4} ({:+.3} %), final error {:.2e} / {:.2e}, solve median {:.3} / {:.3} ms, Clarabel backups {}",
        M::NAME,
        i.total_cost,
        r.total_cost,
        100.0 * (r.total_cost / i.total_cost - 1.0),
        i.final_error,
        r.final_error,
        1e3 * i.solve_time_s.median,
        1e3 * r.solve_time_s.median,
        rti.backup_solves()
    );
    assert_eq!(r.controller, "rti");
    // RTI's QP holds the bounds for the dynamics linearised along the shifted plan; the
    // plant's state differs from that by the linearisation error, which at RTI's fixed
    // point is rounding (1.8e-15 on the torque-driven arm's joint bound).
    assert!(
        r.max_state_violation <= 1e-12 && r.max_input_violation == 0.0,
        "violations {} {}",
        r.max_state_violation,
        r.max_input_violation
    );
    assert_eq!(r.failed_solves, 0, "{:?}", r.failures);
    assert!(r.final_error <= 1e-2, "final error {}", r.final_error);
    let ratio = r.total_cost / i.total_cost;
    assert!((ratio - 1.0).abs() <= 0.01, "J rti / ideal = {ratio}");
}

#[test]
fn rti_matches_the_ideal_controller_on_four_shapes() {
    rti_follows_ideal::<CartPole, 4, 1, 2>("upright");
    rti_follows_ideal::<CartPole, 4, 1, 2>("swing_up");
    rti_follows_ideal::<Unicycle, 3, 2, 2>("park");
    rti_follows_ideal::<TorqueArm, 4, 2, 2>("hold_tip");
    rti_follows_ideal::<Quadrotor, 6, 2, 2>("fly_to");
}

#[test]
fn an_injected_failure_falls_back_to_the_shifted_plan_and_is_counted() {
    let task = Task::<4, 1, 2>::named::<CartPole>("upright").expect("task");
    let mut rti = rti::for_model::<CartPole, 4, 1, 2>(
        task.clone(),
        IdealSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("rti");
    let x0 = task.initial_state();
    let first = rti.step(0, 0.0, &x0);
    assert!(first.failure.is_none());
    rti.inject_solve_failure();
    let x1 = x0 + SVector::<f64, 4>::new(0.0, 1e-3, 0.0, 0.0);
    let a = rti.step(1, 0.05, &x1);
    assert_eq!(
        a.failure,
        Some(smooth_mpc_control::controller::Failure::Injected)
    );
    assert!(a.u.iter().all(|v| v.is_finite()));
    // The next sample solves again.
    assert!(rti.step(2, 0.1, &x1).failure.is_none());
}

/// OCP 1's solver for `task` with `settings`, its first sample solved cold from the task's
/// start, as the RTI controller's first sample is.
fn solved_cold<M, const NX: usize, const NU: usize, const NPOS: usize>(
    task: &Task<NX, NU, NPOS>,
    settings: &IdealSettings,
) -> smooth_mpc_control::ocp::Ocp1Solver<
    M,
    smooth_mpc_control::qp::DynamicLayout<NX, NU>,
    NX,
    NU,
    NPOS,
>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    use smooth_mpc_control::ocp::Ocp1Solver;
    use smooth_mpc_control::qp::DynamicLayout;
    let layout = DynamicLayout::new(M::ocp_structure(settings.horizon)).expect("layout");
    let mut s = Ocp1Solver::<M, _, NX, NU, NPOS>::new(layout, settings.ocp1).expect("ocp");
    M::base_data(&mut s.data);
    let gain = M::first_guess_gain(task, M::SAMPLE_PERIOD, settings.ocp1.substeps);
    M::set_reference(&mut s.data, task, 0.0);
    s.data.x_hat = task.initial_state();
    s.solve_cold(&gain);
    s
}

/// RTI's feedback phase is the tangential predictor of the QP it prepared: for a state
/// δ off the prediction, its input u₀ + K₀δ against the input of the same QP solved from
/// that state. Returns, over the samples of an undisturbed run, the largest error
/// relative to the input change the QP makes, and how many samples are exact to second
/// order (the error shrinks ≥ 30× when δ does 10×).
fn feedback_is_the_tangential_predictor<M, const NX: usize, const NU: usize, const NPOS: usize>(
    name: &str,
) -> (f64, usize)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let task = Task::<NX, NU, NPOS>::named::<M>(name).expect("the model's task");
    let mut settings = IdealSettings::for_model::<M, NX, NU, NPOS>();
    // The predictor is measured against QPs solved from states 1e-3 and 1e-4 away: their
    // answers must be exact to far below that (the default RTI tolerance, 1e-6, is not).
    settings.ocp1.rti_qp_tolerance = smooth_mpc_control::ocp::QP_TOLERANCE;
    let mut s = solved_cold::<M, NX, NU, NPOS>(&task, &settings);
    let mut rng = smooth_mpc_control::rng::SplitMix64::new(3);
    let (mut exact, mut worst) = (0, 0.0f64);
    let samples = 12;
    for k in 1..=samples {
        M::set_reference(&mut s.data, &task, k as f64 * M::SAMPLE_PERIOD);
        s.rti_prepare();
        let (predicted, u0) = (s.data.x_hat, s.inputs()[0]);
        let k0 = s.rti_gain().expect("a prepared gain");
        let direction = rng.unit::<NX>();
        let mut gaps = [0.0; 2];
        for (g, size) in gaps.iter_mut().zip([1e-3, 1e-4]) {
            let x = predicted + direction * size;
            let qp = s.rti_exact_input(&x).expect("the prepared QP from x");
            *g = (u0 + k0 * (x - predicted) - qp).amax();
            if size == 1e-3 {
                // (An input held at its bound changes by rounding only: 1e-8 absolute.)
                worst = worst.max(*g / ((qp - u0).amax() + 1e-8));
            }
        }
        if gaps[0] <= 1e-10 || gaps[0] >= 30.0 * gaps[1] {
            exact += 1;
        }
        // The feedback's input is the predictor's, clamped; the run goes on undisturbed.
        let x = predicted + direction * 1e-3;
        s.rti_feedback(&x);
        let want = u0 + k0 * (x - predicted);
        let have = s.inputs()[0];
        for j in 0..NU {
            let clamped = want[j].clamp(M::INPUT_MIN[j], M::INPUT_MAX[j]);
            assert!((have[j] - clamped).abs() <= 1e-15 * (1.0 + clamped.abs()));
        }
        s.rti_feedback(&predicted);
    }
    eprintln!(
        "{} {name}: predictor error ≤ {:.2} % of the QP's input change at |δ| = 1e-3, {exact} of {samples} samples exact to second order",
        M::NAME,
        100.0 * worst
    );
    (worst, exact)
}

#[test]
fn the_feedback_phase_is_the_tangential_predictor_of_the_prepared_qp() {
    // Within 3 % of the QP's own answer, and exact to second order where its terminal
    // cone is not active (with the cone active, the interior point's scaling of the cone
    // at its answer makes K₀ a few per cent off the exact sensitivity).
    for (worst, exact) in [
        feedback_is_the_tangential_predictor::<CartPole, 4, 1, 2>("upright"),
        feedback_is_the_tangential_predictor::<Unicycle, 3, 2, 2>("park"),
        feedback_is_the_tangential_predictor::<TorqueArm, 4, 2, 2>("hold_tip"),
    ] {
        assert!(worst <= 0.03, "predictor error {worst}");
        assert!(exact >= 1, "no sample exact to second order");
    }
}

/// Interior-point iterations of RTI's prepared QPs over an undisturbed run of the task
/// (the first sample's cold SQP left out), and the closed-loop J, with or without
/// [`smooth_mpc_control::ocp::Ocp1Settings::warm_start`].
fn rti_iterations<M, const NX: usize, const NU: usize, const NPOS: usize>(
    name: &str,
    warm: bool,
) -> (u32, f64)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let task = Task::<NX, NU, NPOS>::named::<M>(name).expect("the model's task");
    let mut settings = IdealSettings::for_model::<M, NX, NU, NPOS>();
    settings.ocp1.warm_start = warm;
    let mut s = solved_cold::<M, NX, NU, NPOS>(&task, &settings);
    let samples = (task.default_duration() / M::SAMPLE_PERIOD).round() as usize;
    let mut iterations = 0;
    for k in 1..samples {
        M::set_reference(&mut s.data, &task, k as f64 * M::SAMPLE_PERIOD);
        let report = s.rti_prepare();
        assert!(
            !matches!(
                report.status,
                smooth_mpc_control::ocp::Ocp1Status::QpFailed(_)
            ),
            "{} {name} sample {k}: {:?}",
            M::NAME,
            report.status
        );
        iterations += report.qp_iterations;
        // Undisturbed: the plant is where the preparation predicted it.
        let predicted = s.data.x_hat;
        s.rti_feedback(&predicted);
    }
    let mut c = rti::for_model::<M, NX, NU, NPOS>(task.clone(), settings).expect("rti");
    (
        iterations,
        run::<M, _, NX, NU, NPOS>(&mut c, &task).total_cost,
    )
}

#[test]
fn warm_started_qps_cut_rtis_interior_point_iterations_on_five_shapes() {
    fn both<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
        name: &str,
    ) -> (String, (u32, f64), (u32, f64)) {
        (
            format!("{} {name}", M::NAME),
            rti_iterations::<M, NX, NU, NPOS>(name, true),
            rti_iterations::<M, NX, NU, NPOS>(name, false),
        )
    }
    for (name, (warm, j_warm), (cold, j_cold)) in [
        both::<CartPole, 4, 1, 2>("upright"),
        both::<CartPole, 4, 1, 2>("swing_up"),
        both::<Unicycle, 3, 2, 2>("park"),
        both::<TorqueArm, 4, 2, 2>("hold_tip"),
        both::<Quadrotor, 6, 2, 2>("fly_to"),
    ] {
        eprintln!(
            "{name}: {warm} interior-point iterations warm, {cold} cold ({:.2}×); J {j_warm:.6} / {j_cold:.6}",
            f64::from(cold) / f64::from(warm)
        );
        assert!(
            f64::from(warm) <= 0.6 * f64::from(cold),
            "{name}: {warm} warm against {cold} cold"
        );
        assert!(
            (j_warm / j_cold - 1.0).abs() <= 1e-3,
            "{name}: J {j_warm} warm against {j_cold} cold"
        );
    }
}

/// The closed loop's states and inputs, bit for bit, with `vectors` for OCP 1's
/// linearisation and QPs.
fn bits_with<M, const NX: usize, const NU: usize, const NPOS: usize>(
    name: &str,
    vectors: smooth_mpc_control::riccati::Vectors,
) -> Vec<u64>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let task = Task::<NX, NU, NPOS>::named::<M>(name).expect("the model's task");
    let mut settings = IdealSettings::for_model::<M, NX, NU, NPOS>();
    settings.ocp1.vectors = vectors;
    let mut c = rti::for_model::<M, NX, NU, NPOS>(task.clone(), settings).expect("rti");
    run_logged::<M, _, NX, NU, NPOS>(&mut c, &task)
        .rows
        .iter()
        .flat_map(|r| r.x.iter().chain(r.u.iter()).map(|v| v.to_bits()))
        .collect()
}

/// OCP 1's linearisation (the RK4 steps, their Jacobians and Hessians) built for AVX2
/// gives the baseline build's bits, and so do the QPs: RTI's whole closed loop on an
/// unstable, a nonholonomic and a second-order robot with gravity is the same bits.
#[test]
#[cfg(target_arch = "x86_64")]
fn the_avx2_linearisation_gives_the_baselines_bits() {
    use smooth_mpc_control::riccati::Vectors;
    if !std::arch::is_x86_feature_detected!("avx2") {
        eprintln!("SKIPPED: this CPU has no AVX2, so both builds are the baseline");
        return;
    }
    let a = bits_with::<CartPole, 4, 1, 2>("swing_up", Vectors::Detected);
    assert_eq!(
        a,
        bits_with::<CartPole, 4, 1, 2>("swing_up", Vectors::Baseline)
    );
    let a = bits_with::<Unicycle, 3, 2, 2>("park", Vectors::Detected);
    assert_eq!(a, bits_with::<Unicycle, 3, 2, 2>("park", Vectors::Baseline));
    let a = bits_with::<TorqueArm, 4, 2, 2>("hold_tip", Vectors::Detected);
    assert_eq!(
        a,
        bits_with::<TorqueArm, 4, 2, 2>("hold_tip", Vectors::Baseline)
    );
}
