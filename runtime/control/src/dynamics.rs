//! The one home of the model's discrete dynamics and their linearisation (Eq. 5, 13–14).
//!
//! * [`ModelOps::rk4_with_jacobians`](crate::model::ModelOps::rk4_with_jacobians) / [`rk4_discrete`]: the plant's RK4 step over δ (sub-steps
//!   inside, input held) and its exact Jacobians, by forward differentiation through the
//!   RK4 stages — what OCP 1, OCP 2, the tube and the predictors linearise with.
//! * [`rk4_with_hessian`]: the same step, its Jacobians and the curvature ∇²(νᵀF) of the
//!   step weighted by ν (the SQP's Lagrangian Hessian), by the step's discrete adjoint.
//! * [`ModelOps::rk4`](crate::model::ModelOps::rk4): the same step's state alone (bit-identical), for what needs no Jacobians.
//! * [`discretise`]: the zero-order-hold discretisation of the continuous linearisation.
//!
//! Zero-order hold: at (x̄, ū), A = ∂f/∂x, B = ∂f/∂u and the affine
//! term c = f(x̄, ū) − A x̄ − B ū of the generated model, discretised over δ by zero-order
//! hold: x⁺ = A_d x + B_d u + c_d with A_d = e^{Aδ}, B_d = Γ B, c_d = Γ c,
//! Γ = ∫₀^δ e^{As} ds — the blocks of the exponential of the augmented matrix
//! [[A, B, c], [0, 0, 0]]·δ. Computed by scaling and squaring on static matrices
//! (no allocation): a degree-[`TAYLOR_DEGREE`] Taylor series at δ/2^s with ‖A‖δ/2^s ≤ ½,
//! then Φ₂ₕ = Φₕ², Γ₂ₕ = Γₕ + ΦₕΓₕ.

use crate::model::{DynamicsModel, WeightedHessian};
use nalgebra::{SMatrix, SVector};

/// RK4 sub-steps per sample of the plant and of every model of it (OCP 1, OCP 2, the tube
/// design, the predictors): one number, so the controller's model is the plant's.
pub const RK4_SUBSTEPS: usize = 4;

/// Terms of the Taylor series at the scaled step.
pub const TAYLOR_DEGREE: usize = 12;

/// A discrete affine model x⁺ = a x + b u + c.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discrete<const NX: usize, const NU: usize> {
    /// A_d.
    pub a: SMatrix<f64, NX, NX>,
    /// B_d.
    pub b: SMatrix<f64, NX, NU>,
    /// c_d.
    pub c: SVector<f64, NX>,
}

impl<const NX: usize, const NU: usize> Discrete<NX, NU> {
    /// The successor of (x, u).
    pub fn step(&self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
        self.a * x + self.b * u + self.c
    }
}

/// (Φ, Γ) = (e^{Aδ}, ∫₀^δ e^{As} ds).
pub fn phi_gamma<const NX: usize>(
    a: &SMatrix<f64, NX, NX>,
    dt: f64,
) -> (SMatrix<f64, NX, NX>, SMatrix<f64, NX, NX>) {
    let norm = a.abs().row_sum().max() * dt.abs(); // ∞-norm of Aδ
    let mut s = 0u32;
    while norm / f64::from(1u32 << s.min(30)) > 0.5 && s < 60 {
        s += 1;
    }
    let h = dt / 2f64.powi(s as i32);
    let ah = a * h;
    // Φ = Σ (Ah)^k / k!, Γ = h Σ (Ah)^k / (k+1)!.
    let mut term = SMatrix::<f64, NX, NX>::identity();
    let mut phi = term;
    let mut gamma = term * h;
    for k in 1..=TAYLOR_DEGREE {
        term = term * ah / k as f64;
        phi += term;
        gamma += term * (h / (k + 1) as f64);
    }
    for _ in 0..s {
        gamma += phi * gamma;
        phi = phi * phi;
    }
    (phi, gamma)
}

/// The ZOH discretisation of the linearisation of `M` at (x̄, ū) over `dt`.
pub fn discretise<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    dt: f64,
) -> Discrete<NX, NU> {
    let (a, b) = (M::jac_x(x, u), M::jac_u(x, u));
    let c = M::f(x, u) - a * x - b * u;
    let (phi, gamma) = phi_gamma(&a, dt);
    Discrete {
        a: phi,
        b: gamma * b,
        c: gamma * c,
    }
}

