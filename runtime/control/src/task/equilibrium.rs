//! The projected solve behind every goal and target: a state and input within the boxes
//! with f(x, u) = 0 (an equilibrium), the named states at their values and, for a target,
//! endpoint(x) = target. Set-up code (allocates), never the control loop.
//!
//! A model whose endpoint is also a state (the paper's arm) keeps those states equal to
//! endpoint(x): they are not unknowns but written from the others after every step, and a
//! value asked of them is a target on that endpoint coordinate.

use nalgebra::{DMatrix, DVector, SVector};

use crate::model::DynamicsModel;

/// What the solve must meet.
#[derive(Debug, Clone)]
pub struct Problem<const NX: usize, const NPOS: usize> {
    /// States held at a value: (index, value).
    pub fixed: Vec<(usize, f64)>,
    /// The endpoint to reach, if any.
    pub target: Option<SVector<f64, NPOS>>,
    /// Whether f(x, u) = 0 is required (goals), or only wanted (a moving reference).
    pub equilibrium: bool,
    /// Where to start: the solution closest to it (in box-scaled distance) wins.
    pub seed: SVector<f64, NX>,
    /// Also start from a grid over the free states (3 per state, the first 6); without
    /// it only from the seed (a warm start, e.g. a reference's next row).
    pub grid: bool,
}

/// The best point found and how far it is from meeting [`Problem`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution<const NX: usize, const NU: usize, const NPOS: usize> {
    /// State.
    pub x: SVector<f64, NX>,
    /// Input (the equilibrium input u_ref when `f_residual` is 0).
    pub u: SVector<f64, NU>,
    /// ‖f(x, u)‖.
    pub f_residual: f64,
    /// ‖endpoint(x) − target‖ over the coordinates asked for (0 without any).
    pub target_distance: f64,
}

/// ‖f‖ below this counts as an equilibrium (the state derivative's units per second).
pub const EQUILIBRIUM_TOLERANCE: f64 = 1e-8;

const ITERATIONS: usize = 200;

/// The endpoint coordinates asked for: the target's, and those of fixed endpoint states.
fn endpoint_goal<M, const NX: usize, const NU: usize, const NPOS: usize>(
    p: &Problem<NX, NPOS>,
) -> ([bool; NPOS], SVector<f64, NPOS>)
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let mut mask = [false; NPOS];
    let mut goal = SVector::<f64, NPOS>::zeros();
    if let Some(t) = p.target {
        mask = [true; NPOS];
        goal = t;
    }
    if let Some(pos) = M::POSITION_STATES {
        for &(i, v) in &p.fixed {
            if let Some(j) = pos.iter().position(|&q| q == i) {
                mask[j] = true;
                goal[j] = v;
            }
        }
    }
    (mask, goal)
}

/// Projected Levenberg–Marquardt on w²‖f(x, u)‖² + ‖endpoint(x) − target‖² over the free
/// states and the inputs, clamped to the boxes, from the seed and (with `grid`) a grid of
/// 3 starts per free state (the first 6); the best by residual, ties (both met) broken by
/// the distance from the seed. w = 1 for an equilibrium, 10⁻³ when f only breaks ties.
pub fn solve<M, const NX: usize, const NU: usize, const NPOS: usize>(
    p: &Problem<NX, NPOS>,
) -> Solution<NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let dependent = |i: usize| M::POSITION_STATES.is_some_and(|pos| pos.contains(&i));
    let free: Vec<usize> = (0..NX)
        .filter(|&i| !dependent(i) && !p.fixed.iter().any(|&(j, _)| j == i))
        .collect();
    let mut base = p.seed;
    for &(i, v) in &p.fixed {
        base[i] = v;
    }
    let u0 = M::clamp_input(&SVector::zeros());
    let mut starts = vec![base];
    if p.grid {
        let n = free.len().min(6);
        for code in 0..3usize.pow(n as u32) {
            let mut x = base;
            let mut c = code;
            for &i in free.iter().take(n) {
                let f = [0.15, 0.5, 0.85][c % 3];
                c /= 3;
                x[i] = M::STATE_MIN[i] + f * (M::STATE_MAX[i] - M::STATE_MIN[i]);
            }
            starts.push(x);
        }
    }
    let width = SVector::<f64, NX>::from_fn(|i, _| {
        if free.contains(&i) {
            1.0 / (M::STATE_MAX[i] - M::STATE_MIN[i]).max(1e-9)
        } else {
            0.0
        }
    });
    let distance = |x: &SVector<f64, NX>| (x - p.seed).component_mul(&width).norm();
    let met = |s: &Solution<NX, NU, NPOS>| {
        s.target_distance <= super::REACH_TOLERANCE
            && (!p.equilibrium || s.f_residual <= EQUILIBRIUM_TOLERANCE)
    };
    let mut best: Option<(Solution<NX, NU, NPOS>, f64)> = None;
    for x in starts {
        let s = descend::<M, NX, NU, NPOS>(p, &free, x, u0);
        let merit = s.f_residual.powi(2) + s.target_distance.powi(2);
        let better = match &best {
            None => true,
            Some((b, bm)) => match (met(&s), met(b)) {
                (true, true) => distance(&s.x) < distance(&b.x) - 1e-9,
                (true, false) => true,
                (false, true) => false,
                (false, false) => merit < *bm,
            },
        };
        if better {
            best = Some((s, merit));
        }
    }
    let mut s = best.map_or(
        Solution {
            x: base,
            u: u0,
            f_residual: f64::INFINITY,
            target_distance: f64::INFINITY,
        },
        |(s, _)| s,
    );
    // The values asked for, exactly (an endpoint state agrees with them to the tolerance).
    for &(i, v) in &p.fixed {
        s.x[i] = v;
    }
    s
}

