//! Robust tube-based smooth MPC (Algorithm 2).
//!
//! The plan is changed every m samples. At a switch sample t_k the controller
//! 1. takes over the plan solved ahead for t_k (if the solve succeeded), and from then on
//!    applies u = v*ᵢ + K(x − x*ᵢ) (Eq. 30) sample by sample, clamped to U;
//! 2. predicts x̂(t_{k+m}) with the nominal model from the sampled x(t_k) under that law;
//! 3. solves OCP 2 (Eq. 31–32, one QP of the layout `L`) for t_{k+m}: the initial set
//!    ‖x₀ − x̂‖ ≤ r_m of Lemma 3 (layout `initial = cone`, the paper's Eq. 32a) or x₀ = x̂
//!    (`initial = equality`, used by `smpc`: it halves the initial tube error, since the
//!    real state is within r_m of x̂ either way), dynamics linearised per stage along the shifted plan
//!    (`Linearise::Plan`, the default; `Linearise::Point` is the paper's single point at
//!    x̂), bounds tightened by the tube radius of each stage, terminal ellipsoid with its
//!    exact-penalty slack; the answer waits until t_{k+m}.
//!
//! Dual mode (Algorithms 1–2): for a fixed target, once x is inside the terminal set of
//! the current plan, u = u_ref + K_g(x − x_N*) — K_g the LQR of the model's own Q and R at
//! the goal (not the tube's K, which the tube may have had to make timid), x_N* supplies
//! the joint angles that realise the target endpoint, u_ref is the goal's equilibrium
//! input (zero for the paper's kinematic arm).
//!
//! **Tube radii.** K and the per-stage tightening factors come from [`crate::tube::design`]
//! at the task's goal (x_ref, u_ref at the start). The predicted-set radius is computed at
//! every request along the prediction itself ([`Smooth::prepare`]): the gap between the
//! real and the nominal state obeys r⁺ ≤ ‖Φ_j‖ r + c_R((1 + ‖K‖) r)² + w̄ with Φ_j the
//! closed-loop step linearised at the nominal point (the clipping of the input accounted
//! for), c_R the second-order remainder from the certified η_R and w̄ the disturbance's
//! share ([`crate::tube::closed_loop_step`]), capped by the open-loop Gronwall bound
//! w̄ Σ Lⁱ with L = e^{l1 δ}(1 + δ l2 ‖K‖). The one approximation left: a prediction that
//! crosses the dual-mode boundary is treated as staying on one side. The stage
//! tightening is the row-wise first-order tube of [`crate::tube::TubeDesign`] about the
//! design-time A + BK (`tighten`). Where the tube asks for more than [`MAX_TIGHTENING`]
//! of a bound, or would put the start x̂, the stage's reference or the shifted plan outside
//! it, the tightening is capped, OCP 2 stays feasible, and [`Smooth::tightening_capped`]
//! says that the robust guarantee is void. When no tube with the certified constants fits,
//! the first-order tube at the goal is used ([`crate::tube::TubeKind::FirstOrder`]: a
//! margin, no guarantee). The feedback K is per stage along each plan where the goal's
//! linearisation is controllable in every direction (`along_plan`). That the real state stays inside the predicted set is
//! measured by the simulator (containment), not assumed.
//!
//! **Pieces.** [`Planner`] is the OCP 2 solve (layout, Clarabel, stage data); [`Job`] is one
//! solve's request and answer, preallocated and moved between the two sides; [`Smooth`] is
//! the rest (plan, feedback, dual mode, prediction). [`Controller::step`] runs them in turn
//! on one thread (the simulator); [`crate::scheduler`] runs the planner on a worker thread.

use std::time::Instant;

use crate::model::DynamicsModel;
use nalgebra::{SMatrix, SVector};

use super::{
    Action, Controller, Failure, Guarantee, PlanView, Prediction, Retarget, RetargetError,
    SLACK_USED, ocp1_failure,
};

