//! Tests of `smooth_mpc_control::task` on the built-in models (integration tests: the
//! models implement this crate's trait, see Cargo.toml).

use nalgebra::SVector;
use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::task::*;
use smooth_mpc_generated::three_link_planar::Model as Arm;
use smooth_mpc_generated::ur5_locked::Model as Ur5;

#[test]
fn track_is_continuous_and_starts_at_the_initial_endpoint() {
    let t = Task::track_checked::<Arm>().expect("planar");
    let p0 = t.endpoint_reference(0.0);
    assert!(
        (p0 - SVector::<f64, 2>::new(0.0, 4.0)).norm() < 1e-12,
        "{p0}"
    );
    let a = t.endpoint_reference(2.4 - 1e-9);
    let b = t.endpoint_reference(2.4 + 1e-9);
    assert!((a - b).norm() < 1e-6 && (a - SVector::<f64, 2>::new(2.0, 6.0)).norm() < 1e-6);
    assert!((t.endpoint_reference(4.0) - SVector::<f64, 2>::new(3.0, 7.0)).norm() < 1e-12);
    // The arm's endpoint states carry the path exactly; the joints are free (Q = 0).
    let r = t.reference(1.0);
    assert_eq!([r.x[0], r.x[1]], [r.endpoint[0], r.endpoint[1]]);
    assert_eq!(t.measure(), Measure::Endpoint);
}

#[test]
fn reachable_targets_are_found_and_unreachable_ones_measured() {
    // The paper's target (2, 6) is reachable; Eq. 45's end (3, 7) is not.
    let (_, d) = closest_reachable::<Arm, 5, 3, 2>(&SVector::from([2.0, 6.0]));
    assert!(d < 1e-6, "{d}");
    let (p, d) = closest_reachable::<Arm, 5, 3, 2>(&SVector::from([3.0, 7.0]));
    assert!(d > 0.2 && d < 0.3, "{d} at {p}");
    // Any FK point of the UR5 is reachable; a point inside its box may not be.
    let mut x = SVector::<f64, 6>::from(Ur5::INITIAL_STATE);
    x[3] = 0.8;
    x[4] = 1.2;
    x[5] = 0.3;
    let (_, d) = closest_reachable::<Ur5, 6, 3, 3>(&Ur5::endpoint(&x));
    assert!(d < 1e-6, "{d}");
    let (_, d) = closest_reachable::<Ur5, 6, 3, 3>(&SVector::from([0.3, 0.4, 0.5]));
    assert!(d > 0.05, "{d}");
}

#[test]
fn a_reach_goal_is_an_equilibrium_whose_endpoint_is_the_target() {
    let t = Task::reach_checked::<Arm>(SVector::from([2.0, 6.0])).expect("reachable");
    let r = t.reference(3.0);
    assert_eq!(r.endpoint, SVector::from([2.0, 6.0]));
    assert!((Arm::endpoint(&r.x) - r.endpoint).norm() < 1e-6, "{}", r.x);
    assert!(Arm::f(&r.x, &r.u).norm() < 1e-8 && r.u.norm() < 1e-8);
    for i in 0..5 {
        assert!((Arm::STATE_MIN[i]..=Arm::STATE_MAX[i]).contains(&r.x[i]));
    }
    assert!(t.is_constant() && t.warnings().is_empty());
}

#[test]
fn a_goal_over_named_states_fills_in_the_others() {
    // Turn the UR5's base by 0.5 rad and hold the elbow: the flange follows.
    let t = Task::goal_checked::<Ur5>(&[("q1", 0.5), ("q3", 1.2)]).expect("an equilibrium");
    let r = t.reference(0.0);
    assert_eq!((r.x[3], r.x[4]), (0.5, 1.2));
    assert!((Ur5::endpoint(&r.x) - SVector::from([r.x[0], r.x[1], r.x[2]])).norm() < 1e-6);
    // The free wrist stays where it starts (the closest equilibrium).
    assert!((r.x[5] - Ur5::INITIAL_STATE[5]).abs() < 1e-6, "{}", r.x[5]);
    let mut mask = [false; 6];
    mask[3] = true;
    mask[4] = true;
    assert_eq!(t.measure(), Measure::States(mask));
    // Its error measures the named states only.
    let mut x = r.x;
    x[5] += 1.0;
    x[3] += 0.3;
    assert!((t.error(&x, &Ur5::endpoint(&x), &r) - 0.3).abs() < 1e-12);
}

#[test]
fn bad_goals_are_refused_with_their_reason() {
    let e = Task::<6, 3, 3>::goal_checked::<Ur5>(&[("q9", 0.0)]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "goal: model `ur5_locked` has no state `q9` (states: px, py, pz, q1, q3, q5)"
    );
    let e = Task::<6, 3, 3>::goal_checked::<Ur5>(&[("q3", 3.0)]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "goal: q3 = 3 lies outside its bounds [0.35, 2.4] of model `ur5_locked`"
    );
    let e = Task::<6, 3, 3>::goal_checked::<Ur5>(&[("q1", 0.1), ("q1", 0.2)]).unwrap_err();
    assert_eq!(e.to_string(), "goal: `q1` is named twice");
    // An endpoint state that no joint configuration puts there.
    let e = Task::<5, 3, 2>::goal_checked::<Arm>(&[("px", 7.0), ("py", 0.0)]).unwrap_err();
    assert!(matches!(e, TaskError::GoalUnreachable { .. }), "{e}");
}