fn descend<M, const NX: usize, const NU: usize, const NPOS: usize>(
    p: &Problem<NX, NPOS>,
    free: &[usize],
    mut x: SVector<f64, NX>,
    mut u: SVector<f64, NU>,
) -> Solution<NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let (mask, goal) = endpoint_goal::<M, NX, NU, NPOS>(p);
    let coords: Vec<usize> = (0..NPOS).filter(|&j| mask[j]).collect();
    // Without the equilibrium condition f only breaks ties: the target comes first.
    let w = if p.equilibrium { 1.0 } else { 1e-3 };
    let nz = free.len() + NU;
    let rows = NX + coords.len();
    let project = |x: &mut SVector<f64, NX>, u: &mut SVector<f64, NU>| {
        for &i in free {
            x[i] = x[i].clamp(M::STATE_MIN[i], M::STATE_MAX[i]);
        }
        *u = M::clamp_input(u);
        if let Some(pos) = M::POSITION_STATES {
            let e = M::endpoint(x);
            for (j, &i) in pos.iter().enumerate() {
                x[i] = e[j];
            }
        }
    };
    let residual = |x: &SVector<f64, NX>, u: &SVector<f64, NU>| {
        let mut r = DVector::<f64>::zeros(rows);
        r.rows_mut(0, NX).copy_from(&(M::f(x, u) * w));
        let e = M::endpoint(x) - goal;
        for (a, &j) in coords.iter().enumerate() {
            r[NX + a] = e[j];
        }
        r
    };
    project(&mut x, &mut u);
    let mut r = residual(&x, &u);
    let mut lambda = 1e-3;
    for _ in 0..ITERATIONS {
        if r.norm() < 1e-13 {
            break;
        }
        // With dependent endpoint states, ∂/∂x_i includes their change ∂endpoint/∂x_i.
        let (mut ax, bu) = (M::jac_x(&x, &u), M::jac_u(&x, &u));
        let ej = M::endpoint_jac(&x);
        if let Some(pos) = M::POSITION_STATES {
            let mut extra = nalgebra::SMatrix::<f64, NX, NX>::zeros();
            for (j, &q) in pos.iter().enumerate() {
                for i in 0..NX {
                    for row in 0..NX {
                        extra[(row, i)] += ax[(row, q)] * ej[(j, i)];
                    }
                }
            }
            ax += extra;
        }
        let mut jac = DMatrix::<f64>::zeros(rows, nz);
        for (c, &i) in free.iter().enumerate() {
            jac.view_mut((0, c), (NX, 1)).copy_from(&(ax.column(i) * w));
            for (a, &j) in coords.iter().enumerate() {
                jac[(NX + a, c)] = ej[(j, i)];
            }
        }
        for j in 0..NU {
            jac.view_mut((0, free.len() + j), (NX, 1))
                .copy_from(&(bu.column(j) * w));
        }
        let g = jac.transpose() * &jac;
        let rhs = -(jac.transpose() * &r);
        let mut stepped = false;
        while lambda <= 1e12 {
            let mut h = g.clone();
            for a in 0..nz {
                h[(a, a)] += lambda * (1.0 + g[(a, a)]);
            }
            let Some(step) = h.lu().solve(&rhs) else {
                lambda *= 10.0;
                continue;
            };
            let (mut xt, mut ut) = (x, u);
            for (c, &i) in free.iter().enumerate() {
                xt[i] += step[c];
            }
            for j in 0..NU {
                ut[j] += step[free.len() + j];
            }
            project(&mut xt, &mut ut);
            let rt = residual(&xt, &ut);
            if rt.norm() < r.norm() {
                let gain = r.norm() - rt.norm();
                x = xt;
                u = ut;
                r = rt;
                lambda = (lambda * 0.3).max(1e-12);
                stepped = gain > 1e-15;
                break;
            }
            lambda *= 10.0;
        }
        if !stepped {
            break;
        }
    }
    let e = M::endpoint(&x) - goal;
    Solution {
        x,
        u,
        f_residual: M::f(&x, &u).norm(),
        target_distance: coords.iter().map(|&j| e[j] * e[j]).sum::<f64>().sqrt(),
    }
}
