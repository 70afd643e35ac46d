//! The checked constructors of a task (what --target, --goal, --task, --reference and the
//! Python setters build): each goal is checked against the model's box, its reachability
//! and its equilibrium.

use super::*;

pub(super) fn initial<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>() -> SVector<f64, NX> {
    SVector::from(M::INITIAL_STATE)
}

pub(super) fn finite_or<const N: usize>(v: &SVector<f64, N>) -> Result<(), TaskError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(TaskError::NotFinite {
            target: v.as_slice().to_vec(),
        })
    }
}

impl<const NX: usize, const NU: usize, const NPOS: usize> Task<NX, NU, NPOS> {
    /// The reach task to an endpoint `target` (the paper's, for any model): the
    /// equilibrium of [`equilibrium::solve`] whose endpoint is `target`, closest to the
    /// initial state; endpoint states, if the model has them, inside their box. Run
    /// length 6 s, the paper's. Set-up code.
    ///
    /// # Errors
    /// [`TaskError::NotFinite`], [`TaskError::OutsideBox`], [`TaskError::Unreachable`] (with
    /// the closest reachable endpoint) or [`TaskError::NoEquilibrium`].
    pub fn reach_checked<M: DynamicsModel<NX, NU, NPOS>>(
        target: SVector<f64, NPOS>,
    ) -> Result<Self, TaskError> {
        finite_or(&target)?;
        let mut fixed = Vec::new();
        if let Some(pos) = M::POSITION_STATES {
            for (j, &i) in pos.iter().enumerate() {
                if !(M::STATE_MIN[i]..=M::STATE_MAX[i]).contains(&target[j]) {
                    return Err(TaskError::OutsideBox {
                        model: M::NAME,
                        state: M::STATE_NAMES[i],
                        value: target[j],
                        min: M::STATE_MIN[i],
                        max: M::STATE_MAX[i],
                    });
                }
                fixed.push((i, target[j]));
            }
        }
        let s = equilibrium::solve::<M, NX, NU, NPOS>(&Problem {
            fixed,
            target: Some(target),
            equilibrium: true,
            seed: initial::<M, NX, NU, NPOS>(),
            grid: true,
        });
        if s.target_distance > REACH_TOLERANCE {
            return Err(TaskError::Unreachable {
                model: M::NAME,
                target: target.as_slice().to_vec(),
                closest: M::endpoint(&s.x).as_slice().to_vec(),
                distance: s.target_distance,
            });
        }
        if s.f_residual > EQUILIBRIUM_TOLERANCE {
            return Err(no_equilibrium::<M, NX, NU, NPOS>(
                format!("target {:?}", target.as_slice()),
                &s,
            ));
        }
        Ok(Task {
            params: ParamSchedule::nominal(),
            name: "reach".to_owned(),
            source: Source::Constant(Reference {
                x: s.x,
                u: s.u,
                endpoint: target,
            }),
            measure: Measure::Endpoint,
            duration: 6.0,
            warnings: Vec::new(),
            start: initial::<M, NX, NU, NPOS>(),
        })
    }

