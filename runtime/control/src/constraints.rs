//! The model's named constraints g ≤ 0 in the OCPs: the rows they add to the structure
//! (a hard and a soft block per stage, after every other general row), their values at a
//! plan (linearised: `∇g(z̄)·z ≤ ∇g(z̄)·z̄ − g(z̄) − margin`), the online parameters each
//! stage sees, and how far a plan violates them (for OCP 1's merit and the run files).
//!
//! Path constraints are kept at stages 1..N−1, at stage 0 only those that read u (x₀ is
//! fixed there: a row on x₀ alone is a constant), and at stage N those that do not read u
//! (with u = 0); terminal constraints at stage N. OCP 1 linearises them at each SQP/RTI
//! iterate; OCP 2 at the nominal plan, each hard row tightened by the tube
//! ([`ConstraintRows::linearise`]'s `margin`).

use std::sync::Mutex;

use nalgebra::SVector;

use crate::model::{ConstraintInfo, DynamicsModel};
use crate::qp::{LinearBlock, LinearRow, Ocp2Structure};
use crate::task::Task;

/// Which constraint a row is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Which {
    /// Path constraint `i` of [`DynamicsModel::PATH_CONSTRAINTS`].
    Path(usize),
    /// Terminal constraint `i` of [`DynamicsModel::TERMINAL_CONSTRAINTS`].
    Terminal(usize),
}

/// One model row: its stage and constraint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowRef {
    /// The stage k.
    pub stage: usize,
    /// The constraint.
    pub which: Which,
}

impl RowRef {
    /// The constraint's description in model `M`.
    pub fn info<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        &self,
    ) -> &'static ConstraintInfo {
        match self.which {
            Which::Path(i) => &M::PATH_CONSTRAINTS[i],
            Which::Terminal(i) => &M::TERMINAL_CONSTRAINTS[i],
        }
    }
}

/// Whether path constraint `c` is kept at stage `k` of `n`.
fn path_at(c: &ConstraintInfo, k: usize, n: usize) -> bool {
    if k == 0 {
        c.reads_input
    } else if k == n {
        !c.reads_input
    } else {
        true
    }
}

/// The model rows of horizon `n`, in the order of [`blocks`]: per stage, its hard rows then
/// its soft rows, each in constraint order (path, then terminal).
pub fn rows<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    n: usize,
) -> Vec<RowRef> {
    let mut out = Vec::new();
    for k in 0..=n {
        for hard in [true, false] {
            for (i, c) in M::PATH_CONSTRAINTS.iter().enumerate() {
                if c.hard() == hard && path_at(c, k, n) {
                    out.push(RowRef {
                        stage: k,
                        which: Which::Path(i),
                    });
                }
            }
            if k == n {
                for (i, c) in M::TERMINAL_CONSTRAINTS.iter().enumerate() {
                    if c.hard() == hard {
                        out.push(RowRef {
                            stage: k,
                            which: Which::Terminal(i),
                        });
                    }
                }
            }
        }
    }
    out
}

/// The general blocks the model's constraints add to a structure of horizon `n` (empty for
/// a model without any).
pub fn blocks<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    n: usize,
) -> Vec<LinearBlock> {
    let mut out: Vec<LinearBlock> = Vec::new();
    for r in rows::<M, NX, NU, NPOS>(n) {
        let soft = !r.info::<M, NX, NU, NPOS>().hard();
        match out.last_mut() {
            Some(b) if b.stage == r.stage && b.soft == soft => b.rows += 1,
            _ => out.push(LinearBlock {
                stage: r.stage,
                rows: 1,
                soft,
            }),
        }
    }
    out
}

/// A structure does not end with the model's constraint blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "the layout lacks the model's constraint rows: its general blocks must end with those of `constraints::blocks` (ModelOps::ocp_structure adds them)"
)]
pub struct MissingRows;

/// One evaluation of every path (or terminal) constraint and their Jacobian rows.
#[derive(Debug, Clone)]
struct Buffers<const NX: usize, const NU: usize> {
    g: Vec<f64>,
    gx: Vec<SVector<f64, NX>>,
    gu: Vec<SVector<f64, NU>>,
}

impl<const NX: usize, const NU: usize> Buffers<NX, NU> {
    /// Evaluates path constraints at (x, u) (or terminal ones at x when `terminal`) with
    /// parameters `p`, with their Jacobians when `jac`.
    fn eval<M: DynamicsModel<NX, NU, NPOS>, const NPOS: usize>(
        &mut self,
        p: &[f64],
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        terminal: bool,
        jac: bool,
    ) {
        if terminal {
            let m = M::TERMINAL_CONSTRAINTS.len();
            M::terminal(x, p, &mut self.g[..m]);
            if jac {
                M::terminal_jacobians(x, p, &mut self.gx[..m]);
                self.gu[..m].fill(SVector::zeros());
            }
        } else {
            let m = M::PATH_CONSTRAINTS.len();
            M::path(x, u, p, &mut self.g[..m]);
            if jac {
                M::path_jacobians(x, u, p, &mut self.gx[..m], &mut self.gu[..m]);
            }
        }
    }
}

