//! A task's online parameters over time: values held over the run (`--param`, a task's
//! `parameters: {…}`, `Controller::set_parameters`) or a schedule (`--parameters FILE.csv`,
//! a task's `parameters: file.csv`): header `t` then online parameter names, rows
//! interpolated linearly, held after the last. The controller gives each stage of its
//! horizon the value at that stage's time (a preview, as acados' per-stage `p`); the plant
//! and the run files the value at each time.

use crate::model::DynamicsModel;

use super::TaskError;

/// Online parameter values over time. No allocation after it is made.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ParamSchedule {
    /// The online parameter (index in `ONLINE_PARAMS`) of each column.
    cols: Vec<usize>,
    /// Knot times, increasing (one knot: held for all time).
    t: Vec<f64>,
    /// Values, knot after knot, `cols.len()` each.
    values: Vec<f64>,
}

impl ParamSchedule {
    /// No values: every online parameter at its nominal value.
    #[must_use]
    pub fn nominal() -> Self {
        Self::default()
    }

    /// Whether it sets nothing.
    #[must_use]
    pub fn is_nominal(&self) -> bool {
        self.cols.is_empty()
    }

    /// `values` (by name) held for all time.
    ///
    /// # Errors
    /// [`TaskError::BadParameter`] for a name that is not one of `M`'s online parameters,
    /// a name given twice, or a value outside its range.
    pub fn held<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        values: &[(&str, f64)],
    ) -> Result<Self, TaskError> {
        let mut s = ParamSchedule {
            t: vec![0.0],
            ..Self::default()
        };
        for &(name, v) in values {
            let i = index_of::<M, NX, NU, NPOS>(name)?;
            if s.cols.contains(&i) {
                return Err(TaskError::BadParameter(format!("`{name}` is given twice")));
            }
            check_value::<M, NX, NU, NPOS>(i, v, None)?;
            s.cols.push(i);
            s.values.push(v);
        }
        if s.cols.is_empty() {
            return Ok(Self::nominal());
        }
        Ok(s)
    }

    /// `values` held for all time over this schedule's held values (a schedule of one knot;
    /// a table's are dropped, those parameters back at their nominal values).
    ///
    /// # Errors
    /// As [`Self::held`].
    pub fn with_held<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        &self,
        values: &[(&str, f64)],
    ) -> Result<Self, TaskError> {
        let mut merged: Vec<(&str, f64)> = Vec::new();
        if self.t.len() == 1 {
            for (j, &c) in self.cols.iter().enumerate() {
                let name = M::ONLINE_PARAMS[c].name;
                if !values.iter().any(|(n, _)| *n == name) {
                    merged.push((name, self.values[j]));
                }
            }
        }
        merged.extend_from_slice(values);
        Self::held::<M, NX, NU, NPOS>(&merged)
    }

    /// A schedule from CSV text: a header `t` then online parameter names (each once), rows
    /// with t strictly increasing and each value within its range (`#` comments and blank
    /// lines skipped).
    ///
    /// # Errors
    /// [`TaskError::BadParameter`] naming the line and the value.
    pub fn from_csv<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        csv: &str,
    ) -> Result<Self, TaskError> {
        let mut lines = csv
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
        let Some((_, header)) = lines.next() else {
            return Err(TaskError::BadParameter(
                "the parameter table is empty".to_owned(),
            ));
        };
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        if names.first() != Some(&"t") || names.len() < 2 {
            return Err(TaskError::BadParameter(format!(
                "line 1: the header must be `t` then online parameter names, found `{header}`"
            )));
        }
        let mut s = ParamSchedule::default();
        for name in &names[1..] {
            let i = index_of::<M, NX, NU, NPOS>(name)?;
            if s.cols.contains(&i) {
                return Err(TaskError::BadParameter(format!(
                    "line 1: column `{name}` is given twice"
                )));
            }
            s.cols.push(i);
        }
        for (n, line) in lines {
            let vals: Vec<&str> = line.split(',').map(str::trim).collect();
            if vals.len() != names.len() {
                return Err(TaskError::BadParameter(format!(
                    "line {}: {} values, the header has {}",
                    n + 1,
                    vals.len(),
                    names.len()
                )));
            }
            let num = |v: &str| -> Result<f64, TaskError> {
                v.parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        TaskError::BadParameter(format!(
                            "line {}: `{v}` is not a finite number",
                            n + 1
                        ))
                    })
            };
            let t = num(vals[0])?;
            if s.t.last().is_some_and(|&last| t <= last) {
                return Err(TaskError::BadParameter(format!(
                    "line {}: t = {t} does not increase",
                    n + 1
                )));
            }
            s.t.push(t);
            for (j, v) in vals[1..].iter().enumerate() {
                let x = num(v)?;
                check_value::<M, NX, NU, NPOS>(s.cols[j], x, Some(n + 1))?;
                s.values.push(x);
            }
        }
        if s.t.is_empty() {
            return Err(TaskError::BadParameter(
                "the parameter table has no rows".to_owned(),
            ));
        }
        Ok(s)
    }

    /// Writes the scheduled parameters' values at time `t` into `out` (indexed as
    /// `ONLINE_PARAMS`); the others are left as they are. No allocation.
    pub fn write(&self, t: f64, out: &mut [f64]) {
        let m = self.cols.len();
        if m == 0 {
            return;
        }
        let i = self.t.partition_point(|&s| s <= t);
        for (j, &c) in self.cols.iter().enumerate() {
            let v = if i == 0 {
                self.values[j]
            } else if i == self.t.len() {
                self.values[(i - 1) * m + j]
            } else {
                let s = (t - self.t[i - 1]) / (self.t[i] - self.t[i - 1]);
                let (a, b) = (self.values[(i - 1) * m + j], self.values[i * m + j]);
                a + (b - a) * s
            };
            if let Some(o) = out.get_mut(c) {
                *o = v;
            }
        }
    }

    /// The value of every online parameter of `M` at time `t` (nominal where not set).
    pub fn values_at<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        &self,
        t: f64,
        out: &mut [f64],
    ) {
        for (o, p) in out.iter_mut().zip(M::ONLINE_PARAMS) {
            *o = p.nominal;
        }
        self.write(t, out);
    }
}

fn index_of<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>(
    name: &str,
) -> Result<usize, TaskError> {
    M::ONLINE_PARAMS
        .iter()
        .position(|p| p.name == name)
        .ok_or_else(|| {
            TaskError::BadParameter(if M::ONLINE_PARAMS.is_empty() {
                format!(
                    "model `{}` has no online parameters (`{name}` given)",
                    M::NAME
                )
            } else {
                format!(
                    "`{name}` is not an online parameter of model `{}` (online parameters: {})",
                    M::NAME,
                    M::ONLINE_PARAMS
                        .iter()
                        .map(|p| p.name)
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })
        })
}

fn check_value<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    i: usize,
    v: f64,
    line: Option<usize>,
) -> Result<(), TaskError> {
    let p = &M::ONLINE_PARAMS[i];
    if p.admits(v) {
        return Ok(());
    }
    let at = line.map_or(String::new(), |l| format!("line {l}: "));
    Err(TaskError::BadParameter(format!(
        "{at}{} = {v} lies outside its online range [{}, {}] (the certified bounds hold there only)",
        p.name, p.min, p.max
    )))
}
