//! The model's named constraints and online parameters as code: `N_PATH`, `N_TERMINAL`,
//! their [`ConstraintInfo`](smooth_mpc_control::model::ConstraintInfo) tables, `path`,
//! `path_jac`, `terminal`, `terminal_jac` (straight-line code from the IR), `with_online`,
//! and the `DynamicsModel` items that read them. Nothing for a model without any.

use super::*;
use crate::constraints::{Certified, GradientBound, ModelConstraints};

fn gradient_bound(b: &GradientBound) -> TokenStream {
    let (c, s) = (float(b.certified), float(b.sampled));
    quote!(::smooth_mpc_control::model::CertifiedBound { certified: #c, sampled: #s })
}

fn info(c: &Certified) -> TokenStream {
    let name = &c.name;
    let soft = match c.soft {
        None => quote!(None),
        Some((l1, l2)) => {
            let (l1, l2) = (float(l1), float(l2));
            quote!(Some(::smooth_mpc_control::model::SoftWeights { l1: #l1, l2: #l2 }))
        }
    };
    let (linear, input) = (c.linear, c.input);
    let (lx, lu, h) = (
        gradient_bound(&c.lx),
        gradient_bound(&c.lu),
        gradient_bound(&c.curvature),
    );
    quote! {
        ::smooth_mpc_control::model::ConstraintInfo {
            name: #name,
            soft: #soft,
            linear: #linear,
            reads_input: #input,
            lipschitz_x: #lx,
            lipschitz_u: #lu,
            curvature: #h,
        }
    }
}

/// The module items and the `DynamicsModel` impl items of the constraints and online
/// parameters (both empty for a model with neither).
pub(super) fn items(o: &ModelOutput<'_>) -> Result<(TokenStream, TokenStream), EmitError> {
    let s = o.spec;
    let c: &ModelConstraints = o.constraints;
    let mut module = TokenStream::new();
    let mut trait_items = TokenStream::new();
    let fields = param_fields(s);
    if !s.online.is_empty() {
        let entries = s.online.iter().map(|p| {
            let (name, v, lo, hi) = (
                &p.name,
                float(s.parameters[p.index].1),
                float(p.min),
                float(p.max),
            );
            quote!(::smooth_mpc_control::model::OnlineParam { name: #name, nominal: #v, min: #lo, max: #hi })
        });
        let sets = s.online.iter().map(|p| {
            let fld = &fields[p.index];
            quote!(|q: &mut Params, v: f64| q.#fld = v)
        });
        let n_online = usize_lit(s.online.len());
        module.extend(quote! {
            /// The online parameters (model.yaml's `{value, online: [lo, hi]}`), in the order
            /// of [`with_online`]'s slice: the constraints' bounds hold over their ranges.
            pub const ONLINE_PARAMS: &[::smooth_mpc_control::model::OnlineParam] = &[#(#entries),*];

            /// [`Params::NOMINAL`] with the online parameters set from `p` ([`ONLINE_PARAMS`]
            /// order; a missing one keeps its nominal value).
            #[must_use]
            pub fn with_online(p: &[f64]) -> Params {
                let mut q = Params::NOMINAL;
                let set: [fn(&mut Params, f64); #n_online] = [#(#sets),*];
                for (v, set) in p.iter().zip(set) {
                    set(&mut q, *v);
                }
                q
            }
        });
        trait_items.extend(quote! {
            const ONLINE_PARAMS: &'static [::smooth_mpc_control::model::OnlineParam] = ONLINE_PARAMS;
        });
    }
    let params_of = if s.online.is_empty() {
        quote!(let q = Params::NOMINAL; let _ = p;)
    } else {
        quote!(let q = with_online(p);)
    };
    let p_in = |nz: usize| {
        let fld = &fields[nz];
        quote!(p.#fld)
    };
    let xup: [&dyn Fn(usize) -> TokenStream; 3] = [&x_arg, &u_arg, &p_in];
    let xp: [&dyn Fn(usize) -> TokenStream; 2] = [&x_arg, &p_in];
    let store = store_matrix;
    // A two-output Jacobian (∂g/∂x, ∂g/∂u) written into a pair.
    let store_pair = |a: &crate::ir::Sparsity, b: &crate::ir::Sparsity| {
        let (ea, eb) = (a.entries(), b.entries());
        move |out: usize, nz: usize, v: &TokenStream| {
            let (r, c) = if out == 0 { ea[nz] } else { eb[nz] };
            let (r, c) = (usize_lit(r), usize_lit(c));
            if out == 0 {
                quote!(out.0[(#r, #c)] = #v;)
            } else {
                quote!(out.1[(#r, #c)] = #v;)
            }
        }
    };
    if !c.path.is_empty() {
        let g = o.ir.function("path", 1)?;
        let jac = o.ir.function("path_jac", 2)?;
        let n = usize_lit(c.path.len());
        let infos = c.path.iter().map(info);
        let g_body = body(g, &xup, &store(&g.outputs[0]));
        let j_body = body(jac, &xup, &store_pair(&jac.outputs[0], &jac.outputs[1]));
        let g_mut = if g.outputs[0].nnz() > 0 {
            quote!(mut)
        } else {
            quote!()
        };
        let j_mut = if jac.outputs[0].nnz() + jac.outputs[1].nnz() > 0 {
            quote!(mut)
        } else {
            quote!()
        };
        module.extend(quote! {
            /// Number of path constraints g(x, u, p) ≤ 0 (model.py's `path_constraints`).
            pub const N_PATH: usize = #n;
            /// The path constraints, in row order: hard or soft, linear or not, and their
            /// certified gradient bounds over X × U × P.
            pub const PATH_CONSTRAINTS: [::smooth_mpc_control::model::ConstraintInfo; N_PATH] = [#(#infos),*];

            /// The path constraints g(x, u, p), one row each (g ≤ 0 is feasible).
            #[must_use]
            pub fn path(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &Params) -> SVector<f64, N_PATH> {
                let #g_mut out = SVector::<f64, N_PATH>::zeros();
                #g_body
                out
            }

            /// (∂g/∂x, ∂g/∂u) of the path constraints.
            #[must_use]
            pub fn path_jac(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &Params) -> (SMatrix<f64, N_PATH, NX>, SMatrix<f64, N_PATH, NU>) {
                let #j_mut out = (SMatrix::<f64, N_PATH, NX>::zeros(), SMatrix::<f64, N_PATH, NU>::zeros());
                #j_body
                out
            }
        });
        trait_items.extend(quote! {
            const PATH_CONSTRAINTS: &'static [::smooth_mpc_control::model::ConstraintInfo] = &PATH_CONSTRAINTS;
            #[inline]
            fn path(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &[f64], out: &mut [f64]) {
                #params_of
                for (o, v) in out.iter_mut().zip(path(x, u, &q).iter()) {
                    *o = *v;
                }
            }
            #[inline]
            fn path_jacobians(
                x: &SVector<f64, NX>,
                u: &SVector<f64, NU>,
                p: &[f64],
                gx: &mut [SVector<f64, NX>],
                gu: &mut [SVector<f64, NU>],
            ) {
                #params_of
                let (jx, ju) = path_jac(x, u, &q);
                for (i, r) in gx.iter_mut().enumerate().take(N_PATH) {
                    *r = jx.row(i).transpose();
                }
                for (i, r) in gu.iter_mut().enumerate().take(N_PATH) {
                    *r = ju.row(i).transpose();
                }
            }
        });
    }
    if !c.terminal.is_empty() {
        let g = o.ir.function("terminal", 1)?;
        let jac = o.ir.function("terminal_jac", 1)?;
        let n = usize_lit(c.terminal.len());
        let infos = c.terminal.iter().map(info);
        let g_body = body(g, &xp, &store(&g.outputs[0]));
        let j_body = body(jac, &xp, &store(&jac.outputs[0]));
        let g_mut = if g.outputs[0].nnz() > 0 {
            quote!(mut)
        } else {
            quote!()
        };
        let j_mut = if jac.outputs[0].nnz() > 0 {
            quote!(mut)
        } else {
            quote!()
        };
        module.extend(quote! {
            /// Number of terminal constraints g_N(x, p) ≤ 0 (model.py's `terminal_constraints`).
            pub const N_TERMINAL: usize = #n;
            /// The terminal constraints, in row order.
            pub const TERMINAL_CONSTRAINTS: [::smooth_mpc_control::model::ConstraintInfo; N_TERMINAL] = [#(#infos),*];

            /// The terminal constraints g_N(x, p), one row each.
            #[must_use]
            pub fn terminal(x: &SVector<f64, NX>, p: &Params) -> SVector<f64, N_TERMINAL> {
                let #g_mut out = SVector::<f64, N_TERMINAL>::zeros();
                #g_body
                out
            }

            /// ∂g_N/∂x of the terminal constraints.
            #[must_use]
            pub fn terminal_jac(x: &SVector<f64, NX>, p: &Params) -> SMatrix<f64, N_TERMINAL, NX> {
                let #j_mut out = SMatrix::<f64, N_TERMINAL, NX>::zeros();
                #j_body
                out
            }
        });
        trait_items.extend(quote! {
            const TERMINAL_CONSTRAINTS: &'static [::smooth_mpc_control::model::ConstraintInfo] = &TERMINAL_CONSTRAINTS;
            #[inline]
            fn terminal(x: &SVector<f64, NX>, p: &[f64], out: &mut [f64]) {
                #params_of
                for (o, v) in out.iter_mut().zip(terminal(x, &q).iter()) {
                    *o = *v;
                }
            }
            #[inline]
            fn terminal_jacobians(x: &SVector<f64, NX>, p: &[f64], gx: &mut [SVector<f64, NX>]) {
                #params_of
                let jx = terminal_jac(x, &q);
                for (i, r) in gx.iter_mut().enumerate().take(N_TERMINAL) {
                    *r = jx.row(i).transpose();
                }
            }
        });
    }
    Ok((module, trait_items))
}
