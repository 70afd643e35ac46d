//! Certified bounds l1, l2, η_R over the constraint box (Assumptions 1–2, Lemma 2).
//!
//! * l1 ≥ sup ‖∂f/∂x‖₂ and l2 ≥ sup ‖∂f/∂u‖₂ over the state × input box;
//! * η_R ≥ sup sqrt(Σᵢ ‖∇²fᵢ‖₂²), the Hessians taken in z = (x, u). This bounds the
//!   second-order term of Lemma 2: ‖∇²f(ξ)[d, d]‖ ≤ η_R ‖d‖² for every ξ in the box.
//!
//! **Soundness.** Over a sub-box, interval evaluation of the IR ([`crate::interval`])
//! encloses every entry of the matrix, so its magnitudes form a nonnegative matrix `M`
//! with `|A| ≤ M` entrywise for every `A` in the sub-box, hence `‖A‖₂ ≤ ‖M‖₂`
//! (Perron–Frobenius). `‖M‖₂²` = ρ(MᵀM) is bounded above by the Collatz–Wielandt ratio
//! `maxᵢ (MᵀM v)ᵢ / vᵢ` for any positive `v`, computed with a rounding margin. As `|A|`
//! loses the signs, the bound `‖A_mid‖₂ + ‖Δ‖₂` (midpoint matrix and entry radii) is used
//! where smaller ([`enclosure_norm_upper`]), and the entries of a Jacobian are also
//! enclosed by the centred form `A(c) + ∇A(box)·(z − c)` with `∇A` from the Hessians
//! ([`Slope`]), so the overestimate shrinks quadratically with the sub-box. A
//! branch-and-bound bisects the sub-box with the largest bound, splitting the widest
//! dimension the function depends on, until the largest bound is within
//! [`REL_TOL`] of the best value found at a point, or [`MAX_BOXES`] sub-boxes are used;
//! the certificate is the largest bound over all leaves, rounded up.
//!
//! **Sampled maximum.** The same norm evaluated exactly (SVD) at [`SAMPLES`] seeded
//! uniform points, the box corners and the branch-and-bound centres, so the user sees
//! how tight each certificate is.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::DMatrix;

use crate::interval::Interval;
use crate::ir::{Arith, Function, Op, Sparsity};

/// Relative gap between certificate and best point value at which bisection stops.
pub const REL_TOL: f64 = 1e-3;
/// Largest number of sub-boxes per bound.
pub const MAX_BOXES: usize = 20_000;
/// Largest number of sub-boxes of the second, greedy pass (each tries every cut).
pub const GREEDY_BOXES: usize = 3_000;
/// Uniform random samples per bound.
pub const SAMPLES: usize = 20_000;
/// Significant digits kept in the generated file (certificates rounded up, samples down).
pub const DIGITS: i32 = 6;

/// A certified bound with the largest value found by sampling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    /// Sound upper bound over the box.
    pub certified: f64,
    /// Largest value found at sampled points (a lower bound on the supremum).
    pub sampled: f64,
    /// Sub-boxes the branch-and-bound used.
    pub boxes: usize,
    /// Whether the certificate came within [`REL_TOL`] of the sampled maximum (the
    /// tightness target) before [`MAX_BOXES`].
    pub tight: bool,
}

/// Why a bound could not be certified.
#[derive(Debug, thiserror::Error)]
pub enum BoundError {
    /// Interval evaluation diverged (division by an interval containing 0, `log` of a
    /// non-positive number, ...), so no finite certificate exists with this box.
    #[error(
        "cannot certify a finite bound on `{function}` over the constraint box: interval evaluation stays unbounded in the sub-box {at:?} (z = x then u) at {op}; an expression divides by, or takes a logarithm or root of, something that reaches 0 there (or its enclosure does: write it so that it stays away from 0, e.g. a determinant as a sum of positive terms), or narrow the bounds in model.yaml"
    )]
    Unbounded {
        /// IR function name.
        function: String,
        /// The sub-box (lo, hi per element of z = (x, u)) where the bound stayed infinite.
        at: Vec<(f64, f64)>,
        /// The first operation that is unbounded there, with its operands.
        op: String,
    },
}

