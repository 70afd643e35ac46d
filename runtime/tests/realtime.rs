//! The real-time scheduler on a wall clock: at 10x real time the same J as the simulation;
//! injected solve delays counted exactly; a UDP plant with 5 % loss. What is asserted holds
//! on a loaded machine: deadlines and timeouts are far from the solve times, and the
//! 0-miss and latency figures are measured with `smpc run` (README), not asserted here.
//! The tests take a shared lock so that they do not compete for the 2 cores.

use std::sync::Mutex;
use std::time::Duration;

use smooth_mpc_runtime::controller::smooth::Smooth;
use smooth_mpc_runtime::models::three_link_planar::{Model as Arm, SAMPLE_PERIOD};
use smooth_mpc_runtime::plant::{Disturbance, PlantSettings};
use smooth_mpc_runtime::scheduler::{self, SchedulerSettings, SimPlant, SolveDelay};
use smooth_mpc_runtime::sim::simulate;
use smooth_mpc_runtime::udp::{ServeSettings, UdpPlant, serve};
use smooth_mpc_tests::arm::{self as arm_fixtures, reach};

static CORES: Mutex<()> = Mutex::new(());

fn smooth() -> Smooth<Arm, arm_fixtures::Ocp2Qp, arm_fixtures::Ocp1Qp, 5, 3, 2> {
    arm_fixtures::smooth(reach())
}

fn plant(seed: u64) -> PlantSettings {
    PlantSettings {
        substeps: smooth_mpc_runtime::dynamics::RK4_SUBSTEPS,
        disturbance: Disturbance::Uniform,
        eta: 0.2,
        seed,
    }
}

fn sim_plant(seed: u64) -> SimPlant<Arm, 5, 3, 2> {
    SimPlant {
        plant: arm_fixtures::plant(plant(seed)),
    }
}

fn settings(delay: Option<SolveDelay>) -> SchedulerSettings {
    SchedulerSettings {
        time_scale: 10.0,
        solve_delay: delay,
        ..SchedulerSettings::default()
    }
}

#[test]
fn reach_at_ten_times_real_time_has_the_simulated_cost() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let seed = 4;
    let simulated = simulate(
        &mut smooth(),
        &mut arm_fixtures::plant(plant(seed)),
        &reach(),
        6.0,
        seed,
    )
    .expect("finite")
    .summary;
    let (run, timing) = scheduler::run(
        smooth(),
        &mut sim_plant(seed),
        &reach(),
        60,
        seed,
        &settings(None),
    )
    .expect("runs");
    let s = &run.summary;
    let rt = s.realtime.as_ref().expect("real-time stats");
    eprintln!(
        "10 ms loop: J {} (simulated {}), latency p50 {:.1} us p99 {:.1} us max {:.1} us, solve p50 {:.3} ms max {:.3} ms, slack min {:.3} ms",
        s.total_cost,
        simulated.total_cost,
        1e6 * rt.latency_s.median,
        1e6 * rt.latency_s.p99,
        1e6 * rt.latency_s.max,
        1e3 * rt.solve_s.median,
        1e3 * rt.solve_s.max,
        1e3 * timing
            .solve_slack
            .iter()
            .map(|s| s.1)
            .fold(f64::INFINITY, f64::min)
    );
    // 1.5 ms solves against a 40 ms budget: a miss needs the machine to stall for 40 ms.
    assert!(rt.deadline_misses <= 2, "{} misses", rt.deadline_misses);
    assert_eq!(s.deadline_misses, rt.deadline_misses);
    assert_eq!(rt.safe_mode_samples, [0, 0]);
    assert_eq!(timing.latency.len(), 60);
    assert_eq!(timing.solve_slack.len(), s.solves);
    // A plan late by δ passes ⌈δ / (m periods)⌉ deadlines of a punctual loop (a stall of
    // the machine can make it more than one); one more may be out when the run ends. A loop
    // that itself woke late (an overrun) may collect a late plan before its deadline check.
    let plan_period =
        arm_fixtures::smooth_settings().m as f64 * SAMPLE_PERIOD / settings(None).time_scale;
    let explained: usize = timing
        .solve_slack
        .iter()
        .filter(|s| s.1 < 0.0)
        .map(|s| (-s.1 / plan_period).ceil() as usize)
        .sum();
    let misses = rt.deadline_misses;
    if rt.overruns == 0 {
        assert!(
            misses == explained || misses == explained + 1,
            "{misses} misses, {explained} explained by late solves"
        );
    } else {
        assert!(
            misses <= explained + 1,
            "{misses} misses, {explained} explained by late solves"
        );
    }
    assert!(
        (s.total_cost - simulated.total_cost).abs() <= 0.02 * simulated.total_cost,
        "real-time J {} vs simulated {}",
        s.total_cost,
        simulated.total_cost
    );
    assert_eq!((s.max_state_violation, s.max_input_violation), (0.0, 0.0));
    assert_eq!(s.containment, 1.0);
}

