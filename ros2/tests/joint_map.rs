//! A JointState as the model's state, on robots of every shape: which states are joints,
//! which are their velocities (read off the dynamics), the endpoint filled in.

use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_generated::{cart_pole, planar_quadrotor, three_link_planar, torque_arm, unicycle};
use smooth_mpc_ros2::JointMap;

fn names(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| (*s).to_owned()).collect()
}

#[test]
fn velocity_states_are_read_off_the_dynamics() {
    let m = JointMap::<4>::of::<cart_pole::Model, 1, 2>();
    assert_eq!(m.joints().collect::<Vec<_>>(), ["p", "theta"]);
    assert_eq!(
        m.velocities().collect::<Vec<_>>(),
        [("v", "p"), ("omega", "theta")]
    );
    let m = JointMap::<4>::of::<torque_arm::Model, 2, 2>();
    assert_eq!(m.joints().collect::<Vec<_>>(), ["q1", "q2"]);
    assert_eq!(
        m.velocities().collect::<Vec<_>>(),
        [("dq1", "q1"), ("dq2", "q2")]
    );
    let m = JointMap::<6>::of::<planar_quadrotor::Model, 2, 2>();
    assert_eq!(m.joints().collect::<Vec<_>>(), ["x", "z", "theta"]);
    assert_eq!(
        m.velocities().collect::<Vec<_>>(),
        [("vx", "x"), ("vz", "z"), ("omega", "theta")]
    );
    // Nonholonomic: x' = v cos(theta) is no state, so every state is a "joint".
    let m = JointMap::<3>::of::<unicycle::Model, 2, 2>();
    assert_eq!(m.joints().collect::<Vec<_>>(), ["x", "y", "theta"]);
    assert_eq!(m.velocities().count(), 0);
}

#[test]
fn a_joint_state_in_any_order_with_extra_joints_is_the_state() {
    let mut m = JointMap::<4>::of::<cart_pole::Model, 1, 2>();
    let x = m
        .state::<cart_pole::Model, 1, 2>(
            &names(&["finger", "theta", "p"]),
            &[9.0, 0.2, -0.5],
            &[9.0, 1.5, 0.3],
        )
        .unwrap();
    assert_eq!(x.as_slice(), [-0.5, 0.2, 0.3, 1.5]);
    // Bound once; a new order binds again.
    let x = m
        .state::<cart_pole::Model, 1, 2>(&names(&["p", "theta"]), &[1.0, 2.0], &[3.0, 4.0])
        .unwrap();
    assert_eq!(x.as_slice(), [1.0, 2.0, 3.0, 4.0]);
}

#[test]
fn endpoint_states_come_from_the_kinematics() {
    type M = three_link_planar::Model;
    let mut m = JointMap::<5>::of::<M, 3, 2>();
    assert_eq!(
        m.joints().collect::<Vec<_>>(),
        ["theta1", "theta2", "theta3"]
    );
    let x = m
        .state::<M, 3, 2>(
            &names(&["theta1", "theta2", "theta3"]),
            &[0.3, -0.2, 0.9],
            &[],
        )
        .unwrap();
    let e = M::endpoint(&x);
    let pos = M::POSITION_STATES.unwrap();
    assert_eq!((x[pos[0]], x[pos[1]]), (e[0], e[1]));
    assert!(e.norm() > 0.1);
    assert_eq!(&x.as_slice()[2..], [0.3, -0.2, 0.9]);
}

#[test]
fn a_missing_joint_or_short_field_is_named() {
    let mut m = JointMap::<4>::of::<cart_pole::Model, 1, 2>();
    let err = m
        .state::<cart_pole::Model, 1, 2>(&names(&["p"]), &[0.0], &[0.0])
        .unwrap_err();
    assert!(matches!(err, smooth_mpc_ros2::JointError::Missing(_)));
    let e = err.to_string();
    assert!(
        e.contains("no joint `theta`") && e.contains("the message names: p"),
        "{e}"
    );
    let e = m
        .state::<cart_pole::Model, 1, 2>(&names(&["p", "theta"]), &[0.0, 0.0], &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("2 names but 0 velocities") && e.contains("v = dp/dt"),
        "{e}"
    );
    let e = m
        .state::<cart_pole::Model, 1, 2>(&names(&["p", "theta"]), &[0.0], &[0.0, 0.0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 names but 1 positions"), "{e}");
}

#[test]
fn joints_can_carry_the_robot_s_names() {
    type M = torque_arm::Model;
    let mut m = JointMap::<4>::of::<M, 2, 2>()
        .renamed(&[
            ("q1".into(), "shoulder".into()),
            ("q2".into(), "elbow".into()),
        ])
        .unwrap();
    assert_eq!(m.joints().collect::<Vec<_>>(), ["shoulder", "elbow"]);
    let x = m
        .state::<M, 2, 2>(&names(&["elbow", "shoulder"]), &[0.5, 0.25], &[2.0, 1.0])
        .unwrap();
    assert_eq!(x.as_slice(), [0.25, 0.5, 1.0, 2.0]);
    let e = JointMap::<4>::of::<M, 2, 2>()
        .renamed(&[("dq1".into(), "x".into())])
        .unwrap_err();
    assert!(
        e.contains("`dq1` is not a joint state") && e.contains("q1, q2"),
        "{e}"
    );
}
