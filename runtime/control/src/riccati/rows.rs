//! The general rows `c·x_k + d·u_k ≤ b` of the OCP description ([`crate::qp::LinearBlock`])
//! in the interior-point iteration, and the slacks ξ ≥ 0 of the soft ones.
//!
//! Layout: in the flat arrays of [`super::boxes`] (slacks, multipliers, residuals, targets,
//! their steps), after the box rows, first every general row (block after block), then one
//! row ξ_j ≥ 0 per soft row. So the element-wise passes (scaling, targets, step bound, gap,
//! the step) cover them with the box rows; this file holds what reads their coefficients.
//!
//! A general row is `g z + s = b` with `g z = c·x_k + d·u_k (− ξ_j when soft)`; a slack's
//! row is `−ξ_j + s = 0`. With w = λ/s and red = (λ r_i − r_c)/s of each row, the Newton
//! equations of a soft row's ξ, 2 l2 Δξ − Δλ_g − Δλ_ξ = −r_ξ, give
//!
//! ```text
//! Δξ = (w_g a + t)/h,   a = c·Δx + d·Δu,   h = 2 l2 + w_g + w_ξ,   t = red_g + red_ξ − r_ξ,
//! Δλ_g = W a + red_eff,  W = w_g (2 l2 + w_ξ)/h,  red_eff = red_g − w_g t/h,
//! ```
//!
//! so a soft row enters the stage's Hessian as W g gᵀ and its reduced gradient as
//! g red_eff, as a hard row does with W = w_g, red_eff = red_g (HPIPM's soft constraints,
//! eliminated row by row): the recursion never sees ξ.

use nalgebra::SVector;

use crate::model::WeightedHessian;
use crate::qp::{LinearBlock, LinearRow};

/// No slack: a hard row.
const HARD: usize = usize::MAX;

/// Where the general rows and their slacks are.
#[derive(Debug, Clone)]
pub(super) struct RowLayout {
    /// Each row's stage.
    stage: Vec<usize>,
    /// Each row's slack index j (ξ_j), or [`HARD`].
    slack: Vec<usize>,
    /// Rows of stage k are `start[k]..start[k + 1]`, k = 0..=N.
    start: Vec<usize>,
    /// Offset of the first general row in the flat arrays (the box rows before it).
    base: usize,
    /// Soft rows.
    slacks: usize,
}

impl RowLayout {
    /// The layout of `blocks` (in stage order, each stage ≤ `n`: checked by the caller)
    /// after `base` box rows.
    pub(super) fn new(n: usize, blocks: &[LinearBlock], base: usize) -> Self {
        let mut stage = Vec::new();
        let mut slack = Vec::new();
        let mut slacks = 0;
        for b in blocks {
            for _ in 0..b.rows {
                stage.push(b.stage);
                if b.soft {
                    slack.push(slacks);
                    slacks += 1;
                } else {
                    slack.push(HARD);
                }
            }
        }
        let mut start = vec![0; n + 2];
        for &k in &stage {
            start[k + 1] += 1;
        }
        for k in 0..=n {
            start[k + 1] += start[k];
        }
        RowLayout {
            stage,
            slack,
            start,
            base,
            slacks,
        }
    }

    /// General rows.
    pub(super) fn rows(&self) -> usize {
        self.stage.len()
    }

    /// Soft rows (slacks ξ).
    pub(super) fn slacks(&self) -> usize {
        self.slacks
    }

    /// Flat rows of the general rows and their slacks together.
    pub(super) fn flat_rows(&self) -> usize {
        self.rows() + self.slacks
    }

    /// No general row at all.
    #[inline(always)]
    pub(super) fn is_empty(&self) -> bool {
        self.stage.is_empty()
    }

    /// The general rows of stage k, as (row index, flat index).
    #[inline(always)]
    fn of_stage(&self, k: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
        (self.start[k]..self.start[k + 1]).map(move |i| (i, self.base + i))
    }

    /// The flat index of slack j's row ξ_j ≥ 0.
    #[inline(always)]
    fn slack_row(&self, j: usize) -> usize {
        self.base + self.rows() + j
    }

    /// Whether stage k has general rows.
    #[inline(always)]
    pub(super) fn has(&self, k: usize) -> bool {
        self.start[k + 1] > self.start[k]
    }

