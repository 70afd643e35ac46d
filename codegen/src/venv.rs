//! The project-local Python environment with the pinned CasADi (`codegen/requirements.txt`).
//!
//! Created on first use at `<workspace>/.venv` from `python3` (or `$SMPC_BASE_PYTHON`),
//! re-installed when the requirements file changes (a stamp file records its content).
//! `$SMPC_PYTHON` names an interpreter to use instead, without installing anything.
//! Creation holds a lock file so parallel tests never race on it.
//!
//! [`ensure_package`] builds the Python package `smooth_mpc` (`python/`) with the venv's
//! maturin into `target/wheels/` and installs that wheel into the venv.

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

/// Where the venv of workspace `root` lives.
pub fn dir(root: &Path) -> PathBuf {
    root.join(".venv")
}

fn python_in(venv: &Path) -> PathBuf {
    venv.join("bin").join("python")
}

/// Returns a Python interpreter with the pinned requirements, creating the venv if needed.
///
/// # Errors
/// When no base Python is found or `pip install` fails (the message says which).
pub fn ensure(root: &Path) -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("SMPC_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    let req_path = root.join("codegen").join("requirements.txt");
    let req =
        fs::read_to_string(&req_path).with_context(|| format!("reading {}", req_path.display()))?;
    let venv = dir(root);
    let stamp = venv.join(".smpc-requirements");
    let fresh = || fs::read_to_string(&stamp).is_ok_and(|s| s == req) && python_in(&venv).exists();
    if fresh() {
        return Ok(python_in(&venv));
    }
    let lock_path = root.join(".venv.lock");
    let lock =
        File::create(&lock_path).with_context(|| format!("creating {}", lock_path.display()))?;
    lock.lock()
        .with_context(|| format!("locking {}", lock_path.display()))?;
    if fresh() {
        return Ok(python_in(&venv));
    }
    let base = std::env::var("SMPC_BASE_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    eprintln!(
        "smooth-mpc: creating {} with {base} and {}",
        venv.display(),
        req_path.display()
    );
    if !python_in(&venv).exists() {
        run(
            Command::new(&base).arg("-m").arg("venv").arg(&venv),
            &format!("`{base} -m venv`"),
        )?;
    }
    run(
        pip_install(&python_in(&venv)).arg("-r").arg(&req_path),
        "`pip install -r codegen/requirements.txt`",
    )?;
    fs::write(&stamp, &req).with_context(|| format!("writing {}", stamp.display()))?;
    drop(lock);
    Ok(python_in(&venv))
}

/// `python -m pip install -q` (quiet, no version check), for arguments to follow.
fn pip_install(python: &Path) -> Command {
    let mut cmd = Command::new(python);
    cmd.args(["-m", "pip", "install", "--disable-pip-version-check", "-q"]);
    cmd
}

fn run(cmd: &mut Command, what: &str) -> Result<()> {
    let status = cmd.status().with_context(|| format!("starting {what}"))?;
    if !status.success() {
        bail!("{what} failed with {status}");
    }
    Ok(())
}

/// The wheel of the Python package `smooth_mpc` (`python/`), built by [`ensure_package`].
pub fn wheel_dir(root: &Path) -> PathBuf {
    root.join("target").join("wheels")
}

/// Builds the Python package `smooth_mpc` (`python/`: the PyO3 crate `smooth-mpc-python`
/// and the pure-Python `smooth_mpc/`) with `python -m maturin build --release` into
/// [`wheel_dir`] and installs the wheel into the environment of `python` (replacing an
/// older build). Cargo makes the rebuild of an unchanged crate a no-op; the install takes
/// about a second. Returns the wheel's path.
///
/// # Errors
/// When maturin or pip fails (their output is on stderr), or no wheel was written.
pub fn ensure_package(root: &Path, python: &Path) -> Result<PathBuf> {
    let out = wheel_dir(root);
    // Only this build's wheel is left to install.
    if let Ok(entries) = fs::read_dir(&out) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with("smooth_mpc-") {
                let _ = fs::remove_file(e.path());
            }
        }
    }
    run(
        Command::new(python)
            .args(["-m", "maturin", "build", "--release", "--quiet", "-m"])
            .arg(root.join("python").join("Cargo.toml"))
            .arg("--out")
            .arg(&out),
        "`maturin build` of python/ (the smooth_mpc package)",
    )?;
    let wheel = fs::read_dir(&out)
        .with_context(|| format!("reading {}", out.display()))?
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("smooth_mpc-"))
                && p.extension().is_some_and(|e| e == "whl")
        })
        .with_context(|| format!("maturin wrote no smooth_mpc wheel into {}", out.display()))?;
    run(
        pip_install(python)
            .args(["--force-reinstall", "--no-deps"])
            .arg(&wheel),
        "`pip install` of the smooth_mpc wheel",
    )?;
    Ok(wheel)
}
