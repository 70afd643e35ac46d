//! `smpc check`: the numbers the theory depends on, as computed from the model.
//!
//! Dims, the certified constants l1, l2, η_R of Assumptions 1–2 (with the sampled maxima),
//! and the tube: K by the Riccati equation ([`crate::tube::design_at`], the design the
//! smooth controller makes, R scale and first-order fallback included) at the goal of the
//! model's first named task (at the initial state with zero input when it has none), its
//! controllable subspace, A + BK stability on it (Theorem 1 (i), Eq. 33), the
//! predicted-set radius r_m both ways, condition (34) in the paper's and the closed-loop
//! form, and why the guarantee is void where it is.

use crate::model::{CertifiedBound, DynamicsModel, ModelInfo};
use serde::Serialize;

use crate::tube::{self, TubeSpec};
use std::fmt::Write as _;

/// A certified bound with its sampled maximum (`{certified, sampled}` in JSON).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoundReport {
    /// Proven upper bound over the constraint box.
    pub certified: f64,
    /// Largest value found by dense sampling.
    pub sampled: f64,
}

impl From<CertifiedBound> for BoundReport {
    fn from(b: CertifiedBound) -> Self {
        BoundReport {
            certified: b.certified,
            sampled: b.sampled,
        }
    }
}

/// Everything `smpc check` reports about one model.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// Model name.
    pub model: String,
    /// Number of states.
    pub nx: usize,
    /// Number of inputs.
    pub nu: usize,
    /// Endpoint dimension.
    pub npos: usize,
    /// Sample period δ \[s\].
    pub sample_period: f64,
    /// Horizon N.
    pub horizon: usize,
    /// Declared disturbance bound η₁.
    pub disturbance_bound: f64,
    /// l1 ≥ sup‖∂f/∂x‖₂ over the constraint box.
    pub l1: BoundReport,
    /// l2 ≥ sup‖∂f/∂u‖₂.
    pub l2: BoundReport,
    /// η_R ≥ sup (Σᵢ‖∇²fᵢ‖₂²)^½.
    pub eta_r: BoundReport,
    /// Tube design and Theorem 1, when computed (see [`CheckReport::with_tube`]).
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub tube: Option<TubeReport>,
}

/// r_m, the predicted-set radius after m samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RadiusReport {
    /// What the smooth controller's design uses: the smaller of `open_loop` and
    /// `closed_loop`.
    pub tight: f64,
    /// Discrete Gronwall with the sound growth factor L = e^{l1 δ}(1 + δ l2 ‖K‖).
    pub open_loop: f64,
    /// The closed-loop recursion at the design point (‖A + BK‖, remainder c_R from η_R).
    pub closed_loop: f64,
    /// The paper's m·η·(1 + l1)^m (Eq. 18).
    pub paper: f64,
}

/// The tube section of `smpc check`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TubeReport {
    /// Computation budget m \[samples\].
    pub m: usize,
    /// Where K was designed: `"goal of task NAME"` or `"initial state"`.
    pub design_point: String,
    /// `"certified"` or `"first-order"` ([`crate::tube::TubeKind`]).
    pub tube_kind: &'static str,
    /// r*, the closed-loop invariant radius (`null` when none exists).
    pub invariant: Option<f64>,
    /// (34) in the paper's form, m(1 + l1)^m ≤ Σᵢ‖(A + BK)ⁱ‖.
    pub paper_34_holds: bool,
    /// Why the guarantee is void (`null` when it holds).
    pub void_reason: Option<String>,
    /// Feedback gain K (rows per input).
    pub k: Vec<Vec<f64>>,
    /// dim of the controllable subspace.
    pub controllable_dim: usize,
    /// Spectral radius of A + BK on the controllable subspace.
    pub closed_loop_radius: f64,
    /// Spectral radius of A on the complement (1: uncorrectable drift such as p − FK(θ)).
    pub uncontrollable_radius: f64,
    /// r_m both ways.
    pub r_m: RadiusReport,
    /// A + BK Schur-stable on the controllable subspace (Eq. 33).
    pub abk_stable: bool,
    /// m(1 + l1)^m, the left side of (34) divided by η.
    pub theorem1_lhs: f64,
    /// Σᵢ‖(A + BK)ⁱ‖ on the controllable subspace, the right side of (34) divided by η.
    pub theorem1_rhs: f64,
    /// (33) and (34), in the paper's or the closed-loop form (r_m ≤ r*).
    pub theorem1_holds: bool,
    /// Factor on the model's R that the tube design chose for K.
    pub r_scale: f64,
    /// ‖K‖₂.
    pub k_norm: f64,
    /// Per-sample disturbance bound w̄ = η₁ δ e^{l1 δ}.
    pub w_bar: f64,
    /// Step Lipschitz constant L = e^{l1 δ}(1 + δ l2 ‖K‖) of r_m.
    pub growth: f64,
    /// Largest input tightening over the horizon / half-range (uncapped).
    pub input_tightening_fraction: f64,
    /// Largest joint-state tightening over the horizon / half-range (uncapped).
    pub state_tightening_fraction: f64,
    /// The tightening fits the bounds (≤ 0.5 of every input range, ≤ 0.25 of every state range).
    pub tube_fits: bool,
    /// Theorem 1 holds, the tube fits, and every hard named constraint leaves room for its
    /// tightening at the design point: the robust guarantee holds for this m, δ, η.
    pub guarantee_holds: bool,
    /// The model's named constraints at the design point (empty: it has none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub constraints: Vec<ConstraintReport>,
}