/// How far a plan is from meeting the model's constraints.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Violation {
    /// Σ max(0, g) over the hard rows.
    pub hard_l1: f64,
    /// The largest hard g (−∞ without hard rows): > 0 is a violation.
    pub hard_max: f64,
    /// Σ l1·ξ + l2·ξ² over the soft rows, ξ = max(0, g): their cost.
    pub soft_cost: f64,
}

/// The model's constraint rows of one OCP: where they are in its data, the online
/// parameters of each stage, and the buffers that evaluate them (no allocation after
/// [`ConstraintRows::new`]).
#[derive(Debug)]
pub struct ConstraintRows<const NX: usize, const NU: usize> {
    rows: Vec<RowRef>,
    /// Index of the first model row in the data's `linear`.
    offset: usize,
    /// Online parameter values per stage, k = 0..=N, each `np` long.
    params: Vec<f64>,
    np: usize,
    n: usize,
    /// The evaluation buffers (behind a lock, never contended, so that
    /// [`ConstraintRows::violation`] reads a plan through `&self`, as OCP 1's merit does,
    /// and the controllers stay `Sync`).
    bufs: Mutex<Buffers<NX, NU>>,
    /// The last linearisation's g(z̄) and ‖∇g(z̄)‖ (x, u parts) per row.
    value: Vec<f64>,
    grad_norm: Vec<(f64, f64)>,
    /// Per row: the per-component radii (ρx, ρu) of the error about the plan that its hard
    /// row is tightened for (zero: none), and the margin the last linearisation took.
    radii: Vec<(SVector<f64, NX>, SVector<f64, NU>)>,
    margin: Vec<f64>,
}

/// The margin that keeps g ≤ 0 for every error |e_x,i| ≤ ρx_i, |e_u,j| ≤ ρu_j about a plan
/// point z̄ where ∂g/∂x = `c`, ∂g/∂u = `d`: the smaller of the certified Lipschitz form
/// L_gx‖ρx‖ + L_gu‖ρu‖ and the second-order form at the plan's own gradient,
/// |c|·ρx + |d|·ρu + ½ H_g (‖ρx‖² + ‖ρu‖²) (Taylor with the certified curvature H_g; the
/// first-order term per component, so that a constraint on a few states is tightened by
/// their radii alone). 0 for a soft constraint (its slack absorbs the error).
#[must_use]
pub fn tube_margin<const NX: usize, const NU: usize>(
    info: &ConstraintInfo,
    c: &SVector<f64, NX>,
    d: &SVector<f64, NU>,
    rho_x: &SVector<f64, NX>,
    rho_u: &SVector<f64, NU>,
) -> f64 {
    let (rx, ru) = (rho_x.norm(), rho_u.norm());
    if info.soft.is_some() || (rx == 0.0 && ru == 0.0) {
        return 0.0;
    }
    let lipschitz = info.lipschitz_x.certified * rx + info.lipschitz_u.certified * ru;
    let taylor = c.abs().dot(rho_x)
        + d.abs().dot(rho_u)
        + 0.5 * info.curvature.certified * (rx * rx + ru * ru);
    lipschitz.min(taylor)
}

impl<const NX: usize, const NU: usize> ConstraintRows<NX, NU> {
    /// The rows of model `M` in structure `s` (whose general blocks end with
    /// [`blocks`]), each stage's parameters at their nominal values.
    ///
    /// # Errors
    /// [`MissingRows`] when `s` does not end with the model's blocks.
    pub fn new<M: DynamicsModel<NX, NU, NPOS>, const NPOS: usize>(
        s: &Ocp2Structure,
    ) -> Result<Self, MissingRows> {
        let want = blocks::<M, NX, NU, NPOS>(s.n);
        if !s.linear.ends_with(&want) {
            return Err(MissingRows);
        }
        let rows = rows::<M, NX, NU, NPOS>(s.n);
        let offset = s.linear_rows() - rows.len();
        let np = M::ONLINE_PARAMS.len();
        let nominal: Vec<f64> = M::ONLINE_PARAMS.iter().map(|p| p.nominal).collect();
        let m = M::PATH_CONSTRAINTS.len().max(M::TERMINAL_CONSTRAINTS.len());
        Ok(ConstraintRows {
            offset,
            params: nominal.repeat(s.n + 1),
            np,
            n: s.n,
            bufs: Mutex::new(Buffers {
                g: vec![0.0; m],
                gx: vec![SVector::zeros(); m],
                gu: vec![SVector::zeros(); m],
            }),
            value: vec![0.0; rows.len()],
            grad_norm: vec![(0.0, 0.0); rows.len()],
            radii: vec![(SVector::zeros(), SVector::zeros()); rows.len()],
            margin: vec![0.0; rows.len()],
            rows,
        })
    }

