//! The real-time scheduler against a plant of your own: implement [`RtPlant`] for your
//! robot driver (read the state of sample k, apply an input), and the scheduler runs the
//! smooth controller on the wall clock with OCP 2 on its own thread, deadline misses
//! handled and counted.
//!
//! `cargo run -p smooth-mpc-control --example realtime`

use smooth_mpc_control::prelude::*;
use smooth_mpc_control::scheduler::{self, PlantIoError, RtPlant, SchedulerSettings};
use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};

/// A stand-in robot driver: the simulated arm, whose actuators saturate at 90 % of the
/// model's input bounds (a plant that is not quite the model).
struct MyRobot {
    sim: Plant<Arm, 5, 3, 2>,
}

impl RtPlant<5, 3> for MyRobot {
    fn read(&mut self, _k: usize) -> Result<SVector<f64, 5>, PlantIoError> {
        Ok(*self.sim.state())
    }

    fn apply(&mut self, _k: usize, u: &SVector<f64, 3>) -> Result<(), PlantIoError> {
        let limit = 0.9 * arm::INPUT_MAX[0];
        let u = u.map(|v| v.clamp(-limit, limit));
        self.sim.step(&u, arm::SAMPLE_PERIOD)?;
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let task = Task::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0))?;
    let ctrl = arm::Smooth::for_model(task.clone(), SmoothSettings::for_model::<Arm, _, _, _>())?;
    let mut robot = MyRobot {
        sim: Plant::new(
            SVector::from(arm::INITIAL_STATE),
            PlantSettings::for_model::<Arm, _, _, _>(Disturbance::None, 0.0, 0),
        ),
    };
    // The 0.1 s loop every 20 ms (five times faster than real time), 30 samples.
    let settings = SchedulerSettings {
        time_scale: 5.0,
        ..SchedulerSettings::default()
    };
    let (run, _timing) = scheduler::run(ctrl, &mut robot, &task, 30, 0, &settings)?;
    let rt = run
        .summary
        .realtime
        .as_ref()
        .expect("a real-time run records its timing");
    println!(
        "30 samples in real time: final error {:.4}, {} deadline misses, safe mode {}+{} samples, latency p99 {:.1} µs",
        run.summary.final_pos_err,
        rt.deadline_misses,
        rt.safe_mode_samples[0],
        rt.safe_mode_samples[1],
        1e6 * rt.latency_s.p99
    );
    Ok(())
}
