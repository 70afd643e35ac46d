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

use crate::model::DynamicsModel;
use nalgebra::{DMatrix, SMatrix, SVector};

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

/// What a tube is designed for: the computation budget, horizon, sample period and
/// disturbance bound of one controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TubeSpec {
    /// Samples per plan (m).
    pub m: usize,
    /// Horizon N.
    pub n: usize,
    /// Sample period δ \[s\].
    pub dt: f64,
    /// Disturbance bound η₁ (‖e(t)‖ ≤ η₁).
    pub eta: f64,
    /// OCP 2 starts in the cone ‖x₀ − x̂‖ ≤ r_m (true) or at x̂ (false).
    pub initial_cone: bool,
}

/// R scales tried, in order, by [`design`]: the first K whose tube fits is kept.
pub const R_SCALES: [f64; 11] = [1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1e3, 3e3, 1e4, 3e4, 1e5];
/// A tube fits when it tightens no input bound by more than this fraction of its half-range …
pub const FIT_INPUT_FRACTION: f64 = 0.5;
/// … and no bounded non-endpoint state by more than this fraction.
pub const FIT_STATE_FRACTION: f64 = 0.25;

/// Per-sample disturbance bound and step Lipschitz constant (Lemma 3 in discrete time).
///
/// Under u = sat(v + K(x − x*)) held over a sample (ZOH), the gap Δ between the real and the
/// nominal state obeys Δ̇ ≤ l1 Δ + l2 ‖K‖ Δ(t_k) + η₁ inside the sample, so by Gronwall
/// Δ(t_{k+1}) ≤ L Δ(t_k) + w̄ with L = e^{l1 δ}(1 + δ l2 ‖K‖₂) and w̄ = η₁ δ e^{l1 δ}
/// (sat is 1-Lipschitz; e^{l1 δ} ≥ 1 + δ l1, which is not an upper bound).
/// Returns (w̄, L).
pub fn step_constants(l1: f64, l2: f64, k_norm: f64, dt: f64, eta: f64) -> (f64, f64) {
    let open = (l1 * dt).exp();
    (eta * dt * open, open * (1.0 + dt * l2 * k_norm))
}

/// Where a tube's step constants come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TubeKind {
    /// The certified box-wide l1, l2 and η_R: the radius is sound everywhere in the box
    /// (Lemma 2–3) and the guarantee can hold.
    Certified,
    /// The linearisation at the design point: ‖∂f/∂x‖ and ‖∂f/∂u‖ there and the Lemma 2
    /// remainder neglected (c_R = 0). Kept only when no certified tube fits: a margin
    /// against the declared disturbance, never a guarantee.
    FirstOrder,
}

impl TubeKind {
    /// `"certified"` or `"first-order"` (as in `summary.json` and `smpc check`).
    pub fn as_str(self) -> &'static str {
        match self {
            TubeKind::Certified => "certified",
            TubeKind::FirstOrder => "first-order",
        }
    }
}

/// The constants one sample of the error recursion is bounded with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepBounds {
    /// Which kind of tube these constants make.
    pub kind: TubeKind,
    /// Lipschitz constant of f in x.
    pub l1: f64,
    /// Lipschitz constant of f in u.
    pub l2: f64,
    /// Bound of the second derivative of f (0 for a first-order tube).
    pub eta_r: f64,
    /// w̄ / η₁: how far a disturbance of norm 1 moves the state over one sample.
    pub disturbance_gain: f64,
}

/// Sub-intervals of [`StepBounds::first_order`]'s bound of ∫₀^δ ‖e^{As}‖ ds.
pub const DISTURBANCE_QUADRATURE: usize = 32;

