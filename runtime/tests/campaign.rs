//! `smpc campaign` and `campaign-merge` as a user runs them, and the simulator's fault flags.

use std::path::Path;
use std::process::{Command, Output};

fn smpc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args(args)
        .env("CI", "1")
        .output()
        .expect("smpc runs")
}

fn ok(o: &Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("file")).expect("json")
}

/// campaign.csv without the solve-time columns (wall times differ between executions).
fn rows_without_timing(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .expect("csv")
        .lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| !(8..=10).contains(i))
                .map(|(_, c)| c)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

#[test]
fn three_shards_merged_equal_the_unsharded_campaign() {
    let dir = tempfile::tempdir().expect("tempdir");
    let common = [
        "campaign",
        "--model",
        "three_link_planar",
        "--task",
        "reach",
        "--controllers",
        "smooth,time-triggered",
        "--runs",
        "7",
        "--duration",
        "2",
        "--disturbance",
        "uniform",
        "--eta",
        "0.2",
        "--seed",
        "100",
    ];
    let whole = dir.path().join("whole");
    let mut args = common.to_vec();
    args.extend(["--out", whole.to_str().expect("utf-8")]);
    let table = ok(&smpc(&args));
    assert!(table.contains("| smooth | 7 |"), "{table}");
    let mut shards = Vec::new();
    for i in 1..=3 {
        let out = dir.path().join(format!("shard{i}"));
        let shard = format!("{i}/3");
        let mut args = common.to_vec();
        args.extend([
            "--shard",
            &shard,
            "--jobs",
            "1",
            "--out",
            out.to_str().expect("utf-8"),
        ]);
        ok(&smpc(&args));
        shards.push(out);
    }
    let merged = dir.path().join("merged");
    let mut args = vec!["campaign-merge"];
    args.extend(shards.iter().map(|s| s.to_str().expect("utf-8")));
    args.extend(["--out", merged.to_str().expect("utf-8")]);
    ok(&smpc(&args));
    assert_eq!(
        std::fs::read_to_string(merged.join("campaign.json")).expect("merged"),
        std::fs::read_to_string(whole.join("campaign.json")).expect("whole"),
        "campaign.json of the merged shards differs from the unsharded one"
    );
    assert_eq!(
        std::fs::read_to_string(merged.join("envelope.csv")).expect("merged"),
        std::fs::read_to_string(whole.join("envelope.csv")).expect("whole")
    );
    assert_eq!(
        rows_without_timing(&merged.join("campaign.csv")),
        rows_without_timing(&whole.join("campaign.csv"))
    );
    let v = json(&whole.join("campaign.json"));
    assert_eq!(v["seeds"], serde_json::json!([[100, 106]]));
    assert_eq!(v["controllers"]["smooth"]["runs"], 7);
    for f in ["j_distribution", "error_envelope"] {
        for ext in ["png", "svg"] {
            assert!(whole.join(format!("{f}.{ext}")).is_file(), "{f}.{ext}");
        }
    }
    // A shard given twice is refused.
    let twice = dir.path().join("twice");
    let s1 = shards[0].to_str().expect("utf-8");
    let o = smpc(&[
        "campaign-merge",
        s1,
        s1,
        "--out",
        twice.to_str().expect("utf-8"),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("shard 1/3 is given twice"));
    merge_refusals(dir.path(), &common, &shards);
    let o = smpc(&[
        "campaign",
        "--model",
        "three_link_planar",
        "--task",
        "reach",
        "--runs",
        "3",
        "--shard",
        "4/3",
        "--out",
        "/nonexistent",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("'--shard") && err.contains("`4/3`: expected i/n"),
        "{err}"
    );
}

/// One smooth campaign of `runs` seeded runs (`--jobs` all cores): its aggregate.
fn smooth_campaign(task: &str, eta: &str, runs: u64, out: &Path) -> serde_json::Value {
    let runs = runs.to_string();
    let o = smpc(&[
        "campaign",
        "--model",
        "three_link_planar",
        "--task",
        task,
        "--controllers",
        "smooth",
        "--runs",
        &runs,
        "--disturbance",
        "uniform",
        "--eta",
        eta,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    let text = ok(&o);
    eprintln!("{task}, eta {eta}:\n{text}");
    json(&out.join("campaign.json"))["controllers"]["smooth"].clone()
}

/// `runs` uniform runs of each of the paper's tasks at its η: no bound violated, every
/// predicted set contains the real state, no fallback.
fn every_bound_and_every_prediction_kept(runs: u64) {
    let dir = tempfile::tempdir().expect("tempdir");
    for task in ["reach", "track"] {
        let s = smooth_campaign(task, "0.2", runs, &dir.path().join(task));
        assert_eq!(s["runs"], runs);
        assert_eq!(s["runs_with_violation"], 0, "{task}: {s}");
        assert_eq!(s["containment_rate"], 1.0, "{task}: {s}");
        assert!(
            s["predictions"].as_u64().is_some_and(|p| p >= 9 * runs),
            "{task}: {s}"
        );
        assert!(
            s["worst_deviation_ratio"]
                .as_f64()
                .is_some_and(|w| w <= 1.0),
            "{task}: {s}"
        );
        assert_eq!(s["fallbacks"], 0, "{task}: {s}");
    }
}

#[test]
fn two_hundred_uniform_runs_of_smooth_keep_every_bound_and_every_prediction() {
    every_bound_and_every_prediction_kept(200);
}

/// The same over 1000 seeds per task, outside the default suite (CI's time):
/// `cargo test -p smooth-mpc-runtime --test campaign -- --ignored`.
#[test]
#[ignore = "1000-run campaigns: run with `cargo test -p smooth-mpc-runtime --test campaign -- --ignored`"]
fn a_thousand_uniform_runs_of_smooth_keep_every_bound_and_every_prediction() {
    every_bound_and_every_prediction_kept(1000);
}

#[test]
fn twice_the_declared_disturbance_voids_the_guarantee_and_is_measured() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("eta04");
    let o = smpc(&[
        "campaign",
        "--model",
        "three_link_planar",
        "--task",
        "reach",
        "--controllers",
        "smooth",
        "--runs",
        "200",
        "--disturbance",
        "uniform",
        "--eta",
        "0.4",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    let text = ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("exceeds the declared 0.2"), "{err}");
    let s = &json(&out.join("campaign.json"))["controllers"]["smooth"];
    eprintln!("eta 0.4:\n{text}");
    assert_eq!(s["guarantee_void_runs"], 200, "{s}");
    assert!(
        s["containment_rate"].as_f64().is_some_and(|c| c < 1.0),
        "{s}"
    );
    // Inputs are clamped to U whatever happens; state violations are measured, not assumed.
    assert_eq!(s["max_input_violation"], 0.0, "{s}");
}

fn simulate(extra: &[&str], out: &Path) -> serde_json::Value {
    let mut args = vec![
        "simulate",
        "--model",
        "three_link_planar",
        "--task",
        "reach",
        "--controller",
        "smooth",
        "--out",
        out.to_str().expect("utf-8"),
    ];
    args.extend_from_slice(extra);
    ok(&smpc(&args));
    json(&out.join("summary.json"))
}

#[test]
fn each_fault_flag_is_injected_and_handled() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = |n: &str| dir.path().join(n);
    // A NaN measurement never reaches the controller: replaced by the prediction, counted.
    let v = simulate(&["--nan-measurement-at", "10"], &d("nan"));
    assert_eq!(v["bad_measurements"], 1);
    assert_eq!(v["faults"]["nan_measurement_at"], 10);
    assert_eq!(
        (
            v["max_state_violation"].as_f64(),
            v["max_input_violation"].as_f64()
        ),
        (Some(0.0), Some(0.0))
    );
    // A failed solve: the fallback (the previous plan, shifted) runs and is counted.
    let v = simulate(&["--fail-solve-at", "8"], &d("fail"));
    assert_eq!(v["fallbacks"], 1);
    assert_eq!(v["max_state_violation"], 0.0);
    for c in ["ideal", "time-triggered"] {
        let out = d(c);
        let o = smpc(&[
            "simulate",
            "--model",
            "three_link_planar",
            "--task",
            "reach",
            "--controller",
            c,
            "--fail-solve-at",
            "8",
            "--duration",
            "2",
            "--out",
            out.to_str().expect("utf-8"),
        ]);
        ok(&o);
        let s = json(&out.join("summary.json"));
        assert_eq!(s["fallbacks"], 1, "{c}");
        // Failures speak: one line per kind on stderr, and the kinds in summary.json.
        let stderr = String::from_utf8_lossy(&o.stderr);
        let first = if c == "ideal" { 8 } else { 12 };
        assert!(
            stderr.contains(&format!("warning: three_link_planar reach {c}: 1 solve(s) failed with injected failure, the first at sample {first}")),
            "{c}: {stderr}"
        );
        assert_eq!(s["failures"][0]["kind"], "injected failure", "{c}");
        assert_eq!(s["failures"][0]["count"], 1, "{c}");
        assert_eq!(s["failures"][0]["injected"], true, "{c}");
        assert_eq!(s["failed_solves"], 0, "{c}");
    }
    // Measurement noise: the run completes; what it costs is measured.
    let v = simulate(&["--measurement-noise", "0.02"], &d("noise"));
    assert!(v["total_cost"].as_f64().is_some_and(f64::is_finite));
    assert_eq!(v["max_input_violation"], 0.0);
    // A stuck actuator drives the arm into its joint limits: the run completes and reports it.
    let v = simulate(&["--stuck-input-from", "20"], &d("stuck"));
    assert!(
        v["max_state_violation"].as_f64().is_some_and(|x| x > 0.0),
        "{v}"
    );
    assert_eq!(v["faults"]["stuck_input_from"], 20);
    // A disturbance above the declared bound: the summary says the guarantee is void.
    let v = simulate(
        &[
            "--disturbance",
            "uniform",
            "--eta",
            "0.4",
            "--allow-failures",
        ],
        &d("eta"),
    );
    assert_eq!(v["guarantee"]["disturbance_exceeds_design"], true);
    assert_eq!(v["guarantee"]["holds"], false);
    // Bad values are errors.
    let o = smpc(&[
        "simulate",
        "--model",
        "three_link_planar",
        "--task",
        "reach",
        "--controller",
        "smooth",
        "--measurement-noise=-1",
        "--out",
        d("bad").to_str().expect("utf-8"),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--measurement-noise -1"));
    assert!(!d("bad").exists());
}

/// `campaign-merge` refuses, naming each: a missing shard, a truncated or cut shard, a
/// shard of another `--target`, `--linearise` or first seed, and an edited spec; and
/// nothing is written.
fn merge_refusals(dir: &Path, common: &[&str], shards: &[std::path::PathBuf]) {
    let out = dir.join("refused");
    let o = out.to_str().expect("utf-8");
    let s: Vec<&str> = shards.iter().map(|p| p.to_str().expect("utf-8")).collect();
    let refuse = |args: &[&str], want: &str| {
        let mut all = vec!["campaign-merge"];
        all.extend_from_slice(args);
        all.extend(["--out", o]);
        let r = smpc(&all);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: want {want:?} in {err}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    };
    refuse(&[s[0], s[1]], "shard(s) 3/3 missing");
    // Truncated: the last line cut in the middle; cut: the last row removed.
    let copy = |name: &str| {
        let to = dir.join(name);
        std::fs::create_dir_all(&to).expect("mkdir");
        for f in ["campaign.csv", "campaign.json", "envelope.csv"] {
            std::fs::copy(shards[2].join(f), to.join(f)).expect("copy");
        }
        to
    };
    let truncated = copy("truncated");
    let csv = std::fs::read_to_string(truncated.join("campaign.csv")).expect("csv");
    std::fs::write(truncated.join("campaign.csv"), &csv[..csv.len() - 7]).expect("write");
    refuse(
        &[s[0], s[1], truncated.to_str().expect("utf-8")],
        "the file is truncated",
    );
    let cut = copy("cut");
    let keep = csv.trim_end().rfind('\n').expect("rows") + 1;
    std::fs::write(cut.join("campaign.csv"), &csv[..keep]).expect("write");
    refuse(
        &[s[0], s[1], cut.to_str().expect("utf-8")],
        "has 2 runs of time-triggered, expected 3 (seeds 104..107); seed 106 is missing",
    );
    let edited = copy("edited");
    let j = std::fs::read_to_string(edited.join("campaign.json")).expect("json");
    std::fs::write(
        edited.join("campaign.json"),
        j.replacen("\"eta\": 0.2", "\"eta\": 0.1", 1),
    )
    .expect("write");
    refuse(
        &[s[0], s[1], edited.to_str().expect("utf-8")],
        "is not the hash of its `spec`",
    );
    // Shard 3 of other settings.
    for (flag, value) in [
        ("--target", "2,5.9"),
        ("--linearise", "point"),
        ("--seed", "101"),
    ] {
        let other = dir.join(format!("other{}", flag.trim_start_matches('-')));
        let mut args: Vec<&str> = common.to_vec();
        if flag == "--seed" {
            let at = args.iter().position(|a| *a == "--seed").expect("seed");
            args[at + 1] = value;
        } else {
            args.extend([flag, value]);
        }
        args.extend([
            "--shard",
            "3/3",
            "--jobs",
            "1",
            "--out",
            other.to_str().expect("utf-8"),
        ]);
        ok(&smpc(&args));
        refuse(
            &[s[0], s[1], other.to_str().expect("utf-8")],
            "ran another campaign",
        );
    }
}

fn journal_lines(out: &Path) -> usize {
    let staging = out.with_file_name(format!(
        "{}.partial",
        out.file_name().expect("name").to_string_lossy()
    ));
    std::fs::read_to_string(staging.join("journal.jsonl")).map_or(0, |t| t.lines().count())
}

/// A campaign killed by PID halfway resumes from its journal to the result of an
/// uninterrupted one: campaign.json and envelope.csv byte for byte, campaign.csv but for
/// its three wall-time columns (which differ between any two executions). A journal left
/// behind is refused without `--resume`; `--out` with foreign files is refused.
#[test]
fn a_killed_campaign_resumes_to_the_uninterrupted_result() {
    let dir = tempfile::tempdir().expect("tempdir");
    let common = [
        "campaign",
        "--model",
        "cart_pole",
        "--task",
        "upright",
        "--controllers",
        "smooth,ideal",
        "--runs",
        "30",
        "--duration",
        "2",
        "--disturbance",
        "uniform",
        "--jobs",
        "1",
    ];
    let whole = dir.path().join("whole");
    let mut args = common.to_vec();
    args.extend(["--out", whole.to_str().expect("utf-8")]);
    ok(&smpc(&args));
    let killed = dir.path().join("killed");
    let mut args = common.to_vec();
    args.extend(["--out", killed.to_str().expect("utf-8")]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args(&args)
        .env("CI", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("starts");
    // Kill it once a third of its 60 runs are journalled (the head line is the first).
    let started = std::time::Instant::now();
    while journal_lines(&killed) < 21 {
        assert!(started.elapsed().as_secs() < 300, "no progress");
        assert!(
            child.try_wait().expect("wait").is_none(),
            "finished before the kill"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().expect("kill");
    child.wait().expect("reaped");
    let journalled = journal_lines(&killed) - 1;
    assert!(journalled < 60, "{journalled}");
    assert!(!killed.exists(), "a killed campaign left outputs");
    // Without --resume the journal is not overwritten.
    let r = smpc(&args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        err.contains("did not finish: --resume continues it"),
        "{err}"
    );
    // A resume with other settings is refused.
    let mut other = args.clone();
    other.extend(["--eta", "0.005", "--resume"]);
    let r = smpc(&other);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("is of another campaign"), "{err}");
    let mut resume = args.clone();
    resume.push("--resume");
    let r = smpc(&resume);
    let out = ok(&r);
    assert!(out.contains("from the journal"), "{out}");
    eprintln!(
        "killed after {journalled} of 60 runs; resumed: {}",
        out.lines().last().unwrap_or("")
    );
    for f in ["campaign.json", "envelope.csv"] {
        assert_eq!(
            std::fs::read(killed.join(f)).expect("resumed"),
            std::fs::read(whole.join(f)).expect("whole"),
            "{f} of the resumed campaign differs"
        );
    }
    assert_eq!(
        rows_without_timing(&killed.join("campaign.csv")),
        rows_without_timing(&whole.join("campaign.csv"))
    );
    assert_eq!(
        journal_lines(&killed),
        0,
        "the journal outlived the campaign"
    );
    // An --out with other files is not replaced.
    std::fs::write(whole.join("notes.txt"), "mine").expect("write");
    let mut args = common.to_vec();
    args.extend(["--out", whole.to_str().expect("utf-8")]);
    let r = smpc(&args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("holds `notes.txt`, which is not a campaign's file"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(whole.join("notes.txt")).expect("kept"),
        "mine"
    );
}

/// The unicycle past its disc (`avoid`) and past the disc crossing its way (`avoid_moving`)
/// under uniform disturbances at its declared bound: the smooth controller, whose OCP 2
/// tightens the hard constraint by its tube, never lets the plant into the disc in 200
/// seeded runs each, while the ideal controller, whose OCP 1 takes the constraint as it is,
/// does in some (57 and 69 of 200 when measured; the test asks for at least 10), so the
/// disturbance is one that matters. 2 × 400 runs, about 4 s each on 2 cores.
#[test]
fn two_hundred_disturbed_runs_of_smooth_keep_out_of_the_disc_where_ideal_does_not() {
    let dir = tempfile::tempdir().expect("tempdir");
    for task in ["avoid", "avoid_moving"] {
        let out = dir.path().join(task);
        ok(&smpc(&[
            "campaign",
            "--model",
            "unicycle",
            "--task",
            task,
            "--controllers",
            "smooth,ideal",
            "--runs",
            "200",
            "--disturbance",
            "uniform",
            "--out",
            out.to_str().expect("utf-8"),
        ]));
        let c = &json(&out.join("campaign.json"))["controllers"];
        let (smooth, ideal) = (&c["smooth"], &c["ideal"]);
        eprintln!(
            "unicycle {task}: runs into the disc: smooth {} (max {}), ideal {} (max {})",
            smooth["runs_with_constraint_violation"],
            smooth["max_hard_constraint_violation"],
            ideal["runs_with_constraint_violation"],
            ideal["max_hard_constraint_violation"]
        );
        assert_eq!(
            smooth["runs_with_constraint_violation"], 0,
            "{task}: {smooth}"
        );
        assert_eq!(smooth["fallbacks"], 0, "{task}: {smooth}");
        assert!(
            ideal["runs_with_constraint_violation"]
                .as_u64()
                .is_some_and(|n| n >= 10),
            "{task}: {ideal}"
        );
    }
}
