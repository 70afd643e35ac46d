//! Semantic checks of the arguments, each error spanned on the offending argument and all
//! collected (`syn::Error::combine`), then the typed [`Named`] (the shared `Ocp2Structure` and the name).

use proc_macro2::Span;
use syn::{Ident, Lit};

use super::Named;
use super::parse::{Input, Value};
use smooth_mpc_ocp_structure::Ocp2Structure;

const KEYS: &[&str] = &[
    "name",
    "nx",
    "nu",
    "horizon",
    "state_bounds",
    "input_bounds",
    "terminal",
    "terminal_slack",
    "initial",
    "input",
];

/// Largest dims accepted (keeps the emitted const arrays within reason).
pub const MAX_DIM: usize = 64;
/// Largest horizon accepted.
pub const MAX_HORIZON: usize = 5000;

struct Errors(Option<syn::Error>);

impl Errors {
    fn push(&mut self, span: Span, msg: impl std::fmt::Display) {
        let e = syn::Error::new(span, msg);
        match &mut self.0 {
            Some(all) => all.combine(e),
            None => self.0 = Some(e),
        }
    }
}

fn int(v: &Value, key: &str, errs: &mut Errors) -> Option<usize> {
    match v {
        Value::Lit(Lit::Int(i)) if i.suffix().is_empty() || i.suffix() == "usize" => {
            match i.base10_parse::<usize>() {
                Ok(n) => Some(n),
                Err(e) => {
                    errs.push(i.span(), format!("`{key}`: {e}"));
                    None
                }
            }
        }
        Value::Negative(s) => {
            errs.push(
                *s,
                format!("`{key}` must be a non-negative integer literal"),
            );
            None
        }
        other => {
            errs.push(
                other.span(),
                format!("`{key}` must be an integer literal, e.g. `{key} = 4`"),
            );
            None
        }
    }
}

fn choice<'a>(v: &Value, key: &str, options: &[&'a str], errs: &mut Errors) -> Option<&'a str> {
    let word = match v {
        Value::Ident(i) => i.to_string(),
        Value::Lit(Lit::Bool(b)) => b.value.to_string(),
        _ => String::new(),
    };
    match options.iter().find(|o| **o == word) {
        Some(o) => Some(o),
        None => {
            errs.push(
                v.span(),
                format!("`{key}` must be one of: {}", options.join(", ")),
            );
            None
        }
    }
}

fn indices(v: &Value, key: &str, errs: &mut Errors) -> Option<(Span, Vec<usize>)> {
    match v {
        Value::List(span, items) => {
            let mut out = Vec::new();
            for it in items {
                match it {
                    Lit::Int(i) => match i.base10_parse::<usize>() {
                        Ok(n) if !out.contains(&n) => out.push(n),
                        Ok(n) => errs.push(i.span(), format!("`{key}`: index {n} listed twice")),
                        Err(e) => errs.push(i.span(), format!("`{key}`: {e}")),
                    },
                    other => errs.push(other.span(), format!("`{key}` lists integer indices")),
                }
            }
            out.sort_unstable();
            Some((*span, out))
        }
        Value::Ident(i) if i == "all" => None,
        other => {
            errs.push(
                other.span(),
                format!("`{key}` must be `all` or a list of indices such as `[0, 2]`"),
            );
            None
        }
    }
}

