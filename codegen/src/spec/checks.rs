//! The checks of model.yaml: each field against its range and the model's names, every
//! problem collected as a spanned diagnostic (line, field, value) before the file is
//! refused.

use super::*;

impl Ctx<'_> {
    pub(super) fn err<T>(
        &mut self,
        at: &Spanned<T>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) {
        self.diags.push(Diagnostic {
            file: self.file.to_owned(),
            line: at.referenced.line() as usize,
            column: at.referenced.column() as usize,
            field: field.into(),
            message: message.into(),
        });
    }

    pub(super) fn scalar(
        &mut self,
        s: &Spanned<Scalar>,
        field: &str,
        vars: &BTreeMap<String, f64>,
    ) -> Option<f64> {
        match &s.value {
            Scalar::Number(v) if v.is_finite() => Some(*v),
            Scalar::Number(v) => {
                self.err(s, field, format!("value {v} is not finite"));
                None
            }
            Scalar::Expr(text) => match expr::eval(text, vars) {
                Ok(v) => Some(v),
                Err(e) => {
                    self.err(s, field, format!("cannot evaluate `{text}`: {e}"));
                    None
                }
            },
        }
    }

    /// A bound vector whose entries may be `urdf`: the limit that model.py's `limits(p)`
    /// gives the state or input (`side` 0: its lower, 1: its upper). While those are not
    /// known yet (`limits` is `None`, before the CasADi stage), such an entry is unbounded.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn bound_vector(
        &mut self,
        v: &SVec<Scalar>,
        field: &str,
        names: &[String],
        what: &str,
        vars: &BTreeMap<String, f64>,
        limits: Option<&ModelLimits>,
        side: usize,
    ) -> Option<Vec<f64>> {
        if v.value.len() != names.len() {
            return self.vector(v, field, names, what, vars);
        }
        let out: Vec<Option<f64>> = v
            .value
            .iter()
            .enumerate()
            .map(|(i, s)| {
                if s.value != Scalar::Expr(URDF_BOUND.to_owned()) {
                    return self.scalar(s, &format!("{field}[{i}]"), vars);
                }
                let Some(limits) = limits else {
                    return Some(if side == 0 { f64::NEG_INFINITY } else { f64::INFINITY });
                };
                match limits.get(&names[i]) {
                    Some(lim) if lim[side].is_finite() => Some(lim[side]),
                    Some(lim) => {
                        self.err(
                            s,
                            format!("{field}[{i}]"),
                            format!(
                                "`{URDF_BOUND}`: model.py's limits(p) gives `{}` the {} limit {}, which is not finite (write the bound here)",
                                names[i],
                                if side == 0 { "lower" } else { "upper" },
                                lim[side]
                            ),
                        );
                        None
                    }
                    None => {
                        self.err(
                            s,
                            format!("{field}[{i}]"),
                            format!(
                                "`{URDF_BOUND}`: model.py's limits(p) gives no limit for `{}` (it gives: {})",
                                names[i],
                                limits.keys().cloned().collect::<Vec<_>>().join(", ")
                            ),
                        );
                        None
                    }
                }
            })
            .collect();
        out.into_iter().collect()
    }

    pub(super) fn vector(
        &mut self,
        v: &SVec<Scalar>,
        field: &str,
        names: &[String],
        what: &str,
        vars: &BTreeMap<String, f64>,
    ) -> Option<Vec<f64>> {
        if v.value.len() != names.len() {
            self.err(
                v,
                field,
                format!(
                    "expected {} values (one per {what}: {}), got {}",
                    names.len(),
                    names.join(", "),
                    v.value.len()
                ),
            );
            return None;
        }
        let out: Vec<Option<f64>> = v
            .value
            .iter()
            .enumerate()
            .map(|(i, s)| self.scalar(s, &format!("{field}[{i}]"), vars))
            .collect();
        out.into_iter().collect()
    }

    pub(super) fn weights(
        &mut self,
        v: &SVec<RawWeight>,
        field: &str,
        names: &[String],
        what: &str,
        vars: &BTreeMap<String, f64>,
    ) -> Option<Vec<Option<f64>>> {
        if v.value.len() != names.len() {
            self.err(
                v,
                field,
                format!(
                    "expected {} weights (one per {what}: {}), got {}",
                    names.len(),
                    names.join(", "),
                    v.value.len()
                ),
            );
            return None;
        }
        let mut out = Vec::with_capacity(names.len());
        let mut ok = true;
        for (i, w) in v.value.iter().enumerate() {
            let f = format!("{field}[{i}]");
            match &w.value {
                RawWeight::Free => out.push(None),
                RawWeight::Value(s) => {
                    let sp = Spanned {
                        value: s.clone(),
                        referenced: w.referenced,
                        defined: w.defined,
                    };
                    match self.scalar(&sp, &f, vars) {
                        Some(x) if x >= 0.0 => out.push(Some(x)),
                        Some(x) => {
                            self.err(
                                w,
                                &f,
                                format!("weight {x} for {what} `{}` is negative", names[i]),
                            );
                            ok = false;
                        }
                        None => ok = false,
                    }
                }
            }
        }
        ok.then_some(out)
    }

    /// `safe_input`: one value per input inside the input box; absent, zero (which must then
    /// lie in the box: a model whose inputs cannot be zero declares its own).
    pub(super) fn safe_input(
        &mut self,
        raw: Option<&SVec<Scalar>>,
        inputs_at: &SVec<String>,
        inputs: &[String],
        bounds: Option<(&[f64], &[f64])>,
        vars: &BTreeMap<String, f64>,
    ) -> Vec<f64> {
        let values = match raw {
            Some(v) => match self.vector(v, "safe_input", inputs, "input", vars) {
                Some(u) => u,
                None => return vec![0.0; inputs.len()],
            },
            None => vec![0.0; inputs.len()],
        };
        if let Some((lo, hi)) = bounds {
            for (i, u) in values.iter().enumerate() {
                if lo.len() == values.len() && !(lo[i]..=hi[i]).contains(u) {
                    let what = format!(
                        "{u} for `{}` lies outside its bounds [{}, {}]",
                        inputs[i], lo[i], hi[i]
                    );
                    match raw {
                        Some(v) => self.err(&v.value[i], format!("safe_input[{i}]"), what),
                        None => self.err(
                            inputs_at,
                            "safe_input",
                            format!(
                                "absent, so zero, but {what}: declare the input that is safe for this robot"
                            ),
                        ),
                    }
                }
            }
        }
        values
    }

    pub(super) fn tasks(
        &mut self,
        raw: &BTreeMap<String, Spanned<RawTask>>,
        states: &[String],
        vars: &BTreeMap<String, f64>,
        online: &[super::OnlineSpec],
    ) -> Vec<TaskSpec> {
        let mut out = Vec::new();
        for (name, t) in raw {
            let field = format!("tasks.{name}");
            if !is_identifier(name) || RESERVED_TASKS.contains(&name.as_str()) {
                self.err(
                    t,
                    &field,
                    format!(
                        "`{name}` cannot name a task: use letters, digits and `_`, and none of {}",
                        RESERVED_TASKS.join(", ")
                    ),
                );
                continue;
            }
            let duration = self.scalar(&t.value.duration, &format!("{field}.duration"), vars);
            if let Some(d) = duration
                && !(d > 0.0 && d.is_finite())
            {
                self.err(
                    &t.value.duration,
                    format!("{field}.duration"),
                    format!("{d} must be a positive number of seconds"),
                );
            }
            let goal = self.state_values(
                t.value.goal.as_ref(),
                &format!("{field}.goal"),
                states,
                vars,
            );
            if t.value.goal.as_ref().is_some_and(BTreeMap::is_empty) {
                self.err(t, format!("{field}.goal"), "must name at least one state");
            }
            let start = self.state_values(
                t.value.start.as_ref(),
                &format!("{field}.start"),
                states,
                vars,
            );
            let mut target = Vec::new();
            if let Some(tv) = &t.value.target {
                for (j, v) in tv.value.iter().enumerate() {
                    if let Some(x) = self.scalar(v, &format!("{field}.target[{j}]"), vars) {
                        target.push(x);
                    }
                }
            }
            let reference = match &t.value.reference {
                Some(file) => self.reference_table(file, &format!("{field}.reference"), states),
                None => String::new(),
            };
            let given = [
                t.value.goal.is_some(),
                t.value.target.is_some(),
                t.value.reference.is_some(),
            ];
            if given.iter().filter(|&&g| g).count() != 1 {
                self.err(
                    t,
                    &field,
                    "give exactly one of `goal` (state values), `target` (an endpoint) and `reference` (a CSV file beside model.yaml)",
                );
            }
            let parameters = self.task_params(
                t.value.parameters.as_ref(),
                &format!("{field}.parameters"),
                online,
                vars,
            );
            if let Some(duration) = duration {
                out.push(TaskSpec {
                    parameters,
                    name: name.clone(),
                    description: t.value.description.clone(),
                    goal,
                    target,
                    reference,
                    start,
                    duration,
                    line: t.referenced.line() as usize,
                });
            }
        }
        out
    }

    /// A map state name → value (a task's `goal` or `start`) as (state index, value); each
    /// unknown name or bad value is reported under `field.NAME`.
    pub(super) fn state_values(
        &mut self,
        map: Option<&BTreeMap<String, Spanned<Scalar>>>,
        field: &str,
        states: &[String],
        vars: &BTreeMap<String, f64>,
    ) -> Vec<(usize, f64)> {
        let mut out = Vec::new();
        for (state, v) in map.into_iter().flatten() {
            let f = format!("{field}.{state}");
            let Some(i) = states.iter().position(|s| s == state) else {
                self.err(
                    v,
                    &f,
                    format!("`{state}` is not a state (states: {})", states.join(", ")),
                );
                continue;
            };
            if let Some(x) = self.scalar(v, &f, vars) {
                out.push((i, x));
            }
        }
        out
    }

    /// Reads a task's reference table (relative to `model.yaml`'s folder) and checks its
    /// header: `t` first, then state names or `endpoint_x`, `endpoint_y`, `endpoint_z`, each
    /// once. Returns the text (empty after an error).
    pub(super) fn reference_table(
        &mut self,
        file: &Spanned<String>,
        field: &str,
        states: &[String],
    ) -> String {
        let path = self.dir.join(&file.value);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) => {
                self.err(
                    file,
                    field,
                    format!("cannot read `{}` ({}): {e}", file.value, path.display()),
                );
                return String::new();
            }
        };
        let header = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
        let cols: Vec<&str> = header.split(',').map(str::trim).collect();
        let mut seen = Vec::new();
        let mut ok = cols.first() == Some(&"t") && cols.len() > 1;
        if !ok {
            self.err(
                file,
                field,
                format!(
                    "`{}`: the header must be `t` then state names or endpoint_x/y/z, found `{header}`",
                    file.value
                ),
            );
        }
        for c in cols.iter().skip(1) {
            let known = states.iter().any(|s| s == c)
                || ["endpoint_x", "endpoint_y", "endpoint_z"].contains(c);
            if !known || seen.contains(c) {
                self.err(
                    file,
                    field,
                    format!(
                        "`{}`: column `{c}` is {} (states: {})",
                        file.value,
                        if known {
                            "given twice"
                        } else {
                            "not a state nor endpoint_x/y/z"
                        },
                        states.join(", ")
                    ),
                );
                ok = false;
            }
            seen.push(c);
        }
        if ok { text } else { String::new() }
    }

    pub(super) fn names(&mut self, v: &SVec<String>, field: &str) -> Vec<String> {
        let mut seen = BTreeMap::new();
        for (i, n) in v.value.iter().enumerate() {
            if !is_identifier(&n.value) {
                self.err(
                    n,
                    format!("{field}[{i}]"),
                    format!("`{}` is not a valid name (letters, digits, `_`; not starting with a digit)", n.value),
                );
            }
            if seen.insert(n.value.clone(), i).is_some() {
                self.err(
                    n,
                    format!("{field}[{i}]"),
                    format!("duplicate name `{}`", n.value),
                );
            }
        }
        if v.value.is_empty() {
            self.err(v, field, "must list at least one name");
        }
        v.value.iter().map(|n| n.value.clone()).collect()
    }

    pub(super) fn min_max(
        &mut self,
        at: &RawBox,
        field: &str,
        names: &[String],
        lo: &[f64],
        hi: &[f64],
    ) {
        for i in 0..names.len() {
            if lo[i] > hi[i] {
                self.err(
                    &at.min.value[i],
                    format!("{field}.min[{i}]"),
                    format!("min {} > max {} for `{}`", lo[i], hi[i], names[i]),
                );
            }
        }
    }
}
