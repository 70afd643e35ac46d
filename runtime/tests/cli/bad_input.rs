//! Bad input to smpc simulate, smpc run and smpc plant-sim: every flag out of its range is
//! a clean error that names it, exits 2 and writes nothing.

use super::*;

#[test]
fn simulate_rejects_bad_input_with_a_clear_message() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let bad_ref = dir.path().join("bad.csv");
    std::fs::write(&bad_ref, "t,px,pz\n0,0,4\n").expect("write");
    let bad_ref = bad_ref.to_str().expect("utf-8").to_owned();
    let cases: [(&[&str], &str); 16] = [
        (
            &[
                "--model",
                "four_link",
                "--task",
                "reach",
                "--controller",
                "smooth",
            ],
            "unknown model `four_link`",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--task",
                "wander",
                "--controller",
                "smooth",
            ],
            "--task wander: model `three_link_planar` has no task `wander` (tasks: reach, track)",
        ),
        (
            &[
                "--model",
                "ur5_locked",
                "--controller",
                "ideal",
                "--goal",
                "q9=0",
            ],
            "--goal: model `ur5_locked` has no state `q9` (states: px, py, pz, q1, q3, q5)",
        ),
        (
            &[
                "--model",
                "ur5_locked",
                "--controller",
                "ideal",
                "--goal",
                "q1=",
            ],
            "`q1=`: `` is not a number",
        ),
        (
            &[
                "--model",
                "ur5_locked",
                "--controller",
                "ideal",
                "--goal",
                "q3=3",
            ],
            "--goal: q3 = 3 lies outside its bounds [0.35, 2.4] of model `ur5_locked`",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--controller",
                "ideal",
                "--goal",
                "px=7,py=0",
            ],
            "--goal: goal px=7,py=0 is not reachable by model `three_link_planar`",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--controller",
                "ideal",
                "--goal",
                "px=1",
                "--target",
                "2,6",
            ],
            "cannot be used with",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--controller",
                "ideal",
                "--reference",
                "/nonexistent/ref.csv",
            ],
            "--reference /nonexistent/ref.csv: No such file",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--controller",
                "ideal",
                "--reference",
                &bad_ref,
            ],
            "reference line 1: unknown column `pz`",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--task",
                "reach",
                "--controller",
                "fast",
            ],
            "invalid value 'fast'",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--task",
                "reach",
                "--controller",
                "ideal",
                "--target",
                "40,6",
            ],
            "lies outside the reachable box",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--task",
                "reach",
                "--controller",
                "smooth",
                "--target",
                "3,7",
            ],
            "is not reachable by model `three_link_planar`",
        ),
        (
            &[
                "--model",
                "ur5_locked",
                "--task",
                "reach",
                "--controller",
                "smooth",
                "--target",
                "0.3,0.4,0.5",
            ],
            "closest reachable endpoint is",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--task",
                "reach",
                "--controller",
                "smooth",
                "--horizon",
                "3",
            ],
            "shorter than --delay-steps 4",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--task",
                "reach",
                "--controller",
                "smooth",
                "--eta",
                "NaN",
            ],
            "must be a finite number",
        ),
        (
            &[
                "--model",
                "three_link_planar",
                "--task",
                "reach",
                "--controller",
                "smooth",
                "--disturbance",
                "uniform",
                "--eta",
                "1.7e308",
            ],
            "the plant state became non-finite at t = 0 s",
        ),
    ];
    for (args, needle) in cases {
        let mut full = vec!["simulate"];
        full.extend_from_slice(args);
        refused(&full, needle, &out);
    }
}

/// `smpc ARGS… --out OUT` fails cleanly: exit 2, `needle` in its message, no panic, no
/// output written.
fn refused(args: &[&str], needle: &str, out: &std::path::Path) {
    let mut full = args.to_vec();
    let o = out.to_str().expect("utf-8");
    full.extend_from_slice(&["--out", o]);
    let r = smpc(&full);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    assert!(!out.exists(), "{args:?} wrote output");
}

#[test]
fn run_and_plant_sim_reject_bad_input() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("rt");
    let o = out.to_str().expect("utf-8");
    let base = ["run", "--model", "three_link_planar", "--task", "reach"];
    let cases: [(&[&str], &str); 6] = [
        (&["--period", "0.05"], "is generated for delta = 0.1 s"),
        // Validated by the library (it was silently raised to 1).
        (&["--max-misses", "0"], "--max-misses 0 must be at least 1"),
        (
            &["--time-scale", "0"],
            "--time-scale 0 must be a positive number",
        ),
        (
            &["--plant", "tcp://x"],
            "expected `sim`, `mujoco` or `udp://HOST:PORT`",
        ),
        (&["--plant", "udp://nonsense"], "not a HOST:PORT address"),
        (&["--inject-solve-delay=-3"], "--inject-solve-delay -3"),
    ];
    for (args, needle) in cases {
        let mut full = base.to_vec();
        full.extend_from_slice(args);
        refused(&full, needle, &out);
    }
    let r = smpc(&[
        "plant-sim",
        "--model",
        "three_link_planar",
        "--listen",
        "127.0.0.1:0",
        "--loss",
        "1.5",
    ]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--loss 1.5 must be a probability"));
    // Nobody listening: a clear error after the HELLO timeout, not a hang or a panic.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port();
    let mut full = base.to_vec();
    let plant = format!("udp://127.0.0.1:{port}");
    full.extend_from_slice(&["--plant", &plant, "--out", o]);
    let r = smpc(&full);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(err.contains("no answer to HELLO"), "{err}");
}

