//! Shared helpers of smooth-mpc's integration tests.

// `CountingAllocator` is an `unsafe impl GlobalAlloc`; nothing else here is unsafe.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::{SMatrix, SVector};

/// A global allocator that forwards to the system one and counts allocations and live
/// bytes, for the no-allocation tests and the memory-footprint report (declare it with
/// `#[global_allocator]` in the binary).
pub struct CountingAllocator {
    allocations: AtomicUsize,
    live: AtomicUsize,
}

impl CountingAllocator {
    /// A counter at zero.
    pub const fn new() -> Self {
        CountingAllocator {
            allocations: AtomicUsize::new(0),
            live: AtomicUsize::new(0),
        }
    }

    /// Allocations (and reallocations) so far, on all threads.
    pub fn count(&self) -> usize {
        self.allocations.load(Ordering::SeqCst)
    }

    /// Bytes allocated and not yet freed, on all threads: the difference of two readings
    /// around a constructor is what the constructed value holds on the heap.
    pub fn live_bytes(&self) -> usize {
        self.live.load(Ordering::SeqCst)
    }

    /// Allocations (and reallocations) so far on the calling thread only: what a
    /// single-threaded measurement uses, immune to the test harness's own threads.
    pub fn count_this_thread(&self) -> usize {
        THREAD_COUNT.with(Cell::get)
    }
}

thread_local! {
    // `const`-initialised, no destructor: safe to touch from inside the allocator.
    static THREAD_COUNT: Cell<usize> = const { Cell::new(0) };
}

impl Default for CountingAllocator {
    fn default() -> Self {
        Self::new()
    }
}

// SAFETY: forwards every call to the system allocator unchanged, only counting.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.allocations.fetch_add(1, Ordering::SeqCst);
        self.live.fetch_add(layout.size(), Ordering::SeqCst);
        let _ = THREAD_COUNT.try_with(|c| c.set(c.get() + 1));
        // SAFETY: the caller upholds `alloc`'s contract.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        self.live.fetch_sub(layout.size(), Ordering::SeqCst);
        // SAFETY: the caller upholds `dealloc`'s contract.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        self.allocations.fetch_add(1, Ordering::SeqCst);
        self.live.fetch_add(new, Ordering::SeqCst);
        self.live.fetch_sub(layout.size(), Ordering::SeqCst);
        let _ = THREAD_COUNT.try_with(|c| c.set(c.get() + 1));
        // SAFETY: the caller upholds `realloc`'s contract.
        unsafe { System.realloc(ptr, layout, new) }
    }
}

/// The seeded generator of every randomized test (the runtime's SplitMix64).
pub struct Rng(pub smooth_mpc_control::rng::SplitMix64);

impl Rng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(smooth_mpc_control::rng::SplitMix64::new(seed))
    }

    /// Next value in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        self.0.next_f64()
    }

    /// A uniform point of the box `[lo, hi]`.
    pub fn in_box<const N: usize>(&mut self, lo: &[f64; N], hi: &[f64; N]) -> SVector<f64, N> {
        SVector::<f64, N>::from_fn(|i, _| lo[i] + self.next_f64() * (hi[i] - lo[i]))
    }
}

/// Asserts `|actual - expected| <= abs + rel * |expected|` entrywise, naming the entry.
///
/// # Panics
/// When any entry is outside the tolerance (this is a test helper).
pub fn assert_close<const R: usize, const C: usize>(
    actual: &SMatrix<f64, R, C>,
    expected: &SMatrix<f64, R, C>,
    rel: f64,
    abs: f64,
    what: &str,
) {
    for c in 0..C {
        for r in 0..R {
            let (a, e) = (actual[(r, c)], expected[(r, c)]);
            assert!(
                (a - e).abs() <= abs + rel * e.abs(),
                "{what}: entry ({r}, {c}) = {a}, expected {e} (rel {rel}, abs {abs})"
            );
        }
    }
}

/// Spectral norm (largest singular value).
pub fn spectral<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> f64 {
    let d = nalgebra::DMatrix::from_fn(R, C, |r, c| m[(r, c)]);
    d.singular_values().max()
}

