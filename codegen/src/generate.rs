//! The pipeline: validate `model.yaml` → run `model.py` through CasADi (stage 1, IR) →
//! certify bounds and emit Rust (stage 2) → write every file aside, then rename, or
//! compare with what is checked in (`--check`).

use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{Context, Result, anyhow, bail};

use crate::bounds::Domain;
use crate::certify;
use crate::emit::{self, ModelOutput};
use crate::interval::Interval;
use crate::ir::Ir;
use crate::spec::{self, ModelSpec};

/// How the output folder is laid out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OutLayout {
    /// A crate of generated code only (this repository's `generated/`): `src/lib.rs`,
    /// `src/<name>.rs`, `ir/<name>.json`.
    Crate,
    /// A module inside a user's own crate (e.g. `my_robot/src/robots`): `mod.rs`,
    /// `<name>.rs`, `ir/<name>.json`; `path` is the module's path from the crate root
    /// (`["robots"]`), which the `dispatch_model!` macro names.
    Module {
        /// Module path from the crate root.
        path: Vec<String>,
        /// The command that regenerates it, for the file headers.
        command: String,
        /// Its IR folder relative to the user's crate (`src/robots/ir`), for the headers.
        ir_dir: String,
    },
}

/// Where a run reads models and writes generated code.
#[derive(Debug, Clone)]
pub struct Paths {
    /// This project's root (holds `codegen/python/export.py` and `.venv`).
    pub root: PathBuf,
    /// Folder of model folders (normally `<root>/models`).
    pub models: PathBuf,
    /// The output folder (normally the generated crate `<root>/generated`).
    pub out: PathBuf,
    /// Its layout.
    pub layout: OutLayout,
}

impl Paths {
    /// The workspace this crate was built in.
    pub fn workspace() -> Paths {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        Paths {
            models: root.join("models"),
            out: root.join("generated"),
            root,
            layout: OutLayout::Crate,
        }
    }

    /// Models from `models`, generated into `out`: a crate of generated code when `out`
    /// holds a `Cargo.toml`, else a module of the crate whose `src/` contains `out`.
    ///
    /// # Errors
    /// When `out` is neither a crate folder nor inside some crate's `src/`.
    pub fn user(models: &Path, out: &Path) -> Result<Paths> {
        let ws = Paths::workspace();
        let layout = if out.join("Cargo.toml").is_file() {
            OutLayout::Crate
        } else {
            let abs = std::path::absolute(out)
                .with_context(|| format!("--out {}: not a usable path", out.display()))?;
            let parts: Vec<String> = abs
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            let Some(src) = parts.iter().rposition(|p| p == "src") else {
                bail!(
                    "--out {}: expected a generated crate (a folder with Cargo.toml) or a module folder inside a crate's src/ (e.g. my_robot/src/robots)",
                    out.display()
                );
            };
            let path: Vec<String> = parts[src + 1..].to_vec();
            if path.is_empty() {
                bail!(
                    "--out {}: name a module folder inside src/ (e.g. src/robots), not src/ itself",
                    out.display()
                );
            }
            for p in &path {
                if syn::parse_str::<syn::Ident>(p).is_err() {
                    bail!("--out {}: `{p}` is not a Rust module name", out.display());
                }
            }
            let crate_root: PathBuf = parts[..src].iter().collect();
            let rel = |p: &Path| {
                std::path::absolute(p)
                    .ok()
                    .and_then(|a| a.strip_prefix(&crate_root).ok().map(Path::to_path_buf))
                    .unwrap_or_else(|| p.to_path_buf())
                    .display()
                    .to_string()
            };
            OutLayout::Module {
                command: format!(
                    "smooth-mpc-codegen codegen --models {} --out {}",
                    rel(models),
                    rel(out)
                ),
                ir_dir: format!("{}/ir", rel(out)),
                path,
            }
        };
        Ok(Paths {
            root: ws.root,
            models: models.to_path_buf(),
            out: out.to_path_buf(),
            layout,
        })
    }

