//! Plots of runs (README.md, "Run files"; the paper's Fig. 2–3): `trajectory`, `error`, `cost` and
//! `inputs`, each as PNG and SVG, one curve per run so that the demo compares controllers.
//!
//! Labels need a TrueType font: `SMPC_FONT=/path/font.ttf`, else the first of
//! [`FONT_CANDIDATES`] that exists (Debian/Ubuntu `fonts-dejavu-core`, Liberation, Noto,
//! macOS Arial). Without one, [`write_plots`] fails with [`PlotError::NoFont`] naming them.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

pub use charts::{write_cdf, write_histogram, write_lines, write_loglog};

/// Font files tried in order when `SMPC_FONT` is not set.
pub const FONT_CANDIDATES: [&str; 6] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/noto/NotoSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
];

/// Why the plots could not be written.
#[derive(Debug, Clone, thiserror::Error, PartialEq, Eq)]
pub enum PlotError {
    /// No usable font.
    #[error(
        "no TrueType font for the plot labels: set SMPC_FONT=/path/to/font.ttf or install one of {candidates} (Debian: apt-get install fonts-dejavu-core)"
    )]
    NoFont {
        /// The paths tried.
        candidates: String,
    },
    /// `SMPC_FONT` names a file that cannot be used.
    #[error("SMPC_FONT={path}: {reason}")]
    BadFont {
        /// The path.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// Drawing or writing a file failed.
    #[error("writing {path}: {reason}")]
    Draw {
        /// The file.
        path: String,
        /// What failed.
        reason: String,
    },
}

/// One run as plotted: its name and its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotRun {
    /// Legend label (the controller).
    pub label: String,
    /// Sample times \[s\].
    pub t: Vec<f64>,
    /// Endpoint in the work plane (x, y) per sample.
    pub pos: Vec<(f64, f64)>,
    /// Reference endpoint in the work plane per sample.
    pub reference: Vec<(f64, f64)>,
    /// ‖p − p^T‖ per sample.
    pub pos_err: Vec<f64>,
    /// Stage cost per sample.
    pub stage_cost: Vec<f64>,
    /// Inputs per sample, one vector per input.
    pub inputs: Vec<Vec<f64>>,
    /// States per sample, one vector per state.
    pub states: Vec<Vec<f64>>,
    /// The reference of each state per sample.
    pub state_refs: Vec<Vec<f64>>,
}

/// What the plots say about the model.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotInfo {
    /// Title prefix, e.g. `three_link_planar reach`.
    pub title: String,
    /// Input names.
    pub input_names: Vec<String>,
    /// Input bounds (min, max), drawn as dashed lines.
    pub input_bounds: Vec<(f64, f64)>,
    /// Axis labels (with units) of the endpoint plot: the work plane, or time and the
    /// coordinate for a 1-D endpoint.
    pub plane: (String, String),
    /// State names.
    pub state_names: Vec<String>,
    /// State bounds (min, max), drawn as dashed lines.
    pub state_bounds: Vec<(f64, f64)>,
}

/// The series colours (matplotlib's "tab10" order), so up to 8 series stay apart.
const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];
const SIZE: (u32, u32) = (800, 560);

/// Finds and registers the label font (once per process).
///
/// # Errors
/// [`PlotError::NoFont`] or [`PlotError::BadFont`].
pub fn check_font() -> Result<(), PlotError> {
    static FONT: OnceLock<Result<(), PlotError>> = OnceLock::new();
    FONT.get_or_init(|| {
        let (path, explicit) = match std::env::var_os("SMPC_FONT") {
            Some(p) => (PathBuf::from(p), true),
            None => match FONT_CANDIDATES.iter().map(Path::new).find(|p| p.is_file()) {
                Some(p) => (p.to_path_buf(), false),
                None => {
                    return Err(PlotError::NoFont {
                        candidates: FONT_CANDIDATES.join(", "),
                    });
                }
            },
        };
        let bad = |reason: String| PlotError::BadFont {
            path: path.display().to_string(),
            reason,
        };
        let bytes = std::fs::read(&path).map_err(|e| bad(e.to_string()))?;
        // Registered once per process; plotters keeps the bytes for its lifetime.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| {
            if explicit {
                bad("not a TrueType/OpenType font".to_owned())
            } else {
                PlotError::NoFont {
                    candidates: FONT_CANDIDATES.join(", "),
                }
            }
        })
    })
    .clone()
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9 + 1e-3 * hi.abs().max(lo.abs()));
    (lo - pad, hi + pad)
}

