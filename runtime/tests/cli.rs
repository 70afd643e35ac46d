//! `smpc models` and `smpc check` as a user runs them.

use std::process::{Command, Output};

use smooth_mpc_generated as models;

fn smpc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smpc"))
        .args(args)
        .output()
        .expect("smpc runs")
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
        &format!("{:.6}", b.l1.certified),
        &format!("{:.6}", b.l1.sampled),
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
        err.contains("unknown model `four_link`") && err.contains("three_link_planar, ur5_locked"),
        "{err}"
    );
    assert!(o.stdout.is_empty());
}