    /// The rows, in data order.
    pub fn rows(&self) -> &[RowRef] {
        &self.rows
    }

    /// Whether the model has no constraint rows here.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The online parameters of stage `k`.
    pub fn stage_params(&self, k: usize) -> &[f64] {
        &self.params[k * self.np..(k + 1) * self.np]
    }

    /// Every stage's online parameters from `task`'s schedule over the horizon from time
    /// `t` (stage k at t + k·dt), each missing one at its nominal value. No allocation.
    pub fn set_params_from<M: DynamicsModel<NX, NU, NPOS>, const NPOS: usize>(
        &mut self,
        task: &Task<NX, NU, NPOS>,
        t: f64,
        dt: f64,
    ) {
        if self.np == 0 {
            return;
        }
        for k in 0..=self.n {
            let out = &mut self.params[k * self.np..(k + 1) * self.np];
            for (o, p) in out.iter_mut().zip(M::ONLINE_PARAMS) {
                *o = p.nominal;
            }
            task.parameters().write(t + k as f64 * dt, out);
        }
    }

    /// Each hard row tightened for an error of per-component radii `radii(stage)` =
    /// (ρx, ρu) about the plan ([`tube_margin`]); soft rows are not.
    pub fn set_radii(&mut self, radii: impl Fn(usize) -> (SVector<f64, NX>, SVector<f64, NU>)) {
        for (r, row) in self.radii.iter_mut().zip(&self.rows) {
            *r = radii(row.stage);
        }
    }

    /// No tightening (OCP 1's rows).
    pub fn clear_radii(&mut self) {
        self.radii.fill((SVector::zeros(), SVector::zeros()));
    }

    /// The margin each row took at the last linearisation, in row order.
    pub fn margins(&self) -> &[f64] {
        &self.margin
    }

    /// Writes each model row of `linear` (the data's general rows) linearised at the plan
    /// (`xs` k = 0..=N, `us` k = 0..N−1; stage N's path rows at u = 0): `c = ∂g/∂x`,
    /// `d = ∂g/∂u`, `upper = c·x̄ + d·ū − g(z̄) − margin`, the margin [`tube_margin`] of the
    /// row's radii ([`Self::set_radii`]); soft rows with their weights. No allocation.
    pub fn linearise<M: DynamicsModel<NX, NU, NPOS>, const NPOS: usize>(
        &mut self,
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
        linear: &mut [LinearRow<NX, NU>],
    ) {
        let zero = SVector::<f64, NU>::zeros();
        let mut at: Option<(usize, bool)> = None;
        let np = self.np;
        let mut guard = match self.bufs.get_mut() {
            Ok(b) => b,
            Err(poisoned) => poisoned.into_inner(),
        };
        let b = &mut guard;
        for r in 0..self.rows.len() {
            let row = self.rows[r];
            let terminal = matches!(row.which, Which::Terminal(_));
            let k = row.stage;
            let u = us.get(k).unwrap_or(&zero);
            if at != Some((k, terminal)) {
                let p = &self.params[k * np..(k + 1) * np];
                b.eval::<M, NPOS>(p, &xs[k], u, terminal, true);
                at = Some((k, terminal));
            }
            let (i, info) = match row.which {
                Which::Path(i) => (i, &M::PATH_CONSTRAINTS[i]),
                Which::Terminal(i) => (i, &M::TERMINAL_CONSTRAINTS[i]),
            };
            let (c, d) = (b.gx[i], if k < self.n { b.gu[i] } else { zero });
            let (cn, dn) = (c.norm(), d.norm());
            self.value[r] = b.g[i];
            self.grad_norm[r] = (cn, dn);
            let (rho_x, rho_u) = &self.radii[r];
            let margin = tube_margin(info, &c, &d, rho_x, rho_u);
            self.margin[r] = margin;
            let upper = c.dot(&xs[k]) + d.dot(u) - b.g[i] - margin;
            let lr = LinearRow {
                c,
                d,
                upper,
                l1: 0.0,
                l2: 0.0,
            };
            linear[self.offset + r] = match info.soft {
                Some(w) => lr.weighted(w.l1, w.l2),
                None => lr,
            };
        }
    }