    /// Where model `name`'s Rust file goes, relative to [`Paths::out`].
    pub fn model_rel(&self, name: &str) -> PathBuf {
        match self.layout {
            OutLayout::Crate => PathBuf::from("src").join(format!("{name}.rs")),
            OutLayout::Module { .. } => PathBuf::from(format!("{name}.rs")),
        }
    }

    /// The model list's file (`src/lib.rs` or `mod.rs`), relative to [`Paths::out`].
    pub fn list_rel(&self) -> PathBuf {
        match self.layout {
            OutLayout::Crate => PathBuf::from("src").join("lib.rs"),
            OutLayout::Module { .. } => PathBuf::from("mod.rs"),
        }
    }

    /// The regenerate command for file headers (without model names).
    pub fn command(&self) -> &str {
        match &self.layout {
            OutLayout::Crate => "cargo xtask codegen",
            OutLayout::Module { command, .. } => command,
        }
    }

    /// Where model `name`'s IR is, as the file headers show it.
    pub fn ir_shown(&self, name: &str) -> String {
        match &self.layout {
            OutLayout::Crate => format!("generated/ir/{name}.json"),
            OutLayout::Module { ir_dir, .. } => format!("{ir_dir}/{name}.json"),
        }
    }

    /// The module path of the model list from the crate root (empty for a crate).
    pub fn module_path(&self) -> &[String] {
        match &self.layout {
            OutLayout::Crate => &[],
            OutLayout::Module { path, .. } => path,
        }
    }
}

/// Checks that the generated code under `out` is what the generator makes today from the
/// models under `models` and the checked-in IR (stage 2 only; no Python). For a user's own
/// tests, as this repository's `codegen/tests/fresh.rs` does:
///
/// ```no_run
/// # fn t() -> anyhow::Result<()> {
/// smooth_mpc_codegen::generate::check_fresh(
///     std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/models")),
///     std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/src/robots")),
/// )?;
/// # Ok(()) }
/// ```
///
/// # Errors
/// A unified diff per stale file and the command that fixes it.
pub fn check_fresh(models: &Path, out: &Path) -> Result<()> {
    let paths = Paths::user(models, out)?;
    let names = list_models(models)?;
    let files = generate(&paths, &names, Stages::RustOnly, None)?;
    check_with(&paths, &files)
}

/// Which stages to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stages {
    /// CasADi (IR) and Rust.
    Full,
    /// Rust only, from the checked-in IR (no Python).
    RustOnly,
}

/// One output file, relative to [`Paths::out`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutFile {
    /// Path relative to the generated crate.
    pub rel: PathBuf,
    /// Content.
    pub text: String,
}

/// The models under `models_dir`: every folder with a `model.yaml`, sorted.
///
/// # Errors
/// When the folder cannot be read.
pub fn list_models(models_dir: &Path) -> Result<Vec<String>> {
    let mut out = Vec::new();
    for e in
        fs::read_dir(models_dir).with_context(|| format!("reading {}", models_dir.display()))?
    {
        let e = e?;
        if e.path().join("model.yaml").is_file()
            && let Some(n) = e.file_name().to_str()
        {
            out.push(n.to_owned());
        }
    }
    out.sort();
    Ok(out)
}

fn rel_display(paths: &Paths, p: &Path) -> PathBuf {
    p.strip_prefix(&paths.root)
        .map_or_else(|_| p.to_owned(), Path::to_path_buf)
}

/// Loads and validates `models/<name>/model.yaml`.
///
/// # Errors
/// Unknown model, or every problem in the file with line, field and value.
pub fn load_spec(paths: &Paths, name: &str) -> Result<ModelSpec> {
    let yaml = paths.models.join(name).join("model.yaml");
    if !yaml.is_file() {
        let known = list_models(&paths.models).unwrap_or_default();
        bail!(
            "unknown model `{name}`: there is no {} (models: {})",
            rel_display(paths, &yaml).display(),
            known.join(", ")
        );
    }
    let shown = rel_display(paths, &yaml);
    let text = fs::read_to_string(&yaml).with_context(|| format!("reading {}", shown.display()))?;
    let dir = paths.models.join(name);
    spec::parse_in(&text, &shown, &dir, name).map_err(|e| anyhow!("{e}"))
}

