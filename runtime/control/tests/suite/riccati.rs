//! The Riccati interior-point solver against Clarabel (default settings, tolerance 1e-8)
//! on the same OCP 2: every closed-loop QP of a smooth reach and track run, and random
//! perturbations of them with and without the terminal cone and its slack. Same status,
//! objective within 1e-6 relative, and the Riccati plan feasible to 1e-7 for Clarabel's
//! own constraint rows. Plans are not compared entry by entry: the three-link arm is
//! redundant for a 2-D endpoint, so optima differ along its self-motion by ~1e-3 while
//! the objective agrees to 1e-9. The iteration count against the horizon (the scaling
//! benchmarks' problem) and the plan's exact dynamics are asserted too.

use nalgebra::SVector;
use smooth_mpc_control::controller::Controller;
use smooth_mpc_control::plant::PlantSettings;
use smooth_mpc_control::qp::{self, AssembledQp, Ocp2Data, Ocp2Structure, QpSolver, QpStatus};
use smooth_mpc_control::riccati::{GapMeasure, RiccatiSettings, RiccatiSolver, RiccatiStatus};
use smooth_mpc_generated::three_link_planar as arm;
use smooth_mpc_tests::{Rng, arm as fixtures, qp_violation, riccati_z};

fn structure(terminal: bool, slack: bool) -> Ocp2Structure {
    Ocp2Structure {
        nx: 5,
        nu: 3,
        n: arm::N_HORIZON,
        state_bounds: vec![2, 3, 4],
        input_bounds: vec![0, 1, 2],
        terminal,
        terminal_slack: slack,
        initial_cone: false,
        feedback: false,
        linear: Vec::new(),
        stage_costs: false,
    }
}

fn closed_loop_data(task: fixtures::ArmTask) -> Vec<Ocp2Data<5, 3>> {
    let out = fixtures::ocp2_data(task);
    assert!(out.len() >= 10, "{} solves", out.len());
    out
}

/// Solves `d` both ways; returns (Clarabel status, Riccati status, relative objective gap,
/// the Riccati plan's largest constraint violation).
fn compare(d: &Ocp2Data<5, 3>, s: &Ocp2Structure) -> (QpStatus, RiccatiStatus, f64, f64) {
    let assembled: AssembledQp = qp::assemble(s, d).expect("fits");
    let mut clarabel = QpSolver::new(&assembled, qp::default_settings()).expect("setup");
    let cs = clarabel.solve();
    let mut r = RiccatiSolver::<5, 3>::new(s, RiccatiSettings::default()).expect("structure");
    let rs = r.solve(d);
    let z = riccati_z(&r, s);
    let obj = assembled.objective(&z);
    let gap = (obj - clarabel.objective()).abs() / clarabel.objective().abs().max(1.0);
    let viol = qp_violation(&assembled, &z);
    // J and Clarabel's objective differ by the constant Σ rᵀQr + x^TᵀPx^T.
    let constant = d.cost_constant();
    if rs.solved() {
        assert!(
            (r.cost() - constant - obj).abs() <= 1e-9 * obj.abs().max(1.0),
            "J {} − constant {constant} ≠ objective {obj}",
            r.cost()
        );
    }
    (cs, rs, gap, viol)
}

#[test]
fn riccati_matches_clarabel_on_every_closed_loop_qp() {
    let s = structure(true, true);
    for task in [fixtures::reach(), fixtures::track()] {
        let name = task.name().to_owned();
        let data = closed_loop_data(task);
        let mut worst = (0.0f64, 0.0f64);
        for (i, d) in data.iter().enumerate() {
            let (cs, rs, gap, diff) = compare(d, &s);
            assert_eq!(cs, QpStatus::Solved, "{name} #{i}");
            // To the full tolerances, also the track's QPs whose terminal slack is active
            // (before iterative refinement they ended at the reduced tolerances).
            assert_eq!(rs, RiccatiStatus::Solved, "{name} #{i}");
            assert!(gap <= 1e-6, "{name} #{i}: objective gap {gap:e}");
            assert!(
                diff <= 1e-7,
                "{name} #{i}: the plan violates a row by {diff:e}"
            );
            worst = (worst.0.max(gap), worst.1.max(diff));
        }
        eprintln!(
            "{name}: {} QPs, worst objective gap {:.1e}, worst violation {:.1e}",
            data.len(),
            worst.0,
            worst.1
        );
    }
}