impl StepBounds {
    /// The certified constants of `M` (codegen's interval bounds over the whole box):
    /// w̄ / η₁ = δ e^{l1 δ} ([`step_constants`]).
    pub fn certified<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        dt: f64,
    ) -> Self {
        let l1 = M::BOUNDS.l1.certified;
        StepBounds {
            kind: TubeKind::Certified,
            l1,
            l2: M::BOUNDS.l2.certified,
            eta_r: M::BOUNDS.eta_r.certified,
            disturbance_gain: dt * (l1 * dt).exp(),
        }
    }

    /// The linearisation of `M` at (x, u): l1 = ‖A‖₂, l2 = ‖B‖₂ with A = ∂f/∂x, B = ∂f/∂u
    /// there, η_R = 0, and w̄ / η₁ = ∫₀^δ ‖e^{As}‖ ds, bounded above by
    /// Σᵢ h ‖e^{A i h}‖ e^{‖A‖ h} over [`DISTURBANCE_QUADRATURE`] sub-intervals (a sound
    /// bound for the linearised error ė = A e + d, ‖d‖ ≤ η₁, whatever d does in the sample).
    pub fn first_order<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        dt: f64,
    ) -> Self {
        let a = M::jac_x(x, u);
        let l1 = norm2(&a);
        let h = dt / DISTURBANCE_QUADRATURE as f64;
        // Design time: the exponential through a dynamic matrix.
        let step = DMatrix::from_fn(NX, NX, |i, j| a[(i, j)] * h).exp();
        let mut power = DMatrix::<f64>::identity(NX, NX);
        let mut sum = 0.0;
        for _ in 0..DISTURBANCE_QUADRATURE {
            sum += power.clone().singular_values().max();
            power = &step * power;
        }
        StepBounds {
            kind: TubeKind::FirstOrder,
            l1,
            l2: norm2(&M::jac_u(x, u)),
            eta_r: 0.0,
            disturbance_gain: h * (l1 * h).exp() * sum,
        }
    }

    /// (w̄, L) for a feedback of norm `k_norm`: w̄ = η₁ · gain, L = e^{l1 δ}(1 + δ l2 ‖K‖)
    /// (the certified ones are [`step_constants`]'s).
    pub fn step(&self, k_norm: f64, dt: f64, eta: f64) -> (f64, f64) {
        (
            eta * self.disturbance_gain,
            (self.l1 * dt).exp() * (1.0 + dt * self.l2 * k_norm),
        )
    }

    /// c_R of [`remainder_constant`] (0 for a first-order tube).
    pub fn remainder(&self, dt: f64) -> f64 {
        if self.eta_r == 0.0 {
            0.0
        } else {
            remainder_constant(self.eta_r, self.l1, self.l2, dt)
        }
    }
}

/// The smallest r ≥ 0 with r = φ r + c r² + w̄ — the radius of a ball the closed-loop
/// recursion ([`closed_loop_step`], c = c_R (1 + ‖K‖)²) never leaves once inside (a
/// disturbance-invariant tube, the closed-loop form of Eq. 35). Infinite when none exists
/// (φ ≥ 1, or (1 − φ)² < 4 c w̄).
pub fn closed_loop_invariant(phi_norm: f64, c: f64, w_bar: f64) -> f64 {
    let gap = 1.0 - phi_norm;
    if gap.is_nan() || gap <= 0.0 || !c.is_finite() || !w_bar.is_finite() {
        return f64::INFINITY;
    }
    if c == 0.0 {
        return w_bar / gap;
    }
    let disc = gap * gap - 4.0 * c * w_bar;
    if disc < 0.0 {
        return f64::INFINITY;
    }
    // The smaller root, in the cancellation-free form 2w / (gap + √disc).
    2.0 * w_bar / (gap + disc.sqrt())
}

