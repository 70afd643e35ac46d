//! The LQR of a linearisation (Theorem 1 (i)): the Riccati iteration on the controllable
//! subspace 𝒞, its rank decision, spectral radii and the norms the tube is computed with.

use super::*;

/// Settings of the Riccati iteration.
#[derive(Debug, Clone, PartialEq)]
pub struct LqrSettings {
    /// Relative singular-value tolerance that decides the rank of 𝒞.
    pub rank_tol: f64,
    /// Relative change of P at which the doubling iteration stops.
    pub tol: f64,
    /// Largest number of doubling steps (at most 200 are taken).
    pub max_iterations: usize,
    /// Weight added to every 𝒞-coordinate, relative to the largest entry of Q (see the
    /// module docs: it makes redundant self-motion asymptotically stable).
    pub redundancy_weight: f64,
    /// States whose axes complete 𝒞 first (the endpoint states).
    pub complement_first: Vec<usize>,
}

impl Default for LqrSettings {
    fn default() -> Self {
        LqrSettings {
            rank_tol: 1e-9,
            tol: 1e-12,
            max_iterations: 100_000,
            redundancy_weight: 1e-2,
            complement_first: Vec::new(),
        }
    }
}

/// Result of the tube-feedback design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lqr<const NX: usize, const NU: usize> {
    /// Feedback gain, u = K x.
    pub k: SMatrix<f64, NU, NX>,
    /// Riccati solution (the terminal weight of Eq. 12), zero on the complement.
    pub p: SMatrix<f64, NX, NX>,
    /// Projector onto 𝒞 along the coordinate complement.
    pub controllable: SMatrix<f64, NX, NX>,
    /// dim 𝒞.
    pub rank: usize,
    /// Spectral radius of A + BK restricted to 𝒞 (< 1: Theorem 1 (i) holds there).
    pub closed_loop_radius: f64,
    /// Spectral radius of A on the complement (1 for the arm's consistency defect), 0 when
    /// 𝒞 is everything.
    pub uncontrollable_radius: f64,
    /// T: the first `rank` columns span 𝒞 (x_𝒞 = T z); the rest are zero.
    pub basis: SMatrix<f64, NX, NX>,
    /// S: the first `rank` rows read z = S x along the complement; the rest are zero.
    pub coords: SMatrix<f64, NX, NX>,
    /// Riccati iterations used.
    pub iterations: usize,
    /// Whether the iteration met its tolerance.
    pub converged: bool,
}

