//! smpc-peers scaling: the Riccati solver's and Clarabel's median solve times as the
//! horizon N grows, with the stage data's bytes.

use super::*;

/// One scaling measurement: the median solve time of `solver` at horizon `n`.
#[derive(Serialize, Deserialize)]
pub(super) struct Scaling {
    solver: String,
    n: usize,
    median_s: f64,
    mean_iterations: f64,
    /// Worst relative objective gap to the default Riccati solve of the same instance.
    max_objective_gap: f64,
    /// Riccati rows: the solver's workspace plus the stage data a solve reads, in bytes.
    memory_bytes: Option<usize>,
}

/// Bytes of the stage data the Riccati solver reads (A, B, c, references, bounds).
pub(super) fn stage_data_bytes(d: &Ocp2Data<5, 3>) -> usize {
    use std::mem::size_of_val;
    size_of_val(&d.a[..])
        + size_of_val(&d.b[..])
        + size_of_val(&d.c[..])
        + size_of_val(&d.x_ref[..])
        + size_of_val(&d.x_min[..])
        + size_of_val(&d.x_max[..])
        + size_of_val(&d.u_min[..])
        + size_of_val(&d.u_max[..])
}

/// |a − b| / max(|b|, 1).
pub(super) fn relative_gap(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

pub(super) fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median time and mean iterations of `riccati` over `reps` timed passes of `ds` (after one
/// untimed pass), and its objective on each instance.
pub(super) fn time_riccati(
    riccati: &mut RiccatiSolver<5, 3>,
    ds: &[Ocp2Data<5, 3>],
    reps: usize,
) -> Result<(f64, f64, Vec<f64>)> {
    let (mut times, mut iters, mut costs) = (Vec::new(), 0u32, Vec::new());
    for rep in 0..=reps {
        for d in ds {
            let start = Instant::now();
            let status = riccati.solve(d);
            let elapsed = start.elapsed().as_secs_f64();
            if !status.solved() {
                bail!("Riccati at N = {}: {status:?}", d.horizon());
            }
            if rep == 0 {
                iters += riccati.iterations();
                costs.push(riccati.cost());
            } else {
                times.push(elapsed);
            }
        }
    }
    Ok((
        median(&mut times),
        f64::from(iters) / ds.len() as f64,
        costs,
    ))
}

/// OCP 2 solve time against the horizon N = 10 … 1000 (nx = 5, nu = 3; the data of the
/// `qp` criterion bench: a reach the arm completes by stage 21, so that N changes only the
/// problem's size), for the Riccati solver, the same with Clarabel's total-gap stopping
/// rule, the same on the paper's farther target (whose solution changes between N = 30
/// and 100), and Clarabel (tuned and defaults). Each row has the worst objective gap of
/// its solves to the default Riccati solve of the same instance (the table flags > 1e-6). `DIR/scaling.json` and the log-log
/// plot `DIR/scaling.png/.svg`.
pub(super) fn scaling(dir: &Path, reps: usize) -> Result<()> {
    let mut rows = Vec::new();
    let total = RiccatiSettings {
        gap_measure: GapMeasure::Total,
        ..RiccatiSettings::default()
    };
    for n in [10, 30, 100, 300, 1000] {
        let ds: Vec<Ocp2Data<5, 3>> = (0..8).map(|i| fixtures::straight_arm_data(n, i)).collect();
        let far: Vec<Ocp2Data<5, 3>> = (0..8)
            .map(|i| fixtures::straight_arm_data_to(n, i, fixtures::PAPER_TARGET))
            .collect();
        let mut s = structure("ocp2");
        s.n = n;
        let mut reference: Option<Vec<f64>> = None;
        for (name, settings, data) in [
            ("smooth-mpc Riccati IPM", RiccatiSettings::default(), &ds),
            (
                "smooth-mpc Riccati IPM, Clarabel's total-gap stop",
                total,
                &ds,
            ),
            (
                "smooth-mpc Riccati IPM, the paper's target (2, 6)",
                RiccatiSettings::default(),
                &far,
            ),
        ] {
            let mut riccati = RiccatiSolver::<5, 3>::new(&s, settings)?;
            let (median_s, mean_iterations, costs) = time_riccati(&mut riccati, data, reps)?;
            let mut max_objective_gap = 0.0f64;
            if std::ptr::eq(data, &ds) {
                match &reference {
                    None => reference = Some(costs),
                    Some(r) => {
                        for (a, b) in r.iter().zip(&costs) {
                            max_objective_gap = max_objective_gap.max(relative_gap(*b, *a));
                        }
                    }
                }
            }
            rows.push(Scaling {
                solver: name.to_owned(),
                n,
                median_s,
                mean_iterations,
                max_objective_gap,
                memory_bytes: Some(riccati.workspace_bytes() + stage_data_bytes(&data[0])),
            });
        }
        let qps = ds
            .iter()
            .map(|d| qp::assemble(&s, d))
            .collect::<Result<Vec<_>, _>>()?;
        for (name, settings) in [
            ("clarabel-rs tuned (the controller's)", qp::ocp2_settings()),
            ("clarabel-rs defaults", qp::default_settings()),
        ] {
            let mut solver = QpSolver::new(&qps[0], settings)?;
            let (mut times, mut iters, mut max_objective_gap) = (Vec::new(), 0u32, 0.0f64);
            for rep in 0..=reps.div_ceil(4).max(2) {
                for (i, qp) in qps.iter().enumerate() {
                    solver.update(qp)?;
                    let start = Instant::now();
                    let status = solver.solve();
                    let elapsed = start.elapsed().as_secs_f64();
                    if status != QpStatus::Solved {
                        bail!("{name} at N = {n}: {status:?}");
                    }
                    if rep == 0 {
                        iters += solver.iterations();
                        let j = solver.objective() + ds[i].cost_constant();
                        let want = reference.as_ref().map_or(j, |r| r[i]);
                        max_objective_gap = max_objective_gap.max(relative_gap(j, want));
                    } else {
                        times.push(elapsed);
                    }
                }
            }
            rows.push(Scaling {
                solver: name.to_owned(),
                n,
                median_s: median(&mut times),
                mean_iterations: f64::from(iters) / qps.len() as f64,
                max_objective_gap,
                memory_bytes: None,
            });
        }
    }
    std::fs::create_dir_all(dir)?;
    let path = dir.join("scaling.json");
    std::fs::write(&path, serde_json::to_string(&rows)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for r in &rows {
        match series.iter_mut().find(|(name, _)| *name == r.solver) {
            Some((_, p)) => p.push((r.n as f64, r.median_s * 1e6)),
            None => series.push((r.solver.clone(), vec![(r.n as f64, r.median_s * 1e6)])),
        }
    }
    smooth_mpc_runtime::plot::write_loglog(
        dir,
        "scaling",
        "OCP 2 solve time vs horizon (nx = 5, nu = 3), median",
        "horizon N",
        "solve time [µs]",
        &series,
        series
            .first()
            .and_then(|(_, p)| p.iter().copied().find(|q| q.0 == 30.0)),
    )?;
    Ok(())
}