/// The closed-loop invariant of [`closed_loop_invariant`] in the P-norm ‖e‖_P = (eᵀPe)^½,
/// where the LQR's Φ contracts (ΦᵀPΦ = P − Q − KᵀRK ≺ P), as the 2-norm radius of the
/// largest ball inside it: with λ₋ ≤ λ(P) ≤ λ₊, ‖Φ e‖_P ≤ φ_P ‖e‖_P, ‖w‖_P ≤ √λ₊ w̄ and
/// ‖c ‖e‖²‖_P ≤ √λ₊ c ‖e‖_P² / λ₋, so s* = invariant(φ_P, c √λ₊ / λ₋, √λ₊ w̄) bounds the
/// P-norm and the ball of radius s* / √λ₊ lies inside it. `None` when P is not positive
/// definite (an uncontrollable direction, as the arm's consistency defect or a unicycle's
/// lateral slip at rest: no invariant ball exists around it).
pub fn invariant_in_p_norm<const N: usize>(
    phi: &SMatrix<f64, N, N>,
    p: &SMatrix<f64, N, N>,
    c: f64,
    w_bar: f64,
) -> Option<f64> {
    let pd = DMatrix::from_fn(N, N, |i, j| 0.5 * (p[(i, j)] + p[(j, i)]));
    let eig = pd.clone().symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    if lo.is_nan() || lo <= 1e-12 * hi.max(1e-300) {
        return None;
    }
    let l = pd.cholesky()?.l();
    let lt = l.transpose();
    let lt_inv = lt.clone().try_inverse()?;
    let phid = DMatrix::from_fn(N, N, |i, j| phi[(i, j)]);
    let phi_p = (&lt * phid * lt_inv).singular_values().max();
    let s = closed_loop_invariant(phi_p, c * hi.sqrt() / lo, hi.sqrt() * w_bar);
    Some(s / hi.sqrt())
}

/// r_m = w̄ Σ_{i<m} Lⁱ: the radius of the set the real state lies in m samples after it was
/// sampled, around the nominal prediction (Lemma 3, Eq. 26–27, discrete) — open-loop
/// Gronwall growth, sound everywhere in the box but vacuous for a plant with a large l1.
pub fn predicted_radius(w_bar: f64, growth: f64, m: usize) -> f64 {
    (0..m).fold(0.0, |r, _| growth * r + w_bar)
}

/// c_R: the δ-flow of ż = (f(x, u), 0) (the input held over a sample) has a second
/// derivative bounded by η_R δ e^{2(l1 + l2)δ} (variational equation: ‖D²φ_t‖ ≤
/// ∫₀ᵗ e^{l(t−s)} η_R e^{2ls} ds ≤ η_R t e^{2lt} with l = l1 + l2), so its first-order
/// remainder (Lemma 2, discrete) is at most c_R ‖(Δx, Δu)‖² with c_R half that.
pub fn remainder_constant(eta_r: f64, l1: f64, l2: f64, dt: f64) -> f64 {
    0.5 * eta_r * dt * (2.0 * (l1 + l2) * dt).exp()
}