    /// out += G z over the general rows and the slacks' rows (`SUB`: out −= G z), for
    /// states `xs` (x₀..x_N), inputs `us` and slacks `xi`.
    #[inline(always)]
    pub(super) fn add_g<const NX: usize, const NU: usize, const SUB: bool>(
        &self,
        rows: &[LinearRow<NX, NU>],
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
        xi: &[f64],
        out: &mut [f64],
    ) {
        let sign = |v: f64| if SUB { -v } else { v };
        for (i, (r, (&k, &j))) in rows
            .iter()
            .zip(self.stage.iter().zip(&self.slack))
            .enumerate()
        {
            let mut v = r.value(&xs[k], us.get(k));
            if j != HARD {
                v -= xi[j];
                out[self.slack_row(j)] -= sign(xi[j]);
            }
            out[self.base + i] += sign(v);
        }
    }

    /// The bounds b of the general rows (`upper`) and of the slacks' rows (0) into `bnd`.
    pub(super) fn set_bounds<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
        bnd: &mut [f64],
    ) {
        for (i, r) in rows.iter().enumerate() {
            bnd[self.base + i] = r.upper;
        }
        for j in 0..self.slacks {
            bnd[self.slack_row(j)] = 0.0;
        }
    }

    /// Each soft row's slack ξ = max(g z − b, 0) + `floor` at states `xs`, inputs `us`: the
    /// row's slack s = b − g z + ξ is then at least `floor`.
    pub(super) fn start_slacks<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
        floor: f64,
        xi: &mut [f64],
    ) {
        for (r, (&k, &j)) in rows.iter().zip(self.stage.iter().zip(&self.slack)) {
            if j != HARD {
                xi[j] = (r.value(&xs[k], us.get(k)) - r.upper).max(0.0) + floor;
            }
        }
    }

    /// out_x += Σ c v and out_u += Σ d v over stage k's rows, with v = `of(row, flat
    /// index)` (e.g. λ or Δλ from the flat arrays, red_eff by row); `out_u` `None` at
    /// stage N.
    #[inline(always)]
    pub(super) fn add_gt<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
        k: usize,
        of: impl Fn(usize, usize) -> f64,
        out_x: Option<&mut SVector<f64, NX>>,
        out_u: Option<&mut SVector<f64, NU>>,
    ) {
        if let Some(out) = out_x {
            for (i, f) in self.of_stage(k) {
                *out += rows[i].c * of(i, f);
            }
        }
        if let Some(out) = out_u {
            for (i, f) in self.of_stage(k) {
                *out += rows[i].d * of(i, f);
            }
        }
    }

    /// The slacks' stationarity residuals r_ξ = l1 + 2 l2 ξ − λ_g − λ_ξ into `out`;
    /// returns their ∞-norm.
    pub(super) fn slack_residuals<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
        xi: &[f64],
        l: &[f64],
        out: &mut [f64],
    ) -> f64 {
        let mut big = 0.0f64;
        for (i, (r, &j)) in rows.iter().zip(&self.slack).enumerate() {
            if j != HARD {
                let v = r.l1 + 2.0 * r.l2 * xi[j] - l[self.base + i] - l[self.slack_row(j)];
                out[j] = v;
                big = big.max(v.abs());
            }
        }
        big
    }

    /// The slacks' cost Σ l1 ξ + l2 ξ².
    pub(super) fn slack_cost<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
        xi: &[f64],
    ) -> f64 {
        let mut c = 0.0;
        for (r, &j) in rows.iter().zip(&self.slack) {
            if j != HARD {
                c += r.l1 * xi[j] + r.l2 * xi[j] * xi[j];
            }
        }
        c
    }

    /// The rows' effective weights W (hard: w = λ/s; soft: w_g (2 l2 + w_ξ)/h) into `big_w`
    /// and each slack's 1/h into `inv_h`, from the flat λ/s `w2`; false where an h is not
    /// positive and finite.
    pub(super) fn weights<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
        w2: &[f64],
        big_w: &mut [f64],
        inv_h: &mut [f64],
    ) -> bool {
        for (i, (r, &j)) in rows.iter().zip(&self.slack).enumerate() {
            let wg = w2[self.base + i];
            if j == HARD {
                big_w[i] = wg;
            } else {
                let keep = 2.0 * r.l2 + w2[self.slack_row(j)];
                let h = keep + wg;
                if !(h > 0.0 && h.is_finite()) {
                    return false;
                }
                inv_h[j] = 1.0 / h;
                big_w[i] = wg * keep * inv_h[j];
            }
        }
        true
    }

    /// Stage k's Σ W g gᵀ added to `h` (x–x, u–x and u–u blocks; stage N: x–x only).
    pub(super) fn add_hessian<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
        k: usize,
        big_w: &[f64],
        h: &mut WeightedHessian<NX, NU>,
    ) {
        for (i, _) in self.of_stage(k) {
            let (r, w) = (&rows[i], big_w[i]);
            let wc = r.c * w;
            h.xx += wc * r.c.transpose();
            h.ux += r.d * wc.transpose();
            h.uu += r.d * (r.d * w).transpose();
        }
    }

    /// Each row's red_eff (hard: its red; soft: red_g − w_g t/h) into `out`, from the
    /// flat `red` and weights `w2`, the slacks' residuals `r_xi` and 1/h.
    pub(super) fn reduced<const NX: usize, const NU: usize>(
        &self,
        red: &[f64],
        w2: &[f64],
        r_xi: &[f64],
        inv_h: &[f64],
        out: &mut [f64],
    ) {
        for (i, &j) in self.slack.iter().enumerate() {
            let f = self.base + i;
            out[i] = if j == HARD {
                red[f]
            } else {
                let t = red[f] + red[self.slack_row(j)] - r_xi[j];
                red[f] - w2[f] * t * inv_h[j]
            };
        }
    }

    /// The recovery of the general rows and slacks: Δξ, then Δs = −r_i − GΔz of the
    /// general rows and of the slacks' rows, from the direction's Δx, Δu (Δλ follows
    /// in the flat pass). `ri`, `rc` the residuals and targets, `l`, `inv_s`, `w2` the
    /// iterate's λ, 1/s and λ/s (flat).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn recover<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
        (dx, du): (&[SVector<f64, NX>], &[SVector<f64, NU>]),
        (ri, rc, r_xi): (&[f64], &[f64], &[f64]),
        (l, inv_s, w2, inv_h): (&[f64], &[f64], &[f64], &[f64]),
        dxi: &mut [f64],
        ds: &mut [f64],
    ) {
        for (i, (r, (&k, &j))) in rows
            .iter()
            .zip(self.stage.iter().zip(&self.slack))
            .enumerate()
        {
            let f = self.base + i;
            let a = r.value(&dx[k], du.get(k));
            if j == HARD {
                ds[f] = -ri[f] - a;
            } else {
                let g = self.slack_row(j);
                let red_g = (l[f] * ri[f] - rc[f]) * inv_s[f];
                let red_x = (l[g] * ri[g] - rc[g]) * inv_s[g];
                let t = red_g + red_x - r_xi[j];
                let d = (w2[f] * a + t) * inv_h[j];
                dxi[j] = d;
                ds[f] = -ri[f] - a + d;
                ds[g] = -ri[g] + d;
            }
        }
    }

    /// Every stage's general rows of the flat `v` moved `by` stages towards stage 0 where
    /// the two stages have as many rows (λ of a receding horizon's warm start); the rest
    /// left as they are.
    pub(super) fn shift_rows(&self, v: &mut [f64], by: usize) {
        let n = self.start.len() - 2;
        for k in 0..=n.saturating_sub(by) {
            let (a, b) = (self.start[k], self.start[k + by]);
            let m = self.start[k + 1] - a;
            if m > 0 && self.start[k + by + 1] - b == m {
                v.copy_within(self.base + b..self.base + b + m, self.base + a);
            }
        }
    }

    /// The magnitude of the rows' data (bounds) and of their slacks' costs (l1).
    pub(super) fn scale<const NX: usize, const NU: usize>(
        &self,
        rows: &[LinearRow<NX, NU>],
    ) -> (f64, f64) {
        let mut s = 0.0f64;
        let mut g = 0.0f64;
        for (r, &j) in rows.iter().zip(&self.slack) {
            s = s.max(r.upper.abs());
            if j != HARD {
                g = g.max(r.l1.abs());
            }
        }
        (s, g)
    }
}