/// Fixtures of the paper's arm with the paper's parameters (δ = 0.1, N = 30, m = 4), shared
/// by the closed-loop, real-time and allocation tests and the benches.
pub mod arm {
    use nalgebra::{SMatrix, SVector};
    use smooth_mpc_control::controller::smooth::{Linearise, Smooth, SmoothSettings};
    use smooth_mpc_control::ocp::Ocp1Settings;
    use smooth_mpc_control::plant::{Plant, PlantSettings};
    use smooth_mpc_control::task::Task;
    use smooth_mpc_generated::three_link_planar::{self as arm, Model as Arm};

    smooth_mpc_generated::three_link_planar_qp_layout!(name = Ocp1Qp, horizon = 30);
    smooth_mpc_generated::three_link_planar_qp_layout!(
        name = Ocp2Qp,
        horizon = 30,
        state_bounds = [2, 3, 4]
    );

    /// The paper's arm's task type.
    pub type ArmTask = Task<5, 3, 2>;

    /// The paper's reach task: (2, 6).
    pub fn reach() -> ArmTask {
        Task::reach_checked::<Arm>(SVector::<f64, 2>::new(2.0, 6.0))
            .unwrap_or_else(|e| panic!("the paper's target is reachable: {e}"))
    }

    /// The paper's track task (Eq. 45).
    pub fn track() -> ArmTask {
        Task::track_checked::<Arm>().unwrap_or_else(|e| panic!("the arm is planar: {e}"))
    }

    /// OCP 1 at δ with 4 RK4 sub-steps.
    pub fn ocp1_settings() -> Ocp1Settings {
        Ocp1Settings {
            dt: arm::SAMPLE_PERIOD,
            substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
            ..Ocp1Settings::default()
        }
    }

    /// The smooth controller's settings for the declared η, m = 4, per-stage linearisation.
    pub fn smooth_settings() -> SmoothSettings {
        SmoothSettings {
            horizon: arm::N_HORIZON,
            m: 4,
            eta: arm::DISTURBANCE_BOUND,
            linearise: Linearise::Plan,
            ocp1: ocp1_settings(),
        }
    }

    /// The smooth controller for `task` on the specialised layouts.
    pub fn smooth(task: ArmTask) -> Smooth<Arm, Ocp2Qp, Ocp1Qp, 5, 3, 2> {
        Smooth::new(Ocp2Qp::new(), Ocp1Qp::new(), task, smooth_settings())
            .unwrap_or_else(|e| panic!("the arm's layouts fit: {e}"))
    }

    /// The plant at the paper's initial state.
    pub fn plant(settings: PlantSettings) -> Plant<Arm, 5, 3, 2> {
        Plant::new(SVector::from(arm::INITIAL_STATE), settings)
    }

    /// The OCP 2 data of every solve of an undisturbed closed-loop smooth run of `task`
    /// (deterministic), in order.
    pub fn ocp2_data(task: ArmTask) -> Vec<smooth_mpc_control::qp::Ocp2Data<5, 3>> {
        use smooth_mpc_control::controller::Controller as _;
        let duration = task.default_duration();
        let mut c = smooth(task);
        let mut plant = plant(PlantSettings {
            substeps: smooth_mpc_control::dynamics::RK4_SUBSTEPS,
            ..PlantSettings::default()
        });
        let dt = arm::SAMPLE_PERIOD;
        let mut out = Vec::new();
        for k in 0..(duration / dt).round() as usize {
            let x = *plant.state();
            let a = c.step(k, k as f64 * dt, &x);
            if let Some(p) = c.planner()
                && c.next_due() == k + c.m()
                && p.qp_solver().is_some()
            {
                out.push(p.data().clone());
            }
            plant
                .step(&a.u, dt)
                .unwrap_or_else(|e| panic!("an undisturbed run stays finite: {e}"));
        }
        out
    }

    /// The scaling benchmarks' endpoint target: from (0, 4) the linearised arm reaches it
    /// and holds it by stage 21, so from N = 30 on a longer horizon only adds stages at
    /// rest, and the problem does not change with N but in size.
    pub const SCALING_TARGET: [f64; 2] = [1.0, 5.0];

    /// The paper's target (2, 6): still on the way at stage 30 (inputs at their bounds,
    /// the terminal set doing the work), reached after a braking arc at stage 37 when the
    /// horizon allows, so between N = 30 and N = 100 the problem itself changes.
    pub const PAPER_TARGET: [f64; 2] = [2.0, 6.0];