/// One named constraint in `smpc check` (`constraints` in JSON).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConstraintReport {
    /// Its name.
    pub name: String,
    /// `path` or `terminal`.
    pub kind: &'static str,
    /// `hard` or `soft`.
    pub keep: &'static str,
    /// Its Jacobian in (x, u) is constant.
    pub linear: bool,
    /// L_gx ≥ sup‖∂g/∂x‖₂ over X × U × P.
    pub lipschitz_x: BoundReport,
    /// L_gu ≥ sup‖∂g/∂u‖₂.
    pub lipschitz_u: BoundReport,
    /// H_g ≥ sup‖∇²g‖₂.
    pub curvature: BoundReport,
    /// g at the design point (with its task's parameters).
    pub value: f64,
    /// The tube's tightening there, at the horizon's last stage (the largest radii; 0 for
    /// a soft one).
    pub margin: f64,
    /// g + margin ≤ 0: the tightened constraint leaves the design point inside.
    pub room: bool,
}

impl CheckReport {
    /// The report for `m`.
    pub fn new(m: &ModelInfo) -> Self {
        CheckReport {
            model: m.name.to_owned(),
            nx: m.nx,
            nu: m.nu,
            npos: m.npos,
            sample_period: m.sample_period,
            horizon: m.horizon,
            disturbance_bound: m.disturbance_bound,
            l1: m.bounds.l1.into(),
            l2: m.bounds.l2.into(),
            eta_r: m.bounds.eta_r.into(),
            tube: None,
        }
    }