#[test]
fn riccati_matches_clarabel_on_perturbed_qps_of_every_terminal_kind() {
    let base = closed_loop_data(fixtures::reach());
    let mut rng = Rng::new(11);
    let mut solved = 0;
    for case in 0..120 {
        let mut d = base[case % base.len()].clone();
        // Another start, reference and terminal radius; the linearisation stays.
        for i in 0..5 {
            d.x_hat[i] += 0.05 * (2.0 * rng.next_f64() - 1.0);
        }
        let shift = SVector::<f64, 5>::new(
            2.0 * (2.0 * rng.next_f64() - 1.0),
            2.0 * (2.0 * rng.next_f64() - 1.0),
            0.0,
            0.0,
            0.0,
        );
        for r in d.x_ref.iter_mut() {
            *r += shift;
        }
        d.eps = 0.05 + 0.5 * rng.next_f64();
        let s = match case % 3 {
            0 => structure(true, true),
            1 => structure(false, false),
            _ => structure(true, false),
        };
        let (cs, rs, gap, diff) = compare(&d, &s);
        if cs != QpStatus::Solved {
            // Without the slack a far terminal set can be out of reach: both must say no.
            assert!(!rs.solved(), "case {case}: Clarabel {cs:?}, Riccati {rs:?}");
            continue;
        }
        solved += 1;
        assert!(rs.solved(), "case {case}: {rs:?}");
        assert!(gap <= 1e-6, "case {case}: objective gap {gap:e}");
        assert!(
            diff <= 1e-7,
            "case {case}: the plan violates a row by {diff:e}"
        );
    }
    assert!(solved >= 80, "only {solved} of 120 cases were feasible");
}

#[test]
fn infeasible_or_broken_data_is_a_status_not_a_panic() {
    let base = closed_loop_data(fixtures::reach());
    let s = structure(true, true);
    let mut r = RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default()).expect("structure");
    let mut d = base[0].clone();
    d.x_min[5][2] = d.x_max[5][2] + 0.1; // empty box
    assert!(!r.solve(&d).solved());
    let mut d = base[0].clone();
    d.a[3][(0, 2)] = f64::NAN;
    assert_eq!(r.solve(&d), RiccatiStatus::NumericalError);
    let short = Ocp2Data::<5, 3>::new(3);
    assert_eq!(r.solve(&short), RiccatiStatus::NumericalError);
    // One per-stage vector a stage short (or a stage Hessian too many): a status, not an
    // index out of bounds.
    let cut: [fn(&mut Ocp2Data<5, 3>); 8] = [
        |d| {
            d.b.pop();
        },
        |d| {
            d.c.pop();
        },
        |d| {
            d.x_ref.pop();
        },
        |d| {
            d.u_ref.pop();
        },
        |d| {
            d.x_max.pop();
        },
        |d| {
            d.u_max.pop();
        },
        |d| {
            d.x_min.pop();
        },
        |d| d.stage_hessians = vec![qp::StageHessian::zero(); d.a.len() + 1],
    ];
    for (i, f) in cut.iter().enumerate() {
        let mut d = base[0].clone();
        f(&mut d);
        assert_eq!(r.solve(&d), RiccatiStatus::NumericalError, "cut {i}");
    }
    // And it recovers on good data.
    assert!(r.solve(&base[0]).solved());
}

#[test]
fn unsupported_structures_are_refused() {
    let mut s = structure(true, true);
    s.initial_cone = true;
    assert!(RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default()).is_err());
    let mut s = structure(true, true);
    s.state_bounds = vec![7];
    assert!(RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default()).is_err());
    let mut s = structure(true, true);
    s.n = 0;
    assert!(RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default()).is_err());
}

