//! The checked-in generated code is what the generator makes today.
//!
//! * `rust_stage_is_fresh`: stage 2 (IR → Rust) from the checked-in IR, no Python; the
//!   certified bounds are taken from the checked-in `generated/ir/<name>.bounds.json`
//!   where their key (the IR, the box, the search's code) matches, and the files are
//!   compared too, so a stale key fails here.
//! * `bounds_are_what_the_search_finds` (`#[ignore]`d: minutes): the bound search run
//!   for every model without the files, compared with them:
//!   `cargo test -p smooth-mpc-codegen --test fresh -- --ignored`.
//! * `casadi_stage_is_fresh`: stage 1 (CasADi → IR) through the pinned venv, into a
//!   temporary folder, compared file by file with `generated/ir/`; with the first, both
//!   stages end to end.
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

/// Stage 1 (CasADi → IR) of every model through the pinned venv, written to a temporary
/// folder and compared file by file with the checked-in IR. With [`rust_stage_is_fresh`]
/// (stage 2 of that IR is the checked-in Rust, and stage 2 is deterministic: its bound
/// search is seeded) this is both stages end to end, without a second run of the
/// certified-bound search, which made this test binary the suite's longest (197 s in a clean
/// CI run).
#[test]
fn casadi_stage_is_fresh() {
    let paths = Paths::workspace();
    let python = venv::ensure(&paths.root).expect("the pinned venv (codegen/requirements.txt)");
    let names = generate::list_models(&paths.models).expect("models/");
    let files: Vec<generate::OutFile> = names
        .iter()
        .map(|name| {
            let spec = generate::load_spec(&paths, name).expect("spec");
            generate::OutFile {
                rel: std::path::PathBuf::from("ir").join(format!("{name}.json")),
                text: generate::run_casadi(&paths, &spec, &python).expect("stage 1"),
            }
        })
        .collect();
    assert_eq!(files.len(), names.len(), "one IR per model");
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
    fail_with_diff(generate::check(&paths.out, &on_disk));
}

/// The bounds files hold what the search finds (the search is seeded, so it finds the same
/// again): the search run for every model, without the files.
#[test]
#[ignore = "runs the certified-bound search of every model (minutes); the suite reuses the checked-in bounds files while their key matches: cargo test -p smooth-mpc-codegen --test fresh -- --ignored"]
fn bounds_are_what_the_search_finds() {
    let paths = Paths::workspace();
    let names = generate::list_models(&paths.models).expect("models/");
    for name in &names {
        let rel = std::path::PathBuf::from("ir").join(format!("{name}.json"));
        let ir_text = fs::read_to_string(paths.out.join(&rel)).expect("IR");
        let spec = generate::load_spec(&paths, name).expect("spec");
        let spec = generate::resolve_limits(&paths, name, spec, &ir_text, &rel).expect("limits");
        let ir = generate::parse_ir(&spec, &ir_text, &rel).expect("IR");
        let searched = smooth_mpc_codegen::certify::model_bounds(&spec, &ir, &ir_text, None, "")
            .expect("bounds");
        assert!(!searched.reused);
        let bounds_rel = format!("ir/{name}.bounds.json");
        let file = fs::read_to_string(paths.out.join(&bounds_rel)).expect("bounds file");
        assert!(
            searched.file == file,
            "generated/{bounds_rel} is not what the search finds; run `cargo xtask codegen {name}`"
        );
    }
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
