//! One stage of the backward Riccati factorisation (Eq. 31–32's Newton system), in either
//! of HPIPM's two forms ([`super::Factorisation`]). In the square-root form the
//! cost-to-go's Hessian P_{k+1} arrives as its Cholesky factor L (P = L Lᵀ); one
//! triangular multiply M = Lᵀ[B A], the syrk MᵀM (lower
//! triangle) and the factorisation of the (nu + nx) block, block by block (const
//! generics cannot name an (nu + nx)² matrix): H_uu = L_u D L_uᵀ (unit L_u), then
//! Y = H_xu L_u⁻ᵀ by a triangular solve, then the Cholesky factor L_xx of the Schur
//! complement,
//!
//! ```text
//! [H_uu  H_ux]   [MᵤᵀMᵤ  MᵤᵀMₓ]   [R̃ + H̄_uu      H̄_ux]   [L_u    0] [D  0] [L_u    0]ᵀ
//! [H_xu  H_xx] = [MₓᵀMᵤ  MₓᵀMₓ] + [H̄_xu      Q̃ + H̄_xx] = [Y D⁻¹  I] [0  P] [Y D⁻¹  I]
//! ```
//!
//! (the block Cholesky factor with L_uu = L_u D^½, L_xu = Y D^-½), which
//! leave the stage's gain K = −H_uu⁻¹H_ux, H_uu⁻¹ (for the feed-forward) and L_xx, the
//! Cholesky factor of P_k = H_xx − H_xu H_uu⁻¹ H_ux = H_xx − Y D⁻¹ Yᵀ, for the stage
//! before. The LDLᵀ form keeps square roots off the recursion's critical path (P_{k+1} →
//! H_uu → its factor → P_k): a division a column of H_uu where a Cholesky factor needs a
//! square root and a division. R̃, Q̃ are the
//! cost's diagonals plus the boxes' GᵀW⁻²G, H̄ a stage's Lagrangian Hessian (OCP 1).
//!
//! In the classic form, and in the square-root form wherever P_k is not positive definite
//! (a Lagrangian Hessian can make it indefinite while H_uu stays positive definite, all the
//! recursion needs), the Schur complement is passed on explicitly and the stage before
//! forms its block as [B A]ᵀP[B A]: the same factorisation, two ways in. All sizes are const generics; every loop has fixed bounds.

#![allow(non_snake_case)]

use nalgebra::{ArrayStorage, SMatrix, SVector};

use super::small;
use crate::model::WeightedHessian;

/// The cost-to-go's Hessian P_{k+1} as the stage recursion receives it.
#[derive(Debug, Clone, Copy)]
pub(super) enum CostToGo<const NX: usize> {
    /// Its lower Cholesky factor L, P = L Lᵀ.
    Factor(SMatrix<f64, NX, NX>),
    /// P itself (symmetric), when it has no Cholesky factor.
    Explicit(SMatrix<f64, NX, NX>),
}

impl<const NX: usize> CostToGo<NX> {
    /// P (only the lower triangle of `p` is read): with `square_root`, as its Cholesky
    /// factor where it is positive definite; else explicit.
    pub(super) fn of(p: &SMatrix<f64, NX, NX>, square_root: bool) -> Self {
        let mut c = CostToGo::Factor(SMatrix::zeros());
        c.set(p, square_root);
        c
    }

    /// Becomes `p` (lower triangle read), as [`Self::of`], in place.
    #[inline(always)]
    pub(super) fn set(&mut self, p: &SMatrix<f64, NX, NX>, square_root: bool) {
        if square_root {
            let mut inv = SVector::<f64, NX>::zeros();
            if let CostToGo::Factor(l) = self {
                if cholesky_into(p, l, &mut inv) {
                    return;
                }
            } else {
                let mut l = SMatrix::zeros();
                if cholesky_into(p, &mut l, &mut inv) {
                    *self = CostToGo::Factor(l);
                    return;
                }
            }
        }
        let mut full = *p;
        full.fill_upper_triangle_with_lower_triangle();
        *self = CostToGo::Explicit(full);
    }

    /// True when every entry is finite.
    pub(super) fn is_finite(&self) -> bool {
        let (CostToGo::Factor(m) | CostToGo::Explicit(m)) = self;
        m.iter().all(|v| v.is_finite())
    }
}

