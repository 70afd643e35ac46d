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

mod parse;
mod validate;

use proc_macro2::{Span, TokenStream};
use quote::{format_ident, quote};

use crate::{Csc, float, index};

pub use validate::{MAX_DIM, MAX_HORIZON};

/// How the initial state enters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Initial {
    /// `x₀ = x̂` (zero cone).
    Equality,
    /// `‖x₀ − x̂‖₂ ≤ r` (second-order cone): the predicted set of Lemma 3.
    Cone,
}

/// Which input the bounds and the cost act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputMode {
    /// ū = v.
    Nominal,
    /// ū = K x + v (pre-stabilised, Eq. 30).
    Feedback,
}

/// The validated structure of one QP.
#[derive(Debug, Clone)]
pub struct Structure {
    /// Name of the emitted type.
    pub name: syn::Ident,
    /// States.
    pub nx: usize,
    /// Inputs.
    pub nu: usize,
    /// Horizon N.
    pub n: usize,
    /// Bounded states (sorted).
    pub state_bounds: Vec<usize>,
    /// Bounded inputs (sorted).
    pub input_bounds: Vec<usize>,
    /// Terminal ellipsoid as a second-order cone.
    pub terminal: bool,
    /// Exact-penalty slack on the terminal cone.
    pub terminal_slack: bool,
    /// Initial-state constraint.
    pub initial: Initial,
    /// Input parametrisation.
    pub input: InputMode,
}

/// Where an entry's value comes from; `k` is the stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Src {
    One,
    NegOne,
    /// −Ā_k[r, c].
    NegAbar(usize, usize, usize),
    /// −B_k[r, c].
    NegB(usize, usize, usize),
    /// ±K_k[j, i].
    K(usize, usize, usize, bool),
    /// L[r, c] of the terminal factor.
    L(usize, usize),
    /// Stage Hessian x–x block (r ≤ c).
    Hxx(usize, usize, usize),
    /// Stage Hessian x–v block, state i, input j.
    Hxv(usize, usize, usize),
    /// Stage Hessian v–v diagonal.
    Hvv(usize),
    /// Terminal Hessian (r ≤ c).
    Term(usize, usize),
}

impl Src {
    /// The same source with its stage index made relative to `stage` (for periodicity).
    fn relative(self, stage: usize) -> (Src, isize) {
        let d = |k: usize| k as isize - stage as isize;
        match self {
            Src::NegAbar(k, r, c) => (Src::NegAbar(0, r, c), d(k)),
            Src::NegB(k, r, c) => (Src::NegB(0, r, c), d(k)),
            Src::K(k, j, i, s) => (Src::K(0, j, i, s), d(k)),
            Src::Hxx(k, r, c) => (Src::Hxx(0, r, c), d(k)),
            Src::Hxv(k, i, j) => (Src::Hxv(0, i, j), d(k)),
            other => (other, 0),
        }
    }

