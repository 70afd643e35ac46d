//! General linear rows `c·x_k + d·u_k ≤ b`, hard and soft, through the one OCP
//! description: the Riccati interior-point solver and Clarabel (the layout assembled from
//! the same structure and data) reach the same optimum on 1000 random well-posed
//! instances of three shapes (an unstable 2-state system, a 4-state 2-input one, the
//! arm's 5 × 3 size; boxes, a terminal cone with and without its slack, rows at stage 0
//! and N, on half of them a general quadratic cost: full stage blocks H_k and linear terms
//! q_k, r_k); a hard row that no input can meet is reported infeasible, and the same row
//! soft is solved with exactly the slack it needs.

use nalgebra::{SMatrix, SVector};
use smooth_mpc_control::engine::{EngineStatus, OcpEngine, Solver};
use smooth_mpc_control::model::WeightedHessian;
use smooth_mpc_control::qp::{
    self, LinearBlock, LinearRow, Ocp2Data, Ocp2Structure, QpSolver, QpStatus, StageHessian,
    StageLinear,
};
use smooth_mpc_control::riccati::{RiccatiSettings, RiccatiSolver};
use smooth_mpc_tests::{Rng, qp_violation, riccati_z};

/// A random instance of dims (NX, NU): its structure and data, well posed (Q, R, P > 0;
/// a strictly feasible point by construction for every hard row, box and the cone).
fn instance<const NX: usize, const NU: usize>(
    rng: &mut Rng,
    unstable: bool,
) -> (Ocp2Structure, Ocp2Data<NX, NU>) {
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.next_f64();
    let n = 4 + (u(0.0, 1.0) * 12.0) as usize;
    let terminal = u(0.0, 1.0) < 0.7;
    let terminal_slack = terminal && u(0.0, 1.0) < 0.6;
    let state_bounds: Vec<usize> = (0..NX).filter(|_| u(0.0, 1.0) < 0.6).collect();
    let input_bounds: Vec<usize> = (0..NU).filter(|_| u(0.0, 1.0) < 0.8).collect();
    // A general quadratic cost on half the instances: full stage blocks and linear terms.
    let stage_costs = u(0.0, 1.0) < 0.5;
    // Blocks: a few stages (0 and N among the candidates), 1–3 rows each, hard or soft.
    let mut linear = Vec::new();
    let mut k = 0;
    while k <= n {
        if u(0.0, 1.0) < 0.35 || (k == n && linear.is_empty()) {
            linear.push(LinearBlock {
                stage: k,
                rows: 1 + (u(0.0, 1.0) * 3.0) as usize,
                soft: u(0.0, 1.0) < 0.5,
            });
        }
        k += 1 + (u(0.0, 1.0) * 3.0) as usize;
    }
    let s = Ocp2Structure {
        nx: NX,
        nu: NU,
        n,
        state_bounds,
        input_bounds,
        terminal,
        terminal_slack,
        initial_cone: false,
        feedback: false,
        linear,
        stage_costs,
    };
    let mut d = Ocp2Data::<NX, NU>::for_structure(&s);
    let gain = if unstable { 1.15 } else { 0.95 };
    for k in 0..n {
        d.a[k] = SMatrix::from_fn(|i, j| if i == j { gain } else { u(-0.25, 0.25) });
        d.b[k] = SMatrix::from_fn(|_, _| u(-1.0, 1.0));
        d.c[k] = SVector::from_fn(|_, _| u(-0.05, 0.05));
    }
    d.q = SVector::from_fn(|_, _| u(0.1, 3.0));
    d.r = SVector::from_fn(|_, _| u(0.05, 1.0));
    for k in 0..=n {
        d.x_ref[k] = SVector::from_fn(|_, _| u(-1.0, 1.0));
    }
    for k in 0..n {
        d.u_ref[k] = SVector::from_fn(|_, _| u(-0.2, 0.2));
    }
    if stage_costs {
        for _ in 0..=n {
            d.stage_linear.push(StageLinear {
                q: SVector::from_fn(|_, _| u(-1.0, 1.0)),
                r: SVector::from_fn(|_, _| u(-1.0, 1.0)),
            });
        }
        for _ in 0..n {
            // H = GGᵀ ≥ 0 on (x, u), around a random point.
            let gx = SMatrix::<f64, NX, NX>::from_fn(|_, _| u(-0.6, 0.6));
            let gu = SMatrix::<f64, NU, NX>::from_fn(|_, _| u(-0.6, 0.6));
            d.stage_hessians.push(StageHessian {
                h: WeightedHessian {
                    xx: gx * gx.transpose(),
                    ux: gu * gx.transpose(),
                    uu: gu * gu.transpose(),
                },
                x: SVector::from_fn(|_, _| u(-1.0, 1.0)),
                u: SVector::from_fn(|_, _| u(-1.0, 1.0)),
            });
        }
    }
    let m = SMatrix::<f64, NX, NX>::from_fn(|_, _| u(-1.0, 1.0));
    d.terminal_p = m * m.transpose() + SMatrix::identity() * u(0.5, 3.0);
    d.terminal_factor = d.terminal_p.cholesky().expect("P > 0").l().transpose();
    d.x_hat = SVector::from_fn(|_, _| u(-1.0, 1.0));
    d.slack_weight = u(5.0, 200.0);
    // A feasible point: small inputs rolled out from x̂; every bound holds there with a
    // margin.
    let mut xs = vec![d.x_hat];
    let mut us = Vec::new();
    for k in 0..n {
        let v = SVector::<f64, NU>::from_fn(|_, _| u(-0.3, 0.3));
        xs.push(d.a[k] * xs[k] + d.b[k] * v + d.c[k]);
        us.push(v);
    }
    for ((lo, hi), x) in d.x_min.iter_mut().zip(&mut d.x_max).zip(&xs) {
        *lo = x.map(|v| v - u(0.05, 1.0));
        *hi = x.map(|v| v + u(0.05, 1.0));
    }
    for ((lo, hi), v) in d.u_min.iter_mut().zip(&mut d.u_max).zip(&us) {
        *lo = v.map(|v| v - u(0.05, 1.0));
        *hi = v.map(|v| v + u(0.05, 1.0));
    }
    let e = d.terminal_factor * (xs[n] - d.x_ref[n]);
    d.eps = if terminal_slack {
        // Often active, and at times not reachable: the slack takes it.
        (e.norm() * u(0.2, 1.2)).max(0.05)
    } else {
        e.norm() + u(0.05, 0.5)
    };
    let mut row = 0;
    for b in &s.linear {
        for _ in 0..b.rows {
            let r = &mut d.linear[row];
            r.c = SVector::from_fn(|_, _| u(-1.0, 1.0));
            r.d = SVector::from_fn(|_, _| u(-1.0, 1.0));
            let at = r.value(&xs[b.stage], us.get(b.stage));
            // Hard rows strictly feasible at the point; soft ones possibly violated there.
            r.upper = if b.soft {
                at + u(-0.5, 0.3)
            } else {
                at + u(0.02, 0.5)
            };
            r.l1 = u(0.0, 20.0);
            r.l2 = u(0.5, 20.0);
            row += 1;
        }
    }
    (s, d)
}

