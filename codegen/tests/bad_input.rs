//! Bad model input: a clear message naming file, line/field and value, a non-zero exit,
//! and nothing written to the generated crate. Each case runs the real `cargo xtask
//! codegen` binary on a copy of `three_link_planar` with one defect.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use smooth_mpc_codegen::generate::Paths;
use smooth_mpc_codegen::venv;

const MODEL: &str = "three_link_planar";

struct Case {
    _dir: tempfile::TempDir,
    models: PathBuf,
    out: PathBuf,
}

fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).expect("readable") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.clone(), fs::read(&p).expect("readable"));
            }
        }
    }
    out
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).expect("mkdir");
    for e in fs::read_dir(from).expect("readable") {
        let p = e.expect("entry").path();
        let dest = to.join(p.file_name().expect("name"));
        if p.is_dir() {
            copy_dir(&p, &dest);
        } else {
            fs::copy(&p, &dest).expect("copy");
        }
    }
}

/// A scratch copy of the model and of the generated crate.
fn case() -> Case {
    case_named(MODEL)
}

/// [`case`] with the model copied into folder `folder` and `name: folder` in its YAML.
fn case_named(folder: &str) -> Case {
    let ws = Paths::workspace();
    let dir = tempfile::tempdir().expect("tempdir");
    let models = dir.path().join("models");
    copy_dir(&ws.models.join(MODEL), &models.join(folder));
    let yaml = models.join(folder).join("model.yaml");
    let text = fs::read_to_string(&yaml).expect("readable");
    let text = text.replacen(&format!("name: {MODEL}"), &format!("name: \"{folder}\""), 1);
    fs::write(&yaml, text).expect("writable");
    let out = dir.path().join("generated");
    copy_dir(&ws.out, &out);
    Case {
        _dir: dir,
        models,
        out,
    }
}

impl Case {
    /// Replaces the first `from` by `to` in the model's `file`; returns the 1-based line
    /// where the replacement starts.
    fn edit(&self, file: &str, from: &str, to: &str) -> usize {
        let p = self.models.join(MODEL).join(file);
        Self::edit_at(&p, from, to)
    }

    fn edit_at(p: &Path, from: &str, to: &str) -> usize {
        let text = fs::read_to_string(p).expect("readable");
        let at = text
            .find(from)
            .unwrap_or_else(|| panic!("fixture lacks {from:?}"));
        fs::write(p, text.replacen(from, to, 1)).expect("writable");
        1 + text[..at].matches('\n').count()
    }

    /// Appends `text` to the model's model.yaml; returns its line count before.
    fn append_yaml(&self, text: &str) -> usize {
        let p = self.models.join(MODEL).join("model.yaml");
        let mut yaml = fs::read_to_string(&p).expect("readable");
        let base = yaml.lines().count();
        yaml.push_str(text);
        fs::write(&p, yaml).expect("writable");
        base
    }

    /// Runs codegen for the model; asserts success; whether its Rust file equals the
    /// checked-in one.
    fn generates_the_checked_in_file(&self) -> bool {
        let python = venv::ensure(&Paths::workspace().root).expect("venv");
        let out = Command::new(env!("CARGO_BIN_EXE_smooth-mpc-codegen"))
            .args(["codegen", MODEL, "--models"])
            .arg(&self.models)
            .arg("--out")
            .arg(&self.out)
            .env("SMPC_PYTHON", python)
            .output()
            .expect("runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        let rel = format!("src/{MODEL}.rs");
        let ours = fs::read_to_string(self.out.join(&rel)).expect("written");
        ours == fs::read_to_string(Paths::workspace().out.join(&rel)).expect("checked in")
    }

    /// Runs codegen for `name`; asserts failure, no change under `out`, and returns stderr.
    fn fails(&self, name: &str) -> String {
        let before = snapshot(&self.out);
        let python = venv::ensure(&Paths::workspace().root).expect("venv");
        let out = Command::new(env!("CARGO_BIN_EXE_smooth-mpc-codegen"))
            .args(["codegen", name, "--models"])
            .arg(&self.models)
            .arg("--out")
            .arg(&self.out)
            .env("SMPC_PYTHON", python)
            .output()
            .expect("runs");
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(
            !out.status.success(),
            "codegen succeeded on bad input; stderr:\n{stderr}"
        );
        assert_eq!(out.status.code(), Some(1), "exit code; stderr:\n{stderr}");
        assert!(!stderr.contains("panicked"), "panic:\n{stderr}");
        assert!(
            before == snapshot(&self.out),
            "codegen wrote to the generated crate despite the error:\n{stderr}"
        );
        stderr
    }
}

fn assert_has(stderr: &str, parts: &[&str]) {
    for p in parts {
        assert!(stderr.contains(p), "message lacks {p:?}:\n{stderr}");
    }
}

#[test]
fn the_unmodified_copy_generates_the_checked_in_file() {
    // The fixture itself is good, so each failure below comes from its one defect.
    let c = case();
    assert!(
        c.generates_the_checked_in_file(),
        "generating from a copy of models/{MODEL} differs from generated/src/{MODEL}.rs"
    );
}

#[test]
fn missing_key() {
    let c = case();
    c.edit("model.yaml", "horizon: 30 ", "");
    let e = c.fails(MODEL);
    assert_has(&e, &["model.yaml:", "missing field `horizon`"]);
}

#[test]
fn unknown_key() {
    let c = case();
    let line = c.edit("model.yaml", "horizon: 30 ", "horizon: 30\nhorizn: 31 ");
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{}:1", line + 1),
            "unknown field `horizn`",
        ],
    );
}

