//! Tests of `smooth_mpc_control::check` on the built-in models (integration tests: the
//! models implement this crate's trait, see Cargo.toml).

use smooth_mpc_control::check::*;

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
