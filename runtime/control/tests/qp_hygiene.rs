//! The expansion of `qp_layout!` names everything by absolute path: it compiles, warning-free,
//! in a module that shadows the prelude names it could otherwise pick up.

#![deny(warnings)]
#![allow(non_camel_case_types, dead_code)]

mod shadowed {
    // Shadow prelude items and primitive-looking names the expansion must not rely on.
    struct Vec;
    struct Option;
    struct Result;
    struct Some;
    struct Ok;
    struct Default;
    struct Clone;
    struct usize;
    struct f64;
    struct SMatrix;
    struct nalgebra;
    struct clarabel;

    smooth_mpc_control::qp_layout! { name = Shadowed, nx = 2, nu = 1, horizon = 3, input = feedback, initial = cone }

    pub fn dims() -> (::core::primitive::usize, ::core::primitive::usize) {
        (Shadowed::N_VAR, Shadowed::N_CON)
    }
}

#[test]
fn expansion_is_hygienic() {
    let (n_var, n_con) = shadowed::dims();
    assert_eq!(n_var, (2 + 1) * 3 + 2 + 1); // stages of (x, v), x_N, the slack
    assert!(n_con > 0);
}