/// The box: one interval per element of `x` and `u`; `p` fixed at its nominal value.
pub struct Domain<'a> {
    /// State intervals.
    pub x: Vec<Interval>,
    /// Input intervals.
    pub u: Vec<Interval>,
    /// Parameter values.
    pub p: &'a [f64],
}

/// How a function's outputs make up the norm being bounded.
#[derive(Clone, Copy)]
pub enum NormKind {
    /// Spectral norm of the single output matrix.
    Spectral,
    /// sqrt(Σ ‖output_i‖₂²) over all outputs (the Hessian stack).
    RootSumSquares,
}

#[derive(Clone)]
struct Leaf {
    ub: f64,
    zlo: Vec<f64>,
    zhi: Vec<f64>,
}

impl PartialEq for Leaf {
    fn eq(&self, o: &Self) -> bool {
        self.ub.total_cmp(&o.ub) == Ordering::Equal
    }
}
impl Eq for Leaf {}
impl PartialOrd for Leaf {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Leaf {
    fn cmp(&self, o: &Self) -> Ordering {
        self.ub.total_cmp(&o.ub)
    }
}

/// Derivatives of a Jacobian's entries, for the centred (mean-value) form: entry (i, j)
/// of `∂f/∂x` (offset 0) or `∂f/∂u` (offset nx) has gradient row `offset + j` of the
/// Hessian of fᵢ.
pub struct Slope<'a> {
    /// The IR function `hessians` (one output per state).
    pub hessians: &'a Function,
    /// 0 for `∂f/∂x`, nx for `∂f/∂u`.
    pub offset: usize,
}

struct Evaluator<'a> {
    fun: &'a Function,
    slope: Option<&'a Slope<'a>>,
    /// For each Hessian output, the nonzero index of each (row, col), row-major.
    hess_index: Vec<Vec<Option<usize>>>,
    kind: NormKind,
    nx: usize,
    p: &'a [f64],
    iwork: Vec<Interval>,
    iout: Vec<Vec<Interval>>,
    fwork: Vec<f64>,
    fout: Vec<Vec<f64>>,
}

