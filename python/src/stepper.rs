//! A controller of any model behind one object-safe interface (states and inputs as
//! slices): its step with the lost-measurement rule, its retargets with smpc's messages,
//! and the factory of the one registry.

use super::*;

/// What one step did, in plain types.
#[derive(Debug, Default)]
pub(super) struct StepInfo {
    pub(super) solve_time: Option<f64>,
    pub(super) slack_used: bool,
    pub(super) failure: Option<String>,
    pub(super) bad_measurement: bool,
}

/// A controller of any model behind one interface (states and inputs as slices).
pub(super) trait Stepper: Send + Sync {
    /// The input for sample `k` at `t` from the measured `x` (`x.len()` = NX checked by
    /// the caller), written into `u` (NU).
    fn step(&mut self, k: usize, t: f64, x: &[f64], u: &mut [f64]) -> StepInfo;
    fn prepare(&mut self);
    fn prediction(&self) -> Option<(usize, Vec<f64>, f64)>;
    fn guarantee_json(&self) -> Option<String>;
    fn inject_solve_failure(&mut self);
    /// A new goal over named states, target, reference table (CSV) or parameter values
    /// from the next solve on; `smpc`'s message for the flag when refused.
    fn retarget(&mut self, to: Retargeting<'_>) -> Result<(), String>;
}

/// What [`Stepper::retarget`] sets.
pub(super) enum Retargeting<'a> {
    Goal(&'a [(String, f64)]),
    Target(&'a [f64]),
    Reference(&'a str),
    Parameters(&'a [(String, f64)]),
}

struct Erased<M, C, const NX: usize, const NU: usize, const NPOS: usize> {
    c: C,
    dt: f64,
    /// The lost-measurement rule's predictor (the task's first state before any).
    predictor: StatePredictor<NX, NU>,
    /// The plant's disturbance bound (`eta=`): above the design's, the guarantee is void.
    plant_eta: f64,
    model: PhantomData<fn() -> M>,
}

impl<M, C, const NX: usize, const NU: usize, const NPOS: usize> Stepper
    for Erased<M, C, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    C: smooth_mpc_runtime::controller::Controller<NX, NU> + Retarget<NX, NU, NPOS> + Send + Sync,
{
    fn retarget(&mut self, to: Retargeting<'_>) -> Result<(), String> {
        use smooth_mpc_runtime::controller::RetargetError;
        // As `smpc … --goal` / `--target` say it.
        let flag = |flag: &str, e: RetargetError| match e {
            RetargetError::Task(e) => cli::task_flag_error(flag, &e),
            e => e.to_string(),
        };
        match to {
            Retargeting::Goal(g) => {
                let named: Vec<(&str, f64)> = g.iter().map(|(n, v)| (n.as_str(), *v)).collect();
                self.c.set_goal(&named).map_err(|e| flag("--goal", e))
            }
            Retargeting::Target(t) => {
                if t.len() != NPOS {
                    return Err(cli::target_length_error::<M, NX, NU, NPOS>(t));
                }
                self.c
                    .set_target(&SVector::from_column_slice(t))
                    .map_err(|e| flag("--target", e))
            }
            Retargeting::Reference(csv) => self
                .c
                .set_reference(csv)
                .map_err(|e| format!("reference: {e}")),
            Retargeting::Parameters(p) => {
                let named: Vec<(&str, f64)> = p.iter().map(|(n, v)| (n.as_str(), *v)).collect();
                self.c.set_parameters(&named).map_err(|e| e.to_string())
            }
        }
    }

    fn step(&mut self, k: usize, t: f64, x: &[f64], u: &mut [f64]) -> StepInfo {
        // As every loop does (`smooth_mpc_control::predict`): an impossible measurement
        // (not finite, or outside the state box by more than 5 % of its width) never
        // reaches the controller; the model's prediction from the last good one does, and
        // it is counted.
        let x = SVector::<f64, NX>::from_column_slice(x);
        let (seen, bad) = self
            .predictor
            .state::<M, NPOS>(Some(&x), STATE_TOLERANCE, self.dt);
        let a = self.c.step(k, t, &seen);
        u.copy_from_slice(a.u.as_slice());
        self.predictor.applied(seen, a.u);
        StepInfo {
            solve_time: a.solve_time,
            slack_used: a.slack_used,
            failure: a.failure.map(|f| f.to_string()),
            bad_measurement: bad,
        }
    }

    fn prepare(&mut self) {
        self.c.prepare();
    }

    fn prediction(&self) -> Option<(usize, Vec<f64>, f64)> {
        self.c
            .prediction()
            .map(|p| (p.k, p.x_hat.as_slice().to_vec(), p.radius))
    }

    fn guarantee_json(&self) -> Option<String> {
        let mut g = self.c.guarantee()?;
        // As `smpc simulate` writes it to summary.json.
        if self.plant_eta > g.eta {
            g.disturbance_exceeds_design = true;
            g.holds = false;
        }
        serde_json::to_string(&g).ok()
    }

    fn inject_solve_failure(&mut self) {
        self.c.inject_solve_failure();
    }
}

fn erase<M, C, const NX: usize, const NU: usize, const NPOS: usize>(
    c: C,
    p: &cli::Prepared<NX, NU, NPOS>,
) -> Box<dyn Stepper>
where
    M: DynamicsModel<NX, NU, NPOS> + Send + Sync + 'static,
    C: smooth_mpc_runtime::controller::Controller<NX, NU>
        + Retarget<NX, NU, NPOS>
        + Send
        + Sync
        + 'static,
{
    Box::new(Erased::<M, C, NX, NU, NPOS> {
        c,
        dt: M::SAMPLE_PERIOD,
        predictor: StatePredictor::new(p.task.initial_state()),
        plant_eta: p.eta,
        model: PhantomData,
    })
}

/// The controller of `a` and its computation budget \[s\].
pub(super) fn controller_model<
    M: DynamicsModel<NX, NU, NPOS> + Send + Sync + 'static,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SimArgs,
) -> Result<(Box<dyn Stepper>, f64), Fail> {
    let p = cli::prepare::<M, NX, NU, NPOS>(&a.c).map_err(|e| Fail::value(&e))?;
    let dt = M::SAMPLE_PERIOD;
    pub(super) fn v(e: impl std::fmt::Display) -> Fail {
        Fail::Value(e.to_string())
    }
    let kind = a.controller.kind();
    let c = p.controller::<M>(kind).map_err(v)?;
    if let Some(smooth) = c.as_smooth() {
        cli::warn_guarantee(smooth, p.eta);
    }
    let budget = kind.budget_samples(&p.controllers) as f64 * dt;
    Ok((erase::<M, _, NX, NU, NPOS>(c, &p), budget))
}