/// `smpc ros2`'s flags are checked before the node joins the network: each bad one is a
/// clean error naming it, with no DDS traffic and no files.
#[test]
fn ros2_rejects_bad_input_before_joining_the_network() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("ros2");
    let o = out.to_str().expect("utf-8");
    let base = ["ros2", "--model", "cart_pole", "--task", "upright"];
    let cases: [(&[&str], &str); 8] = [
        (
            &["--domain-id", "300"],
            "domain id 300 is out of ROS 2's range",
        ),
        (
            &["--state-timeout", "0"],
            "--state-timeout 0: expected a positive number of seconds",
        ),
        (
            &["--max-age=-1"],
            "--max-age -1: expected a positive number of seconds",
        ),
        (&["--joint-names", "p"], "`p`: expected STATE=JOINT"),
        (
            &[
                "--state-topic",
                "joint_states",
                "--joint-names",
                "v=cart_speed",
            ],
            "`v` is not a joint state of the model (its joints: p, theta)",
        ),
        (
            &["--joint-names", "p=slider"],
            "joint names rename the joints of `joint_states`",
        ),
        (
            &["--disturbance", "uniform"],
            "`ros2` drives the plant on the topics",
        ),
        (&["--goal-at", "1:p=1"], "`ros2` takes new goals on ~/goal"),
    ];
    for (args, needle) in cases {
        let mut full = base.to_vec();
        full.extend_from_slice(args);
        refused(&full, needle, &out);
    }
    let r = std::process::Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args([
            "ros2",
            "--model",
            "cart_pole",
            "--task",
            "upright",
            "--out",
            o,
        ])
        .env("ROS_DOMAIN_ID", "abc")
        .output()
        .expect("smpc");
    assert!(String::from_utf8_lossy(&r.stderr).contains("ROS_DOMAIN_ID=abc: not a domain id"));
}

/// Issue 15's CLI values that panicked, aborted, hung or silently succeeded: each is now a
/// clean error (exit 2, a message naming the flag, no panic) and writes nothing.
#[test]
fn every_cli_value_out_of_range_is_a_clean_error() {
    let big = u64::MAX.to_string();
    let m = ["--model", "three_link_planar"];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["simulate", "--controller", "smooth", "--horizon", &big],
            "--horizon",
        ),
        (
            vec!["simulate", "--controller", "smooth", "--duration", "1e9"],
            "--duration",
        ),
        (
            vec!["simulate", "--controller", "smooth", "--duration", "1e300"],
            "--duration",
        ),
        (
            vec![
                "campaign",
                "--task",
                "reach",
                "--controllers",
                "smooth",
                "--runs",
                &big,
            ],
            "--runs",
        ),
        (
            vec![
                "campaign",
                "--task",
                "reach",
                "--controllers",
                "smooth",
                "--runs",
                "2",
                "--jobs",
                "100000",
            ],
            "--jobs",
        ),
        (
            vec![
                "campaign",
                "--task",
                "reach",
                "--controllers",
                "smooth",
                "--runs",
                "2",
                "--seed",
                &big,
            ],
            "--seed",
        ),
        (
            vec![
                "campaign",
                "--task",
                "reach",
                "--controllers",
                "smooth",
                "--runs",
                "3",
                "--shard",
                "5/5",
            ],
            "--shard",
        ),
        (
            vec!["run", "--task", "reach", "--time-scale", "1e-30"],
            "--time-scale",
        ),
        (
            vec!["run", "--task", "reach", "--period", "NaN"],
            "--period",
        ),
        (
            vec!["run", "--task", "reach", "--samples", &big],
            "--samples",
        ),
        (
            vec!["run", "--task", "reach", "--inject-solve-delay", "1e30"],
            "--inject-solve-delay",
        ),
        (
            vec![
                "run",
                "--task",
                "reach",
                "--udp-timeout-ms",
                "1e30",
                "--plant",
                "udp://127.0.0.1:9",
            ],
            "--udp-timeout-ms",
        ),
        (
            vec!["run", "--task", "reach", "--max-misses", "0"],
            "--max-misses",
        ),
    ];
    let dir = tempfile::tempdir().expect("tempdir");
    for (i, (args, flag)) in cases.iter().enumerate() {
        let out = dir.path().join(format!("case{i}"));
        let mut full: Vec<&str> = vec![args[0]];
        full.extend_from_slice(&m);
        full.extend_from_slice(&args[1..]);
        full.extend_from_slice(&["--out", out.to_str().expect("utf-8")]);
        let o = smpc(&full);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{full:?}: {err}");
        assert!(
            err.contains("error") && err.contains(flag),
            "{full:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{full:?}: {err}");
        assert!(!out.exists(), "{full:?} wrote {}", out.display());
    }
    // plant-sim's --idle (it has no --out).
    let o = smpc(&[
        "plant-sim",
        "--model",
        "three_link_planar",
        "--listen",
        "127.0.0.1:0",
        "--idle",
        "1e30",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--idle") && !err.contains("panicked"), "{err}");
}
