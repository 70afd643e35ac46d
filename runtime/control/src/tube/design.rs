//! The tube designed for a model (Eq. 33–34, Lemma 3): its tightening per stage and its
//! radii, and the designs at a point, at the initial state and with given settings.

use super::*;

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
    pub(crate) fn with_bounds<M: DynamicsModel<NX, NU, NPOS>, const NPOS: usize>(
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
pub(crate) fn design_at_initial_state<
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
    let (_, a, b) = M::rk4_with_jacobians(x, u, spec.dt, substeps);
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
pub(crate) fn design_with<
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