/// The spec with its `urdf` bounds filled from the limits model.py's `limits(p)` gave
/// the CasADi stage (recorded in the IR); the spec itself when it has none.
///
/// # Errors
/// `urdf` bounds while model.py defines no `limits`, or limits that do not bound them.
pub fn resolve_limits(
    paths: &Paths,
    name: &str,
    spec: ModelSpec,
    ir_text: &str,
    ir_shown: &Path,
) -> Result<ModelSpec> {
    if !spec.bounds_from_model {
        return Ok(spec);
    }
    let limits = crate::ir::model_limits(ir_text)
        .map_err(|e| anyhow!("{}: {e}", ir_shown.display()))?
        .ok_or_else(|| {
            anyhow!(
                "{}: a bound is `urdf`, but {} defines no `limits(p)` (a dict of state or input name to (lower, upper), e.g. from smpc_urdf's Robot.limits)",
                rel_display(paths, &paths.models.join(name).join("model.yaml")).display(),
                rel_display(paths, &paths.models.join(name).join("model.py")).display()
            )
        })?;
    let yaml = paths.models.join(name).join("model.yaml");
    let shown = rel_display(paths, &yaml);
    let text = fs::read_to_string(&yaml).with_context(|| format!("reading {}", shown.display()))?;
    spec::parse_with_limits(&text, &shown, &paths.models.join(name), name, Some(&limits))
        .map_err(|e| anyhow!("{e}"))
}

/// Stage 1: runs `model.py` through CasADi with `python`, returning the IR text.
///
/// # Errors
/// The script's traceback, or the shape problem it has, naming `model.py`.
pub fn run_casadi(paths: &Paths, spec: &ModelSpec, python: &Path) -> Result<String> {
    let model_py = paths.models.join(&spec.name).join("model.py");
    let shown = rel_display(paths, &model_py);
    if !model_py.is_file() {
        bail!(
            "{} is missing (every model needs a CasADi script)",
            shown.display()
        );
    }
    let request = serde_json::json!({
        "name": spec.name,
        "model_py": model_py,
        "states": spec.states,
        "inputs": spec.inputs,
        "parameters": spec.parameters.iter().map(|(n, _)| n).collect::<Vec<_>>(),
        "parameter_values": spec.parameters.iter().map(|(_, v)| v).collect::<Vec<_>>(),
        "online": spec.online.iter().map(|o| &o.name).collect::<Vec<_>>(),
        "position_states": spec.position_states,
    });
    let script = paths.root.join("codegen").join("python").join("export.py");
    let mut child = Command::new(python)
        .arg(&script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {} {}", python.display(), script.display()))?;
    if let Some(mut stdin) = child.stdin.take() {
        stdin.write_all(request.to_string().as_bytes())?;
    }
    let out = child.wait_with_output()?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        bail!(
            "{}: CasADi export failed ({}):\n{}",
            shown.display(),
            out.status,
            stderr.trim_end()
        );
    }
    String::from_utf8(out.stdout).context("export.py wrote non-UTF-8 output")
}

/// Parses IR text for `spec`.
///
/// # Errors
/// A malformed or inconsistent IR.
pub fn parse_ir(spec: &ModelSpec, text: &str, shown: &Path) -> Result<Ir> {
    let (nx, nu, np) = (spec.nx(), spec.nu(), spec.np());
    let dims = move |a: &str| match a {
        "x" => Some(nx),
        "u" => Some(nu),
        "p" => Some(np),
        _ => None,
    };
    let ir = Ir::parse(text, &dims).with_context(|| format!("reading {}", shown.display()))?;
    if ir.model != spec.name {
        bail!(
            "{}: IR is for model `{}`, not `{}`",
            shown.display(),
            ir.model,
            spec.name
        );
    }
    Ok(ir)
}

