//! smpc-peers track: the paper's track task (Eq. 45) in closed loop, exported for an NMPC
//! peer to run the same loop, and each controller's solve times.

use super::*;

/// The paper's track task (Eq. 45) in closed loop, for an NMPC peer to run the same loop:
/// the controller's OCP 1 at t = 0, the reference at every sample it needs, the plant's
/// sub-steps, and the project's closed-loop total_cost of each controller.
#[derive(Serialize, Deserialize)]
pub(super) struct Track {
    /// The task: `track` or `reach`.
    #[serde(default)]
    task: String,
    ocp: Ocp1,
    /// Samples of the run (its rows are 0..=samples; the last has no input).
    samples: usize,
    /// x_ref(k δ), k = 0..=samples + N.
    reference: Vec<Vec<f64>>,
    /// RK4 sub-steps of the plant per sample (the CLI's plant).
    plant_substeps: usize,
    /// The project's controllers on this loop: name → total_cost (`summary.json`).
    total_cost: Vec<(String, f64)>,
    /// The same runs' warm solve times (wall clock of each solve along the loop, the first,
    /// cold one left out): name → (median, p99) \[s\].
    #[serde(default)]
    solve_time_s: Vec<(String, f64, f64)>,
    /// RTI's preparation phase (after each input is sent) and a whole RTI sample
    /// (feedback + preparation), warm: (median, p99) \[s\].
    #[serde(default)]
    rti_preparation_s: Option<(f64, f64)>,
    #[serde(default)]
    rti_sample_s: Option<(f64, f64)>,
}

/// A controller whose preparation phase ([`Controller::prepare`]) is timed, the rest
/// passed through: the same run, bit for bit.
pub(super) struct TimedPrepare<C> {
    inner: C,
    /// Wall clock of each preparation \[s\].
    times: Vec<f64>,
}

impl<C: Controller<5, 3>> Controller<5, 3> for TimedPrepare<C> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn step(
        &mut self,
        k: usize,
        t: f64,
        x: &nalgebra::SVector<f64, 5>,
    ) -> smooth_mpc_runtime::controller::Action<3> {
        self.inner.step(k, t, x)
    }
    fn prediction(&self) -> Option<smooth_mpc_runtime::controller::Prediction<5>> {
        self.inner.prediction()
    }
    fn plan_view(&self) -> Option<smooth_mpc_runtime::controller::PlanView<'_, 5>> {
        self.inner.plan_view()
    }
    fn guarantee(&self) -> Option<smooth_mpc_runtime::controller::Guarantee> {
        self.inner.guarantee()
    }
    fn inject_solve_failure(&mut self) {
        self.inner.inject_solve_failure();
    }
    fn prepare(&mut self) {
        let start = Instant::now();
        self.inner.prepare();
        self.times.push(start.elapsed().as_secs_f64());
    }
    fn first_plan(
        &mut self,
        t: f64,
        x: &nalgebra::SVector<f64, 5>,
    ) -> Option<smooth_mpc_runtime::controller::Failure> {
        self.inner.first_plan(t, x)
    }
}

/// Median and p99 (nearest rank) of warm times \[s\].
pub(super) fn median_p99(mut t: Vec<f64>) -> Option<(f64, f64)> {
    t.sort_by(f64::total_cmp);
    if t.is_empty() {
        return None;
    }
    let p99 = t[((0.99 * t.len() as f64).ceil() as usize).clamp(1, t.len()) - 1];
    Some((median(&mut t), p99))
}