    /// The report with its tube section for model `M` and budget `m`.
    pub fn with_tube<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        info: &ModelInfo,
        m: usize,
    ) -> Self {
        let mut r = CheckReport::new(info);
        r.tube = Some(tube_report::<M, NX, NU, NPOS>(m));
        r
    }

    /// Human-readable form.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "model {}", self.model);
        let _ = writeln!(
            s,
            "  dims          nx = {}, nu = {}, npos = {}; delta = {} s, N = {}, eta1 = {}",
            self.nx, self.nu, self.npos, self.sample_period, self.horizon, self.disturbance_bound
        );
        let _ = writeln!(
            s,
            "  bound                          certified  sampled max   gap"
        );
        for (name, b) in [
            ("l1    >= sup |df/dx|_2 [1/s]", self.l1),
            ("l2    >= sup |df/du|_2", self.l2),
            ("eta_R >= sup |d2f|", self.eta_r),
        ] {
            let gap = if b.sampled > 0.0 {
                format!("{:+.1} %", 100.0 * (b.certified / b.sampled - 1.0))
            } else {
                "-".to_owned()
            };
            let _ = writeln!(
                s,
                "  {name:<29} {:>12.4e} {:>12.4e}   {gap}",
                b.certified, b.sampled
            );
        }
        if let Some(t) = &self.tube {
            let _ = writeln!(
                s,
                "  tube (m = {}, {}): K by DARE at the {}",
                t.m, t.tube_kind, t.design_point
            );
            let _ = writeln!(
                s,
                "    controllable subspace dim {} of {}; A+BK radius on it {:.4} ({}); A on the rest {:.4}",
                t.controllable_dim,
                self.nx,
                t.closed_loop_radius,
                if t.abk_stable { "stable" } else { "NOT stable" },
                t.uncontrollable_radius
            );
            let _ = writeln!(
                s,
                "    r_m {:.4e} (state units) = min(closed loop {:.4e}, open loop {:.4e});   paper m*eta*(1+l1)^m {:.4e}",
                t.r_m.tight, t.r_m.closed_loop, t.r_m.open_loop, t.r_m.paper
            );
            let _ = writeln!(
                s,
                "    Theorem 1 (34), paper's form: m(1+l1)^m = {:.4e} <= sum ||(A+BK)^i|| = {:.4e}: {}",
                t.theorem1_lhs,
                t.theorem1_rhs,
                if t.paper_34_holds {
                    "holds"
                } else {
                    "does not hold"
                }
            );
            let _ = writeln!(
                s,
                "    Theorem 1 (34), closed loop: r_m {:.4e} <= invariant radius {}: {}",
                t.r_m.tight,
                t.invariant
                    .map_or_else(|| "none".to_owned(), |v| format!("{v:.4e}")),
                if t.invariant.is_some_and(|v| t.r_m.tight <= v) {
                    "holds"
                } else {
                    "does not hold"
                }
            );
            let _ = writeln!(
                s,
                "    K: R x {} (|K| = {:.4e}); w = {:.4e}, L = {:.4e}; tightening wants {:.3} of the input range, {:.3} of a state range: {}",
                t.r_scale,
                t.k_norm,
                t.w_bar,
                t.growth,
                t.input_tightening_fraction,
                t.state_tightening_fraction,
                if t.tube_fits {
                    "fits"
                } else {
                    "does NOT fit (capped at 0.5 in OCP 2)"
                }
            );
            for c in &t.constraints {
                let _ = writeln!(
                    s,
                    "    {} {} constraint `{}`{}: L_gx {:.4e} (sampled {:.4e}), L_gu {:.4e}, H_g {:.4e}; at the design point g = {:.4e}, tube margin {:.4e}: {}",
                    c.keep,
                    c.kind,
                    c.name,
                    if c.linear { " (linear)" } else { "" },
                    c.lipschitz_x.certified,
                    c.lipschitz_x.sampled,
                    c.lipschitz_u.certified,
                    c.curvature.certified,
                    c.value,
                    c.margin,
                    if c.keep == "soft" {
                        "soft (its slack takes what the tube does not fit)"
                    } else if c.room {
                        "leaves room"
                    } else {
                        "leaves NO room"
                    }
                );
            }
            let _ = writeln!(
                s,
                "    robust guarantee: {}",
                if t.guarantee_holds {
                    "holds for this design (a run voids it where a tightening must be capped short of its start, reference or bounds: summary.json's `tightening_capped`, warned)".to_owned()
                } else {
                    format!(
                        "VOID for the declared eta: {} (runs still work; containment is measured)",
                        t.void_reason.as_deref().unwrap_or("-")
                    )
                }
            );
        }
        s
    }
}

