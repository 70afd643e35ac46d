//! The named constraints' certified gradient bounds: for each constraint g ≤ 0 of
//! model.py, L_gx ≥ sup ‖∂g/∂x‖₂ and L_gu ≥ sup ‖∂g/∂u‖₂ over X × U × P (P the box of the
//! online parameters, each other parameter at its value), the Lipschitz constants the tube
//! tightens a hard constraint with (g(x + e, u + Δ) ≤ g(x, u) + L_gx‖e‖ + L_gu‖Δ‖).
//!
//! Each row is bounded by its own branch and bound over boxes of (x, u, p): the interval
//! enclosure of the gradient row's Euclidean norm (√Σ mag²), cutting the widest dimension
//! the row reads (relative to its range), until the certificate is within [`REL_TOL`] of
//! the largest sampled value or [`MAX_BOXES`] boxes are used. The search is cheap (a few
//! rows, one small function), so it runs at every codegen; it is seeded, so the same
//! model gives the same bounds.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use anyhow::{Result, bail};

use crate::bounds::{DIGITS, SplitMix64, round_sig};
use crate::interval::Interval;
use crate::ir::Function;

/// Relative gap between certificate and sampled maximum at which a row's search stops.
pub const REL_TOL: f64 = 1e-3;
/// Largest number of boxes per row and block.
pub const MAX_BOXES: usize = 4_000;
/// Uniform random samples per row.
pub const SAMPLES: usize = 4_000;

/// A certified gradient bound of one constraint, with the largest sampled value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GradientBound {
    /// Sound upper bound over X × U × P.
    pub certified: f64,
    /// Largest value at sampled points (a lower bound on the supremum).
    pub sampled: f64,
}

/// The box: one interval per element of each input of the function, in its input order
/// (`x`, `u`, `p` or `x`, `p`).
pub struct Domain {
    /// Per input argument, its intervals.
    pub args: Vec<Vec<Interval>>,
}

struct Leaf {
    ub: f64,
    lo: Vec<f64>,
    hi: Vec<f64>,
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

/// The flat variable vector (every input's elements in order) split back into inputs.
fn split<T: Copy>(flat: &[T], dims: &[usize]) -> Vec<Vec<T>> {
    let mut at = 0;
    dims.iter()
        .map(|&d| {
            let v = flat[at..at + d].to_vec();
            at += d;
            v
        })
        .collect()
}

/// Which norms of an output [`norm_bounds`] bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Norms {
    /// Each row's Euclidean norm (a Jacobian's rows: one gradient per constraint).
    Rows,
    /// The whole matrix's spectral norm (a Hessian's curvature), enclosed by
    /// [`crate::bounds::enclosure_norm_upper`].
    Whole,
}

