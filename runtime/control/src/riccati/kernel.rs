//! One stage of the backward Riccati factorisation (Eq. 31–32's Newton system), in either
//! of HPIPM's two forms ([`super::Factorisation`]). In the square-root form the
//! cost-to-go's Hessian P_{k+1} arrives as its Cholesky factor L (P = L Lᵀ); one
//! triangular multiply M = Lᵀ[B A], the syrk MᵀM (lower
//! triangle) and the Cholesky factorisation of the (nu + nx) block, block by block (const
//! generics cannot name an (nu + nx)² matrix): L_uu, then L_xu by a triangular solve, then
//! L_xx of the Schur complement, formed and factored in one pass,
//!
//! ```text
//! [H_uu  H_ux]   [MᵤᵀMᵤ  MᵤᵀMₓ]   [R̃ + H̄_uu      H̄_ux]   [L_uu  0   ] [L_uu  0   ]ᵀ
//! [H_xu  H_xx] = [MₓᵀMᵤ  MₓᵀMₓ] + [H̄_xu      Q̃ + H̄_xx] = [L_xu  L_xx] [L_xu  L_xx]
//! ```
//!
//! leave the stage's gain K = −L_uu⁻ᵀL_xuᵀ, L_uu⁻¹ (for the feed-forward) and L_xx, the
//! Cholesky factor of P_k = H_xx − H_xu H_uu⁻¹ H_ux, for the stage before. R̃, Q̃ are the
//! cost's diagonals plus the boxes' GᵀW⁻²G, H̄ a stage's Lagrangian Hessian (OCP 1).
//!
//! In the classic form, and in the square-root form wherever P_k is not positive definite
//! (a Lagrangian Hessian can make it indefinite while H_uu stays positive definite, all the
//! recursion needs), the Schur complement is passed on explicitly and the stage before
//! forms its block as [B A]ᵀP[B A]: the same factorisation, two ways in. All sizes are const generics; every loop has fixed bounds.

#![allow(non_snake_case)]

use nalgebra::{ArrayStorage, SMatrix, SVector};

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
    #[inline]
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
/// transpose, and L_uu⁻¹ (H_uu = L_uu L_uuᵀ).
#[derive(Debug, Clone, Copy)]
pub(super) struct Gain<const NX: usize, const NU: usize> {
    pub(super) k: SMatrix<f64, NU, NX>,
    pub(super) kt: SMatrix<f64, NX, NU>,
    pub(super) huu_l_inv: SMatrix<f64, NU, NU>,
}

