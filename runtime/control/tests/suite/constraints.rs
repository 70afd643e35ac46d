//! The model's named constraints in closed loop: the unicycle's `avoid` task (a disc of
//! radius 0.3 on the straight way to its parking pose, placed by the task's online
//! parameters). Every controller that plans from the state (ideal, RTI, smooth) keeps the
//! plant outside the disc at every sample (max violation ≤ 1e-6, from the run's own
//! `constraints.obstacle`, which evaluates g along the plant's trajectory) and parks
//! within 0.05; the same task without the disc (its centre moved away by `--param`'s
//! library twin) goes straight through where the disc was, so the constraint is what
//! kept it out; `avoid_moving` moves the disc across the way by a schedule. A start inside
//! the disc is refused before the run, naming it.

use smooth_mpc_control::constraints::check_start;
use smooth_mpc_control::controller::{AnyController, ControllerKind, ControllerSettings};
use smooth_mpc_control::prelude::*;
use smooth_mpc_control::sim::simulate;
use smooth_mpc_control::task::ParamSchedule;
use smooth_mpc_generated::unicycle::Model as Unicycle;

fn avoid() -> Task<3, 2, 2> {
    Task::<3, 2, 2>::named::<Unicycle>("avoid").expect("declared")
}

/// The run of `kind` on `task` (nominal plant) and the smallest distance of the plant
/// from the disc's centre (1, 0.5).
fn run(kind: ControllerKind, task: &Task<3, 2, 2>) -> (smooth_mpc_control::sim::Summary, f64) {
    let settings = ControllerSettings::for_model::<Unicycle, 3, 2, 2>();
    let mut c = AnyController::<Unicycle, 3, 2, 2>::build(kind, task.clone(), &settings)
        .expect("controller");
    let mut plant = Plant::<Unicycle, 3, 2, 2>::new(
        task.initial_state(),
        PlantSettings::for_model::<Unicycle, 3, 2, 2>(Disturbance::None, 0.0, 0),
    );
    let r = simulate(&mut c, &mut plant, task, task.default_duration(), 0).expect("finite");
    let closest = r
        .rows
        .iter()
        .map(|row| ((row.x[0] - 1.0).powi(2) + (row.x[1] - 0.5).powi(2)).sqrt())
        .fold(f64::INFINITY, f64::min);
    (r.summary, closest)
}

#[test]
fn the_unicycle_keeps_out_of_the_disc_with_every_controller_that_plans_from_the_state() {
    let task = avoid();
    for kind in [
        ControllerKind::Ideal,
        ControllerKind::Rti,
        ControllerKind::Smooth,
    ] {
        let (s, closest) = run(kind, &task);
        assert!(closest >= 0.3 - 1e-6, "{kind}: closest {closest}");
        let c = s.constraints.get("obstacle").expect("recorded");
        eprintln!(
            "unicycle avoid {kind}: final error {:.3e}, closest {closest:.4} (radius 0.3), g max violation {:.1e}, min margin {:.3e}, {} of {} solves failed",
            s.final_error, c.max_violation, c.min_margin, s.failed_solves, s.solves
        );
        assert_eq!(c.kind, "hard");
        assert!(c.max_violation <= 1e-6, "{kind}: {c:?}");
        assert!(
            s.final_error <= 0.05,
            "{kind}: final error {}",
            s.final_error
        );
        assert_eq!(s.failed_solves, 0, "{kind}: {:?}", s.failures);
    }
}

/// `avoid_moving`: the disc's centre crosses the way at 0.5 m/s (a schedule of its online
/// parameters, which the controllers preview over their horizons); the run's constraint
/// record evaluates g with the centre where it truly is at each sample.
#[test]
fn the_unicycle_keeps_out_of_the_moving_disc() {
    let task = Task::<3, 2, 2>::named::<Unicycle>("avoid_moving").expect("declared");
    for kind in [
        ControllerKind::Ideal,
        ControllerKind::Rti,
        ControllerKind::Smooth,
    ] {
        let (s, _) = run(kind, &task);
        let c = s.constraints.get("obstacle").expect("recorded");
        eprintln!(
            "unicycle avoid_moving {kind}: final error {:.3e}, g max violation {:.1e}, min margin {:.3e}",
            s.final_error, c.max_violation, c.min_margin
        );
        assert!(c.max_violation <= 1e-6, "{kind}: {c:?}");
        assert!(
            c.min_margin <= 0.05,
            "{kind}: the disc never came near: {c:?}"
        );
        assert!(
            s.final_error <= 0.05,
            "{kind}: final error {}",
            s.final_error
        );
        assert_eq!(s.failed_solves, 0, "{kind}: {:?}", s.failures);
    }
}

#[test]
fn without_the_disc_the_same_task_goes_through_where_it_was() {
    let away =
        ParamSchedule::held::<Unicycle, 3, 2, 2>(&[("cx", -2.5), ("cy", 2.5)]).expect("in range");
    let (s, closest) = run(ControllerKind::Ideal, &avoid().with_parameters(away));
    assert!(
        closest < 0.25,
        "the unconstrained path passes {closest} from (1, 0.5): the fixture tests nothing"
    );
    assert!(s.final_error <= 0.05);
}

#[test]
fn a_start_inside_the_disc_is_refused_and_online_values_outside_their_range_too() {
    let inside = avoid()
        .with_start_checked::<Unicycle>(&[("x", 1.0), ("y", 0.4)])
        .expect("in the box");
    let e = check_start::<Unicycle, 3, 2, 2>(&inside).expect_err("inside the disc");
    assert_eq!(e.name, "obstacle");
    assert!((e.value - (0.09 - 0.01)).abs() < 1e-12, "{e}");
    assert!(
        e.to_string().contains("hard path constraint `obstacle`"),
        "{e}"
    );
    check_start::<Unicycle, 3, 2, 2>(&avoid()).expect("the task's own start is outside");
    let e = ParamSchedule::held::<Unicycle, 3, 2, 2>(&[("cx", 3.5)]).expect_err("range");
    assert!(
        e.to_string()
            .contains("cx = 3.5 lies outside its online range [-3, 3]"),
        "{e}"
    );
    let e = ParamSchedule::held::<Unicycle, 3, 2, 2>(&[("radius", 1.0)]).expect_err("constant");
    assert!(
        e.to_string()
            .contains("`radius` is not an online parameter"),
        "{e}"
    );
}

#[test]
fn a_schedule_interpolates_and_holds_after_its_end() {
    let s = ParamSchedule::from_csv::<Unicycle, 3, 2, 2>("t,cy\n0,0\n2,1\n").expect("valid");
    let mut out = [0.0; 2];
    s.values_at::<Unicycle, 3, 2, 2>(1.0, &mut out);
    assert_eq!(out, [-2.5, 0.5], "cx nominal, cy halfway");
    s.values_at::<Unicycle, 3, 2, 2>(9.0, &mut out);
    assert_eq!(out, [-2.5, 1.0]);
    let e = ParamSchedule::from_csv::<Unicycle, 3, 2, 2>("t,cy\n0,0\n0,1\n").expect_err("t");
    assert!(
        e.to_string().contains("line 3: t = 0 does not increase"),
        "{e}"
    );
}