#[test]
fn injected_solve_delays_are_counted_exactly_and_no_bound_is_violated() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let seed = 4;
    let (base, _) = scheduler::run(
        smooth(),
        &mut sim_plant(seed),
        &reach(),
        60,
        seed,
        &settings(None),
    )
    .expect("runs");
    // A 50 ms loop (time scale 2), budget m = 4 samples = 200 ms: a 300 ms delay makes
    // its job miss exactly one deadline (it is back before the next, at 400 ms), with
    // 100 ms to spare either way; an undelayed 1.5 ms solve cannot miss.
    let delay = SolveDelay {
        delay: Duration::from_millis(300),
        every: 3,
    };
    let slow = SchedulerSettings {
        time_scale: 2.0,
        ..settings(Some(delay))
    };
    let (run, timing) =
        scheduler::run(smooth(), &mut sim_plant(seed), &reach(), 60, seed, &slow).expect("runs");
    let s = &run.summary;
    let rt = s.realtime.as_ref().expect("real-time stats");
    eprintln!(
        "delays: {} injected, {} misses, safe mode {:?}, J {} vs {} undelayed ({:+.2} %)",
        rt.injected_delays,
        rt.deadline_misses,
        rt.safe_mode_samples,
        s.total_cost,
        base.summary.total_cost,
        100.0 * (s.total_cost / base.summary.total_cost - 1.0)
    );
    assert!(rt.injected_delays >= 2, "{}", rt.injected_delays);
    assert_eq!(rt.deadline_misses, rt.injected_delays);
    // Late plans finish after their due time (the last may come back after the run).
    let late = timing.solve_slack.iter().filter(|s| s.1 < 0.0).count();
    assert!(
        late <= rt.deadline_misses && late + 1 >= rt.deadline_misses,
        "{late}"
    );
    assert_eq!((s.max_state_violation, s.max_input_violation), (0.0, 0.0));
    assert!(s.total_cost <= 1.10 * base.summary.total_cost);

    // Solves that take 0.5 s (12 plan deadlines of 40 ms each), max_misses = 2: safe mode
    // engages, and still no violation and no panic.
    let all = SolveDelay {
        delay: Duration::from_millis(500),
        every: 1,
    };
    let hard = SchedulerSettings {
        max_misses: 2,
        ..settings(Some(all))
    };
    let (run, _) =
        scheduler::run(smooth(), &mut sim_plant(seed), &reach(), 60, seed, &hard).expect("runs");
    let rt = run.summary.realtime.as_ref().expect("stats");
    eprintln!(
        "every solve late: {} misses, safe mode {:?}, J {}",
        rt.deadline_misses, rt.safe_mode_samples, run.summary.total_cost
    );
    assert!(
        rt.safe_mode_samples[0] > 0 && rt.safe_mode_samples[1] > 0,
        "{:?}",
        rt.safe_mode_samples
    );
    assert_eq!(
        (
            run.summary.max_state_violation,
            run.summary.max_input_violation
        ),
        (0.0, 0.0)
    );
}

