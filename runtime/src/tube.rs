//! Tube feedback K and terminal weight P (Eq. 12, 30, 33) by the discrete algebraic
//! Riccati equation, with the uncontrollable directions handled explicitly.
//!
//! Models like the paper's arm carry the endpoint p = FK(θ) as extra states, so (A, B) is
//! not stabilisable in every direction: the kinematic-consistency defect ξ = p − FK(θ)
//! moves only with the disturbance, whatever the input. Such directions cannot be weighed
//! in a Riccati equation (their cost would grow without bound), so:
//!
//! 1. the controllable subspace 𝒞 = range[B, AB, …, A^{n−1}B] is computed, and completed
//!    to the whole space by *coordinate axes*, the `complement_first` states (the endpoint
//!    states) tried first. For the arm the complement is spanned by the p axes, so the
//!    split x = x_𝒞 + x_𝒰 is exactly (joint motion with its endpoint motion) + ξ;
//! 2. the Riccati equation runs in coordinates z of 𝒞 (x_𝒞 = T z) with Q_z = TᵀQT plus an
//!    explicit [`LqrSettings::redundancy_weight`] on z: the arm has three joints for a planar
//!    endpoint, and the self-motion of the joints is invisible to Q; without this weight
//!    that direction would be neutral (|λ| = 1) and the tube could not bound the joints;
//! 3. K = K_z S, where S x = z reads the 𝒞-coordinates along the complement, so the
//!    feedback ignores ξ (nothing can correct it) and P = Sᵀ P_z S.
//!
//! [`Lqr`] reports dim 𝒞, the spectral radius of A + BK on 𝒞 (Theorem 1 (i) there) and
//! of A on the complement (what the tube absorbs without feedback).
//!
//! This is design-time code (set-up, not the control loop): rank decisions, inverses and
//! eigenvalues go through dynamic matrices.

use nalgebra::{DMatrix, SMatrix, SVector};

/// Settings of the Riccati iteration.
#[derive(Debug, Clone, PartialEq)]
pub struct LqrSettings {
    /// Relative singular-value tolerance that decides the rank of 𝒞.
    pub rank_tol: f64,
    /// Relative change of P at which the iteration stops.
    pub tol: f64,
    /// Largest number of Riccati steps.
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
    let mut p = qz.clone();
    let mut kz = DMatrix::<f64>::zeros(NU, rk);
    let (mut iterations, mut converged) = (0, false);
    for it in 1..=settings.max_iterations {
        let sm = &rd + bz.transpose() * &p * &bz;
        let Some(sinv) = sm.try_inverse() else { break };
        kz = -(sinv * bz.transpose() * &p * &az);
        let next = &qz + az.transpose() * &p * &az + az.transpose() * &p * &bz * &kz;
        let next = (&next + next.transpose()) * 0.5;
        let change = (&next - &p).norm() / next.norm().max(1e-300);
        p = next;
        iterations = it;
        if change < settings.tol {
            converged = true;
            break;
        }
    }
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
    for _ in 0..1_000_000 {
        let n = nalgebra::DMatrix::from_fn(N, N, |i, j| term[(i, j)])
            .singular_values()
            .max();
        sum += n;
        if n < tol {
            break;
        }
        term = phi * term;
    }
    sum
}

/// u-direction norms of K (one per input), for tightening input bounds by ‖Kᵢ‖·r.
pub fn row_norms<const NX: usize, const NU: usize>(k: &SMatrix<f64, NU, NX>) -> SVector<f64, NU> {
    SVector::from_fn(|j, _| k.row(j).norm())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linearise::discretise;
    use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};

    #[test]
    fn controllable_double_integrator_is_stabilised() {
        let dt = 0.1;
        let a = SMatrix::<f64, 2, 2>::new(1.0, dt, 0.0, 1.0);
        let b = SMatrix::<f64, 2, 1>::new(0.5 * dt * dt, dt);
        let q = SMatrix::<f64, 2, 2>::identity();
        let r = SMatrix::<f64, 1, 1>::new(0.1);
        let settings = LqrSettings {
            redundancy_weight: 0.0,
            ..LqrSettings::default()
        };
        let l = lqr(&a, &b, &q, &r, &settings);
        assert!(l.converged && l.rank == 2);
        assert!(l.closed_loop_radius < 1.0);
        // P solves the DARE: P = Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA.
        let s = r + b.transpose() * l.p * b;
        let res = q + a.transpose() * l.p * a
            - a.transpose() * l.p * b * s.try_inverse().expect("spd") * b.transpose() * l.p * a
            - l.p;
        assert!(
            res.norm() < 1e-9 * l.p.norm(),
            "DARE residual {}",
            res.norm()
        );
    }

    #[test]
    fn the_arm_has_two_uncontrollable_directions_handled_explicitly() {
        let x = SVector::<f64, 5>::from(arm::INITIAL_STATE);
        let u = SVector::<f64, 3>::zeros();
        let d = discretise::<Arm, 5, 3, 2>(&x, &u, arm::SAMPLE_PERIOD);
        let q = SMatrix::<f64, 5, 5>::from_diagonal(&SVector::from(
            arm::STATE_WEIGHTS.map(|w| w.unwrap_or(0.0)),
        ));
        let r = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::from(
            arm::INPUT_WEIGHTS.map(|w| w.unwrap_or(0.0)),
        ));
        let settings = LqrSettings {
            complement_first: vec![0, 1],
            ..LqrSettings::default()
        };
        let l = lqr(&d.a, &d.b, &q, &r, &settings);
        assert_eq!(
            l.rank, 3,
            "controllable subspace = range(B): the joint motions"
        );
        assert!(
            (l.uncontrollable_radius - 1.0).abs() < 1e-9,
            "the consistency defect is neutral: {}",
            l.uncontrollable_radius
        );
        assert!(l.converged);
        // With the redundancy weight the closed loop is strictly stable on 𝒞 …
        assert!(l.closed_loop_radius < 1.0, "{}", l.closed_loop_radius);
        // … and K ignores the consistency defect ξ = p − FK(θ): a pure endpoint offset.
        let xi = SVector::<f64, 5>::new(0.3, -0.2, 0.0, 0.0, 0.0);
        assert!(
            (l.k * xi).norm() < 1e-12,
            "K reacts to the uncorrectable defect: {}",
            l.k * xi
        );
        // A joint error (with its endpoint motion) decays under A + BK.
        let e0 = d.b * SVector::<f64, 3>::new(0.3, -0.2, 0.1);
        let mut e = e0;
        for _ in 0..200 {
            e = (d.a + d.b * l.k) * e;
        }
        assert!(
            e.norm() < 1e-2 * e0.norm(),
            "{} -> {} (radius {})",
            e0.norm(),
            e.norm(),
            l.closed_loop_radius
        );
        // Without the redundancy weight, self-motion is neutral: |λ| = 1 on 𝒞.
        let bare = lqr(
            &d.a,
            &d.b,
            &q,
            &r,
            &LqrSettings {
                redundancy_weight: 0.0,
                ..settings
            },
        );
        assert!(
            (bare.closed_loop_radius - 1.0).abs() < 1e-6,
            "{}",
            bare.closed_loop_radius
        );
    }
}