    /// A goal over named states (`theta = 0`, `x = 2, y = 1`): the states not named are
    /// free, set by the equilibrium closest to the initial state; the input is the
    /// equilibrium input. The error measures the named states. Run length 6 s.
    ///
    /// # Errors
    /// [`TaskError::UnknownState`], [`TaskError::BadGoal`], [`TaskError::NotFinite`],
    /// [`TaskError::GoalOutsideBox`] or [`TaskError::NoEquilibrium`].
    pub fn goal_checked<M: DynamicsModel<NX, NU, NPOS>>(
        goal: &[(&str, f64)],
    ) -> Result<Self, TaskError> {
        if goal.is_empty() {
            return Err(TaskError::BadGoal(
                "name at least one state, as NAME=VALUE".to_owned(),
            ));
        }
        let mut fixed = Vec::new();
        let mut mask = [false; NX];
        for &(name, value) in goal {
            let Some(i) = M::STATE_NAMES.iter().position(|s| *s == name) else {
                return Err(TaskError::UnknownState {
                    model: M::NAME,
                    name: name.to_owned(),
                    states: M::STATE_NAMES.join(", "),
                });
            };
            if mask[i] {
                return Err(TaskError::BadGoal(format!("`{name}` is named twice")));
            }
            if !value.is_finite() {
                return Err(TaskError::NotFinite {
                    target: goal.iter().map(|g| g.1).collect(),
                });
            }
            if !(M::STATE_MIN[i]..=M::STATE_MAX[i]).contains(&value) {
                return Err(TaskError::GoalOutsideBox {
                    model: M::NAME,
                    state: M::STATE_NAMES[i],
                    value,
                    min: M::STATE_MIN[i],
                    max: M::STATE_MAX[i],
                });
            }
            mask[i] = true;
            fixed.push((i, value));
        }
        let s = equilibrium::solve::<M, NX, NU, NPOS>(&Problem {
            fixed,
            target: None,
            equilibrium: true,
            seed: initial::<M, NX, NU, NPOS>(),
            grid: true,
        });
        let at = goal
            .iter()
            .map(|(n, v)| format!("{n}={v}"))
            .collect::<Vec<_>>()
            .join(",");
        if s.target_distance > REACH_TOLERANCE {
            return Err(TaskError::GoalUnreachable {
                model: M::NAME,
                goal: at,
                closest: M::endpoint(&s.x).as_slice().to_vec(),
                distance: s.target_distance,
            });
        }
        if s.f_residual > EQUILIBRIUM_TOLERANCE {
            return Err(no_equilibrium::<M, NX, NU, NPOS>(format!("goal {at}"), &s));
        }
        Ok(Task {
            params: ParamSchedule::nominal(),
            name: "goal".to_owned(),
            source: Source::Constant(Reference {
                x: s.x,
                u: s.u,
                endpoint: M::endpoint(&s.x),
            }),
            measure: Measure::States(mask),
            duration: 6.0,
            warnings: Vec::new(),
            start: initial::<M, NX, NU, NPOS>(),
        })
    }

    /// Eq. 45's tracking task (a planar endpoint). For a model whose endpoint is a pair of
    /// states the path is written into them; otherwise it is solved every δ/4 for the
    /// other states (quasi-static: u_ref is the input closest to holding each point). A
    /// path that leaves the reachable set is a warning (the paper's own path ends 0.27 m
    /// outside its arm's reach). Run length 4 s.
    ///
    /// # Errors
    /// [`TaskError::TrackNotPlanar`].
    pub fn track_checked<M: DynamicsModel<NX, NU, NPOS>>() -> Result<Self, TaskError> {
        if NPOS != 2 {
            return Err(TaskError::TrackNotPlanar {
                model: M::NAME,
                npos: NPOS,
            });
        }
        let dt = M::SAMPLE_PERIOD / 4.0;
        let knots = (4.0 / dt).ceil() as usize;
        let mut ts = Vec::with_capacity(knots + 1);
        let mut refs = Vec::with_capacity(knots + 1);
        let mut seed = initial::<M, NX, NU, NPOS>();
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..=knots {
            let t = (i as f64 * dt).min(4.0);
            let target = eq45_point::<NPOS>(t);
            let fixed = M::POSITION_STATES
                .map(|pos| {
                    pos.iter()
                        .enumerate()
                        .map(|(j, &i)| (i, target[j]))
                        .collect()
                })
                .unwrap_or_default();
            let mut p = Problem {
                fixed,
                target: Some(target),
                equilibrium: false,
                seed,
                grid: false,
            };
            let mut s = equilibrium::solve::<M, NX, NU, NPOS>(&p);
            if s.target_distance > REACH_TOLERANCE {
                p.grid = true;
                s = equilibrium::solve::<M, NX, NU, NPOS>(&p);
            }
            if s.target_distance > worst.1 {
                worst = (t, s.target_distance);
            }
            seed = s.x;
            ts.push(t);
            refs.push(Reference {
                x: s.x,
                u: s.u,
                endpoint: target,
            });
        }
        let mut warnings = Vec::new();
        if worst.1 > REACH_TOLERANCE {
            warnings.push(format!(
                "task track: Eq. 45's path leaves the reach of model `{}`: {:.4} away at t = {:.3} s (the farthest point); the controller follows it as closely as it can",
                M::NAME,
                worst.1,
                worst.0
            ));
        }
        let source = match M::POSITION_STATES {
            // The paper's arm: the path exactly, the other states and u from the start.
            Some(pos) => Source::Eq45 {
                rest: Reference {
                    x: refs[0].x,
                    u: SVector::zeros(),
                    endpoint: refs[0].endpoint,
                },
                pos,
            },
            None => Source::Table { t: ts, knots: refs },
        };
        Ok(Task {
            params: ParamSchedule::nominal(),
            name: "track".to_owned(),
            source,
            measure: Measure::Endpoint,
            duration: 4.0,
            warnings,
            start: initial::<M, NX, NU, NPOS>(),
        })
    }