/// For each row of output `out` of `fun` (a Jacobian block), or for the whole output, the
/// certified bound of its Euclidean (Frobenius) norm over `dom`; `what` names the function
/// in errors.
///
/// # Errors
/// When interval evaluation stays unbounded (a division by something that reaches 0).
pub fn norm_bounds(
    fun: &Function,
    out: usize,
    norms: Norms,
    dom: &Domain,
    seed: u64,
    what: &str,
) -> Result<Vec<GradientBound>> {
    let sp = &fun.outputs[out];
    let groups = match norms {
        Norms::Rows => sp.rows,
        Norms::Whole => 1,
    };
    let entries: Vec<(usize, usize)> = sp
        .entries()
        .into_iter()
        .map(|(r, c)| (if norms == Norms::Rows { r } else { 0 }, c))
        .collect();
    let dims: Vec<usize> = dom.args.iter().map(Vec::len).collect();
    let lo0: Vec<f64> = dom.args.iter().flatten().map(|i| i.lo).collect();
    let hi0: Vec<f64> = dom.args.iter().flatten().map(|i| i.hi).collect();
    let width0: Vec<f64> = lo0.iter().zip(&hi0).map(|(l, h)| h - l).collect();
    let mut iwork = Vec::new();
    let mut fwork = Vec::new();
    let mut iout = vec![Vec::new(); fun.outputs.len()];
    let mut fout = vec![Vec::new(); fun.outputs.len()];
    let mut row_norms_iv = |lo: &[f64], hi: &[f64]| -> Vec<f64> {
        let ivs: Vec<Interval> = lo
            .iter()
            .zip(hi)
            .map(|(&l, &h)| Interval::new(l, h))
            .collect();
        let args = split(&ivs, &dims);
        let refs: Vec<&[Interval]> = args.iter().map(Vec::as_slice).collect();
        fun.eval(&refs, &mut iwork, &mut iout);
        if norms == Norms::Whole {
            return vec![crate::bounds::enclosure_norm_upper(&iout[out], sp)];
        }
        let mut sq = vec![0.0f64; groups];
        for (k, &(r, _)) in entries.iter().enumerate() {
            let m = iout[out][k].mag();
            sq[r] += m * m;
        }
        // Outward: the sum and the root of upper bounds, each one ulp up (an exact 0, a
        // row with no structural nonzero, stays 0).
        sq.iter()
            .map(|&s| {
                if s == 0.0 {
                    0.0
                } else {
                    s.next_up().sqrt().next_up()
                }
            })
            .collect()
    };
    let mut row_norms_at = |z: &[f64]| -> Vec<f64> {
        let args = split(z, &dims);
        let refs: Vec<&[f64]> = args.iter().map(Vec::as_slice).collect();
        fun.eval(&refs, &mut fwork, &mut fout);
        if norms == Norms::Whole {
            let mut m = nalgebra::DMatrix::zeros(sp.rows, sp.cols);
            for (v, (r, c)) in fout[out].iter().zip(sp.entries()) {
                m[(r, c)] = *v;
            }
            return vec![m.singular_values().max()];
        }
        let mut sq = vec![0.0f64; groups];
        for (k, &(r, _)) in entries.iter().enumerate() {
            sq[r] += fout[out][k] * fout[out][k];
        }
        sq.iter().map(|s| s.sqrt()).collect()
    };

    // Sampled maxima: the centre, the corners (few dimensions), uniform points.
    let n = lo0.len();
    let mut sampled = vec![0.0f64; groups];
    let take = |v: Vec<f64>, sampled: &mut Vec<f64>| {
        for (s, v) in sampled.iter_mut().zip(v) {
            if v.is_finite() {
                *s = s.max(v);
            }
        }
    };
    let mid: Vec<f64> = lo0.iter().zip(&hi0).map(|(l, h)| 0.5 * (l + h)).collect();
    take(row_norms_at(&mid), &mut sampled);
    let wide: Vec<usize> = (0..n).filter(|&k| width0[k] > 0.0).collect();
    if wide.len() <= 10 {
        for mask in 0..(1usize << wide.len()) {
            let mut z = mid.clone();
            for (j, &k) in wide.iter().enumerate() {
                z[k] = if mask >> j & 1 == 1 { hi0[k] } else { lo0[k] };
            }
            take(row_norms_at(&z), &mut sampled);
        }
    }
    let mut rng = SplitMix64(seed);
    let mut z = mid.clone();
    for _ in 0..SAMPLES {
        for k in 0..n {
            z[k] = lo0[k] + rng.next_f64() * width0[k];
        }
        take(row_norms_at(&z), &mut sampled);
    }

    let mut out_bounds = Vec::with_capacity(groups);
    for (row, &sampled) in sampled.iter().enumerate() {
        let mut best = sampled;
        let mut heap = BinaryHeap::new();
        let ub = row_norms_iv(&lo0, &hi0)[row];
        heap.push(Leaf {
            ub,
            lo: lo0.clone(),
            hi: hi0.clone(),
        });
        let mut boxes = 1;
        while boxes < MAX_BOXES {
            let Some(top) = heap.peek() else { break };
            if top.ub.is_finite() && top.ub <= best * (1.0 + REL_TOL) {
                break;
            }
            let leaf = heap.pop().expect("peeked");
            // The widest dimension relative to its range.
            let Some(k) = (0..n)
                .filter(|&k| width0[k] > 0.0 && leaf.hi[k] > leaf.lo[k])
                .max_by(|&a, &b| {
                    ((leaf.hi[a] - leaf.lo[a]) / width0[a])
                        .total_cmp(&((leaf.hi[b] - leaf.lo[b]) / width0[b]))
                })
            else {
                heap.push(leaf);
                break;
            };
            let cut = 0.5 * (leaf.lo[k] + leaf.hi[k]);
            for side in 0..2 {
                let (mut lo, mut hi) = (leaf.lo.clone(), leaf.hi.clone());
                if side == 0 {
                    hi[k] = cut;
                } else {
                    lo[k] = cut;
                }
                let ub = row_norms_iv(&lo, &hi)[row];
                let m: Vec<f64> = lo.iter().zip(&hi).map(|(l, h)| 0.5 * (l + h)).collect();
                let v = row_norms_at(&m)[row];
                if v.is_finite() {
                    best = best.max(v);
                }
                heap.push(Leaf { ub, lo, hi });
                boxes += 1;
            }
        }
        let certified = heap.peek().map_or(0.0, |l| l.ub);
        if !certified.is_finite() {
            bail!(
                "cannot certify a finite bound on the gradient of {what} row {row} over the box: interval evaluation stays unbounded (a division by, or a root or logarithm of, something that reaches 0); narrow the bounds or the online ranges in model.yaml"
            );
        }
        out_bounds.push(GradientBound {
            certified: round_sig(certified.max(best), DIGITS, true),
            sampled: round_sig(best, DIGITS, false),
        });
    }
    Ok(out_bounds)
}

/// One named constraint, ready to emit: how it is kept and its certified gradient bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct Certified {
    /// Its name.
    pub name: String,
    /// `None`: hard; else (l1, l2).
    pub soft: Option<(f64, f64)>,
    /// A constant Jacobian in (x, u).
    pub linear: bool,
    /// It reads u.
    pub input: bool,
    /// L_gx.
    pub lx: GradientBound,
    /// L_gu (zero for a terminal constraint or one on x alone).
    pub lu: GradientBound,
    /// H_g ≥ sup ‖∇²g‖₂ in z = (x, u) (x alone for a terminal constraint).
    pub curvature: GradientBound,
}