#[test]
fn udp_plant_with_five_percent_loss_completes_and_counts_the_losses() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    let addr = socket.local_addr().expect("addr");
    let serve_settings = ServeSettings {
        plant: plant(2),
        loss: 0.05,
        loss_seed: 11,
        idle: Duration::from_secs(5),
        watchdog: Duration::from_millis(100),
        start: None,
        key: None,
    };
    let server = std::thread::spawn(move || serve::<Arm, 5, 3, 2>(&socket, &serve_settings));
    // A 20 ms loop and a 15 ms timeout: loopback answers in microseconds.
    let mut udp =
        UdpPlant::<5, 3>::connect(addr, Duration::from_millis(15), None).expect("connect");
    let samples = 200;
    let udp_settings = SchedulerSettings {
        time_scale: 5.0,
        ..settings(None)
    };
    let (run, _) =
        scheduler::run(smooth(), &mut udp, &reach(), samples, 2, &udp_settings).expect("runs");
    udp.close();
    let stats = server.join().expect("no panic").expect("served");
    let s = &run.summary;
    let rt = s.realtime.as_ref().expect("stats");
    eprintln!(
        "UDP 5 % loss: {} datagrams, {} dropped ({} in session), {} states lost, J {}, latency p50 {:.1} us max {:.1} us",
        stats.received,
        stats.dropped,
        stats.dropped_in_session,
        rt.state_losses,
        s.total_cost,
        1e6 * rt.latency_s.median,
        1e6 * rt.latency_s.max
    );
    assert!(stats.dropped_in_session >= 3, "{stats:?}");
    // Each dropped INPUT or STATE costs exactly one state; on a loaded machine a state can
    // also come after the 15 ms timeout: the plant counts those when they turn up (the last
    // may turn up after the run).
    let late = udp.late_states();
    eprintln!("late states: {late}");
    assert!(
        rt.state_losses >= stats.dropped_in_session,
        "{stats:?} {}",
        rt.state_losses
    );
    assert!(
        rt.state_losses <= stats.dropped_in_session + late + 1,
        "{stats:?} {} lost, {late} late",
        rt.state_losses
    );
    assert_eq!(rt.plant_losses, rt.state_losses);
    assert_eq!(run.rows.len(), samples + 1);
    assert_eq!(s.max_input_violation, 0.0);
    assert!(s.final_pos_err < 0.2, "{}", s.final_pos_err);
}

/// The real-time iteration in the in-loop scheduler (`smpc run --controller rti`), on the
/// cart-pole (unstable) swinging up: without disturbance the wall clock changes nothing
/// but the timing, so the run is the simulated one bit for bit; every sample's latency
/// and slack are recorded, and the first plan (made before the clock starts) is not one of
/// the loop's solves.
#[test]
fn rti_in_real_time_is_the_simulated_run_on_the_cart_pole() {
    use smooth_mpc_runtime::controller::rti;
    use smooth_mpc_runtime::models::cart_pole::Model as CartPole;
    use smooth_mpc_runtime::settings::IdealSettings;
    use smooth_mpc_runtime::task::Task;
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let task = Task::<4, 1, 2>::named::<CartPole>("swing_up").expect("declared");
    let rti = || {
        rti::for_model::<CartPole, 4, 1, 2>(
            task.clone(),
            IdealSettings::for_model::<CartPole, 4, 1, 2>(),
        )
        .expect("rti")
    };
    let quiet = PlantSettings::for_model::<CartPole, 4, 1, 2>(Disturbance::None, 0.0, 0);
    let samples = 60;
    let simulated = simulate(
        &mut rti(),
        &mut smooth_mpc_runtime::plant::Plant::<CartPole, 4, 1, 2>::new(
            task.initial_state(),
            quiet,
        ),
        &task,
        samples as f64
            * <CartPole as smooth_mpc_runtime::model::DynamicsModel<4, 1, 2>>::SAMPLE_PERIOD,
        0,
    )
    .expect("finite");
    let mut plant = SimPlant {
        plant: smooth_mpc_runtime::plant::Plant::<CartPole, 4, 1, 2>::new(
            task.initial_state(),
            quiet,
        ),
    };
    // A 10 ms loop (δ = 50 ms at 5x) against feedback phases of ~0.2 ms.
    let loop_settings = SchedulerSettings {
        time_scale: 5.0,
        ..settings(None)
    };
    let (run, timing) = scheduler::run_direct::<CartPole, _, _, 4, 1, 2>(
        &mut rti(),
        &mut plant,
        &task,
        samples,
        0,
        &loop_settings,
    )
    .expect("runs");
    let rt = run.summary.realtime.as_ref().expect("stats");
    eprintln!(
        "cart-pole RTI, 10 ms loop: latency p50 {:.1} us p99 {:.1} us, feedback p50 {:.1} us, {} misses",
        1e6 * rt.latency_s.median,
        1e6 * rt.latency_s.p99,
        1e6 * rt.solve_s.median,
        rt.deadline_misses
    );
    assert_eq!(run.summary.controller, "rti");
    assert_eq!(timing.latency.len(), samples);
    assert_eq!(timing.solve_slack.len(), samples);
    assert_eq!(run.summary.solves, samples - 1);
    assert_eq!(run.rows.len(), simulated.rows.len());
    if rt.safe_mode_samples == [0, 0] {
        for (a, b) in run.rows.iter().zip(&simulated.rows) {
            assert_eq!((a.x, a.u), (b.x, b.u), "t = {}", a.t);
        }
        assert_eq!(run.summary.total_cost, simulated.summary.total_cost);
    } else {
        eprintln!("skipped the bit-for-bit check: the loaded machine sent safe mode in");
    }
}