    /// The model's task called `name` (`tasks` of its model.yaml), checked as
    /// [`Self::goal_checked`] or [`Self::reach_checked`], under its name and run length.
    ///
    /// # Errors
    /// [`TaskError::UnknownTask`], or the goal's or target's error.
    pub fn named<M: DynamicsModel<NX, NU, NPOS>>(name: &str) -> Result<Self, TaskError> {
        let Some(t) = M::TASKS.iter().find(|t| t.name == name) else {
            let mut known = vec!["reach", "track"];
            known.extend(M::TASKS.iter().map(|t| t.name));
            return Err(TaskError::UnknownTask {
                model: M::NAME,
                name: name.to_owned(),
                known: known.join(", "),
            });
        };
        let task = if !t.reference.is_empty() {
            Self::reference_checked::<M>(t.reference)?
        } else if t.goal.is_empty() {
            if t.target.len() != NPOS {
                // Codegen refuses this; a hand-written model may not.
                return Err(TaskError::BadGoal(format!(
                    "task `{}` of model `{}` has a target of {} coordinates; the endpoint has {NPOS}",
                    t.name,
                    M::NAME,
                    t.target.len()
                )));
            }
            Self::reach_checked::<M>(SVector::from_fn(|i, _| t.target[i]))?
        } else {
            Self::goal_checked::<M>(t.goal)?
        };
        let task = if t.start.is_empty() {
            task
        } else {
            task.with_start_checked::<M>(t.start)?
        };
        let params = if t.parameter_table.is_empty() {
            ParamSchedule::held::<M, NX, NU, NPOS>(t.parameters)?
        } else {
            ParamSchedule::from_csv::<M, NX, NU, NPOS>(t.parameter_table)?
        };
        Ok(task
            .with_name(t.name)
            .with_duration(t.duration)
            .with_parameters(params))
    }