impl Evaluator<'_> {
    fn split_args<'b, T: Copy>(&self, fun: &Function, z: &'b [T], p: &'b [T]) -> Vec<&'b [T]> {
        fun.inputs
            .iter()
            .map(|a| match a.as_str() {
                "x" => &z[..self.nx],
                "u" => &z[self.nx..],
                _ => p,
            })
            .collect()
    }

    fn upper(&mut self, zlo: &[f64], zhi: &[f64]) -> f64 {
        let z: Vec<Interval> = zlo
            .iter()
            .zip(zhi)
            .map(|(&l, &h)| Interval::new(l, h))
            .collect();
        let p: Vec<Interval> = self.p.iter().map(|&v| Interval::from_f64(v)).collect();
        let args = self.split_args(self.fun, &z, &p);
        let mut work = std::mem::take(&mut self.iwork);
        let mut out = std::mem::take(&mut self.iout);
        self.fun.eval(&args, &mut work, &mut out);
        if let Some(slope) = self.slope {
            self.centred_form(slope, &z, &p, &mut work, &mut out);
        }
        let mut total = 0.0f64;
        let mut result = 0.0f64;
        for (vals, sp) in out.iter().zip(&self.fun.outputs) {
            let b = enclosure_norm_upper(vals, sp);
            match self.kind {
                NormKind::Spectral => result = result.max(b),
                NormKind::RootSumSquares => total += b * b,
            }
        }
        self.iwork = work;
        self.iout = out;
        match self.kind {
            NormKind::Spectral => result,
            NormKind::RootSumSquares => (total * (1.0 + 8.0 * f64::EPSILON)).sqrt().next_up(),
        }
    }

    /// Intersects each entry's natural enclosure with A(c) + Σₖ ∂A/∂zₖ(box)·(zₖ − cₖ),
    /// c the box centre: the overestimate then shrinks with the square of the width.
    fn centred_form(
        &self,
        slope: &Slope<'_>,
        z: &[Interval],
        p: &[Interval],
        work: &mut Vec<Interval>,
        out: &mut [Vec<Interval>],
    ) {
        let c: Vec<Interval> = z
            .iter()
            .map(|i| Interval::from_f64(0.5 * (i.lo + i.hi)))
            .collect();
        let mut at_c = vec![Vec::new(); self.fun.outputs.len()];
        self.fun
            .eval(&self.split_args(self.fun, &c, p), work, &mut at_c);
        let mut hess = vec![Vec::new(); slope.hessians.outputs.len()];
        slope
            .hessians
            .eval(&self.split_args(slope.hessians, z, p), work, &mut hess);
        let nz = z.len();
        let dz: Vec<Interval> = z
            .iter()
            .zip(&c)
            .map(|(&zi, &ci)| Interval::apply(Op::Sub, zi, ci))
            .collect();
        for (k, (r, col)) in self.fun.outputs[0].entries().into_iter().enumerate() {
            let mut acc = at_c[0][k];
            for (m, &d) in dz.iter().enumerate() {
                if let Some(h) = self.hess_index[r][(slope.offset + col) * nz + m] {
                    acc = Interval::apply(Op::Add, acc, Interval::apply(Op::Mul, hess[r][h], d));
                }
            }
            let nat = out[0][k];
            out[0][k] = Interval::new(nat.lo.max(acc.lo), nat.hi.min(acc.hi));
        }
    }

    fn point(&mut self, z: &[f64]) -> f64 {
        let args = self.split_args(self.fun, z, self.p);
        let mut work = std::mem::take(&mut self.fwork);
        let mut out = std::mem::take(&mut self.fout);
        self.fun.eval(&args, &mut work, &mut out);
        let mut total = 0.0f64;
        let mut result = 0.0f64;
        for (vals, sp) in out.iter().zip(&self.fun.outputs) {
            let n = dense(vals, sp).singular_values().max();
            result = result.max(n);
            total += n * n;
        }
        self.fwork = work;
        self.fout = out;
        match self.kind {
            NormKind::Spectral => result,
            NormKind::RootSumSquares => total.sqrt(),
        }
    }
}

/// An upper bound on ‖A‖₂ over every matrix `A` whose entries lie in the intervals `vals`:
/// the smaller of ‖M‖₂ (M the entry magnitudes, which loses signs) and
/// ‖A_mid‖₂ + ‖Δ‖₂ (midpoint matrix plus radii, which keeps them; triangle inequality
/// and |E| ≤ Δ ⇒ ‖E‖₂ ≤ ‖Δ‖₂). ‖A_mid‖₂ comes from a backward-stable SVD, inflated by
/// its error bound (a small multiple of eps·‖A_mid‖_F).
pub fn enclosure_norm_upper(vals: &[Interval], sp: &Sparsity) -> f64 {
    let mut mag = DMatrix::zeros(sp.rows, sp.cols);
    let mut mid = DMatrix::zeros(sp.rows, sp.cols);
    let mut rad = DMatrix::zeros(sp.rows, sp.cols);
    for (v, (r, c)) in vals.iter().zip(sp.entries()) {
        mag[(r, c)] = v.mag();
        let m = 0.5 * v.lo + 0.5 * v.hi;
        mid[(r, c)] = m;
        rad[(r, c)] = (v.hi - m).max(m - v.lo).next_up();
    }
    let by_magnitude = spectral_upper(&mag);
    if !by_magnitude.is_finite() {
        return by_magnitude;
    }
    let n = (sp.rows.max(sp.cols) + 1) as f64;
    let sigma = mid.clone().singular_values().max();
    let svd_error = 16.0 * n * n * f64::EPSILON * mid.norm();
    let by_midpoint = ((sigma + svd_error) + spectral_upper(&rad)).next_up();
    by_magnitude.min(by_midpoint)
}