#[test]
fn a_reference_table_is_interpolated_held_and_checked() {
    // The arm's endpoint along a short line, given as endpoint states.
    let csv = "t,px,py\n0,0,4\n1,0.5,4.5\n2,1,5\n";
    let t = Task::<5, 3, 2>::reference_checked::<Arm>(csv).expect("reachable");
    assert_eq!(t.default_duration(), 2.0);
    let r = t.reference(0.5);
    assert!((r.x[0] - 0.25).abs() < 1e-12 && (r.x[1] - 4.25).abs() < 1e-12);
    assert_eq!(t.reference(9.0).x[0], 1.0);
    // Every row is solved for the joints: the endpoint states agree with the kinematics.
    let r = t.reference(1.0);
    assert!((Arm::endpoint(&r.x) - SVector::from([0.5, 4.5])).norm() < 1e-3);
    assert!(t.warnings().is_empty(), "{:?}", t.warnings());

    // The same line as endpoint coordinates of the UR5-like naming.
    let csv = "t,endpoint_x,endpoint_y\n0,0,4\n2,1,5\n";
    let t = Task::<5, 3, 2>::reference_checked::<Arm>(csv).expect("reachable");
    assert_eq!(t.measure(), Measure::Endpoint);

    // Faster than the joints can move: a warning naming the line.
    let csv = "t,px,py\n0,0,4\n0.1,1,5\n";
    let t = Task::<5, 3, 2>::reference_checked::<Arm>(csv).expect("reachable");
    assert!(
        t.warnings()
            .iter()
            .any(|w| w.starts_with("reference line 3 (t = 0.1): px must change")),
        "{:?}",
        t.warnings()
    );
}

#[test]
fn bad_reference_tables_name_the_first_bad_line() {
    let err = |csv: &str| {
        Task::<5, 3, 2>::reference_checked::<Arm>(csv)
            .unwrap_err()
            .to_string()
    };
    assert_eq!(
        err("time,px\n0,1\n"),
        "reference line 1: the first column must be `t`, not `time`"
    );
    assert!(err("t,pz\n0,1\n").starts_with("reference line 1: unknown column `pz`: model `three_link_planar` has states px, py, theta1, theta2, theta3 and endpoint coordinates endpoint_x, endpoint_y"));
    assert_eq!(
        err("t,px,py\n0,0,4\n0,0,4\n"),
        "reference line 3: t = 0 does not increase (the row before has t = 0)"
    );
    assert_eq!(
        err("t,px,py\n0,0,4\n1,x,4\n"),
        "reference line 3: `px` = `x` is not a finite number"
    );
    assert_eq!(
        err("t,theta1\n0,2\n1,9\n"),
        "reference line 3: theta1 = 9 lies outside its bounds [1.5707963267948966, 3.141592653589793] of model `three_link_planar`"
    );
    // (3, 7) is inside the endpoint box but out of reach.
    let e = err("t,px,py\n0,0,4\n1,3,7\n");
    assert!(
        e.starts_with("reference line 3 (t = 1): unreachable by model `three_link_planar` within its bounds: the closest reachable endpoint is"),
        "{e}"
    );
    assert_eq!(
        err("t,px\n"),
        "reference line 2: the table has a header but no rows"
    );
}

#[test]
fn a_start_state_is_checked_and_keeps_the_kinematics() {
    let t =
        Task::<5, 3, 2>::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0)).expect("reachable");
    // The joints named move, the endpoint states follow FK.
    let s = t
        .clone()
        .with_start_checked::<Arm>(&[("theta1", 2.0)])
        .expect("inside the box");
    let x = s.initial_state();
    assert_eq!(x[2], 2.0);
    let p = Arm::endpoint(&x);
    assert!((x[0] - p[0]).abs() < 1e-12 && (x[1] - p[1]).abs() < 1e-12);
    assert_ne!(x, t.initial_state());
    for (values, says) in [
        (vec![("theta9", 1.0)], "has no state `theta9`"),
        (
            vec![("theta1", 2.0), ("theta1", 2.1)],
            "`theta1` is named twice",
        ),
        (
            vec![("theta1", 10.0)],
            "theta1 = 10 lies outside its bounds",
        ),
        (vec![("theta1", f64::NAN)], "lies outside its bounds"),
        (vec![("px", 1.0)], "`px` is an endpoint state"),
    ] {
        let e = t
            .clone()
            .with_start_checked::<Arm>(&values)
            .expect_err("refused");
        assert!(matches!(e, TaskError::BadStart(_)), "{e}");
        assert!(
            e.to_string().starts_with("start: ") && e.to_string().contains(says),
            "{e}"
        );
    }
}
