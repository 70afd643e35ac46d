//! Codegen into a user's own crate, end to end: a scratch crate outside the workspace
//! (`tests/fixtures/user_crate`: its own `models/scara2`, path dependencies on
//! `smooth-mpc-control` and, for its stale test, `smooth-mpc-codegen`) gets its robot
//! generated into `src/robots/` by both stages (CasADi through the pinned venv), then
//! `cargo test` runs its freshness check and `cargo run` steps its controller to the goal.
//! A hand edit of the generated code then makes its freshness check fail.

use std::path::{Path, PathBuf};
use std::process::Command;

use smooth_mpc_codegen::generate::{self, OutLayout, Paths, Stages};
use smooth_mpc_codegen::venv;

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("fixture") {
        let e = e.expect("entry");
        let dest = to.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), &dest).expect("copy");
        }
    }
}

fn cargo(scratch: &Path, target: &Path, args: &[&str]) -> std::process::Output {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    Command::new(cargo)
        .args(args)
        .current_dir(scratch)
        .env("CARGO_TARGET_DIR", target)
        .output()
        .expect("cargo")
}

#[test]
fn a_scratch_crate_generates_its_robot_and_steps_its_controller() {
    let ws = Paths::workspace();
    let fixture = ws.root.join("tests").join("fixtures").join("user_crate");
    // Inside this workspace's target/ so that its build is reused between runs; its own
    // `[workspace]` table keeps it out of ours.
    let base = ws.root.join("target").join("user-crate-test");
    let scratch = base.join("scara-demo");
    let _ = std::fs::remove_dir_all(&scratch);
    copy_dir(&fixture, &scratch);
    let manifest = std::fs::read_to_string(scratch.join("Cargo.toml.in"))
        .expect("manifest template")
        .replace("@ROOT@", &ws.root.display().to_string());
    std::fs::write(scratch.join("Cargo.toml"), manifest).expect("manifest");
    std::fs::copy(ws.root.join("Cargo.lock"), scratch.join("Cargo.lock")).expect("lock");

    let out: PathBuf = scratch.join("src").join("robots");
    let paths = Paths::user(&scratch.join("models"), &out).expect("a module of the user's crate");
    assert!(
        matches!(&paths.layout, OutLayout::Module { path, .. } if path == &["robots".to_owned()]),
        "{:?}",
        paths.layout
    );
    let python = venv::ensure(&ws.root).expect("the pinned venv");
    let names = generate::list_models(&paths.models).expect("models/");
    assert_eq!(names, ["scara2"]);
    let files = generate::generate(&paths, &names, Stages::Full, Some(&python)).expect("codegen");
    generate::write_all(&paths.out, &files).expect("write");
    for f in ["mod.rs", "scara2.rs", "ir/scara2.json"] {
        assert!(out.join(f).is_file(), "{f} was not written");
    }
    let text = std::fs::read_to_string(out.join("scara2.rs")).expect("generated");
    assert!(
        text.contains("smooth-mpc-codegen codegen --models models --out src/robots scara2"),
        "the header names the regenerate command:\n{}",
        &text[..400.min(text.len())]
    );
    assert!(
        text.contains("via `src/robots/ir/scara2.json`"),
        "the header names the IR where it is"
    );
    assert!(
        !text.contains("crate::"),
        "generated code names its dependencies by absolute paths"
    );

    let target = base.join("target");
    let t = cargo(&scratch, &target, &["test", "-q"]);
    assert!(
        t.status.success(),
        "the user's tests failed:\n{}\n{}",
        String::from_utf8_lossy(&t.stdout),
        String::from_utf8_lossy(&t.stderr)
    );
    let r = cargo(&scratch, &target, &["run", "-q"]);
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(
        r.status.success(),
        "the user's controller failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&r.stderr)
    );
    for kind in ["ideal", "rti", "time-triggered", "smooth"] {
        assert!(
            stdout.contains(&format!("scara2 {kind}: endpoint error")),
            "{stdout}"
        );
    }
    eprintln!("{stdout}");

    // A hand edit is caught by the user's freshness check.
    let edited = text.replacen(
        "pub const SAMPLE_PERIOD: f64 = 0.05f64;",
        "pub const SAMPLE_PERIOD: f64 = 0.06f64;",
        1,
    );
    assert_ne!(edited, text, "the edit applies");
    std::fs::write(out.join("scara2.rs"), edited).expect("edit");
    let stale = generate::check_fresh(&paths.models, &out).expect_err("stale");
    assert!(
        format!("{stale:#}")
            .contains("smooth-mpc-codegen codegen --models models --out src/robots --all"),
        "{stale:#}"
    );
}
