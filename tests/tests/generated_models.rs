//! The generated model code against finite differences and the certified bounds, for
//! every built-in model: A, B, the Hessians and the endpoint Jacobian at 1000 seeded
//! random points of the constraint box; the certified l1, l2, η_R against dense sampling.

use nalgebra::{SMatrix, SVector};
use smooth_mpc_tests::{Rng, spectral};

/// Central-difference step, scaled per coordinate.
fn step(v: f64) -> f64 {
    1e-6 * (1.0 + v.abs())
}

/// ‖actual − expected‖_F ≤ rel · ‖expected‖_F + abs.
fn assert_rel<const R: usize, const C: usize>(
    actual: &SMatrix<f64, R, C>,
    expected: &SMatrix<f64, R, C>,
    rel: f64,
    what: &str,
) -> f64 {
    let err = (actual - expected).norm();
    let scale = expected.norm();
    assert!(
        err <= rel * scale + 1e-9,
        "{what}: |error| = {err:e} vs |value| = {scale:e}\n{actual}\n{expected}"
    );
    if scale > 0.0 { err / scale } else { 0.0 }
}

macro_rules! model_tests {
    ($m:ident) => {
        mod $m {
            use super::*;
            use smooth_mpc_generated::$m as model;
            use model::{NX, NU, NZ, NPOS, Params};

            const POINTS: usize = 1000;
            const SAMPLES: usize = 20_000;

            fn point(rng: &mut Rng) -> (SVector<f64, NX>, SVector<f64, NU>) {
                (rng.in_box(&model::STATE_MIN, &model::STATE_MAX), rng.in_box(&model::INPUT_MIN, &model::INPUT_MAX))
            }

            fn fd_jacobians(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &Params) -> (SMatrix<f64, NX, NX>, SMatrix<f64, NX, NU>) {
                let mut a = SMatrix::<f64, NX, NX>::zeros();
                let mut b = SMatrix::<f64, NX, NU>::zeros();
                for j in 0..NX {
                    let h = step(x[j]);
                    let (mut xp, mut xm) = (*x, *x);
                    xp[j] += h;
                    xm[j] -= h;
                    a.set_column(j, &((model::f(&xp, u, p) - model::f(&xm, u, p)) / (2.0 * h)));
                }
                for j in 0..NU {
                    let h = step(u[j]);
                    let (mut up, mut um) = (*u, *u);
                    up[j] += h;
                    um[j] -= h;
                    b.set_column(j, &((model::f(x, &up, p) - model::f(x, &um, p)) / (2.0 * h)));
                }
                (a, b)
            }

            /// Row i of [A B] is ∇fᵢ in z; differentiate it by central differences.
            fn fd_hessians(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &Params) -> [SMatrix<f64, NZ, NZ>; NX] {
                let grad = |x: &SVector<f64, NX>, u: &SVector<f64, NU>| {
                    let (a, b) = (model::jac_x(x, u, p), model::jac_u(x, u, p));
                    SMatrix::<f64, NX, NZ>::from_fn(|i, k| if k < NX { a[(i, k)] } else { b[(i, k - NX)] })
                };
                let mut out = [SMatrix::<f64, NZ, NZ>::zeros(); NX];
                for k in 0..NZ {
                    let (mut xp, mut xm, mut up, mut um) = (*x, *x, *u, *u);
                    let h = if k < NX { step(x[k]) } else { step(u[k - NX]) };
                    if k < NX {
                        xp[k] += h;
                        xm[k] -= h;
                    } else {
                        up[k - NX] += h;
                        um[k - NX] -= h;
                    }
                    let d = (grad(&xp, &up) - grad(&xm, &um)) / (2.0 * h);
                    for (i, hi) in out.iter_mut().enumerate() {
                        for r in 0..NZ {
                            hi[(r, k)] = d[(i, r)];
                        }
                    }
                }
                out
            }

            fn eta_of(h: &[SMatrix<f64, NZ, NZ>; NX]) -> f64 {
                h.iter().map(|m| spectral(m).powi(2)).sum::<f64>().sqrt()
            }

            #[test]
            fn jacobians_and_hessians_match_finite_differences() {
                let p = Params::NOMINAL;
                let mut rng = Rng::new(0x5EED_0001);
                let mut worst = [0.0f64; 4];
                for _ in 0..POINTS {
                    let (x, u) = point(&mut rng);
                    let (a_fd, b_fd) = fd_jacobians(&x, &u, &p);
                    worst[0] = worst[0].max(assert_rel(&model::jac_x(&x, &u, &p), &a_fd, 1e-6, "A = df/dx"));
                    worst[1] = worst[1].max(assert_rel(&model::jac_u(&x, &u, &p), &b_fd, 1e-6, "B = df/du"));
                    let h = model::hessians(&x, &u, &p);
                    for (i, (hi, hi_fd)) in h.iter().zip(fd_hessians(&x, &u, &p).iter()).enumerate() {
                        worst[2] = worst[2].max(assert_rel(hi, hi_fd, 1e-6, &format!("Hessian of f[{i}]")));
                        assert_eq!(hi, &hi.transpose(), "Hessian of f[{i}] is symmetric");
                    }
                    let mut e_fd = SMatrix::<f64, NPOS, NX>::zeros();
                    for j in 0..NX {
                        let hj = step(x[j]);
                        let (mut xp, mut xm) = (x, x);
                        xp[j] += hj;
                        xm[j] -= hj;
                        e_fd.set_column(j, &((model::endpoint(&xp, &p) - model::endpoint(&xm, &p)) / (2.0 * hj)));
                    }
                    worst[3] = worst[3].max(assert_rel(&model::endpoint_jac(&x, &p), &e_fd, 1e-6, "d endpoint/dx"));
                }
                eprintln!("{}: worst relative FD error A {:.1e}, B {:.1e}, H {:.1e}, endpoint {:.1e}", model::NAME, worst[0], worst[1], worst[2], worst[3]);
            }

            #[test]
            fn sparsity_patterns_hold_every_nonzero() {
                let p = Params::NOMINAL;
                let mut rng = Rng::new(0x5EED_0002);
                for _ in 0..POINTS {
                    let (x, u) = point(&mut rng);
                    let (a, b) = (model::jac_x(&x, &u, &p), model::jac_u(&x, &u, &p));
                    for ((r, c), v) in (0..NX).flat_map(|c| (0..NX).map(move |r| (r, c))).map(|rc| (rc, a[rc])) {
                        assert!(v == 0.0 || model::JAC_X_PATTERN.contains(r, c), "A[{r},{c}] = {v} outside its pattern");
                    }
                    for ((r, c), v) in (0..NU).flat_map(|c| (0..NX).map(move |r| (r, c))).map(|rc| (rc, b[rc])) {
                        assert!(v == 0.0 || model::JAC_U_PATTERN.contains(r, c), "B[{r},{c}] = {v} outside its pattern");
                    }
                }
            }

            #[test]
            fn certified_bounds_dominate_dense_sampling_and_finite_differences() {
                let p = Params::NOMINAL;
                let b = model::BOUNDS;
                let mut rng = Rng::new(0x5EED_0003);
                let (mut l1, mut l2, mut eta) = (0.0f64, 0.0f64, 0.0f64);
                for k in 0..SAMPLES {
                    let (x, u) = point(&mut rng);
                    l1 = l1.max(spectral(&model::jac_x(&x, &u, &p)));
                    l2 = l2.max(spectral(&model::jac_u(&x, &u, &p)));
                    eta = eta.max(eta_of(&model::hessians(&x, &u, &p)));
                    if k < POINTS {
                        let (a_fd, b_fd) = fd_jacobians(&x, &u, &p);
                        l1 = l1.max(spectral(&a_fd));
                        l2 = l2.max(spectral(&b_fd));
                        eta = eta.max(eta_of(&fd_hessians(&x, &u, &p)));
                    }
                }
                eprintln!(
                    "{}: l1 {} >= {l1:.6}, l2 {} >= {l2:.6}, eta_R {} >= {eta:.6} (certified >= sampled here)",
                    model::NAME, b.l1.certified, b.l2.certified, b.eta_r.certified
                );
                assert!(b.l1.certified >= l1, "l1 certified {} < sampled {l1}", b.l1.certified);
                assert!(b.l2.certified >= l2, "l2 certified {} < sampled {l2}", b.l2.certified);
                assert!(b.eta_r.certified >= eta, "eta_R certified {} < sampled {eta}", b.eta_r.certified);
                for (name, c) in [("l1", b.l1), ("l2", b.l2), ("eta_R", b.eta_r)] {
                    assert!(c.certified >= c.sampled && c.sampled > 0.0, "{name}: {c:?}");
                }
            }

            #[test]
            fn endpoint_states_follow_the_kinematics() {
                let p = Params::NOMINAL;
                let x0 = SVector::<f64, NX>::from(model::INITIAL_STATE);
                let Some(pos) = model::POSITION_STATES else { return };
                let e0 = model::endpoint(&x0, &p);
                for (j, &i) in pos.iter().enumerate() {
                    assert!((x0[i] - e0[j]).abs() < 1e-12, "x0[{i}] = {} but endpoint(x0)[{j}] = {}", x0[i], e0[j]);
                }
                // d/dt FK(q) = (dFK/dx) f(x, u): the endpoint rows of f are the kinematics.
                let mut rng = Rng::new(0x5EED_0004);
                for _ in 0..POINTS {
                    let (x, u) = point(&mut rng);
                    let fx = model::f(&x, &u, &p);
                    let rate = model::endpoint_jac(&x, &p) * fx;
                    for (j, &i) in pos.iter().enumerate() {
                        assert!((fx[i] - rate[j]).abs() <= 1e-12 * (1.0 + rate[j].abs()), "f[{i}] = {} vs d endpoint/dt = {}", fx[i], rate[j]);
                    }
                }
            }
        }
    };
}

