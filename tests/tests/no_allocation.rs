//! The generated model functions never touch the heap: a counting global allocator
//! sees zero allocations across thousands of calls of every function of every model.

use nalgebra::SVector;
use smooth_mpc_tests::{CountingAllocator, Rng};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator::new();

macro_rules! count_calls {
    ($m:ident, $rng:expr) => {{
        use smooth_mpc_generated::$m as m;
        let p = m::Params::NOMINAL;
        let points: [(SVector<f64, { m::NX }>, SVector<f64, { m::NU }>); 16] =
            std::array::from_fn(|_| {
                (
                    $rng.in_box(&m::STATE_MIN, &m::STATE_MAX),
                    $rng.in_box(&m::INPUT_MIN, &m::INPUT_MAX),
                )
            });
        let before = GLOBAL.count_this_thread();
        let mut sink = 0.0;
        for _ in 0..200 {
            for (x, u) in &points {
                sink += m::f(x, u, &p)[0];
                sink += m::jac_x(x, u, &p)[(0, 0)];
                sink += m::jac_u(x, u, &p)[(0, 0)];
                sink += m::hessians(x, u, &p)[0][(0, 0)];
                sink += m::endpoint(x, &p)[0];
                sink += m::endpoint_jac(x, &p)[(0, 0)];
            }
        }
        let n = GLOBAL.count_this_thread() - before;
        assert!(sink.is_finite());
        (m::NAME, n)
    }};
}

#[test]
fn generated_functions_do_not_allocate() {
    // The counter itself works: a Vec is seen.
    let probe = GLOBAL.count_this_thread();
    let v = std::hint::black_box(vec![1u8; 64]);
    assert!(GLOBAL.count_this_thread() > probe && v.len() == 64);
    let mut rng = Rng::new(11);
    for (name, n) in [
        count_calls!(three_link_planar, rng),
        count_calls!(ur5_locked, rng),
    ] {
        assert_eq!(n, 0, "{name}: {n} heap allocations in 19 200 calls");
    }
}
