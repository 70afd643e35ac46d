//! A goal that changes while the robot runs ([`Retarget`]): every controller kind (ideal,
//! rti, time-triggered, smooth) on an unstable underactuated robot (the cart-pole,
//! `upright`, then `set_goal(p = 1, theta = 0)` after 1 s) and a nonholonomic one (the
//! unicycle, `park`, then `set_goal(x = −1, y = 1.5, theta = 0)` after 4 s) reaches the new
//! goal within 0.05 in each named state, in a user's own loop; an out-of-box goal and a
//! parameter that is not online are refused with the command line's message, and the
//! controller goes on with its task.

use nalgebra::SVector;
use smooth_mpc_control::controller::{Retarget, RetargetError, rti};
use smooth_mpc_control::prelude::*;
use smooth_mpc_generated::cart_pole::Model as CartPole;
use smooth_mpc_generated::unicycle::Model as Unicycle;

/// Runs `c` on `task` from its start for `seconds`, switching to `goal` at `switch` s;
/// returns the final state.
fn run<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    c: &mut C,
    task: &Task<NX, NU, NPOS>,
    goal: &[(&str, f64)],
    switch: f64,
    seconds: f64,
) -> SVector<f64, NX>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU> + Retarget<NX, NU, NPOS>,
{
    let dt = M::SAMPLE_PERIOD;
    let mut plant = Plant::<M, NX, NU, NPOS>::new(
        task.initial_state(),
        PlantSettings::for_model::<M, NX, NU, NPOS>(Disturbance::None, 0.0, 0),
    );
    let samples = (seconds / dt).round() as usize;
    let at = (switch / dt).round() as usize;
    for k in 0..samples {
        if k == at {
            // Refused goals leave the task as it was.
            let before = c.task().reference(0.0).x;
            let name = M::STATE_NAMES[0];
            let err = c
                .set_goal(&[(name, M::STATE_MAX[0] + 1.0)])
                .expect_err("a goal outside the box");
            assert!(
                matches!(err, RetargetError::Task(_)) && err.to_string().contains("outside"),
                "{err}"
            );
            let err = c
                .set_parameters(&[("mass", 1.0)])
                .expect_err("no online parameter");
            assert!(err.to_string().contains("`mass`"), "{err}");
            assert_eq!(c.task().reference(0.0).x, before);
            c.set_goal(goal).expect("the new goal");
        }
        let a = c.step(k, k as f64 * dt, plant.state());
        plant.step(&a.u, dt).expect("the plant stays finite");
        c.prepare();
    }
    *plant.state()
}

fn every_kind<M, const NX: usize, const NU: usize, const NPOS: usize>(
    task: &str,
    goal: &[(&str, f64)],
    switch: f64,
    seconds: f64,
) where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let task = Task::<NX, NU, NPOS>::named::<M>(task).expect("the model's task");
    let mut finals = Vec::new();
    let mut c = IdealController::<M, NX, NU, NPOS>::for_model(
        task.clone(),
        IdealSettings::for_model::<M, NX, NU, NPOS>(),
    )
    .expect("ideal");
    finals.push((
        "ideal",
        run::<M, _, NX, NU, NPOS>(&mut c, &task, goal, switch, seconds),
    ));
    let mut c = rti::for_model::<M, NX, NU, NPOS>(
        task.clone(),
        IdealSettings::for_model::<M, NX, NU, NPOS>(),
    )
    .expect("rti");
    finals.push((
        "rti",
        run::<M, _, NX, NU, NPOS>(&mut c, &task, goal, switch, seconds),
    ));
    // Its answer one sample late: with the paper's m = 4 it loses the unstable cart-pole
    // with no goal change at all (other_shapes.rs).
    let mut c = TimeTriggeredController::<M, NX, NU, NPOS>::for_model(
        task.clone(),
        TimeTriggeredSettings {
            delay: 1,
            ..TimeTriggeredSettings::for_model::<M, NX, NU, NPOS>()
        },
    )
    .expect("time-triggered");
    finals.push((
        "time-triggered",
        run::<M, _, NX, NU, NPOS>(&mut c, &task, goal, switch, seconds),
    ));
    let mut c = SmoothController::<M, NX, NU, NPOS>::for_model(
        task.clone(),
        SmoothSettings::for_model::<M, NX, NU, NPOS>(),
    )
    .expect("smooth");
    finals.push((
        "smooth",
        run::<M, _, NX, NU, NPOS>(&mut c, &task, goal, switch, seconds),
    ));
    let mut failed = Vec::new();
    for (kind, x) in &finals {
        for &(name, want) in goal {
            let i = M::STATE_NAMES
                .iter()
                .position(|s| *s == name)
                .expect("a state");
            eprintln!("{} {kind}: {name} {:.4} (goal {want})", M::NAME, x[i]);
            if (x[i] - want).abs() > 0.05 {
                failed.push(format!("{kind}: {name} = {} (goal {want})", x[i]));
            }
        }
    }
    assert!(failed.is_empty(), "{}: {failed:?}", M::NAME);
}

