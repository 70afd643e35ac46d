//! The checked-in generated code is what the generator makes today.
//!
//! * `rust_stage_is_fresh`: stage 2 (IR → Rust) from the checked-in IR, no Python.
//! * `casadi_stage_is_fresh`: both stages end to end through the pinned venv, into a
//!   temporary folder, compared file by file with `generated/`.
//!
//! A failure prints the unified diff and the command that fixes it.

use std::fs;

use smooth_mpc_codegen::generate::{self, Paths, Stages};
use smooth_mpc_codegen::venv;

fn fail_with_diff(r: anyhow::Result<()>) {
    if let Err(e) = r {
        panic!("{e:#}");
    }
}

#[test]
fn rust_stage_is_fresh() {
    let paths = Paths::workspace();
    let names = generate::list_models(&paths.models).expect("models/");
    assert!(
        names.len() >= 2,
        "expected the built-in models, found {names:?}"
    );
    let files = generate::generate(&paths, &names, Stages::RustOnly, None).expect("stage 2");
    fail_with_diff(generate::check(&paths.out, &files));
}

#[test]
fn casadi_stage_is_fresh() {
    let paths = Paths::workspace();
    let python = venv::ensure(&paths.root).expect("the pinned venv (codegen/requirements.txt)");
    let names = generate::list_models(&paths.models).expect("models/");
    let files =
        generate::generate(&paths, &names, Stages::Full, Some(&python)).expect("both stages");
    let tmp = tempfile::tempdir().expect("tempdir");
    generate::write_all(tmp.path(), &files).expect("write");
    // Compare what landed on disk in the temporary folder, not just the in-memory text.
    let on_disk: Vec<generate::OutFile> = files
        .iter()
        .map(|f| generate::OutFile {
            rel: f.rel.clone(),
            text: fs::read_to_string(tmp.path().join(&f.rel)).expect("written"),
        })
        .collect();
    assert!(
        on_disk.iter().any(|f| f.rel.starts_with("ir")),
        "the IR is part of the output"
    );
    fail_with_diff(generate::check(&paths.out, &on_disk));
}

#[test]
fn casadi_stage_is_deterministic() {
    let paths = Paths::workspace();
    let python = venv::ensure(&paths.root).expect("venv");
    let spec = generate::load_spec(&paths, "three_link_planar").expect("spec");
    let a = generate::run_casadi(&paths, &spec, &python).expect("first run");
    let b = generate::run_casadi(&paths, &spec, &python).expect("second run");
    assert!(a == b, "two CasADi exports of the same model differ");
}