impl<const NX: usize, const NU: usize> Gain<NX, NU> {
    /// K = 0, L_uu⁻¹ = I.
    pub(super) fn zero() -> Self {
        Gain {
            k: SMatrix::zeros(),
            kt: SMatrix::zeros(),
            huu_l_inv: SMatrix::identity(),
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
/// cost, the stage's gain K = −H_uu⁻¹H_ux into `k` and L_uu⁻¹ into `huu_l_inv`, and (when
/// the cost has a Q̃, i.e. k > 0) P_k into `next`, as a Cholesky factor with `square_root`. False
/// when H_uu is not positive definite (or not finite).
#[inline]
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
    match next {
        CostToGo::Factor(l) => {
            // M = Lᵀ[B A]: Lᵀ is upper triangular, (LᵀX)_ij = Σ_{r ≥ i} L_ri X_rj.
            let mut mu = SMatrix::<f64, NX, NU>::zeros();
            let mut mx = SMatrix::<f64, NX, NX>::zeros();
            for i in 0..NX {
                for j in 0..NU {
                    let mut s = 0.0;
                    for r in i..NX {
                        s += l[(r, i)] * b[(r, j)];
                    }
                    mu[(i, j)] = s;
                }
                for j in 0..NX {
                    let mut s = 0.0;
                    for r in i..NX {
                        s += l[(r, i)] * a[(r, j)];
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
        }
        CostToGo::Explicit(p) => {
            // [B A]ᵀ P [B A] as Bᵀ(PB), Aᵀ(PB), Aᵀ(PA), whole blocks (the lower triangles
            // are read: the whole columns vectorise, their lower parts do not).
            let pb = *p * b;
            huu = bt * pb;
            hxu = at * pb;
            if want_p {
                hxx = at * (*p * a);
            }
        }
    }
    for i in 0..NU {
        huu[(i, i)] += cost.r[i];
    }
    if let Some(h) = cost.h {
        huu += h.uu;
        hxu += h.ux.transpose();
    }
    // L_uu, with the reciprocals of its diagonal.
    let mut luu = SMatrix::<f64, NU, NU>::zeros();
    let mut inv = SVector::<f64, NU>::zeros();
    if !cholesky_into(&huu, &mut luu, &mut inv) {
        return false;
    }
    // L_xu = H_xu L_uu⁻ᵀ: row i solves L_uu yᵀ = H_xu[i, :]ᵀ (forward substitution),
    // column by column: L_xu[:, j] = (H_xu[:, j] − Σ_{c<j} L_xu[:, c] L_uu[j, c]) / L_uu[j, j].
    let mut lxu = hxu.data.0;
    for j in 0..NU {
        let (done, rest) = lxu.split_at_mut(j);
        let col = &mut rest[0];
        for (c, dc) in done.iter().enumerate() {
            let f = luu[(j, c)];
            for (v, &w) in col.iter_mut().zip(dc) {
                *v -= f * w;
            }
        }
        for v in col.iter_mut() {
            *v *= inv[j];
        }
    }
    // Kᵀ = −L_xu L_uu⁻¹: row c solves L_uuᵀ y = −L_xu[c, :]ᵀ (back substitution), column
    // by column from the last: Kᵀ[:, j] = (−L_xu[:, j] − Σ_{r>j} Kᵀ[:, r] L_uu[r, j]) / L_uu[j, j].
    let mut kt = [[0.0; NX]; NU];
    for j in (0..NU).rev() {
        let (head, done) = kt.split_at_mut(j + 1);
        let col = &mut head[j];
        for (v, &w) in col.iter_mut().zip(&lxu[j]) {
            *v = -w;
        }
        for (r, dr) in done.iter().enumerate() {
            let f = luu[(j + 1 + r, j)];
            for (v, &w) in col.iter_mut().zip(dr) {
                *v -= f * w;
            }
        }
        for v in col.iter_mut() {
            *v *= inv[j];
        }
    }
    gain.kt = SMatrix::from_array_storage(ArrayStorage(kt));
    gain.k = gain.kt.transpose();
    lower_inverse_into(&luu, &inv, &mut gain.huu_l_inv);
    let lxu = SMatrix::<f64, NX, NU>::from_array_storage(ArrayStorage(lxu));
    let Some(q) = cost.q else {
        return true;
    };
    // P_k = Q̃ + H̄_xx + MₓᵀMₓ − L_xu L_xuᵀ (lower triangle), then its Cholesky factor.
    for i in 0..NX {
        hxx[(i, i)] += q[i];
    }
    if let Some(h) = cost.h {
        hxx += h.xx;
    }
    next.set(&sub_outer(&hxx, &lxu), square_root);
    true
}

/// X − Y·Yᵀ (X: R × R, Y: R × C), the whole square (the lower triangle is what the
/// recursion reads; a whole column vectorises, a part of one does not), each entry
/// X_ij − Σ_c Y_ic Y_jc subtracted term by term in the order of c.
#[inline(always)]
fn sub_outer<const R: usize, const C: usize>(
    x: &SMatrix<f64, R, R>,
    y: &SMatrix<f64, R, C>,
) -> SMatrix<f64, R, R> {
    let mut out = x.data.0;
    for (j, oj) in out.iter_mut().enumerate() {
        for yc in &y.data.0 {
            let c = yc[j];
            for (o, &yi) in oj.iter_mut().zip(yc) {
                *o -= yi * c;
            }
        }
    }
    SMatrix::from_array_storage(ArrayStorage(out))
}

/// Σ_r x_ri y_rj: the (i, j) entry of XᵀY.
#[inline]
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
#[inline]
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

/// L⁻¹ of a lower triangular L whose diagonal's reciprocals are `inv` (itself lower
/// triangular), into `x`.
#[inline]
fn lower_inverse_into<const D: usize>(
    l: &SMatrix<f64, D, D>,
    inv: &SVector<f64, D>,
    x: &mut SMatrix<f64, D, D>,
) {
    *x = SMatrix::zeros();
    for j in 0..D {
        x[(j, j)] = inv[j];
        for i in j + 1..D {
            let mut v = 0.0;
            for c in j..i {
                v -= l[(i, c)] * x[(c, j)];
            }
            x[(i, j)] = v * inv[i];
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
        let (fk, l_inv) = (gain.k, gain.huu_l_inv);
        assert_eq!(gain.kt, fk.transpose());
        let (k, p_ref, huu) = classic(&p, &a, &b, &cost);
        let scale = 1.0 + p_ref.amax();
        assert!((fk - k).amax() < 1e-11 * (1.0 + k.amax()), "K {fk} vs {k}");
        // L_uu⁻¹ H_uu L_uu⁻ᵀ = I.
        let id = l_inv * huu * l_inv.transpose();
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
        let (x, y) = (m::<5, 5>(1), m::<5, 3>(2));
        let d = sub_outer(&x, &y);
        for j in 0..5 {
            for i in 0..5 {
                let mut s = x[(i, j)];
                for c in 0..3 {
                    s -= y[(i, c)] * y[(j, c)];
                }
                assert_eq!(d[(i, j)].to_bits(), s.to_bits(), "({i}, {j})");
            }
        }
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
