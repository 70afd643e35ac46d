//! The box rows x̲ ≤ x_k ≤ x̄ (k ≥ 1) and u̲ ≤ v_k ≤ ū of every stage, flat: only the
//! bounded components' rows, one contiguous `[f64]` per quantity (slacks, multipliers,
//! their steps, residuals, targets), so that the element-wise passes of an iteration
//! (targets, recovery, step bound, gap, the step itself) are single branch-free loops over
//! the whole horizon, and a stage reaches its rows by an offset.
//!
//! Layout: the state rows of stage k = 1..N, then the input rows of stage k = 0..N−1;
//! within a stage the upper rows of its bounded components (in the structure's order), then
//! the lower ones. A row is `g z + s = b` with g = +e_i (upper, b = x̄_i) or −e_i (lower,
//! b = −x̲_i), s ≥ 0, λ ≥ 0.

use nalgebra::SVector;

/// Where every stage's box rows are.
#[derive(Debug, Clone)]
pub(super) struct BoxLayout {
    /// The bounded state components (rows of stages 1..N).
    pub(super) xidx: Vec<usize>,
    /// The bounded input components (rows of stages 0..N−1).
    pub(super) uidx: Vec<usize>,
    n: usize,
}

/// One stage's rows of one variable: its bounded components and the offset of its first
/// (upper) row; the lower rows follow at `offset + idx.len()`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Span<'a> {
    pub(super) idx: &'a [usize],
    pub(super) offset: usize,
}

impl BoxLayout {
    /// The layout for horizon `n` and bounded components `xidx`, `uidx` (sorted, without
    /// repeats).
    pub(super) fn new(n: usize, xidx: Vec<usize>, uidx: Vec<usize>) -> Self {
        BoxLayout { xidx, uidx, n }
    }

    /// All rows.
    pub(super) fn rows(&self) -> usize {
        2 * (self.xidx.len() + self.uidx.len()) * self.n
    }

    /// The state rows of stage k (1 ≤ k ≤ N).
    pub(super) fn x(&self, k: usize) -> Span<'_> {
        Span {
            idx: &self.xidx,
            offset: (k - 1) * 2 * self.xidx.len(),
        }
    }

    /// The input rows of stage k (0 ≤ k < N).
    pub(super) fn u(&self, k: usize) -> Span<'_> {
        Span {
            idx: &self.uidx,
            offset: 2 * self.xidx.len() * self.n + k * 2 * self.uidx.len(),
        }
    }
}

impl BoxLayout {
    /// Every stage's rows of `v` moved `by` stages towards stage 0 (the state rows of
    /// stage k take stage k + by's), the last `by` stages keeping the last one's.
    pub(super) fn shift_rows(&self, v: &mut [f64], by: usize) {
        for (block, stride) in [
            (0..2 * self.xidx.len() * self.n, 2 * self.xidx.len()),
            (2 * self.xidx.len() * self.n..v.len(), 2 * self.uidx.len()),
        ] {
            let (start, end) = (block.start, block.end);
            if stride == 0 || end - start <= by * stride {
                continue;
            }
            v.copy_within(start + by * stride..end, start);
            for k in (end - by * stride..end).step_by(stride) {
                v.copy_within(end - by * stride - stride..end - by * stride, k);
            }
        }
    }

    /// out += Gz over every stage's rows, for states `xs` (stages 1..N) and inputs `us`
    /// (stages 0..N−1): see [`add_selected`].
    #[inline(always)]
    pub(super) fn add_g<const NX: usize, const NU: usize>(
        &self,
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
        out: &mut [f64],
    ) {
        let (xo, uo) = out.split_at_mut(2 * self.xidx.len() * self.n);
        add_selected::<NX, false>(&self.xidx, &xs[1..=self.n], xo);
        add_selected::<NU, false>(&self.uidx, &us[..self.n], uo);
    }

    /// out −= Gz, as [`Self::add_g`].
    #[inline(always)]
    pub(super) fn sub_g<const NX: usize, const NU: usize>(
        &self,
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
        out: &mut [f64],
    ) {
        let (xo, uo) = out.split_at_mut(2 * self.xidx.len() * self.n);
        add_selected::<NX, true>(&self.xidx, &xs[1..=self.n], xo);
        add_selected::<NU, true>(&self.uidx, &us[..self.n], uo);
    }
}