/// The RK4 step with its Jacobians by forward differentiation through the stages, each
/// f-evaluation handed to `record` (its index and [`Tape`]) for an adjoint pass.
#[inline(always)]
pub(crate) fn rk4_forward<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    dt: f64,
    substeps: usize,
    mut record: impl FnMut(usize, Tape<NX, NU>),
) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>, SMatrix<f64, NX, NU>) {
    let n = substeps.max(1);
    let h = dt / n as f64;
    let mut xs = *x;
    let mut ax = SMatrix::<f64, NX, NX>::identity();
    let mut bu = SMatrix::<f64, NX, NU>::zeros();
    for s in 0..n {
        // Stage i: point X_i = X + c_i h k_{i-1}, slope k_i = f(X_i, u).
        let mut k = [SVector::<f64, NX>::zeros(); STAGES];
        let mut kx = [SMatrix::<f64, NX, NX>::zeros(); STAGES];
        let mut ku = [SMatrix::<f64, NX, NU>::zeros(); STAGES];
        for i in 0..STAGES {
            let c = nodes(h)[i];
            let (pt, px, pu) = if i == 0 {
                (xs, ax, bu)
            } else {
                (xs + k[i - 1] * c, ax + kx[i - 1] * c, bu + ku[i - 1] * c)
            };
            let (ja, jb) = (M::jac_x(&pt, u), M::jac_u(&pt, u));
            k[i] = M::f(&pt, u);
            kx[i] = M::jac_x_times(&ja, &px);
            ku[i] = M::jac_x_times(&ja, &pu) + jb;
            record(
                s * STAGES + i,
                Tape {
                    p: pt,
                    fx: ja,
                    sx: px,
                    su: pu,
                },
            );
        }
        let w = h / 6.0;
        xs += (k[0] + k[1] * 2.0 + k[2] * 2.0 + k[3]) * w;
        ax += (kx[0] + kx[1] * 2.0 + kx[2] * 2.0 + kx[3]) * w;
        bu += (ku[0] + ku[1] * 2.0 + ku[2] * 2.0 + ku[3]) * w;
    }
    (xs, ax, bu)
}

/// RK4 stages per sub-step.
const STAGES: usize = 4;

/// The RK4 nodes c_i h of a sub-step of length h: stage i's point is X + c_i h k_{i−1}.
fn nodes(h: f64) -> [f64; STAGES] {
    [0.0, 0.5 * h, 0.5 * h, h]
}

/// One f-evaluation of the RK4 step, kept for the adjoint pass of [`rk4_with_hessian`]:
/// its point P, ∂f/∂x there, and dP/d(x, u).
#[derive(Clone, Copy)]
pub(crate) struct Tape<const NX: usize, const NU: usize> {
    p: SVector<f64, NX>,
    fx: SMatrix<f64, NX, NX>,
    sx: SMatrix<f64, NX, NX>,
    su: SMatrix<f64, NX, NU>,
}

/// An RK4 step's successor F(x, u), its Jacobians ∂F/∂x, ∂F/∂u and the Hessian of νᵀF in
/// (x, u) ([`rk4_with_hessian`]).
pub type StepWithHessian<const NX: usize, const NU: usize> = (
    SVector<f64, NX>,
    SMatrix<f64, NX, NX>,
    SMatrix<f64, NX, NU>,
    WeightedHessian<NX, NU>,
);

/// One RK4 step (as [`ModelOps::rk4_with_jacobians`](crate::model::ModelOps::rk4_with_jacobians), the same successor and Jacobians bit for bit)
/// and the Hessian of νᵀF(x, u) in (x, u), exact: the step's adjoint weights λₑ of every
/// f-evaluation e (a reverse sweep through the stages from ν), then
/// Σₑ Wₑᵀ (Σᵢ λₑ,ᵢ ∇²fᵢ(Pₑ, u)) Wₑ with Wₑ = d(Pₑ, u)/d(x, u), the forward sensitivities —
/// the second-order chain rule through a map whose only nonlinear parts are the f's.
///
/// `None` when `M` gives no second derivatives ([`DynamicsModel::weighted_hessian`]) or
/// `substeps` exceeds [`RK4_SUBSTEPS`] (the tape is a fixed array: no allocation).
#[inline(always)]
pub fn rk4_with_hessian<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    nu: &SVector<f64, NX>,
    dt: f64,
    substeps: usize,
) -> Option<StepWithHessian<NX, NU>> {
    // The tape is a fixed array of the sub-steps' f-evaluations, made (empty) at each
    // call: one sub-step's (4 evaluations, 2.2 KiB at nx = 5, nu = 3) where one is asked
    // for, as OCP 1's one-sub-step Hessian is, else room for RK4_SUBSTEPS (9 KiB).
    match substeps.max(1) {
        1 => hessian_on_tape::<M, NX, NU, NPOS, STAGES>(x, u, nu, dt, 1),
        n if n <= RK4_SUBSTEPS => {
            hessian_on_tape::<M, NX, NU, NPOS, { STAGES * RK4_SUBSTEPS }>(x, u, nu, dt, n)
        }
        _ => None,
    }
}

