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

mod design;
mod lqr;
pub(crate) use design::design_at_initial_state;
pub use design::{design, design_at};
pub use lqr::{Lqr, LqrSettings, lqr, norm2, power_sum, spectral_radius};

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