/// J and the largest state/input violation of a closed-loop reach run.
fn reach_run(riccati_iterations: Option<u32>) -> (f64, f64, usize, usize) {
    let mut c = fixtures::smooth(fixtures::reach());
    if let Some(max_iter) = riccati_iterations {
        c.set_riccati_settings(RiccatiSettings {
            max_iter,
            ..RiccatiSettings::default()
        });
    }
    let mut plant = fixtures::plant(PlantSettings {
        substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
        ..PlantSettings::default()
    });
    let dt = arm::SAMPLE_PERIOD;
    let (mut j, mut viol, mut solves) = (0.0, 0.0f64, 0);
    for k in 0..60 {
        let x = *plant.state();
        let a = c.step(k, k as f64 * dt, &x);
        solves += usize::from(a.solve_time.is_some());
        assert!(!a.fallback(), "sample {k}: the solve failed");
        let e = SVector::<f64, 2>::new(x[0] - 2.0, x[1] - 6.0);
        j += dt * (0.1 * e.norm_squared() + 0.01 * a.u.norm_squared());
        for i in 0..3 {
            viol = viol
                .max(a.u[i] - arm::INPUT_MAX[i])
                .max(arm::INPUT_MIN[i] - a.u[i]);
        }
        plant.step(&a.u, dt).expect("plant");
    }
    let backups = c.planner().map_or(0, |p| p.backup_solves());
    (j, viol, solves, backups)
}

#[test]
fn clarabel_answers_when_the_riccati_solver_gives_up() {
    let (j, viol, solves, backups) = reach_run(None);
    assert_eq!(backups, 0);
    // One iteration never converges: every solve goes to Clarabel, and the run is the same.
    let (j_b, viol_b, solves_b, backups_b) = reach_run(Some(1));
    eprintln!(
        "J {j} with Riccati, {j_b} with every solve on the Clarabel backup ({backups_b} of {solves_b})"
    );
    assert_eq!(solves, solves_b);
    // (The last solve of the run is not yet due, so it is not among the reported ones.)
    assert!(
        backups_b >= solves_b,
        "{backups_b} backups for {solves_b} solves"
    );
    assert!(
        viol <= 0.0 && viol_b <= 0.0,
        "input violation {viol} / {viol_b}"
    );
    assert!((j - j_b).abs() <= 1e-3 * j, "J {j} vs {j_b}");
}

/// J of Clarabel's solve (default settings) of `d`: its objective plus the constant
/// Σ rᵀQr + x^TᵀPx^T that the QP leaves out.
fn clarabel_cost(s: &Ocp2Structure, d: &Ocp2Data<5, 3>) -> f64 {
    let assembled = qp::assemble(s, d).expect("fits");
    let mut clarabel = QpSolver::new(&assembled, qp::default_settings()).expect("setup");
    assert_eq!(clarabel.solve(), QpStatus::Solved);
    clarabel.objective() + d.cost_constant()
}

/// The per-row stopping rule (HPIPM's, the default) and the iterate kept on the
/// dynamics: on the scaling benchmarks' problem the iteration count does not grow from
/// N = 30 to 1000, every solve is to the full tolerances, and J agrees with Clarabel's
/// total-gap rule (the same solver's, and Clarabel's own solve) to 1e-6. On the paper's
/// farther target, whose solution gains a braking arc between N = 30 and 100, it is flat
/// from N = 100 on.
#[test]
fn iterations_do_not_grow_with_the_horizon() {
    let total = RiccatiSettings {
        gap_measure: GapMeasure::Total,
        ..RiccatiSettings::default()
    };
    let mut counts = Vec::new();
    for n in [30, 100, 300, 1000] {
        let s = Ocp2Structure {
            n,
            ..structure(true, true)
        };
        let mut r = RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default()).expect("structure");
        let mut t = RiccatiSolver::<5, 3>::new(&s, total).expect("structure");
        let (mut near, mut far) = (0, 0);
        for i in 0..8 {
            let d = fixtures::straight_arm_data(n, i);
            assert_eq!(r.solve(&d), RiccatiStatus::Solved, "N = {n}, #{i}");
            assert_eq!(t.solve(&d), RiccatiStatus::Solved, "N = {n}, #{i}");
            assert!(
                (r.cost() - t.cost()).abs() <= 1e-6 * t.cost().abs(),
                "N = {n}, #{i}: J {} against {} by the total gap",
                r.cost(),
                t.cost()
            );
            if i < 2 {
                let j = clarabel_cost(&s, &d);
                assert!(
                    (r.cost() - j).abs() <= 1e-6 * j.abs(),
                    "N = {n}, #{i}: J {} against Clarabel's {j}",
                    r.cost()
                );
            }
            near += r.iterations();
            let d = fixtures::straight_arm_data_to(n, i, fixtures::PAPER_TARGET);
            assert_eq!(r.solve(&d), RiccatiStatus::Solved, "N = {n}, #{i}, far");
            far += r.iterations();
        }
        counts.push((n, near, far));
    }
    eprintln!("(N, iterations of 8 solves, of 8 to the paper's target): {counts:?}");
    assert!(counts.iter().all(|c| c.1 <= counts[0].1), "{counts:?}");
    assert!(counts[1..].iter().all(|c| c.2 <= counts[1].2), "{counts:?}");
}

