//! The peer comparison end to end, timing aside: the `smpc-peers` driver exports the paper's
//! problems, both halves solve them once (`peers time`, `bench/peers.py time` with the
//! project's venv), and every solver — Riccati, Clarabel-rs, Clarabel-Python, OSQP,
//! CasADi + IPOPT — reaches the reference optimum within the 1e-6 that
//! `cargo xtask bench-peers` requires before it reports a time.

use std::path::PathBuf;
use std::process::Command;

use smooth_mpc_codegen::generate::Paths;
use smooth_mpc_codegen::peers::{self, Timing};
use smooth_mpc_codegen::venv;

/// The bench driver `smpc-peers`, which cargo builds for this test.
fn peers_example() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_smpc-peers"))
}

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().expect("spawn");
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn every_peer_reaches_the_reference_optimum_on_the_exported_problems() {
    let paths = Paths::workspace();
    let python = venv::ensure(&paths.root).expect("the pinned venv");
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path().display().to_string();
    let bin = peers_example();
    run(Command::new(&bin).args(["export", &d]));
    run(Command::new(&bin).args(["time", &d, "0", "1"]));
    run(Command::new(&python)
        .arg(paths.root.join("bench").join("peers.py"))
        .args(["time", &d, "0", "1"]));
    let read = |name: &str| -> Vec<Timing> {
        let text = std::fs::read_to_string(dir.path().join(name)).expect(name);
        serde_json::from_str(&text).expect(name)
    };
    let mut round = read("rust-0.json");
    round.extend(read("python-0.json"));
    let rows = peers::aggregate(&[round]);
    for r in &rows {
        eprintln!(
            "{:48} {:16} gap {:?} failures {} iterations {:.1}",
            r.solver, r.problem, r.gap, r.failures, r.iterations
        );
    }
    for solver in [
        "smooth-mpc Riccati IPM",
        "clarabel-py defaults",
        "osqp-py (eps 1e-7, polished, warm-started)",
        "casadi + ipopt (mumps, exact Hessian)",
        "casadi + fatrop (exact Hessian, structure detected)",
        "smooth-mpc SQP (Riccati QPs)",
        "smooth-mpc SQP (Clarabel QPs)",
    ] {
        assert!(
            rows.iter().any(|r| r.solver == solver),
            "{solver} missing from the results"
        );
    }
    assert!(rows.len() >= 14, "{} rows", rows.len());
    for r in &rows {
        assert!(
            r.valid(),
            "{} on {}: gap {:?}, {} failures",
            r.solver,
            r.problem,
            r.gap,
            r.failures
        );
    }
    // The formulation without the endpoint rows has the all-bounds one's optimum.
    let all_bounds = rows
        .iter()
        .find(|r| r.problem == "ocp2_all_bounds")
        .expect("all-bounds row");
    assert!(all_bounds.gap.is_some_and(|g| g <= 1e-7), "{all_bounds:?}");
}

/// One closed loop of `bench-peers` (`smpc-peers TASK DIR`, then `bench/nmpc_track.py DIR
/// TASK`): its directory (kept alive by the guard), the project's loops (`TASK.json`) and the
/// NMPC peers' (`nmpc.json` for track, `nmpc-TASK.json` otherwise).
fn closed_loop(task: &str) -> (tempfile::TempDir, serde_json::Value, serde_json::Value) {
    let paths = Paths::workspace();
    let python = venv::ensure(&paths.root).expect("the pinned venv");
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path().display().to_string();
    run(Command::new(peers_example()).args([task, &d]));
    let table = run(Command::new(&python)
        .arg(paths.root.join("bench").join("nmpc_track.py"))
        .args([d.as_str(), task]));
    eprintln!("{table}");
    let read = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.path().join(name)).expect(name))
            .expect(name)
    };
    let nmpc = if task == "track" {
        "nmpc.json".to_owned()
    } else {
        format!("nmpc-{task}.json")
    };
    let (project, peers) = (read(&format!("{task}.json")), read(&nmpc));
    (dir, project, peers)
}