/// Stage 2: certified bounds and the Rust source of one model. The bounds are those of
/// `cached` (the text of the model's bounds file, [`crate::certify`]) when its key is
/// this IR's, else searched; the second string returned is the bounds file to write.
///
/// # Errors
/// Bounds that cannot be certified, an IR that lacks a function, a broken bounds file, or
/// an initial state whose endpoint states contradict `endpoint(x0)`.
pub fn emit_model(
    spec: &ModelSpec,
    (ir, ir_text): (&Ir, &str),
    cached: Option<&str>,
    command: &str,
    ir_shown: &str,
) -> Result<(String, String)> {
    let params: Vec<f64> = spec.parameters.iter().map(|(_, v)| *v).collect();
    let dom = certify::domain(spec, &params);
    let bounds_shown = ir_shown.replace(".json", ".bounds.json");
    let found = certify::model_bounds(spec, ir, ir_text, cached, &bounds_shown)?;
    let [l1, l2, eta_r] = found.bounds;
    for (name, b) in [("l1", &l1), ("l2", &l2), ("eta_R", &eta_r)] {
        if !b.tight {
            eprintln!(
                "notice: model `{}`: {name} certified {:.4e} is {:.2}x the largest sampled value {:.4e}: the {} % tightness target was missed after {} sub-boxes; the bound is sound but loose (a tighter box, or an expression with less dependency, tightens it)",
                spec.name,
                b.certified,
                b.certified / b.sampled.max(f64::MIN_POSITIVE),
                b.sampled,
                100.0 * crate::bounds::REL_TOL,
                b.boxes
            );
        }
    }
    let initial_state = resolve_initial_state(spec, ir, &params)?;
    let inactive_state_bounds = inactive_state_bounds(spec, ir, &dom)?;
    let yaml = PathBuf::from(format!("models/{}/model.yaml", spec.name));
    let constraints = crate::constraints::model_constraints(spec, ir, &yaml)?;
    check_initial_constraints(spec, ir, &constraints, &initial_state, &params, &yaml)?;
    let o = ModelOutput {
        spec,
        ir,
        bounds: [l1, l2, eta_r],
        initial_state,
        inactive_state_bounds,
        constraints: &constraints,
        command,
        ir_shown,
    };
    Ok((emit::model_file(&o)?, found.file))
}

/// Which state bounds are proven inactive: an endpoint state j whose forward kinematics,
/// enclosed by one interval evaluation over the whole box, lies inside its own bounds (to
/// 1e-9 relative; it equals that endpoint coordinate along every trajectory). Every other
/// bound is kept.
fn inactive_state_bounds(spec: &ModelSpec, ir: &Ir, dom: &Domain<'_>) -> Result<Vec<bool>> {
    let ep = ir.function("endpoint", 1)?;
    let p: Vec<Interval> = dom.p.iter().map(|&v| Interval::new(v, v)).collect();
    let mut out = vec![Vec::new()];
    ep.eval(&[&dom.x, &p], &mut Vec::new(), &mut out);
    let mut inactive = vec![false; spec.nx()];
    for (j, &i) in spec.position_states.iter().enumerate() {
        if let Some(e) = out[0].get(j) {
            // To rounding: the enclosure's outward rounding may pass a bound that the
            // kinematics meet exactly (the planar arm's reach L1 + L2 + L3).
            let tol = |v: f64| 1e-9 * (1.0 + v.abs());
            inactive[i] = e.lo >= spec.state_min[i] - tol(spec.state_min[i])
                && e.hi <= spec.state_max[i] + tol(spec.state_max[i]);
        }
    }
    Ok(inactive)
}

