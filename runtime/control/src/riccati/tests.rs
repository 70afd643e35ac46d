//! Unit tests of the Riccati solver's steps (residuals updated along a step, the AVX2
//! twins' bits) on an unstable pendulum.

use super::*;
use crate::model::WeightedHessian;
use crate::qp::StageHessian;

/// An inverted pendulum linearised upright (unstable, with gravity's drift c_k), its
/// angle and rate bounded (`states`), its torque boxed, a terminal cone with slack, and
/// (with `curvature`) a Lagrangian Hessian at every stage, as OCP 1's QPs have.
fn pendulum(states: &[usize], curvature: bool) -> (Ocp2Structure, Ocp2Data<2, 1>) {
    let n = 20;
    let h = 0.1;
    let s = Ocp2Structure::standard((2, 1, n), states.to_vec(), vec![0]);
    let mut d = Ocp2Data::<2, 1>::new(n);
    for k in 0..n {
        d.a[k] = SMatrix::<f64, 2, 2>::new(1.0, h, 9.81 * h, 1.0);
        d.b[k] = SMatrix::<f64, 2, 1>::new(0.0, h);
        d.c[k] = SVector::<f64, 2>::new(0.0, 0.02);
        d.u_min[k] = SVector::from_element(-3.0);
        d.u_max[k] = SVector::from_element(3.0);
        if curvature {
            d.stage_hessians.push(StageHessian {
                h: WeightedHessian {
                    xx: SMatrix::<f64, 2, 2>::new(0.3, 0.1, 0.1, 0.2),
                    ux: SMatrix::<f64, 1, 2>::new(0.05, -0.02),
                    uu: SMatrix::from_element(0.1),
                },
                x: SVector::<f64, 2>::new(0.1, 0.0),
                u: SVector::from_element(0.2),
            });
        }
    }
    for k in 0..=n {
        d.x_min[k] = SVector::<f64, 2>::new(-0.5, -2.0);
        d.x_max[k] = SVector::<f64, 2>::new(0.5, 2.0);
        d.x_ref[k] = SVector::<f64, 2>::new(0.05, 0.0);
    }
    d.q = SVector::<f64, 2>::new(10.0, 1.0);
    d.r = SVector::from_element(0.1);
    d.terminal_p = SMatrix::<f64, 2, 2>::new(40.0, 8.0, 8.0, 6.0);
    d.terminal_factor = d.terminal_p.cholesky().expect("P > 0").l().transpose();
    d.eps = 0.05;
    d.x_hat = SVector::<f64, 2>::new(0.3, -0.4);
    d.slack_weight = 50.0;
    (s, d)
}

