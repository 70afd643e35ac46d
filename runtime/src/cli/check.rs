//! `smpc check`: the model constants the theory depends on (l1, l2, η_R, the tube,
//! Theorem 1), as text or one JSON object.

use crate::check::CheckReport;
use crate::model::{DynamicsModel, ModelInfo};
use anyhow::{Result, bail};

fn report<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    info: &'static ModelInfo,
    m: usize,
) -> CheckReport {
    CheckReport::with_tube::<M, NX, NU, NPOS>(info, m)
}

/// The check report of model `name` for budget `m` (what `--json` prints).
///
/// # Errors
/// An unknown model, or `m` = 0.
pub fn check_report(name: &str, m: usize) -> Result<CheckReport> {
    let info = crate::model(name)?;
    if m == 0 {
        bail!("--m must be at least 1");
    }
    crate::models::dispatch_model!(name, report, info, m)
        .ok_or_else(|| anyhow::anyhow!("unknown model `{name}`"))
}

/// `smpc check --model NAME [--json] [--m M]`.
pub fn main(name: &str, json: bool, m: usize) -> Result<()> {
    let report = check_report(name, m)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.to_text());
    }
    Ok(())
}