/// Solves one instance both ways; returns (relative objective gap, plan difference,
/// whether Clarabel's plan is the farther one from the optimum).
fn compare<const NX: usize, const NU: usize>(
    s: &Ocp2Structure,
    d: &Ocp2Data<NX, NU>,
    what: &str,
) -> (f64, f64, bool) {
    let assembled = qp::assemble(s, d).expect("the data fit the structure");
    let mut settings = qp::default_settings();
    settings.tol_gap_abs = 1e-10;
    settings.tol_gap_rel = 1e-10;
    settings.tol_feas = 1e-10;
    let mut clarabel = QpSolver::new(&assembled, settings).expect("Clarabel set-up");
    let st = clarabel.solve();
    assert_eq!(st, QpStatus::Solved, "{what}: Clarabel");
    let tight = RiccatiSettings {
        tol_feas: 1e-10,
        tol_gap_abs: 1e-10,
        tol_gap_rel: 1e-10,
        ..RiccatiSettings::default()
    };
    let mut r = RiccatiSolver::<NX, NU>::new(s, tight).expect("structure");
    let status = r.solve(d);
    assert!(status.solved(), "{what}: Riccati {status:?}");
    let z = riccati_z(&r, s);
    let obj = assembled.objective(&z);
    // J is the QP's objective plus the constant terms of the tracking cost.
    assert!(
        (r.cost() - d.cost_constant() - obj).abs() <= 1e-9 * obj.abs().max(1.0),
        "{what}: J {} − constant ≠ objective {obj}",
        r.cost()
    );
    let viol = qp_violation(&assembled, &z);
    assert!(
        viol <= 1e-8,
        "{what}: the Riccati plan violates a row by {viol:e}"
    );
    let gap = (obj - clarabel.objective()).abs() / clarabel.objective().abs().max(1.0);
    let diff = z
        .iter()
        .zip(clarabel.x())
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    // Where the plans are farther apart, Clarabel's answer is the less accurate one: it
    // is feasible but costs more than the Riccati plan, which is feasible too.
    let worse = diff > 1e-4;
    if worse {
        let theirs = clarabel.x();
        assert!(
            qp_violation(&assembled, theirs) <= 1e-8,
            "{what}: Clarabel's plan"
        );
        let theirs = assembled.objective(theirs);
        assert!(
            obj < theirs,
            "{what}: plans differ by {diff:e}, objectives {obj} and {theirs}"
        );
    }
    // How many general rows bind at the optimum (hard ones at their bound, soft ones with
    // a positive slack): the instances must exercise them.
    let mut binding = 0;
    let mut row = 0;
    let mut xi = r.row_slacks().iter();
    for b in &s.linear {
        for _ in 0..b.rows {
            let l = &d.linear[row];
            let v = l.value(&r.states()[b.stage], r.inputs().get(b.stage));
            let slack = if b.soft {
                *xi.next().expect("a slack")
            } else {
                0.0
            };
            if (v - slack - l.upper).abs() <= 1e-6 && (!b.soft || slack > 1e-6) {
                binding += 1;
            }
            row += 1;
        }
    }
    BINDING.with(|c| c.set(c.get() + binding));
    // A warm start from this answer moved one stage on (a receding horizon's next QP)
    // reaches the cold start's optimum, and the AVX2 steps give the baseline's bits.
    let mut next = d.clone();
    next.x_hat = r.states()[1];
    let warm_status = r.solve_warm(&next, 1);
    let mut cold = RiccatiSolver::<NX, NU>::new(s, tight).expect("structure");
    let cold_status = cold.solve(&next);
    if warm_status.solved() && cold_status.solved() {
        let rel = (r.cost() - cold.cost()).abs() / cold.cost().abs().max(1.0);
        assert!(
            rel <= 1e-8,
            "{what}: warm {} vs cold {}",
            r.cost(),
            cold.cost()
        );
    }
    let baseline = RiccatiSettings {
        vectors: smooth_mpc_control::riccati::Vectors::Baseline,
        ..tight
    };
    let mut plain = RiccatiSolver::<NX, NU>::new(s, baseline).expect("structure");
    assert_eq!(plain.solve(&next), cold_status, "{what}");
    assert_eq!(
        plain.cost().to_bits(),
        cold.cost().to_bits(),
        "{what}: AVX2 bits"
    );
    (gap, if worse { 0.0 } else { diff }, worse)
}