/// A stage's dynamics x_{k+1} = A x + B v + c, with Aᵀ and Bᵀ: the transposed products
/// Bᵀ(PB), Aᵀ(PB), Aᵀ(PA) as plain products of stored matrices, which run down contiguous
/// columns (vectorised) where a product with a transpose is a row of dot products.
#[derive(Clone, Copy)]
pub(super) struct Dynamics<'a, const NX: usize, const NU: usize> {
    pub(super) a: &'a SMatrix<f64, NX, NX>,
    pub(super) b: &'a SMatrix<f64, NX, NU>,
    pub(super) at: &'a SMatrix<f64, NX, NX>,
    pub(super) bt: &'a SMatrix<f64, NU, NX>,
}

/// What a stage's factorisation leaves for the direction: the gain K = −H_uu⁻¹H_ux, its
/// transpose, and H_uu⁻¹ (for the feed-forward −H_uu⁻¹h_u).
#[derive(Debug, Clone, Copy)]
pub(super) struct Gain<const NX: usize, const NU: usize> {
    pub(super) k: SMatrix<f64, NU, NX>,
    pub(super) kt: SMatrix<f64, NX, NU>,
    pub(super) huu_inv: SMatrix<f64, NU, NU>,
}

impl<const NX: usize, const NU: usize> Gain<NX, NU> {
    /// K = 0, H_uu⁻¹ = I.
    pub(super) fn zero() -> Self {
        Gain {
            k: SMatrix::zeros(),
            kt: SMatrix::zeros(),
            huu_inv: SMatrix::identity(),
        }
    }
}

/// The stage's diagonal terms and Lagrangian Hessian.
pub(super) struct StageCost<'a, const NX: usize, const NU: usize> {
    /// R̃: 2R plus the input box's GᵀW⁻²G.
    pub(super) r: SVector<f64, NU>,
    /// Q̃: 2Q plus the state box's GᵀW⁻²G; `None` at stage 0, whose P is not needed.
    pub(super) q: Option<SVector<f64, NX>>,
    /// H̄ of OCP 1's Lagrangian, if any.
    pub(super) h: Option<&'a WeightedHessian<NX, NU>>,
}

