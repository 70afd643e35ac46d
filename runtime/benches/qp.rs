//! QP fill + update (specialised `qp_layout!` vs the run-time assembler) and the warm
//! Clarabel solve of OCP 2, for the paper's problem (nx = 5, nu = 3, N = 30, m = 4) and
//! for N = 10, 30, 100, 300, 1000.
//!
//! `cargo bench -p smooth-mpc-runtime --bench qp`

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{SMatrix, SVector};
use smooth_mpc_runtime::qp::{self, Ocp2Data, QpSolver, QpStatus};
use smooth_mpc_runtime::qp_layout;

qp_layout! { name = Qp10, nx = 5, nu = 3, horizon = 10, m = 4, state_bounds = [2, 3, 4], initial = cone }
qp_layout! { name = Qp30, nx = 5, nu = 3, horizon = 30, m = 4, state_bounds = [2, 3, 4], initial = cone }
qp_layout! { name = Qp100, nx = 5, nu = 3, horizon = 100, m = 4, state_bounds = [2, 3, 4], initial = cone }
qp_layout! { name = Qp300, nx = 5, nu = 3, horizon = 300, m = 4, state_bounds = [2, 3, 4], initial = cone }
qp_layout! { name = Qp1000, nx = 5, nu = 3, horizon = 1000, m = 4, state_bounds = [2, 3, 4], initial = cone }

/// The paper's arm linearised along a straight configuration: dx = B u, p driven by θ̇.
fn data(n: usize, step: usize) -> Ocp2Data<5, 3> {
    let mut d = Ocp2Data::<5, 3>::new(n);
    let dt = 0.1;
    let s = 1e-3 * step as f64;
    let (l1, l3) = (5f64.sqrt(), 10f64.sqrt());
    for k in 0..n {
        let th = [2.68 + s, 2.03, 0.32];
        let lens = [l1, l1, l3];
        d.a[k] = SMatrix::identity();
        d.b[k] = SMatrix::from_fn(|i, j| match i {
            0 => -dt * lens[j] * th[j].sin(),
            1 => dt * lens[j] * th[j].cos(),
            _ if i == j + 2 => dt,
            _ => 0.0,
        });
        d.u_min[k] = SVector::repeat(-std::f64::consts::PI / 16.0);
        d.u_max[k] = SVector::repeat(std::f64::consts::PI / 16.0);
    }
    for k in 0..=n {
        d.x_ref[k] = SVector::from([2.0, 6.0, 0.0, 0.0, 0.0]);
        d.x_min[k] = SVector::from([-8.0, -8.0, 1.58, 0.01, 0.01]);
        d.x_max[k] = SVector::from([8.0, 8.0, 3.13, 3.13, 1.56]);
    }
    d.q = SVector::from([0.1, 0.1, 0.0, 0.0, 0.0]);
    d.r = SVector::repeat(0.01);
    d.terminal_p = SMatrix::from_diagonal(&SVector::from([1.0, 1.0, 1e-3, 1e-3, 1e-3]));
    d.terminal_factor = SMatrix::from_diagonal(&d.terminal_p.diagonal().map(f64::sqrt));
    d.eps = 0.5;
    d.x_hat = SVector::from([0.0, 4.0, 2.6779, 2.0344, 0.3218]);
    d.r_init = 0.02;
    d.slack_weight = 100.0;
    d
}

macro_rules! sizes {
    ($c:expr, $($ty:ident = $n:literal),*) => {$(
        {
            let ds: Vec<Ocp2Data<5, 3>> = (0..8).map(|i| data($n, i)).collect();
            let mut layout = $ty::new();
            layout.fill(&ds[0]);
            let mut solver = QpSolver::new(&layout, qp::default_settings()).expect("solver");
            assert_eq!(solver.solve(), QpStatus::Solved, "N = {}", $n);
            let structure = $ty::structure();
            let mut i = 0;
            $c.benchmark_group("fill_update").bench_function(BenchmarkId::new("specialised", $n), |b| {
                b.iter(|| {
                    i = (i + 1) % ds.len();
                    layout.fill(black_box(&ds[i]));
                    solver.update(&layout).expect("update");
                })
            });
            $c.benchmark_group("fill_update").bench_function(BenchmarkId::new("assembler", $n), |b| {
                b.iter(|| {
                    i = (i + 1) % ds.len();
                    let qp = qp::assemble(&structure, black_box(&ds[i])).expect("fits");
                    solver.update(&qp).expect("update");
                })
            });
            $c.benchmark_group("solve").bench_function(BenchmarkId::new("clarabel_warm", $n), |b| {
                b.iter(|| {
                    i = (i + 1) % ds.len();
                    layout.fill(&ds[i]);
                    solver.update(&layout).expect("update");
                    black_box(solver.solve())
                })
            });
        }
    )*};
}

fn benches(c: &mut Criterion) {
    sizes!(
        c,
        Qp10 = 10,
        Qp30 = 30,
        Qp100 = 100,
        Qp300 = 300,
        Qp1000 = 1000
    );
}

criterion_group! {
    name = qp_benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(2)).warm_up_time(std::time::Duration::from_millis(500));
    targets = benches
}
criterion_main!(qp_benches);