/// [`rk4_with_hessian`] with a tape of `T` ≥ 4·`n` f-evaluations.
#[inline(always)]
fn hessian_on_tape<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
    const T: usize,
>(
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    nu: &SVector<f64, NX>,
    dt: f64,
    n: usize,
) -> Option<StepWithHessian<NX, NU>> {
    let h = dt / n as f64;
    let c = nodes(h);
    let w = h / 6.0;
    // Empty slots (`None`: a tag each, not kilobytes of zeros), every one of the first 4n
    // filled by the forward pass.
    let mut tape: [Option<Tape<NX, NU>>; T] = [None; T];
    // Forward: `rk4_with_jacobians`'s arithmetic, its points on the tape.
    let (xs, ax, bu) = rk4_forward::<M, NX, NU, NPOS>(x, u, dt, n, |e, t| tape[e] = Some(t));
    // Reverse: X̄ the adjoint of a sub-step's end, K̄ᵢ of its slopes (the weights λₑ).
    let mut hess = WeightedHessian::<NX, NU>::zeros();
    let mut xbar = *nu;
    let b = [1.0, 2.0, 2.0, 1.0];
    for s in (0..n).rev() {
        let mut pbar_next = SVector::<f64, NX>::zeros();
        let mut xbar_prev = xbar;
        for i in (0..STAGES).rev() {
            let t = tape[s * STAGES + i].as_ref()?;
            // K_i feeds the end with weight b_i w and the next stage's point with c_{i+1}.
            let kbar = if i + 1 < STAGES {
                xbar * (b[i] * w) + pbar_next * c[i + 1]
            } else {
                xbar * (b[i] * w)
            };
            let m = M::weighted_hessian(&t.p, u, &kbar)?;
            // Wᵀ M W with W = [[S_x, S_u], [0, I]].
            let hxx_sx = m.xx * t.sx;
            let hxx_su = m.xx * t.su;
            hess.xx += t.sx.transpose() * hxx_sx;
            hess.ux += t.su.transpose() * hxx_sx + m.ux * t.sx;
            let cross = m.ux * t.su;
            hess.uu += t.su.transpose() * hxx_su + cross + cross.transpose() + m.uu;
            let pbar = t.fx.transpose() * kbar;
            xbar_prev += pbar;
            pbar_next = pbar;
        }
        xbar = xbar_prev;
    }
    Some((xs, ax, bu, hess))
}

/// `substeps` classical RK4 steps of ẋ = g(x) over `dt`: the one RK4 of the crate (the
/// Jacobian and Hessian forms above take the same stages in the same order).
pub(crate) fn rk4_of<const NX: usize>(
    x: &SVector<f64, NX>,
    dt: f64,
    substeps: usize,
    g: impl Fn(&SVector<f64, NX>) -> SVector<f64, NX>,
) -> SVector<f64, NX> {
    let n = substeps.max(1);
    let h = dt / n as f64;
    let mut xs = *x;
    for _ in 0..n {
        let mut k = [SVector::<f64, NX>::zeros(); 4];
        for i in 0..4 {
            let c = nodes(h)[i];
            let pt = if i == 0 { xs } else { xs + k[i - 1] * c };
            k[i] = g(&pt);
        }
        let w = h / 6.0;
        xs += (k[0] + k[1] * 2.0 + k[2] * 2.0 + k[3]) * w;
    }
    xs
}

/// The RK4 step of `M` at (x̄, ū) as an affine model: x⁺ ≈ A x + B u + c with the exact
/// Jacobians of the step and c = F(x̄, ū) − A x̄ − B ū (Eq. 13–14).
pub fn rk4_discrete<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    dt: f64,
    substeps: usize,
) -> Discrete<NX, NU> {
    let (xn, a, b) = M::rk4_with_jacobians(x, u, dt, substeps);
    Discrete {
        a,
        b,
        c: xn - a * x - b * u,
    }
}
