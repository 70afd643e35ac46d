//! The sparse QP of OCP 2 (Eq. 31–32), specialised for (nx, nu, N) at build time.
//!
//! The layout is the contract documented in `smooth_mpc_control::qp` (which also holds
//! the run-time reference assembler); in short:
//!
//! * variables `z = (x₀, v₀, x₁, v₁, …, x_{N−1}, v_{N−1}, x_N [, σ])`;
//! * rows grouped by cone: zero cone (`x₀ = x̂` if `initial = equality`, then the
//!   dynamics `x_{k+1} − Ā_k x_k − B_k v_k = c_k`), nonnegative cone (state bounds of
//!   stages 1..N, upper then lower per bounded state; input bounds of stages 0..N−1; `σ ≥ 0`),
//!   the initial-set cone `‖x₀ − x̂‖ ≤ r` (if `initial = cone`), the terminal cone
//!   `‖L(x_N − x^T)‖ ≤ ε + σ` (if `terminal = ellipsoid`);
//! * `P` upper triangle: stage cost `‖x_k − r_k‖²_Q + ‖ū_k‖²_R`, terminal `‖x_N − x^T‖²_P`,
//!   scaled by 2 for Clarabel's `½zᵀPz`; `ū = v` (`input = nominal`) or `ū = K x + v`
//!   (`input = feedback`, Ā = A + BK).

//!
//! Files: `parse.rs` (the syntax), `validate.rs` (spanned semantic checks → [`Named`], the runtime's own
//! [`Ocp2Structure`] and the type's name),
//! `layout.rs` (the P/A patterns with each entry's source, placed by the structure's
//! own row and column bookkeeping),
//! `expand.rs` (the tokens of the type and its `fill`).

mod expand;
mod layout;
mod parse;
mod validate;

pub use expand::{emit, expand};
pub use layout::{Named, patterns};
pub use smooth_mpc_ocp_structure::{Ocp2Structure, Sizes};
pub use validate::{MAX_DIM, MAX_HORIZON};

#[cfg(test)]
mod tests {
    use super::*;
    use proc_macro2::Span;
    use quote::quote;

    fn structure(src: &str) -> syn::Result<Ocp2Structure> {
        let input: parse::Input = syn::parse_str(src)?;
        validate::validate(&input, Span::call_site()).map(|n| n.structure)
    }

    /// The smallest problem, derived by hand from the layout contract.
    #[test]
    fn one_state_one_input_one_stage_by_hand() {
        let s = structure("name = T, nx = 1, nu = 1, horizon = 1").expect("valid");
        let sz = s.sizes();
        assert_eq!((sz.n_var, sz.n_zero, sz.n_nonneg, sz.n_con), (4, 2, 5, 9));
        let (p, a) = patterns(&s);
        // z = (x0, v0, x1, sigma); rows: x0 = x̂ | dynamics | x1 ≤, −x1 ≤ | v0 ≤, −v0 ≤ | σ ≥ 0 | SOC(σ, L x1).
        assert_eq!(a.colptr, [0, 2, 5, 9, 11]);
        assert_eq!(a.rowind, [0, 1, 1, 4, 5, 1, 2, 3, 8, 6, 7]);
        assert_eq!(p.colptr, [0, 1, 2, 3, 3]);
        assert_eq!(p.rowind, [0, 1, 2]);
    }

    #[test]
    fn feedback_couples_state_and_input_blocks() {
        let s =
            structure("name = T, nx = 2, nu = 1, horizon = 2, input = feedback, terminal = none")
                .expect("valid");
        let (p, a) = patterns(&s);
        // Column v0 of P holds x0's two rows and its own diagonal.
        assert_eq!(&p.rowind[p.colptr[2]..p.colptr[3]], &[0, 1, 2]);
        // Column x0 of A: the initial equality, the dynamics (2 rows), then K on both
        // input-bound rows of stage 0.
        assert_eq!(a.colptr[1] - a.colptr[0], 1 + 2 + 2);
    }

    #[test]
    fn expansion_of_bad_input_is_a_compile_error() {
        let out = expand(quote!(name = T, nx = 5, nu = 3, horizon = 30, m = 4)).to_string();
        assert!(
            out.contains("compile_error") && out.contains("`m` is not a layout parameter"),
            "{out}"
        );
        let out = expand(quote!(name = T, nx = 5)).to_string();
        assert!(
            out.contains("missing `nu`") && out.contains("missing `horizon`"),
            "{out}"
        );
    }

    #[test]
    fn expansion_defines_the_type_with_a_loop_over_stages() {
        let out = expand(quote!(name = ArmQp, nx = 5, nu = 3, horizon = 30)).to_string();
        assert!(out.contains("pub struct ArmQp"));
        assert!(
            out.contains("for k in 1usize .. 30usize") || out.contains("for k in 1 .. 30"),
            "{out}"
        );
        // The code stays small: the stage body is emitted once, not 30 times.
        assert!(out.len() < 120_000, "expansion is {} bytes", out.len());
    }
}
