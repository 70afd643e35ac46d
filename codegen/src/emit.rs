//! Stage 2 of `cargo xtask codegen`: IR + validated spec → Rust source, with `quote!` and
//! `prettyplease` (never string templates). Deterministic: no timestamps or paths beyond
//! the repository-relative inputs, floats printed shortest-round-trip.

use std::collections::BTreeMap;

use proc_macro2::TokenStream;
use quote::{format_ident, quote};

use crate::bounds::Bound;
use crate::ir::{Function, Instr, Ir, Op};
use crate::spec::ModelSpec;

mod constraints;
mod model_impl;
use model_impl::{functions, model_type};

/// Everything one generated model file is made of.
pub struct ModelOutput<'a> {
    /// The validated `model.yaml`.
    pub spec: &'a ModelSpec,
    /// The validated IR.
    pub ir: &'a Ir,
    /// l1, l2, η_R.
    pub bounds: [Bound; 3],
    /// Initial state with endpoint states filled in.
    pub initial_state: Vec<f64>,
    /// Per state: its bounds are proven inactive over the box (an endpoint state whose
    /// forward kinematics, enclosed over the other states' box, stays inside its bounds).
    pub inactive_state_bounds: Vec<bool>,
    /// The named constraints, certified.
    pub constraints: &'a crate::constraints::ModelConstraints,
    /// The command that regenerates the file (without the model name).
    pub command: &'a str,
    /// Where the IR is, as the header shows it.
    pub ir_shown: &'a str,
}

use smooth_mpc_qp_emit::{Csc, float, index as usize_lit};