    fn tokens(self, input: InputMode) -> TokenStream {
        let ix = |v: usize| index(v);
        match self {
            Src::One => quote!(1.0),
            Src::NegOne => quote!(-1.0),
            Src::NegAbar(_, r, c) => {
                let (r, c) = (ix(r), ix(c));
                match input {
                    InputMode::Nominal => quote!(-d.a[k][(#r, #c)]),
                    InputMode::Feedback => quote!(-abar[(#r, #c)]),
                }
            }
            Src::NegB(_, r, c) => {
                let (r, c) = (ix(r), ix(c));
                quote!(-d.b[k][(#r, #c)])
            }
            Src::K(_, j, i, pos) => {
                let (j, i) = (ix(j), ix(i));
                if pos {
                    quote!(d.k[k][(#j, #i)])
                } else {
                    quote!(-d.k[k][(#j, #i)])
                }
            }
            Src::L(r, c) => {
                let (r, c) = (ix(r), ix(c));
                quote!(d.terminal_factor[(#r, #c)])
            }
            Src::Hxx(_, r, c) => {
                let (rr, cc) = (ix(r), ix(c));
                match (input, r == c) {
                    (InputMode::Nominal, _) => quote!(2.0 * d.q[#rr]),
                    (InputMode::Feedback, true) => quote!(2.0 * (d.q[#rr] + hxx[(#rr, #cc)])),
                    (InputMode::Feedback, false) => quote!(2.0 * hxx[(#rr, #cc)]),
                }
            }
            Src::Hxv(_, i, j) => {
                let (i, j) = (ix(i), ix(j));
                quote!(2.0 * rk[(#j, #i)])
            }
            Src::Hvv(j) => {
                let j = ix(j);
                quote!(2.0 * d.r[#j])
            }
            Src::Term(r, c) => {
                let (r, c) = (ix(r), ix(c));
                quote!(2.0 * d.terminal_p[(#r, #c)])
            }
        }
    }
}

/// Row and column bookkeeping of a structure.
#[derive(Debug, Clone, Copy)]
pub struct Sizes {
    /// Variables.
    pub n_var: usize,
    /// Rows.
    pub n_con: usize,
    /// Zero-cone rows.
    pub n_zero: usize,
    /// Nonnegative-cone rows.
    pub n_nonneg: usize,
}

impl Structure {
    fn stage(&self) -> usize {
        self.nx + self.nu
    }
    fn x_col(&self, k: usize) -> usize {
        k * self.stage()
    }
    fn v_col(&self, k: usize) -> usize {
        k * self.stage() + self.nx
    }
    fn sigma_col(&self) -> usize {
        self.n * self.stage() + self.nx
    }
    fn n_init_eq(&self) -> usize {
        if self.initial == Initial::Equality {
            self.nx
        } else {
            0
        }
    }
    fn dyn_row(&self, k: usize) -> usize {
        self.n_init_eq() + k * self.nx
    }
    fn xb_row(&self, k: usize) -> usize {
        let z = self.sizes().n_zero;
        z + (k - 1) * 2 * self.state_bounds.len()
    }
    fn ub_row(&self, k: usize) -> usize {
        let z = self.sizes().n_zero;
        z + self.n * 2 * self.state_bounds.len() + k * 2 * self.input_bounds.len()
    }
    fn slack_row(&self) -> usize {
        let z = self.sizes().n_zero;
        z + self.n * 2 * (self.state_bounds.len() + self.input_bounds.len())
    }
    fn soc_init_row(&self) -> usize {
        let s = self.sizes();
        s.n_zero + s.n_nonneg
    }
    fn soc_term_row(&self) -> usize {
        self.soc_init_row()
            + if self.initial == Initial::Cone {
                self.nx + 1
            } else {
                0
            }
    }

    /// Variable and row counts.
    pub fn sizes(&self) -> Sizes {
        let n_var = self.n * self.stage() + self.nx + usize::from(self.terminal_slack);
        let n_zero = self.n_init_eq() + self.n * self.nx;
        let n_nonneg = self.n * 2 * (self.state_bounds.len() + self.input_bounds.len())
            + usize::from(self.terminal_slack);
        let n_soc = if self.initial == Initial::Cone {
            self.nx + 1
        } else {
            0
        } + if self.terminal { self.nx + 1 } else { 0 };
        Sizes {
            n_var,
            n_con: n_zero + n_nonneg + n_soc,
            n_zero,
            n_nonneg,
        }
    }

    fn a_entries(&self) -> Vec<(usize, usize, Src)> {
        let (nx, nu) = (self.nx, self.nu);
        let mut e = Vec::new();
        if self.initial == Initial::Equality {
            for i in 0..nx {
                e.push((i, self.x_col(0) + i, Src::One));
            }
        }
        for k in 0..self.n {
            let row = self.dyn_row(k);
            for r in 0..nx {
                e.push((row + r, self.x_col(k + 1) + r, Src::One));
                for c in 0..nx {
                    e.push((row + r, self.x_col(k) + c, Src::NegAbar(k, r, c)));
                }
                for c in 0..nu {
                    e.push((row + r, self.v_col(k) + c, Src::NegB(k, r, c)));
                }
            }
        }
        for k in 1..=self.n {
            for (t, &i) in self.state_bounds.iter().enumerate() {
                let row = self.xb_row(k) + 2 * t;
                e.push((row, self.x_col(k) + i, Src::One));
                e.push((row + 1, self.x_col(k) + i, Src::NegOne));
            }
        }
        for k in 0..self.n {
            for (t, &j) in self.input_bounds.iter().enumerate() {
                let row = self.ub_row(k) + 2 * t;
                e.push((row, self.v_col(k) + j, Src::One));
                e.push((row + 1, self.v_col(k) + j, Src::NegOne));
                if self.input == InputMode::Feedback {
                    for i in 0..nx {
                        e.push((row, self.x_col(k) + i, Src::K(k, j, i, true)));
                        e.push((row + 1, self.x_col(k) + i, Src::K(k, j, i, false)));
                    }
                }
            }
        }
        if self.terminal_slack {
            e.push((self.slack_row(), self.sigma_col(), Src::NegOne));
        }
        if self.initial == Initial::Cone {
            for i in 0..nx {
                e.push((self.soc_init_row() + 1 + i, self.x_col(0) + i, Src::One));
            }
        }
        if self.terminal {
            let row = self.soc_term_row();
            if self.terminal_slack {
                e.push((row, self.sigma_col(), Src::NegOne));
            }
            for r in 0..nx {
                for c in 0..nx {
                    e.push((row + 1 + r, self.x_col(self.n) + c, Src::L(r, c)));
                }
            }
        }
        e
    }

    fn p_entries(&self) -> Vec<(usize, usize, Src)> {
        let (nx, nu) = (self.nx, self.nu);
        let mut e = Vec::new();
        for k in 0..self.n {
            let (xc, vc) = (self.x_col(k), self.v_col(k));
            for c in 0..nx {
                match self.input {
                    InputMode::Nominal => e.push((xc + c, xc + c, Src::Hxx(k, c, c))),
                    InputMode::Feedback => {
                        for r in 0..=c {
                            e.push((xc + r, xc + c, Src::Hxx(k, r, c)));
                        }
                    }
                }
            }
            for j in 0..nu {
                if self.input == InputMode::Feedback {
                    for i in 0..nx {
                        e.push((xc + i, vc + j, Src::Hxv(k, i, j)));
                    }
                }
                e.push((vc + j, vc + j, Src::Hvv(j)));
            }
        }
        let xc = self.x_col(self.n);
        for c in 0..nx {
            for r in 0..=c {
                e.push((xc + r, xc + c, Src::Term(r, c)));
            }
        }
        e
    }
}

/// A CSC pattern with the value source of every nonzero, in storage order.
struct Sourced {
    csc: Csc,
    src: Vec<Src>,
}

fn to_csc(rows: usize, cols: usize, mut entries: Vec<(usize, usize, Src)>) -> Sourced {
    entries.sort_by_key(|&(r, c, _)| (c, r));
    let csc = Csc::from_entries(
        rows,
        cols,
        &entries.iter().map(|&(r, c, _)| (r, c)).collect::<Vec<_>>(),
    );
    Sourced {
        src: entries.into_iter().map(|(_, _, s)| s).collect(),
        csc,
    }
}

/// The patterns of `P` and `A` as `(colptr, rowind)`, for tests of the emitter itself.
pub fn patterns(s: &Structure) -> (Csc, Csc) {
    let sz = s.sizes();
    (
        to_csc(sz.n_var, sz.n_var, s.p_entries()).csc,
        to_csc(sz.n_con, sz.n_var, s.a_entries()).csc,
    )
}

/// Emits the writes of `values[range]` for one stage template. `base` is the offset
/// expression of the first nonzero of the range.
fn writes(buf: &syn::Ident, src: &[Src], base: &TokenStream, input: InputMode) -> TokenStream {
    let w = src.iter().enumerate().map(|(t, s)| {
        let t = index(t);
        let v = s.tokens(input);
        quote!(#buf[#base + #t] = #v;)
    });
    quote!(#(#w)*)
}

/// The fill code of one matrix: stage 0 alone, stages `first..n` as one loop over a
/// periodic template (checked here), the rest alone. `cols_of(k)` is the first column of stage k.
fn stage_fill(
    s: &Structure,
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
        let body = writes(buf, &m.src[r], &quote!(#base), s.input);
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
        let body = writes(buf, &m.src[t0], &quote!(base), s.input);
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
    let body = writes(buf, &m.src[tail], &quote!(#base), s.input);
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
pub fn emit(s: &Structure) -> syn::Result<TokenStream> {
    let sz = s.sizes();
    let p = to_csc(sz.n_var, sz.n_var, s.p_entries());
    let a = to_csc(sz.n_con, sz.n_var, s.a_entries());
    let rt = quote!(::smooth_mpc_control);
    let name = &s.name;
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

    let (a_prelude, p_prelude) = match s.input {
        InputMode::Nominal => (quote!(), quote!()),
        InputMode::Feedback => (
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
    let init_eq = if s.initial == Initial::Equality {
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
    let soc_init = if s.initial == Initial::Cone {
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
    let cones = {
        let mut c = vec![];
        let nz = index(sz.n_zero);
        c.push(quote!(#rt::__private::clarabel::solver::SupportedConeT::ZeroConeT(#nz)));
        if sz.n_nonneg > 0 {
            let nn = index(sz.n_nonneg);
            c.push(quote!(#rt::__private::clarabel::solver::SupportedConeT::NonnegativeConeT(#nn)));
        }
        let soc = index(s.nx + 1);
        if s.initial == Initial::Cone {
            c.push(
                quote!(#rt::__private::clarabel::solver::SupportedConeT::SecondOrderConeT(#soc)),
            );
        }
        if s.terminal {
            c.push(
                quote!(#rt::__private::clarabel::solver::SupportedConeT::SecondOrderConeT(#soc)),
            );
        }
        c
    };
    let sb = arr(&s.state_bounds);
    let ib = arr(&s.input_bounds);
    let (terminal, slack) = (s.terminal, s.terminal_slack);
    let initial_cone = s.initial == Initial::Cone;
    let feedback = s.input == InputMode::Feedback;
    let doc = format!(
        " OCP 2 (Eq. 31–32) as a sparse QP specialised for nx = {}, nu = {}, N = {} (`qp_layout!`).",
        s.nx, s.nu, s.n
    );
    let float_zero = float(0.0);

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
                    for i in 0..#nx {
                        self.q_values[col + i] = -2.0 * d.q[i] * d.x_ref[k][i];
                    }
                    for j in 0..#nu {
                        self.q_values[col + #nx + j] = 0.0;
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
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn structure(src: &str) -> syn::Result<Structure> {
        let input: parse::Input = syn::parse_str(src)?;
        validate::validate(&input, Span::call_site())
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