    /// [`straight_arm_data_to`] the [`SCALING_TARGET`]: the scaling benchmarks' problem.
    pub fn straight_arm_data(n: usize, step: usize) -> smooth_mpc_control::qp::Ocp2Data<5, 3> {
        straight_arm_data_to(n, step, SCALING_TARGET)
    }

    /// OCP 2 data of horizon `n` for the paper's arm linearised along a fixed configuration
    /// (dx = B u, p driven by θ̇), varied by `step`, the endpoint driven to `target`.
    pub fn straight_arm_data_to(
        n: usize,
        step: usize,
        target: [f64; 2],
    ) -> smooth_mpc_control::qp::Ocp2Data<5, 3> {
        let mut d = smooth_mpc_control::qp::Ocp2Data::<5, 3>::new(n);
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
            d.x_ref[k] = SVector::from([target[0], target[1], 0.0, 0.0, 0.0]);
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
}

/// `plant-sim`'s stdout after its first line.
pub type PlantSimLines = std::io::Lines<std::io::BufReader<std::process::ChildStdout>>;

/// `smpc plant-sim --listen 127.0.0.1:0` with `args` (the `smpc` binary at `smpc`, stdout and
/// stderr piped): the process, the address it printed, and its further stdout lines.
pub fn plant_sim(smpc: &str, args: &[&str]) -> (std::process::Child, String, PlantSimLines) {
    use std::io::BufRead as _;
    let mut sim = std::process::Command::new(smpc)
        .args(["plant-sim", "--listen", "127.0.0.1:0"])
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("plant-sim starts: {e}"));
    let stdout = sim.stdout.take().unwrap_or_else(|| panic!("piped stdout"));
    let mut lines = std::io::BufReader::new(stdout).lines();
    let first = lines
        .next()
        .and_then(Result::ok)
        .unwrap_or_else(|| panic!("plant-sim printed no line"));
    let addr = first
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("not an address line: {first}"))
        .to_owned();
    (sim, addr, lines)
}

/// The Riccati solver's plan as the QP layout's variables z = (x₀, v₀, …, x_N [, σ], ξ…).
pub fn riccati_z<const NX: usize, const NU: usize>(
    r: &smooth_mpc_control::riccati::RiccatiSolver<NX, NU>,
    s: &smooth_mpc_control::qp::Ocp2Structure,
) -> Vec<f64> {
    let mut z = Vec::new();
    for k in 0..s.n {
        z.extend(r.states()[k].iter());
        z.extend(r.inputs()[k].iter());
    }
    z.extend(r.states()[s.n].iter());
    if s.terminal && s.terminal_slack {
        z.push(r.slack());
    }
    z.extend(r.row_slacks());
    z
}

/// The largest violation by `z` of `qp`'s rows `Az + s = b`, `s ∈ K` (0 when it meets them).
///
/// # Panics
/// On a cone other than the zero, nonnegative and second-order ones (the layout has no
/// other).
pub fn qp_violation(qp: &smooth_mpc_control::qp::AssembledQp, z: &[f64]) -> f64 {
    use smooth_mpc_control::__private::clarabel::solver::SupportedConeT::{
        NonnegativeConeT, SecondOrderConeT, ZeroConeT,
    };
    let mut slack = qp.b.clone();
    for (col, zc) in z.iter().enumerate().take(qp.a.n) {
        for idx in qp.a.colptr[col]..qp.a.colptr[col + 1] {
            slack[qp.a.rowval[idx]] -= qp.a.nzval[idx] * zc;
        }
    }
    let (mut worst, mut row) = (0.0f64, 0);
    for cone in &qp.cones {
        match *cone {
            ZeroConeT(n) => {
                worst = slack[row..row + n]
                    .iter()
                    .fold(worst, |w, s| w.max(s.abs()));
                row += n;
            }
            NonnegativeConeT(n) => {
                worst = slack[row..row + n].iter().fold(worst, |w, s| w.max(-s));
                row += n;
            }
            SecondOrderConeT(n) => {
                let tail = slack[row + 1..row + n].iter().map(|v| v * v).sum::<f64>();
                worst = worst.max(tail.sqrt() - slack[row]);
                row += n;
            }
            _ => panic!("unexpected cone"),
        }
    }
    worst
}