/// One stage of the recursion: from P_{k+1} (`next`), the dynamics (A, B) and the stage's
/// cost, the stage's gain K = −H_uu⁻¹H_ux into `k` and H_uu⁻¹ into `huu_inv`, and (when
/// the cost has a Q̃, i.e. k > 0) P_k into `next`, as a Cholesky factor with `square_root`. False
/// when H_uu is not positive definite (or not finite).
#[inline(always)]
pub(super) fn stage<const NX: usize, const NU: usize>(
    next: &mut CostToGo<NX>,
    dynamics: &Dynamics<'_, NX, NU>,
    cost: &StageCost<'_, NX, NU>,
    square_root: bool,
    gain: &mut Gain<NX, NU>,
) -> bool {
    let Dynamics { a, b, at, bt } = *dynamics;
    let want_p = cost.q.is_some();
    // The block's lower triangle: H_uu (NU × NU), H_xu (NX × NU), H_xx (NX × NX).
    let mut huu = SMatrix::<f64, NU, NU>::zeros();
    let mut hxu = SMatrix::<f64, NX, NU>::zeros();
    let mut hxx = SMatrix::<f64, NX, NX>::zeros();
    // H_uu = L D Lᵀ (L unit lower triangular, the reciprocals of D's diagonal in `d_inv`):
    // one division a column and no square root on the recursion's critical path
    // (P_{k+1} → H_uu → its factor → P_k), where a Cholesky factor puts a square root
    // and a division on it per column.
    let mut l = SMatrix::<f64, NU, NU>::identity();
    let mut d_inv = SVector::<f64, NU>::zeros();
    let factored = match next {
        CostToGo::Factor(lp) => {
            // M = Lᵀ[B A]: Lᵀ is upper triangular, (LᵀX)_ij = Σ_{r ≥ i} L_ri X_rj.
            let mut mu = SMatrix::<f64, NX, NU>::zeros();
            let mut mx = SMatrix::<f64, NX, NX>::zeros();
            for i in 0..NX {
                for j in 0..NU {
                    let mut s = 0.0;
                    for r in i..NX {
                        s += lp[(r, i)] * b[(r, j)];
                    }
                    mu[(i, j)] = s;
                }
                for j in 0..NX {
                    let mut s = 0.0;
                    for r in i..NX {
                        s += lp[(r, i)] * a[(r, j)];
                    }
                    mx[(i, j)] = s;
                }
            }
            // syrk: the lower triangle of MᵀM.
            for j in 0..NU {
                for i in j..NU {
                    huu[(i, j)] = column_dot(&mu, i, &mu, j);
                }
                for i in 0..NX {
                    hxu[(i, j)] = column_dot(&mx, i, &mu, j);
                }
            }
            if want_p {
                for j in 0..NX {
                    for i in j..NX {
                        hxx[(i, j)] = column_dot(&mx, i, &mx, j);
                    }
                }
            }
            add_input_cost(&mut huu, cost);
            ldl_into(&huu, &mut l, &mut d_inv)
        }
        CostToGo::Explicit(p) => {
            // [B A]ᵀ P [B A] as Bᵀ(PB), Aᵀ(PB), Aᵀ(PA), whole blocks (the lower triangles
            // are read: the whole columns vectorise, their lower parts do not). H_uu
            // first: its factorisation waits on a division a column, and Aᵀ(PB) and
            // Aᵀ(PA), which follow it in the program, are what the CPU runs meanwhile
            // (2 % of a solve's time, measured).
            let pb = small::mul(p, b);
            huu = small::mul(bt, &pb);
            add_input_cost(&mut huu, cost);
            let factored = ldl_into(&huu, &mut l, &mut d_inv);
            hxu = small::mul(at, &pb);
            if want_p {
                hxx = small::mul(at, &small::mul(p, a));
            }
            factored
        }
    };
    if let Some(h) = cost.h {
        hxu += h.ux.transpose();
    }
    if !factored {
        return false;
    }
    // Y = H_xu L⁻ᵀ by forward substitution, column by column (unit diagonal):
    // Y[:, j] = H_xu[:, j] − Σ_{c<j} Y[:, c] L[j, c]; and Z = Y D⁻¹, so that
    // H_xu H_uu⁻¹ H_ux = Y Zᵀ.
    let mut y = hxu.data.0;
    let mut z = [[0.0; NX]; NU];
    for j in 0..NU {
        let (done, rest) = y.split_at_mut(j);
        let col = &mut rest[0];
        for (c, dc) in done.iter().enumerate() {
            let f = l[(j, c)];
            for (v, &w) in col.iter_mut().zip(dc) {
                *v -= f * w;
            }
        }
        for (zv, &v) in z[j].iter_mut().zip(col.iter()) {
            *zv = v * d_inv[j];
        }
    }
    // Kᵀ = −H_xu H_uu⁻¹ = −Z L⁻¹: Kᵀ L = −Z, column by column from the last:
    // Kᵀ[:, j] = −Z[:, j] − Σ_{r>j} Kᵀ[:, r] L[r, j].
    let mut kt = [[0.0; NX]; NU];
    for j in (0..NU).rev() {
        let (head, done) = kt.split_at_mut(j + 1);
        let col = &mut head[j];
        for (v, &w) in col.iter_mut().zip(&z[j]) {
            *v = -w;
        }
        for (r, dr) in done.iter().enumerate() {
            let f = l[(j + 1 + r, j)];
            for (v, &w) in col.iter_mut().zip(dr) {
                *v -= f * w;
            }
        }
    }
    gain.kt = SMatrix::from_array_storage(ArrayStorage(kt));
    gain.k = gain.kt.transpose();
    ldl_inverse_into(&l, &d_inv, &mut gain.huu_inv);
    let y = SMatrix::<f64, NX, NU>::from_array_storage(ArrayStorage(y));
    let z = SMatrix::<f64, NX, NU>::from_array_storage(ArrayStorage(z));
    let Some(q) = cost.q else {
        return true;
    };
    // P_k = Q̃ + H̄_xx + MₓᵀMₓ − Y Zᵀ (lower triangle), then its Cholesky factor.
    for i in 0..NX {
        hxx[(i, i)] += q[i];
    }
    if let Some(h) = cost.h {
        hxx += h.xx;
    }
    next.set(&sub_outer(&hxx, &y, &z), square_root);
    true
}

/// H_uu += R̃ + H̄_uu: the stage cost's input block.
#[inline(always)]
fn add_input_cost<const NX: usize, const NU: usize>(
    huu: &mut SMatrix<f64, NU, NU>,
    cost: &StageCost<'_, NX, NU>,
) {
    for i in 0..NU {
        huu[(i, i)] += cost.r[i];
    }
    if let Some(h) = cost.h {
        *huu += h.uu;
    }
}

