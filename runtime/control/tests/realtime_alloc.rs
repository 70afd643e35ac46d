//! The real-time loop allocates nothing per sample, solves included: a run of 2·S samples
//! allocates no more than a run of S samples (counted on all threads, the solver worker's
//! included). Set-up and the summary allocate the same for both.

use smooth_mpc_control::plant::PlantSettings;
use smooth_mpc_control::scheduler::{self, SchedulerSettings, SimPlant};
use smooth_mpc_tests::{CountingAllocator, arm};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator::new();

/// (allocations inside `scheduler::run`, solves) for a track run of `samples`.
fn run(samples: usize) -> (usize, usize) {
    let task = arm::track();
    let smooth = arm::smooth(task.clone());
    let mut plant = SimPlant {
        plant: arm::plant(PlantSettings {
            substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
            ..PlantSettings::default()
        }),
    };
    let rt = SchedulerSettings {
        time_scale: 20.0,
        ..SchedulerSettings::default()
    };
    let before = GLOBAL.count();
    let (run, _) = scheduler::run(smooth, &mut plant, &task, samples, 0, &rt).expect("runs");
    let n = GLOBAL.count() - before;
    (n, run.summary.solves)
}

#[test]
fn the_real_time_loop_allocates_nothing_per_sample() {
    // Counted on all threads (the solver worker's too), so the test harness's own threads
    // can add a few: the least of two tries of each is kept.
    let (short, short_solves) = run(40).min(run(40));
    let (long, long_solves) = run(80).min(run(80));
    eprintln!(
        "allocations: {short} for 40 samples ({short_solves} solves), {long} for 80 ({long_solves} solves)"
    );
    assert!(
        long_solves >= short_solves + 9,
        "{short_solves} {long_solves}"
    );
    // Preallocated buffers grow nowhere, and the Riccati solves allocate nothing.
    assert!(
        long <= short,
        "{} extra allocations for {} extra solves",
        long - short,
        long_solves - short_solves
    );
}