/// A hard constraint that the model's initial state (or a task's start, with zero
/// input) violates makes every run of it infeasible from the first sample: refused here,
/// naming the constraint and its value.
fn check_initial_constraints(
    spec: &ModelSpec,
    ir: &Ir,
    c: &crate::constraints::ModelConstraints,
    x0: &[f64],
    params: &[f64],
    yaml: &Path,
) -> Result<()> {
    if c.is_empty() {
        return Ok(());
    }
    let mut starts = vec![("initial_state".to_owned(), x0.to_vec())];
    for t in spec.tasks.iter().filter(|t| !t.start.is_empty()) {
        let mut x = x0.to_vec();
        for &(i, v) in &t.start {
            x[i] = v;
        }
        starts.push((format!("tasks.{}.start", t.name), x));
    }
    let u = vec![0.0; spec.nu()];
    for (what, x) in &starts {
        let mut out = vec![Vec::new()];
        if !c.path.is_empty() {
            ir.function("path", 1)?
                .eval(&[x, &u, params], &mut Vec::new(), &mut out);
            for (k, info) in c.path.iter().enumerate() {
                let g = out[0][k];
                // A constraint on the state alone: x₀ must meet it (an input-dependent one
                // the first input can still meet).
                if info.soft.is_none() && !info.input && g > 1e-9 {
                    bail!(
                        "{}: field `{what}`: the hard path constraint `{}` is violated there (g = {g:.6e} > 0): every run from it starts infeasible; move the start, or make the constraint soft",
                        yaml.display(),
                        info.name
                    );
                }
            }
        }
    }
    Ok(())
}

fn resolve_initial_state(spec: &ModelSpec, ir: &Ir, params: &[f64]) -> Result<Vec<f64>> {
    let ep = ir.function("endpoint", 1)?;
    let x0: Vec<f64> = spec
        .initial_state
        .iter()
        .map(|v| v.unwrap_or(0.0))
        .collect();
    let mut out = vec![Vec::new()];
    ep.eval(&[&x0, params], &mut Vec::new(), &mut out);
    let pos = &out[0];
    for t in spec.tasks.iter().filter(|t| !t.target.is_empty()) {
        if t.target.len() != pos.len() {
            bail!(
                "models/{}/model.yaml:{}: field `tasks.{}.target`: {} values, but the endpoint has {} coordinates",
                spec.name,
                t.line,
                t.name,
                t.target.len(),
                pos.len()
            );
        }
    }
    if !spec.position_states.is_empty() && pos.len() != spec.position_states.len() {
        bail!(
            "model `{}`: endpoint(x) has {} rows but endpoint.states lists {}",
            spec.name,
            pos.len(),
            spec.position_states.len()
        );
    }
    let mut x = x0;
    for (j, &i) in spec.position_states.iter().enumerate() {
        match spec.initial_state[i] {
            None => x[i] = pos[j],
            Some(v) if (v - pos[j]).abs() > 1e-9 * (1.0 + v.abs()) => bail!(
                "models/{}/model.yaml: field `initial_state[{i}]`: {} = {v} but endpoint(x0)[{j}] = {}; the endpoint states must equal the forward kinematics (write `endpoint` to compute them)",
                spec.name,
                spec.states[i],
                pos[j]
            ),
            Some(_) => {}
        }
        if !(spec.state_min[i]..=spec.state_max[i]).contains(&x[i]) {
            bail!(
                "models/{}/model.yaml: field `initial_state[{i}]`: endpoint {} = {} lies outside its bounds [{}, {}]",
                spec.name,
                spec.states[i],
                x[i],
                spec.state_min[i],
                spec.state_max[i]
            );
        }
    }
    Ok(x)
}