/// X − Y·Zᵀ (X: R × R; Y, Z: R × C), the whole square (the lower triangle is what the
/// recursion reads; a whole column vectorises, a part of one does not), each entry
/// X_ij − Σ_c Y_ic Z_jc subtracted term by term in the order of c.
#[inline(always)]
fn sub_outer<const R: usize, const C: usize>(
    x: &SMatrix<f64, R, R>,
    y: &SMatrix<f64, R, C>,
    z: &SMatrix<f64, R, C>,
) -> SMatrix<f64, R, R> {
    let mut out = x.data.0;
    for (j, oj) in out.iter_mut().enumerate() {
        for (yc, zc) in y.data.0.iter().zip(&z.data.0) {
            let c = zc[j];
            for (o, &yi) in oj.iter_mut().zip(yc) {
                *o -= yi * c;
            }
        }
    }
    SMatrix::from_array_storage(ArrayStorage(out))
}

/// Σ_r x_ri y_rj: the (i, j) entry of XᵀY.
#[inline(always)]
fn column_dot<const R: usize, const C1: usize, const C2: usize>(
    x: &SMatrix<f64, R, C1>,
    i: usize,
    y: &SMatrix<f64, R, C2>,
    j: usize,
) -> f64 {
    let mut s = 0.0;
    for r in 0..R {
        s += x[(r, i)] * y[(r, j)];
    }
    s
}

/// The lower Cholesky factor L of a symmetric positive definite `m` (L Lᵀ = m; only the
/// lower triangle of `m` is read) into `l` (its upper triangle left as it was) and the
/// reciprocals of its diagonal into `inv`, by fixed-size loops; false when a pivot is not
/// positive and finite.
#[inline(always)]
fn cholesky_into<const D: usize>(
    m: &SMatrix<f64, D, D>,
    l: &mut SMatrix<f64, D, D>,
    inv: &mut SVector<f64, D>,
) -> bool {
    for j in 0..D {
        let mut d = m[(j, j)];
        for c in 0..j {
            d -= l[(j, c)] * l[(j, c)];
        }
        if !(d > 0.0 && d < f64::INFINITY) {
            return false;
        }
        let ljj = d.sqrt();
        let r = 1.0 / ljj;
        l[(j, j)] = ljj;
        inv[j] = r;
        for i in j + 1..D {
            let mut v = m[(i, j)];
            for c in 0..j {
                v -= l[(i, c)] * l[(j, c)];
            }
            l[(i, j)] = v * r;
        }
    }
    true
}

/// `m` = L D Lᵀ for a symmetric positive definite `m` (only its lower triangle is read):
/// the unit lower triangular L into `l`'s strict lower triangle (the rest left as it was)
/// and D's reciprocals into `d_inv`, by fixed-size loops; false when a pivot is not
/// positive and finite.
#[inline(always)]
fn ldl_into<const D: usize>(
    m: &SMatrix<f64, D, D>,
    l: &mut SMatrix<f64, D, D>,
    d_inv: &mut SVector<f64, D>,
) -> bool {
    // u[(i, c)] = L_ic d_c, the column before its scaling, kept for the updates:
    // m_ij − Σ_{c<j} L_ic d_c L_jc = m_ij − Σ_{c<j} L_ic u[(j, c)].
    let mut u = SMatrix::<f64, D, D>::zeros();
    for j in 0..D {
        let mut d = m[(j, j)];
        for c in 0..j {
            d -= l[(j, c)] * u[(j, c)];
        }
        if !(d > 0.0 && d < f64::INFINITY) {
            return false;
        }
        let r = 1.0 / d;
        d_inv[j] = r;
        for i in j + 1..D {
            let mut v = m[(i, j)];
            for c in 0..j {
                v -= l[(i, c)] * u[(j, c)];
            }
            u[(i, j)] = v;
            l[(i, j)] = v * r;
        }
    }
    true
}

