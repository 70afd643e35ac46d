//! Settings are checked by the library, not by its callers: `for_model` defaults come from
//! the model, `validate()` names the field out of range, and the constructors refuse what
//! they used to repair silently (m = 0 became 1). On the UR5 (3-D endpoint) and the arm.

use nalgebra::SVector;
use smooth_mpc_control::prelude::*;
use smooth_mpc_control::qp::DynamicLayout;
use smooth_mpc_control::settings::SettingsError;
use smooth_mpc_control::task::TaskError;
use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};
use smooth_mpc_generated::ur5_locked::{self as ur5, Model as Ur5};

fn invalid_field(e: &SettingsError) -> &'static str {
    match e {
        SettingsError::Invalid { field, .. } => field,
        other => panic!("expected an out-of-range field, got {other:?}"),
    }
}

#[test]
fn model_defaults_come_from_the_model() {
    let s = SmoothSettings::for_model::<Ur5, 6, 3, 3>();
    assert_eq!(s.horizon, ur5::N_HORIZON);
    assert_eq!(s.m, 4);
    assert_eq!(s.eta, ur5::DISTURBANCE_BOUND);
    assert_eq!(s.ocp1.dt, ur5::SAMPLE_PERIOD);
    assert_eq!(s.ocp1.substeps, smooth_mpc_control::dynamics::RK4_SUBSTEPS);
    s.validate().expect("the defaults are valid");
    let i = IdealSettings::for_model::<Arm, 5, 3, 2>();
    assert_eq!((i.horizon, i.ocp1.dt), (arm::N_HORIZON, arm::SAMPLE_PERIOD));
    let t = TimeTriggeredSettings::for_model::<Arm, 5, 3, 2>();
    assert_eq!(t.delay, 4);
    i.validate().expect("valid");
    t.validate().expect("valid");
}

#[test]
fn validate_names_the_field_out_of_range() {
    let base = SmoothSettings::for_model::<Ur5, 6, 3, 3>();
    let mut s = base;
    s.m = 0;
    assert_eq!(invalid_field(&s.validate().unwrap_err()), "m");
    let mut s = base;
    s.horizon = 3;
    assert_eq!(
        s.validate().unwrap_err(),
        SettingsError::HorizonBelowBudget { horizon: 3, m: 4 }
    );
    let mut s = base;
    s.eta = f64::NAN;
    assert_eq!(invalid_field(&s.validate().unwrap_err()), "eta");
    let mut s = base;
    s.ocp1.dt = 0.0;
    assert_eq!(invalid_field(&s.validate().unwrap_err()), "ocp1.dt");
    for h in [0, smooth_mpc_control::dynamics::RK4_SUBSTEPS + 1] {
        let mut s = base;
        s.ocp1.hessian_substeps = h;
        assert_eq!(
            invalid_field(&s.validate().unwrap_err()),
            "ocp1.hessian_substeps"
        );
    }
    for tol in [0.0, -1e-6, f64::INFINITY] {
        let mut s = base;
        s.ocp1.rti_qp_tolerance = tol;
        assert_eq!(
            invalid_field(&s.validate().unwrap_err()),
            "ocp1.rti_qp_tolerance"
        );
    }
    let mut t = TimeTriggeredSettings::for_model::<Arm, 5, 3, 2>();
    t.delay = 0;
    assert_eq!(invalid_field(&t.validate().unwrap_err()), "delay");
    let msg = base_with_m0().to_string();
    assert!(
        msg.contains("`m` = 0") && msg.contains("at least 1"),
        "{msg}"
    );
}

fn base_with_m0() -> SettingsError {
    let mut s = SmoothSettings::for_model::<Arm, 5, 3, 2>();
    s.m = 0;
    s.validate().unwrap_err()
}

#[test]
fn constructors_refuse_what_they_used_to_repair() {
    let task = Task::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0)).expect("reachable");
    let mut s = SmoothSettings::for_model::<Arm, 5, 3, 2>();
    s.m = 0;
    assert!(matches!(
        SmoothController::<Arm, 5, 3, 2>::for_model(task.clone(), s),
        Err(SetupError::Settings(_))
    ));
    // Layouts for N = 30 with settings for N = 20.
    let mut s = SmoothSettings::for_model::<Arm, 5, 3, 2>();
    s.horizon = 20;
    let layout = || DynamicLayout::<5, 3>::new(Arm::ocp_structure(30)).expect("layout");
    assert!(matches!(
        Smooth::<Arm, _, _, 5, 3, 2>::new(layout(), layout(), task.clone(), s),
        Err(SetupError::Settings(SettingsError::LayoutHorizon {
            layout: 30,
            settings: 20
        }))
    ));
    let ocp1 = Ocp1Settings::for_model::<Arm, 5, 3, 2>();
    assert!(matches!(
        TimeTriggered::<Arm, _, 5, 3, 2>::new(layout(), task, ocp1, 0),
        Err(SetupError::Settings(_))
    ));
}