/// The total_cost of the project's controller `name` in a loop of [`closed_loop`].
fn project_cost(project: &serde_json::Value, name: &str) -> f64 {
    project["total_cost"]
        .as_array()
        .and_then(|a| a.iter().find(|p| p[0] == name))
        .and_then(|p| p[1].as_f64())
        .unwrap_or_else(|| panic!("{name} J"))
}

/// Issue 14: the track task's ideal total_cost within 3 % of an NMPC with the same stage
/// cost and no terminal set (CasADi + IPOPT, `bench/nmpc_track.py`), and the NMPC with the
/// project's own terminal set reproducing the ideal controller's loop (the same plant, cost
/// and reference: within 1 %, the SQP's and IPOPT's optima apart).
#[test]
fn the_ideal_track_cost_is_within_3_percent_of_an_nmpc_without_terminal_set() {
    let (_dir, track, nmpc) = closed_loop("track");
    let ideal = project_cost(&track, "ideal");
    let j = |name: &str| {
        assert_eq!(nmpc[name]["failures"], 0, "{name}: IPOPT failed");
        nmpc[name]["total_cost"].as_f64().expect(name)
    };
    let best = j("no terminal set, terminal cost P").min(j("no terminal set, stage cost at N"));
    assert!(
        ideal <= 1.03 * best,
        "ideal J {ideal} vs NMPC without terminal set {best}: ratio {}",
        ideal / best
    );
    let same = j("terminal set");
    assert!(
        (ideal - same).abs() <= 1e-2 * same,
        "the same OCP in the same loop: ideal J {ideal} vs IPOPT's {same}"
    );
    // fatrop on the same NLP converges to IPOPT's loop (issue 16: every peer in closed loop).
    let fatrop = j("terminal set, fatrop");
    assert!(
        (fatrop - same).abs() <= 1e-6 * same,
        "fatrop's loop J {fatrop} vs IPOPT's {same}"
    );
    // Warm solve times of every loop, the project's three controllers and the peers.
    for (name, v) in nmpc.as_object().expect("nmpc.json") {
        for key in ["solve_median_s", "solve_p99_s"] {
            let t = v[key].as_f64().unwrap_or(f64::NAN);
            assert!(t > 0.0 && t < 10.0, "{name}: {key} {t}");
        }
    }
    let names: Vec<&str> = track["solve_time_s"]
        .as_array()
        .expect("solve_time_s")
        .iter()
        .map(|t| {
            assert!(t[1].as_f64().unwrap_or(0.0) > 0.0 && t[2].as_f64() >= t[1].as_f64());
            t[0].as_str().expect("name")
        })
        .collect();
    assert_eq!(names, ["ideal", "rti", "smooth"]);
}

/// Issue 16: the reach task in closed loop. Every loop converges. The project's ideal loop,
/// IPOPT's and fatrop's solve the same OCP 1 each sample, so their total_cost agree to
/// 1e-6. Every loop reports warm solve times.
#[test]
fn the_reach_loop_of_every_solver_is_the_same_loop() {
    let (_dir, reach, nmpc) = closed_loop("reach");
    assert_eq!(reach["task"], "reach");
    let ideal = project_cost(&reach, "ideal");
    for name in ["terminal set", "terminal set, fatrop"] {
        assert_eq!(nmpc[name]["failures"], 0, "{name} failed");
        let j = nmpc[name]["total_cost"].as_f64().expect(name);
        assert!(
            (j - ideal).abs() <= 1e-6 * ideal,
            "{name}: J {j} vs the ideal loop's {ideal}"
        );
        assert!(nmpc[name]["solve_p99_s"].as_f64().unwrap_or(0.0) > 0.0);
    }
    assert_eq!(
        reach["solve_time_s"].as_array().map(Vec::len),
        Some(3),
        "{reach}"
    );
}
