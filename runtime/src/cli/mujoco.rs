//! The MuJoCo plant (`plants/mujoco/`, Python) started from `smpc`: `plant-sim --engine
//! mujoco` runs it in the foreground, `run --plant mujoco` starts it on a free local port,
//! drives it over the UDP link and collects its statistics into `plant.json`.

use std::io::BufRead as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::{Context, Result, bail};

/// The MuJoCo plant's own disturbances and servos (only with the MuJoCo engine).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct MujocoArgs {
    /// MuJoCo plant: bound of a random force on the end link [N], uniform in the ball,
    /// redrawn each sample.
    #[arg(long)]
    pub force: Option<f64>,
    /// MuJoCo plant: each velocity servo's gain off by up to this fraction (uniform, drawn per
    /// session).
    #[arg(long)]
    pub gain_error: Option<f64>,
    /// MuJoCo plant: uniform noise on each measured state component, up to this.
    #[arg(long)]
    pub sensor_noise: Option<f64>,
    /// MuJoCo plant: time constant of the velocity servos [s; default 0.01] (their gains
    /// follow from the robot's inertia).
    #[arg(long)]
    pub servo_tau: Option<f64>,
}

impl MujocoArgs {
    /// Each flag: its name here, the plant's own name for it, its value.
    fn flags(&self) -> [(&'static str, &'static str, Option<f64>); 4] {
        [
            ("--force", "--force", self.force),
            ("--gain-error", "--gain-error", self.gain_error),
            ("--sensor-noise", "--noise", self.sensor_noise),
            ("--servo-tau", "--servo-tau", self.servo_tau),
        ]
    }

    /// The flags given, as the plant's own (`--force=…`), checked by it.
    pub fn plant_flags(&self) -> Vec<String> {
        self.flags()
            .into_iter()
            .filter_map(|(_, plant, v)| v.map(|v| format!("{plant}={v}")))
            .collect()
    }

    /// An error naming the first flag given, for a plant that is not MuJoCo.
    ///
    /// # Errors
    /// A MuJoCo flag was given.
    pub fn refuse(&self, why: &str) -> Result<()> {
        match self.flags().into_iter().find(|f| f.2.is_some()) {
            Some((flag, _, _)) => bail!("{flag} is a MuJoCo plant's: {why}"),
            None => Ok(()),
        }
    }
}

/// The folder that holds the `plants` package: `$SMPC_PLANTS_DIR`, else this checkout's
/// root.
fn plants_root() -> Result<PathBuf> {
    let root = std::env::var_os("SMPC_PLANTS_DIR").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join(".."),
        PathBuf::from,
    );
    let main = root.join("plants/mujoco/__main__.py");
    if !main.exists() {
        bail!(
            "the MuJoCo plant is not at {} (set $SMPC_PLANTS_DIR to the folder holding `plants/`)",
            main.display()
        );
    }
    Ok(root)
}

/// `python -m plants.mujoco ARGS` with the `plants` package importable.
///
/// # Errors
/// The package is not found.
pub fn command(args: &[String]) -> Result<Command> {
    let root = plants_root()?;
    let mut path = std::ffi::OsString::from(&root);
    if let Some(old) = std::env::var_os("PYTHONPATH") {
        path.push(":");
        path.push(old);
    }
    let mut cmd = Command::new(super::python());
    cmd.args(["-m", "plants.mujoco"])
        .args(args)
        .env("PYTHONPATH", path);
    Ok(cmd)
}

fn start_error(cmd: &Command) -> String {
    format!(
        "starting the MuJoCo plant with {} (set $SMPC_PYTHON to the venv's python, which has mujoco and smooth_mpc: `cargo xtask venv`)",
        cmd.get_program().to_string_lossy()
    )
}

/// `plant-sim --engine mujoco`: the plant in the foreground, its exit code passed on.
///
/// # Errors
/// It cannot be started, or it failed (its message is on stderr).
pub fn serve(args: &[String]) -> Result<()> {
    let mut cmd = command(args)?;
    let status = cmd.status().with_context(|| start_error(&cmd))?;
    if !status.success() {
        bail!("the MuJoCo plant (python -m plants.mujoco) failed ({status})");
    }
    Ok(())
}