/// Checks `input` and returns the typed structure, or every error found.
///
/// # Errors
/// A combined `syn::Error` with one spanned message per problem.
pub fn validate(input: &Input, call_site: Span) -> syn::Result<Named> {
    let mut errs = Errors(None);
    let mut seen: Vec<String> = Vec::new();
    let mut name: Option<Ident> = None;
    let (mut nx, mut nu, mut n) = (None, None, None);
    let (mut sb, mut ib) = (None, None);
    let (mut terminal, mut slack, mut initial_cone, mut feedback) = (true, None, false, false);
    let (mut n_span, mut slack_span) = (call_site, call_site);
    for arg in &input.args {
        let key = arg.key.to_string();
        if key == "m" {
            errs.push(
                arg.key.span(),
                "`m` is not a layout parameter: OCP 2's QP is the same for every computation budget m (it sets how many plan samples are applied and the tube radius r_m, run-time settings of the controller: `SmoothSettings::m`)",
            );
            continue;
        }
        if !KEYS.contains(&key.as_str()) {
            errs.push(
                arg.key.span(),
                format!("unknown key `{key}`; expected one of: {}", KEYS.join(", ")),
            );
            continue;
        }
        if seen.contains(&key) {
            errs.push(arg.key.span(), format!("`{key}` given twice"));
            continue;
        }
        seen.push(key.clone());
        let v = &arg.value;
        match key.as_str() {
            "name" => match v {
                Value::Ident(i) => name = Some(i.clone()),
                other => errs.push(
                    other.span(),
                    "`name` must be the type name to define, e.g. `name = ThreeLinkQp`",
                ),
            },
            "nx" => nx = int(v, "nx", &mut errs),
            "nu" => nu = int(v, "nu", &mut errs),
            "horizon" => {
                n_span = v.span();
                n = int(v, "horizon", &mut errs);
            }
            "state_bounds" => sb = Some(indices(v, "state_bounds", &mut errs)),
            "input_bounds" => ib = Some(indices(v, "input_bounds", &mut errs)),
            "terminal" => {
                terminal = choice(v, "terminal", &["ellipsoid", "none"], &mut errs) != Some("none")
            }
            "terminal_slack" => {
                slack_span = v.span();
                slack =
                    choice(v, "terminal_slack", &["true", "false"], &mut errs).map(|c| c == "true");
            }
            "initial" => {
                initial_cone =
                    choice(v, "initial", &["equality", "cone"], &mut errs) == Some("cone");
            }
            "input" => {
                feedback =
                    choice(v, "input", &["nominal", "feedback"], &mut errs) == Some("feedback");
            }
            _ => {}
        }
    }
    for required in ["name", "nx", "nu", "horizon"] {
        if !seen.iter().any(|s| s == required) {
            errs.push(
                call_site,
                format!("missing `{required}` (required: name, nx, nu, horizon)"),
            );
        }
    }
    let check_dim = |v: Option<usize>, key: &str, span: Span, errs: &mut Errors| {
        if let Some(x) = v
            && (x == 0 || x > MAX_DIM)
        {
            errs.push(
                span,
                format!("`{key}` = {x} must be between 1 and {MAX_DIM}"),
            );
        }
    };
    let span_of = |k: &str| {
        input
            .args
            .iter()
            .find(|a| a.key == k)
            .map_or(call_site, |a| a.value.span())
    };
    check_dim(nx, "nx", span_of("nx"), &mut errs);
    check_dim(nu, "nu", span_of("nu"), &mut errs);
    if let Some(h) = n
        && (h == 0 || h > MAX_HORIZON)
    {
        errs.push(
            n_span,
            format!("`horizon` = {h} must be between 1 and {MAX_HORIZON}"),
        );
    }
    let bounded = |sel: Option<Option<(Span, Vec<usize>)>>,
                   dim: Option<usize>,
                   key: &str,
                   errs: &mut Errors|
     -> Vec<usize> {
        let dim = dim.unwrap_or(0);
        match sel.flatten() {
            None => (0..dim).collect(),
            Some((span, idx)) => {
                if let Some(bad) = idx.iter().find(|&&i| i >= dim)
                    && dim > 0
                {
                    errs.push(
                        span,
                        format!("`{key}` index {bad} is out of range 0..{dim}"),
                    );
                }
                idx
            }
        }
    };
    let state_bounds = bounded(sb, nx, "state_bounds", &mut errs);
    let input_bounds = bounded(ib, nu, "input_bounds", &mut errs);
    let terminal_slack = slack.unwrap_or(terminal);
    if terminal_slack && !terminal {
        errs.push(
            slack_span,
            "`terminal_slack = true` needs `terminal = ellipsoid`",
        );
    }
    if let Some(e) = errs.0 {
        return Err(e);
    }
    let (Some(name), Some(nx), Some(nu), Some(n)) = (name, nx, nu, n) else {
        return Err(syn::Error::new(
            call_site,
            "internal: missing argument without a diagnostic",
        ));
    };
    let structure = Ocp2Structure {
        nx,
        nu,
        n,
        state_bounds,
        input_bounds,
        terminal,
        terminal_slack,
        initial_cone,
        feedback,
        linear: Vec::new(),
        stage_costs: false,
    };
    // The spanned checks above cover what the shared check does; this is its backstop.
    structure
        .check()
        .map_err(|e| syn::Error::new(call_site, format!("internal: {e}")))?;
    Ok(Named { name, structure })
}