thread_local! {
    static BINDING: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

fn campaign<const NX: usize, const NU: usize>(
    seed: u64,
    count: usize,
    unstable: bool,
) -> (f64, f64, usize) {
    let mut rng = Rng::new(seed);
    let mut worst = (0.0f64, 0.0f64, 0);
    for i in 0..count {
        let (s, d) = instance::<NX, NU>(&mut rng, unstable);
        let what = format!("({NX}, {NU}) #{i}: N {}, {} rows", s.n, s.linear_rows());
        let (gap, diff, worse) = compare(&s, &d, &what);
        assert!(gap <= 1e-8, "{what}: objective gap {gap:e}");
        // The plans agree as closely as two interior-point answers at 1e-10 can (the
        // optimum is unique, but a flat direction of the cost near it, such as the terminal
        // slack's linear price, leaves them ~1e-5 apart at an objective gap of 1e-10).
        assert!(diff <= 1e-4, "{what}: plans differ by {diff:e}");
        worst = (
            worst.0.max(gap),
            worst.1.max(diff),
            worst.2 + usize::from(worse),
        );
    }
    worst
}

#[test]
fn riccati_and_clarabel_agree_on_1000_random_instances_with_general_and_soft_rows() {
    let a = campaign::<2, 1>(11, 350, true);
    let b = campaign::<4, 2>(12, 350, false);
    let c = campaign::<5, 3>(13, 300, true);
    eprintln!(
        "worst objective gap / plan difference (instances where Clarabel's plan is the less accurate): (2, 1) {:.1e} / {:.1e} ({}), (4, 2) {:.1e} / {:.1e} ({}), (5, 3) {:.1e} / {:.1e} ({})",
        a.0, a.1, a.2, b.0, b.1, b.2, c.0, c.1, c.2
    );
    assert!(
        a.2 + b.2 + c.2 <= 10,
        "Clarabel less accurate on more than 1 % of the instances"
    );
    let binding = BINDING.with(std::cell::Cell::get);
    eprintln!("{binding} general rows bind at the optima");
    assert!(
        binding >= 500,
        "only {binding} general rows bind at the optima"
    );
}

/// A double integrator whose input is boxed to |u| ≤ 1 and whose stage-0 row asks
/// u₀ ≥ 2 (−u₀ ≤ −2): no input meets it.
fn contradiction(soft: bool) -> (Ocp2Structure, Ocp2Data<2, 1>) {
    let n = 10;
    let s = Ocp2Structure {
        nx: 2,
        nu: 1,
        n,
        state_bounds: vec![],
        input_bounds: vec![0],
        terminal: false,
        terminal_slack: false,
        initial_cone: false,
        feedback: false,
        linear: vec![LinearBlock {
            stage: 0,
            rows: 1,
            soft,
        }],
        stage_costs: false,
    };
    let mut d = integrator_data(&s);
    d.linear[0] = LinearRow {
        c: SVector::zeros(),
        d: SVector::from_element(-1.0),
        upper: -2.0,
        l1: 10.0,
        l2: 5.0,
    };
    (s, d)
}

/// The data of [`contradiction`]'s double integrator for the structure `s` (its rows 0 ≤ 0).
fn integrator_data(s: &Ocp2Structure) -> Ocp2Data<2, 1> {
    let n = s.n;
    let mut d = Ocp2Data::<2, 1>::for_structure(s);
    for k in 0..n {
        d.a[k] = SMatrix::<f64, 2, 2>::new(1.0, 0.1, 0.0, 1.0);
        d.b[k] = SMatrix::<f64, 2, 1>::new(0.005, 0.1);
        d.u_min[k] = SVector::from_element(-1.0);
        d.u_max[k] = SVector::from_element(1.0);
    }
    for k in 0..=n {
        d.x_min[k] = SVector::from_element(-10.0);
        d.x_max[k] = SVector::from_element(10.0);
    }
    d.q = SVector::<f64, 2>::new(1.0, 0.1);
    d.r = SVector::from_element(0.1);
    d.terminal_p = SMatrix::identity();
    d.terminal_factor = SMatrix::identity();
    d.x_hat = SVector::<f64, 2>::new(1.0, 0.0);
    d
}

#[test]
fn an_infeasible_hard_row_is_reported_and_its_soft_version_takes_the_slack_it_needs() {
    let (s, d) = contradiction(false);
    let mut engine = OcpEngine::<2, 1>::new(&s).expect("structure");
    let status = engine.solve(&d);
    assert_eq!(status, EngineStatus::Infeasible, "the hard row");
    // The Riccati solver alone does not certify infeasibility: it fails to converge, and
    // the engine's backup (Clarabel, from the same description) says why.
    let mut r = RiccatiSolver::<2, 1>::new(&s, RiccatiSettings::default()).expect("structure");
    assert!(!r.solve(&d).solved());

    let (s, d) = contradiction(true);
    let mut engine = OcpEngine::<2, 1>::new(&s).expect("structure");
    let status = engine.solve(&d);
    assert_eq!(
        status,
        EngineStatus::Solved(Solver::Riccati),
        "the soft row"
    );
    // The box holds u₀ at 1 at best: the row −u₀ − ξ ≤ −2 needs ξ = 1 (its price
    // l1 + 2 l2 ξ = 20 outweighs what u₀ = 1 costs the tracking terms).
    let xi = engine.row_slacks()[0];
    let u0 = engine.inputs()[0][0];
    assert!((u0 - 1.0).abs() < 1e-7, "u₀ = {u0}");
    assert!((xi - 1.0).abs() < 1e-7, "ξ = {xi}");
    assert_eq!(engine.row_slacks().len(), 1);
}

/// A double integrator at x̂ = (1, 0.5) whose positions at stages 1..=3 are boxed to
/// [−0.5, 0.5] by box blocks of general rows ([`LinearBlock::bounds`],
/// [`LinearRow::state_bounds`]): with |u| ≤ 1 no input brings the position under 0.5 by
/// then, so the hard box is infeasible and the soft one takes a slack per bound.
fn boxed_position(soft: bool) -> (Ocp2Structure, Ocp2Data<2, 1>) {
    let (mut s, _) = contradiction(soft);
    s.linear = (1..=3).map(|k| LinearBlock::bounds(k, 1, soft)).collect();
    let mut d = integrator_data(&s);
    d.x_hat = SVector::<f64, 2>::new(1.0, 0.5);
    for (b, rows) in d.linear.chunks_mut(2).enumerate() {
        let [upper, lower] = LinearRow::<2, 1>::state_bounds(0, -0.5, 0.5);
        // (Each stage its own price: the slacks are then unique.)
        let w = 10.0 * (b + 1) as f64;
        rows[0] = upper.weighted(w, 5.0);
        rows[1] = lower.weighted(w, 5.0);
    }
    (s, d)
}

#[test]
fn a_box_block_is_hard_or_soft_and_both_solvers_agree_on_its_slacks() {
    let (s, d) = boxed_position(false);
    let mut engine = OcpEngine::<2, 1>::new(&s).expect("structure");
    assert_eq!(engine.solve(&d), EngineStatus::Infeasible, "the hard box");

    let (s, d) = boxed_position(true);
    let mut engine = OcpEngine::<2, 1>::new(&s).expect("structure");
    let riccati = engine.solve_riccati(&d, None).expect("a Riccati solver");
    assert!(riccati.solved(), "Riccati: {riccati:?}");
    let (x_r, xi_r) = (engine.states().to_vec(), engine.row_slacks().to_vec());
    assert_eq!(engine.solve_clarabel(&d), QpStatus::Solved);
    assert_eq!(xi_r.len(), 6, "one slack per bound");
    for (a, b) in xi_r.iter().zip(engine.row_slacks()) {
        assert!((a - b).abs() < 1e-7, "ξ: Riccati {a}, Clarabel {b}");
    }
    // The same optimum at tight tolerances (objectives within 1e-8, the plans within 1e-4
    // or Clarabel's the costlier), as the 1000 random instances.
    let (gap, _, _) = compare(&s, &d, "the soft box");
    assert!(gap <= 1e-8, "objectives differ by {gap:e}");
    // Each upper bound takes exactly the slack its stage's position needs; the lower
    // bounds none.
    for k in 1..=3 {
        let over = x_r[k][0] - 0.5;
        assert!(over > 0.5, "stage {k}: position {}", x_r[k][0]);
        let (up, low) = (xi_r[2 * (k - 1)], xi_r[2 * (k - 1) + 1]);
        assert!(
            (up - over).abs() < 1e-7,
            "stage {k}: ξ = {up}, over by {over}"
        );
        assert!(low.abs() < 1e-7, "stage {k}: lower ξ = {low}");
    }
}