use crate::engine::{EngineStatus, OcpEngine};
use crate::ocp::{Ocp1Settings, Ocp1Solver};
use crate::qp::{DynamicLayout, Ocp2Data, Ocp2Layout, QpStatus, ocp2_settings};
use crate::riccati::RiccatiSettings;
use crate::settings::{SettingsError, SetupError};
use crate::task::Task;
use crate::tube::{self, Lqr, TubeDesign, TubeSpec};

mod plan;
mod planner;
mod solves_ahead;
mod switch;
pub use plan::{Plan, SolveOutcome};
pub(crate) use plan::{along_plan, tighten};
pub use planner::{Job, Planner};
pub(crate) use switch::Switch;

/// Largest tightening of a bound, as a fraction of its half-range. Where the tube asks for
/// more (the declared η cannot be rejected within U over the horizon, so no robust
/// guarantee exists), the tightening is capped here, OCP 2 stays feasible, and
/// [`Smooth::tightening_capped`] reports that the guarantee is void.
pub const MAX_TIGHTENING: f64 = 0.5;

/// How much costlier (relative) a tightened first plan may be than the untightened one when
/// it needs more terminal slack: within it, the tightened plan is the same local solution
/// moved off the bounds; beyond it, another (worse) local plan.
pub const TIGHTENED_COST_MARGIN: f64 = 0.05;

/// Where OCP 2 linearises the dynamics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Linearise {
    /// Per stage, along the shifted previous plan (default).
    Plan,
    /// Once, at the predicted initial state with the first planned input (Eq. 32b).
    Point,
}

/// Settings of the smooth controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothSettings {
    /// Horizon N of OCP 2 in samples.
    pub horizon: usize,
    /// Samples per plan (the computation budget m, 1 ≤ m ≤ N).
    pub m: usize,
    /// Disturbance bound η₁ used for the tube.
    pub eta: f64,
    /// Linearisation scheme.
    pub linearise: Linearise,
    /// Settings of the initial OCP 1 solve and of the plant model (δ, sub-steps).
    pub ocp1: Ocp1Settings,
}

impl SmoothSettings {
    /// Model `M`'s horizon, the paper's m = 4, the declared η, per-stage linearisation and
    /// [`Ocp1Settings::for_model`].
    #[must_use]
    pub fn for_model<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >() -> Self {
        SmoothSettings {
            horizon: M::N_HORIZON,
            m: crate::settings::DEFAULT_BUDGET,
            eta: M::DISTURBANCE_BOUND,
            linearise: Linearise::Plan,
            ocp1: Ocp1Settings::for_model::<M, NX, NU, NPOS>(),
        }
    }

    /// Checks every field's range (N ≥ m ≥ 1, η finite and ≥ 0, the SQP's settings).
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), SettingsError> {
        crate::settings::check_budget(self.horizon, self.m)?;
        crate::settings::check_nonnegative("eta", self.eta)?;
        self.ocp1.validate()
    }
}

/// The smooth controller on run-time layouts ([`DynamicLayout`]): the type
/// [`Smooth::for_model`] builds.
pub type SmoothController<M, const NX: usize, const NU: usize, const NPOS: usize> =
    Smooth<M, DynamicLayout<NX, NU>, DynamicLayout<NX, NU>, NX, NU, NPOS>;

impl<M, const NX: usize, const NU: usize, const NPOS: usize> SmoothController<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// The smooth controller of model `M` for `task`, on layouts of the model's standard
    /// structure ([`ModelOps::ocp_structure`](crate::model::ModelOps::ocp_structure)) built at run time.
    ///
    /// # Errors
    /// Settings out of range, or a structure the layouts cannot hold.
    pub fn for_model(
        task: Task<NX, NU, NPOS>,
        settings: SmoothSettings,
    ) -> Result<Self, SetupError> {
        settings.validate()?;
        let structure = M::ocp_structure(settings.horizon);
        Smooth::new(
            DynamicLayout::new(structure.clone())?,
            DynamicLayout::new(structure)?,
            task,
            settings,
        )
    }
}

