//! The controllers' solves on the paper's problem, as the closed loop makes them:
//! generated model evaluation, one cold OCP 1 (SQP to convergence), the solves of the ideal
//! controller (OCP 1, warm) and of the smooth controller (OCP 2, one warm QP) over the reach
//! and track runs, the RTI controller's feedback phase (and, in the table printed first,
//! its whole sample: feedback + preparation), one whole smooth reach run, and the smooth
//! solves on `ur5_locked`.
//!
//! `cargo bench -p smooth-mpc-runtime --bench controllers && cargo xtask bench-table`

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::SVector;
use smooth_mpc_control::model::{DynamicsModel, ModelOps};
use smooth_mpc_runtime::controller::Controller;
use smooth_mpc_runtime::controller::ideal::Ideal;
use smooth_mpc_runtime::controller::smooth::{Linearise, Smooth, SmoothSettings};
use smooth_mpc_runtime::models::three_link_planar::{self as arm, Model as Arm};
use smooth_mpc_runtime::models::ur5_locked::{self as ur5, Model as Ur5};
use smooth_mpc_runtime::ocp::{Ocp1Settings, Ocp1Solver};
use smooth_mpc_runtime::plant::{Plant, PlantSettings};
use smooth_mpc_runtime::sim::simulate;
use smooth_mpc_runtime::task::Task;

use smooth_mpc_tests::arm::{Ocp1Qp as ArmOcp1, Ocp2Qp as ArmOcp2};

smooth_mpc_runtime::models::ur5_locked_qp_layout!(name = Ur5Ocp1, horizon = 30);
smooth_mpc_runtime::models::ur5_locked_qp_layout!(
    name = Ur5Ocp2,
    horizon = 30,
    state_bounds = [3, 4, 5]
);

fn ocp1_settings(dt: f64) -> Ocp1Settings {
    Ocp1Settings {
        dt,
        substeps: smooth_mpc_runtime::dynamics::RK4_SUBSTEPS,
        ..Ocp1Settings::default()
    }
}

fn smooth_settings(dt: f64, eta: f64) -> SmoothSettings {
    SmoothSettings {
        // Both benched models and their layouts are for N = 30.
        horizon: 30,
        m: 4,
        eta,
        linearise: Linearise::Plan,
        ocp1: ocp1_settings(dt),
    }
}

fn plant<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>()
-> Plant<M, NX, NU, NPOS> {
    Plant::new(
        SVector::from(M::INITIAL_STATE),
        PlantSettings {
            substeps: smooth_mpc_runtime::dynamics::RK4_SUBSTEPS,
            ..PlantSettings::default()
        },
    )
}

/// One run of the task from a fresh controller, handing `on_sample` each sample's index,
/// the solve time the controller reports (its own timer; `None` when it solved nothing)
/// and the wall time of its step plus the next sample's preparation phase (RTI's feedback +
/// preparation); stops early when that returns false.
fn run_once<
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    make: &dyn Fn() -> C,
    samples: usize,
    on_sample: &mut dyn FnMut(usize, Option<f64>, f64) -> bool,
) {
    let dt = M::SAMPLE_PERIOD;
    let mut c = make();
    let mut p = plant::<M, NX, NU, NPOS>();
    for k in 0..samples {
        let x = *p.state();
        let start = std::time::Instant::now();
        let a = c.step(k, k as f64 * dt, &x);
        let stepped = start.elapsed();
        let alive = p.step(&a.u, dt).is_ok();
        let start = std::time::Instant::now();
        c.prepare();
        let wall = (stepped + start.elapsed()).as_secs_f64();
        if !on_sample(k, a.solve_time, wall) || !alive {
            return;
        }
    }
}

/// Wall time of each whole sample after the first (step, then the preparation phase of
/// the next: RTI's feedback + preparation) over `runs` runs of the task, sorted.
fn per_sample<
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    make: &dyn Fn() -> C,
    samples: usize,
    runs: usize,
) -> Vec<f64> {
    let mut times = Vec::with_capacity(runs * samples);
    for _ in 0..runs {
        run_once::<M, C, NX, NU, NPOS>(make, samples, &mut |k, _, wall| {
            if k > 0 {
                times.push(wall);
            }
            true
        });
    }
    times.sort_by(f64::total_cmp);
    times
}

/// Total wall time of the next `iters` solves the controller reports while it runs the
/// task (a fresh run starts when one ends).
fn solve_time<
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    make: &dyn Fn() -> C,
    samples: usize,
    iters: u64,
) -> Duration {
    let (mut total, mut count) = (0.0, 0u64);
    while count < iters {
        run_once::<M, C, NX, NU, NPOS>(make, samples, &mut |_, t, _| {
            let Some(t) = t else { return true };
            total += t;
            count += 1;
            count < iters
        });
    }
    Duration::from_secs_f64(total)
}

