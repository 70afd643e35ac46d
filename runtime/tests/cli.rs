//! `smpc models` and `smpc check` as a user runs them.

use std::process::{Command, Output};

use smooth_mpc_generated as models;

#[path = "cli/bad_input.rs"]
mod bad_input;

fn smpc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args(args)
        .output()
        .expect("smpc runs")
}

/// `summary.json` of the run written to `out`.
fn summary_json(out: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("json"))
        .expect("valid")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn models_lists_every_model_with_its_dims() {
    let o = smpc(&["models"]);
    assert!(o.status.success());
    let out = stdout(&o);
    for m in models::MODELS {
        let line = out
            .lines()
            .find(|l| l.split_whitespace().next() == Some(m.name))
            .unwrap_or_else(|| panic!("{} missing:\n{out}", m.name));
        let cols: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(
            cols[1..4],
            [m.nx.to_string(), m.nu.to_string(), m.npos.to_string()],
            "{line}"
        );
    }
    assert!(out.contains("three_link_planar") && out.contains("ur5_locked"));
    // A model's reference-table task is listed with its header and rows.
    assert!(
        out.contains("task shuttle (reference t,p,theta with 5 rows, 9 s)"),
        "{out}"
    );
    // … and a task's own start state.
    assert!(
        out.contains("task swing_up (goal p=0,theta=0, from theta=3, 8 s)"),
        "{out}"
    );
}

