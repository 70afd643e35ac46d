//! Tube feedback K and terminal weight P (Eq. 12, 30, 33) by the discrete algebraic
//! Riccati equation, with the uncontrollable directions handled explicitly.
//!
//! Models like the paper's arm carry the endpoint p = FK(θ) as extra states, so (A, B) is
//! not stabilisable in every direction: the kinematic-consistency defect p − FK(θ) moves
//! only with the disturbance, whatever the input. Such directions cannot be weighed in a
//! Riccati equation (their cost would grow without bound), so:
//!
//! 1. the controllable subspace 𝒞 = range[B, AB, …, A^{n−1}B] is computed (its orthogonal
//!    projector Π from the eigen-decomposition of the controllability Gramian-like
//!    matrix C Cᵀ, rank by a relative tolerance);
//! 2. the Riccati recursion runs on 𝒞 with Q projected, Q_𝒞 = Π Q Π, and P kept in 𝒞;
//!    K = −(R + BᵀPB)⁻¹BᵀPA acts on the controllable components only;
//! 3. [`Lqr`] reports the dimension of 𝒞, the spectral radius of A + BK on 𝒞 (the
//!    stability of Theorem 1 (i)), and the largest |eigenvalue| of A on 𝒞⊥ (what the
//!    tube must absorb without feedback).
//!
//! This is design-time code (set-up, not the control loop): the one eigen-decomposition
//! and the norms of [`power_sum`] go through dynamic matrices.

use nalgebra::{SMatrix, SVector};

/// Settings of the Riccati iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LqrSettings {
    /// Relative eigenvalue tolerance that decides the rank of 𝒞.
    pub rank_tol: f64,
    /// Relative change of P at which the iteration stops.
    pub tol: f64,
    /// Largest number of Riccati steps.
    pub max_iterations: usize,
}

impl Default for LqrSettings {
    fn default() -> Self {
        LqrSettings {
            rank_tol: 1e-9,
            tol: 1e-12,
            max_iterations: 100_000,
        }
    }
}

/// Result of the tube-feedback design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lqr<const NX: usize, const NU: usize> {
    /// Feedback gain, u = K x.
    pub k: SMatrix<f64, NU, NX>,
    /// Riccati solution on 𝒞 (the terminal weight of Eq. 12).
    pub p: SMatrix<f64, NX, NX>,
    /// Orthogonal projector onto the controllable subspace 𝒞.
    pub controllable: SMatrix<f64, NX, NX>,
    /// dim 𝒞.
    pub rank: usize,
    /// Spectral radius of A + BK restricted to 𝒞 (< 1: Theorem 1 (i) holds there).
    pub closed_loop_radius: f64,
    /// Largest |eigenvalue| of the compression of A to 𝒞⊥ (1 for the arm's consistency
    /// directions), 0 when 𝒞 is everything.
    pub uncontrollable_radius: f64,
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

/// Designs K and P for x⁺ = A x + B u with stage cost xᵀQx + uᵀRu (R ≻ 0).
pub fn lqr<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
    settings: &LqrSettings,
) -> Lqr<NX, NU> {
    // Controllable subspace: range of C Cᵀ = Σ AⁱB Bᵀ(Aⁱ)ᵀ.
    let mut gram = SMatrix::<f64, NX, NX>::zeros();
    let mut aib = *b;
    for _ in 0..NX {
        gram += aib * aib.transpose();
        aib = a * aib;
    }
    // (Design time, not the control loop: nalgebra's generic-size decompositions need
    // typenum bounds, so this one eigen-decomposition goes through a dynamic matrix.)
    let eig = nalgebra::DMatrix::from_fn(NX, NX, |i, j| gram[(i, j)]).symmetric_eigen();
    let top = eig.eigenvalues.amax();
    let mut proj = SMatrix::<f64, NX, NX>::zeros();
    let mut rank = 0;
    for i in 0..NX {
        if eig.eigenvalues[i] > settings.rank_tol * top {
            let v = SVector::<f64, NX>::from_fn(|r, _| eig.eigenvectors[(r, i)]);
            proj += v * v.transpose();
            rank += 1;
        }
    }
    let qc = proj * q * proj;
    let mut p = qc;
    let mut k = SMatrix::<f64, NU, NX>::zeros();
    let (mut iterations, mut converged) = (0, false);
    for it in 1..=settings.max_iterations {
        let s = r + b.transpose() * p * b;
        let Some(s_inv) = s.try_inverse() else { break };
        k = -(s_inv * b.transpose() * p * a);
        let next = qc + a.transpose() * p * a + a.transpose() * p * b * k;
        let next = proj * (0.5 * (next + next.transpose())) * proj;
        let change = (next - p).norm() / next.norm().max(1e-300);
        p = next;
        iterations = it;
        if change < settings.tol {
            converged = true;
            break;
        }
    }
    let s = r + b.transpose() * p * b;
    if let Some(s_inv) = s.try_inverse() {
        k = -(s_inv * b.transpose() * p * a) * proj;
    }
    let acl = a + b * k;
    let closed_loop_radius = spectral_radius(&(proj * acl * proj));
    let perp = SMatrix::<f64, NX, NX>::identity() - proj;
    let uncontrollable_radius = if rank == NX {
        0.0
    } else {
        spectral_radius(&(perp * a * perp))
    };
    Lqr {
        k,
        p,
        controllable: proj,
        rank,
        closed_loop_radius,
        uncontrollable_radius,
        iterations,
        converged,
    }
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
        let l = lqr(&a, &b, &q, &r, &LqrSettings::default());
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
        let l = lqr(&d.a, &d.b, &q, &r, &LqrSettings::default());
        assert_eq!(
            l.rank, 3,
            "controllable subspace = range(B): the joint motions"
        );
        assert!(
            (l.uncontrollable_radius - 1.0).abs() < 1e-9,
            "consistency directions are neutral: {}",
            l.uncontrollable_radius
        );
        assert!(l.converged);
        // The feedback sees only controllable components and the endpoint error moves
        // towards zero under it; self-motion of the redundant joints is not weighed, so
        // the radius on 𝒞 is at most 1 (exactly 1 along the self-motion direction).
        assert!((l.k * (SMatrix::identity() - l.controllable)).norm() < 1e-12);
        assert!(
            l.closed_loop_radius <= 1.0 + 1e-9,
            "{}",
            l.closed_loop_radius
        );
        let e = d.b * SVector::<f64, 3>::new(0.3, -0.2, 0.1); // a reachable error
        let mut err = e;
        for _ in 0..200 {
            err = (d.a + d.b * l.k) * err;
        }
        let pos = |v: &SVector<f64, 5>| v.fixed_rows::<2>(0).norm();
        assert!(
            pos(&err) < 1e-3 * pos(&e),
            "endpoint error {} -> {}",
            pos(&e),
            pos(&err)
        );
    }
}