/// Algorithm 2 with the layout `L` (nominal inputs) for OCP 2 and `I` for the first plan.
pub struct Smooth<M, L, I, const NX: usize, const NU: usize, const NPOS: usize> {
    settings: SmoothSettings,
    /// What the tube is designed for (a new goal designs it anew).
    spec: TubeSpec,
    task: Task<NX, NU, NPOS>,
    tube: TubeDesign<NX, NU>,
    /// P^{1/2} and ε of the terminal set (dual mode).
    terminal_factor: nalgebra::SMatrix<f64, NX, NX>,
    eps: f64,
    plan: Plan<NX, NU>,
    planner: Option<Planner<M, L, NX, NU, NPOS>>,
    /// Algorithm 2's switching when the planner is on this thread ([`Controller::step`]).
    switch: Switch<Job<NX, NU, NPOS>, Job<NX, NU, NPOS>>,
    /// Sample at which the next plan is due.
    next_due: usize,
    prediction: Option<Prediction<NX>>,
    initial: Option<Ocp1Solver<M, I, NX, NU, NPOS>>,
    /// The LQR of the model's Q and R at the task's goal ([`ModelOps::first_guess_gain`](crate::model::ModelOps::first_guess_gain)): the law
    /// of dual mode, and of the stabilised first guess of the first plan.
    goal_gain: nalgebra::SMatrix<f64, NU, NX>,
    /// ‖goal_gain‖₂.
    goal_gain_norm: f64,
    /// The open-loop step growth L of [`tube::step_constants`] under `goal_gain` (the
    /// tube's own is `tube.growth`; w̄ does not depend on the gain).
    goal_gain_growth: f64,
    capped: bool,
    /// Fault injection: the next OCP 2 solve fails.
    fail_next: bool,
    /// A new task for the planner on the worker thread, sent with the next job.
    retask: Option<Box<(Task<NX, NU, NPOS>, TubeDesign<NX, NU>)>>,
}