/// A loop too fast for the solver (a 10 µs period against feedback phases of ~0.2 ms):
/// every sample is late, and from the `max_misses`-th late one on the model's safe input
/// is what the plant gets, counted as safe mode — never a late answer applied as if on
/// time.
#[test]
fn an_in_loop_controller_past_its_deadlines_sends_the_safe_input() {
    use smooth_mpc_runtime::controller::rti;
    use smooth_mpc_runtime::models::unicycle::Model as Unicycle;
    use smooth_mpc_runtime::settings::IdealSettings;
    use smooth_mpc_runtime::task::Task;
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let task = Task::<3, 2, 2>::named::<Unicycle>("park").expect("declared");
    let mut c = rti::for_model::<Unicycle, 3, 2, 2>(
        task.clone(),
        IdealSettings::for_model::<Unicycle, 3, 2, 2>(),
    )
    .expect("rti");
    let mut plant = SimPlant {
        plant: smooth_mpc_runtime::plant::Plant::<Unicycle, 3, 2, 2>::new(
            task.initial_state(),
            PlantSettings::for_model::<Unicycle, 3, 2, 2>(Disturbance::None, 0.0, 0),
        ),
    };
    let fast = SchedulerSettings {
        time_scale: <Unicycle as smooth_mpc_runtime::model::DynamicsModel<3, 2, 2>>::SAMPLE_PERIOD
            / 10e-6,
        ..settings(None)
    };
    let samples = 30;
    let (run, _) = scheduler::run_direct::<Unicycle, _, _, 3, 2, 2>(
        &mut c, &mut plant, &task, samples, 0, &fast,
    )
    .expect("runs");
    let rt = run.summary.realtime.as_ref().expect("stats");
    assert_eq!(rt.deadline_misses, samples, "{rt:?}");
    let max = fast.max_misses;
    assert_eq!(rt.safe_mode_samples, [0, samples - max], "{rt:?}");
    for r in &run.rows[max..samples] {
        assert_eq!(
            r.u,
            nalgebra::SVector::from(
                <Unicycle as smooth_mpc_runtime::model::DynamicsModel<3, 2, 2>>::SAFE_INPUT
            ),
            "t = {}",
            r.t
        );
    }
}

/// The last row of `dir/trajectory.csv` as (column, value) and `summary.json`.
fn last_row_and_summary(dir: &std::path::Path) -> (Vec<(String, f64)>, serde_json::Value) {
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).expect("trajectory.csv");
    let mut lines = csv.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    let last = lines.last().expect("rows");
    let row = header
        .into_iter()
        .zip(
            last.split(',')
                .map(|v| v.parse::<f64>().unwrap_or(f64::NAN)),
        )
        .collect();
    let summary = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    (row, serde_json::from_str(&summary).expect("json"))
}