/// `peers track DIR` / `peers reach DIR`: writes `DIR/track.json` / `DIR/reach.json`
/// ([`Track`]), the closed loops of the ideal, rti and smooth controllers on the paper's
/// track (or reach) task without disturbance, as `smpc simulate --task …` runs them.
pub(super) fn track(dir: &Path, name: &str) -> Result<()> {
    let task = match name {
        "track" => fixtures::track(),
        "reach" => fixtures::reach(),
        other => bail!("no closed loop `{other}` (reach, track)"),
    };
    let duration = task.default_duration();
    let samples = (duration / arm::SAMPLE_PERIOD).round() as usize;
    let mut s = ocp1_solver()?;
    Arm::set_reference(&mut s.data, &task, 0.0);
    let ocp = ocp1_problem(&s)?;
    let reference = (0..=samples + arm::N_HORIZON)
        .map(|k| {
            task.reference(k as f64 * arm::SAMPLE_PERIOD)
                .x
                .as_slice()
                .to_vec()
        })
        .collect();
    // The controllers and the plant exactly as `smpc simulate --task track` builds them.
    let plant_settings = PlantSettings::for_model::<Arm, 5, 3, 2>(Disturbance::None, 0.0, 0);
    let mut ideal = IdealController::<Arm, 5, 3, 2>::for_model(
        task.clone(),
        IdealSettings::for_model::<Arm, 5, 3, 2>(),
    )?;
    let mut plant = fixtures::plant(plant_settings);
    let ideal_run = smooth_mpc_runtime::sim::simulate(&mut ideal, &mut plant, &task, duration, 0)?;
    let mut rti = TimedPrepare {
        inner: smooth_mpc_runtime::controller::rti::for_model::<Arm, 5, 3, 2>(
            task.clone(),
            IdealSettings::for_model::<Arm, 5, 3, 2>(),
        )?,
        times: Vec::with_capacity(samples + 1),
    };
    let mut plant = fixtures::plant(plant_settings);
    let rti_run = smooth_mpc_runtime::sim::simulate(&mut rti, &mut plant, &task, duration, 0)?;
    // Sample k's feedback (k ≥ 1) follows the preparation run after sample k − 1.
    let feedback: Vec<f64> = rti_run.rows.iter().filter_map(|r| r.solve_time).collect();
    let prep = &rti.times;
    let rti_preparation_s = median_p99(
        prep.iter()
            .take(feedback.len().saturating_sub(1))
            .copied()
            .collect(),
    );
    let rti_sample_s = median_p99(
        feedback
            .iter()
            .skip(1)
            .zip(prep)
            .map(|(f, p)| f + p)
            .collect(),
    );
    let mut smooth = SmoothController::<Arm, 5, 3, 2>::for_model(
        task.clone(),
        SmoothSettings::for_model::<Arm, 5, 3, 2>(),
    )?;
    let mut plant = fixtures::plant(plant_settings);
    let smooth_run =
        smooth_mpc_runtime::sim::simulate(&mut smooth, &mut plant, &task, duration, 0)?;
    let runs = [
        ("ideal", &ideal_run),
        ("rti", &rti_run),
        ("smooth", &smooth_run),
    ];
    let (j_ideal, j_smooth) = (ideal_run.summary.total_cost, smooth_run.summary.total_cost);
    let out = Track {
        task: name.to_owned(),
        ocp,
        samples,
        reference,
        plant_substeps: plant_settings.substeps,
        total_cost: runs
            .iter()
            .map(|(n, r)| ((*n).to_owned(), r.summary.total_cost))
            .collect(),
        solve_time_s: runs
            .iter()
            .map(|(n, rows)| {
                let (median, p99) = warm_times(&rows.rows);
                ((*n).to_owned(), median, p99)
            })
            .collect(),
        rti_preparation_s,
        rti_sample_s,
    };
    std::fs::create_dir_all(dir)?;
    let path = dir.join(format!("{name}.json"));
    std::fs::write(&path, serde_json::to_string(&out)?)
        .with_context(|| format!("writing {}", path.display()))?;
    println!("{name}: ideal J {j_ideal:.6}, smooth J {j_smooth:.6}");
    Ok(())
}

/// Median and p99 (nearest rank) of a run's solve times \[s\], its first (cold) solve left
/// out, as `bench/nmpc_track.py` reports the peers'.
pub(super) fn warm_times(rows: &[smooth_mpc_runtime::record::Row<5, 3, 2>]) -> (f64, f64) {
    median_p99(rows.iter().filter_map(|r| r.solve_time).skip(1).collect())
        .unwrap_or((f64::NAN, f64::NAN))
}