fn dense(vals: &[f64], sp: &Sparsity) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(sp.rows, sp.cols);
    for (v, (r, c)) in vals.iter().zip(sp.entries()) {
        m[(r, c)] = *v;
    }
    m
}

/// A sound upper bound on ‖M‖₂ for a nonnegative matrix `M` (Collatz–Wielandt on MᵀM).
pub fn spectral_upper(m: &DMatrix<f64>) -> f64 {
    if m.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    let s = m.transpose() * m;
    let n = s.nrows();
    if n == 0 || s.iter().all(|&v| v == 0.0) {
        return 0.0;
    }
    let mut v = nalgebra::DVector::from_element(n, 1.0);
    for _ in 0..200 {
        let w = &s * &v;
        let norm = w.max();
        if norm <= 0.0 {
            break;
        }
        v = w / norm;
    }
    let floor = 1e-6 * v.max();
    v.iter_mut().for_each(|x| *x = x.max(floor));
    let sv = &s * &v;
    let ratio = sv
        .iter()
        .zip(v.iter())
        .map(|(a, b)| a / b)
        .fold(0.0f64, f64::max);
    // Each entry of MᵀM v is a sum of n·rows nonnegative products: relative error ≤ (2n + rows + 2)·eps.
    let k = (2 * n + m.nrows() + 4) as f64;
    (ratio * (1.0 + k * f64::EPSILON)).sqrt().next_up()
}