model_tests!(three_link_planar);
model_tests!(ur5_locked);
model_tests!(ur5_urdf);
model_tests!(panda);
model_tests!(cart_pole);
model_tests!(unicycle);
model_tests!(planar_quadrotor);
model_tests!(torque_arm);

/// The paper's arm has closed forms: with all links aligned and |ωᵢ| at the bound,
/// sup‖A‖₂ = ω̄ (ΣLᵢ²)^½ and sup‖B‖₂ = (1 + ΣLᵢ²)^½ (B = [J; I], J of rank one).
#[test]
fn three_link_bounds_against_closed_forms() {
    use smooth_mpc_generated::three_link_planar as m;
    let sum_l2: f64 = 5.0 + 5.0 + 10.0;
    let omega = std::f64::consts::PI / 16.0;
    let (l1, l2) = (omega * sum_l2.sqrt(), (1.0 + sum_l2).sqrt());
    let b = m::BOUNDS;
    assert!(b.l1.certified >= l1 && b.l2.certified >= l2);
    assert!(
        (b.l1.sampled - l1).abs() < 1e-3 * l1,
        "sampled l1 {} vs closed form {l1}",
        b.l1.sampled
    );
    assert!(
        (b.l2.sampled - l2).abs() < 1e-3 * l2,
        "sampled l2 {} vs closed form {l2}",
        b.l2.sampled
    );
    // Far below the paper's l1 = max Lᵢ = √10 (which understates sup‖∂f/∂x‖), and within 2 % of the supremum.
    assert!(b.l1.certified < 10f64.sqrt() / 3.0, "l1 {}", b.l1.certified);
    assert!(
        b.l1.certified <= 1.02 * l1,
        "l1 certified {} vs sup {l1}",
        b.l1.certified
    );
    assert!(
        b.l2.certified <= 1.02 * l2,
        "l2 certified {} vs sup {l2}",
        b.l2.certified
    );
}

