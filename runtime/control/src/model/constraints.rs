//! A model's named constraints g ≤ 0 (`path_constraints`, `terminal_constraints` of its
//! model.py) and its online parameters: what the generated code says about each, and the
//! constraint set a run is checked against.

use super::CertifiedBound;

/// The slack weights of a soft constraint: cost `l1·ξ + l2·ξ²` for a violation ξ ≥ 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftWeights {
    /// Linear weight (an exact penalty where it exceeds the constraint's multiplier).
    pub l1: f64,
    /// Quadratic weight.
    pub l2: f64,
}

/// One named constraint g(x, u, p) ≤ 0 (a path constraint, on every stage) or g_N(x, p) ≤ 0
/// (a terminal constraint, on the last stage).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstraintInfo {
    /// Its name in model.py (and model.yaml's `constraints`).
    pub name: &'static str,
    /// `None`: hard; else softened by a slack with these weights.
    pub soft: Option<SoftWeights>,
    /// Its Jacobian in (x, u) is constant: the OCPs' row is exact, not a linearisation.
    pub linear: bool,
    /// It reads u (a path constraint that does not is also kept at stage N and left out
    /// at stage 0, where x₀ is fixed).
    pub reads_input: bool,
    /// L_gx ≥ sup ‖∂g/∂x‖₂ over X × U × P (P the online parameters' ranges): the tube
    /// tightens a hard row by L_gx times the state radius.
    pub lipschitz_x: CertifiedBound,
    /// L_gu ≥ sup ‖∂g/∂u‖₂ over X × U × P (0 for a constraint on the state alone).
    pub lipschitz_u: CertifiedBound,
    /// H_g ≥ sup ‖∇²g‖₂ over X × U × P, in z = (x, u) (in x for a terminal constraint):
    /// with it, g(z̄ + ε) ≤ g(z̄) + ‖∇g(z̄)‖‖ε‖ + ½ H_g ‖ε‖², the tightening at the plan's
    /// own gradient (0 for a linear constraint).
    pub curvature: CertifiedBound,
}

impl ConstraintInfo {
    /// Whether the constraint is hard.
    #[must_use]
    pub fn hard(&self) -> bool {
        self.soft.is_none()
    }
}

/// A parameter of model.yaml that may change while the robot runs (`{value, online: [lo,
/// hi]}`): a moving obstacle's centre, a table's height. The constraints' certified bounds
/// hold over its range, so a value outside is refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnlineParam {
    /// Its name (`p.<name>` in model.py).
    pub name: &'static str,
    /// model.yaml's value: what it is until set.
    pub nominal: f64,
    /// Lower end of its range.
    pub min: f64,
    /// Upper end.
    pub max: f64,
}

impl OnlineParam {
    /// Whether `v` is a value it may take (finite, within its range).
    #[must_use]
    pub fn admits(&self, v: f64) -> bool {
        v.is_finite() && (self.min..=self.max).contains(&v)
    }
}