#[test]
fn wrong_dimension_of_a_bound() {
    let c = case();
    let line = c.edit(
        "model.yaml",
        "max: [pi/16, pi/16, pi/16]",
        "max: [pi/16, pi/16]",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{line}:10"),
            "field `bounds.input.max`",
            "expected 3 values",
            "got 2",
        ],
    );
}

#[test]
fn wrong_dimension_of_a_weight() {
    let c = case();
    let line = c.edit(
        "model.yaml",
        "state: [0.1, 0.1, free, free, free]",
        "state: [0.1, 0.1, free, free]",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{line}:10"),
            "field `weights.state`",
            "expected 5 weights",
            "got 4",
        ],
    );
}

#[test]
fn min_above_max() {
    let c = case();
    let line = c.edit(
        "model.yaml",
        "min: [-pi/16, -pi/16, -pi/16]",
        "min: [-pi/16, 0.5, -pi/16]",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{line}:19"),
            "field `bounds.input.min[1]`",
            "min 0.5 > max 0.19634954084936207",
            "`omega2`",
        ],
    );
}

#[test]
fn bad_expression() {
    let c = case();
    let line = c.edit("model.yaml", "L3: sqrt(10)", "L3: sqrt(10) * L7");
    let e = c.fails(MODEL);
    assert!(
        !e.contains("bounds.state"),
        "only the root cause is reported:\n{e}"
    );
    assert_has(
        &e,
        &[
            &format!("model.yaml:{line}:7"),
            "field `parameters.L3`",
            "unknown name `L7`",
        ],
    );
}

#[test]
fn script_that_raises() {
    let c = case();
    let line = c.edit(
        "model.py",
        "    th = x[2:5]\n",
        "    th = x[2:5]\n    raise RuntimeError('boom in the model')\n",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            "models/three_link_planar/model.py",
            "CasADi export failed",
            "RuntimeError: boom in the model",
            &format!("line {}, in dynamics", line + 1),
        ],
    );
    assert!(
        !e.contains("export.py"),
        "the traceback starts in the user's script:\n{e}"
    );
}

#[test]
fn script_with_wrong_shape() {
    let c = case();
    c.edit(
        "model.py",
        "return [px_dot, py_dot, u[0], u[1], u[2]]",
        "return [px_dot, py_dot, u[0], u[1]]",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            "model.py",
            "dynamics(x, u, p) returned shape (4, 1), expected (5, 1)",
        ],
    );
}

#[test]
fn initial_state_contradicting_the_kinematics() {
    // The paper's Eq. 43 prints p = (-1, 4) for angles whose endpoint is (0, 4).
    let c = case();
    c.edit(
        "model.yaml",
        "  - endpoint\n  - endpoint\n",
        "  - -1\n  - 4\n",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &["field `initial_state[0]`", "px = -1 but endpoint(x0)[0] = "],
    );
}

#[test]
fn unknown_model_name() {
    let c = case();
    let e = c.fails("four_link_planar");
    assert_has(
        &e,
        &["unknown model `four_link_planar`", "three_link_planar"],
    );
}

#[test]
fn parameters_that_fold_to_one_field() {
    // acados' cart-pole names: `M` and `m` would both be `Params::m`.
    let c = case();
    let line = c.edit(
        "model.yaml",
        "  L1: sqrt(5)",
        "  M: 1.0\n  m: 0.1\n  L1: sqrt(5)",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{}:", line + 1),
            "field `parameters.m`",
            "`m` and `M` both become the Rust field `Params::m`",
        ],
    );
}

#[test]
fn parameter_named_by_a_keyword() {
    let c = case();
    let line = c.edit(
        "model.yaml",
        "  L1: sqrt(5)",
        "  type: 1.0\n  lambda: 2.0\n  L1: sqrt(5)",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{line}:"),
            "`type` becomes the Rust field `Params::type`, and `type` is a Rust keyword",
            &format!("model.yaml:{}:", line + 1),
            "`lambda` is a Python keyword",
        ],
    );
}