#[test]
fn three_link_initial_endpoint_is_the_papers_text() {
    use smooth_mpc_generated::three_link_planar as m;
    let x0 = SVector::<f64, { m::NX }>::from(m::INITIAL_STATE);
    let p0 = m::endpoint(&x0, &m::Params::NOMINAL);
    assert!(
        (p0[0] - 0.0).abs() < 1e-12 && (p0[1] - 4.0).abs() < 1e-12,
        "p0 = {p0}"
    );
}

/// The UR5 from its URDF (the URDF front end, adam-robotics' kinematics) against the
/// hand-written Denavit-Hartenberg `ur5_locked` at 1000 random configurations of the driven
/// joints: the same flange position (`tool0` in the URDF's `base` frame). They differ by a few
/// 1e-12 m because the URDF writes pi/2 as 1.57079632679 (5e-12 rad short) in three joint
/// origins; both Jacobians agree likewise.
#[test]
fn ur5_urdf_endpoint_is_ur5_locked_at_1000_configurations() {
    use smooth_mpc_generated::{ur5_locked as dh, ur5_urdf as urdf};
    let mut rng = Rng::new(0x0005_0005);
    let (lo, hi) = (urdf::STATE_MIN, urdf::STATE_MAX);
    assert_eq!((lo, hi), (dh::STATE_MIN, dh::STATE_MAX));
    let (mut worst, mut worst_jac) = (0.0f64, 0.0f64);
    for _ in 0..1000 {
        let x = rng.in_box(&lo, &hi);
        let a = urdf::endpoint(&x, &urdf::Params::NOMINAL);
        let b = dh::endpoint(&x, &dh::Params::NOMINAL);
        worst = worst.max((a - b).amax());
        let ja = urdf::endpoint_jac(&x, &urdf::Params::NOMINAL);
        let jb = dh::endpoint_jac(&x, &dh::Params::NOMINAL);
        worst_jac = worst_jac.max((ja - jb).amax());
    }
    println!(
        "ur5_urdf vs ur5_locked: max |endpoint difference| {worst:.2e} m, max |Jacobian difference| {worst_jac:.2e}"
    );
    assert!(
        worst < 1e-10 && worst_jac < 1e-10,
        "endpoint {worst:e}, Jacobian {worst_jac:e}"
    );
    assert!(
        worst > 0.0,
        "identical to the last bit: the URDF model is not the URDF's"
    );
}