/// A cheap sound bound of the spectral norm: ‖M‖₂ ≤ (‖M‖₁ ‖M‖_∞)^½. No allocation (the
/// control loop uses it).
pub fn norm2_bound<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> f64 {
    let one = (0..C)
        .map(|j| m.column(j).iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let inf = (0..R)
        .map(|i| m.row(i).iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    (one * inf).sqrt()
}

/// One sample of the closed-loop gap between the real state and the nominal prediction
/// under the same law u = sat(v + K(x − x*)): r⁺ = ‖Φ‖ r + c_R ((1 + ‖K‖) r)² + w̄, with ‖Φ‖
/// the (bound of the) norm of the linearised closed-loop step at the nominal point — the
/// error contracts where the feedback does, instead of growing by e^{l1 δ}.
pub fn closed_loop_step(r: f64, phi_norm: f64, c_r: f64, k_norm: f64, w_bar: f64) -> f64 {
    let d = (1.0 + k_norm) * r;
    phi_norm * r + c_r * d * d + w_bar
}

/// A tube: K (from the Riccati equation with R scaled by `r_scale`), the predicted-set
/// constants and the per-stage tightening factors of Eq. 10c / 32d.
///
/// The error e_j = x − x*_j of the real state from the plan obeys, to first order,
/// e_{j+1} = Φ e_j + w_j with Φ = A + BK and ‖w_j‖ ≤ w̄, so a state bound i at stage j is
/// tightened by ρ = ‖(Φʲ)ᵢ‖ ‖e₀‖ + Σ_{l<j} ‖(Φˡ)ᵢ‖ w̄ and an input bound c by the same sums of
/// the rows of KΦʲ (row-wise, as Chisci et al. 2001: no submultiplicative norm products).
/// ‖e₀‖ ≤ r_m (OCP 2 starts at x̂) or 2 r_m (cone start). Φ is the design-time
/// linearisation; the Lemma 2 remainder along the plan is measured by the controller, not
/// part of ρ.
#[derive(Debug, Clone, PartialEq)]
pub struct TubeDesign<const NX: usize, const NU: usize> {
    /// K, P and the subspace split.
    pub lqr: Lqr<NX, NU>,
    /// Factor applied to the model's R for this K.
    pub r_scale: f64,
    /// ‖K‖₂.
    pub k_norm: f64,
    /// ‖A + BK‖₂ at the design point.
    pub closed_loop_norm: f64,
    /// Per-sample disturbance bound w̄.
    pub w_bar: f64,
    /// Step Lipschitz constant L of [`step_constants`].
    pub growth: f64,
    /// Second-order remainder constant c_R of [`remainder_constant`].
    pub c_r: f64,
    /// r_m for the spec's m: the smaller of the open-loop bound ([`predicted_radius`]) and
    /// the closed-loop one at the design point ([`closed_loop_step`] with ‖A + BK‖₂).
    pub r_m: f64,
    /// The open-loop (Gronwall) r_m, for comparison.
    pub r_m_open_loop: f64,
    /// Whether OCP 2 starts in the cone (‖e₀‖ ≤ 2 r_m).
    pub initial_cone: bool,
    /// The constants of the error recursion (certified, or the first-order fallback).
    pub bounds: StepBounds,
    /// The certified constants (what a first-order tube replaced).
    pub certified: StepBounds,
    /// Sample period δ the tube is designed for \[s\].
    pub dt: f64,
    /// r_m of the closed-loop recursion at the design point (infinite when it diverges).
    pub r_m_closed_loop: f64,
    alpha_x: Vec<SVector<f64, NX>>,
    beta_x: Vec<SVector<f64, NX>>,
    alpha_u: Vec<SVector<f64, NU>>,
    beta_u: Vec<SVector<f64, NU>>,
    /// Largest input tightening over the horizon, as a fraction of the half-range (uncapped).
    pub input_fraction: f64,
    /// Largest tightening of a bounded non-endpoint state, as a fraction (uncapped).
    pub state_fraction: f64,
    /// Theorem 1's conditions for this K.
    pub theorem1: Theorem1,
}

/// Theorem 1: (33) A + BK Schur-stable on the controllable subspace, and (34) the predicted
/// set inside the disturbance-invariant one.
///
/// The paper's (34), m (1 + l1)^m ≤ Σᵢ ‖Φ_zⁱ‖ (both sides divided by η), compares an
/// open-loop growth with a closed-loop sum and cannot hold once l1 ≫ 1 (the cart-pole's
/// 33 /s, the torque arm's 650 /s). Its closed-loop form, r_m ≤ r* with r* the invariant
/// radius of the closed-loop recursion under the certified remainder
/// ([`closed_loop_invariant`], ‖Φ‖₂ over the whole space), is checked beside it; (34)
/// holds when either does (the paper's arm meets the paper's form; its uncorrectable
/// consistency defect has |λ| = 1, so no invariant ball exists in the whole space).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Theorem1 {
    /// (33).
    pub abk_stable: bool,
    /// m (1 + l1)^m.
    pub lhs: f64,
    /// Σᵢ ‖Φ_zⁱ‖ on the controllable subspace.
    pub rhs: f64,
    /// r*: the closed-loop invariant radius (infinite when none exists).
    pub invariant: f64,
    /// r_m, the predicted set's radius.
    pub r_m: f64,
}

impl Theorem1 {
    /// (33), and (34) in the paper's form or the closed-loop one (r_m ≤ r* < ∞).
    pub fn holds(&self) -> bool {
        self.abk_stable && (self.lhs <= self.rhs || self.closed_loop_holds())
    }

    /// The closed-loop (34): r_m ≤ r* < ∞.
    pub fn closed_loop_holds(&self) -> bool {
        self.invariant.is_finite() && self.r_m <= self.invariant
    }

    /// (33) and the paper's (34) as printed.
    pub fn paper_holds(&self) -> bool {
        self.abk_stable && self.lhs <= self.rhs
    }
}

impl<const NX: usize, const NU: usize> TubeDesign<NX, NU> {
    /// Tightening of the state and input bounds at stage `j` when the plan starts within
    /// `e0` of the real state (stage N has no input; its input radii are those of N − 1).
    pub fn radii(&self, j: usize, e0: f64) -> (SVector<f64, NX>, SVector<f64, NU>) {
        let ju = j.min(self.alpha_u.len() - 1);
        (
            self.alpha_x[j] * e0 + self.beta_x[j] * self.w_bar,
            self.alpha_u[ju] * e0 + self.beta_u[ju] * self.w_bar,
        )
    }

    /// The horizon N the tightening factors were computed for.
    pub fn horizon(&self) -> usize {
        self.alpha_x.len() - 1
    }

    /// ‖e₀‖ bound for the nominal r_m.
    pub fn initial_error(&self, r_m: f64) -> f64 {
        if self.initial_cone { 2.0 * r_m } else { r_m }
    }

    /// Whether the tube fits the bounds (see [`FIT_INPUT_FRACTION`], [`FIT_STATE_FRACTION`]).
    pub fn fits(&self) -> bool {
        self.input_fraction <= FIT_INPUT_FRACTION && self.state_fraction <= FIT_STATE_FRACTION
    }

    /// The robust guarantee holds: a certified tube, Theorem 1 (closed-loop form) and a
    /// tube that fits.
    pub fn guarantee_holds(&self) -> bool {
        self.bounds.kind == TubeKind::Certified && self.theorem1.holds() && self.fits()
    }

    /// Why the robust guarantee does not hold for this design (`None` when it does), in
    /// words a user can act on.
    pub fn void_reason(&self) -> Option<String> {
        let t = &self.theorem1;
        if self.guarantee_holds() {
            return None;
        }
        let or_none = |v: f64| {
            if v.is_finite() {
                format!("{v:.3e}")
            } else {
                "none".to_owned()
            }
        };
        Some(if self.bounds.kind == TubeKind::FirstOrder {
            format!(
                "no tube with the certified box-wide constants fits the bounds (their step: w = eta*{:.3e} per sample, second-order remainder c_R = {:.3e}): the first-order tube at the design point is used as a margin, not a guarantee",
                self.certified.disturbance_gain,
                self.certified.remainder(self.dt)
            )
        } else if !t.abk_stable {
            "A+BK is not stable on the controllable subspace (Theorem 1 (33))".to_owned()
        } else if !t.holds() {
            if self.lqr.rank < self.lqr.p.nrows() {
                format!(
                    "the linearisation at the design point is controllable in {} of {} directions, so no invariant tube exists around it (Theorem 1 (34): paper's form {:.3e} > {:.3e})",
                    self.lqr.rank,
                    self.lqr.p.nrows(),
                    t.lhs,
                    t.rhs
                )
            } else {
                format!(
                    "the certified second-order remainder c_R = {:.3e} is too large for an invariant tube at this eta (Theorem 1 (34): r_m {:.3e} vs invariant radius {}; paper's form {:.3e} > {:.3e})",
                    self.c_r,
                    t.r_m,
                    or_none(t.invariant),
                    t.lhs,
                    t.rhs
                )
            }
        } else {
            format!(
                "the tube does not fit the bounds (it wants {:.3} of an input range and {:.3} of a state range; tightening is capped)",
                self.input_fraction, self.state_fraction
            )
        })
    }

    /// The tube for one K with the certified constants of `M`.
    pub fn new<M: DynamicsModel<NX, NU, NPOS>, const NPOS: usize>(
        lqr: Lqr<NX, NU>,
        r_scale: f64,
        a: &SMatrix<f64, NX, NX>,
        b: &SMatrix<f64, NX, NU>,
        spec: &TubeSpec,
    ) -> Self {
        let bounds = StepBounds::certified::<M, NX, NU, NPOS>(spec.dt);
        Self::with_bounds::<M, NPOS>(lqr, r_scale, a, b, spec, &bounds)
    }

    /// The tube for one K with the given step constants.
    pub fn with_bounds<M: DynamicsModel<NX, NU, NPOS>, const NPOS: usize>(
        lqr: Lqr<NX, NU>,
        r_scale: f64,
        a: &SMatrix<f64, NX, NX>,
        b: &SMatrix<f64, NX, NU>,
        spec: &TubeSpec,
        bounds: &StepBounds,
    ) -> Self {
        let phi = a + b * lqr.k;
        let k_norm = norm2(&lqr.k);
        let (w_bar, growth) = bounds.step(k_norm, spec.dt, spec.eta);
        let r_m_open_loop = predicted_radius(w_bar, growth, spec.m);
        let c_r = bounds.remainder(spec.dt);
        let phi_norm = norm2(&phi);
        let r_closed = (0..spec.m).fold(0.0, |r, _| {
            closed_loop_step(r, phi_norm, c_r, k_norm, w_bar)
        });
        let r_m = if r_closed.is_finite() {
            r_closed.min(r_m_open_loop)
        } else {
            r_m_open_loop
        };
        let rows = |m: &SMatrix<f64, NX, NX>| SVector::<f64, NX>::from_fn(|i, _| m.row(i).norm());
        let rows_u = |m: &SMatrix<f64, NU, NX>| SVector::<f64, NU>::from_fn(|i, _| m.row(i).norm());
        let mut power = SMatrix::<f64, NX, NX>::identity();
        let (mut sx, mut su) = (SVector::<f64, NX>::zeros(), SVector::<f64, NU>::zeros());
        let mut design = TubeDesign {
            lqr,
            r_scale,
            k_norm,
            closed_loop_norm: norm2(&phi),
            w_bar,
            growth,
            c_r,
            r_m,
            r_m_open_loop,
            r_m_closed_loop: if r_closed.is_finite() {
                r_closed
            } else {
                f64::INFINITY
            },
            initial_cone: spec.initial_cone,
            bounds: *bounds,
            certified: StepBounds::certified::<M, NX, NU, NPOS>(spec.dt),
            dt: spec.dt,
            alpha_x: Vec::with_capacity(spec.n + 1),
            beta_x: Vec::with_capacity(spec.n + 1),
            alpha_u: Vec::with_capacity(spec.n),
            beta_u: Vec::with_capacity(spec.n),
            input_fraction: 0.0,
            state_fraction: 0.0,
            // Set by [`design`] for the design it keeps (the sum is slow for a timid K).
            theorem1: Theorem1 {
                abk_stable: lqr.closed_loop_radius < 1.0,
                lhs: spec.m as f64 * (1.0 + M::BOUNDS.l1.certified).powi(spec.m as i32),
                rhs: f64::NAN,
                invariant: invariant_in_p_norm(
                    &phi,
                    &lqr.p,
                    c_r * (1.0 + k_norm) * (1.0 + k_norm),
                    w_bar,
                )
                .unwrap_or_else(|| {
                    closed_loop_invariant(phi_norm, c_r * (1.0 + k_norm) * (1.0 + k_norm), w_bar)
                }),
                r_m,
            },
        };
        for j in 0..=spec.n {
            let ax = rows(&power);
            let au = rows_u(&(lqr.k * power));
            design.alpha_x.push(ax);
            design.beta_x.push(sx);
            if j < spec.n {
                design.alpha_u.push(au);
                design.beta_u.push(su);
            }
            sx += ax;
            su += au;
            power = phi * power;
        }
        let e0 = design.initial_error(r_m);
        for j in 0..=spec.n {
            let (rx, ru) = design.radii(j, e0);
            for i in (0..NX).filter(|i| !M::POSITION_STATES.is_some_and(|p| p.contains(i))) {
                let half = 0.5 * (M::STATE_MAX[i] - M::STATE_MIN[i]);
                design.state_fraction = design.state_fraction.max(rx[i] / half);
            }
            for c in 0..NU {
                let half = 0.5 * (M::INPUT_MAX[c] - M::INPUT_MIN[c]);
                design.input_fraction = design.input_fraction.max(ru[c] / half);
            }
        }
        if !design.input_fraction.is_finite() {
            design.input_fraction = f64::INFINITY;
        }
        if !design.state_fraction.is_finite() {
            design.state_fraction = f64::INFINITY;
        }
        design
    }
}

/// [`design`] on the RK4 linearisation of `M` at its initial state with zero input (over
/// `spec.dt`, `substeps` RK4 sub-steps): the task-free design `smpc check` reports.
pub fn design_at_initial_state<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    spec: &TubeSpec,
    substeps: usize,
) -> TubeDesign<NX, NU> {
    let x0 = SVector::<f64, NX>::from(M::INITIAL_STATE);
    design_at::<M, NX, NU, NPOS>(spec, substeps, &x0, &SVector::zeros())
}

