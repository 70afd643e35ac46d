//! The model's DynamicsModel implementation as straight-line code: f, its Jacobians (sparse
//! where the pattern allows), the Hessians, the endpoint and its Jacobian.

use super::*;

/// f, ∂f/∂x, ∂f/∂u, the Hessians, the endpoint and its Jacobian as straight-line code.
pub(super) fn functions(o: &ModelOutput<'_>, fns: &Functions<'_>) -> TokenStream {
    let fields = param_fields(o.spec);
    let Functions {
        f,
        jac_x: jx,
        jac_u: ju,
        hessians: hs,
        endpoint: ep,
        endpoint_jac: ej,
    } = fns;
    let p_in = |nz: usize| {
        let fld = &fields[nz];
        quote!(p.#fld)
    };
    let store_mat = store_matrix;
    let xup: [&dyn Fn(usize) -> TokenStream; 3] = [&x_arg, &u_arg, &p_in];
    let xp: [&dyn Fn(usize) -> TokenStream; 2] = [&x_arg, &p_in];

    let f_body = body(f, &xup, &store_mat(&f.outputs[0]));
    let jx_body = body(jx, &xup, &store_mat(&jx.outputs[0]));
    let ju_body = body(ju, &xup, &store_mat(&ju.outputs[0]));
    let ep_body = body(ep, &xp, &store_mat(&ep.outputs[0]));
    let ej_body = body(ej, &xp, &store_mat(&ej.outputs[0]));
    let h_entries: Vec<Vec<(usize, usize)>> = hs.outputs.iter().map(|sp| sp.entries()).collect();
    let w_store = |out: usize, nz: usize, v: &TokenStream| {
        let (r, c) = h_entries[out][nz];
        let (o, r, c) = (usize_lit(out), usize_lit(r), usize_lit(c));
        quote!(out[(#r, #c)] += w[#o] * #v;)
    };
    let wh_body = body(hs, &xup, &w_store);
    let jxt = jac_x_times(&jx.outputs[0]);
    let (f_out, jx_out, ju_out, ep_out, ej_out) = (
        out_binding(quote!(SVector::<f64, NX>), f.outputs[0].nnz()),
        out_binding(quote!(SMatrix::<f64, NX, NX>), jx.outputs[0].nnz()),
        out_binding(quote!(SMatrix::<f64, NX, NU>), ju.outputs[0].nnz()),
        out_binding(quote!(SVector::<f64, NPOS>), ep.outputs[0].nnz()),
        out_binding(quote!(SMatrix::<f64, NPOS, NX>), ej.outputs[0].nnz()),
    );
    let wh_out = out_binding(
        quote!(SMatrix::<f64, NZ, NZ>),
        hs.outputs.iter().map(crate::ir::Sparsity::nnz).sum(),
    );
    quote! {
        /// Continuous nominal dynamics ẋ = f(x, u) (Eq. 3).
        #[must_use]
        #[inline]
        pub fn f(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &Params) -> SVector<f64, NX> {
            #f_out
            #f_body
            out
        }

        /// A = ∂f/∂x at (x, u) (Eq. 5).
        #[must_use]
        #[inline]
        pub fn jac_x(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &Params) -> SMatrix<f64, NX, NX> {
            #jx_out
            #jx_body
            out
        }

        /// B = ∂f/∂u at (x, u) (Eq. 5).
        #[must_use]
        #[inline]
        pub fn jac_u(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &Params) -> SMatrix<f64, NX, NU> {
            #ju_out
            #ju_body
            out
        }

        #jxt

        /// Hessians ∇²fᵢ in z = (x, u), one per state (Eq. 6): [`weighted_hessian`] at each
        /// unit weight (one expression graph for both).
        #[must_use]
        pub fn hessians(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &Params) -> [SMatrix<f64, NZ, NZ>; NX] {
            ::core::array::from_fn(|i| weighted_hessian(x, u, &SVector::<f64, NX>::from_fn(|j, _| if j == i { 1.0 } else { 0.0 }), p))
        }

        /// Σᵢ wᵢ ∇²fᵢ in z = (x, u): the Hessians weighted in one pass (the curvature of
        /// wᵀf, from which the SQP builds its Lagrangian Hessian).
        #[must_use]
        #[inline]
        pub fn weighted_hessian(x: &SVector<f64, NX>, u: &SVector<f64, NU>, w: &SVector<f64, NX>, p: &Params) -> SMatrix<f64, NZ, NZ> {
            #wh_out
            #wh_body
            out
        }

        /// Endpoint position from the state (forward kinematics).
        #[must_use]
        pub fn endpoint(x: &SVector<f64, NX>, p: &Params) -> SVector<f64, NPOS> {
            #ep_out
            #ep_body
            out
        }

        /// ∂endpoint/∂x.
        #[must_use]
        pub fn endpoint_jac(x: &SVector<f64, NX>, p: &Params) -> SMatrix<f64, NPOS, NX> {
            #ej_out
            #ej_body
            out
        }
    }
}

/// `let out = T::zeros();`, `mut` where `nnz` structural nonzeros are written into it (a
/// function that is identically zero, e.g. ∂f/∂x of x' = u, writes none: a `mut` binding
/// would be an `unused_mut` warning in the user's crate).
fn out_binding(ty: TokenStream, nnz: usize) -> TokenStream {
    if nnz > 0 {
        quote!(let mut out = #ty::zeros();)
    } else {
        quote!(let out = #ty::zeros();)
    }
}

/// Whether the RK4 sensitivities multiply by ∂f/∂x through its structural nonzeros
/// ([`jac_x_times`]): where at most half the entries are nonzero; a denser Jacobian keeps
/// nalgebra's vectorised dense product (the trait's default).
fn sparse_jac_x(sp: &crate::ir::Sparsity) -> bool {
    2 * sp.nnz() <= sp.rows * sp.cols
}

/// `jac_x_times`, (∂f/∂x)·S through the structural nonzeros of ∂f/∂x alone: each entry of
/// the product the sum of its row's nonzero terms in the order of the columns, which is
/// the dense product's order without its terms that are zero by structure, so the same
/// values (to the sign of a zero). Nothing for a dense Jacobian ([`sparse_jac_x`]).
fn jac_x_times(sp: &crate::ir::Sparsity) -> TokenStream {
    if !sparse_jac_x(sp) {
        return TokenStream::new();
    }
    let mut rows: Vec<Vec<usize>> = vec![Vec::new(); sp.rows];
    for (r, c) in sp.entries() {
        rows[r].push(c);
    }
    for cols in &mut rows {
        cols.sort_unstable();
    }
    let stmts = rows
        .iter()
        .enumerate()
        .filter(|(_, cols)| !cols.is_empty())
        .map(|(r, cols)| {
            let rl = usize_lit(r);
            let terms = cols.iter().map(|&c| {
                let cl = usize_lit(c);
                quote!(a[(#rl, #cl)] * s[(#cl, j)])
            });
            quote!(out[(#rl, j)] = #(#terms)+*;)
        });
    let out = out_binding(quote!(SMatrix::<f64, NX, K>), sp.nnz());
    quote! {
        /// (∂f/∂x)·S for `a` = [`jac_x`] at some point: the sums over its structural nonzeros
        /// alone, in the dense product's order (the same values to the sign of a zero); what
        /// every RK4 stage's sensitivities need.
        #[must_use]
        #[inline]
        pub fn jac_x_times<const K: usize>(a: &SMatrix<f64, NX, NX>, s: &SMatrix<f64, NX, K>) -> SMatrix<f64, NX, K> {
            #out
            for j in 0..K {
                #(#stmts)*
            }
            out
        }
    }
}

/// `Model` implementing `DynamicsModel`, the model's `qp_layout!` shorthand and `INFO`.
pub(super) fn model_type(
    o: &ModelOutput<'_>,
    fns: &Functions<'_>,
    constraint_impl: &TokenStream,
) -> TokenStream {
    let s = o.spec;
    let jxt = if sparse_jac_x(&fns.jac_x.outputs[0]) {
        quote! {
            #[inline]
            fn jac_x_times<const K: usize>(a: &SMatrix<f64, NX, NX>, s: &SMatrix<f64, NX, K>) -> SMatrix<f64, NX, K> {
                jac_x_times(a, s)
            }
        }
    } else {
        TokenStream::new()
    };
    let name = &s.name;
    let nx_l = usize_lit(s.nx());
    let nu_l = usize_lit(s.nu());
    let param_vals: Vec<TokenStream> = s.parameters.iter().map(|(_, v)| float(*v)).collect();
    let description = s.description.trim();
    let casadi = &o.ir.casadi;
    let mac = format_ident!("{}_qp_layout", name);
    let mac_doc = format!(
        " `qp_layout!` with this model's dims filled in: `{name}_qp_layout!(name = MyQp, horizon = {})` (see `macros/README.md`).",
        s.horizon
    );
    quote! {
        /// This model as a type, for code generic over models ([`smooth_mpc_control::model::DynamicsModel`]),
        /// evaluated at [`Params::NOMINAL`].
        #[derive(Debug, Clone, Copy, Default)]
        pub struct Model;

        impl ::smooth_mpc_control::model::DynamicsModel<NX, NU, NPOS> for Model {
            const NAME: &'static str = NAME;
            const SAMPLE_PERIOD: f64 = SAMPLE_PERIOD;
            const N_HORIZON: usize = N_HORIZON;
            const STATE_NAMES: [&'static str; NX] = STATE_NAMES;
            const INPUT_NAMES: [&'static str; NU] = INPUT_NAMES;
            const STATE_MIN: [f64; NX] = STATE_MIN;
            const STATE_MAX: [f64; NX] = STATE_MAX;
            const INPUT_MIN: [f64; NU] = INPUT_MIN;
            const INPUT_MAX: [f64; NU] = INPUT_MAX;
            const STATE_WEIGHTS: [Option<f64>; NX] = STATE_WEIGHTS;
            const INPUT_WEIGHTS: [Option<f64>; NU] = INPUT_WEIGHTS;
            const DISTURBANCE_BOUND: f64 = DISTURBANCE_BOUND;
            const POSITION_STATES: Option<[usize; NPOS]> = POSITION_STATES;
            const INITIAL_STATE: [f64; NX] = INITIAL_STATE;
            const SAFE_INPUT: [f64; NU] = SAFE_INPUT;
            const BOUNDS: ::smooth_mpc_control::model::ModelBounds = BOUNDS;
            const TASKS: &'static [::smooth_mpc_control::model::NamedTask] = TASKS;
            const INACTIVE_STATE_BOUNDS: [bool; NX] = INACTIVE_STATE_BOUNDS;
            #[inline]
            fn f(x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SVector<f64, NX> {
                f(x, u, &Params::NOMINAL)
            }
            #[inline]
            fn jac_x(x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SMatrix<f64, NX, NX> {
                jac_x(x, u, &Params::NOMINAL)
            }
            #[inline]
            fn jac_u(x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> SMatrix<f64, NX, NU> {
                jac_u(x, u, &Params::NOMINAL)
            }
            #jxt
            fn endpoint(x: &SVector<f64, NX>) -> SVector<f64, NPOS> {
                endpoint(x, &Params::NOMINAL)
            }
            fn endpoint_jac(x: &SVector<f64, NX>) -> SMatrix<f64, NPOS, NX> {
                endpoint_jac(x, &Params::NOMINAL)
            }
            #[inline]
            fn weighted_hessian(
                x: &SVector<f64, NX>,
                u: &SVector<f64, NU>,
                w: &SVector<f64, NX>,
            ) -> Option<::smooth_mpc_control::model::WeightedHessian<NX, NU>> {
                let m = weighted_hessian(x, u, w, &Params::NOMINAL);
                Some(::smooth_mpc_control::model::WeightedHessian {
                    xx: m.fixed_view::<NX, NX>(0, 0).into_owned(),
                    ux: m.fixed_view::<NU, NX>(NX, 0).into_owned(),
                    uu: m.fixed_view::<NU, NU>(NX, NX).into_owned(),
                })
            }
            #constraint_impl
        }

        /// The smooth controller of this model on run-time layouts:
        /// `Smooth::for_model(task, SmoothSettings::for_model::<Model, _, _, _>())`.
        pub type Smooth = ::smooth_mpc_control::SmoothController<Model, NX, NU, NPOS>;
        /// The ideal controller of this model: `Ideal::for_model(task, IdealSettings::for_model::<Model, _, _, _>())`.
        pub type Ideal = ::smooth_mpc_control::IdealController<Model, NX, NU, NPOS>;
        /// The time-triggered controller of this model.
        pub type TimeTriggered = ::smooth_mpc_control::TimeTriggeredController<Model, NX, NU, NPOS>;

        #[doc = #mac_doc]
        #[macro_export]
        macro_rules! #mac {
            ($($arg:tt)*) => { ::smooth_mpc_control::qp_layout! { nx = #nx_l, nu = #nu_l, $($arg)* } };
        }

        /// Run-time description of this model, for listings and dynamic dispatch.
        pub static INFO: ::smooth_mpc_control::model::ModelInfo = ::smooth_mpc_control::model::ModelInfo {
            name: NAME,
            description: #description,
            casadi_version: #casadi,
            nx: NX,
            nu: NU,
            np: NP,
            npos: NPOS,
            sample_period: SAMPLE_PERIOD,
            horizon: N_HORIZON,
            state_names: &STATE_NAMES,
            input_names: &INPUT_NAMES,
            param_names: &PARAM_NAMES,
            param_values: &[#(#param_vals),*],
            state_min: &STATE_MIN,
            state_max: &STATE_MAX,
            input_min: &INPUT_MIN,
            input_max: &INPUT_MAX,
            disturbance_bound: DISTURBANCE_BOUND,
            bounds: BOUNDS,
            tasks: TASKS,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ir::Sparsity;

    /// ∂f/∂x of a kinematic model (x' = u) has no structural nonzero: its product with the
    /// RK4 sensitivities writes nothing, so its `out` is not `mut` (an `unused_mut` warning
    /// in the user's crate), while a Jacobian with a nonzero keeps `mut`.
    #[test]
    fn an_identically_zero_function_binds_its_output_without_mut() {
        let zero = Sparsity {
            rows: 2,
            cols: 2,
            colind: vec![0, 0, 0],
            row: vec![],
        };
        let one = Sparsity {
            rows: 2,
            cols: 2,
            colind: vec![0, 1, 1],
            row: vec![1],
        };
        let text = |t: TokenStream| t.to_string();
        assert!(!text(jac_x_times(&zero)).contains("let mut out"));
        assert!(text(jac_x_times(&zero)).contains("let out"));
        assert!(text(jac_x_times(&one)).contains("let mut out"));
        assert_eq!(
            text(out_binding(quote!(SVector::<f64, NX>), 0)),
            text(quote!(let out = SVector::<f64, NX>::zeros();))
        );
    }
}
