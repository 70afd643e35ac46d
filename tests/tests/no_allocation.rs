//! The generated model functions never touch the heap: a counting global allocator
//! sees zero allocations across thousands of calls of every function of every model.

// A global allocator is an `unsafe impl`; this test binary is the one place that needs it.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::SVector;
use smooth_mpc_tests::Rng;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
        let before = ALLOCATIONS.load(Ordering::SeqCst);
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
        let n = ALLOCATIONS.load(Ordering::SeqCst) - before;
        assert!(sink.is_finite());
        (m::NAME, n)
    }};
}

#[test]
fn generated_functions_do_not_allocate() {
    // The counter itself works: a Vec is seen.
    let probe = ALLOCATIONS.load(Ordering::SeqCst);
    let v = std::hint::black_box(vec![1u8; 64]);
    assert!(ALLOCATIONS.load(Ordering::SeqCst) > probe && v.len() == 64);
    let mut rng = Rng(11);
    for (name, n) in [
        count_calls!(three_link_planar, rng),
        count_calls!(ur5_locked, rng),
    ] {
        assert_eq!(n, 0, "{name}: {n} heap allocations in 19 200 calls");
    }
}