    /// A user's reference table: a header `t,NAME,…` naming states and/or the endpoint's
    /// coordinates (`endpoint_x`, `endpoint_y`, `endpoint_z`), one row per time (strictly
    /// increasing, from 0), linearly interpolated and held after the last row. Each row is
    /// solved for the states it does not name (from the previous row's solution). A value
    /// outside its bounds or an unreachable row is an error naming the first bad line; a
    /// state that must move faster than any input can move it is a warning. The error
    /// measures the named states (the endpoint when only it is named). Run length: the
    /// last row's time.
    ///
    /// # Errors
    /// [`TaskError::ReferenceFormat`], [`TaskError::ReferenceOutsideBox`] or
    /// [`TaskError::ReferenceUnreachable`].
    pub fn reference_checked<M: DynamicsModel<NX, NU, NPOS>>(csv: &str) -> Result<Self, TaskError> {
        const ENDPOINT: [&str; 3] = ["endpoint_x", "endpoint_y", "endpoint_z"];
        let fmt = |line: usize, message: String| TaskError::ReferenceFormat { line, message };
        let mut lines = csv
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, header)) = lines.next() else {
            return Err(fmt(
                1,
                "the table is empty (expected a header `t,NAME,...`)".to_owned(),
            ));
        };
        let cols: Vec<&str> = header.split(',').map(str::trim).collect();
        if cols.first() != Some(&"t") {
            return Err(fmt(
                1,
                format!("the first column must be `t`, not `{}`", cols[0]),
            ));
        }
        #[derive(Clone, Copy, PartialEq)]
        enum Col {
            State(usize),
            Endpoint(usize),
        }
        let mut map = Vec::new();
        for &c in &cols[1..] {
            let col = if let Some(i) = M::STATE_NAMES.iter().position(|s| *s == c) {
                Col::State(i)
            } else if let Some(j) = ENDPOINT[..NPOS].iter().position(|s| *s == c) {
                Col::Endpoint(j)
            } else {
                return Err(fmt(
                    1,
                    format!(
                        "unknown column `{c}`: model `{}` has states {} and endpoint coordinates {}",
                        M::NAME,
                        M::STATE_NAMES.join(", "),
                        ENDPOINT[..NPOS].join(", ")
                    ),
                ));
            };
            if map.contains(&col) {
                return Err(fmt(1, format!("column `{c}` appears twice")));
            }
            map.push(col);
        }
        if map.is_empty() {
            return Err(fmt(
                1,
                "name at least one state or endpoint coordinate after `t`".to_owned(),
            ));
        }
        let has_endpoint = map.iter().any(|c| matches!(c, Col::Endpoint(_)));
        let mut mask = [false; NX];
        for c in &map {
            if let Col::State(i) = c {
                mask[*i] = true;
            }
        }
        let rate = rate_bounds::<M, NX, NU, NPOS>();
        let mut ts: Vec<f64> = Vec::new();
        let mut refs: Vec<Reference<NX, NU, NPOS>> = Vec::new();
        let mut seed = initial::<M, NX, NU, NPOS>();
        let mut warnings = Vec::new();
        for (i, text) in lines {
            let line = i + 1;
            let vals: Vec<&str> = text.split(',').map(str::trim).collect();
            if vals.len() != cols.len() {
                return Err(fmt(
                    line,
                    format!("{} values, the header has {}", vals.len(), cols.len()),
                ));
            }
            let mut nums = Vec::with_capacity(vals.len());
            for (v, c) in vals.iter().zip(&cols) {
                match v.parse::<f64>() {
                    Ok(x) if x.is_finite() => nums.push(x),
                    _ => return Err(fmt(line, format!("`{c}` = `{v}` is not a finite number"))),
                }
            }
            let t = nums[0];
            if ts.is_empty() && t < 0.0 {
                return Err(fmt(line, format!("t = {t} is negative")));
            }
            if let Some(&last) = ts.last()
                && t <= last
            {
                return Err(fmt(
                    line,
                    format!("t = {t} does not increase (the row before has t = {last})"),
                ));
            }
            let mut fixed = Vec::new();
            let mut target = SVector::<f64, NPOS>::zeros();
            for (c, &v) in map.iter().zip(&nums[1..]) {
                match *c {
                    Col::State(s) => {
                        if !(M::STATE_MIN[s]..=M::STATE_MAX[s]).contains(&v) {
                            return Err(TaskError::ReferenceOutsideBox {
                                line,
                                model: M::NAME,
                                state: M::STATE_NAMES[s],
                                value: v,
                                min: M::STATE_MIN[s],
                                max: M::STATE_MAX[s],
                            });
                        }
                        fixed.push((s, v));
                    }
                    Col::Endpoint(j) => target[j] = v,
                }
            }
            let mut p = Problem {
                fixed,
                target: has_endpoint.then_some(target),
                equilibrium: false,
                seed,
                grid: refs.is_empty(),
            };
            let mut s = equilibrium::solve::<M, NX, NU, NPOS>(&p);
            if s.target_distance > REACH_TOLERANCE && !p.grid {
                p.grid = true;
                s = equilibrium::solve::<M, NX, NU, NPOS>(&p);
            }
            if s.target_distance > REACH_TOLERANCE {
                return Err(TaskError::ReferenceUnreachable {
                    line,
                    t,
                    model: M::NAME,
                    closest: M::endpoint(&s.x).as_slice().to_vec(),
                    distance: s.target_distance,
                });
            }
            if let (Some(&t0), Some(r0)) = (ts.last(), refs.last()) {
                for i in (0..NX).filter(|&i| mask[i]) {
                    let need = (s.x[i] - r0.x[i]).abs() / (t - t0);
                    if need > rate[i] * (1.0 + 1e-9) && warnings.len() < 5 {
                        warnings.push(format!(
                            "reference line {line} (t = {t}): {} must change at {need:.4}/s, faster than any input moves it within the bounds ({:.4}/s); the robot cannot follow it there",
                            M::STATE_NAMES[i],
                            rate[i]
                        ));
                    }
                }
            }
            seed = s.x;
            ts.push(t);
            refs.push(Reference {
                x: s.x,
                u: s.u,
                endpoint: if has_endpoint {
                    target
                } else {
                    M::endpoint(&s.x)
                },
            });
        }
        let Some(&end) = ts.last() else {
            return Err(fmt(2, "the table has a header but no rows".to_owned()));
        };
        let measure = if mask.iter().any(|&m| m) {
            Measure::States(mask)
        } else {
            Measure::Endpoint
        };
        Ok(Task {
            params: ParamSchedule::nominal(),
            name: "reference".to_owned(),
            source: Source::Table { t: ts, knots: refs },
            measure,
            duration: end.max(M::SAMPLE_PERIOD),
            warnings,
            start: initial::<M, NX, NU, NPOS>(),
        })
    }
}