/// out += g z (out −= g z with `SUB`) for every row of consecutive stages, in place
/// (stage j's rows are the j-th run of 2·|idx| in `out`, upper then lower): with `out`
/// holding s − b it becomes the residual r_i = Gz + s − b; holding −r_i with z = Δz and
/// `SUB`, it becomes Δs = −r_i − GΔz.
#[inline(always)]
fn add_selected<const D: usize, const SUB: bool>(
    idx: &[usize],
    zs: &[SVector<f64, D>],
    out: &mut [f64],
) {
    let m = idx.len();
    if m == 0 {
        return;
    }
    let sign = |v: f64| if SUB { -v } else { v };
    if m == D {
        // Every component bounded: `idx` is 0..D (sorted, without repeats, each below
        // D), so a stage's rows are z and −z, whole vectors (which vectorise).
        for (z, rows) in zs.iter().zip(out.chunks_exact_mut(2 * D)) {
            let (up, lo) = rows.split_at_mut(D);
            for ((a, b), &v) in up.iter_mut().zip(lo).zip(z.iter()) {
                *a += sign(v);
                *b -= sign(v);
            }
        }
        return;
    }
    for (z, rows) in zs.iter().zip(out.chunks_exact_mut(2 * m)) {
        let (up, lo) = rows.split_at_mut(m);
        for ((&i, a), b) in idx.iter().zip(up).zip(lo) {
            let v = sign(z[i]);
            *a += v;
            *b -= v;
        }
    }
}

impl Span<'_> {
    /// (upper, lower) halves of this span's rows in `v`.
    #[inline(always)]
    fn halves<'v>(&self, v: &'v [f64]) -> (&'v [f64], &'v [f64]) {
        let m = self.idx.len();
        v[self.offset..self.offset + 2 * m].split_at(m)
    }

    /// The halves as whole vectors when every component is bounded (`idx` is 0..D: see
    /// [`add_selected`]).
    #[inline(always)]
    fn dense<'v, const D: usize>(
        up: &'v [f64],
        lo: &'v [f64],
    ) -> Option<(&'v [f64; D], &'v [f64; D])> {
        Some((up.try_into().ok()?, lo.try_into().ok()?))
    }

    /// out += Gᵀv of this span: out_i += v_upper − v_lower.
    #[inline(always)]
    pub(super) fn add_gt<const D: usize>(&self, v: &[f64], out: &mut SVector<f64, D>) {
        let (up, lo) = self.halves(v);
        if let Some((up, lo)) = Self::dense::<D>(up, lo) {
            for ((o, a), b) in out.iter_mut().zip(up).zip(lo) {
                *o += a - b;
            }
            return;
        }
        for ((&i, a), b) in self.idx.iter().zip(up).zip(lo) {
            out[i] += a - b;
        }
    }

    /// r + Gᵀv of this span: with `v` the rows' (λ r_i − r_c)/s, the reduced gradient
    /// g̃ = r_d + GᵀW⁻²(r_i + W d) of the stage's variable (box rows only).
    #[inline(always)]
    pub(super) fn reduced<const D: usize>(
        &self,
        v: &[f64],
        r: &SVector<f64, D>,
    ) -> SVector<f64, D> {
        let mut g = *r;
        self.add_gt(v, &mut g);
        g
    }

    /// out_i += w_upper + w_lower: the diagonal GᵀWG of weights `w` (λ/s for GᵀW⁻²G).
    #[inline(always)]
    pub(super) fn add_diag<const D: usize>(&self, w: &[f64], out: &mut SVector<f64, D>) {
        let (up, lo) = self.halves(w);
        if let Some((up, lo)) = Self::dense::<D>(up, lo) {
            for ((o, a), b) in out.iter_mut().zip(up).zip(lo) {
                *o += a + b;
            }
            return;
        }
        for ((&i, a), b) in self.idx.iter().zip(up).zip(lo) {
            out[i] += a + b;
        }
    }

    /// The rows' bounds b from the stage's (lower, upper) limits.
    #[inline]
    pub(super) fn set_bounds<const D: usize>(
        &self,
        lower: &SVector<f64, D>,
        upper: &SVector<f64, D>,
        out: &mut [f64],
    ) {
        let m = self.idx.len();
        let (up, lo) = out[self.offset..self.offset + 2 * m].split_at_mut(m);
        for ((&i, a), b) in self.idx.iter().zip(up).zip(lo) {
            *a = upper[i];
            *b = -lower[i];
        }
    }
}

