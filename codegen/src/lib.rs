//! smooth-mpc's code generator (the xtask): a robot model described by
//! `models/<name>/model.yaml` and `models/<name>/model.py` (CasADi) becomes the
//! checked-in, straight-line Rust module `generated/src/<name>.rs`.
//!
//! Two stages (see `codegen/README.md`):
//! 1. **CasADi** ([`generate::run_casadi`]): the pinned Python venv runs
//!    `codegen/python/export.py`, which builds f, ∂f/∂x, ∂f/∂u, the Hessians and the
//!    endpoint map with CasADi SX and writes their instruction lists to
//!    `generated/ir/<name>.json` (checked in).
//! 2. **Rust** ([`generate::emit_model`]): the IR is validated ([`ir`]), the bounds
//!    l1, l2, η_R are certified over the constraint box by interval arithmetic
//!    ([`interval`], [`bounds`]; reused from `generated/ir/<name>.bounds.json` while their
//!    key matches, [`certify`]), and the module is emitted with `quote!` and
//!    `prettyplease` ([`emit`]).
//!
//! The stale-code test re-runs stage 2 without Python; `cargo xtask test` also re-runs
//! stage 1 end to end.

pub mod bounds;
pub mod certify;
pub mod constraints;
pub mod emit;
pub mod expr;
pub mod generate;
pub mod interval;
pub mod ir;
pub mod peers;
pub mod spec;
pub mod venv;