/// The states of every iterate, and so of the plan, are the rollout of its inputs: the
/// dynamics hold to the last bit (the vector recursion leaves out P r_p on that ground).
#[test]
fn plans_meet_the_dynamics_exactly() {
    let s = structure(true, true);
    let mut r = RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default()).expect("structure");
    for task in [fixtures::reach(), fixtures::track()] {
        for d in closed_loop_data(task) {
            assert!(r.solve(&d).solved());
            let (x, u) = (r.states(), r.inputs());
            assert_eq!(x[0], d.x_hat);
            for k in 0..s.n {
                assert_eq!(
                    x[k + 1],
                    d.a[k] * x[k] + d.b[k] * u[k] + d.c[k],
                    "stage {k}"
                );
            }
        }
    }
}

/// The classic and the square-root recursion (`RiccatiSettings::factorisation`) solve every
/// closed-loop QP of both tasks to the same status, iteration count and objective.
#[test]
fn both_factorisations_give_the_same_solves() {
    use smooth_mpc_control::riccati::Factorisation;
    let s = structure(true, true);
    let form = |factorisation| {
        RiccatiSolver::<5, 3>::new(
            &s,
            RiccatiSettings {
                factorisation,
                ..RiccatiSettings::default()
            },
        )
        .expect("structure")
    };
    let (mut classic, mut sqrt) = (
        form(Factorisation::Classic),
        form(Factorisation::SquareRoot),
    );
    let mut worst: f64 = 0.0;
    for task in [fixtures::reach(), fixtures::track()] {
        let name = task.name().to_owned();
        for (i, d) in closed_loop_data(task).iter().enumerate() {
            let (a, b) = (classic.solve(d), sqrt.solve(d));
            assert_eq!(
                (a, b),
                (RiccatiStatus::Solved, RiccatiStatus::Solved),
                "{name} #{i}"
            );
            assert_eq!(classic.iterations(), sqrt.iterations(), "{name} #{i}");
            let rel = (classic.cost() - sqrt.cost()).abs() / classic.cost().abs().max(1e-12);
            assert!(
                rel <= 1e-9,
                "{name} #{i}: J {} vs {}",
                classic.cost(),
                sqrt.cost()
            );
            worst = worst.max(rel);
        }
    }
    eprintln!("worst relative J difference {worst:.1e}");
}