/// Draws `$body` (with `$root` a drawing area) once with each backend into `<name>.png` and
/// `<name>.svg` under `$dir`, each drawn aside and renamed; pushes the paths to `$written`.
macro_rules! render {
    ($dir:expr, $name:expr, $size:expr, $written:expr, |$root:ident| $body:expr) => {{
        for ext in ["png", "svg"] {
            let dest = $dir.join(format!("{}.{ext}", $name));
            let tmp = $dir.join(format!(".{}.tmp.{ext}", $name));
            let fail = |reason: String| PlotError::Draw {
                path: dest.display().to_string(),
                reason,
            };
            let drawn = if ext == "png" {
                let $root = BitMapBackend::new(&tmp, $size).into_drawing_area();
                $body.map_err(|e| fail(e.to_string()))
            } else {
                let $root = SVGBackend::new(&tmp, $size).into_drawing_area();
                $body.map_err(|e| fail(e.to_string()))
            };
            drawn?;
            std::fs::rename(&tmp, &dest).map_err(|e| fail(e.to_string()))?;
            $written.push(dest);
        }
    }};
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A time plot of one quantity per run.
#[allow(clippy::too_many_arguments)]
fn time_plot<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    x_desc: &str,
    y_desc: &str,
    runs: &[PlotRun],
    value: &dyn Fn(&PlotRun) -> &[f64],
    bounds: Option<(f64, f64)>,
    steps: bool,
    reference: Option<&[f64]>,
) -> DrawResult<DB> {
    let (t0, t1) = range(runs.iter().flat_map(|r| r.t.iter().copied()));
    let extra = bounds.into_iter().flat_map(|(a, b)| [a, b]);
    let (y0, y1) = range(
        runs.iter()
            .flat_map(|r| value(r).iter().copied())
            .chain(extra)
            .chain(reference.into_iter().flatten().copied()),
    );
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(t0..t1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 13))
        .draw()?;
    for (i, r) in runs.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        let v = value(r);
        // Zero-order hold: a held value is drawn flat until the next sample.
        let points: Vec<(f64, f64)> = if steps {
            r.t.iter()
                .zip(v)
                .enumerate()
                .flat_map(|(k, (&t, &y))| {
                    let next = r.t.get(k + 1).copied().unwrap_or(t);
                    [(t, y), (next, y)]
                })
                .collect()
        } else {
            r.t.iter().copied().zip(v.iter().copied()).collect()
        };
        chart
            .draw_series(LineSeries::new(points, c.stroke_width(2)))?
            .label(r.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    if let (Some(r), Some(first)) = (reference, runs.first()) {
        chart
            .draw_series(DashedLineSeries::new(
                first.t.iter().copied().zip(r.iter().copied()),
                8,
                4,
                BLACK.stroke_width(2),
            ))?
            .label("reference")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    }
    if let Some((lo, hi)) = bounds {
        for v in [lo, hi] {
            chart.draw_series(DashedLineSeries::new(
                [(t0, v), (t1, v)],
                6,
                4,
                BLACK.mix(0.6).stroke_width(1),
            ))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

fn trajectory<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    info: &PlotInfo,
    runs: &[PlotRun],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let all = || {
        runs.iter()
            .flat_map(|r| r.pos.iter().chain(r.reference.iter()).copied())
    };
    let (x0, x1) = range(all().map(|p| p.0));
    let (y0, y1) = range(all().map(|p| p.1));
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("{}: endpoint in the work plane", info.title),
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(info.plane.0.as_str())
        .y_desc(info.plane.1.as_str())
        .label_style(("sans-serif", 13))
        .draw()?;
    if let Some(r) = runs.first() {
        chart
            .draw_series(DashedLineSeries::new(
                r.reference.iter().copied(),
                8,
                4,
                BLACK.stroke_width(2),
            ))?
            .label("reference")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        if let Some(&start) = r.pos.first() {
            chart.draw_series([Circle::new(start, 5, BLACK.filled())])?;
        }
    }
    for (i, r) in runs.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(r.pos.iter().copied(), c.stroke_width(2)))?
            .label(r.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()
}

fn single<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    caption: &str,
    y_desc: &str,
    runs: &[PlotRun],
    value: &dyn Fn(&PlotRun) -> &[f64],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    time_plot(
        root, caption, "t [s]", y_desc, runs, value, None, false, None,
    )?;
    root.present()
}

fn inputs<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    info: &PlotInfo,
    runs: &[PlotRun],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let n = info.input_names.len().max(1);
    let areas = root.split_evenly((n, 1));
    for (j, area) in areas.iter().enumerate().take(info.input_names.len()) {
        let caption = if j == 0 {
            format!(
                "{}: inputs, held over each sample (dashed: bounds)",
                info.title
            )
        } else {
            String::new()
        };
        fn input(r: &PlotRun, j: usize) -> &[f64] {
            r.inputs.get(j).map_or(&[], |v| v)
        }
        time_plot(
            area,
            &caption,
            "t [s]",
            &info.input_names[j],
            runs,
            &|r| input(r, j),
            info.input_bounds.get(j).copied(),
            true,
            None,
        )?;
    }
    root.present()
}

