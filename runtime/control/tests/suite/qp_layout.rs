//! `qp_layout!` against the run-time reference assembler: the same pattern, values,
//! cones and Clarabel solution, for several (nx, nu, N, m) and structures.

use nalgebra::{SMatrix, SVector};
use smooth_mpc_control::qp::{self, Ocp2Data, QpProblem, QpSolver, QpStatus};
use smooth_mpc_control::qp_layout;

/// The project's seeded generator, with the two draws these tests use.
struct Rng(smooth_mpc_control::rng::SplitMix64);
impl Rng {
    fn f(&mut self) -> f64 {
        self.0.next_f64()
    }
    fn s(&mut self) -> f64 {
        2.0 * self.f() - 1.0
    }
}

/// Well-posed random stage data: near-identity dynamics, generous bounds, SPD terminal weight.
pub fn random_data<const NX: usize, const NU: usize>(n: usize, seed: u64) -> Ocp2Data<NX, NU> {
    let mut g = Rng(smooth_mpc_control::rng::SplitMix64::new(seed));
    let mut d = Ocp2Data::<NX, NU>::new(n);
    for k in 0..n {
        d.a[k] = SMatrix::identity() + SMatrix::from_fn(|_, _| 0.05 * g.s());
        d.b[k] = SMatrix::from_fn(|_, _| 0.1 * g.s());
        d.c[k] = SVector::from_fn(|_, _| 0.01 * g.s());
        d.k[k] = SMatrix::from_fn(|_, _| 0.3 * g.s());
        d.u_min[k] = SVector::from_fn(|_, _| -1.0 - g.f());
        d.u_max[k] = SVector::from_fn(|_, _| 1.0 + g.f());
    }
    for k in 0..=n {
        d.x_ref[k] = SVector::from_fn(|_, _| g.s());
        d.x_min[k] = SVector::from_fn(|_, _| -5.0 - g.f());
        d.x_max[k] = SVector::from_fn(|_, _| 5.0 + g.f());
    }
    d.q = SVector::from_fn(|i, _| if i % 3 == 2 { 0.0 } else { 0.1 + g.f() });
    d.r = SVector::from_fn(|_, _| 0.01 + g.f());
    let m = SMatrix::<f64, NX, NX>::from_fn(|_, _| g.s());
    d.terminal_p = m * m.transpose() + SMatrix::identity();
    d.terminal_factor = d
        .terminal_p
        .cholesky()
        .map(|c| c.l().transpose())
        .unwrap_or_else(SMatrix::identity);
    d.eps = 0.5 + g.f();
    d.x_hat = SVector::from_fn(|_, _| 0.5 * g.s());
    d.r_init = 0.1 * g.f();
    d.slack_weight = 1e3;
    d
}

fn assert_same(ours: &impl QpProblem, reference: &impl QpProblem, what: &str) {
    assert_eq!(ours.n_var(), reference.n_var(), "{what}: n_var");
    assert_eq!(ours.n_con(), reference.n_con(), "{what}: n_con");
    assert_eq!(ours.p_colptr(), reference.p_colptr(), "{what}: P colptr");
    assert_eq!(ours.p_rowind(), reference.p_rowind(), "{what}: P rowind");
    assert_eq!(ours.a_colptr(), reference.a_colptr(), "{what}: A colptr");
    assert_eq!(ours.a_rowind(), reference.a_rowind(), "{what}: A rowind");
    assert_eq!(
        format!("{:?}", ours.cones()),
        format!("{:?}", reference.cones()),
        "{what}: cones"
    );
    for (name, a, b) in [
        ("P", ours.p_values(), reference.p_values()),
        ("A", ours.a_values(), reference.a_values()),
        ("q", ours.q(), reference.q()),
        ("b", ours.b(), reference.b()),
    ] {
        assert_eq!(a.len(), b.len(), "{what}: {name} length");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                "{what}: {name}[{i}] = {x}, reference {y}"
            );
        }
    }
    // CSC invariants: monotone colptr, strictly increasing rows per column, P upper-triangular.
    for (name, cp, ri, triu) in [
        ("P", ours.p_colptr(), ours.p_rowind(), true),
        ("A", ours.a_colptr(), ours.a_rowind(), false),
    ] {
        assert!(
            cp.windows(2).all(|w| w[0] <= w[1]),
            "{what}: {name} colptr not monotone"
        );
        for c in 0..cp.len() - 1 {
            let col = &ri[cp[c]..cp[c + 1]];
            assert!(
                col.windows(2).all(|w| w[0] < w[1]),
                "{what}: {name} column {c} rows unsorted"
            );
            if triu {
                assert!(
                    col.iter().all(|&r| r <= c),
                    "{what}: P column {c} has entries below the diagonal"
                );
            }
        }
    }
}

