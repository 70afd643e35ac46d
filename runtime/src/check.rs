//! `smpc check`: the numbers the theory depends on, as computed from the model.
//!
//! Today: dims and the certified constants l1, l2, η_R of Assumptions 1–2 (with the
//! sampled maxima). The report is a struct so later sections (tube radii, K, Theorem 1)
//! are added as fields, keeping `--json` backward compatible.

use serde::Serialize;
use smooth_mpc_generated::{CertifiedBound, ModelInfo};
use std::fmt::Write as _;

/// A certified bound with its sampled maximum (`{certified, sampled}` in JSON).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoundReport {
    /// Proven upper bound over the constraint box.
    pub certified: f64,
    /// Largest value found by dense sampling.
    pub sampled: f64,
}

impl From<CertifiedBound> for BoundReport {
    fn from(b: CertifiedBound) -> Self {
        BoundReport {
            certified: b.certified,
            sampled: b.sampled,
        }
    }
}

/// Everything `smpc check` reports about one model.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// Model name.
    pub model: String,
    /// Number of states.
    pub nx: usize,
    /// Number of inputs.
    pub nu: usize,
    /// Endpoint dimension.
    pub npos: usize,
    /// Sample period δ [s].
    pub sample_period: f64,
    /// Horizon N.
    pub horizon: usize,
    /// Declared disturbance bound η₁.
    pub disturbance_bound: f64,
    /// l1 ≥ sup‖∂f/∂x‖₂ over the constraint box.
    pub l1: BoundReport,
    /// l2 ≥ sup‖∂f/∂u‖₂.
    pub l2: BoundReport,
    /// η_R ≥ sup (Σᵢ‖∇²fᵢ‖₂²)^½.
    pub eta_r: BoundReport,
}

impl CheckReport {
    /// The report for `m`.
    pub fn new(m: &ModelInfo) -> Self {
        CheckReport {
            model: m.name.to_owned(),
            nx: m.nx,
            nu: m.nu,
            npos: m.npos,
            sample_period: m.sample_period,
            horizon: m.horizon,
            disturbance_bound: m.disturbance_bound,
            l1: m.bounds.l1.into(),
            l2: m.bounds.l2.into(),
            eta_r: m.bounds.eta_r.into(),
        }
    }

    /// Human-readable form.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "model {}", self.model);
        let _ = writeln!(
            s,
            "  dims          nx = {}, nu = {}, npos = {}; delta = {} s, N = {}, eta1 = {}",
            self.nx, self.nu, self.npos, self.sample_period, self.horizon, self.disturbance_bound
        );
        let _ = writeln!(
            s,
            "  bound                      certified    sampled max   gap"
        );
        for (name, b) in [
            ("l1    >= sup |df/dx|_2", self.l1),
            ("l2    >= sup |df/du|_2", self.l2),
            ("eta_R >= sup |d2f|", self.eta_r),
        ] {
            let gap = if b.sampled > 0.0 {
                format!("{:+.1} %", 100.0 * (b.certified / b.sampled - 1.0))
            } else {
                "-".to_owned()
            };
            let _ = writeln!(
                s,
                "  {name:<25} {:>12.6} {:>12.6}   {gap}",
                b.certified, b.sampled
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_has_the_contract_keys() {
        for m in smooth_mpc_generated::MODELS {
            let v = serde_json::to_value(CheckReport::new(m)).expect("serialisable");
            for k in ["model", "nx", "nu", "l1", "l2", "eta_r"] {
                assert!(v.get(k).is_some(), "{} lacks `{k}`", m.name);
            }
            for k in ["l1", "l2", "eta_r"] {
                assert!(v[k]["certified"].as_f64().is_some() && v[k]["sampled"].as_f64().is_some());
                assert!(v[k]["certified"].as_f64() >= v[k]["sampled"].as_f64());
            }
        }
    }
}
