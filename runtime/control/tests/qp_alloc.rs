//! After the first solve, `fill` + Clarabel's value-only updates allocate nothing; the
//! test also measures and prints what one Clarabel `solve` allocates.

use nalgebra::{SMatrix, SVector};
use smooth_mpc_control::qp::{self, Ocp2Data, QpSolver, QpStatus};
use smooth_mpc_control::qp_layout;
use smooth_mpc_tests::CountingAllocator;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator::new();

qp_layout! { name = PaperQp, nx = 5, nu = 3, horizon = 30, state_bounds = [2, 3, 4], initial = cone }

fn data(step: usize) -> Ocp2Data<5, 3> {
    let mut d = Ocp2Data::<5, 3>::new(30);
    let s = step as f64 * 0.01;
    for k in 0..30 {
        d.a[k] = SMatrix::identity();
        d.b[k] = SMatrix::from_fn(|i, j| {
            if i == j + 2 || (i < 2 && j == i) {
                0.1
            } else {
                0.01 * (1.0 + s)
            }
        });
        d.u_min[k] = SVector::repeat(-0.2);
        d.u_max[k] = SVector::repeat(0.2);
    }
    for k in 0..=30 {
        d.x_ref[k] = SVector::from_fn(|i, _| if i < 2 { 1.0 + s } else { 0.0 });
        d.x_min[k] = SVector::repeat(-10.0);
        d.x_max[k] = SVector::repeat(10.0);
    }
    d.q = SVector::from([0.1, 0.1, 0.0, 0.0, 0.0]);
    d.r = SVector::repeat(0.01);
    d.terminal_p = SMatrix::identity();
    d.terminal_factor = SMatrix::identity();
    d.eps = 5.0;
    d.r_init = 0.01;
    d.slack_weight = 1e3;
    d
}

#[test]
fn fill_and_update_allocate_nothing_after_the_first_solve() {
    let datas: Vec<Ocp2Data<5, 3>> = (0..20).map(data).collect();
    let mut layout = PaperQp::new();
    layout.fill(&datas[0]);
    let mut solver = QpSolver::new(&layout, qp::default_settings()).expect("solver");
    assert_eq!(solver.solve(), QpStatus::Solved);

    let mut fill_update = 0;
    let mut solve = Vec::new();
    for d in &datas[1..] {
        let before = GLOBAL.count_this_thread();
        layout.fill(d);
        solver.update(&layout).expect("update");
        let mid = GLOBAL.count_this_thread();
        let status = solver.solve();
        let after = GLOBAL.count_this_thread();
        assert_eq!(status, QpStatus::Solved);
        fill_update += mid - before;
        solve.push(after - mid);
    }
    eprintln!("allocations per Clarabel solve (19 warm solves): {solve:?}");
    // Clarabel 0.11.1 (Cargo.lock) allocates once per warm solve; more would be a regression.
    assert!(
        solve.iter().all(|&n| n <= 1),
        "Clarabel solve allocations: {solve:?}"
    );
    assert_eq!(
        fill_update, 0,
        "fill + update_P/A/q/b allocated {fill_update} times over 19 steps"
    );
    // The counter counts (a Vec is seen).
    let probe = GLOBAL.count_this_thread();
    let v = std::hint::black_box(vec![0u8; 32]);
    assert!(GLOBAL.count_this_thread() > probe && v.len() == 32);
}