/// A model's named path constraints against finite differences and their certified
/// bounds: ∂g/∂x and ∂g/∂u of the generated code (through the `DynamicsModel` items, the
/// online parameters drawn from their ranges) at 1000 points of X × U × P, and L_gx, L_gu,
/// H_g above every sampled ‖∂g/∂x‖, ‖∂g/∂u‖, ‖∇²g‖ (the Hessian by differences of the
/// generated gradient).
macro_rules! constraint_tests {
    ($m:ident) => {
        mod $m {
            use super::*;
            use model::{Model, N_PATH, NU, NX};
            use smooth_mpc_control::model::DynamicsModel;
            use smooth_mpc_generated::$m as model;

            const POINTS: usize = 1000;
            const SAMPLES: usize = 20_000;

            fn point(rng: &mut Rng) -> (SVector<f64, NX>, SVector<f64, NU>, Vec<f64>) {
                let x = rng.in_box(&model::STATE_MIN, &model::STATE_MAX);
                let u = rng.in_box(&model::INPUT_MIN, &model::INPUT_MAX);
                let lo: Vec<f64> = Model::ONLINE_PARAMS.iter().map(|p| p.min).collect();
                let hi: Vec<f64> = Model::ONLINE_PARAMS.iter().map(|p| p.max).collect();
                let p = lo
                    .iter()
                    .zip(&hi)
                    .map(|(l, h)| l + (h - l) * rng.next_f64())
                    .collect();
                (x, u, p)
            }

            fn g(x: &SVector<f64, NX>, u: &SVector<f64, NU>, p: &[f64]) -> SVector<f64, N_PATH> {
                let mut out = [0.0; N_PATH];
                Model::path(x, u, p, &mut out);
                SVector::from(out)
            }

            /// (∂g/∂x, ∂g/∂u) as matrices, from the trait's rows.
            fn jac(
                x: &SVector<f64, NX>,
                u: &SVector<f64, NU>,
                p: &[f64],
            ) -> (SMatrix<f64, N_PATH, NX>, SMatrix<f64, N_PATH, NU>) {
                let (mut gx, mut gu) = ([SVector::zeros(); N_PATH], [SVector::zeros(); N_PATH]);
                Model::path_jacobians(x, u, p, &mut gx, &mut gu);
                (
                    SMatrix::from_fn(|i, j| gx[i][j]),
                    SMatrix::from_fn(|i, j| gu[i][j]),
                )
            }

            #[test]
            fn constraint_jacobians_match_finite_differences_and_the_bounds_hold() {
                let mut rng = Rng::new(0x5EED_0C01);
                let (mut lx, mut lu, mut h) =
                    ([0.0f64; N_PATH], [0.0f64; N_PATH], [0.0f64; N_PATH]);
                let mut worst = 0.0f64;
                for k in 0..SAMPLES {
                    let (x, u, p) = point(&mut rng);
                    let (jx, ju) = jac(&x, &u, &p);
                    for i in 0..N_PATH {
                        lx[i] = lx[i].max(jx.row(i).norm());
                        lu[i] = lu[i].max(ju.row(i).norm());
                    }
                    if k >= POINTS {
                        continue;
                    }
                    let mut fx = SMatrix::<f64, N_PATH, NX>::zeros();
                    let mut hess = vec![SMatrix::<f64, { NX + NU }, { NX + NU }>::zeros(); N_PATH];
                    for j in 0..NX + NU {
                        let (mut xp, mut xm, mut up, mut um) = (x, x, u, u);
                        let s = if j < NX { step(x[j]) } else { step(u[j - NX]) };
                        if j < NX {
                            xp[j] += s;
                            xm[j] -= s;
                        } else {
                            up[j - NX] += s;
                            um[j - NX] -= s;
                        }
                        let d = (g(&xp, &up, &p) - g(&xm, &um, &p)) / (2.0 * s);
                        if j < NX {
                            fx.set_column(j, &d);
                        }
                        let ((ax, au), (bx, bu)) = (jac(&xp, &up, &p), jac(&xm, &um, &p));
                        for (i, hi) in hess.iter_mut().enumerate() {
                            for r in 0..NX + NU {
                                let (a, b) = if r < NX {
                                    (ax[(i, r)], bx[(i, r)])
                                } else {
                                    (au[(i, r - NX)], bu[(i, r - NX)])
                                };
                                hi[(r, j)] = (a - b) / (2.0 * s);
                            }
                        }
                    }
                    worst = worst.max(assert_rel(&jx, &fx, 1e-6, "dg/dx"));
                    for (i, hi) in hess.iter().enumerate() {
                        h[i] = h[i].max(spectral(hi));
                    }
                }
                for (i, c) in model::PATH_CONSTRAINTS.iter().enumerate() {
                    eprintln!(
                        "{} {}: L_gx {} >= {:.6}, L_gu {} >= {:.6}, H_g {} >= {:.6}",
                        model::NAME,
                        c.name,
                        c.lipschitz_x.certified,
                        lx[i],
                        c.lipschitz_u.certified,
                        lu[i],
                        c.curvature.certified,
                        h[i]
                    );
                    assert!(
                        c.lipschitz_x.certified >= lx[i],
                        "{}: L_gx {:?} < sampled {}",
                        c.name,
                        c.lipschitz_x,
                        lx[i]
                    );
                    assert!(
                        c.lipschitz_u.certified >= lu[i],
                        "{}: L_gu {:?} < sampled {}",
                        c.name,
                        c.lipschitz_u,
                        lu[i]
                    );
                    assert!(
                        c.curvature.certified >= h[i] * (1.0 - 1e-6),
                        "{}: H_g {:?} < sampled {}",
                        c.name,
                        c.curvature,
                        h[i]
                    );
                    assert!(c.lipschitz_x.certified >= c.lipschitz_x.sampled);
                }
                eprintln!("{}: worst relative FD error dg/dx {worst:.1e}", model::NAME);
            }
        }
    };
}

mod constraints {
    use super::*;
    constraint_tests!(unicycle);
}