/// The largest step ≤ `cap` that keeps every s + αΔs and λ + αΔλ ≥ 0, from the rows'
/// reciprocals 1/s and 1/λ: 1/α = max(1/cap, max −Δs/s, max −Δλ/λ), one product a row
/// and four interleaved maxima (branch-free, and no division a row). It is the ratio test
/// min −s/Δs to the rounding of a reciprocal and a product (a few ulps), which the
/// fraction to the boundary τ < 1 that scales every step taken leaves room for.
#[inline(always)]
pub(super) fn step_bound(ds: &[f64], inv_s: &[f64], dl: &[f64], inv_l: &[f64], cap: f64) -> f64 {
    let mut big = [0.0_f64; 4];
    let mut row = |j: usize, ds: f64, inv_s: f64, dl: f64, inv_l: f64| {
        let (a, b) = (-ds * inv_s, -dl * inv_l);
        if a > big[j] {
            big[j] = a;
        }
        if b > big[j] {
            big[j] = b;
        }
    };
    let chunks = ds
        .chunks_exact(4)
        .zip(inv_s.chunks_exact(4))
        .zip(dl.chunks_exact(4).zip(inv_l.chunks_exact(4)));
    for ((ds, is), (dl, il)) in chunks {
        for j in 0..4 {
            row(j, ds[j], is[j], dl[j], il[j]);
        }
    }
    let tail = ds.len() / 4 * 4;
    let rest = ds[tail..]
        .iter()
        .zip(&inv_s[tail..])
        .zip(dl[tail..].iter().zip(&inv_l[tail..]));
    for ((&ds, &is), (&dl, &il)) in rest {
        row(0, ds, is, dl, il);
    }
    let t = big[0].max(big[1]).max(big[2].max(big[3]));
    if t * cap > 1.0 { 1.0 / t } else { cap }
}