fn states<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    info: &PlotInfo,
    runs: &[PlotRun],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let n = info.state_names.len().max(1);
    let areas = root.split_evenly((n, 1));
    fn state(r: &PlotRun, i: usize) -> &[f64] {
        r.states.get(i).map_or(&[], |v| v)
    }
    for (i, area) in areas.iter().enumerate().take(info.state_names.len()) {
        let caption = if i == 0 {
            format!("{}: states (dashed: bounds; black: reference)", info.title)
        } else {
            String::new()
        };
        let reference = runs
            .first()
            .and_then(|r| r.state_refs.get(i))
            .map(Vec::as_slice);
        time_plot(
            area,
            &caption,
            "t [s]",
            &info.state_names[i],
            runs,
            &|r| state(r, i),
            info.state_bounds.get(i).copied(),
            false,
            reference,
        )?;
    }
    root.present()
}

/// Writes `trajectory`, `error`, `cost` and `inputs` as `.png` and `.svg` into `dir`, each
/// drawn aside and renamed. Returns the files written.
///
/// # Errors
/// [`PlotError`] naming the font or the file.
pub fn write_plots(
    dir: &Path,
    info: &PlotInfo,
    runs: &[PlotRun],
) -> Result<Vec<PathBuf>, PlotError> {
    check_font()?;
    let mut written = Vec::new();
    let error_caption = format!("{}: position error", info.title);
    let cost_caption = format!("{}: stage cost", info.title);
    for name in ["trajectory", "error", "cost", "inputs", "states"] {
        let size = match name {
            "inputs" => (800, 240 * info.input_names.len().max(1) as u32),
            "states" => (800, 200 * info.state_names.len().max(1) as u32),
            _ => SIZE,
        };
        render!(dir, name, size, written, |root| match name {
            "trajectory" => trajectory(&root, info, runs),
            "error" => single(&root, &error_caption, "|p - p_ref| [m]", runs, &|r| &r
                .pos_err),
            "cost" => single(&root, &cost_caption, "stage cost", runs, &|r| &r.stage_cost),
            "states" => states(&root, info, runs),
            _ => inputs(&root, info, runs),
        });
    }
    Ok(written)
}

// After `render!`, which the charts use.
mod charts;
