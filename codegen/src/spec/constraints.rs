//! model.yaml's `constraints` (each of model.py's named constraints hard or soft) and the
//! online parameters of `parameters` (`{value, online: [lo, hi]}`): their raw forms and
//! their validation. Whether each name is one of model.py's is checked once the CasADi
//! stage has run ([`check_names`]).

use std::collections::BTreeMap;
use std::fmt;

use serde::de::{self, Deserializer, MapAccess, Visitor};
use serde::{Deserialize, Serialize};
use serde_saphyr::Spanned;

use super::{Ctx, Diagnostic, Scalar};

/// A `parameters` entry: a constant, or an online parameter with the range it may take.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum RawParam {
    /// `name: value`.
    Constant(Scalar),
    /// `name: {value: v, online: [lo, hi]}`.
    Online { value: Scalar, online: Vec<Scalar> },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOnline {
    value: Scalar,
    online: Vec<Scalar>,
}

impl<'de> Deserialize<'de> for RawParam {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = RawParam;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number, an expression string, or `{value: v, online: [lo, hi]}`")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<RawParam, E> {
                Ok(RawParam::Constant(Scalar::Number(v)))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<RawParam, E> {
                Ok(RawParam::Constant(Scalar::Number(v as f64)))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<RawParam, E> {
                Ok(RawParam::Constant(Scalar::Number(v as f64)))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<RawParam, E> {
                Ok(RawParam::Constant(Scalar::Expr(v.to_owned())))
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<RawParam, A::Error> {
                let o = RawOnline::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(RawParam::Online {
                    value: o.value,
                    online: o.online,
                })
            }
        }
        d.deserialize_any(V)
    }
}

/// A `constraints` entry: `hard`, or `{soft: {l1: w1, l2: w2}}`.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum RawConstraint {
    Hard,
    Soft {
        l1: Option<Scalar>,
        l2: Option<Scalar>,
    },
    /// A string other than `hard` (reported with its position).
    Other(String),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSoftWrap {
    soft: RawSoft,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSoft {
    #[serde(default)]
    l1: Option<Scalar>,
    #[serde(default)]
    l2: Option<Scalar>,
}

impl<'de> Deserialize<'de> for RawConstraint {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = RawConstraint;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("`hard` or `{soft: {l1: w1, l2: w2}}`")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<RawConstraint, E> {
                Ok(if v == "hard" {
                    RawConstraint::Hard
                } else {
                    RawConstraint::Other(v.to_owned())
                })
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<RawConstraint, A::Error> {
                let w = RawSoftWrap::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(RawConstraint::Soft {
                    l1: w.soft.l1,
                    l2: w.soft.l2,
                })
            }
        }
        d.deserialize_any(V)
    }
}

/// An online parameter: its index among the parameters and the range it may take (the
/// certified constraint bounds hold over it; a value outside is refused at run time).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OnlineSpec {
    /// Its name.
    pub name: String,
    /// Its index in [`super::ModelSpec::parameters`].
    pub index: usize,
    /// Lower end of its range.
    pub min: f64,
    /// Upper end.
    pub max: f64,
}

/// How one of model.py's named constraints is kept.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConstraintSpec {
    /// The name (a key of `path_constraints` or `terminal_constraints`).
    pub name: String,
    /// `None`: hard; else the slack's weights (l1, l2), cost `l1·ξ + l2·ξ²`.
    pub soft: Option<(f64, f64)>,
    /// Where it is in model.yaml (line, column), for errors found after the CasADi stage.
    pub at: (usize, usize),
}

