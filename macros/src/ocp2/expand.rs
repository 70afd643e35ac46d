//! The tokens of one `qp_layout!` invocation: the type, its constants and patterns, and the
//! allocation-free `fill` (stage 0 and the tail straight-line, stages 1..N one loop).

use proc_macro2::{Span, TokenStream};
use quote::{format_ident, quote};

use super::layout::{Entries, Named, Sourced, Src, to_csc};
use super::{parse, validate};
use crate::{float, index};
use smooth_mpc_ocp_structure::{Ocp2Structure, Sizes};

/// Emits the writes of `values[range]` for one stage template. `base` is the offset
/// expression of the first nonzero of the range.
fn writes(buf: &syn::Ident, src: &[Src], base: &TokenStream, feedback: bool) -> TokenStream {
    let w = src.iter().enumerate().map(|(t, s)| {
        let t = index(t);
        let v = s.tokens(feedback);
        quote!(#buf[#base + #t] = #v;)
    });
    quote!(#(#w)*)
}

/// The fill code of one matrix: stage 0 alone, stages `first..n` as one loop over a
/// periodic template (checked here), the rest alone. `cols_of(k)` is the first column of stage k.
fn stage_fill(
    s: &Ocp2Structure,
    m: &Sourced,
    buf: &syn::Ident,
    first_loop_stage: usize,
    prelude: &TokenStream,
) -> syn::Result<TokenStream> {
    let col = |k: usize| s.x_col(k);
    let range = |k: usize| m.csc.colptr[col(k)]..m.csc.colptr[col(k + 1)];
    let mut out = Vec::new();
    for k in 0..first_loop_stage.min(s.n) {
        let r = range(k);
        let base = index(r.start);
        let body = writes(buf, &m.src[r], &quote!(#base), s.feedback);
        let kk = index(k);
        out.push(quote!({ let k: ::core::primitive::usize = #kk; #prelude #body }));
    }
    if first_loop_stage < s.n {
        let t0 = range(first_loop_stage);
        let len = t0.len();
        let template: Vec<(Src, isize)> = m.src[t0.clone()]
            .iter()
            .map(|x| x.relative(first_loop_stage))
            .collect();
        for k in first_loop_stage + 1..s.n {
            let r = range(k);
            let this: Vec<(Src, isize)> = m.src[r.clone()].iter().map(|x| x.relative(k)).collect();
            if r.len() != len
                || this != template
                || r.start != t0.start + (k - first_loop_stage) * len
            {
                return Err(syn::Error::new(
                    Span::call_site(),
                    format!("internal: stage {k} of the layout is not periodic"),
                ));
            }
        }
        if template.iter().any(|&(_, d)| d != 0) {
            return Err(syn::Error::new(
                Span::call_site(),
                "internal: a stage reads another stage's data",
            ));
        }
        let (start, len_l, f, n) = (
            index(t0.start),
            index(len),
            index(first_loop_stage),
            index(s.n),
        );
        let body = writes(buf, &m.src[t0], &quote!(base), s.feedback);
        out.push(quote! {
            for k in #f..#n {
                let base = #start + (k - #f) * #len_l;
                #prelude
                #body
            }
        });
    }
    let tail = m.csc.colptr[col(s.n)]..m.csc.rowind.len();
    let base = index(tail.start);
    let kk = index(s.n);
    let body = writes(buf, &m.src[tail], &quote!(#base), s.feedback);
    out.push(quote!({ let k: ::core::primitive::usize = #kk; let _ = k; #body }));
    Ok(quote!(#(#out)*))
}

/// Parses, validates and expands one invocation (the proc-macro calls this).
pub fn expand(input: TokenStream) -> TokenStream {
    let parsed = match syn::parse2::<parse::Input>(input) {
        Ok(p) => p,
        Err(e) => return e.to_compile_error(),
    };
    match validate::validate(&parsed, Span::call_site()).and_then(|s| emit(&s)) {
        Ok(ts) => ts,
        Err(e) => e.to_compile_error(),
    }
}

/// Emits the type for a validated structure.
///
/// # Errors
/// Only on an internal inconsistency of the layout (a bug), as a compile error.
pub fn emit(named: &Named) -> syn::Result<TokenStream> {
    let s = &named.structure;
    let sz = s.sizes();
    let p = to_csc(sz.n_var, sz.n_var, s.p_entries());
    let a = to_csc(sz.n_con, sz.n_var, s.a_entries());
    let rt = quote!(::smooth_mpc_control);
    let name = &named.name;
    let (nx, nu, n) = (index(s.nx), index(s.nu), index(s.n));
    let (n_var, n_con, p_nnz, a_nnz) = (
        index(sz.n_var),
        index(sz.n_con),
        index(p.csc.rowind.len()),
        index(a.csc.rowind.len()),
    );
    let arr = |v: &[usize]| {
        let items = v.iter().map(|&x| index(x));
        quote!([#(#items),*])
    };
    let (pcp, pri, acp, ari) = (
        arr(&p.csc.colptr),
        arr(&p.csc.rowind),
        arr(&a.csc.colptr),
        arr(&a.csc.rowind),
    );
    let (n_pcp, n_acp) = (index(p.csc.colptr.len()), index(a.csc.colptr.len()));
    let na = quote!(#rt::__private::nalgebra);
    let us = quote!(::core::primitive::usize);
    let fl = quote!(::core::primitive::f64);

    let (a_prelude, p_prelude) = match s.feedback {
        false => (quote!(), quote!()),
        true => (
            quote!(let abar = d.a[k] + d.b[k] * d.k[k];),
            quote! {
                let rk = #na::SMatrix::<::core::primitive::f64, #nu, #nx>::from_fn(|j, i| d.r[j] * d.k[k][(j, i)]);
                let hxx = d.k[k].transpose() * rk;
            },
        ),
    };
    let a_buf = format_ident!("a_values");
    let p_buf = format_ident!("p_values");
    // A: stage 0 differs (initial constraint, no state bounds); stages 1..N are periodic.
    let a_fill = stage_fill(s, &a, &a_buf, 1, &a_prelude)?;
    // P: every stage 0..N has the same template.
    let p_fill = stage_fill(s, &p, &p_buf, 0, &p_prelude)?;

    // q and b: plain loops over stages.
    let stage_l = index(s.stage());
    let xn_col = index(s.x_col(s.n));
    let sigma = if s.terminal_slack {
        let c = index(s.sigma_col());
        quote!(self.q_values[#c] = d.slack_weight;)
    } else {
        quote!()
    };
    let init_eq = if !s.initial_cone {
        quote!(for i in 0..#nx { self.b_values[i] = d.x_hat[i]; })
    } else {
        quote!()
    };
    let dyn0 = index(s.dyn_row(0));
    let xb: Vec<TokenStream> = s
        .state_bounds
        .iter()
        .enumerate()
        .map(|(t, &i)| {
            let (t2, i) = (index(2 * t), index(i));
            quote!(self.b_values[row + #t2] = d.x_max[k][#i]; self.b_values[row + #t2 + 1] = -d.x_min[k][#i];)
        })
        .collect();
    let ub: Vec<TokenStream> = s
        .input_bounds
        .iter()
        .enumerate()
        .map(|(t, &j)| {
            let (t2, j) = (index(2 * t), index(j));
            quote!(self.b_values[row + #t2] = d.u_max[k][#j]; self.b_values[row + #t2 + 1] = -d.u_min[k][#j];)
        })
        .collect();
    let (xb0, xbw) = (index(s.xb_row(1)), index(2 * s.state_bounds.len()));
    let (ub0, ubw) = (index(s.ub_row(0)), index(2 * s.input_bounds.len()));
    let slack_b = if s.terminal_slack {
        let r = index(s.slack_row());
        quote!(self.b_values[#r] = 0.0;)
    } else {
        quote!()
    };
    let soc_init = if s.initial_cone {
        let r = index(s.soc_init_row());
        quote! {
            self.b_values[#r] = d.r_init;
            for i in 0..#nx { self.b_values[#r + 1 + i] = d.x_hat[i]; }
        }
    } else {
        quote!()
    };
    let soc_term = if s.terminal {
        let r = index(s.soc_term_row());
        quote! {
            self.b_values[#r] = d.eps;
            let lx = d.terminal_factor * d.x_ref[#n];
            for i in 0..#nx { self.b_values[#r + 1 + i] = lx[i]; }
        }
    } else {
        quote!()
    };
    let cones = cones(s, &sz, &rt);
    let sb = arr(&s.state_bounds);
    let ib = arr(&s.input_bounds);
    let (terminal, slack) = (s.terminal, s.terminal_slack);
    let (initial_cone, feedback) = (s.initial_cone, s.feedback);
    let doc = format!(
        " OCP 2 (Eq. 31–32) as a sparse QP specialised for nx = {}, nu = {}, N = {} (`qp_layout!`).",
        s.nx, s.nu, s.n
    );
    let float_zero = float(0.0);
    let impls = trait_impls(name, &rt, &nx, &nu, &cones);

    Ok(quote! {
        #[doc = #doc]
        ///
        /// Layout: see `smooth_mpc_control::qp`. [`Self::fill`] writes every value in one
        /// pass into buffers allocated by [`Self::new`]; the patterns are constants.
        #[derive(Debug, Clone)]
        pub struct #name {
            p_values: ::std::vec::Vec<#fl>,
            a_values: ::std::vec::Vec<#fl>,
            q_values: ::std::vec::Vec<#fl>,
            b_values: ::std::vec::Vec<#fl>,
        }

        #[allow(clippy::identity_op, clippy::erasing_op, clippy::neg_multiply, clippy::too_many_lines, clippy::unreadable_literal, clippy::approx_constant)]
        impl #name {
            /// States.
            pub const NX: #us = #nx;
            /// Inputs.
            pub const NU: #us = #nu;
            /// Horizon N.
            pub const N: #us = #n;
            /// Variables.
            pub const N_VAR: #us = #n_var;
            /// Constraint rows.
            pub const N_CON: #us = #n_con;
            /// Nonzeros of the upper triangle of P.
            pub const P_NNZ: #us = #p_nnz;
            /// Nonzeros of A.
            pub const A_NNZ: #us = #a_nnz;
            /// Column pointers of P (upper triangle).
            pub const P_COLPTR: [#us; #n_pcp] = #pcp;
            /// Row indices of P.
            pub const P_ROWIND: [#us; #p_nnz] = #pri;
            /// Column pointers of A.
            pub const A_COLPTR: [#us; #n_acp] = #acp;
            /// Row indices of A.
            pub const A_ROWIND: [#us; #a_nnz] = #ari;

            /// Zeroed value buffers (the only allocation; do it at set-up).
            #[must_use]
            pub fn new() -> Self {
                Self {
                    p_values: ::std::vec![#float_zero; Self::P_NNZ],
                    a_values: ::std::vec![#float_zero; Self::A_NNZ],
                    q_values: ::std::vec![#float_zero; Self::N_VAR],
                    b_values: ::std::vec![#float_zero; Self::N_CON],
                }
            }

            /// The structure this type was specialised for (for the reference assembler).
            #[must_use]
            pub fn structure() -> #rt::qp::Ocp2Structure {
                #rt::qp::Ocp2Structure {
                    nx: #nx,
                    nu: #nu,
                    n: #n,
                    state_bounds: ::std::vec::Vec::from(#sb),
                    input_bounds: ::std::vec::Vec::from(#ib),
                    terminal: #terminal,
                    terminal_slack: #slack,
                    initial_cone: #initial_cone,
                    feedback: #feedback,
                    linear: ::std::vec::Vec::new(),
                    stage_costs: false,
                }
            }

            /// Writes P, A, q, b from the stage data, in pattern order, without allocating.
            ///
            /// # Panics
            /// If `d` was not built for this horizon (its per-stage vectors are shorter
            /// than N or N + 1); [`Ocp2Data::new`](#rt::qp::Ocp2Data::new) sizes them.
            pub fn fill(&mut self, d: &#rt::qp::Ocp2Data<#nx, #nu>) {
                let p_values = &mut self.p_values[..];
                #p_fill
                let a_values = &mut self.a_values[..];
                #a_fill
                for k in 0..#n {
                    let col = k * #stage_l;
                    let (gx, gv) = d.input_reference_gradient(k, #feedback);
                    for i in 0..#nx {
                        self.q_values[col + i] = -2.0 * d.q[i] * d.x_ref[k][i] + gx[i];
                    }
                    for j in 0..#nu {
                        self.q_values[col + #nx + j] = gv[j];
                    }
                }
                let px = d.terminal_p * d.x_ref[#n];
                for i in 0..#nx {
                    self.q_values[#xn_col + i] = -2.0 * px[i];
                }
                #sigma
                #init_eq
                for k in 0..#n {
                    for i in 0..#nx {
                        self.b_values[#dyn0 + k * #nx + i] = d.c[k][i];
                    }
                }
                for k in 1..=#n {
                    let row = #xb0 + (k - 1) * #xbw;
                    let _ = row;
                    #(#xb)*
                }
                for k in 0..#n {
                    let row = #ub0 + k * #ubw;
                    let _ = row;
                    #(#ub)*
                }
                #slack_b
                #soc_init
                #soc_term
            }
        }

        #impls
    })
}

/// The cones of the rows, in row order: zero, nonnegative, initial set, terminal set.
fn cones(s: &Ocp2Structure, sz: &Sizes, rt: &TokenStream) -> Vec<TokenStream> {
    let mut c = vec![];
    let nz = index(sz.n_zero);
    c.push(quote!(#rt::__private::clarabel::solver::SupportedConeT::ZeroConeT(#nz)));
    if sz.n_nonneg > 0 {
        let nn = index(sz.n_nonneg);
        c.push(quote!(#rt::__private::clarabel::solver::SupportedConeT::NonnegativeConeT(#nn)));
    }
    let soc = index(s.nx + 1);
    if s.initial_cone {
        c.push(quote!(#rt::__private::clarabel::solver::SupportedConeT::SecondOrderConeT(#soc)));
    }
    if s.terminal {
        c.push(quote!(#rt::__private::clarabel::solver::SupportedConeT::SecondOrderConeT(#soc)));
    }
    c
}

/// `Default`, and the run-time traits (`Ocp2Layout`, `QpProblem`) the solvers take.
fn trait_impls(
    name: &syn::Ident,
    rt: &TokenStream,
    nx: &proc_macro2::Literal,
    nu: &proc_macro2::Literal,
    cones: &[TokenStream],
) -> TokenStream {
    let us = quote!(::core::primitive::usize);
    let fl = quote!(::core::primitive::f64);
    quote! {
        impl ::core::default::Default for #name {
            fn default() -> Self {
                Self::new()
            }
        }

        impl #rt::qp::Ocp2Layout<#nx, #nu> for #name {
            fn fill_from(&mut self, d: &#rt::qp::Ocp2Data<#nx, #nu>) {
                self.fill(d);
            }
            fn layout_structure(&self) -> #rt::qp::Ocp2Structure {
                Self::structure()
            }
        }

        impl #rt::qp::QpProblem for #name {
            fn n_var(&self) -> #us { Self::N_VAR }
            fn n_con(&self) -> #us { Self::N_CON }
            fn p_colptr(&self) -> &[#us] { &Self::P_COLPTR }
            fn p_rowind(&self) -> &[#us] { &Self::P_ROWIND }
            fn a_colptr(&self) -> &[#us] { &Self::A_COLPTR }
            fn a_rowind(&self) -> &[#us] { &Self::A_ROWIND }
            fn p_values(&self) -> &::std::vec::Vec<#fl> { &self.p_values }
            fn a_values(&self) -> &::std::vec::Vec<#fl> { &self.a_values }
            fn q(&self) -> &::std::vec::Vec<#fl> { &self.q_values }
            fn b(&self) -> &::std::vec::Vec<#fl> { &self.b_values }
            fn cones(&self) -> ::std::vec::Vec<#rt::__private::clarabel::solver::SupportedConeT<#fl>> {
                ::std::vec![#(#cones),*]
            }
        }
    }
}
