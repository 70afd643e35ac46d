//! The examples run as their users would run them: `embed` steps the smooth controller in
//! its own loop to the goal, `realtime` runs the scheduler against a plant of its own.
//! `cargo test` builds the examples beside this test's binary.

use std::path::PathBuf;
use std::process::Command;

fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>/deps");
    let bin = dir.join("examples").join(name);
    assert!(
        bin.exists(),
        "{} is missing: a whole `cargo test` (not `--test examples` alone) builds the examples first",
        bin.display()
    );
    bin
}

fn run(name: &str) -> String {
    let out = Command::new(example(name)).output().expect("spawn");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "example {name} failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{name}: {stdout}");
    stdout
}

#[test]
fn embed_reaches_its_goal() {
    let out = run("embed");
    assert!(out.contains("robust guarantee: holds = true"), "{out}");
    let err: f64 = out
        .split("endpoint error ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no endpoint error in {out}"));
    assert!(err < 0.01, "the UR5 did not reach its goal: {err} m");
    assert!(out.contains(", 0 fallbacks"), "{out}");
}

#[test]
fn realtime_runs_the_scheduler_against_its_own_plant() {
    let out = run("realtime");
    assert!(
        out.contains("30 samples in real time: final error"),
        "{out}"
    );
}