/// Every solve time of `runs` runs of the task but the first `skip` of each run, sorted.
fn per_solve<
    M: DynamicsModel<NX, NU, NPOS>,
    C: Controller<NX, NU>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    make: &dyn Fn() -> C,
    samples: usize,
    runs: usize,
    skip: usize,
) -> Vec<f64> {
    let mut times = Vec::new();
    for _ in 0..runs {
        let mut seen = 0;
        run_once::<M, C, NX, NU, NPOS>(make, samples, &mut |_, t, _| {
            let Some(t) = t else { return true };
            seen += 1;
            if seen > skip {
                times.push(t);
            }
            true
        });
    }
    times.sort_by(f64::total_cmp);
    times
}

/// Median and p99 of each controller's individual solves over 20 runs of each task, and
/// the ratio smooth / ideal (issue 4's Table 2 analog), printed before criterion's runs.
fn per_solve_medians() {
    let dt = arm::SAMPLE_PERIOD;
    let q = |t: &[f64], f: f64| t[((f * t.len() as f64).ceil() as usize).clamp(1, t.len()) - 1];
    println!("\nper-solve times over 20 closed-loop runs (three_link_planar, N = 30, m = 4)");
    println!(
        "| task | ideal OCP 1 (warm SQP) median | p99 | smooth OCP 2 median | p99 | median ratio smooth / ideal | rti feedback median | p99 | rti whole sample (feedback + preparation) median | p99 |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for (name, task, samples) in [
        (
            "reach",
            Task::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0)).expect("reachable"),
            60,
        ),
        ("track", Task::track_checked::<Arm>().expect("planar"), 40),
    ] {
        // (Warm: the first sample's cold OCP 1 is in `ocp1_cold`.)
        let ideal = per_solve::<Arm, _, 5, 3, 2>(
            &|| {
                Ideal::<Arm, _, 5, 3, 2>::new(ArmOcp1::new(), task.clone(), ocp1_settings(dt))
                    .expect("ok")
            },
            samples,
            20,
            1,
        );
        let smooth = per_solve::<Arm, _, 5, 3, 2>(
            &|| {
                Smooth::<Arm, _, _, 5, 3, 2>::new(
                    ArmOcp2::new(),
                    ArmOcp1::new(),
                    task.clone(),
                    smooth_settings(dt, arm::DISTURBANCE_BOUND),
                )
                .expect("ok")
            },
            samples,
            20,
            0,
        );
        let make_rti = || {
            Ideal::<Arm, _, 5, 3, 2>::new(ArmOcp1::new(), task.clone(), ocp1_settings(dt))
                .expect("ok")
                .real_time_iteration()
        };
        // (The first sample's cold OCP 1 is not an RTI feedback phase.)
        let rti = per_solve::<Arm, _, 5, 3, 2>(&make_rti, samples, 20, 1);
        let sample = per_sample::<Arm, _, 5, 3, 2>(&make_rti, samples, 20);
        println!(
            "| {name} | {:.3} ms | {:.3} ms | {:.3} ms | {:.3} ms | {:.3} | {:.1} µs | {:.1} µs | {:.1} µs | {:.1} µs |",
            1e3 * q(&ideal, 0.5),
            1e3 * q(&ideal, 0.99),
            1e3 * q(&smooth, 0.5),
            1e3 * q(&smooth, 0.99),
            q(&smooth, 0.5) / q(&ideal, 0.5),
            1e6 * q(&rti, 0.5),
            1e6 * q(&rti, 0.99),
            1e6 * q(&sample, 0.5),
            1e6 * q(&sample, 0.99)
        );
    }
    println!();
}