#[test]
fn every_controller_kind_of_the_cart_pole_reaches_a_goal_set_while_it_runs() {
    every_kind::<CartPole, 4, 1, 2>("upright", &[("p", 1.0), ("theta", 0.0)], 1.0, 7.0);
}

#[test]
fn every_controller_kind_of_the_unicycle_reaches_a_goal_set_while_it_runs() {
    every_kind::<Unicycle, 3, 2, 2>(
        "park",
        &[("x", -1.0), ("y", 1.5), ("theta", 0.0)],
        4.0,
        14.0,
    );
}

/// A `TaskSchedule` hands each task once, at the first sample at or after its time, the
/// last of several due at one sample; `simulate_retargeted` counts what it took.
#[test]
fn a_task_schedule_hands_each_goal_once_at_its_time() {
    use smooth_mpc_control::controller::retarget::{TaskSchedule, TaskSource};
    let base = Task::<4, 1, 2>::named::<CartPole>("upright").expect("task");
    let mut s = TaskSchedule::<4, 1, 2>::new();
    s.push_goal::<CartPole>(1.0, &[("p", 1.0)], &base)
        .expect("goal");
    s.push_goal::<CartPole>(0.5, &[("p", -1.0)], &base)
        .expect("goal");
    s.push_goal::<CartPole>(0.5, &[("p", 0.5)], &base)
        .expect("goal");
    assert!(s.push_goal::<CartPole>(2.0, &[("p", 99.0)], &base).is_err());
    assert_eq!(s.len(), 3);
    let dt = 0.025;
    let mut got = Vec::new();
    for k in 0..80 {
        if let Some(t) = s.poll(k, k as f64 * dt) {
            assert_eq!(t.name(), "upright", "the run keeps its name");
            got.push((k, t.reference(0.0).x[0]));
        }
    }
    assert_eq!(got, vec![(20, 0.5), (40, 1.0)]);
    let mut ctrl = IdealController::<CartPole, 4, 1, 2>::for_model(
        base.clone(),
        IdealSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("controller");
    let mut plant = Plant::<CartPole, 4, 1, 2>::new(
        base.initial_state(),
        PlantSettings::for_model::<CartPole, 4, 1, 2>(Disturbance::None, 0.0, 0),
    );
    let mut again = TaskSchedule::<4, 1, 2>::new();
    again
        .push_goal::<CartPole>(1.0, &[("p", 1.0), ("theta", 0.0)], &base)
        .expect("goal");
    let run = smooth_mpc_control::sim::simulate_retargeted(
        &mut ctrl,
        &mut plant,
        &base,
        4.0,
        0,
        &Default::default(),
        None,
        &mut again,
    )
    .expect("runs");
    assert_eq!(
        (run.summary.retargets, run.summary.retargets_refused),
        (1, 0)
    );
    assert!(
        run.summary.final_error < 0.05,
        "{}",
        run.summary.final_error
    );
}