/// Spectral radius max |λᵢ| (eigenvalues by the real Schur form).
pub fn spectral_radius<const N: usize>(m: &SMatrix<f64, N, N>) -> f64 {
    if !m.iter().all(|v| v.is_finite()) {
        return f64::INFINITY;
    }
    nalgebra::DMatrix::from_fn(N, N, |i, j| m[(i, j)])
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

fn rank(m: &DMatrix<f64>, tol: f64) -> usize {
    let sv = m.clone().singular_values();
    let top = sv.max();
    sv.iter().filter(|&&s| s > tol * top.max(1e-300)).count()
}

/// Designs K and P for x⁺ = A x + B u with stage cost xᵀQx + uᵀRu (R ≻ 0).
pub fn lqr<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
    settings: &LqrSettings,
) -> Lqr<NX, NU> {
    // Orthonormal basis of 𝒞 from the SVD of the controllability matrix.
    let mut ctrb = DMatrix::<f64>::zeros(NX, NX * NU);
    let mut aib = *b;
    for i in 0..NX {
        for c in 0..NU {
            for row in 0..NX {
                ctrb[(row, i * NU + c)] = aib[(row, c)];
            }
        }
        aib = a * aib;
    }
    let svd = ctrb.clone().svd(true, false);
    let top = svd.singular_values.max();
    let rk = svd
        .singular_values
        .iter()
        .filter(|&&s| s > settings.rank_tol * top.max(1e-300))
        .count();
    let mut basis = DMatrix::<f64>::zeros(NX, NX);
    if let Some(uu) = &svd.u {
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
        for (c, &i) in order.iter().take(rk).enumerate() {
            basis.set_column(c, &uu.column(i));
        }
    }
    // Complete with coordinate axes, the preferred ones first.
    let mut axes: Vec<usize> = settings
        .complement_first
        .iter()
        .copied()
        .filter(|&i| i < NX)
        .collect();
    axes.extend((0..NX).filter(|i| !settings.complement_first.contains(i)));
    let mut cols = rk;
    for &i in &axes {
        if cols == NX {
            break;
        }
        basis[(i, cols)] = 1.0;
        if rank(&basis.columns(0, cols + 1).into_owned(), settings.rank_tol) == cols + 1 {
            cols += 1;
        } else {
            basis[(i, cols)] = 0.0;
        }
    }
    let inv = basis
        .clone()
        .try_inverse()
        .unwrap_or_else(|| DMatrix::identity(NX, NX));
    // x_𝒞 = T z with T the first rk columns; z = S x with S the first rk rows of the inverse.
    let t = basis.columns(0, rk).into_owned();
    let s_rows = inv.rows(0, rk).into_owned();
    let ad = DMatrix::from_fn(NX, NX, |i, j| a[(i, j)]);
    let bd = DMatrix::from_fn(NX, NU, |i, j| b[(i, j)]);
    let qd = DMatrix::from_fn(NX, NX, |i, j| q[(i, j)]);
    let rd = DMatrix::from_fn(NU, NU, |i, j| r[(i, j)]);
    let az = &s_rows * &ad * &t;
    let bz = &s_rows * &bd;
    let qmax = q.amax().max(1e-300);
    let qz =
        t.transpose() * &qd * &t + DMatrix::identity(rk, rk) * (settings.redundancy_weight * qmax);
    // Structure-preserving doubling (Chu, Fan & Lin 2005): H_k → P quadratically, so the
    // slow modes of a timid K (|λ| ≈ 0.9999) take ~20 steps, not ~10⁵ Riccati sweeps.
    let (mut iterations, mut converged) = (0, false);
    let mut p = qz.clone();
    if let Some(rinv) = rd.clone().try_inverse() {
        let eye = DMatrix::<f64>::identity(rk, rk);
        let (mut ak, mut gk, mut hk) = (az.clone(), &bz * rinv * bz.transpose(), qz.clone());
        for it in 1..=settings.max_iterations.min(200) {
            let Some(winv) = (&eye + &gk * &hk).try_inverse() else {
                break;
            };
            let a_next = &ak * &winv * &ak;
            let g_next = &gk + &ak * &winv * &gk * ak.transpose();
            let h_next = &hk + ak.transpose() * &hk * &winv * &ak;
            let h_next = (&h_next + h_next.transpose()) * 0.5;
            let change = (&h_next - &hk).norm() / h_next.norm().max(1e-300);
            (ak, gk, hk) = (a_next, (&g_next + g_next.transpose()) * 0.5, h_next);
            iterations = it;
            if !change.is_finite() {
                break;
            }
            if change < settings.tol {
                converged = true;
                break;
            }
        }
        p = hk;
    }
    let kz = match (&rd + bz.transpose() * &p * &bz).try_inverse() {
        Some(sinv) => -(sinv * bz.transpose() * &p * &az),
        None => {
            converged = false;
            DMatrix::<f64>::zeros(NU, rk)
        }
    };
    let kfull = &kz * &s_rows;
    let pfull = s_rows.transpose() * &p * &s_rows;
    let proj = &t * &s_rows;
    let k = SMatrix::<f64, NU, NX>::from_fn(|i, j| kfull[(i, j)]);
    let controllable = SMatrix::<f64, NX, NX>::from_fn(|i, j| proj[(i, j)]);
    let acl_z = &az + &bz * &kz;
    let closed_loop_radius = if rk == 0 {
        0.0
    } else {
        acl_z
            .complex_eigenvalues()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max)
    };
    let uncontrollable_radius = if rk == NX {
        0.0
    } else {
        let tu = basis.columns(rk, NX - rk).into_owned();
        let su = inv.rows(rk, NX - rk).into_owned();
        (su * &ad * tu)
            .complex_eigenvalues()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max)
    };
    Lqr {
        k,
        p: SMatrix::from_fn(|i, j| pfull[(i, j)]),
        controllable,
        rank: rk,
        basis: SMatrix::from_fn(|i, j| if j < rk { t[(i, j)] } else { 0.0 }),
        coords: SMatrix::from_fn(|i, j| if i < rk { s_rows[(i, j)] } else { 0.0 }),
        closed_loop_radius,
        uncontrollable_radius,
        iterations,
        converged,
    }
}

/// Spectral norm ‖M‖₂ (design time).
pub fn norm2<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> f64 {
    DMatrix::from_fn(R, C, |i, j| m[(i, j)])
        .singular_values()
        .max()
}

/// γ = Σ_{i≥0} ‖Φⁱ‖₂ for a Schur-stable Φ (the disturbance-invariant radius factor of
/// Eq. 35), summed until the terms fall below `tol` (infinite when Φ is not stable).
pub fn power_sum<const N: usize>(phi: &SMatrix<f64, N, N>, tol: f64) -> f64 {
    if spectral_radius(phi) >= 1.0 {
        return f64::INFINITY;
    }
    let mut term = SMatrix::<f64, N, N>::identity();
    let mut sum = 0.0;
    // ‖Φⁱ‖₂ by power iteration on (Φⁱ)ᵀΦⁱ, warm-started from the previous term's top right
    // singular vector (consecutive powers share it closely), to 1e-13 relative.
    let mut v = SVector::<f64, N>::repeat(1.0 / (N as f64).sqrt());
    for _ in 0..10_000_000 {
        let g = term.transpose() * term;
        let mut lambda = 0.0f64;
        for _ in 0..200 {
            let w = g * v;
            let nw = w.norm();
            if nw == 0.0 {
                lambda = 0.0;
                break;
            }
            v = w / nw;
            let change = (nw - lambda).abs();
            lambda = nw;
            if change <= 1e-13 * nw {
                break;
            }
        }
        let n = lambda.sqrt();
        sum += n;
        if n < tol {
            break;
        }
        term = phi * term;
    }
    sum
}