/// [`design`] on the RK4 linearisation of `M` at (x, u): the smooth controller's, at its
/// task's goal (x_ref, u_ref at the start), where the plan is headed and the closed loop
/// stays — for a plant with drift (a quadrotor hovering on its thrust) the linearisation
/// at rest with zero input is not the one the error dynamics follow. When no certified tube
/// fits, the first-order tube at (x, u) ([`StepBounds::first_order`]) is tried the same way
/// and kept if one fits ([`TubeKind::FirstOrder`]: a margin, no guarantee).
pub fn design_at<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    spec: &TubeSpec,
    substeps: usize,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
) -> TubeDesign<NX, NU> {
    let (_, a, b) = crate::dynamics::rk4_with_jacobians::<M, NX, NU, NPOS>(x, u, spec.dt, substeps);
    let first_order = StepBounds::first_order::<M, NX, NU, NPOS>(x, u, spec.dt);
    design_with::<M, NX, NU, NPOS>(&a, &b, spec, Some(&first_order))
}

/// Designs the tube at (A, B) with the model's Q and R: K by the Riccati equation with R
/// scaled by each of [`R_SCALES`] in turn, keeping the first whose certified tube fits (an
/// aggressive K spends the input authority on rejecting the declared disturbance). When
/// none fits, the timidest K (the last scale) is kept: it leaves the nominal plan its input
/// authority and OCP 2 caps the state tightening; [`TubeDesign::fits`] is then false and
/// no robust guarantee exists for this η, m, δ.
pub fn design<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    spec: &TubeSpec,
) -> TubeDesign<NX, NU> {
    design_with::<M, NX, NU, NPOS>(a, b, spec, None)
}