impl Ctx<'_> {
    /// The online range of parameter `name` (value `v`): `[lo, hi]` with lo ≤ v ≤ hi.
    pub(super) fn online_range(
        &mut self,
        at: &Spanned<RawParam>,
        name: &str,
        v: f64,
        range: &[Scalar],
    ) -> Option<(f64, f64)> {
        let field = format!("parameters.{name}.online");
        if range.len() != 2 {
            self.err(
                at,
                &field,
                format!("expected [lower, upper], got {} values", range.len()),
            );
            return None;
        }
        let ends: Vec<Option<f64>> = range
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let spanned = Spanned {
                    value: s.clone(),
                    referenced: at.referenced,
                    defined: at.defined,
                };
                self.scalar(&spanned, &format!("{field}[{i}]"), &BTreeMap::new())
            })
            .collect();
        let (Some(lo), Some(hi)) = (ends[0], ends[1]) else {
            return None;
        };
        if !(lo <= v && v <= hi) {
            self.err(
                at,
                &field,
                format!("the range [{lo}, {hi}] excludes the parameter's value {v}"),
            );
            return None;
        }
        if lo == hi {
            self.err(
                at,
                &field,
                format!("the range [{lo}, {hi}] is one value: write the parameter as a constant"),
            );
            return None;
        }
        Some((lo, hi))
    }

    /// The `constraints` map, each entry validated.
    pub(super) fn constraints(
        &mut self,
        raw: &BTreeMap<String, Spanned<RawConstraint>>,
        vars: &BTreeMap<String, f64>,
    ) -> Vec<ConstraintSpec> {
        let mut out = Vec::new();
        for (name, c) in raw {
            let field = format!("constraints.{name}");
            let at = (c.referenced.line() as usize, c.referenced.column() as usize);
            let soft = match &c.value {
                RawConstraint::Hard => None,
                RawConstraint::Other(s) => {
                    self.err(
                        c,
                        &field,
                        format!("`{s}` is neither `hard` nor `{{soft: {{l1: w1, l2: w2}}}}`"),
                    );
                    continue;
                }
                RawConstraint::Soft { l1, l2 } => {
                    let mut weight = |w: &Option<Scalar>, key: &str| -> Option<f64> {
                        let Some(w) = w else { return Some(0.0) };
                        let spanned = Spanned {
                            value: w.clone(),
                            referenced: c.referenced,
                            defined: c.defined,
                        };
                        let f = format!("{field}.soft.{key}");
                        let v = self.scalar(&spanned, &f, vars)?;
                        if v < 0.0 {
                            self.err(c, &f, format!("{v} must be >= 0"));
                            return None;
                        }
                        Some(v)
                    };
                    let (Some(a), Some(b)) = (weight(l1, "l1"), weight(l2, "l2")) else {
                        continue;
                    };
                    if a == 0.0 && b == 0.0 {
                        self.err(
                            c,
                            &field,
                            "a soft constraint needs a positive weight l1 or l2 (else it constrains nothing)",
                        );
                        continue;
                    }
                    Some((a, b))
                }
            };
            out.push(ConstraintSpec {
                name: name.clone(),
                soft,
                at,
            });
        }
        out
    }
}

/// model.yaml's `constraints` against the names model.py defines (`path`, `terminal`, as
/// the CasADi stage found them): every entry must name one, and no name may be both.
///
/// # Errors
/// One diagnostic per problem, naming model.yaml's line.
pub fn check_names(
    file: &std::path::Path,
    constraints: &[ConstraintSpec],
    path: &[String],
    terminal: &[String],
) -> Result<(), Vec<Diagnostic>> {
    let mut diags = Vec::new();
    let diag = |c: &ConstraintSpec, message: String| Diagnostic {
        file: file.to_owned(),
        line: c.at.0,
        column: c.at.1,
        field: format!("constraints.{}", c.name),
        message,
    };
    for c in constraints {
        if !path.contains(&c.name) && !terminal.contains(&c.name) {
            let known: Vec<&str> = path.iter().chain(terminal).map(String::as_str).collect();
            diags.push(diag(
                c,
                format!(
                    "model.py defines no constraint `{}` in path_constraints or terminal_constraints ({})",
                    c.name,
                    if known.is_empty() {
                        "it defines neither function".to_owned()
                    } else {
                        format!("they define: {}", known.join(", "))
                    }
                ),
            ));
        }
    }
    for name in path.iter().filter(|n| terminal.contains(n)) {
        diags.push(Diagnostic {
            file: file.to_owned(),
            line: 0,
            column: 0,
            field: String::new(),
            message: format!(
                "model.py: `{name}` is both a path and a terminal constraint; give them different names"
            ),
        });
    }
    if diags.is_empty() { Ok(()) } else { Err(diags) }
}

/// A task's `parameters`: values held over the run (a map online parameter → value), or a
/// schedule (a CSV file beside model.yaml: `t` then online parameter names).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum RawTaskParams {
    /// `{name: value, …}`.
    Values(BTreeMap<String, Scalar>),
    /// `file.csv`.
    Table(String),
}

impl<'de> Deserialize<'de> for RawTaskParams {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = RawTaskParams;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a map online parameter -> value, or a CSV file name")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<RawTaskParams, E> {
                Ok(RawTaskParams::Table(v.to_owned()))
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<RawTaskParams, A::Error> {
                let m = BTreeMap::<String, Scalar>::deserialize(
                    de::value::MapAccessDeserializer::new(map),
                )?;
                Ok(RawTaskParams::Values(m))
            }
        }
        d.deserialize_any(V)
    }
}