/// A model's path and terminal constraints, certified.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelConstraints {
    /// `path_constraints`, in row order.
    pub path: Vec<Certified>,
    /// `terminal_constraints`, in row order.
    pub terminal: Vec<Certified>,
}

impl ModelConstraints {
    /// Whether the model has any.
    pub fn is_empty(&self) -> bool {
        self.path.is_empty() && self.terminal.is_empty()
    }
}

/// The box X × U × P of `spec`: states, inputs, and each parameter at its value or over
/// its online range.
fn boxes(spec: &crate::spec::ModelSpec) -> [Vec<Interval>; 3] {
    let iv = |lo: &[f64], hi: &[f64]| -> Vec<Interval> {
        lo.iter()
            .zip(hi)
            .map(|(&l, &h)| Interval::new(l, h))
            .collect()
    };
    let mut p: Vec<Interval> = spec
        .parameters
        .iter()
        .map(|(_, v)| Interval::new(*v, *v))
        .collect();
    for o in &spec.online {
        p[o.index] = Interval::new(o.min, o.max);
    }
    [
        iv(&spec.state_min, &spec.state_max),
        iv(&spec.input_min, &spec.input_max),
        p,
    ]
}

/// The named constraints of `spec`'s IR with model.yaml's `constraints` (checked against
/// the names; `yaml` is model.yaml's path as errors show it), each row's gradient bounds
/// certified.
///
/// # Errors
/// A `constraints` entry naming no constraint of model.py, a name both path and terminal,
/// a constraint with a state the box leaves unbounded, or a bound that cannot be certified.
pub fn model_constraints(
    spec: &crate::spec::ModelSpec,
    ir: &crate::ir::Ir,
    yaml: &std::path::Path,
) -> Result<ModelConstraints> {
    let names = |v: &[crate::ir::ConstraintMeta]| v.iter().map(|c| c.name.clone()).collect();
    let (path_names, terminal_names): (Vec<String>, Vec<String>) =
        (names(&ir.constraints.path), names(&ir.constraints.terminal));
    crate::spec::check_names(yaml, &spec.constraints, &path_names, &terminal_names).map_err(
        |d| {
            anyhow::anyhow!(
                "{}",
                d.iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join("\n")
            )
        },
    )?;
    let [x, u, p] = boxes(spec);
    if let Some(i) = x
        .iter()
        .position(|i| !(i.lo.is_finite() && i.hi.is_finite()))
    {
        bail!(
            "{}: model `{}` has named constraints, whose certified bounds need every state bounded; `{}` is not (give it finite bounds)",
            yaml.display(),
            spec.name,
            spec.states[i]
        );
    }
    let soft = |name: &str| {
        spec.constraints
            .iter()
            .find(|c| c.name == name)
            .and_then(|c| c.soft)
    };
    let mut out = ModelConstraints::default();
    if !ir.constraints.path.is_empty() {
        let jac = ir.function("path_jac", 2)?;
        let dom = Domain {
            args: vec![x.clone(), u.clone(), p.clone()],
        };
        let lx = norm_bounds(jac, 0, Norms::Rows, &dom, 11, "path_constraints")?;
        let lu = norm_bounds(jac, 1, Norms::Rows, &dom, 12, "path_constraints")?;
        let n = ir.constraints.path.len();
        let hess = ir.function("path_hess", n)?;
        for (i, ((m, lx), lu)) in ir.constraints.path.iter().zip(lx).zip(lu).enumerate() {
            let h = norm_bounds(
                hess,
                i,
                Norms::Whole,
                &dom,
                21 + i as u64,
                "path_constraints",
            )?;
            out.path.push(Certified {
                name: m.name.clone(),
                soft: soft(&m.name),
                linear: m.linear,
                input: m.input,
                lx,
                lu,
                curvature: h[0],
            });
        }
    }
    if !ir.constraints.terminal.is_empty() {
        let jac = ir.function("terminal_jac", 1)?;
        let dom = Domain { args: vec![x, p] };
        let lx = norm_bounds(jac, 0, Norms::Rows, &dom, 13, "terminal_constraints")?;
        let n = ir.constraints.terminal.len();
        let hess = ir.function("terminal_hess", n)?;
        for (i, (m, lx)) in ir.constraints.terminal.iter().zip(lx).enumerate() {
            let h = norm_bounds(
                hess,
                i,
                Norms::Whole,
                &dom,
                31 + i as u64,
                "terminal_constraints",
            )?;
            out.terminal.push(Certified {
                curvature: h[0],
                name: m.name.clone(),
                soft: soft(&m.name),
                linear: m.linear,
                input: false,
                lx,
                lu: GradientBound {
                    certified: 0.0,
                    sampled: 0.0,
                },
            });
        }
    }
    Ok(out)
}