/// Σ (s + αΔs)(λ + αΔλ), in four interleaved partial sums (see [`gap_and_residual`]).
#[inline(always)]
pub(super) fn gap_along(s: &[f64], ds: &[f64], l: &[f64], dl: &[f64], alpha: f64) -> f64 {
    let term = |s: f64, ds: f64, l: f64, dl: f64| (s + alpha * ds) * (l + alpha * dl);
    let mut acc = [0.0; 4];
    let chunks = s
        .chunks_exact(4)
        .zip(ds.chunks_exact(4))
        .zip(l.chunks_exact(4).zip(dl.chunks_exact(4)));
    for ((s, ds), (l, dl)) in chunks {
        for j in 0..4 {
            acc[j] += term(s[j], ds[j], l[j], dl[j]);
        }
    }
    let tail = s.len() / 4 * 4;
    let rest = s[tail..]
        .iter()
        .zip(&ds[tail..])
        .zip(l[tail..].iter().zip(&dl[tail..]));
    for ((&s, &ds), (&l, &dl)) in rest {
        acc[0] += term(s, ds, l, dl);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// (Σ s λ, max s λ, max |r|) of the rows: the gap, its largest product and the residual's
/// ∞-norm, each in four interleaved partial results. A single running sum or max is a
/// dependency chain through all the horizon's rows (a maximum's NaN handling alone costs
/// five instructions per link); four chains run side by side. NaN products are not
/// maxima here: they reach the sum, which the caller tests.
#[inline(always)]
pub(super) fn gap_and_residual(s: &[f64], l: &[f64], r: &[f64]) -> (f64, f64, f64) {
    let (mut sum, mut big, mut res) = ([0.0; 4], [0.0_f64; 4], [0.0_f64; 4]);
    let mut row = |j: usize, s: f64, l: f64, r: f64| {
        let p = s * l;
        sum[j] += p;
        if p > big[j] {
            big[j] = p;
        }
        if r.abs() > res[j] {
            res[j] = r.abs();
        }
    };
    let chunks = s
        .chunks_exact(4)
        .zip(l.chunks_exact(4))
        .zip(r.chunks_exact(4));
    for ((s, l), r) in chunks {
        for j in 0..4 {
            row(j, s[j], l[j], r[j]);
        }
    }
    let tail = s.len() / 4 * 4;
    for ((&s, &l), &r) in s[tail..].iter().zip(&l[tail..]).zip(&r[tail..]) {
        row(0, s, l, r);
    }
    let max4 = |v: [f64; 4]| v[0].max(v[1]).max(v[2].max(v[3]));
    ((sum[0] + sum[1]) + (sum[2] + sum[3]), max4(big), max4(res))
}

/// v += α d.
#[inline(always)]
pub(super) fn axpy(v: &mut [f64], alpha: f64, d: &[f64]) {
    for (v, d) in v.iter_mut().zip(d) {
        *v += alpha * d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every row of stage k takes stage k + by's, the last `by` stages the last one's.
    #[test]
    fn shifting_moves_every_stages_rows_and_repeats_the_last() {
        for (xidx, uidx) in [
            (vec![1, 3], vec![0]),
            (vec![], vec![0, 1]),
            (vec![2], vec![]),
        ] {
            let layout = BoxLayout::new(4, xidx.clone(), uidx.clone());
            // Row value = 100 · block + 10 · stage + row within the stage.
            let tag =
                |block: usize, stage: usize, row: usize| (100 * block + 10 * stage + row) as f64;
            let mut v = Vec::new();
            for k in 1..=4 {
                v.extend((0..2 * xidx.len()).map(|r| tag(0, k, r)));
            }
            for k in 0..4 {
                v.extend((0..2 * uidx.len()).map(|r| tag(1, k, r)));
            }
            assert_eq!(v.len(), layout.rows());
            for by in 0..4 {
                let mut w = v.clone();
                layout.shift_rows(&mut w, by);
                for k in 1..=4 {
                    let from = (k + by).min(4);
                    let span = layout.x(k);
                    for r in 0..2 * xidx.len() {
                        assert_eq!(w[span.offset + r], tag(0, from, r), "x stage {k} by {by}");
                    }
                }
                for k in 0..4 {
                    let from = (k + by).min(3);
                    let span = layout.u(k);
                    for r in 0..2 * uidx.len() {
                        assert_eq!(w[span.offset + r], tag(1, from, r), "u stage {k} by {by}");
                    }
                }
            }
        }
    }

    /// Rows of every length mod 4 against the one-chain definitions.
    #[test]
    fn the_interleaved_reductions_are_the_plain_ones() {
        for n in 0..11 {
            let v = |a: f64| {
                (0..n)
                    .map(|i| (a * (i as f64 + 1.0)).sin())
                    .collect::<Vec<_>>()
            };
            let (s, l, r, ds, dl) = (v(1.3), v(0.7), v(2.9), v(5.1), v(3.3));
            let (s, l): (Vec<f64>, Vec<f64>) = (
                s.iter().map(|x| x.abs() + 0.1).collect(),
                l.iter().map(|x| x.abs() + 0.2).collect(),
            );
            let (gap, big, res) = gap_and_residual(&s, &l, &r);
            let want_gap: f64 = s.iter().zip(&l).map(|(a, b)| a * b).sum();
            let want_big = s.iter().zip(&l).map(|(a, b)| a * b).fold(0.0, f64::max);
            let want_res = r.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
            assert!(
                (gap - want_gap).abs() <= 1e-14 * (1.0 + want_gap),
                "n = {n}"
            );
            assert_eq!((big, res), (want_big, want_res), "n = {n}");
            let along = gap_along(&s, &ds, &l, &dl, 0.3);
            let want: f64 = (0..n)
                .map(|i| (s[i] + 0.3 * ds[i]) * (l[i] + 0.3 * dl[i]))
                .sum();
            assert!(
                (along - want).abs() <= 1e-14 * (1.0 + want.abs()),
                "n = {n}"
            );
            // The step bound: the largest α ≤ cap keeping every row ≥ 0, to a few ulps.
            let inv = |v: &[f64]| v.iter().map(|x| 1.0 / x).collect::<Vec<_>>();
            for cap in [1.0, 1e3] {
                let a = step_bound(&ds, &inv(&s), &dl, &inv(&l), cap);
                let want = (0..n)
                    .flat_map(|i| [(s[i], ds[i]), (l[i], dl[i])])
                    .filter(|&(_, d)| d < 0.0)
                    .map(|(x, d)| -x / d)
                    .fold(cap, f64::min);
                assert!(
                    (a - want).abs() <= 4.0 * f64::EPSILON * want,
                    "n = {n}: {a} vs {want}"
                );
            }
        }
    }
}
