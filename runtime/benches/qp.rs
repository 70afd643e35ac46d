//! QP fill + update (specialised `qp_layout!` vs the run-time assembler) and one OCP 2
//! solve — the warm Clarabel solver with its defaults and with the controller's settings
//! (initial cone), and the Riccati solver (initial equality, as the controller uses it) —
//! for the paper's problem (nx = 5, nu = 3, N = 30, m = 4) and for N = 10, 30, 100, 300,
//! 1000.
//!
//! `cargo bench -p smooth-mpc-runtime --bench qp`

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use smooth_mpc_runtime::qp::{self, Ocp2Data, QpSolver, QpStatus};
use smooth_mpc_runtime::qp_layout;
use smooth_mpc_runtime::riccati::{RiccatiSettings, RiccatiSolver};
use smooth_mpc_tests::arm::straight_arm_data;

qp_layout! { name = Qp10, nx = 5, nu = 3, horizon = 10, state_bounds = [2, 3, 4], initial = cone }
qp_layout! { name = Qp30, nx = 5, nu = 3, horizon = 30, state_bounds = [2, 3, 4], initial = cone }
qp_layout! { name = Qp100, nx = 5, nu = 3, horizon = 100, state_bounds = [2, 3, 4], initial = cone }
qp_layout! { name = Qp300, nx = 5, nu = 3, horizon = 300, state_bounds = [2, 3, 4], initial = cone }
qp_layout! { name = Qp1000, nx = 5, nu = 3, horizon = 1000, state_bounds = [2, 3, 4], initial = cone }

macro_rules! sizes {
    ($c:expr, $($ty:ident = $n:literal),*) => {$(
        {
            let ds: Vec<Ocp2Data<5, 3>> = (0..8).map(|i| straight_arm_data($n, i)).collect();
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
            let mut tuned = QpSolver::new(&layout, qp::ocp2_settings()).expect("solver");
            $c.benchmark_group("solve").bench_function(BenchmarkId::new("clarabel_tuned", $n), |b| {
                b.iter(|| {
                    i = (i + 1) % ds.len();
                    layout.fill(&ds[i]);
                    tuned.update(&layout).expect("update");
                    black_box(tuned.solve())
                })
            });
            let mut structure_eq = structure.clone();
            structure_eq.initial_cone = false;
            let mut riccati = RiccatiSolver::<5, 3>::new(&structure_eq, RiccatiSettings::default()).expect("structure");
            assert!(riccati.solve(&ds[0]).solved(), "N = {}", $n);
            $c.benchmark_group("solve").bench_function(BenchmarkId::new("riccati", $n), |b| {
                b.iter(|| {
                    i = (i + 1) % ds.len();
                    black_box(riccati.solve(&ds[i]))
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
