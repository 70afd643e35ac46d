//! `qp_layout!`: the sparse QP of OCP 2 specialised for (nx, nu, N, m) at build time.
//!
//! A thin shim: parsing, validation (spanned errors) and expansion live in the plain
//! library `smooth-mpc-qp-emit` (`ocp2` module), so they are unit-tested directly and
//! shared with the code generator. See `macros/README.md` for the syntax and an example.

use proc_macro::TokenStream;

/// Defines a type holding the OCP 2 QP for the given structure; see `macros/README.md`.
///
/// ```text
/// smooth_mpc_macros::qp_layout! {
///     name = ArmQp, nx = 5, nu = 3, horizon = 30, m = 4,
///     state_bounds = [2, 3, 4], initial = cone, terminal = ellipsoid,
/// }
/// ```
#[proc_macro]
pub fn qp_layout(input: TokenStream) -> TokenStream {
    smooth_mpc_qp_emit::ocp2::expand(input.into()).into()
}
