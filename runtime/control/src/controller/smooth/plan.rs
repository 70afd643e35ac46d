//! The plan Algorithm 2 applies and its tube: the feedback along the plan (the time-varying
//! LQR of Eq. 30), the outcome of a solve, and the tightening of OCP 2's bounds (Eq. 32d).

use super::*;

/// A plan: x*₀..=N, v*₀..N−1, and the sample its stage 0 is for.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan<const NX: usize, const NU: usize> {
    /// States.
    pub x: Vec<SVector<f64, NX>>,
    /// Nominal inputs.
    pub v: Vec<SVector<f64, NU>>,
    /// The tube feedback per stage, u = v*ᵢ + Kᵢ(x − x*ᵢ) (Eq. 30): the time-varying LQR
    /// along the plan (`along_plan`), or the tube's one K everywhere.
    pub k: Vec<SMatrix<f64, NU, NX>>,
    /// Sample of stage 0.
    pub start: usize,
}

impl<const NX: usize, const NU: usize> Plan<NX, NU> {
    /// The tube feedback at stage `i`; `fallback` past the plan's gains.
    pub(crate) fn gain_at(
        &self,
        i: usize,
        fallback: &SMatrix<f64, NU, NX>,
    ) -> SMatrix<f64, NU, NX> {
        self.k.get(i).copied().unwrap_or(*fallback)
    }

    /// A zero plan of horizon `n`.
    pub fn zeros(n: usize) -> Self {
        Plan {
            x: vec![SVector::zeros(); n + 1],
            v: vec![SVector::zeros(); n],
            k: vec![SMatrix::zeros(); n],
            start: 0,
        }
    }

    /// Copies `other` (same horizon) without allocating.
    pub(crate) fn copy_from(&mut self, other: &Plan<NX, NU>) {
        self.x.copy_from_slice(&other.x);
        self.v.copy_from_slice(&other.v);
        self.k.copy_from_slice(&other.k);
        self.start = other.start;
    }
}

/// The tube feedback along a plan (Eq. 30 with a gain per stage): the finite-horizon LQR of
/// the error dynamics e⁺ = Aⱼ e + Bⱼ Δu linearised along the plan, with the tube's Q and
/// scaled R and its goal P as the terminal weight, by the backward Riccati recursion
/// Kⱼ = −(R + BⱼᵀPⱼ₊₁Bⱼ)⁻¹BⱼᵀPⱼ₊₁Aⱼ, Pⱼ = Q + AⱼᵀPⱼ₊₁(Aⱼ + BⱼKⱼ). The error dynamics of a
/// swing-up vary from hanging to upright, which one gain designed at the goal does not
/// follow. Only where the tube's linearisation is controllable in every direction (else
/// every stage gets the tube's one K, from [`crate::tube`]'s subspace split); a stage
/// whose (R + BᵀPB) is not invertible keeps the tube's K. No allocation.
pub(crate) fn along_plan<const NX: usize, const NU: usize>(
    tube: &TubeDesign<NX, NU>,
    q: &SVector<f64, NX>,
    r: &SVector<f64, NU>,
    a: &[SMatrix<f64, NX, NX>],
    b: &[SMatrix<f64, NX, NU>],
    k: &mut [SMatrix<f64, NU, NX>],
) {
    if tube.lqr.rank < NX {
        k.fill(tube.lqr.k);
        return;
    }
    let qmax = q.amax().max(1e-300);
    let qm = SMatrix::<f64, NX, NX>::from_diagonal(
        &q.map(|w| w + tube::LqrSettings::default().redundancy_weight * qmax),
    );
    let rm = SMatrix::<f64, NU, NU>::from_diagonal(&(r * tube.r_scale));
    let mut p = tube.lqr.p;
    for j in (0..k.len().min(a.len()).min(b.len())).rev() {
        let (aj, bj) = (&a[j], &b[j]);
        let pb = p * bj;
        let gain = (rm + bj.transpose() * pb)
            .try_inverse()
            .map(|s| -(s * pb.transpose() * aj));
        k[j] = match gain {
            Some(g) if g.iter().all(|v| v.is_finite()) => g,
            _ => tube.lqr.k,
        };
        let next = qm + aj.transpose() * p * (aj + bj * k[j]);
        p = 0.5 * (next + next.transpose());
    }
}

/// How one OCP 2 solve went.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SolveOutcome {
    /// Wall time of fill + solve \[s\].
    pub time: f64,
    /// The terminal slack was used.
    pub slack_used: bool,
    /// Why the solve failed, if it did (the answer is then not valid).
    pub failure: Option<Failure>,
    /// Some tightening was capped at [`MAX_TIGHTENING`].
    pub capped: bool,
}

/// Tightens `data`'s state and input bounds per stage by the tube's radii (Eq. 32d) for a
/// plan that starts within `e0` of the real state at `xh`; returns whether some tightening
/// was capped: at [`MAX_TIGHTENING`] of a bound's half-range, and never so far that the
/// start x̂, the stage's reference (x_ref, u_ref) or the stage of `keep` (the candidate of
/// recursive feasibility: from x̂, the shifted plan under its tube feedback) falls outside — such
/// a tightening makes the OCP infeasible and protects nothing (the tube no longer fits
/// there). The cart-pole's swing-up, whose plans ride the cart's speed and force bounds,
/// has OCP 2 infeasible from its first solve without the last one.
pub(crate) fn tighten<M, const NX: usize, const NU: usize, const NPOS: usize>(
    data: &mut Ocp2Data<NX, NU>,
    tube: &TubeDesign<NX, NU>,
    e0: f64,
    xh: &SVector<f64, NX>,
    keep: Option<&Plan<NX, NU>>,
) -> bool
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let n = data.x_min.len() - 1;
    let mut capped = false;
    // The interval [lo, hi] shrunk by up to `rho` from each side, keeping `keep_lo..keep_hi`.
    let shrink = |lo: f64, hi: f64, rho: f64, keep_lo: f64, keep_hi: f64| {
        let half = 0.5 * (hi - lo);
        let cap = rho.min(MAX_TIGHTENING * half);
        let rho_lo = cap.min((keep_lo - lo).max(0.0));
        let rho_hi = cap.min((hi - keep_hi).max(0.0));
        (lo + rho_lo, hi - rho_hi, rho > rho_lo.min(rho_hi))
    };
    for j in 0..=n {
        // (Stages past the tube's horizon, if any, keep its last factors.)
        let (rx, ru) = tube.radii(j.min(tube.horizon()), e0);
        for i in 0..NX {
            let r = data.x_ref[j][i];
            let (mut keep_lo, mut keep_hi) = (xh[i].min(r), xh[i].max(r));
            if let Some(p) = keep {
                keep_lo = keep_lo.min(p.x[j][i]);
                keep_hi = keep_hi.max(p.x[j][i]);
            }
            let (lo, hi, c) = shrink(M::STATE_MIN[i], M::STATE_MAX[i], rx[i], keep_lo, keep_hi);
            capped |= c;
            data.x_min[j][i] = lo;
            data.x_max[j][i] = hi;
        }
        if j < n {
            for c in 0..NU {
                let r = data.u_ref[j][c];
                let (keep_lo, keep_hi) = match keep {
                    Some(p) => (r.min(p.v[j][c]), r.max(p.v[j][c])),
                    None => (r, r),
                };
                let (lo, hi, cut) =
                    shrink(M::INPUT_MIN[c], M::INPUT_MAX[c], ru[c], keep_lo, keep_hi);
                capped |= cut;
                data.u_min[j][c] = lo;
                data.u_max[j][c] = hi;
            }
        }
    }
    capped
}