/// The AVX2 build of the solver's steps (`RiccatiSettings::vectors`) gives the baseline's
/// bits on every closed-loop QP of both tasks: status, iterations, objective, plan and K₀.
#[test]
#[cfg(target_arch = "x86_64")]
fn both_vector_builds_give_the_same_bits() {
    use smooth_mpc_control::riccati::Vectors;
    if !std::arch::is_x86_feature_detected!("avx2") {
        eprintln!("SKIPPED: this CPU has no AVX2, so both settings run the baseline steps");
        return;
    }
    let s = structure(true, true);
    let form = |vectors| {
        let settings = RiccatiSettings {
            vectors,
            ..RiccatiSettings::default()
        };
        RiccatiSolver::<5, 3>::new(&s, settings).expect("structure")
    };
    let (mut avx2, mut baseline) = (form(Vectors::Detected), form(Vectors::Baseline));
    let mut solves = 0;
    for task in [fixtures::reach(), fixtures::track()] {
        let name = task.name().to_owned();
        for (i, d) in closed_loop_data(task).iter().enumerate() {
            let of = |r: &mut RiccatiSolver<5, 3>| {
                let status = r.solve(d);
                let mut v = vec![f64::from(r.iterations()), r.cost(), r.slack()];
                v.extend(riccati_z(r, &s));
                v.extend(r.initial_gain(d).iter().flat_map(|k| k.iter().copied()));
                (status, v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
            };
            assert_eq!(of(&mut avx2), of(&mut baseline), "{name} #{i}");
            solves += 1;
        }
    }
    eprintln!("{solves} QPs solved to the same bits");
}

#[test]
fn a_warm_start_reaches_the_cold_starts_answers() {
    // Each closed-loop QP warm-started from the previous sample's answer moved one stage
    // on (the receding horizon's shift), against the same QP from the cold start. (On
    // these OCP 2 sequences, tightened anew each sample and solved to 1e-8, the warm start
    // is not faster: 91 against 127 iterations on reach, 130 against 106 on track, which is
    // why only OCP 1's QPs use it; `rti.rs` measures those.)
    let s = structure(true, true);
    let new = || RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default()).expect("structure");
    let (mut cold, mut warm) = (new(), new());
    let mut worst: f64 = 0.0;
    for task in [fixtures::reach(), fixtures::track()] {
        let name = task.name().to_owned();
        let (mut cold_its, mut warm_its) = (0, 0);
        for (i, d) in closed_loop_data(task).iter().enumerate() {
            let a = cold.solve(d);
            // (The first QP of a task has no answer of its own run to start from: the
            // other task's last, whose shift is refused.)
            let b = if i == 0 {
                warm.solve_warm(d, s.n)
            } else {
                warm.solve_warm(d, 1)
            };
            assert_eq!(
                (a, b),
                (RiccatiStatus::Solved, RiccatiStatus::Solved),
                "{name} #{i}"
            );
            if i == 0 {
                // A refused shift is the cold start itself, bit for bit.
                assert_eq!(warm.cost().to_bits(), cold.cost().to_bits(), "{name}");
                assert_eq!(warm.iterations(), cold.iterations(), "{name}");
            }
            // (Both stop on a per-row gap of 1e-8, not a total one: 1e-6 relative, as
            // against Clarabel above, or 1e-8 absolute where J is near 0.)
            let diff = (warm.cost() - cold.cost()).abs();
            assert!(
                diff <= 1e-6 * cold.cost().abs() || diff <= 1e-8,
                "{name} #{i}: J {} vs {}",
                warm.cost(),
                cold.cost()
            );
            worst = worst.max(diff / cold.cost().abs().max(1e-2));
            cold_its += cold.iterations();
            warm_its += warm.iterations();
        }
        eprintln!("{name}: {warm_its} iterations warm, {cold_its} cold");
    }
    eprintln!(
        "worst J difference {worst:.1e} (relative to max(|J|, 1e-2)), {} warm starts fell back",
        warm.warm_failures()
    );
    assert_eq!(warm.warm_failures(), 0);
}

#[test]
fn a_warm_start_without_an_answer_is_the_cold_start() {
    let s = structure(true, true);
    let d = &closed_loop_data(fixtures::reach())[3];
    let new = || RiccatiSolver::<5, 3>::new(&s, RiccatiSettings::default()).expect("structure");
    let (mut cold, mut warm) = (new(), new());
    assert_eq!(cold.solve(d), warm.solve_warm(d, 1));
    assert_eq!(cold.cost().to_bits(), warm.cost().to_bits());
    assert_eq!(cold.states(), warm.states());
    // After a failed solve there is no answer to start from either.
    let mut broken = d.clone();
    broken.x_hat[0] = f64::NAN;
    assert_eq!(warm.solve(&broken), RiccatiStatus::NumericalError);
    assert_eq!(warm.solve_warm(d, 0), cold.solve(d));
    assert_eq!(cold.cost().to_bits(), warm.cost().to_bits());
}
