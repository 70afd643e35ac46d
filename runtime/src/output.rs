//! Run files (README.md, "Run files"): `trajectory.csv` and `summary.json`.

use std::fmt::Write as _;
use std::path::Path;

use smooth_mpc_control::model::DynamicsModel;

use crate::plot::{PlotError, PlotInfo, PlotRun, write_plots};
use crate::sim::Run;

/// Why writing the run files failed.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The directory or a file could not be written.
    #[error("writing {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The summary could not be serialised.
    #[error("serialising the summary: {0}")]
    Json(#[from] serde_json::Error),
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// The plotted view of a run, labelled `label`: endpoint in the work plane (x, y; a 3-D
/// endpoint is projected), error, stage cost and inputs per sample.
pub fn plot_run<const NX: usize, const NU: usize, const NPOS: usize>(
    label: &str,
    run: &Run<NX, NU, NPOS>,
) -> PlotRun {
    // A 1-D endpoint is drawn over time (its "plane" is t × p), a 2-D or 3-D one in (x, y).
    let plane = |t: f64, p: &nalgebra::SVector<f64, NPOS>| {
        if NPOS > 1 { (p[0], p[1]) } else { (t, p[0]) }
    };
    PlotRun {
        label: label.to_owned(),
        t: run.rows.iter().map(|r| r.t).collect(),
        pos: run.rows.iter().map(|r| plane(r.t, &r.pos)).collect(),
        reference: run.rows.iter().map(|r| plane(r.t, &r.reference)).collect(),
        pos_err: run.rows.iter().map(|r| r.pos_err).collect(),
        stage_cost: run.rows.iter().map(|r| r.stage_cost).collect(),
        inputs: (0..NU)
            .map(|j| run.rows.iter().map(|r| r.u[j]).collect())
            .collect(),
        states: (0..NX)
            .map(|i| run.rows.iter().map(|r| r.x[i]).collect())
            .collect(),
        state_refs: (0..NX)
            .map(|i| run.rows.iter().map(|r| r.x_ref[i]).collect())
            .collect(),
    }
}

/// Axis names, input names and bounds of model `M` for [`write_plots`], titled `title`.
pub fn plot_info<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    title: &str,
) -> PlotInfo {
    PlotInfo {
        title: title.to_owned(),
        input_names: M::INPUT_NAMES.iter().map(|s| (*s).to_owned()).collect(),
        input_bounds: (0..NU)
            .map(|j| (M::INPUT_MIN[j], M::INPUT_MAX[j]))
            .collect(),
        plane: if NPOS > 1 {
            ("x [m]".to_owned(), "y [m]".to_owned())
        } else {
            ("t [s]".to_owned(), "endpoint [m]".to_owned())
        },
        state_names: M::STATE_NAMES.iter().map(|s| (*s).to_owned()).collect(),
        state_bounds: (0..NX)
            .map(|i| (M::STATE_MIN[i], M::STATE_MAX[i]))
            .collect(),
    }
}

/// The CSV text: `t`, states by name, inputs by name, `ref_*`, `pos_err`, `stage_cost`,
/// `solve_time_s` (empty where no solve ended), and for a controller with a preparation
/// phase (RTI) `preparation_time_s` (empty where none ran); then for a model with named
/// path constraints `g_<name>` (g at that sample, ≤ 0 where met) and with online
/// parameters `p_<name>` (their true values at that sample).
pub fn trajectory_csv<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    run: &Run<NX, NU, NPOS>,
) -> String {
    let axes = ["x", "y", "z"];
    let mut s = String::from("t");
    for n in M::STATE_NAMES.iter().chain(M::INPUT_NAMES.iter()) {
        s.push(',');
        s.push_str(n);
    }
    for a in axes.iter().take(NPOS) {
        let _ = write!(s, ",ref_{a}");
    }
    let preparation = run.summary.preparation_time_s.is_some();
    s.push_str(",pos_err,stage_cost,solve_time_s");
    if preparation {
        s.push_str(",preparation_time_s");
    }
    for c in M::PATH_CONSTRAINTS {
        let _ = write!(s, ",g_{}", c.name);
    }
    for p in M::ONLINE_PARAMS {
        let _ = write!(s, ",p_{}", p.name);
    }
    s.push('\n');
    let (nc, np) = (M::PATH_CONSTRAINTS.len(), M::ONLINE_PARAMS.len());
    for (i, r) in run.rows.iter().enumerate() {
        let _ = write!(s, "{}", r.t);
        for v in r.x.iter().chain(r.u.iter()).chain(r.reference.iter()) {
            let _ = write!(s, ",{v}");
        }
        let _ = write!(s, ",{},{},", r.pos_err, r.stage_cost);
        if let Some(t) = r.solve_time {
            let _ = write!(s, "{t}");
        }
        if preparation {
            s.push(',');
            if let Some(t) = r.preparation_time {
                let _ = write!(s, "{t}");
            }
        }
        for v in run
            .constraint_values
            .get(i * nc..(i + 1) * nc)
            .unwrap_or(&[])
        {
            let _ = write!(s, ",{v}");
        }
        for v in run
            .parameter_values
            .get(i * np..(i + 1) * np)
            .unwrap_or(&[])
        {
            let _ = write!(s, ",{v}");
        }
        s.push('\n');
    }
    s
}

/// Writes `text` to `path` through a hidden sibling (`.<name>.tmp`) renamed over it, so a
/// reader never sees a partial file; the sibling is removed if the write fails.
///
/// # Errors
/// The I/O error of the write or the rename.
pub fn write_aside(path: &Path, text: &str) -> std::io::Result<()> {
    let name = path
        .file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy());
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let result = std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes the plots (see [`crate::plot`]), `trajectory.csv` and `summary.json` into `dir`
/// (created if missing); each file is written aside and renamed, so a reader never sees a
/// partial file, and a missing font fails before anything is written.
///
/// # Errors
/// [`OutputError`] naming the path.
pub fn write_run<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    dir: &Path,
    run: &Run<NX, NU, NPOS>,
) -> Result<(), OutputError> {
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| OutputError::Io { path, source }
    };
    crate::plot::check_font()?;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let title = format!(
        "{} {} {}",
        M::NAME,
        run.summary.task,
        run.summary.controller
    );
    write_plots(
        dir,
        &plot_info::<M, NX, NU, NPOS>(&title),
        &[plot_run(&run.summary.controller, run)],
    )?;
    let summary = serde_json::to_string_pretty(&run.summary)? + "\n";
    for (name, text) in [
        ("trajectory.csv", trajectory_csv::<M, NX, NU, NPOS>(run)),
        ("summary.json", summary),
    ] {
        let dest = dir.join(name);
        write_aside(&dest, &text).map_err(io(&dest))?;
    }
    Ok(())
}