    /// How far the plan (`xs`, `us`) violates the model's constraints. No allocation.
    /// (A violation of +∞ where the buffers are in use, which no caller does: never a
    /// panic.)
    pub fn violation<M: DynamicsModel<NX, NU, NPOS>, const NPOS: usize>(
        &self,
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
    ) -> Violation {
        let zero = SVector::<f64, NU>::zeros();
        let mut v = Violation {
            hard_max: f64::NEG_INFINITY,
            ..Violation::default()
        };
        let Ok(mut b) = self.bufs.try_lock() else {
            return Violation {
                hard_l1: f64::INFINITY,
                hard_max: f64::INFINITY,
                soft_cost: f64::INFINITY,
            };
        };
        let np = self.np;
        let mut at: Option<(usize, bool)> = None;
        for r in 0..self.rows.len() {
            let row = self.rows[r];
            let terminal = matches!(row.which, Which::Terminal(_));
            let k = row.stage;
            if at != Some((k, terminal)) {
                let p = &self.params[k * np..(k + 1) * np];
                b.eval::<M, NPOS>(p, &xs[k], us.get(k).unwrap_or(&zero), terminal, false);
                at = Some((k, terminal));
            }
            let (i, info) = match row.which {
                Which::Path(i) => (i, &M::PATH_CONSTRAINTS[i]),
                Which::Terminal(i) => (i, &M::TERMINAL_CONSTRAINTS[i]),
            };
            let g = b.g[i];
            let xi = g.max(0.0);
            match info.soft {
                Some(w) => v.soft_cost += w.l1 * xi + w.l2 * xi * xi,
                None => {
                    v.hard_l1 += xi;
                    v.hard_max = v.hard_max.max(g);
                }
            }
        }
        v
    }

    /// g(z̄) of each row at the last linearisation, in row order.
    pub fn values(&self) -> &[f64] {
        &self.value
    }

    /// (‖∂g/∂x‖, ‖∂g/∂u‖) of each row at the last linearisation.
    pub fn gradient_norms(&self) -> &[(f64, f64)] {
        &self.grad_norm
    }

    /// Relaxes each hard row's margin as far as needed (never past the untightened row)
    /// for the plan (`xs`, `us`, e.g. the candidate of recursive feasibility) to meet it,
    /// as the box tightening keeps the candidate; returns whether some row was relaxed
    /// (the tube does not fit there: the guarantee is void for this solve).
    pub fn keep_feasible(
        &self,
        linear: &mut [LinearRow<NX, NU>],
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
    ) -> bool {
        let mut relaxed = false;
        for (r, row) in self.rows.iter().enumerate() {
            let margin = self.margin[r];
            if margin <= 0.0 {
                continue;
            }
            let Some(lr) = linear.get_mut(self.offset + r) else {
                continue;
            };
            let k = row.stage;
            let at = lr.value(&xs[k], us.get(k));
            let upper = lr.upper.max(at.min(lr.upper + margin));
            if upper > lr.upper {
                relaxed = true;
                lr.upper = upper;
            }
        }
        relaxed
    }

    /// The index of the first model row in the data's general rows.
    pub fn offset(&self) -> usize {
        self.offset
    }
}

/// A hard constraint that a task's start violates: every plan from it is infeasible.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "the start violates the hard {kind} constraint `{name}` of model `{model}` (g = {value:.6e} > 0 with the task's parameters at t = 0): no plan from it is feasible; start elsewhere, move the constraint (its parameters), or make it soft in model.yaml"
)]
pub struct StartViolation {
    /// The model.
    pub model: &'static str,
    /// `path` or `terminal`.
    pub kind: &'static str,
    /// The constraint.
    pub name: &'static str,
    /// g at the start.
    pub value: f64,
}

/// Checks `task`'s start against `M`'s hard path constraints that do not read the input
/// (those the first input cannot meet) with the task's parameters at t = 0. A soft one
/// starts with its slack.
///
/// # Errors
/// [`StartViolation`] naming the first violated constraint and its value.
pub fn check_start<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    task: &Task<NX, NU, NPOS>,
) -> Result<(), StartViolation> {
    if M::PATH_CONSTRAINTS.is_empty() {
        return Ok(());
    }
    let mut p: Vec<f64> = M::ONLINE_PARAMS.iter().map(|p| p.nominal).collect();
    task.parameters().write(0.0, &mut p);
    let mut g = vec![0.0; M::PATH_CONSTRAINTS.len()];
    M::path(&task.initial_state(), &SVector::zeros(), &p, &mut g);
    for (c, &v) in M::PATH_CONSTRAINTS.iter().zip(&g) {
        if c.hard() && !c.reads_input && v > 0.0 {
            return Err(StartViolation {
                model: M::NAME,
                kind: "path",
                name: c.name,
                value: v,
            });
        }
    }
    Ok(())
}