/// SplitMix64: a small, portable, seeded generator (the same stream everywhere).
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// Next value in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Certifies and samples the norm of `fun`'s outputs over `dom`; `slope`, when given,
/// tightens the enclosures of a Jacobian by the centred form.
///
/// # Errors
/// [`BoundError::Unbounded`] when no finite certificate is found.
pub fn certify(
    fun: &Function,
    kind: NormKind,
    dom: &Domain<'_>,
    slope: Option<&Slope<'_>>,
    seed: u64,
) -> Result<Bound, BoundError> {
    let nx = dom.x.len();
    let zlo: Vec<f64> = dom.x.iter().chain(&dom.u).map(|i| i.lo).collect();
    let zhi: Vec<f64> = dom.x.iter().chain(&dom.u).map(|i| i.hi).collect();
    let width0: Vec<f64> = zlo.iter().zip(&zhi).map(|(l, h)| h - l).collect();
    // Global z index of every element of x and u the function reads.
    let deps: Vec<usize> = fun
        .used_inputs()
        .into_iter()
        .filter_map(|(arg, nz)| match fun.inputs[arg].as_str() {
            "x" => Some(nz),
            "u" => Some(nx + nz),
            _ => None,
        })
        .filter(|&k| width0[k] > 0.0)
        .collect();
    // Where interval evaluation can blow up (denominators): an unbounded leaf is cut there.
    let singular: Vec<usize> = fun
        .singular_inputs()
        .into_iter()
        .filter_map(|(arg, nz)| match fun.inputs[arg].as_str() {
            "x" => Some(nz),
            "u" => Some(nx + nz),
            _ => None,
        })
        .filter(|k| deps.contains(k))
        .collect();

    let nzt = dom.x.len() + dom.u.len();
    let hess_index = slope.map_or_else(Vec::new, |s| {
        s.hessians
            .outputs
            .iter()
            .map(|sp| {
                let mut idx = vec![None; nzt * nzt];
                for (k, (r, c)) in sp.entries().into_iter().enumerate() {
                    idx[r * nzt + c] = Some(k);
                }
                idx
            })
            .collect()
    });
    let mut ev = Evaluator {
        fun,
        slope,
        hess_index,
        kind,
        nx,
        p: dom.p,
        iwork: Vec::new(),
        iout: vec![Vec::new(); fun.outputs.len()],
        fwork: Vec::new(),
        fout: vec![Vec::new(); fun.outputs.len()],
    };

    // Sampled maximum: corners of the dependent dimensions (when few), then uniform points.
    let mut sampled = 0.0f64;
    let mid: Vec<f64> = zlo.iter().zip(&zhi).map(|(l, h)| 0.5 * (l + h)).collect();
    if deps.len() <= 10 {
        for mask in 0..(1usize << deps.len()) {
            let mut z = mid.clone();
            for (j, &k) in deps.iter().enumerate() {
                z[k] = if mask >> j & 1 == 1 { zhi[k] } else { zlo[k] };
            }
            sampled = sampled.max(ev.point(&z));
        }
    }
    let mut rng = SplitMix64(seed);
    let mut z = mid.clone();
    for _ in 0..SAMPLES {
        for k in 0..z.len() {
            z[k] = zlo[k] + rng.next_f64() * width0[k];
        }
        sampled = sampled.max(ev.point(&z));
    }

    // Branch and bound on the certificate: cutting the widest dimension first; when that
    // misses the tightness target, again cutting where it lowers the bound most (each cut
    // tries every dimension, so it costs more per box but needs far fewer boxes where one
    // variable carries the dependency, as a mass matrix's elbow angle does).
    let mut best = sampled.max(ev.point(&mid));
    let mut plain = branch_and_bound(
        &mut ev,
        &mut best,
        Leaf {
            ub: f64::NAN,
            zlo: zlo.clone(),
            zhi: zhi.clone(),
        },
        &Cuts {
            deps: &deps,
            singular: &singular,
            width0: &width0,
            greedy: false,
            max_boxes: MAX_BOXES,
        },
    );
    let plain_top = plain.0.peek().map_or(0.0, |l| l.ub);
    if !(plain_top <= best * (1.0 + REL_TOL) || deps.is_empty()) {
        let greedy = branch_and_bound(
            &mut ev,
            &mut best,
            Leaf {
                ub: f64::NAN,
                zlo,
                zhi,
            },
            &Cuts {
                deps: &deps,
                singular: &singular,
                width0: &width0,
                greedy: true,
                max_boxes: GREEDY_BOXES,
            },
        );
        if greedy.0.peek().map_or(0.0, |l| l.ub) < plain_top {
            plain = greedy;
        }
    }
    let (heap, boxes) = plain;
    sampled = sampled.max(best);
    let certified = heap.peek().map_or(0.0, |l| l.ub);
    if !certified.is_finite() {
        let leaf = heap.peek();
        let at: Vec<(f64, f64)> = leaf.map_or_else(Vec::new, |l| {
            l.zlo.iter().copied().zip(l.zhi.iter().copied()).collect()
        });
        let op = leaf
            .and_then(|l| {
                let z: Vec<Interval> = l
                    .zlo
                    .iter()
                    .zip(&l.zhi)
                    .map(|(&a, &b)| Interval::new(a, b))
                    .collect();
                let p: Vec<Interval> = dom.p.iter().map(|&v| Interval::new(v, v)).collect();
                let args = ev.split_args(fun, &z, &p);
                fun.first_unbounded(&args)
            })
            .map_or_else(
                || "an unknown operation".to_owned(),
                |(i, op, [a, b])| {
                    format!(
                        "instruction {i}, `{op:?}` of [{:.4e}, {:.4e}] and [{:.4e}, {:.4e}]",
                        a.lo, a.hi, b.lo, b.hi
                    )
                },
            );
        return Err(BoundError::Unbounded {
            function: fun.name.clone(),
            at,
            op,
        });
    }
    let top = heap.peek().map_or(0.0, |l| l.ub);
    Ok(Bound {
        certified: round_sig(certified, DIGITS, true),
        sampled: round_sig(sampled, DIGITS, false),
        boxes,
        tight: top <= best * (1.0 + REL_TOL) || deps.is_empty(),
    })
}

/// Which dimensions a branch-and-bound may cut, and how it picks one.
struct Cuts<'a> {
    deps: &'a [usize],
    singular: &'a [usize],
    width0: &'a [f64],
    greedy: bool,
    max_boxes: usize,
}