/// A fresh pre-shared key for a plant this run starts: 32 random bytes (hex) in a file
/// only the user can read, removed when dropped. So the local link is authenticated
/// without the user's asking.
pub struct EphemeralKey {
    /// The key file.
    pub path: PathBuf,
}

impl EphemeralKey {
    /// Writes a new key file under the temporary directory.
    ///
    /// # Errors
    /// No randomness, or the file cannot be written.
    pub fn new() -> Result<Self> {
        let mut bytes = [0u8; 32];
        getrandom::fill(&mut bytes).map_err(|e| anyhow::anyhow!("no random key: {e}"))?;
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let path = std::env::temp_dir().join(format!(
            "smpc-mujoco-{}-{}.key",
            std::process::id(),
            &hex[..8]
        ));
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create_new(true);
        #[cfg(unix)]
        std::os::unix::fs::OpenOptionsExt::mode(&mut opts, 0o600);
        let mut f = opts
            .open(&path)
            .with_context(|| format!("creating the link key {}", path.display()))?;
        std::io::Write::write_all(&mut f, hex.as_bytes())
            .with_context(|| format!("writing the link key {}", path.display()))?;
        Ok(EphemeralKey { path })
    }
}

impl Drop for EphemeralKey {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// A MuJoCo plant started for one `smpc run`.
pub struct Spawned {
    child: Child,
    /// Where it listens.
    pub addr: std::net::SocketAddr,
    lines: std::sync::mpsc::Receiver<String>,
}

/// Starts the plant on a free port of 127.0.0.1 and waits (up to 60 s) for its `listening
/// on` line.
///
/// # Errors
/// It cannot be started, or exits (or stays silent) before listening.
pub fn spawn(args: &[String]) -> Result<Spawned> {
    let mut all = vec!["--listen=127.0.0.1:0".to_owned()];
    all.extend_from_slice(args);
    let mut cmd = command(&all)?;
    cmd.stdout(Stdio::piped()).stdin(Stdio::null());
    let mut child = cmd.spawn().with_context(|| start_error(&cmd))?;
    let stdout = child.stdout.take().context("the MuJoCo plant's stdout")?;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let first = rx.recv_timeout(std::time::Duration::from_secs(60));
    let addr = first.ok().and_then(|l| {
        l.strip_prefix("listening on ")
            .and_then(|a| a.trim().parse().ok())
    });
    let Some(addr) = addr else {
        let _ = child.kill();
        let status = child.wait()?;
        bail!(
            "the MuJoCo plant did not start listening ({status}; its message is above): {}",
            start_error(&cmd)
        );
    };
    Ok(Spawned {
        child,
        addr,
        lines: rx,
    })
}

impl Spawned {
    /// Waits for the plant to end its session (up to 10 s, then it is killed), prints its
    /// summary line and returns its `plant-sim stats:` JSON.
    ///
    /// # Errors
    /// It failed or sent no statistics.
    pub fn finish(mut self) -> Result<serde_json::Value> {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let status = loop {
            if let Some(s) = self.child.try_wait()? {
                break s;
            }
            if std::time::Instant::now() > deadline {
                let _ = self.child.kill();
                bail!("the MuJoCo plant did not end its session within 10 s of the BYE: killed");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        let mut stats = None;
        while let Ok(line) = self.lines.recv_timeout(std::time::Duration::from_secs(2)) {
            if let Some(json) = line.strip_prefix("plant-sim stats: ") {
                stats = Some(serde_json::from_str(json).context("the MuJoCo plant's stats")?);
            } else {
                println!("{line}");
            }
        }
        if !status.success() {
            bail!("the MuJoCo plant failed ({status})");
        }
        stats.context("the MuJoCo plant printed no `plant-sim stats:` line")
    }
}

impl Drop for Spawned {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