/// Element `nz` of the state argument `x` (an IR input of `x`).
fn x_arg(nz: usize) -> TokenStream {
    let i = usize_lit(nz);
    quote!(x[#i])
}

/// Element `nz` of the input argument `u`.
fn u_arg(nz: usize) -> TokenStream {
    let i = usize_lit(nz);
    quote!(u[#i])
}

/// The writes of one matrix output into `out[(row, col)]`, nonzero by nonzero, for
/// [`body`]'s `store`.
fn store_matrix(sp: &crate::ir::Sparsity) -> impl Fn(usize, usize, &TokenStream) -> TokenStream {
    let entries = sp.entries();
    move |_out: usize, nz: usize, v: &TokenStream| {
        let (r, c) = entries[nz];
        let (r, c) = (usize_lit(r), usize_lit(c));
        quote!(out[(#r, #c)] = #v;)
    }
}

/// Rust field name of a parameter.
pub fn param_field(name: &str) -> String {
    name.to_ascii_lowercase()
}

fn header(lines: &[String]) -> TokenStream {
    let docs = lines.iter().map(|l| {
        let l = format!(" {l}");
        quote!(#![doc = #l])
    });
    quote!(#(#docs)*)
}

/// Straight-line body of one IR function. `args[i]` renders element `nz` of input `i`;
/// `store(out, nz, value)` renders the write of one output nonzero.
fn body(
    fun: &Function,
    args: &[&dyn Fn(usize) -> TokenStream],
    store: &dyn Fn(usize, usize, &TokenStream) -> TokenStream,
) -> TokenStream {
    let mut slot: BTreeMap<usize, proc_macro2::Ident> = BTreeMap::new();
    let mut stmts = Vec::with_capacity(fun.instructions.len());
    for (k, ins) in fun.instructions.iter().enumerate() {
        let v = format_ident!("v{}", k);
        let var = |w: &usize| {
            slot.get(w)
                .map(|id| quote!(#id))
                .unwrap_or_else(|| quote!(0.0))
        };
        match ins {
            Instr::Input { w, arg, nz } => {
                let src = args[*arg](*nz);
                stmts.push(quote!(let #v: f64 = #src;));
                slot.insert(*w, v);
            }
            Instr::Const { w, value } => {
                let c = float(*value);
                stmts.push(quote!(let #v: f64 = #c;));
                slot.insert(*w, v);
            }
            Instr::Output { w, out, nz } => {
                let src = var(w);
                stmts.push(store(*out, *nz, &src));
            }
            Instr::Op {
                op,
                w,
                args: [a, b],
            } => {
                let (a, b) = (var(a), var(b));
                let e = match op {
                    Op::Assign => quote!(#a),
                    Op::Add => quote!(#a + #b),
                    Op::Sub => quote!(#a - #b),
                    Op::Mul => quote!(#a * #b),
                    Op::Div => quote!(#a / #b),
                    Op::Neg => quote!(-#a),
                    Op::Sq => quote!(#a * #a),
                    Op::Twice => quote!(2.0 * #a),
                    Op::Sqrt => quote!(#a.sqrt()),
                    Op::Inv => quote!(1.0 / #a),
                    Op::Sin => quote!(#a.sin()),
                    Op::Cos => quote!(#a.cos()),
                    Op::Tan => quote!(#a.tan()),
                    Op::Asin => quote!(#a.asin()),
                    Op::Acos => quote!(#a.acos()),
                    Op::Atan => quote!(#a.atan()),
                    Op::Exp => quote!(#a.exp()),
                    Op::Log => quote!(#a.ln()),
                    Op::Pow | Op::Constpow => quote!(#a.powf(#b)),
                    Op::Fabs => quote!(#a.abs()),
                    Op::Sinh => quote!(#a.sinh()),
                    Op::Cosh => quote!(#a.cosh()),
                    Op::Tanh => quote!(#a.tanh()),
                    Op::Fmin => quote!(#a.min(#b)),
                    Op::Fmax => quote!(#a.max(#b)),
                };
                stmts.push(quote!(let #v: f64 = #e;));
                slot.insert(*w, v);
            }
        }
    }
    quote!(#(#stmts)*)
}

fn pattern(sp: &crate::ir::Sparsity) -> TokenStream {
    let csc = Csc {
        rows: sp.rows,
        cols: sp.cols,
        colptr: sp.colind.clone(),
        rowind: sp.row.clone(),
    };
    csc.to_tokens(&quote!(::smooth_mpc_control::model::CscPattern))
}

fn bound(b: &Bound) -> TokenStream {
    let (c, s) = (float(b.certified), float(b.sampled));
    quote!(::smooth_mpc_control::model::CertifiedBound { certified: #c, sampled: #s })
}

fn floats(v: &[f64]) -> TokenStream {
    let items = v.iter().map(|&x| float(x));
    quote!([#(#items),*])
}

fn weights(v: &[Option<f64>]) -> TokenStream {
    let items = v.iter().map(|w| match w {
        Some(x) => {
            let x = float(*x);
            quote!(Some(#x))
        }
        None => quote!(None),
    });
    quote!([#(#items),*])
}

/// Why a file could not be emitted.
#[derive(Debug, thiserror::Error)]
pub enum EmitError {
    /// The IR lacks a function or is malformed.
    #[error(transparent)]
    Ir(#[from] crate::ir::IrError),
    /// The emitted tokens do not parse as a Rust file (a codegen bug, or a name the spec
    /// check let through); nothing is written.
    #[error(
        "internal: the generated {what} does not parse as Rust: {message}; nothing was written"
    )]
    Syntax {
        /// Which file.
        what: String,
        /// syn's message.
        message: String,
    },
}

/// The generated module `generated/src/<model>.rs`.
///
/// # Errors
/// When the IR lacks one of the six functions, or the result does not parse.
pub fn model_file(o: &ModelOutput<'_>) -> Result<String, EmitError> {
    let fns = Functions::of(o)?;
    let npos = fns.endpoint.outputs[0].rows;
    let head = file_header(o);
    let constants = constants(o, npos);
    let params = params(o);
    let bounds = bounds_and_patterns(o, &fns);
    let functions = functions(o, &fns);
    let (constraint_items, constraint_impl) = constraints::items(o)?;
    let model = model_type(o, &fns, &constraint_impl);
    let file = quote! {
        #head
        #constants
        #params
        #bounds
        #functions
        #constraint_items
        #model
    };
    unparse(file, &format!("module of model `{}`", o.spec.name))
}

/// The six functions of the IR a model file is made of.
struct Functions<'a> {
    f: &'a Function,
    jac_x: &'a Function,
    jac_u: &'a Function,
    hessians: &'a Function,
    endpoint: &'a Function,
    endpoint_jac: &'a Function,
}

impl<'a> Functions<'a> {
    fn of(o: &ModelOutput<'a>) -> Result<Self, crate::ir::IrError> {
        Ok(Functions {
            f: o.ir.function("f", 1)?,
            jac_x: o.ir.function("jac_x", 1)?,
            jac_u: o.ir.function("jac_u", 1)?,
            hessians: o.ir.function("hessians", o.spec.nx())?,
            endpoint: o.ir.function("endpoint", 1)?,
            endpoint_jac: o.ir.function("endpoint_jac", 1)?,
        })
    }
}

/// The parameter struct's field of each parameter, in order.
fn param_fields(s: &ModelSpec) -> Vec<proc_macro2::Ident> {
    s.parameters
        .iter()
        .map(|(n, _)| format_ident!("{}", param_field(n)))
        .collect()
}

/// The file's doc header: where it comes from, the regenerate command, the model's text.
fn file_header(o: &ModelOutput<'_>) -> TokenStream {
    let s = o.spec;
    let name = &s.name;
    let mut head = vec![
        format!(
            "Generated by `{} {name}` from `models/{name}/model.yaml` and",
            o.command
        ),
        format!(
            "`models/{name}/model.py` via `{}` (CasADi {}); do not edit by hand.",
            o.ir_shown, o.ir.casadi
        ),
        String::new(),
    ];
    head.extend(s.description.lines().map(str::to_owned));
    head.push(String::new());
    head.push(
        "States: ".to_owned() + &s.states.join(", ") + "; inputs: " + &s.inputs.join(", ") + ".",
    );
    header(&head)
}

/// The dims, names, bounds, weights, η, endpoint states and initial state as constants.
fn constants(o: &ModelOutput<'_>, npos: usize) -> TokenStream {
    let s = o.spec;
    let name = &s.name;
    let (nx, nu, np) = (s.nx(), s.nu(), s.np());
    let nx_l = usize_lit(nx);
    let nu_l = usize_lit(nu);
    let np_l = usize_lit(np);
    let npos_l = usize_lit(npos);
    let nz_l = usize_lit(nx + nu);
    let dt = float(s.sample_period);
    let horizon = usize_lit(s.horizon);
    let eta = float(s.disturbance_bound);
    let state_names = &s.states;
    let input_names = &s.inputs;
    let param_names: Vec<&String> = s.parameters.iter().map(|(n, _)| n).collect();
    let smin = floats(&s.state_min);
    let smax = floats(&s.state_max);
    let imin = floats(&s.input_min);
    let imax = floats(&s.input_max);
    let sw = weights(&s.state_weights);
    let iw = weights(&s.input_weights);
    let x0 = floats(&o.initial_state);
    let safe = floats(&s.safe_input);
    let inactive = o.inactive_state_bounds.iter();
    let tasks = s.tasks.iter().map(|t| {
        let (tn, td, dur) = (&t.name, &t.description, float(t.duration));
        let goal = t.goal.iter().map(|(i, v)| {
            let (n, v) = (&s.states[*i], float(*v));
            quote!((#n, #v))
        });
        let target = t.target.iter().map(|v| float(*v));
        let reference = &t.reference;
        let start = t.start.iter().map(|(i, v)| {
            let (n, v) = (&s.states[*i], float(*v));
            quote!((#n, #v))
        });
        let params = t.parameters.values.iter().map(|(i, v)| {
            let (n, v) = (&s.online[*i].name, float(*v));
            quote!((#n, #v))
        });
        let table = &t.parameters.table;
        quote! {
            ::smooth_mpc_control::model::NamedTask {
                name: #tn,
                description: #td,
                goal: &[#(#goal),*],
                target: &[#(#target),*],
                reference: #reference,
                start: &[#(#start),*],
                parameters: &[#(#params),*],
                parameter_table: #table,
                duration: #dur,
            }
        }
    });
    let pos = if s.position_states.is_empty() {
        quote!(None)
    } else {
        let idx = s.position_states.iter().map(|&i| usize_lit(i));
        quote!(Some([#(#idx),*]))
    };
    quote! {
        #![allow(unused_variables, clippy::approx_constant, clippy::excessive_precision, clippy::unreadable_literal, clippy::too_many_lines)]

        use ::smooth_mpc_control::nalgebra::{SMatrix, SVector};

        /// Model name.
        pub const NAME: &str = #name;
        /// Number of states.
        pub const NX: usize = #nx_l;
        /// Number of inputs.
        pub const NU: usize = #nu_l;
        /// Length of z = (x, u), the variable of the Hessians.
        pub const NZ: usize = #nz_l;
        /// Number of parameters.
        pub const NP: usize = #np_l;
        /// Dimension of the endpoint position.
        pub const NPOS: usize = #npos_l;
        /// Sample period δ in seconds.
        pub const SAMPLE_PERIOD: f64 = #dt;
        /// Prediction horizon N in samples.
        pub const N_HORIZON: usize = #horizon;
        /// State names, in state order.
        pub const STATE_NAMES: [&str; NX] = [#(#state_names),*];
        /// Input names, in input order.
        pub const INPUT_NAMES: [&str; NU] = [#(#input_names),*];
        /// Parameter names, in the order of [`Params`]' fields.
        pub const PARAM_NAMES: [&str; NP] = [#(#param_names),*];
        /// Lower state bounds (the constraint box X).
        pub const STATE_MIN: [f64; NX] = #smin;
        /// Upper state bounds.
        pub const STATE_MAX: [f64; NX] = #smax;
        /// Lower input bounds (the constraint box U).
        pub const INPUT_MIN: [f64; NU] = #imin;
        /// Upper input bounds.
        pub const INPUT_MAX: [f64; NU] = #imax;
        /// Stage-cost weight of each state; `None` is a free dimension.
        pub const STATE_WEIGHTS: [Option<f64>; NX] = #sw;
        /// Stage-cost weight of each input; `None` is a free dimension.
        pub const INPUT_WEIGHTS: [Option<f64>; NU] = #iw;
        /// Declared bound η₁ on the external disturbance, ‖e(t)‖ ≤ η₁.
        pub const DISTURBANCE_BOUND: f64 = #eta;
        /// Indices of the states that carry the endpoint position, if it is part of the state.
        pub const POSITION_STATES: Option<[usize; NPOS]> = #pos;
        /// Initial state (endpoint states computed from `endpoint(x0)`).
        pub const INITIAL_STATE: [f64; NX] = #x0;
        /// The input a fail-safe applies (`safe_input` of model.yaml; zero by default).
        pub const SAFE_INPUT: [f64; NU] = #safe;
        /// States whose bounds are proven inactive (an endpoint state whose forward
        /// kinematics, enclosed by interval arithmetic over the box, stays inside them); the
        /// OCPs leave out only these rows.
        pub const INACTIVE_STATE_BOUNDS: [bool; NX] = [#(#inactive),*];
        /// The model's named tasks (`tasks` of model.yaml), sorted by name.
        pub const TASKS: &[::smooth_mpc_control::model::NamedTask] = &[#(#tasks),*];
    }
}

/// `Params` with the values of model.yaml.
fn params(o: &ModelOutput<'_>) -> TokenStream {
    let s = o.spec;
    let fields = param_fields(s);
    let fields2 = fields.clone();
    let param_vals: Vec<TokenStream> = s.parameters.iter().map(|(_, v)| float(*v)).collect();
    let field_docs: Vec<String> = s
        .parameters
        .iter()
        .map(|(n, v)| format!(" `{n}` (model.yaml value {v})"))
        .collect();
    quote! {
        /// Model parameters; [`Params::NOMINAL`] holds the values of model.yaml, for which
        /// [`BOUNDS`] is certified.
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct Params {
            #(#[doc = #field_docs] pub #fields: f64,)*
        }

        impl Params {
            /// The values of model.yaml.
            pub const NOMINAL: Params = Params { #(#fields2: #param_vals),* };
        }

        impl Default for Params {
            fn default() -> Self {
                Self::NOMINAL
            }
        }
    }
}

/// The certified bounds and the Jacobians' sparsity patterns.
fn bounds_and_patterns(o: &ModelOutput<'_>, fns: &Functions<'_>) -> TokenStream {
    let [l1, l2, eta_r] = &o.bounds;
    let (b_l1, b_l2, b_eta) = (bound(l1), bound(l2), bound(eta_r));
    let (pjx, pju, pej) = (
        pattern(&fns.jac_x.outputs[0]),
        pattern(&fns.jac_u.outputs[0]),
        pattern(&fns.endpoint_jac.outputs[0]),
    );
    quote! {
        /// Certified bounds over the constraint box at [`Params::NOMINAL`] (Assumptions 1–2):
        /// l1 ≥ sup‖∂f/∂x‖₂, l2 ≥ sup‖∂f/∂u‖₂, η_R ≥ sup (Σᵢ‖∇²fᵢ‖₂²)^½, with sampled maxima.
        pub const BOUNDS: ::smooth_mpc_control::model::ModelBounds = ::smooth_mpc_control::model::ModelBounds { l1: #b_l1, l2: #b_l2, eta_r: #b_eta };

        /// Structural nonzeros of A = ∂f/∂x.
        pub const JAC_X_PATTERN: ::smooth_mpc_control::model::CscPattern = #pjx;
        /// Structural nonzeros of B = ∂f/∂u.
        pub const JAC_U_PATTERN: ::smooth_mpc_control::model::CscPattern = #pju;
        /// Structural nonzeros of ∂endpoint/∂x.
        pub const ENDPOINT_JAC_PATTERN: ::smooth_mpc_control::model::CscPattern = #pej;
    }
}

/// The crate root `generated/src/lib.rs`: shared types and the list of models.
///
/// # Errors
/// When the result does not parse (a model name that is not a module name).
pub fn lib_file(
    models: &[String],
    module_path: &[String],
    command: &str,
) -> Result<String, EmitError> {
    for m in models.iter().chain(module_path) {
        if let Some(problem) = crate::spec::module_name_problem(m) {
            return Err(EmitError::Syntax {
                what: "model list".to_owned(),
                message: problem,
            });
        }
    }
    let mods: Vec<proc_macro2::Ident> = models.iter().map(|m| format_ident!("{}", m)).collect();
    let prefix: Vec<proc_macro2::Ident> =
        module_path.iter().map(|m| format_ident!("{}", m)).collect();
    let prefix = quote!(#(#prefix ::)*);
    let names_lit: Vec<&String> = models.iter().collect();
    let n = usize_lit(models.len());
    let head = header(&[
        format!("Generated by `{command}` from the models under `models/`; do not edit by hand."),
        String::new(),
        "One module per model: dims, parameters, `f`, `A = ∂f/∂x`, `B = ∂f/∂u`, Hessians and"
            .to_owned(),
        "endpoint map as straight-line code (no heap allocation), with the certified bounds"
            .to_owned(),
        format!("l1, l2, η_R over the constraint box. Regenerate with `{command} --all`."),
    ]);
    let file = quote! {
        #head

        #(pub mod #mods;)*

        /// Calls the generic function `$f::<Model, NX, NU, NPOS>($args…)` of the model named
        /// `$name` (a `&str` at run time), giving `Some(result)`, or `None` for an unknown name:
        /// how a binary dispatches to code monomorphised per model.
        #[macro_export]
        macro_rules! dispatch_model {
            ($name:expr, $f:ident $(, $arg:expr)*) => {
                match $name {
                    #(#names_lit => ::core::option::Option::Some($f::<$crate::#prefix #mods::Model, { $crate::#prefix #mods::NX }, { $crate::#prefix #mods::NU }, { $crate::#prefix #mods::NPOS }>($($arg),*)),)*
                    _ => ::core::option::Option::None,
                }
            };
        }

        /// Every built-in model, sorted by name.
        pub static MODELS: [&::smooth_mpc_control::model::ModelInfo; #n] = [#(&#mods::INFO),*];

        /// The built-in model called `name`.
        #[must_use]
        pub fn find(name: &str) -> Option<&'static ::smooth_mpc_control::model::ModelInfo> {
            MODELS.iter().copied().find(|m| m.name == name)
        }
    };
    unparse(file, "model list")
}

/// Formats `tokens` as a file, and parses the text once more, so that nothing that is not
/// Rust is ever written.
fn unparse(tokens: TokenStream, what: &str) -> Result<String, EmitError> {
    let syntax = |e: syn::Error| EmitError::Syntax {
        what: what.to_owned(),
        message: e.to_string(),
    };
    let file = syn::parse2::<syn::File>(tokens).map_err(syntax)?;
    let text = prettyplease::unparse(&file);
    syn::parse_file(&text).map_err(syntax)?;
    Ok(text)
}