#[test]
fn model_names_that_cannot_be_modules() {
    for (folder, says) in [
        ("fn", "`fn` is a Rust keyword"),
        ("Self", "`Self` is a Rust keyword"),
        ("my-model", "(e.g. `my_model`)"),
    ] {
        let c = case_named(folder);
        let e = c.fails(folder);
        assert_has(&e, &["model.yaml:3:", "field `name`", says]);
    }
}

#[test]
fn tasks_that_name_no_state_or_both_kinds() {
    let c = case();
    let text = "\ntasks:\n  lift:\n    goal: {theta9: 1}\n    duration: 2\n  both:\n    goal: {px: 1}\n    target: [1, 2]\n    duration: 2\n  track:\n    target: [1, 2]\n    duration: 2\n";
    let base = c.append_yaml(text);
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{}:", base + 4),
            "field `tasks.lift.goal.theta9`: `theta9` is not a state",
            "field `tasks.both`: give exactly one of `goal` (state values), `target` (an endpoint) and `reference` (a CSV file beside model.yaml)",
            "field `tasks.track`: `track` cannot name a task",
        ],
    );
}

#[test]
fn reference_tasks_with_a_missing_file_or_a_bad_header() {
    let c = case();
    let dir = c.models.join(MODEL);
    fs::write(dir.join("typo.csv"), "t,px,pz\n0,0,4\n1,1,4\n").expect("writable");
    fs::write(dir.join("twice.csv"), "t,px,px\n0,0,0\n").expect("writable");
    fs::write(dir.join("no_t.csv"), "time,px\n0,0\n").expect("writable");
    let text = "\ntasks:\n  gone:\n    reference: missing.csv\n    duration: 2\n  typo:\n    reference: typo.csv\n    duration: 2\n  twice:\n    reference: twice.csv\n    duration: 2\n  no_t:\n    reference: no_t.csv\n    duration: 2\n";
    let base = c.append_yaml(text);
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{}:", base + 4),
            "field `tasks.gone.reference`: cannot read `missing.csv`",
            "field `tasks.typo.reference`: `typo.csv`: column `pz` is not a state nor endpoint_x/y/z (states: px, py, theta1, theta2, theta3)",
            "field `tasks.twice.reference`: `twice.csv`: column `px` is given twice",
            "field `tasks.no_t.reference`: `no_t.csv`: the header must be `t` then state names or endpoint_x/y/z, found `time,px`",
        ],
    );
}

#[test]
fn safe_input_outside_the_input_box_declared_or_by_default() {
    let c = case();
    let base = c.append_yaml("safe_input: [0, 0.5, 0]\n");
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{}", base + 1),
            "field `safe_input[1]`",
            "0.5 for `omega2` lies outside its bounds",
        ],
    );
    // Without `safe_input` zero is the safe input, and must then be inside the box.
    let c = case();
    c.edit(
        "model.yaml",
        "min: [-pi/16, -pi/16, -pi/16]",
        "min: [0.1, -pi/16, -pi/16]",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            "field `safe_input`",
            "absent, so zero",
            "0 for `omega1` lies outside its bounds [0.1",
            "declare the input that is safe",
        ],
    );
}

/// A state bound written `urdf` (model.py's `limits(p)`, as the Panda's joint ranges are):
/// with `limits` giving the value the YAML typed, the generated file is the checked-in one.
#[test]
fn a_urdf_bound_takes_model_pys_limits() {
    let c = case();
    c.edit(
        "model.yaml",
        "min: [-(L1 + L2 + L3), -(L1 + L2 + L3), pi/2, 0, 0]",
        "min: [-(L1 + L2 + L3), -(L1 + L2 + L3), urdf, 0, 0]",
    );
    c.edit(
        "model.py",
        "def endpoint(x, p):",
        "def limits(p):\n    return {\"theta1\": (3.141592653589793 / 2, 3.141592653589793)}\n\n\ndef endpoint(x, p):",
    );
    assert!(
        c.generates_the_checked_in_file(),
        "the `urdf` bound did not become pi/2"
    );
    let ir = fs::read_to_string(c.out.join(format!("ir/{MODEL}.json"))).expect("IR written");
    assert!(ir.contains(r#""limits": {"theta1": [1.5707963267948966, 3.141592653589793]}"#));
}

#[test]
fn a_urdf_bound_without_limits_in_model_py() {
    let c = case();
    c.edit(
        "model.yaml",
        "max: [L1 + L2 + L3, L1 + L2 + L3, pi, pi, pi/2]",
        "max: [L1 + L2 + L3, L1 + L2 + L3, pi, urdf, pi/2]",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            "model.yaml: a bound is `urdf`, but",
            "model.py defines no `limits(p)`",
        ],
    );
}

#[test]
fn a_urdf_bound_that_limits_does_not_give() {
    let c = case();
    let line = c.edit(
        "model.yaml",
        "max: [L1 + L2 + L3, L1 + L2 + L3, pi, pi, pi/2]",
        "max: [L1 + L2 + L3, L1 + L2 + L3, pi, urdf, pi/2]",
    );
    c.edit(
        "model.py",
        "def endpoint(x, p):",
        "def limits(p):\n    return {\"theta1\": (1.6, 3.1)}\n\n\ndef endpoint(x, p):",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{line}:"),
            "bounds.state.max[3]",
            "model.py's limits(p) gives no limit for `theta2` (it gives: theta1)",
        ],
    );
}

