//! `smpc check`: the model constants the theory depends on (l1, l2, η_R, the tube,
//! Theorem 1), as text or one JSON object.

use anyhow::{Result, bail};
use smooth_mpc_runtime::check::CheckReport;
use smooth_mpc_runtime::model::{DynamicsModel, ModelInfo};

fn report<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    info: &'static ModelInfo,
    m: usize,
) -> CheckReport {
    CheckReport::with_tube::<M, NX, NU, NPOS>(info, m)
}

/// `smpc check --model NAME [--json] [--m M]`.
pub fn main(name: &str, json: bool, m: usize) -> Result<()> {
    let info = smooth_mpc_runtime::model(name)?;
    if m == 0 {
        bail!("--m must be at least 1");
    }
    let report = smooth_mpc_runtime::models::dispatch_model!(name, report, info, m)
        .ok_or_else(|| anyhow::anyhow!("unknown model `{name}`"))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.to_text());
    }
    Ok(())
}