impl<M, L, I, const NX: usize, const NU: usize, const NPOS: usize> Smooth<M, L, I, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
    I: Ocp2Layout<NX, NU>,
{
    /// A smooth controller. `ocp2` must have `input = nominal` (either initial form); `ocp1`
    /// (`initial = equality`) computes the first plan before the run starts.
    ///
    /// # Errors
    /// Settings out of range ([`SmoothSettings::validate`]), or a layout that does not fit
    /// (another horizon than `settings.horizon`, feedback inputs, other dims).
    pub fn new(
        ocp2: L,
        ocp1: I,
        task: Task<NX, NU, NPOS>,
        settings: SmoothSettings,
    ) -> Result<Self, SetupError> {
        settings.validate()?;
        let s = ocp2.layout_structure();
        if s.feedback || s.nx != NX || s.nu != NU {
            return Err(crate::ocp::Ocp1Error::Layout.into());
        }
        if s.n != settings.horizon {
            return Err(SettingsError::LayoutHorizon {
                layout: s.n,
                settings: settings.horizon,
            }
            .into());
        }
        let initial_cone = s.initial_cone;
        let n = s.n;
        let cons = crate::constraints::ConstraintRows::new::<M, NPOS>(&s)
            .map_err(crate::ocp::Ocp1Error::from)?;
        let mut data = Ocp2Data::for_structure(&s);
        M::base_data(&mut data);
        let spec = TubeSpec {
            m: settings.m,
            n,
            dt: settings.ocp1.dt,
            eta: settings.eta,
            initial_cone,
        };
        let goal = task.reference(0.0);
        let tube =
            tube::design_at::<M, NX, NU, NPOS>(&spec, settings.ocp1.substeps, &goal.x, &goal.u);
        let initial = Ocp1Solver::new(ocp1, settings.ocp1)?;
        let goal_gain = M::first_guess_gain(&task, settings.ocp1.dt, settings.ocp1.substeps);
        let goal_gain_norm = tube::norm2(&goal_gain);
        let (_, goal_gain_growth) = tube.bounds.step(goal_gain_norm, spec.dt, spec.eta);
        Ok(Smooth {
            settings,
            spec,
            goal_gain,
            goal_gain_norm,
            goal_gain_growth,
            task: task.clone(),
            terminal_factor: data.terminal_factor,
            eps: data.eps,
            planner: Some(Planner {
                settings,
                task,
                // The structure-exploiting solver where the layout allows it (initial
                // equality; the initial cone keeps Clarabel alone), Clarabel its backup.
                engine: OcpEngine::with_layout(ocp2, RiccatiSettings::default(), ocp2_settings)?,
                data,
                tube: tube.clone(),
                lin: Plan::zeros(n),
                candidate: Plan::zeros(n),
                cons,
                _model: std::marker::PhantomData,
            }),
            tube,
            plan: Plan::zeros(n),
            switch: Switch::new(n),
            retask: None,
            next_due: 0,
            prediction: None,
            initial: Some(initial),
            capped: false,
            fail_next: false,
        })
    }

    /// The tube feedback (K, P, subspace split).
    pub fn lqr(&self) -> &Lqr<NX, NU> {
        &self.tube.lqr
    }

    /// The whole tube design (K, r_m, tightening factors).
    pub fn tube(&self) -> &TubeDesign<NX, NU> {
        &self.tube
    }

    /// Whether some tightening was capped at [`MAX_TIGHTENING`] (the robust guarantee is
    /// void for the declared η).
    pub fn tightening_capped(&self) -> bool {
        self.capped
    }

    /// Samples per plan, m.
    pub fn m(&self) -> usize {
        self.settings.m
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.plan.v.len()
    }

    /// The plan being applied.
    pub fn plan(&self) -> &Plan<NX, NU> {
        &self.plan
    }

    /// Sample at which the next plan is due.
    pub fn next_due(&self) -> usize {
        self.next_due
    }

    /// r_m: the radius of the predicted set after m samples (Lemma 3, discrete).
    pub fn predicted_radius(&self) -> f64 {
        self.tube.r_m
    }

    /// The OCP 2 solver, unless it was moved out by `SolvesAhead::take_solver`.
    pub fn planner(&self) -> Option<&Planner<M, L, NX, NU, NPOS>> {
        self.planner.as_ref()
    }

    /// Sets the Riccati solver's settings (when the layout has one); e.g. an iteration
    /// limit of 1 sends every solve to the Clarabel backup.
    pub fn set_riccati_settings(&mut self, settings: RiccatiSettings) {
        if let Some(p) = &mut self.planner {
            p.engine.set_riccati_settings(settings);
        }
    }

    /// Moves the OCP 2 solver out (for a worker thread); [`Controller::step`] then no longer
    /// works and the caller drives [`Smooth::prepare`] / [`Smooth::adopt`].
    pub(crate) fn take_planner(&mut self) -> Option<Planner<M, L, NX, NU, NPOS>> {
        self.planner.take()
    }

    /// Computes the first plan by OCP 1 from `x` at sample `k` (Algorithm 2's "Require"
    /// step); the first OCP 2 is due at k + m. Does nothing after the first call.
    ///
    /// Returns, the first time, why that OCP 1 ([`Ocp1Solver::solve_cold`]) failed (`None`
    /// when it did not; a plan that failed is still used as the first plan, counted) and
    /// its wall time.
    pub(crate) fn initialise(
        &mut self,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> Option<(Option<Failure>, f64)> {
        let mut init = self.initial.take()?;
        let start = Instant::now();
        M::base_data(&mut init.data);
        init.set_reference(&self.task, t);
        init.data.x_hat = *x;
        let first = init.solve_cold(&self.goal_gain);
        let failure = ocp1_failure(first.status);
        self.plan.x.copy_from_slice(init.states());
        self.plan.v.copy_from_slice(init.inputs());
        // The first plan is followed for m samples under the same disturbance: it gets the
        // tube's tightening too (from a start measured exactly, e₀ = 0). The tightened OCP 1
        // is solved from the untightened plan and, when that does not converge, from a cold
        // start: from a cold start alone the cart-pole's shuttle ends in a far worse local
        // plan (cost 1984 with the terminal slack at 2.0, against 10.9), while from the
        // untightened plan the torque arm's line search fails (that plan leaves the
        // tightened bounds). A tightened plan is kept when it converged without more
        // terminal slack, or with a cost within `TIGHTENED_COST_MARGIN` of the untightened
        // one (the swing-up: slack 0.0011 → 0.0063 at +0.7 % cost; without it, the first
        // plan rode v = 5 m/s and the disturbance pushed the cart over it in 36 of 50
        // seeds). Else the untightened plan stays and the guarantee is void (`capped`).
        if failure.is_none() {
            let slack = init.slack();
            let capped = tighten::<M, NX, NU, NPOS>(&mut init.data, &self.tube, 0.0, x, None);
            // The constraints tightened alike, for a plan that starts at the state itself.
            let tube = &self.tube;
            init.constraint_rows_mut().set_radii(|j| {
                let (rx, ru) = tube.radii(j.min(tube.horizon()), 0.0);
                (rx, ru)
            });
            let good = |r: &crate::ocp::Ocp1Report, s: f64| {
                r.status == crate::ocp::Ocp1Status::Converged
                    && (s <= slack + SLACK_USED
                        || r.cost <= first.cost * (1.0 + TIGHTENED_COST_MARGIN))
            };
            let warm = init.solve();
            let mut kept = good(&warm, init.slack());
            if !kept {
                // The cold solves (two SQP runs) only when the warm one did not do.
                let cold = init.solve_cold(&self.goal_gain);
                kept = good(&cold, init.slack());
            }
            if kept {
                self.plan.x.copy_from_slice(init.states());
                self.plan.v.copy_from_slice(init.inputs());
            }
            self.capped |= capped || !kept;
        }
        // The tube feedback along the first plan, from OCP 1's last linearisation.
        along_plan(
            &self.tube,
            &init.data.q,
            &init.data.r,
            &init.data.a,
            &init.data.b,
            &mut self.plan.k,
        );
        self.plan.start = k;
        self.next_due = k;
        Some((failure, start.elapsed().as_secs_f64()))
    }

    fn input_at(&self, i: usize, x: &SVector<f64, NX>) -> SVector<f64, NU> {
        let n = self.horizon();
        let (xs, vs) = if i < n {
            (self.plan.x[i], self.plan.v[i])
        } else {
            // Past the plan: its end held with the reference's input (the equilibrium
            // input of a goal, which keeps a plant with drift where it is).
            (self.plan.x[n], self.terminal_input())
        };
        let u = vs + self.gain_at(i) * (x - xs);
        M::clamp_input(&u)
    }

    /// The tube feedback at stage `i` of the current plan (the tube's K past its end).
    fn gain_at(&self, i: usize) -> SMatrix<f64, NU, NX> {
        self.plan.gain_at(i, &self.tube.lqr.k)
    }

    /// Fills `job` for the plan due at `due`, from the state `x` sampled at `k`: the
    /// nominal prediction x̂(t_due) under the law being applied and the radius r_m of the
    /// set the real state will lie in (Lemma 3 with the closed-loop step of the module
    /// docs), and the current plan to linearise along.
    pub fn prepare(
        &mut self,
        k: usize,
        due: usize,
        x: &SVector<f64, NX>,
        job: &mut Job<NX, NU, NPOS>,
    ) {
        let (dt, sub) = (self.settings.ocp1.dt, self.settings.ocp1.substeps);
        let t = &self.tube;
        let mut xh = *x;
        // The closed-loop radius along this very prediction: at each nominal point the
        // linearised step Φ = A + BK while the nominal input keeps a margin of ‖K_c‖ r to
        // its bounds (then the real input, within ‖K_c‖ r of it, is not clipped either),
        // else the bound ‖A‖ + ‖B‖‖K‖ that clipping allows; never above the open-loop bound.
        let mut r = 0.0f64;
        for j in k..due {
            let u = self.control(j, &xh);
            // The gain of the law applied there: dual mode's, or the tube's.
            let (k_gain, k_norm, growth) = if self.in_terminal_set(&xh) {
                (self.goal_gain, self.goal_gain_norm, self.goal_gain_growth)
            } else if t.lqr.rank < NX {
                (t.lqr.k, t.k_norm, t.growth)
            } else {
                let kj = self.gain_at(j.saturating_sub(self.plan.start));
                let kn = tube::norm2_bound(&kj);
                (kj, kn, t.bounds.step(kn, dt, 0.0).1)
            };
            let (xn, a, b) = M::rk4_with_jacobians(&xh, &u, dt, sub);
            let inside = (0..NU).all(|c| {
                let reach = k_gain.row(c).norm() * r;
                u[c] - M::INPUT_MIN[c] >= reach && M::INPUT_MAX[c] - u[c] >= reach
            });
            let phi_norm = if inside {
                tube::norm2_bound(&(a + b * k_gain))
            } else {
                tube::norm2_bound(&a) + tube::norm2_bound(&b) * k_norm
            };
            let closed = tube::closed_loop_step(r, phi_norm, t.c_r, k_norm, t.w_bar);
            // The open-loop bound with this gain (Gronwall, `step_constants`).
            r = closed.min(growth * r + t.w_bar);
            xh = xn;
        }
        let r_m = r;
        self.prediction = Some(Prediction {
            k: due,
            x_hat: xh,
            radius: r_m,
        });
        job.due = due;
        job.x_hat = xh;
        job.r_m = r_m;
        if self.retask.is_some() {
            job.retask = self.retask.take();
        }
        job.basis.copy_from(&self.plan);
        self.next_due = due;
    }

    /// Takes over a solved job's plan (when it did not fail); the old plan buffers go into
    /// the job. Returns whether the plan changed. A plan adopted after its due sample is
    /// applied shifted, as the tube allows.
    pub(crate) fn adopt(&mut self, job: &mut Job<NX, NU, NPOS>) -> bool {
        self.capped |= job.outcome.capped;
        if job.outcome.failure.is_some() {
            return false;
        }
        std::mem::swap(&mut self.plan, &mut job.answer);
        true
    }

    /// The law applied at sample `k` in state `x` (the prediction runs the same one): dual
    /// mode inside the terminal set, else the plan with tube feedback.
    pub fn control(&self, k: usize, x: &SVector<f64, NX>) -> SVector<f64, NU> {
        if self.in_terminal_set(x) {
            let n = self.horizon();
            let u = self.terminal_input() + self.goal_gain * (x - self.plan.x[n]);
            M::clamp_input(&u)
        } else {
            self.input_at(k.saturating_sub(self.plan.start), x)
        }
    }

    /// u_ref at the plan's end (zero for the paper's arm).
    fn terminal_input(&self) -> SVector<f64, NU> {
        let end = self.plan.start + self.horizon();
        self.task.reference(end as f64 * self.settings.ocp1.dt).u
    }

    fn in_terminal_set(&self, x: &SVector<f64, NX>) -> bool {
        self.task.is_constant() && {
            let n = self.horizon();
            let e = self.terminal_factor * (x - self.plan.x[n]);
            e.norm() <= self.eps && (self.plan.start > 0)
        }
    }
}

impl<M, L, I, const NX: usize, const NU: usize, const NPOS: usize> Retarget<NX, NU, NPOS>
    for Smooth<M, L, I, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
    I: Ocp2Layout<NX, NU>,
{
    type Model = M;

    fn task(&self) -> &Task<NX, NU, NPOS> {
        &self.task
    }

    /// The next OCP 2 (and, before the loop starts, the first plan) plans for `task`:
    /// the tube (K, P, r_m, the tightening), its terminal set and dual mode's LQR are
    /// designed anew at the new goal, as [`Smooth::new`] designs them at the first. A plan
    /// solved ahead for the old task is still applied when due (with feedback), as any
    /// plan is; the next one is the new task's.
    ///
    /// # Errors
    /// While OCP 2 runs on the scheduler's worker thread, the new task and its tube travel
    /// to the planner with the next job ([`Job::retask`]).
    ///
    /// # Errors
    /// None today (every task that [`Task`]'s checks let through is taken).
    fn set_task(&mut self, task: Task<NX, NU, NPOS>) -> Result<(), RetargetError> {
        let (dt, substeps) = (self.settings.ocp1.dt, self.settings.ocp1.substeps);
        let goal = task.reference(0.0);
        let tube = tube::design_at::<M, NX, NU, NPOS>(&self.spec, substeps, &goal.x, &goal.u);
        self.goal_gain = M::first_guess_gain(&task, dt, substeps);
        self.goal_gain_norm = tube::norm2(&self.goal_gain);
        self.goal_gain_growth = tube
            .bounds
            .step(self.goal_gain_norm, self.spec.dt, self.spec.eta)
            .1;
        match &mut self.planner {
            Some(planner) => {
                planner.task = task.clone();
                planner.tube = tube.clone();
            }
            None => self.retask = Some(Box::new((task.clone(), tube.clone()))),
        }
        self.task = task;
        self.tube = tube;
        Ok(())
    }
}

impl<M, L, I, const NX: usize, const NU: usize, const NPOS: usize> Controller<NX, NU>
    for Smooth<M, L, I, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
    L: Ocp2Layout<NX, NU>,
    I: Ocp2Layout<NX, NU>,
{
    fn name(&self) -> &'static str {
        "smooth"
    }

    fn prediction(&self) -> Option<Prediction<NX>> {
        self.prediction
    }

    fn plan_view(&self) -> Option<PlanView<'_, NX>> {
        // Before the first plan (made by the first step) there is none.
        self.initial.is_none().then(|| PlanView {
            start: self.plan.start,
            x: &self.plan.x,
        })
    }

    fn guarantee(&self) -> Option<Guarantee> {
        Some(Guarantee {
            holds: self.tube.guarantee_holds() && !self.capped,
            theorem1_holds: self.tube.theorem1.holds(),
            tube: self.tube.bounds.kind.as_str(),
            tube_fits: self.tube.fits(),
            tightening_capped: self.capped,
            eta: self.settings.eta,
            r_m: self.tube.r_m,
            disturbance_exceeds_design: false,
        })
    }

    fn inject_solve_failure(&mut self) {
        self.fail_next = true;
    }

    fn first_plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Option<Failure> {
        self.initialise(0, t, x).and_then(|(failure, _)| failure)
    }

    fn step(&mut self, k: usize, t: f64, x: &SVector<f64, NX>) -> Action<NU> {
        let mut action = Action::input(SVector::zeros());
        // The first plan's time is not a solve of the loop's: only a failure is recorded.
        if let Some((failure, _)) = self.initialise(k, t, x) {
            action.failure = failure;
        }
        // The plan solved for this sample is taken over (on failure the current plan goes
        // on, shifted, as the tube allows), then the next is solved for k + m.
        if let Some(mut job) = self.switch.due(k, |j| j.due) {
            action.solve_time = Some(job.outcome.time);
            action.slack_used = job.outcome.slack_used;
            action.failure = job.outcome.failure;
            self.adopt(&mut job);
            self.switch.recycle(job);
        }
        if let Some(mut planner) = self.planner.take() {
            if let Some((mut job, due)) = self.switch.request(k, self.m()) {
                self.prepare(k, due, x, &mut job);
                planner.solve(&mut job);
                if std::mem::take(&mut self.fail_next) {
                    job.outcome.failure = Some(Failure::Injected);
                }
                self.switch.answer(job);
            }
            self.planner = Some(planner);
        }
        action.u = self.control(k, x);
        action
    }
}