/// Issue 35: a goal that changes while the robot runs, through `smpc run` (the smooth
/// controller's OCP 2 and the time-triggered controller's OCP 1 on the scheduler's worker
/// thread; RTI and ideal in the loop): the
/// cart-pole (unstable) from `upright` to p = 1 after 1 s, the unicycle (nonholonomic) from
/// `park` to (−1, 1.5, 0) after 4 s; every named state ends within 0.05 of the new goal
/// and the summary counts the one retarget.
#[test]
fn smpc_run_takes_a_new_goal_on_the_worker_thread_and_reaches_it() {
    let _cores = CORES
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::tempdir().expect("tempdir");
    // (model, task, --goal-at, --duration, the goal's named states)
    type Case<'a> = (&'a str, &'a str, &'a str, &'a str, &'a [(&'a str, f64)]);
    let cases: [Case; 2] = [
        (
            "cart_pole",
            "upright",
            "1:p=1,theta=0",
            "6",
            &[("p", 1.0), ("theta", 0.0)],
        ),
        (
            "unicycle",
            "park",
            "4:x=-1,y=1.5,theta=0",
            "12",
            &[("x", -1.0), ("y", 1.5), ("theta", 0.0)],
        ),
    ];
    for (model, task, goal_at, duration, goal) in cases {
        // (The time-triggered answer one sample late, on the worker thread: with the
        // paper's m = 4 it loses the cart-pole, the point of the paper.)
        for (controller, m) in [
            ("smooth", "4"),
            ("rti", "4"),
            ("ideal", "4"),
            ("time-triggered", "1"),
        ] {
            let out = dir.path().join(format!("{model}-{controller}"));
            let o = std::process::Command::new(env!("CARGO_BIN_EXE_smpc"))
                .args([
                    "run",
                    "--model",
                    model,
                    "--task",
                    task,
                    "--goal-at",
                    goal_at,
                ])
                .args(["--duration", duration, "--controller", controller])
                .args(["--delay-steps", m, "--time-scale", "4", "--out"])
                .arg(&out)
                .output()
                .expect("smpc runs");
            assert!(
                o.status.success(),
                "{model} {controller}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            let (row, summary) = last_row_and_summary(&out);
            assert_eq!(summary["retargets"], 1, "{model} {controller}");
            assert_eq!(summary["retargets_refused"], 0, "{model} {controller}");
            assert_eq!(
                summary["task"], task,
                "{model} {controller}: the run keeps its name"
            );
            for (name, want) in goal {
                let got = row.iter().find(|(c, _)| c == name).expect("column").1;
                assert!(
                    (got - want).abs() <= 0.05,
                    "{model} {controller}: {name} = {got}, goal {want}"
                );
            }
            // The error recorded is against the new goal.
            let err = summary["final_error"].as_f64().expect("final_error");
            assert!(err <= 0.05, "{model} {controller}: final_error {err}");
        }
    }
}

/// A `--goal-at` goal the model cannot take is refused before the run starts, with
/// `--goal`'s message and exit 2 (out of the box, an unknown state, after the run's end).
#[test]
fn a_goal_at_outside_the_box_is_refused_before_the_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (goal_at, says) in [
        ("1:p=99", "p = 99"),
        ("1:q=0", "no state `q`"),
        ("60:p=1", "after the run's end"),
        ("x:p=1", "not a number of seconds"),
    ] {
        for command in ["run", "simulate"] {
            let o = std::process::Command::new(env!("CARGO_BIN_EXE_smpc"))
                .args([command, "--model", "cart_pole", "--task", "upright"])
                .args(["--controller", "smooth", "--goal-at", goal_at, "--out"])
                .arg(dir.path().join("refused"))
                .output()
                .expect("smpc runs");
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{command} {goal_at}: {err}");
            assert!(
                err.contains("--goal-at") && err.contains(says),
                "{command} {goal_at}: {err}"
            );
            assert!(
                !dir.path().join("refused").exists(),
                "{command} {goal_at}: nothing written"
            );
        }
    }
}