#[test]
fn tasks_are_checked_against_the_model() {
    assert!(matches!(
        Task::reach_checked::<Arm>(SVector::<f64, 2>::new(40.0, 6.0)),
        Err(TaskError::OutsideBox { state: "px", .. })
    ));
    assert!(matches!(
        Task::reach_checked::<Arm>(SVector::<f64, 2>::new(3.0, 7.0)),
        Err(TaskError::Unreachable { .. })
    ));
    assert!(matches!(
        Task::reach_checked::<Ur5>(SVector::<f64, 3>::new(f64::NAN, 0.0, 0.3)),
        Err(TaskError::NotFinite { .. })
    ));
    assert!(matches!(
        Task::track_checked::<Ur5>(),
        Err(TaskError::TrackNotPlanar { npos: 3, .. })
    ));
    let track = Task::track_checked::<Arm>().expect("planar");
    assert_eq!(track.name(), "track");
    // Eq. 45's path ends outside the arm's reach: a warning, not an error.
    assert!(
        track
            .warnings()
            .iter()
            .any(|w| w.contains("leaves the reach")),
        "{:?}",
        track.warnings()
    );
}

#[test]
fn every_controller_builds_for_a_3d_model_and_steps() {
    let x0 = SVector::<f64, 6>::from(ur5::INITIAL_STATE);
    let goal = x0 + SVector::from([0.0, 0.0, 0.0, 0.2, -0.1, 0.1]);
    let task = Task::reach_checked::<Ur5>(Ur5::endpoint(&goal)).expect("reachable");
    let mut controllers: Vec<Box<dyn Controller<6, 3>>> = vec![
        Box::new(
            IdealController::<Ur5, 6, 3, 3>::for_model(
                task.clone(),
                IdealSettings::for_model::<Ur5, 6, 3, 3>(),
            )
            .expect("ideal"),
        ),
        Box::new(
            TimeTriggeredController::<Ur5, 6, 3, 3>::for_model(
                task.clone(),
                TimeTriggeredSettings::for_model::<Ur5, 6, 3, 3>(),
            )
            .expect("time-triggered"),
        ),
        Box::new(
            SmoothController::<Ur5, 6, 3, 3>::for_model(
                task.clone(),
                SmoothSettings::for_model::<Ur5, 6, 3, 3>(),
            )
            .expect("smooth"),
        ),
    ];
    for c in &mut controllers {
        let mut plant = Plant::<Ur5, 6, 3, 3>::new(
            x0,
            PlantSettings::for_model::<Ur5, 6, 3, 3>(Disturbance::None, 0.0, 0),
        );
        let e0 = (Ur5::endpoint(plant.state()) - task.endpoint_reference(0.0)).norm();
        for k in 0..20 {
            let x = *plant.state();
            let a = c.step(k, k as f64 * ur5::SAMPLE_PERIOD, &x);
            assert!(!a.fallback(), "{} fell back at sample {k}", c.name());
            for j in 0..3 {
                assert!(a.u[j] >= ur5::INPUT_MIN[j] - 1e-9 && a.u[j] <= ur5::INPUT_MAX[j] + 1e-9);
            }
            plant.step(&a.u, ur5::SAMPLE_PERIOD).expect("finite");
        }
        let e = (Ur5::endpoint(plant.state()) - task.endpoint_reference(0.0)).norm();
        assert!(e < 0.8 * e0, "{}: {e0} -> {e}", c.name());
    }
}

#[test]
fn the_ocp1_solver_refuses_settings_out_of_range() {
    use smooth_mpc_control::ocp::{Ocp1Error, Ocp1Settings, Ocp1Solver};
    let layout = || DynamicLayout::new(Arm::ocp_structure(arm::N_HORIZON)).expect("layout");
    let settings = Ocp1Settings::for_model::<Arm, 5, 3, 2>();
    assert!(Ocp1Solver::<Arm, _, 5, 3, 2>::new(layout(), settings).is_ok());
    let bad = Ocp1Settings {
        rti_hessian_period: 0,
        ..settings
    };
    match Ocp1Solver::<Arm, _, 5, 3, 2>::new(layout(), bad) {
        Err(Ocp1Error::Settings(e)) => assert_eq!(invalid_field(&e), "ocp1.rti_hessian_period"),
        Err(e) => panic!("another error: {e}"),
        Ok(_) => panic!("accepted a period of 0"),
    }
}