/// The solution means what the layout says: read x_k, v_k back by the documented
/// variable order and check dynamics, initial set, bounds and terminal cone directly.
fn check_semantics<const NX: usize, const NU: usize>(
    z: &[f64],
    s: &qp::Ocp2Structure,
    d: &Ocp2Data<NX, NU>,
    what: &str,
) {
    let stage = NX + NU;
    let x = |k: usize| SVector::<f64, NX>::from_fn(|i, _| z[k * stage + i]);
    let v = |k: usize| SVector::<f64, NU>::from_fn(|j, _| z[k * stage + NX + j]);
    let tol = 1e-6;
    for k in 0..s.n {
        let abar = if s.feedback {
            d.a[k] + d.b[k] * d.k[k]
        } else {
            d.a[k]
        };
        let res = (x(k + 1) - abar * x(k) - d.b[k] * v(k) - d.c[k]).norm();
        assert!(res < tol, "{what}: dynamics residual {res} at stage {k}");
        let u = if s.feedback {
            d.k[k] * x(k) + v(k)
        } else {
            v(k)
        };
        for &j in &s.input_bounds {
            assert!(
                u[j] <= d.u_max[k][j] + tol && u[j] >= d.u_min[k][j] - tol,
                "{what}: input {j} at {k}"
            );
        }
    }
    for k in 1..=s.n {
        for &i in &s.state_bounds {
            assert!(
                x(k)[i] <= d.x_max[k][i] + tol && x(k)[i] >= d.x_min[k][i] - tol,
                "{what}: state {i} at {k}"
            );
        }
    }
    let e0 = (x(0) - d.x_hat).norm();
    if s.initial_cone {
        assert!(e0 <= d.r_init + tol, "{what}: x0 outside the initial set");
    } else {
        assert!(e0 < tol, "{what}: x0 != x_hat");
    }
    if s.terminal {
        let sigma = if s.terminal_slack {
            z[s.n * stage + NX]
        } else {
            0.0
        };
        let t = (d.terminal_factor * (x(s.n) - d.x_ref[s.n])).norm();
        assert!(
            t <= d.eps + sigma + tol,
            "{what}: terminal cone violated: {t} > {} + {sigma}",
            d.eps
        );
    }
}

fn solve_both(ours: &impl QpProblem, reference: &impl QpProblem, what: &str) -> Vec<f64> {
    let mut s1 = QpSolver::new(ours, qp::default_settings()).expect("solver");
    let mut s2 = QpSolver::new(reference, qp::default_settings()).expect("solver");
    assert_eq!(s1.solve(), QpStatus::Solved, "{what}");
    assert_eq!(s2.solve(), QpStatus::Solved, "{what}");
    let gap = s1
        .x()
        .iter()
        .zip(s2.x())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(gap <= 1e-9, "{what}: solutions differ by {gap}");
    assert!((s1.objective() - s2.objective()).abs() <= 1e-9 * (1.0 + s2.objective().abs()));
    s1.x().to_vec()
}

macro_rules! layout_case {
    ($test:ident, $ty:ident, nx = $nx:literal, nu = $nu:literal, horizon = $n:literal $(, $k:ident = $v:tt)*) => {
        #[test]
        fn $test() {
            qp_layout! { name = $ty, nx = $nx, nu = $nu, horizon = $n $(, $k = $v)* }
            for seed in 0..3u64 {
                let d = random_data::<$nx, $nu>($n, seed);
                let mut ours = $ty::new();
                ours.fill(&d);
                let reference = qp::assemble(&$ty::structure(), &d).expect("assemble");
                let what = format!("{} seed {seed}", stringify!($ty));
                assert_same(&ours, &reference, &what);
                let z = solve_both(&ours, &reference, &what);
                check_semantics(&z, &$ty::structure(), &d, &what);
                // The run-time layout, built once and refilled in place (after a fill with
                // other data, so that every slot is overwritten), is the assembler's QP too.
                let mut dynamic =
                    qp::DynamicLayout::<$nx, $nu>::new($ty::structure()).expect("layout");
                qp::Ocp2Layout::fill_from(&mut dynamic, &random_data::<$nx, $nu>($n, 100 + seed));
                qp::Ocp2Layout::fill_from(&mut dynamic, &d);
                assert_same(&dynamic, &reference, &format!("DynamicLayout {what}"));
            }
        }
    };
}

layout_case!(
    paper_arm,
    PaperQp,
    nx = 5,
    nu = 3,
    horizon = 30,
    initial = cone,
    terminal = ellipsoid
);
layout_case!(
    paper_arm_feedback,
    PaperFbQp,
    nx = 5,
    nu = 3,
    horizon = 30,
    state_bounds = [2, 3, 4],
    input = feedback
);
layout_case!(
    ur5,
    Ur5Qp,
    nx = 6,
    nu = 3,
    horizon = 30,
    state_bounds = [3, 4, 5],
    initial = cone
);
layout_case!(one_stage, TinyQp, nx = 2, nu = 1, horizon = 1);
layout_case!(
    no_terminal,
    NoTermQp,
    nx = 3,
    nu = 2,
    horizon = 8,
    terminal = none,
    input_bounds = [1]
);
layout_case!(
    unbounded_states,
    FreeQp,
    nx = 4,
    nu = 2,
    horizon = 12,
    state_bounds = [],
    terminal_slack = false,
    input = feedback,
    initial = cone
);