/// `smpc check` designs the tube where the controller does (the first task's goal), names
/// its kind and says why the guarantee is void, in text and JSON.
#[test]
fn check_says_which_tube_and_why_the_guarantee_is_void() {
    let o = smpc(&["check", "--model", "torque_arm"]);
    assert!(o.status.success());
    let out = stdout(&o);
    for needle in [
        "tube (m = 4, first-order): K by DARE at the goal of task hold_tip",
        "Theorem 1 (34), paper's form:",
        "Theorem 1 (34), closed loop:",
        "VOID for the declared eta: no tube with the certified box-wide constants fits",
    ] {
        assert!(out.contains(needle), "lacks {needle:?}:\n{out}");
    }
    let o = smpc(&["check", "--model", "unicycle", "--json"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("json");
    assert_eq!(v["tube_kind"], "certified");
    assert_eq!(v["design_point"], "goal of task avoid");
    assert_eq!(v["invariant"], serde_json::Value::Null);
    let why = v["void_reason"].as_str().expect("a reason");
    assert!(why.contains("controllable in 2 of 3 directions"), "{why}");
}

#[test]
fn check_json_reports_the_generated_constants() {
    for m in models::MODELS {
        let o = smpc(&["check", "--model", m.name, "--json"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("one JSON object");
        assert_eq!(v["model"], m.name);
        assert_eq!(v["nx"], m.nx);
        assert_eq!(v["nu"], m.nu);
        for (k, b) in [
            ("l1", m.bounds.l1),
            ("l2", m.bounds.l2),
            ("eta_r", m.bounds.eta_r),
        ] {
            assert_eq!(v[k]["certified"].as_f64(), Some(b.certified), "{k}");
            assert_eq!(v[k]["sampled"].as_f64(), Some(b.sampled), "{k}");
        }
    }
}

#[test]
fn check_text_shows_certified_and_sampled() {
    let o = smpc(&["check", "--model", "three_link_planar"]);
    assert!(o.status.success());
    let out = stdout(&o);
    let b = models::three_link_planar::BOUNDS;
    for needle in [
        "nx = 5, nu = 3",
        "l1",
        "l2",
        "eta_R",
        &format!("{:.4e}", b.l1.certified),
        &format!("{:.4e}", b.l1.sampled),
    ] {
        assert!(out.contains(needle), "lacks {needle:?}:\n{out}");
    }
}

#[test]
fn unknown_model_is_a_clear_error() {
    let o = smpc(&["check", "--model", "four_link"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("unknown model `four_link`")
            && err.contains(
                "cart_pole, panda, planar_quadrotor, three_link_planar, torque_arm, unicycle, ur5_locked, ur5_urdf"
            ),
        "{err}"
    );
    assert!(o.stdout.is_empty());
}

/// A goal over named states and a reference table, on models with other endpoints: the
/// run reaches them, and its summary says what the error measured.
#[test]
fn goals_and_references_drive_any_model() {
    let dir = tempfile::tempdir().expect("tempdir");
    // `smpc simulate ARGS --out DIR/name`, its summary.json.
    let summary = |name: &str, args: &[&str]| -> serde_json::Value {
        let out = dir.path().join(name);
        let mut full = vec!["simulate", "--controller", "ideal"];
        full.extend_from_slice(args);
        full.extend_from_slice(&["--out", out.to_str().expect("utf-8")]);
        let r = smpc(&full);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let text = std::fs::read_to_string(out.join("summary.json")).expect("summary");
        serde_json::from_str(&text).expect("json")
    };
    let s = summary(
        "goal",
        &[
            "--model",
            "ur5_locked",
            "--goal",
            "q1=0.5,q3=1.2",
            "--duration",
            "4",
        ],
    );
    assert_eq!(s["task"], "goal");
    assert_eq!(s["error_on"], "q1,q3");
    let e = s["final_error"].as_f64().expect("number");
    assert!(e <= 1e-2, "final error {e}");
    assert_eq!(s["max_state_violation"], 0.0);

    let table = dir.path().join("line.csv");
    std::fs::write(&table, "t,px,py\n0,0,4\n2,1,5\n").expect("write");
    let table = table.to_str().expect("utf-8");
    let s = summary(
        "reference",
        &[
            "--model",
            "three_link_planar",
            "--reference",
            table,
            "--duration",
            "3",
        ],
    );
    assert_eq!(s["task"], "reference");
    assert_eq!(s["error_on"], "px,py");
    let e = s["final_error"].as_f64().expect("number");
    assert!(e <= 1e-2, "final error {e}");
}

#[test]
fn simulate_writes_the_run_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let o = smpc(&[
        "simulate",
        "--model",
        "three_link_planar",
        "--task",
        "reach",
        "--controller",
        "smooth",
        "--duration",
        "1",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).expect("csv");
    let header = csv.lines().next().expect("header");
    assert_eq!(
        header,
        "t,px,py,theta1,theta2,theta3,omega1,omega2,omega3,ref_x,ref_y,pos_err,stage_cost,solve_time_s"
    );
    assert_eq!(csv.lines().count(), 1 + 11, "header + samples 0..=10");
    let v = summary_json(&out);
    for k in [
        "model",
        "task",
        "controller",
        "seed",
        "final_pos_err",
        "rms_pos_err",
        "total_cost",
        "max_state_violation",
        "max_input_violation",
        "solves",
        "deadline_misses",
        "terminal_slack_used",
    ] {
        assert!(v.get(k).is_some(), "summary lacks `{k}`");
    }
    for k in ["median", "p99", "max"] {
        assert!(v["solve_time_s"][k].as_f64().is_some(), "solve_time_s.{k}");
    }
    assert_eq!(v["controller"], "smooth");
    // The tube of the declared eta = 0.2 does not fit the arm's bounds: said on stderr and
    // in the summary, and the run still completes.
    assert_eq!(v["guarantee"]["holds"], false);
    assert_eq!(v["guarantee"]["tube_fits"], false);
    assert!(v["guarantee"]["r_m"].as_f64().is_some_and(|r| r > 0.0));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("robust guarantee is VOID"), "{err}");
    assert_plots(&out);
}

/// The four plots exist as a decodable PNG and an SVG document each.
fn assert_plots(dir: &std::path::Path) {
    for name in ["trajectory", "error", "cost", "inputs"] {
        let png = std::fs::read(dir.join(format!("{name}.png"))).expect("png");
        assert!(
            png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 10_000,
            "{name}.png: {} bytes",
            png.len()
        );
        let svg = std::fs::read_to_string(dir.join(format!("{name}.svg"))).expect("svg");
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{name}.svg"
        );
        assert!(svg.contains("<polyline"), "{name}.svg has no curve");
    }
}

#[test]
fn the_ideal_controller_has_no_guarantee_entry() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let o = smpc(&[
        "simulate",
        "--model",
        "three_link_planar",
        "--task",
        "track",
        "--controller",
        "ideal",
        "--duration",
        "0.5",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = summary_json(&out);
    assert!(v["guarantee"].is_null());
    assert!(!String::from_utf8_lossy(&o.stderr).contains("VOID"));
}

/// The demo's figures are bit-identical to the reference run recorded in
/// `runtime/tests/golden/demo.json` (made by `make_demo_golden.py`; remade when the stage
/// cost became ‖x − x_ref‖²_Q + ‖u − u_ref‖²_R, which moved `stage_cost` and `total_cost` by
/// at most 2.4e-16 relative, states and inputs bit-identical, and when the smooth
/// controller's K moved to the task's goal, which moved reach/smooth's J from 8.50822 to
/// 8.50865, and when its predicted-set radius became the closed-loop one, which moved the
/// smooth runs' J to 8.50826 (reach) and from 1.41734 to 1.41709 (track), and when dual
/// mode took the goal's LQR gain instead of the tube's, which moved reach/smooth's J to
/// 8.48743 and its final error from 8.5e-2 to 1.2e-8, and when the tightening stopped
/// short of x̂ and the reference, which moved track/smooth's J to 1.41785, and when the
/// guarantee gained its `tube` field (`"certified"` here; every number unchanged), and when
/// the tightening stopped short of the plan OCP 2 is linearised along too, which moved
/// reach/smooth's J to 8.40729 and track/smooth's to 1.31569 (ideal and time-triggered
/// bit-identical until here), and when a cold OCP 1 always tried both of its first guesses,
/// which moved track/ideal's J from 1.31831 to 1.31822 (the other figures below 1e-9), and when
/// summaries gained `status` and `error` (every number unchanged), and when OCP 1's QPs moved
/// to the Riccati solver (Clarabel the backup), which moved track/ideal's J from 1.31819 to
/// 1.32031 and reach/time-triggered's and track/time-triggered's by 2e-7 and 4e-8 relative
/// (ideal reach and the smooth runs below 1e-10), and when the RTI controller joined the demo
/// (its two runs added, the others unchanged), and when OCP 2's tightening kept room for the
/// candidate from x̂ rather than for the shifted plan itself, which moved the smooth runs' J
/// by 1e-16 and 3e-12 relative (reach/smooth's final error 1.1173455e-8 → 1.1173474e-8), and
/// when the Riccati solver's stage kernel changed its rounding (fixed-size Cholesky, H_uu⁻¹
/// as L⁻ᵀL⁻¹), which moved every J by less than 1e-10 relative but track/ideal's, from
/// 1.32031 to 1.31885: its SQP stops at the iteration limit on the last 16 samples, and
/// where it stops follows the rounding, and when OCP 1's QPs took the Lagrangian Hessian
/// (the SQP converging in 3–5 iterations there) and RTI the advanced step, which moved
/// track/ideal's J from 1.318850 to 1.313903 (IPOPT's and fatrop's optimum), track/rti's
/// from 1.313932 to the same 1.313903 (its terminal slack used at 40 samples, not 27),
/// track/time-triggered's from 3.443995 to 3.442756 (its OCP 1 converging too), and every
/// other J by less than 1e-9 relative, and when the Riccati solver's factorisation took the
/// square-root form and its box rows a flat layout of the bounded components alone, which
/// moved every J by less than 2e-12 relative and the 4.5e-11 final errors of reach/ideal
/// and reach/rti in their fifth digit, and when OCP 1's second-order correction became an
/// option, off, which moved the ideal, rti and time-triggered J by less than 2e-13, and when
/// the classic recursion became the default again through the same stage kernel, which
/// moved every J by less than 7e-13, and when OCP 1's QPs started warm from the Riccati
/// solver's last answer, the Lagrangian Hessian took the one-sub-step RK4 map's curvature
/// and RTI's QP a 1e-6 tolerance, which moved track/rti's J from 1.3139029 to 1.3139836
/// (6e-5 relative; the ideal controller's 1.3139029) and reach/rti's by 4e-8, every other
/// J by less than 2e-9, and time-triggered's input was clamped to the box as the ideal
/// controller's is, and when RTI kept its stage Hessians for 2 samples, its K₀ refined to
/// the QP's own tolerance and the warm start kept the terminal cone's slack, which moved
/// track/rti's J to 1.3139569 (4e-5 above the ideal controller's) and reach/rti's by 3e-7,
/// every other J by less than 1e-9, and when the Riccati solver's step bound took the rows'
/// reciprocals (1/α = max −Δs/s, −Δλ/λ, a few ulps from the ratio test), which moved every
/// J by less than 1e-10 relative (track/ideal's by 9.6e-11, the others below 2e-14) and
/// the 4.5e-11 and 1.1e-8 final errors of the reach runs in their fifth and sixth digits, and
/// when the Riccati solver updated its residuals along each step, factored H_uu as LDLᵀ
/// and fed forward through H_uu⁻¹, which moved every J by less than 7e-10 relative
/// (track/smooth's by 6.6e-10, track/ideal's by 1.3e-10, the reach runs' below 1e-12) and
/// the reach runs' final errors in their fifth and sixth digits, every count unchanged):
/// every summary field but the wall-clock
/// `solve_time_s` and `preparation_time_s` (RTI's, added with every number unchanged), the
/// `retargets` counts (0; added with every number unchanged), and
/// every trajectory value (a hash of `trajectory.csv` without those columns).
fn assert_matches_the_reference(run: &std::path::Path, key: &str) {
    let golden: serde_json::Value =
        serde_json::from_str(include_str!("golden/demo.json")).expect("golden");
    let want = &golden[key];
    let mut have: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).expect("summary"))
            .expect("json");
    let summary = have.as_object_mut().expect("object");
    summary.remove("solve_time_s");
    // RTI's preparation times are wall clock too; `null` for the other controllers.
    let preparation = summary
        .remove("preparation_time_s")
        .expect("preparation_time_s");
    assert_eq!(
        preparation.is_null(),
        !key.ends_with("/rti"),
        "{key}: preparation_time_s {preparation}"
    );
    if !preparation.is_null() {
        let (median, max) = (&preparation["median"], &preparation["max"]);
        let (median, max) = (median.as_f64().expect("median"), max.as_f64().expect("max"));
        assert!(median > 0.0 && max >= median, "{key}: {preparation}");
    }
    // Added with every number unchanged: a demo run takes no new goal.
    for count in ["retargets", "retargets_refused"] {
        assert_eq!(
            summary.remove(count),
            Some(serde_json::json!(0)),
            "{key}: {count}"
        );
    }
    assert_eq!(
        &have, &want["summary"],
        "{key}: summary.json differs from the reference"
    );
    let csv = std::fs::read_to_string(run.join("trajectory.csv")).expect("trajectory");
    let rows: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
    let drop = rows[0]
        .iter()
        .position(|c| *c == "solve_time_s")
        .expect("solve_time_s column");
    // RTI's `preparation_time_s` column (the last) is wall clock too.
    let last = rows[0].len() - 1;
    let prepared = rows[0][last] == "preparation_time_s";
    assert_eq!(prepared, key.ends_with("/rti"), "{key}: {:?}", rows[0]);
    let mut stripped = String::new();
    for r in &rows {
        let kept: Vec<&str> = r
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != drop && !(prepared && *i == last))
            .map(|(_, c)| *c)
            .collect();
        stripped.push_str(&kept.join(","));
        stripped.push('\n');
    }
    assert_eq!(
        // (`make_demo_golden.py` computes the same FNV-1a 64.)
        smooth_mpc_runtime::campaign::fnv1a64(stripped.as_bytes()),
        want["trajectory_fnv1a64"].as_str().expect("hash"),
        "{key}: trajectory.csv differs from the reference"
    );
}

#[test]
fn demo_prints_the_table_and_writes_comparison_plots() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("demo");
    let o = smpc(&["demo", "--out", out.to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = stdout(&o);
    for task in ["reach", "track"] {
        for c in ["ideal", "time-triggered", "smooth", "rti"] {
            assert!(
                text.lines()
                    .any(|l| l.starts_with(&format!("| {task} | {c} |"))),
                "no row for {task}/{c}:\n{text}"
            );
            let run = out.join(task).join(c);
            assert!(run.join("summary.json").is_file(), "{}", run.display());
            assert_plots(&run);
            assert_matches_the_reference(&run, &format!("{task}/{c}"));
        }
        assert_plots(&out.join(task));
        // The comparison plots carry one curve per controller (and the reference).
        let svg = std::fs::read_to_string(out.join(task).join("error.svg")).expect("svg");
        for colour in ["#1F77B4", "#D62728", "#2CA02C"] {
            assert_eq!(
                svg.matches(&format!("stroke=\"{colour}\"")).count(),
                2,
                "{colour}: one curve and one legend mark"
            );
        }
    }
}

#[test]
fn a_bad_plot_font_is_a_clear_error_before_anything_is_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    let not_a_font = dir.path().join("font.ttf");
    std::fs::write(&not_a_font, "not a font").expect("write");
    let out = dir.path().join("run");
    let o = Command::new(env!("CARGO_BIN_EXE_smpc"))
        .env("SMPC_FONT", &not_a_font)
        .args([
            "simulate",
            "--model",
            "three_link_planar",
            "--task",
            "reach",
            "--controller",
            "ideal",
            "--duration",
            "0.3",
            "--out",
            out.to_str().expect("utf-8"),
        ])
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("SMPC_FONT=") && err.contains("not a TrueType/OpenType font"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists(), "wrote output");
}

#[test]
fn run_against_plant_sim_over_udp_writes_the_run_files_and_latency() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("rt");
    let (mut sim, addr, mut lines) = smooth_mpc_tests::plant_sim(
        env!("CARGO_BIN_EXE_smpc"),
        &[
            "--model",
            "three_link_planar",
            "--loss",
            "0.05",
            "--idle",
            "20",
        ],
    );
    let o = smpc(&[
        "run",
        "--model",
        "three_link_planar",
        "--task",
        "reach",
        "--time-scale",
        "10",
        "--samples",
        "40",
        "--plant",
        &format!("udp://{addr}"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let status = sim.wait().expect("plant-sim ends after BYE");
    assert!(status.success());
    let last = lines.next().expect("stats line").expect("utf-8");
    assert!(last.starts_with("plant-sim: "), "{last}");
    assert_plots(&out);
    let csv = std::fs::read_to_string(out.join("latency.csv")).expect("latency.csv");
    assert_eq!(csv.lines().next(), Some("k,latency_s,solve_slack_s"));
    assert_eq!(csv.lines().count(), 1 + 40);
    for ext in ["png", "svg"] {
        assert!(out.join(format!("latency.{ext}")).is_file());
    }
    let v = summary_json(&out);
    let rt = &v["realtime"];
    assert_eq!(rt["period_s"], 0.01);
    assert_eq!(v["deadline_misses"], rt["deadline_misses"]);
    assert!(rt["state_losses"].as_u64().is_some());
    assert!(rt["latency_s"]["p99"].as_f64().is_some_and(|l| l > 0.0));
}

/// `smpc run --controller rti` against `plant-sim` over UDP, on the cart-pole (unstable):
/// the in-loop scheduler's files, its latency (state → input: the feedback phase) per
/// sample, the first plan made before the clock (not one of the loop's solves).
#[test]
fn run_rti_against_plant_sim_over_udp() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("rti");
    let (mut sim, addr, _lines) = smooth_mpc_tests::plant_sim(
        env!("CARGO_BIN_EXE_smpc"),
        &["--model", "cart_pole", "--task", "upright", "--idle", "20"],
    );
    let o = smpc(&[
        "run",
        "--model",
        "cart_pole",
        "--task",
        "upright",
        "--controller",
        "rti",
        "--time-scale",
        "5",
        "--samples",
        "40",
        "--plant",
        &format!("udp://{addr}"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(sim.wait().expect("plant-sim ends after BYE").success());
    assert!(
        stdout(&o).contains("cart_pole upright rti in real time"),
        "{}",
        stdout(&o)
    );
    let v = summary_json(&out);
    assert_eq!(v["controller"], "rti");
    assert_eq!(v["status"], "ok");
    assert_eq!(v["solves"], 39);
    assert_eq!(v["max_state_violation"], 0.0);
    let rt = &v["realtime"];
    assert_eq!(rt["period_s"], 0.01);
    assert!(rt["latency_s"]["median"].as_f64().is_some_and(|l| l > 0.0));
    let csv = std::fs::read_to_string(out.join("latency.csv")).expect("latency.csv");
    assert_eq!(csv.lines().count(), 1 + 40);
}

#[test]
fn simulate_runs_the_rti_controller() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("rti");
    let o = smpc(&[
        "simulate",
        "--model",
        "unicycle",
        "--task",
        "park",
        "--controller",
        "rti",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout(&o).starts_with("unicycle park rti: "),
        "{}",
        stdout(&o)
    );
    let v = summary_json(&out);
    assert_eq!(v["controller"], "rti");
    assert_eq!(v["failed_solves"], 0);
    assert!(v["final_error"].as_f64().is_some_and(|e| e <= 1e-2), "{v}");
}

/// A smooth run whose design guarantee holds (`smpc check` says so) but which has to cap a
/// tightening on the way (the UR5 reaching across its workspace) is VOID, and says so on
/// stderr with the reason, not only in summary.json.
#[test]
fn a_tightening_capped_during_a_run_voids_its_guarantee_loudly() {
    let check = smpc(&["check", "--model", "ur5_locked", "--json"]);
    assert!(check.status.success());
    let c: serde_json::Value = serde_json::from_slice(&check.stdout).expect("json");
    assert_eq!(c["guarantee_holds"], true, "{c}");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let r = smpc(&[
        "simulate",
        "--model",
        "ur5_locked",
        "--task",
        "reach",
        "--target=-0.35,-0.63,0.41",
        "--controller",
        "smooth",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("warning: ur5_locked smooth: the robust guarantee is VOID for this run: a tube tightening had to be capped"),
        "{err}"
    );
    let g = &summary_json(&out)["guarantee"];
    assert_eq!(g["holds"], false);
    assert_eq!(g["tightening_capped"], true);
}

/// The ideal controller on the unicycle's park task under the uniform disturbance at
/// η = 0.1: where no step along the Lagrangian Hessian's direction decreased the SQP's merit
/// (seeds 0 and 13: 2 and 1 failed solves, each a fallback to the safe input), one
/// Gauss–Newton iteration from the point the watchdog went back to finds the decrease.
#[test]
fn the_ideal_controller_parks_the_disturbed_unicycle_without_a_failed_solve() {
    let dir = tempfile::tempdir().expect("tempdir");
    for seed in ["0", "13"] {
        let out = dir.path().join(seed);
        let o = smpc(&[
            "simulate",
            "--model",
            "unicycle",
            "--task",
            "park",
            "--controller",
            "ideal",
            "--disturbance",
            "uniform",
            "--eta",
            "0.1",
            "--seed",
            seed,
            "--out",
            out.to_str().expect("utf-8"),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v = summary_json(&out);
        assert_eq!(v["failed_solves"], 0, "seed {seed}: {v}");
        assert_eq!(v["fallbacks"], 0, "seed {seed}: {v}");
    }
}
