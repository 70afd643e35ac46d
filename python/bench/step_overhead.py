"""The overhead of one `ctrl.step` from Python over the same step in Rust, side by side in
one run: each step's wall time seen from Python (`time.perf_counter_ns` around the call,
with a numpy state in and the input array out) against the wall time of that step inside
Rust (`stats["step_times_s"]`, the controller's `step` alone). Closed loops against the
project's plant, the models' own tasks, several controllers.

    .venv/bin/python python/bench/step_overhead.py [--runs 5]
"""

import argparse
import statistics
import time

import smooth_mpc

CASES = [
    ("cart_pole", "upright", "smooth"),
    ("cart_pole", "upright", "rti"),
    ("unicycle", "park", "smooth"),
    ("three_link_planar", "reach", "rti"),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5, help="closed loops per case")
    ap.add_argument("--samples", type=int, default=60, help="samples per loop")
    a = ap.parse_args()
    print("| model | task | controller | steps | Python step median | Rust step median | overhead median (per step) | overhead p90 |")
    print("|---|---|---|---|---|---|---|---|")
    for model, task, kind in CASES:
        py, overhead, rust = [], [], []
        for run in range(a.runs):
            target = [2.0, 6.0] if task == "reach" else None
            ctrl = smooth_mpc.Controller(model, kind=kind, task=task, target=target)
            plant = smooth_mpc.Plant(model, task=task, target=target, disturbance="uniform", seed=run)
            dt = ctrl.sample_period
            wall = []
            for k in range(a.samples):
                x = plant.state
                t0 = time.perf_counter_ns()
                u = ctrl.step(k, k * dt, x)
                wall.append((time.perf_counter_ns() - t0) * 1e-9)
                plant.step(u)
                ctrl.prepare()
            inside = ctrl.stats["step_times_s"]
            # The first step of a loop makes the first plan (a cold solve): left out.
            py += wall[1:]
            rust += inside[1:]
            overhead += [w - r for w, r in zip(wall[1:], inside[1:])]
        q = statistics.quantiles(overhead, n=10)
        print(
            f"| {model} | {task} | {kind} | {len(py)} | {1e6 * statistics.median(py):.1f} µs | "
            f"{1e6 * statistics.median(rust):.1f} µs | {1e6 * statistics.median(overhead):.2f} µs | {1e6 * q[8]:.2f} µs |"
        )


if __name__ == "__main__":
    main()
