//! The comparison charts (smpc run's latency, the campaigns, the benchmarks): a histogram,
//! lines, a CDF and log-log axes, each as PNG and SVG.

use super::*;

/// Writes a histogram of `values` as `<name>.png` and `<name>.svg` into `dir` (40 bins
/// between the smallest and largest value; the caption gives p50, p99 and max).
///
/// # Errors
/// [`PlotError`] naming the font or the file.
pub fn write_histogram(
    dir: &Path,
    name: &str,
    title: &str,
    x_desc: &str,
    values: &[f64],
) -> Result<Vec<PathBuf>, PlotError> {
    check_font()?;
    let mut sorted: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    let q = |f: f64| crate::sim::quantile(&sorted, f);
    let (lo, hi) = range(sorted.iter().copied());
    let bins = 40usize;
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for v in &sorted {
        let b = (((v - lo) / width) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let caption = format!(
        "{title}: p50 {:.1}, p99 {:.1}, max {:.1} ({} samples)",
        q(0.5),
        q(0.99),
        q(1.0),
        sorted.len()
    );
    let mut written = Vec::new();
    pub(super) fn draw<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        caption: &str,
        x_desc: &str,
        (lo, width): (f64, f64),
        counts: &[u32],
        top: u32,
    ) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let hi = lo + width * counts.len() as f64;
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(lo..hi, 0.0..f64::from(top) * 1.05)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc("samples")
            .label_style(("sans-serif", 13))
            .draw()?;
        chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
            let x0 = lo + width * i as f64;
            Rectangle::new([(x0, 0.0), (x0 + width, f64::from(c))], COLORS[0].filled())
        }))?;
        root.present()
    }
    render!(dir, name, SIZE, written, |root| draw(
        root,
        &caption,
        x_desc,
        (lo, width),
        &counts,
        top
    ));
    Ok(written)
}

/// Line plots `<name>.png/.svg` of `series` (label, y per x) over `x`.
///
/// # Errors
/// [`PlotError`] naming the font or the file.
pub fn write_lines(
    dir: &Path,
    name: &str,
    title: &str,
    y_desc: &str,
    x: &[f64],
    series: &[(String, Vec<f64>)],
) -> Result<Vec<PathBuf>, PlotError> {
    let runs: Vec<PlotRun> = series
        .iter()
        .map(|(label, y)| PlotRun {
            label: label.clone(),
            t: x.to_vec(),
            pos: Vec::new(),
            reference: Vec::new(),
            pos_err: y.clone(),
            stage_cost: Vec::new(),
            inputs: Vec::new(),
            states: Vec::new(),
            state_refs: Vec::new(),
        })
        .collect();
    write_xy(dir, name, title, "t [s]", y_desc, &runs)
}

/// Empirical distribution functions `<name>.png/.svg` of each series' values.
///
/// # Errors
/// [`PlotError`] naming the font or the file.
pub fn write_cdf(
    dir: &Path,
    name: &str,
    title: &str,
    x_desc: &str,
    series: &[(String, Vec<f64>)],
) -> Result<Vec<PathBuf>, PlotError> {
    let runs: Vec<PlotRun> = series
        .iter()
        .map(|(label, v)| {
            let mut sorted: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len().max(1) as f64;
            PlotRun {
                label: label.clone(),
                pos_err: (1..=sorted.len()).map(|i| i as f64 / n).collect(),
                t: sorted,
                pos: Vec::new(),
                reference: Vec::new(),
                stage_cost: Vec::new(),
                inputs: Vec::new(),
                states: Vec::new(),
                state_refs: Vec::new(),
            }
        })
        .collect();
    write_xy(dir, name, title, x_desc, "fraction of runs <= x", &runs)
}

fn write_xy(
    dir: &Path,
    name: &str,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    runs: &[PlotRun],
) -> Result<Vec<PathBuf>, PlotError> {
    check_font()?;
    let mut written = Vec::new();
    pub(super) fn draw<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        title: &str,
        x_desc: &str,
        y_desc: &str,
        runs: &[PlotRun],
    ) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        time_plot(
            &root,
            title,
            x_desc,
            y_desc,
            runs,
            &|r| &r.pos_err,
            None,
            false,
            None,
        )?;
        root.present()
    }
    render!(dir, name, SIZE, written, |root| draw(
        root, title, x_desc, y_desc, runs
    ));
    Ok(written)
}

/// A log-log plot `<name>.png/.svg` of each series' (x, y) points (positive values), with
/// a dashed line ∝ x through `reference` (when given): the linear-growth reference a
/// scaling plot is read against.
///
/// # Errors
/// [`PlotError`] naming the font or the file.
pub fn write_loglog(
    dir: &Path,
    name: &str,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[(String, Vec<(f64, f64)>)],
    reference: Option<(f64, f64)>,
) -> Result<Vec<PathBuf>, PlotError> {
    check_font()?;
    let mut written = Vec::new();
    pub(super) fn draw<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        title: &str,
        x_desc: &str,
        y_desc: &str,
        series: &[(String, Vec<(f64, f64)>)],
        reference: Option<(f64, f64)>,
    ) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let pts = || series.iter().flat_map(|(_, p)| p.iter().copied());
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let (x0, x1) = pts()
            .map(|p| p.0)
            .filter(|v| positive(*v))
            .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
        let (y0, y1) = pts()
            .map(|p| p.1)
            .filter(|v| positive(*v))
            .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
        let (x0, x1) = if x0 < x1 {
            (x0 / 1.3, x1 * 1.3)
        } else {
            (1.0, 10.0)
        };
        let (y0, y1) = if y0 < y1 {
            (y0 / 2.0, y1 * 2.0)
        } else {
            (1.0, 10.0)
        };
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(72)
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 13))
            .draw()?;
        for (i, (label, p)) in series.iter().enumerate() {
            let c = COLORS[i % COLORS.len()];
            let p: Vec<(f64, f64)> = p
                .iter()
                .copied()
                .filter(|&(x, y)| positive(x) && positive(y))
                .collect();
            chart
                .draw_series(LineSeries::new(p.clone(), c.stroke_width(2)))?
                .label(label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            chart.draw_series(p.iter().map(|&q| Circle::new(q, 4, c.filled())))?;
        }
        if let Some((px, py)) = reference {
            chart
                .draw_series(DashedLineSeries::new(
                    [(x0, py * x0 / px), (x1, py * x1 / px)],
                    6,
                    4,
                    BLACK.mix(0.6).stroke_width(1),
                ))?
                .label("∝ N (linear growth)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.6)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        root.present()
    }
    render!(dir, name, SIZE, written, |root| draw(
        root, title, x_desc, y_desc, series, reference
    ));
    Ok(written)
}