/// Generates every file for `names` (plus `src/lib.rs` listing all models) in memory.
///
/// # Errors
/// The first model that fails, with its message; nothing is written.
pub fn generate(
    paths: &Paths,
    names: &[String],
    stages: Stages,
    python: Option<&Path>,
) -> Result<Vec<OutFile>> {
    let mut files = Vec::new();
    for name in names {
        let spec = load_spec(paths, name)?;
        let ir_rel = PathBuf::from("ir").join(format!("{name}.json"));
        let ir_text = match stages {
            Stages::Full => {
                let py =
                    python.ok_or_else(|| anyhow!("the CasADi stage needs a Python interpreter"))?;
                run_casadi(paths, &spec, py)?
            }
            Stages::RustOnly => {
                let p = paths.out.join(&ir_rel);
                fs::read_to_string(&p).with_context(|| {
                    format!(
                        "reading {} (run `{} {name}` to create it)",
                        p.display(),
                        paths.command()
                    )
                })?
            }
        };
        let spec = resolve_limits(paths, name, spec, &ir_text, &ir_rel)?;
        let ir = parse_ir(&spec, &ir_text, &ir_rel)?;
        let bounds_rel = PathBuf::from("ir").join(format!("{name}.bounds.json"));
        let cached = fs::read_to_string(paths.out.join(&bounds_rel)).ok();
        let (rust, bounds) = emit_model(
            &spec,
            (&ir, &ir_text),
            cached.as_deref(),
            paths.command(),
            &paths.ir_shown(name),
        )?;
        if stages == Stages::Full {
            files.push(OutFile {
                rel: ir_rel,
                text: ir_text,
            });
        }
        files.push(OutFile {
            rel: bounds_rel,
            text: bounds,
        });
        files.push(OutFile {
            rel: paths.model_rel(name),
            text: rust,
        });
    }
    // The list names the models generated now and those already generated, so that
    // generating one new model leaves a crate that builds.
    let mut all: Vec<String> = list_models(&paths.models)?
        .into_iter()
        .filter(|n| names.contains(n) || paths.out.join(paths.model_rel(n)).is_file())
        .collect();
    all.dedup();
    files.push(OutFile {
        rel: paths.list_rel(),
        text: emit::lib_file(&all, paths.module_path(), paths.command())?,
    });
    Ok(files)
}

/// Writes `files` under `out`: each to a temporary sibling first, then all renamed.
///
/// # Errors
/// I/O errors; temporary files are removed on failure.
pub fn write_all(out: &Path, files: &[OutFile]) -> Result<()> {
    let mut staged = Vec::new();
    let result = (|| -> Result<()> {
        for f in files {
            let dest = out.join(&f.rel);
            if let Some(dir) = dest.parent() {
                fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            }
            let tmp = dest.with_extension("tmp-smpc");
            fs::write(&tmp, &f.text).with_context(|| format!("writing {}", tmp.display()))?;
            staged.push((tmp, dest));
        }
        Ok(())
    })();
    if let Err(e) = result {
        for (tmp, _) in &staged {
            let _ = fs::remove_file(tmp);
        }
        return Err(e);
    }
    for (tmp, dest) in &staged {
        fs::rename(tmp, dest)
            .with_context(|| format!("renaming {} to {}", tmp.display(), dest.display()))?;
    }
    Ok(())
}

/// Compares `files` with what is under `out`; the error holds a unified diff per stale file.
///
/// # Errors
/// When any file differs or is missing.
pub fn check(out: &Path, files: &[OutFile]) -> Result<()> {
    check_in(out, files, "cargo xtask codegen --all", "generated")
}

/// [`check`] for `paths`' output folder and regenerate command.
///
/// # Errors
/// When any file differs or is missing.
pub fn check_with(paths: &Paths, files: &[OutFile]) -> Result<()> {
    let command = format!("{} --all", paths.command());
    check_in(
        &paths.out,
        files,
        &command,
        &paths.out.display().to_string(),
    )
}

fn check_in(out: &Path, files: &[OutFile], command: &str, shown_out: &str) -> Result<()> {
    let mut stale = Vec::new();
    for f in files {
        let path = out.join(&f.rel);
        let have = fs::read_to_string(&path).unwrap_or_default();
        if have != f.text {
            let diff = similar::TextDiff::from_lines(&have, &f.text);
            let shown = format!("{shown_out}/{}", f.rel.display());
            stale.push(format!(
                "{}",
                diff.unified_diff().context_radius(2).header(
                    &format!("{shown} (checked in)"),
                    &format!("{shown} (regenerated)")
                )
            ));
        }
    }
    if stale.is_empty() {
        Ok(())
    } else {
        bail!(
            "generated code is stale; run `{command}` and commit:\n{}",
            stale.join("\n")
        )
    }
}