/// [`design`], then, when no certified tube fits, the same search with `fallback`'s
/// constants; the first that fits is kept, else the timidest certified K.
pub fn design_with<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    spec: &TubeSpec,
    fallback: Option<&StepBounds>,
) -> TubeDesign<NX, NU> {
    let q = SMatrix::<f64, NX, NX>::from_diagonal(&SVector::from(
        M::STATE_WEIGHTS.map(|w| w.unwrap_or(0.0)),
    ));
    let r = SMatrix::<f64, NU, NU>::from_diagonal(&SVector::from(
        M::INPUT_WEIGHTS.map(|w| w.unwrap_or(0.0)),
    ));
    let settings = LqrSettings {
        complement_first: M::POSITION_STATES.map(|p| p.to_vec()).unwrap_or_default(),
        ..LqrSettings::default()
    };
    let certified = StepBounds::certified::<M, NX, NU, NPOS>(spec.dt);
    let gains: Vec<(f64, Lqr<NX, NU>)> = R_SCALES
        .iter()
        .map(|&scale| (scale, lqr(a, b, &q, &(r * scale), &settings)))
        .collect();
    let search = |bounds: &StepBounds| {
        gains.iter().find_map(|(scale, l)| {
            let d = TubeDesign::with_bounds::<M, NPOS>(*l, *scale, a, b, spec, bounds);
            d.fits().then_some(d)
        })
    };
    let mut d = search(&certified)
        .or_else(|| fallback.and_then(search))
        .unwrap_or_else(|| {
            // R_SCALES is not empty: the timidest K.
            let (scale, l) = gains[gains.len() - 1];
            TubeDesign::with_bounds::<M, NPOS>(l, scale, a, b, spec, &certified)
        });
    let l = &d.lqr;
    let restrict =
        SMatrix::<f64, NX, NX>::from_fn(|i, j| if i == j && i < l.rank { 1.0 } else { 0.0 });
    d.theorem1.rhs = power_sum(
        &(restrict * l.coords * (a + b * l.k) * l.basis * restrict),
        1e-12,
    );
    d
}