/// A task's online parameters: held values (by online index) and a schedule's CSV text.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct TaskParams {
    /// (index in [`super::ModelSpec::online`], value) held over the run.
    pub values: Vec<(usize, f64)>,
    /// A schedule's CSV text (empty: none), its header and values checked.
    pub table: String,
}

impl Ctx<'_> {
    /// A task's `parameters` against the model's online parameters.
    pub(crate) fn task_params(
        &mut self,
        raw: Option<&Spanned<RawTaskParams>>,
        field: &str,
        online: &[OnlineSpec],
        vars: &BTreeMap<String, f64>,
    ) -> TaskParams {
        let mut out = TaskParams::default();
        let Some(raw) = raw else { return out };
        let names = || {
            if online.is_empty() {
                "the model has none: declare one in `parameters` as {value: v, online: [lo, hi]}"
                    .to_owned()
            } else {
                format!(
                    "online parameters: {}",
                    online
                        .iter()
                        .map(|o| o.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        };
        match &raw.value {
            RawTaskParams::Values(map) => {
                for (name, v) in map {
                    let f = format!("{field}.{name}");
                    let Some(i) = online.iter().position(|o| &o.name == name) else {
                        self.err(
                            raw,
                            &f,
                            format!("`{name}` is not an online parameter ({})", names()),
                        );
                        continue;
                    };
                    let spanned = Spanned {
                        value: v.clone(),
                        referenced: raw.referenced,
                        defined: raw.defined,
                    };
                    if let Some(x) = self.scalar(&spanned, &f, vars) {
                        let o = &online[i];
                        if !(o.min..=o.max).contains(&x) {
                            self.err(
                                raw,
                                &f,
                                format!(
                                    "{x} lies outside `{name}`'s online range [{}, {}]",
                                    o.min, o.max
                                ),
                            );
                            continue;
                        }
                        out.values.push((i, x));
                    }
                }
            }
            RawTaskParams::Table(file) => {
                let path = self.dir.join(file);
                let text = match std::fs::read_to_string(&path) {
                    Ok(t) => t,
                    Err(e) => {
                        self.err(
                            raw,
                            field,
                            format!("cannot read `{file}` ({}): {e}", path.display()),
                        );
                        return out;
                    }
                };
                match check_table(&text, online) {
                    Ok(()) => out.table = text,
                    Err(m) => self.err(raw, field, format!("`{file}`: {m} ({})", names())),
                }
            }
        }
        out
    }
}

/// A parameter schedule's text: a header `t` then online parameter names (each once),
/// rows of numbers with t strictly increasing and each value within its range.
///
/// # Errors
/// The first problem, naming its line.
pub fn check_table(text: &str, online: &[OnlineSpec]) -> Result<(), String> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let Some((_, header)) = lines.next() else {
        return Err("the file is empty".to_owned());
    };
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    if cols.first() != Some(&"t") || cols.len() < 2 {
        return Err(format!(
            "the header must be `t` then online parameter names, found `{header}`"
        ));
    }
    let mut idx = Vec::new();
    for c in &cols[1..] {
        match online.iter().position(|o| o.name == *c) {
            Some(i) if !idx.contains(&i) => idx.push(i),
            Some(_) => return Err(format!("column `{c}` is given twice")),
            None => return Err(format!("column `{c}` is not an online parameter")),
        }
    }
    let mut last = f64::NEG_INFINITY;
    let mut rows = 0;
    for (n, line) in lines {
        let vals: Vec<&str> = line.split(',').map(str::trim).collect();
        if vals.len() != cols.len() {
            return Err(format!(
                "line {}: {} values, the header has {}",
                n + 1,
                vals.len(),
                cols.len()
            ));
        }
        let mut nums = Vec::with_capacity(vals.len());
        for v in &vals {
            match v.parse::<f64>() {
                Ok(x) if x.is_finite() => nums.push(x),
                _ => return Err(format!("line {}: `{v}` is not a finite number", n + 1)),
            }
        }
        if nums[0] <= last {
            return Err(format!("line {}: t = {} does not increase", n + 1, nums[0]));
        }
        last = nums[0];
        for (k, &i) in idx.iter().enumerate() {
            let (o, x) = (&online[i], nums[k + 1]);
            if !(o.min..=o.max).contains(&x) {
                return Err(format!(
                    "line {}: {} = {x} lies outside its online range [{}, {}]",
                    n + 1,
                    o.name,
                    o.min,
                    o.max
                ));
            }
        }
        rows += 1;
    }
    if rows == 0 {
        return Err("no rows after the header".to_owned());
    }
    Ok(())
}
