//! Fail-safe behaviour of `smpc run` and `smpc plant-sim` as processes (issue 15's kill
//! tests): a plant killed by PID puts the controller in safe mode within `--max-lost`
//! samples and ends the run with exit 1 and its record; a controller killed by PID makes the
//! plant hold the safe input within its watchdog time; a key mismatch, an overload and bad
//! flags are clean errors. The cart-pole (unstable) is the robot. The tests share a lock:
//! they do not compete for the two cores.

use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static CORES: Mutex<()> = Mutex::new(());

const MODEL: &str = "cart_pole";

fn smpc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args(args)
        .output()
        .expect("smpc runs")
}

/// `plant-sim` of the model on a free port: it, its address, its stdout's further lines.
fn plant_sim(extra: &[&str]) -> (Child, String, smooth_mpc_tests::PlantSimLines) {
    let mut args = vec!["--model", MODEL];
    args.extend_from_slice(extra);
    smooth_mpc_tests::plant_sim(env!("CARGO_BIN_EXE_smpc"), &args)
}

/// `smpc run` of the model's `task` at twice real time against `addr`, into `out`.
fn run_args<'a>(task: &'a str, addr: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "run",
        "--model",
        MODEL,
        "--task",
        task,
        "--time-scale",
        "2",
        "--plant",
        addr,
        "--out",
        out,
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    v.extend(extra.iter().map(|s| (*s).to_owned()));
    v
}

fn key_file(dir: &std::path::Path) -> String {
    let path = dir.join("link.key");
    std::fs::write(&path, b"a test key of at least 16 bytes, 40 long\n").expect("write");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    }
    path.to_str().expect("utf-8").to_owned()
}

/// A clean failure: exit 2 (every error's), no panic; its stderr. `context` names the case.
fn failed(o: &Output, context: &str) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{context}: {err}");
    assert!(!err.contains("panicked"), "{context}: {err}");
    err
}

/// `summary.json` of a run directory.
fn summary(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"))
        .expect("json")
}

fn trajectory_rows(dir: &std::path::Path) -> Vec<Vec<String>> {
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).expect("trajectory.csv");
    csv.lines()
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect()
}

#[test]
fn a_killed_plant_puts_the_controller_in_safe_mode_and_ends_the_run_with_its_record() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().expect("tempdir");
    let key = key_file(dir.path());
    let out = dir.path().join("rt");
    let (mut sim, addr, _lines) = plant_sim(&["--key-file", &key]);
    let plant = format!("udp://{addr}");
    // 25 ms periods, 400 samples (10 s): the plant is killed long before the end.
    let run = Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args(run_args(
            "upright",
            &plant,
            out.to_str().expect("utf-8"),
            &["--samples", "400", "--key-file", &key],
        ))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run starts");
    std::thread::sleep(Duration::from_millis(2500));
    sim.kill().expect("kill plant-sim");
    let killed = Instant::now();
    sim.wait().expect("reaped");
    let o = run.wait_with_output().expect("run ends");
    let ended = killed.elapsed();
    let err = failed(&o, "plant killed");
    assert!(!err.contains("unauthenticated"), "keyed, yet warned: {err}");
    assert!(
        err.contains("no valid state from the plant for 10 samples in a row")
            && err.contains("the link is lost"),
        "{err}"
    );
    // "samples S..=K … safe input … from sample F": F − S = max_lost − 1 = 2.
    let since: usize = between(&err, "(samples ", "..=").parse().expect("since");
    let safe_from: usize = between(&err, "applied from sample ", ";")
        .parse()
        .expect("from");
    assert_eq!(safe_from - since, 2, "{err}");
    // The record: every sample up to the error, marked as an error, the safe input (0 N)
    // from `safe_from` on.
    let v = summary(&out);
    assert_eq!(v["status"], "error");
    assert!(
        v["error"]
            .as_str()
            .is_some_and(|e| e.contains("link is lost")),
        "{v}"
    );
    assert_eq!(v["realtime"]["link_safe_samples"], 7);
    let rows = trajectory_rows(&out);
    let u = rows[0].iter().position(|c| c == "F").expect("an F column");
    let data = &rows[1..];
    assert_eq!(data.len(), since + 9, "rows up to the error");
    assert!(
        data[safe_from..]
            .iter()
            .all(|r| r[u].parse::<f64>() == Ok(0.0))
    );
    eprintln!(
        "plant killed at about sample {since} (25 ms periods): safe input from sample {safe_from} (+{} samples = {} ms), run ended {:.0} ms after the kill",
        safe_from - since,
        25 * (safe_from - since),
        ended.as_secs_f64() * 1e3
    );
}

fn between<'a>(s: &'a str, from: &str, to: &str) -> &'a str {
    let start = s.find(from).unwrap_or_else(|| panic!("no {from:?} in {s}")) + from.len();
    let len = s[start..]
        .find(to)
        .unwrap_or_else(|| panic!("no {to:?} in {s}"));
    &s[start..start + len]
}