pub(super) fn no_equilibrium<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    at: String,
    s: &equilibrium::Solution<NX, NU, NPOS>,
) -> TaskError {
    TaskError::NoEquilibrium {
        model: M::NAME,
        at,
        residual: s.f_residual,
        x: s.x.as_slice().to_vec(),
        u: s.u.as_slice().to_vec(),
    }
}

/// sup |f_i| over the box X × U, estimated from 4096 seeded samples and the corners of U at
/// the box centre: how fast state i can move at most.
pub(super) fn rate_bounds<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>() -> SVector<f64, NX> {
    let mut rng = crate::rng::SplitMix64::new(0x7261_7465);
    let mut best = SVector::<f64, NX>::zeros();
    let lerp = |lo: f64, hi: f64, s: f64| lo + (hi - lo) * s;
    for _ in 0..4096 {
        let x = SVector::<f64, NX>::from_fn(|i, _| {
            lerp(M::STATE_MIN[i], M::STATE_MAX[i], rng.next_f64())
        });
        let u = SVector::<f64, NU>::from_fn(|j, _| {
            if rng.next_f64() < 0.5 {
                M::INPUT_MIN[j]
            } else {
                M::INPUT_MAX[j]
            }
        });
        best = best.sup(&M::f(&x, &u).abs());
    }
    best
}

/// The reachable endpoint closest to `target` and its distance (the projected solve of
/// [`equilibrium::solve`] without the equilibrium condition). Set-up code.
pub fn closest_reachable<
    M: DynamicsModel<NX, NU, NPOS>,
    const NX: usize,
    const NU: usize,
    const NPOS: usize,
>(
    target: &SVector<f64, NPOS>,
) -> (SVector<f64, NPOS>, f64) {
    let fixed = M::POSITION_STATES
        .map(|pos| {
            pos.iter()
                .enumerate()
                .map(|(j, &i)| (i, target[j].clamp(M::STATE_MIN[i], M::STATE_MAX[i])))
                .collect()
        })
        .unwrap_or_default();
    let s = equilibrium::solve::<M, NX, NU, NPOS>(&Problem {
        fixed,
        target: Some(*target),
        equilibrium: false,
        seed: initial::<M, NX, NU, NPOS>(),
        grid: true,
    });
    (M::endpoint(&s.x), s.target_distance)
}
