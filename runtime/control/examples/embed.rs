//! Embedding the smooth controller in your own loop: build it for a model from the
//! model's defaults, then read the state, step, apply — here against the project's
//! simulated UR5 (a 3-D endpoint), standing in for your robot driver.
//!
//! `cargo run -p smooth-mpc-control --example embed`

use smooth_mpc_control::prelude::*;
use smooth_mpc_generated::ur5_locked::{self as ur5, Model as Ur5};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // A reachable 3-D target: the endpoint of a joint configuration inside the bounds.
    let goal = SVector::<f64, 6>::from(ur5::INITIAL_STATE)
        + SVector::from([0.0, 0.0, 0.0, 0.3, -0.2, 0.2]);
    let task = Task::reach_checked::<Ur5>(Ur5::endpoint(&goal))?;

    // The model's defaults (its horizon, m = 4, its declared η), then one change.
    let mut settings = SmoothSettings::for_model::<Ur5, _, _, _>();
    settings.m = 2;
    let mut ctrl = ur5::Smooth::for_model(task.clone(), settings)?;
    let guarantee = ctrl.guarantee().expect("the smooth controller has a tube");
    println!(
        "robust guarantee: holds = {}, r_m = {:.4}",
        guarantee.holds, guarantee.r_m
    );

    // Your robot: here the simulator at the model's initial state.
    let plant_settings = PlantSettings::for_model::<Ur5, _, _, _>(Disturbance::Uniform, 0.01, 7);
    let mut robot = Plant::<Ur5, _, _, _>::new(SVector::from(ur5::INITIAL_STATE), plant_settings);

    let dt = ur5::SAMPLE_PERIOD;
    let mut fallbacks = 0;
    for k in 0..40 {
        let x = *robot.state(); // read the state at t_k
        let action = ctrl.step(k, k as f64 * dt, &x); // never panics; a failed solve is counted
        fallbacks += usize::from(action.fallback());
        robot.step(&action.u, dt)?; // apply u over [t_k, t_k+1)
    }
    let error = (Ur5::endpoint(robot.state()) - task.endpoint_reference(0.0)).norm();
    println!("after 40 samples: endpoint error {error:.4} m, {fallbacks} fallbacks");
    Ok(())
}