#[test]
fn a_killed_controller_makes_the_plant_hold_the_safe_input_within_its_watchdog() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("rt");
    let watchdog_ms = 100.0;
    let (sim, addr, lines) = plant_sim(&["--watchdog-ms", "100", "--idle", "1.5"]);
    let plant = format!("udp://{addr}");
    let mut run = Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args(run_args(
            "upright",
            &plant,
            out.to_str().expect("utf-8"),
            &["--samples", "400"],
        ))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("run starts");
    std::thread::sleep(Duration::from_millis(2500));
    run.kill().expect("kill run");
    run.wait().expect("reaped");
    let o = sim.wait_with_output().expect("plant-sim ends after --idle");
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("the watchdog fired 1 time(s)"), "{err}");
    assert!(err.contains("the safe input [0.0] was held"), "{err}");
    assert!(err.contains("unauthenticated"), "{err}");
    let stats: Vec<String> = lines.map(|l| l.expect("utf-8")).collect();
    let json = stats
        .iter()
        .find_map(|l| l.strip_prefix("plant-sim stats: "))
        .expect("a stats line");
    let v: serde_json::Value = serde_json::from_str(json).expect("json");
    assert_eq!(v["watchdog_trips"], 1);
    let latency_ms = 1e3 * v["watchdog_latency_s"].as_f64().expect("latency");
    eprintln!(
        "controller killed: the plant held the safe input {latency_ms:.1} ms after the last valid INPUT (watchdog {watchdog_ms} ms)"
    );
    // Fired after the watchdog time, and within a poll of it (10 % of it) plus scheduling
    // slack on a loaded machine.
    assert!(latency_ms >= watchdog_ms, "{latency_ms}");
    assert!(latency_ms <= watchdog_ms + 100.0, "{latency_ms}");
}

#[test]
fn a_key_mismatch_is_a_clean_error_with_a_record() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().expect("tempdir");
    let key = key_file(dir.path());
    let out = dir.path().join("rt");
    let (mut sim, addr, _lines) = plant_sim(&["--key-file", &key, "--idle", "5"]);
    let plant = format!("udp://{addr}");
    let o = smpc(
        &run_args(
            "upright",
            &plant,
            out.to_str().expect("utf-8"),
            &["--samples", "20"],
        )
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>(),
    );
    sim.kill().expect("kill");
    sim.wait().expect("reaped");
    let err = failed(&o, "key mismatch");
    assert!(
        err.contains("no answer to HELLO within 2 s") && err.contains("--key-file"),
        "{err}"
    );
    let v = summary(&out);
    assert_eq!(v["status"], "error");
}

#[test]
fn an_overloaded_run_fails_unless_allowed() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("rt");
    let o = out.to_str().expect("utf-8");
    // 10 µs periods: far below a solve. (The unicycle: the cart-pole's safe input lets the
    // pole fall, its states then leave the box and end the run as a lost link, as above.)
    let args = [
        "run",
        "--model",
        "unicycle",
        "--task",
        "park",
        "--time-scale",
        "10000",
        "--samples",
        "200",
        "--out",
        o,
    ];
    let err = failed(&smpc(&args), "overload");
    assert!(
        err.contains("overloaded") && err.contains("--allow-overload"),
        "{err}"
    );
    // The files are written before the verdict.
    assert!(out.join("summary.json").is_file());
    let mut allowed = args.to_vec();
    allowed.push("--allow-overload");
    let r = smpc(&allowed);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{err}");
    assert!(err.contains("warning: unicycle park: overloaded"), "{err}");
}

#[test]
fn bad_link_flags_are_clean_errors_that_write_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("rt");
    let o = out.to_str().expect("utf-8");
    let short = dir.path().join("short.key");
    std::fs::write(&short, b"too short\n").expect("write");
    let short = short.to_str().expect("utf-8");
    let base = [
        "run",
        "--model",
        MODEL,
        "--task",
        "upright",
        "--samples",
        "5",
        "--out",
        o,
    ];
    let cases: [(&[&str], &str); 6] = [
        (&["--key-file", short], "needs --plant udp://"),
        (
            &["--plant", "udp://127.0.0.1:9", "--key-file", short],
            "9 bytes, at least 16",
        ),
        (&["--max-lost", "0"], "--max-lost 0 must be at least 1"),
        (
            &["--max-silence", "3"],
            "--max-silence 3 must be more than max_lost",
        ),
        (
            &["--state-tolerance", "NaN"],
            "--state-tolerance NaN must be",
        ),
        (&["--state-tolerance=-1"], "--state-tolerance -1 must be"),
    ];
    for (extra, want) in cases {
        let mut args = base.to_vec();
        args.extend_from_slice(extra);
        let err = failed(&smpc(&args), &format!("{extra:?}"));
        assert!(err.contains(want), "{extra:?}: want {want:?} in {err}");
        assert!(!out.exists(), "{extra:?} wrote output");
    }
    for (watchdog, want) in [
        ("0", "--watchdog-ms 0 must be"),
        ("NaN", "--watchdog-ms NaN must be"),
        ("1e30", "--watchdog-ms (s)"),
    ] {
        let r = smpc(&[
            "plant-sim",
            "--model",
            MODEL,
            "--listen",
            "127.0.0.1:0",
            "--watchdog-ms",
            watchdog,
        ]);
        let err = failed(&r, watchdog);
        assert!(err.contains(want), "{watchdog}: want {want:?} in {err}");
    }
}

#[test]
fn plant_sim_starts_where_the_named_task_starts() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("rt");
    let (mut sim, addr, _lines) = plant_sim(&["--task", "swing_up", "--idle", "5"]);
    let plant = format!("udp://{addr}");
    let o = Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args(run_args(
            "swing_up",
            &plant,
            out.to_str().expect("utf-8"),
            &["--samples", "20", "--allow-overload"],
        ))
        .output()
        .expect("run");
    sim.kill().expect("kill");
    sim.wait().expect("reaped");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = trajectory_rows(&out);
    let theta = rows[0]
        .iter()
        .position(|c| c == "theta")
        .expect("theta column");
    assert_eq!(rows[1][theta].parse::<f64>(), Ok(3.0), "{:?}", rows[1]);
    // An unknown task is a clean error.
    let r = smpc(&[
        "plant-sim",
        "--model",
        MODEL,
        "--listen",
        "127.0.0.1:0",
        "--task",
        "nope",
    ]);
    let err = failed(&r, "--task nope");
    assert!(err.contains("--task nope"), "{err}");
}