/// Bisects the leaf with the largest bound until it is within [`REL_TOL`] of `best` (which
/// grows with the box centres seen) or `cuts.max_boxes` are used; the leaves and the count.
fn branch_and_bound(
    ev: &mut Evaluator<'_>,
    best: &mut f64,
    mut root: Leaf,
    cuts: &Cuts<'_>,
) -> (BinaryHeap<Leaf>, usize) {
    let halves = |leaf: &Leaf, k: usize| {
        let cut = 0.5 * (leaf.zlo[k] + leaf.zhi[k]);
        let (lo0, mut hi0) = (leaf.zlo.clone(), leaf.zhi.clone());
        hi0[k] = cut;
        let (mut lo1, hi1) = (leaf.zlo.clone(), leaf.zhi.clone());
        lo1[k] = cut;
        [(lo0, hi0), (lo1, hi1)]
    };
    root.ub = ev.upper(&root.zlo, &root.zhi);
    let mut heap = BinaryHeap::new();
    heap.push(root);
    let mut boxes = 1;
    let deps = cuts.deps;
    while boxes < cuts.max_boxes {
        let Some(top) = heap.peek() else { break };
        if deps.is_empty() || top.ub <= *best * (1.0 + REL_TOL) {
            break;
        }
        let Some(leaf) = heap.pop() else { break };
        let dims = if !leaf.ub.is_finite() && !cuts.singular.is_empty() {
            cuts.singular
        } else {
            deps
        };
        let widest = dims.iter().copied().max_by(|&a, &b| {
            ((leaf.zhi[a] - leaf.zlo[a]) / cuts.width0[a])
                .total_cmp(&((leaf.zhi[b] - leaf.zlo[b]) / cuts.width0[b]))
        });
        let Some(mut k) = widest else { break };
        let mut children: Option<[Leaf; 2]> = None;
        if cuts.greedy && leaf.ub.is_finite() {
            // The cut whose worse half has the smallest bound.
            let mut best_worst = f64::INFINITY;
            for &d in dims {
                let [(l0, h0), (l1, h1)] = halves(&leaf, d);
                let (u0, u1) = (ev.upper(&l0, &h0), ev.upper(&l1, &h1));
                if u0.max(u1) < best_worst {
                    best_worst = u0.max(u1);
                    k = d;
                    children = Some([
                        Leaf {
                            ub: u0,
                            zlo: l0,
                            zhi: h0,
                        },
                        Leaf {
                            ub: u1,
                            zlo: l1,
                            zhi: h1,
                        },
                    ]);
                }
            }
        }
        let children = children.unwrap_or_else(|| {
            let [(l0, h0), (l1, h1)] = halves(&leaf, k);
            [
                Leaf {
                    ub: ev.upper(&l0, &h0),
                    zlo: l0,
                    zhi: h0,
                },
                Leaf {
                    ub: ev.upper(&l1, &h1),
                    zlo: l1,
                    zhi: h1,
                },
            ]
        });
        for c in children {
            let mid: Vec<f64> = c
                .zlo
                .iter()
                .zip(&c.zhi)
                .map(|(l, h)| 0.5 * (l + h))
                .collect();
            *best = best.max(ev.point(&mid));
            heap.push(c);
        }
        boxes += 1;
    }
    (heap, boxes)
}

/// Rounds `v ≥ 0` to `digits` significant digits, up or down, as a decimal that prints exactly.
pub fn round_sig(v: f64, digits: i32, up: bool) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let e = v.abs().log10().floor() as i32 - (digits - 1);
    let scale = 10f64.powi(e.abs());
    if !scale.is_finite() {
        // Past f64's range of powers of ten (a subnormal `v`: the zero bound of a function
        // that is identically zero, inflated by one ulp), `v` itself is the answer either way.
        return v;
    }
    let scaled = if e >= 0 { v / scale } else { v * scale };
    let r = if up { scaled.ceil() } else { scaled.floor() };
    let out = if e >= 0 { r * scale } else { r / scale };
    // Guard against the scaling's own rounding crossing the value.
    if up && out < v {
        out.next_up()
    } else if !up && out > v {
        out.next_down()
    } else {
        out
    }
}

#[cfg(test)]
mod tests;