#[test]
fn model_py_limits_of_an_unknown_name() {
    let c = case();
    c.edit(
        "model.yaml",
        "max: [L1 + L2 + L3, L1 + L2 + L3, pi, pi, pi/2]",
        "max: [L1 + L2 + L3, L1 + L2 + L3, pi, urdf, pi/2]",
    );
    c.edit(
        "model.py",
        "def endpoint(x, p):",
        "def limits(p):\n    return {\"elbow\": (0, 1)}\n\n\ndef endpoint(x, p):",
    );
    let e = c.fails(MODEL);
    assert_has(&e, &["limits(p): `elbow` is not a state or input"]);
}

/// A wall the fixture's endpoint stays left of (px ≤ 4): a path constraint to break.
const WALL: &str = r#"


def path_constraints(x, u, p):
    return {"wall": x[0] - 4.0}
"#;

#[test]
fn a_constraints_entry_that_model_py_does_not_define() {
    let c = case();
    c.edit("model.py", "", WALL);
    let base = c.append_yaml("constraints:\n  door: hard\n");
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{}:", base + 2),
            "field `constraints.door`",
            "model.py defines no constraint `door`",
            "they define: wall",
        ],
    );
}

#[test]
fn a_terminal_constraint_that_takes_the_input() {
    let c = case();
    c.edit(
        "model.py",
        "",
        "\n\ndef terminal_constraints(x, u, p):\n    return {\"stop\": u[0]}\n",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            "model.py",
            "terminal_constraints must take (x, p), found (x, u, p)",
            "cannot depend on u",
        ],
    );
}

#[test]
fn a_constraint_that_is_not_a_scalar() {
    let c = case();
    c.edit(
        "model.py",
        "",
        "\n\ndef path_constraints(x, u, p):\n    return {\"box\": ca.vertcat(x[0] - 4, x[1] - 4)}\n",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            "model.py",
            "path_constraints(x, u, p)['box'] has shape (2, 1)",
            "one scalar g <= 0",
        ],
    );
}

#[test]
fn an_online_range_that_excludes_the_value() {
    let c = case();
    let line = c.edit(
        "model.yaml",
        "  L3: sqrt(10)",
        "  L3: sqrt(10)\n  wall: {value: 4, online: [0, 3]}",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            &format!("model.yaml:{}:", line + 1),
            "field `parameters.wall.online`",
            "the range [0, 3] excludes the parameter's value 4",
        ],
    );
}

#[test]
fn a_hard_constraint_violated_at_the_initial_state() {
    // The fixture starts at px = 0: a wall at px <= -1 is violated there.
    let c = case();
    c.edit(
        "model.py",
        "",
        "\n\ndef path_constraints(x, u, p):\n    return {\"wall\": x[0] + 1.0}\n",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            "field `initial_state`",
            "hard path constraint `wall` is violated there (g = 1.000000e0 > 0)",
        ],
    );
}

#[test]
fn task_parameters_that_are_not_online_or_leave_their_range() {
    let c = case();
    c.edit("model.py", "", WALL);
    c.edit(
        "model.yaml",
        "  L3: sqrt(10)",
        "  L3: sqrt(10)\n  wall_x: {value: 4, online: [3, 5]}",
    );
    c.append_yaml(
        "tasks:\n  a:\n    goal: {theta1: 2}\n    parameters: {L1: 2}\n    duration: 1\n  b:\n    goal: {theta1: 2}\n    parameters: {wall_x: 9}\n    duration: 1\n",
    );
    let e = c.fails(MODEL);
    assert_has(
        &e,
        &[
            "field `tasks.a.parameters.L1`: `L1` is not an online parameter (online parameters: wall_x)",
            "field `tasks.b.parameters.wall_x`: 9 lies outside `wall_x`'s online range [3, 5]",
        ],
    );
}