/// The residuals after each step, updated along it as (1 − α)·r + α·e, are those
/// formed anew from the iterate to rounding, row by row, on every step of a solve: all
/// states bounded (the whole-vector box passes) or one (the indexed ones), with and
/// without stage Hessians.
#[test]
fn stepped_residuals_are_the_residuals_formed_anew() {
    for (states, curvature) in [(&[0, 1][..], false), (&[1][..], false), (&[0, 1][..], true)] {
        let (s, d) = pendulum(states, curvature);
        let mut r = RiccatiSolver::<2, 1>::new(&s, RiccatiSettings::default()).expect("solver");
        assert!(r.fits(&d) && r.initialise(&d));
        r.set_transposes(&d);
        let (_, gscale) = r.data_scale(&d);
        let (_, _, mut total, _) = r.residuals(&d, None);
        let mut steps = 0;
        let mut worst: f64 = 0.0;
        for _ in 0..15 {
            let alpha = r
                .newton_step(&d, total / r.m_deg, gscale)
                .expect("a finite step");
            let stepped = r.residuals(&d, Some(alpha));
            let (ri, rdx, rdu) = (r.rhs.ri.clone(), r.rhs.rdx.clone(), r.rhs.rdu.clone());
            let fresh = r.residuals(&d, None);
            let row = |a: f64, b: f64, what: &str| {
                assert!(
                    (a - b).abs() <= 1e-11 * (1.0 + b.abs()),
                    "{states:?}/{curvature}, step {steps} (α {alpha}): {what} {a} vs {b}"
                );
                (a - b).abs()
            };
            for (a, b) in ri.iter().zip(&r.rhs.ri) {
                worst = worst.max(row(*a, *b, "r_i"));
            }
            // Stage 0's x row is not a residual (x₀ = x̂ is fixed).
            let xs = rdx[1..].iter().zip(&r.rhs.rdx[1..]);
            for (a, b) in xs.flat_map(|(a, b)| a.iter().zip(b.iter())) {
                worst = worst.max(row(*a, *b, "r_d,x"));
            }
            let us = rdu.iter().zip(&r.rhs.rdu);
            for (a, b) in us.flat_map(|(a, b)| a.iter().zip(b.iter())) {
                worst = worst.max(row(*a, *b, "r_d,v"));
            }
            assert!((stepped.1 - fresh.1).abs() <= 1e-11 * (1.0 + fresh.1));
            total = fresh.2;
            steps += 1;
            if fresh.1 < 1e-9 && fresh.0 < 1e-9 && fresh.3 < 1e-9 {
                break;
            }
        }
        assert!(steps >= 5, "{states:?}: only {steps} steps compared");
        eprintln!("{states:?}/{curvature}: {steps} steps, largest difference {worst:.1e}");
        // And the solve, which certifies on residuals formed anew, converges.
        assert_eq!(r.solve(&d), RiccatiStatus::Solved);
    }
}

/// The AVX2 build of the steps gives the baseline's bits ([`Vectors`]): the unstable
/// pendulum, all states bounded (whole-vector box passes) or one (indexed), with and
/// without stage Hessians, both factorisations, a cold and a warm solve and the
/// sensitivity K₀: the plans, multipliers, objectives and iteration counts, bit for bit.
#[test]
fn the_avx2_steps_are_the_baselines_bit_for_bit() {
    if !Vectors::Detected.avx2() {
        eprintln!("SKIPPED: this CPU has no AVX2, so both settings run the baseline steps");
        return;
    }
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (states, curvature) in [(&[0, 1][..], false), (&[1][..], false), (&[0, 1][..], true)] {
        for factorisation in [Factorisation::Classic, Factorisation::SquareRoot] {
            let (s, d) = pendulum(states, curvature);
            let run = |vectors| {
                let settings = RiccatiSettings {
                    factorisation,
                    vectors,
                    ..RiccatiSettings::default()
                };
                let mut r = RiccatiSolver::<2, 1>::new(&s, settings).expect("solver");
                assert_eq!(r.avx2, vectors == Vectors::Detected);
                let mut out = Vec::new();
                // The cold solve's data, then its x̂ moved one stage on for the warm one.
                let mut shifted = d.clone();
                for warm in [None, Some(1)] {
                    let status = match warm {
                        None => r.solve(&d),
                        Some(by) => {
                            shifted.x_hat = r.states()[by];
                            r.solve_warm(&shifted, by)
                        }
                    };
                    assert!(status.solved(), "{states:?}/{curvature}: {status:?}");
                    out.push(f64::from(r.iterations()));
                    out.push(r.cost());
                    out.push(r.slack());
                    out.extend(r.states().iter().flat_map(|x| x.iter().copied()));
                    out.extend(r.inputs().iter().flat_map(|u| u.iter().copied()));
                    out.extend(
                        r.dynamics_multipliers()
                            .iter()
                            .flat_map(|v| v.iter().copied()),
                    );
                    let k0 = r.initial_gain(&shifted).expect("a gain");
                    out.extend(k0.iter().copied());
                }
                out
            };
            let (avx2, baseline) = (run(Vectors::Detected), run(Vectors::Baseline));
            assert_eq!(
                bits(&avx2),
                bits(&baseline),
                "{states:?}/{curvature}/{factorisation:?}"
            );
        }
    }
}