/// (L D Lᵀ)⁻¹ = L⁻ᵀ D⁻¹ L⁻¹ from the unit lower triangular L (its strict lower triangle
/// read) and D's reciprocals, into `x` (symmetric).
#[inline(always)]
fn ldl_inverse_into<const D: usize>(
    l: &SMatrix<f64, D, D>,
    d_inv: &SVector<f64, D>,
    x: &mut SMatrix<f64, D, D>,
) {
    // W = L⁻¹ (unit lower triangular): W_ij = −Σ_{c=j}^{i−1} L_ic W_cj.
    let mut w = SMatrix::<f64, D, D>::identity();
    for j in 0..D {
        for i in j + 1..D {
            let mut v = 0.0;
            for c in j..i {
                v -= l[(i, c)] * w[(c, j)];
            }
            w[(i, j)] = v;
        }
    }
    // X_ij = Σ_c W_ci d_c⁻¹ W_cj (c ≥ max(i, j)), the lower triangle mirrored.
    for j in 0..D {
        for i in j..D {
            let mut v = 0.0;
            for c in i..D {
                v += w[(c, i)] * d_inv[c] * w[(c, j)];
            }
            x[(i, j)] = v;
            x[(j, i)] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random matrix.
    fn m<const R: usize, const C: usize>(seed: u64) -> SMatrix<f64, R, C> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        SMatrix::from_fn(|_, _| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
    }

    /// The classic recursion: P_k = Q + AᵀPA − H_xu H_uu⁻¹ H_ux, K = −H_uu⁻¹H_ux.
    fn classic(
        p: &SMatrix<f64, 5, 5>,
        a: &SMatrix<f64, 5, 5>,
        b: &SMatrix<f64, 5, 3>,
        c: &StageCost<'_, 5, 3>,
    ) -> (SMatrix<f64, 3, 5>, SMatrix<f64, 5, 5>, SMatrix<f64, 3, 3>) {
        let mut huu = SMatrix::from_diagonal(&c.r) + b.transpose() * p * b;
        let mut hux = b.transpose() * p * a;
        let mut hxx = SMatrix::from_diagonal(&c.q.expect("stage k > 0")) + a.transpose() * p * a;
        if let Some(h) = c.h {
            huu += h.uu;
            hux += h.ux;
            hxx += h.xx;
        }
        let inv = huu.try_inverse().expect("invertible");
        let k = -(inv * hux);
        (k, hxx + hux.transpose() * k, huu)
    }

    /// One stage of (A, B), with their transposes.
    fn run(
        next: &mut CostToGo<5>,
        a: &SMatrix<f64, 5, 5>,
        b: &SMatrix<f64, 5, 3>,
        cost: &StageCost<'_, 5, 3>,
        square_root: bool,
        gain: &mut Gain<5, 3>,
    ) -> bool {
        let (at, bt) = (a.transpose(), b.transpose());
        let dynamics = Dynamics {
            a,
            b,
            at: &at,
            bt: &bt,
        };
        stage(next, &dynamics, cost, square_root, gain)
    }

    fn check(
        p: SMatrix<f64, 5, 5>,
        h: Option<&WeightedHessian<5, 3>>,
        explicit: bool,
        square_root: bool,
    ) {
        let (a, b) = (m::<5, 5>(3), m::<5, 3>(4));
        let cost = StageCost {
            r: SVector::from_fn(|i, _| 0.5 + i as f64),
            q: Some(SVector::from_fn(|i, _| 0.1 * i as f64)),
            h,
        };
        let next = if explicit {
            CostToGo::Explicit(p)
        } else {
            CostToGo::of(&p, true)
        };
        assert_eq!(matches!(next, CostToGo::Explicit(_)), explicit);
        let (mut next, mut gain) = (next, Gain::zero());
        assert!(
            run(&mut next, &a, &b, &cost, square_root, &mut gain),
            "H_uu positive definite"
        );
        assert!(square_root || matches!(next, CostToGo::Explicit(_)));
        let (fk, huu_inv) = (gain.k, gain.huu_inv);
        assert_eq!(gain.kt, fk.transpose());
        let (k, p_ref, huu) = classic(&p, &a, &b, &cost);
        let scale = 1.0 + p_ref.amax();
        assert!((fk - k).amax() < 1e-11 * (1.0 + k.amax()), "K {fk} vs {k}");
        // H_uu⁻¹ H_uu = I, and H_uu⁻¹ symmetric.
        assert_eq!(huu_inv, huu_inv.transpose());
        let id = huu_inv * huu;
        assert!(
            (id - SMatrix::<f64, 3, 3>::identity()).amax() < 1e-11,
            "{id}"
        );
        let p_k = match next {
            CostToGo::Factor(l) => l * l.transpose(),
            CostToGo::Explicit(p) => p,
        };
        assert!((p_k - p_ref).amax() < 1e-11 * scale, "P_k {p_k} vs {p_ref}");
    }

    #[test]
    fn the_square_root_stage_is_the_classic_recursion() {
        let g = m::<5, 5>(1);
        let pd = g * g.transpose() + SMatrix::<f64, 5, 5>::identity() * 0.3;
        for square_root in [true, false] {
            check(pd, None, false, square_root);
            check(pd, None, true, square_root);
        }
        // A Lagrangian Hessian that leaves P_k indefinite: passed on explicitly.
        let hx = m::<5, 5>(7);
        let h = WeightedHessian {
            xx: (hx + hx.transpose()) * -20.0,
            ux: m::<3, 5>(8) * 0.1,
            uu: SMatrix::identity() * 0.2,
        };
        let mut p_ind = CostToGo::of(&pd, true);
        let ok = run(
            &mut p_ind,
            &m::<5, 5>(3),
            &m::<5, 3>(4),
            &StageCost {
                r: SVector::from_fn(|i, _| 0.5 + i as f64),
                q: Some(SVector::from_fn(|i, _| 0.1 * i as f64)),
                h: Some(&h),
            },
            true,
            &mut Gain::zero(),
        );
        assert!(ok, "H_uu positive definite");
        assert!(matches!(p_ind, CostToGo::Explicit(_)), "P_k indefinite");
        check(pd, Some(&h), false, true);
        check(pd, Some(&h), false, false);
        // And an indefinite P_{k+1} in.
        check(
            pd - SMatrix::<f64, 5, 5>::identity() * 0.5,
            None,
            true,
            false,
        );
    }

    /// The Schur complement's update subtracts term by term, as a loop over c would.
    #[test]
    fn sub_outer_subtracts_in_the_order_of_the_columns() {
        let (x, y, z) = (m::<5, 5>(1), m::<5, 3>(2), m::<5, 3>(5));
        let d = sub_outer(&x, &y, &z);
        for j in 0..5 {
            for i in 0..5 {
                let mut s = x[(i, j)];
                for c in 0..3 {
                    s -= y[(i, c)] * z[(j, c)];
                }
                assert_eq!(d[(i, j)].to_bits(), s.to_bits(), "({i}, {j})");
            }
        }
    }

    /// L D Lᵀ rebuilds the matrix, and the inverse from the factors is the inverse, for
    /// a well and a badly conditioned matrix (box rows near a solution add λ/s ~ 1/μ to
    /// the diagonal).
    #[test]
    fn the_ldl_factors_and_inverse_rebuild_the_matrix() {
        let g = m::<4, 4>(11);
        for big in [1.0, 1e8] {
            let mut h = g * g.transpose() + SMatrix::<f64, 4, 4>::identity() * 0.1;
            h[(2, 2)] += big;
            let (mut l, mut d_inv) = (SMatrix::<f64, 4, 4>::identity(), SVector::zeros());
            assert!(ldl_into(&h, &mut l, &mut d_inv));
            let dd = SMatrix::from_diagonal(&d_inv.map(|v| 1.0 / v));
            let back = l * dd * l.transpose();
            assert!((back - h).amax() < 1e-12 * h.amax(), "{back} vs {h}");
            let mut inv = SMatrix::zeros();
            ldl_inverse_into(&l, &d_inv, &mut inv);
            let id = inv * h;
            assert!(
                (id - SMatrix::<f64, 4, 4>::identity()).amax() < 1e-9,
                "big {big}: {id}"
            );
        }
        // Not positive definite: refused.
        let mut h = g * g.transpose();
        h[(3, 3)] = -1.0;
        let (mut l, mut d_inv) = (SMatrix::<f64, 4, 4>::identity(), SVector::zeros());
        assert!(!ldl_into(&h, &mut l, &mut d_inv));
    }

    #[test]
    fn an_indefinite_input_block_is_refused() {
        let l = SMatrix::<f64, 5, 5>::identity();
        let cost: StageCost<'_, 5, 3> = StageCost {
            r: SVector::from_element(-10.0),
            q: Some(SVector::zeros()),
            h: None,
        };
        for (mut next, square_root) in [(CostToGo::Factor(l), true), (CostToGo::Explicit(l), false)]
        {
            let ok = run(
                &mut next,
                &m::<5, 5>(3),
                &m::<5, 3>(4),
                &cost,
                square_root,
                &mut Gain::zero(),
            );
            assert!(!ok);
        }
    }
}