/// The tube section for model `M` (see the module docs).
pub(crate) fn tube_report<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    m: usize,
) -> TubeReport {
    let spec = TubeSpec {
        m,
        n: M::N_HORIZON,
        dt: M::SAMPLE_PERIOD,
        eta: M::DISTURBANCE_BOUND,
        initial_cone: false,
    };
    // At the first named task's goal, as the smooth controller designs it for that task.
    let goal = M::TASKS.first().and_then(|t| {
        crate::task::Task::<NX, NU, NPOS>::named::<M>(t.name)
            .ok()
            .map(|task| (t.name, task.reference(0.0), task))
    });
    let (design_point, design, constraints) = match &goal {
        Some((name, r, task)) => {
            let design = tube::design_at::<M, NX, NU, NPOS>(
                &spec,
                crate::dynamics::RK4_SUBSTEPS,
                &r.x,
                &r.u,
            );
            let c = constraint_reports::<M, NX, NU, NPOS>(Some(task), &r.x, &r.u, &design);
            (format!("goal of task {name}"), design, c)
        }
        None => {
            let design = tube::design_at_initial_state::<M, NX, NU, NPOS>(
                &spec,
                crate::dynamics::RK4_SUBSTEPS,
            );
            let x0 = nalgebra::SVector::from(M::INITIAL_STATE);
            let c = constraint_reports::<M, NX, NU, NPOS>(
                None,
                &x0,
                &nalgebra::SVector::zeros(),
                &design,
            );
            (
                "initial state with zero input (the model has no named task; the controller designs it at its task's goal)".to_owned(),
                design,
                c,
            )
        }
    };
    let l = &design.lqr;
    let t1 = design.theorem1;
    TubeReport {
        m,
        tube_kind: design.bounds.kind.as_str(),
        invariant: t1.invariant.is_finite().then_some(t1.invariant),
        paper_34_holds: t1.paper_holds(),
        k: (0..NU)
            .map(|i| (0..NX).map(|j| l.k[(i, j)]).collect())
            .collect(),
        controllable_dim: l.rank,
        closed_loop_radius: l.closed_loop_radius,
        uncontrollable_radius: l.uncontrollable_radius,
        r_m: RadiusReport {
            tight: design.r_m,
            open_loop: design.r_m_open_loop,
            closed_loop: design.r_m_closed_loop,
            paper: m as f64 * M::DISTURBANCE_BOUND * (1.0 + M::BOUNDS.l1.certified).powi(m as i32),
        },
        abk_stable: t1.abk_stable,
        theorem1_lhs: t1.lhs,
        theorem1_rhs: t1.rhs,
        theorem1_holds: t1.holds(),
        r_scale: design.r_scale,
        k_norm: design.k_norm,
        w_bar: design.w_bar,
        growth: design.growth,
        input_tightening_fraction: design.input_fraction,
        state_tightening_fraction: design.state_fraction,
        tube_fits: design.fits(),
        guarantee_holds: design.guarantee_holds() && constraints.iter().all(|c| c.room),
        void_reason: match constraints.iter().find(|c| !c.room) {
            Some(c) if design.guarantee_holds() => Some(format!(
                "the tube's tightening of the hard {} constraint `{}` leaves no room at the {design_point}: g = {:.4e}, margin {:.4e}",
                c.kind, c.name, c.value, c.margin
            )),
            _ => design.void_reason(),
        },
        design_point,
        constraints,
    }
}

/// The named constraints of `M` at the design point `(x, u)` with `task`'s parameters, each
/// hard one tightened by the radii of the tube's last stage.
fn constraint_reports<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    task: Option<&crate::task::Task<NX, NU, NPOS>>,
    x: &nalgebra::SVector<f64, NX>,
    u: &nalgebra::SVector<f64, NU>,
    design: &tube::TubeDesign<NX, NU>,
) -> Vec<ConstraintReport> {
    use nalgebra::SVector;
    let mut p: Vec<f64> = M::ONLINE_PARAMS.iter().map(|p| p.nominal).collect();
    if let Some(t) = task {
        t.parameters().write(0.0, &mut p);
    }
    let (rx, ru) = design.radii(design.horizon(), design.initial_error(design.r_m));
    let mut out = Vec::new();
    for (kind, list) in [
        ("path", M::PATH_CONSTRAINTS),
        ("terminal", M::TERMINAL_CONSTRAINTS),
    ] {
        let n = list.len();
        if n == 0 {
            continue;
        }
        let (mut g, mut gx, mut gu) = (
            vec![0.0; n],
            vec![SVector::<f64, NX>::zeros(); n],
            vec![SVector::<f64, NU>::zeros(); n],
        );
        if kind == "path" {
            M::path(x, u, &p, &mut g);
            M::path_jacobians(x, u, &p, &mut gx, &mut gu);
        } else {
            M::terminal(x, &p, &mut g);
            M::terminal_jacobians(x, &p, &mut gx);
        }
        for (i, c) in list.iter().enumerate() {
            let margin = crate::constraints::tube_margin(c, &gx[i], &gu[i], &rx, &ru);
            out.push(ConstraintReport {
                name: c.name.to_owned(),
                kind,
                keep: if c.hard() { "hard" } else { "soft" },
                linear: c.linear,
                lipschitz_x: c.lipschitz_x.into(),
                lipschitz_u: c.lipschitz_u.into(),
                curvature: c.curvature.into(),
                value: g[i],
                margin,
                room: !c.hard() || g[i] + margin <= 0.0,
            });
        }
    }
    out
}