fn benches(c: &mut Criterion) {
    per_solve_medians();
    let x = SVector::<f64, 5>::from(arm::INITIAL_STATE);
    let u = SVector::<f64, 3>::new(0.1, -0.1, 0.05);
    let mut g = c.benchmark_group("model_eval");
    g.bench_function(BenchmarkId::new("f", "three_link_planar"), |b| {
        b.iter(|| Arm::f(black_box(&x), black_box(&u)))
    });
    g.bench_function(BenchmarkId::new("jac_x", "three_link_planar"), |b| {
        b.iter(|| Arm::jac_x(black_box(&x), black_box(&u)))
    });
    g.bench_function(BenchmarkId::new("jac_u", "three_link_planar"), |b| {
        b.iter(|| Arm::jac_u(black_box(&x), black_box(&u)))
    });
    // One shooting stage of OCP 1: the RK4 step with its Jacobians (Gauss–Newton), and
    // with the Lagrangian Hessian of νᵀF as well (the SQP's default).
    let nu = SVector::<f64, 5>::new(150.0, -80.0, 3.0, -2.0, 1.0);
    g.bench_function(
        BenchmarkId::new("rk4_with_jacobians", "three_link_planar"),
        |b| {
            b.iter(|| {
                Arm::rk4_with_jacobians(
                    black_box(&x),
                    black_box(&u),
                    arm::SAMPLE_PERIOD,
                    smooth_mpc_control::dynamics::RK4_SUBSTEPS,
                )
            })
        },
    );
    g.bench_function(
        BenchmarkId::new("rk4_with_hessian", "three_link_planar"),
        |b| {
            b.iter(|| {
                smooth_mpc_control::dynamics::rk4_with_hessian::<Arm, 5, 3, 2>(
                    black_box(&x),
                    black_box(&u),
                    black_box(&nu),
                    arm::SAMPLE_PERIOD,
                    smooth_mpc_control::dynamics::RK4_SUBSTEPS,
                )
            })
        },
    );
    let xu = SVector::<f64, 6>::from(ur5::INITIAL_STATE);
    g.bench_function(BenchmarkId::new("f", "ur5_locked"), |b| {
        b.iter(|| Ur5::f(black_box(&xu), black_box(&u)))
    });
    g.bench_function(BenchmarkId::new("jac_x", "ur5_locked"), |b| {
        b.iter(|| Ur5::jac_x(black_box(&xu), black_box(&u)))
    });
    g.bench_function(BenchmarkId::new("jac_u", "ur5_locked"), |b| {
        b.iter(|| Ur5::jac_u(black_box(&xu), black_box(&u)))
    });
    g.finish();

    let reach = Task::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0)).expect("reachable");
    let dt = arm::SAMPLE_PERIOD;
    let mut g = c.benchmark_group("ocp1_cold");
    // The SQP with its QPs by the Riccati solver, and by Clarabel alone, side by side.
    for (name, clarabel) in [("sqp", false), ("sqp_clarabel", true)] {
        g.bench_function(BenchmarkId::new(name, "three_link_planar"), |b| {
            let mut s = Ocp1Solver::<Arm, _, 5, 3, 2>::new(ArmOcp1::new(), ocp1_settings(dt))
                .expect("layout");
            if clarabel {
                s.clarabel_only();
            }
            Arm::base_data(&mut s.data);
            Arm::set_reference(&mut s.data, &reach, 0.0);
            s.data.x_hat = x;
            b.iter(|| {
                s.cold_start();
                black_box(s.solve())
            })
        });
    }
    g.finish();

    let ideal = |task: Task<5, 3, 2>| {
        move || {
            Ideal::<Arm, _, 5, 3, 2>::new(ArmOcp1::new(), task.clone(), ocp1_settings(dt))
                .expect("ok")
        }
    };
    let smooth = |task: Task<5, 3, 2>| {
        move || {
            Smooth::<Arm, _, _, 5, 3, 2>::new(
                ArmOcp2::new(),
                ArmOcp1::new(),
                task.clone(),
                smooth_settings(dt, arm::DISTURBANCE_BOUND),
            )
            .expect("ok")
        }
    };
    let mut g = c.benchmark_group("closed_loop_solve");
    for (name, task, samples) in [
        ("reach", reach.clone(), 60),
        ("track", Task::track_checked::<Arm>().expect("planar"), 40),
    ] {
        let make = ideal(task.clone());
        g.bench_function(BenchmarkId::new("ocp1_ideal", name), |b| {
            b.iter_custom(|iters| solve_time::<Arm, _, 5, 3, 2>(&make, samples, iters))
        });
        let make = smooth(task.clone());
        g.bench_function(BenchmarkId::new("ocp2_smooth", name), |b| {
            b.iter_custom(|iters| solve_time::<Arm, _, 5, 3, 2>(&make, samples, iters))
        });
        // RTI's feedback phase (its solve time; the first sample's cold OCP 1 among them).
        let make = move || ideal(task.clone())().real_time_iteration();
        g.bench_function(BenchmarkId::new("rti_feedback", name), |b| {
            b.iter_custom(|iters| solve_time::<Arm, _, 5, 3, 2>(&make, samples, iters))
        });
    }
    // UR5: reach a point 0.3 rad of base yaw and 0.2 rad of elbow away.
    let mut x1 = xu;
    x1[3] += 0.3;
    x1[4] += 0.2;
    let ur5_reach = Task::reach_checked::<Ur5>(Ur5::endpoint(&x1)).expect("reachable");
    let make = move || {
        Smooth::<Ur5, _, _, 6, 3, 3>::new(
            Ur5Ocp2::new(),
            Ur5Ocp1::new(),
            ur5_reach.clone(),
            smooth_settings(ur5::SAMPLE_PERIOD, ur5::DISTURBANCE_BOUND),
        )
        .expect("ok")
    };
    g.bench_function(BenchmarkId::new("ocp2_smooth", "ur5_reach"), |b| {
        b.iter_custom(|iters| solve_time::<Ur5, _, 6, 3, 3>(&make, 60, iters))
    });
    g.finish();

    let mut g = c.benchmark_group("closed_loop_run");
    g.sample_size(10);
    let make = smooth(reach.clone());
    g.bench_function(BenchmarkId::new("smooth", "reach_6s"), |b| {
        b.iter(|| {
            let mut c = make();
            let mut p = plant::<Arm, 5, 3, 2>();
            black_box(simulate(&mut c, &mut p, &reach, 6.0, 0).expect("finite"))
        })
    });
    g.finish();
}

criterion_group! {
    name = controller_benches;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    targets = benches
}
criterion_main!(controller_benches);