#[test]
fn the_macro_carries_its_dims() {
    qp_layout! { name = Dims, nx = 5, nu = 3, horizon = 30 }
    assert_eq!((Dims::NX, Dims::NU, Dims::N), (5, 3, 30));
    // 31 states of 5, 30 inputs of 3, one slack.
    assert_eq!(Dims::N_VAR, 31 * 5 + 30 * 3 + 1);
    assert_eq!(Dims::P_COLPTR.len(), Dims::N_VAR + 1);
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    qp_layout! { name = PropQp, nx = 5, nu = 3, horizon = 6, state_bounds = [2, 3, 4], initial = cone, input = feedback }

    /// Stage data from a flat list of arbitrary values (cycled), any sign and scale.
    fn data_from(vals: &[f64]) -> Ocp2Data<5, 3> {
        let mut it = vals.iter().copied().cycle();
        let mut next = || it.next().unwrap_or(0.0);
        let mut d = Ocp2Data::<5, 3>::new(6);
        for k in 0..6 {
            d.a[k] = SMatrix::from_fn(|_, _| next());
            d.b[k] = SMatrix::from_fn(|_, _| next());
            d.c[k] = SVector::from_fn(|_, _| next());
            d.k[k] = SMatrix::from_fn(|_, _| next());
            d.u_min[k] = SVector::from_fn(|_, _| next());
            d.u_max[k] = SVector::from_fn(|_, _| next());
        }
        for k in 0..=6 {
            d.x_ref[k] = SVector::from_fn(|_, _| next());
            d.x_min[k] = SVector::from_fn(|_, _| next());
            d.x_max[k] = SVector::from_fn(|_, _| next());
        }
        d.q = SVector::from_fn(|_, _| next());
        d.r = SVector::from_fn(|_, _| next());
        d.terminal_p = SMatrix::from_fn(|_, _| next());
        d.terminal_factor = SMatrix::from_fn(|_, _| next());
        d.eps = next();
        d.x_hat = SVector::from_fn(|_, _| next());
        d.r_init = next();
        d.slack_weight = next();
        d
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
        #[test]
        fn random_stage_data_gives_equal_matrices(vals in prop::collection::vec(-1e3f64..1e3, 1..512)) {
            let d = data_from(&vals);
            let mut ours = PropQp::new();
            ours.fill(&d);
            let reference = qp::assemble(&PropQp::structure(), &d).expect("fits");
            assert_same(&ours, &reference, "proptest");
        }
    }
}

/// One line per generated model: the wrapper fills in nx and nu.
#[test]
fn generated_models_invoke_the_macro_in_one_line() {
    smooth_mpc_generated::three_link_planar_qp_layout!(name = ArmQp, horizon = 30, initial = cone);
    smooth_mpc_generated::ur5_locked_qp_layout!(name = Ur5Qp, horizon = 30);
    use smooth_mpc_generated::{three_link_planar as arm, ur5_locked as ur5};
    assert_eq!((ArmQp::NX, ArmQp::NU), (arm::NX, arm::NU));
    assert_eq!((Ur5Qp::NX, Ur5Qp::NU), (ur5::NX, ur5::NU));
    let d = random_data::<{ arm::NX }, { arm::NU }>(30, 9);
    let mut ours = ArmQp::new();
    ours.fill(&d);
    assert_same(
        &ours,
        &qp::assemble(&ArmQp::structure(), &d).expect("fits"),
        "three_link_planar wrapper",
    );
}

#[test]
fn a_warm_solver_follows_a_changed_cost_and_its_change_back() {
    qp_layout! { name = Warm, nx = 4, nu = 2, horizon = 8 }
    let d = random_data::<4, 2>(8, 21);
    let mut layout = Warm::new();
    layout.fill(&d);
    let mut warm = QpSolver::new(&layout, qp::default_settings()).expect("setup");
    assert_eq!(warm.solve(), QpStatus::Solved);
    let mut heavier = d.clone();
    heavier.r *= 10.0;
    let mut shifted = d.clone();
    shifted.x_ref[3][0] += 0.5;
    // Heavier input weights (a new P), then the first weights with another reference
    // (P back, q changed): the warm solver must agree with a fresh one each time.
    for next in [heavier, shifted] {
        layout.fill(&next);
        warm.update(&layout).expect("update");
        assert_eq!(warm.solve(), QpStatus::Solved);
        let mut fresh = QpSolver::new(&layout, qp::default_settings()).expect("setup");
        assert_eq!(fresh.solve(), QpStatus::Solved);
        let rel = (warm.objective() - fresh.objective()).abs() / fresh.objective().abs();
        assert!(
            rel <= 1e-7,
            "warm {} vs fresh {}",
            warm.objective(),
            fresh.objective()
        );
    }
}
