#!/usr/bin/env python3
"""`smpc ros2`'s latency against the independent Cyclone DDS plant (`plants/ros2/`), each
controller in turn, in a private network namespace (root, or a user namespace, needed):
the node's own state-in → command-out time (`summary.json` `realtime.latency_s`: from the
state message's arrival to the command's publish) and the round trip the plant sees
(state written → command taken, through both DDS stacks). Prints one row per run (the
time-triggered controller with `--delay-steps 1`).

    cargo build --release -p smooth-mpc-runtime --bin smpc && cargo xtask venv
    bench/ros2_latency.py [SECONDS [MODEL TASK [CONTROLLER ...]]]
"""

import json
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(model: str, task: str, controller: str, seconds: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        # (Time-triggered, its answer one sample late: at the default 4 it loses the cart-pole.)
        extra = "--delay-steps=1" if controller == "time-triggered" else ""
        script = textwrap.dedent(f"""
            set -e
            ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo
            {ROOT}/target/release/smpc ros2 --model={model} --task={task} --controller={controller} {extra} \\
                --duration={seconds} --out={d}/node > {d}/node.log 2>&1 &
            {ROOT}/.venv/bin/python -m plants.ros2 --model={model} --task={task} --duration={seconds} \\
                --out={d}/plant.json > {d}/plant.log 2>&1
            wait
        """)
        subprocess.run(["unshare", "-n", "bash", "-c", script], cwd=ROOT, check=True)
        summary = json.loads((d / "node" / "summary.json").read_text())
        plant = json.loads((d / "plant.json").read_text())
    rt = summary["realtime"]
    return {
        "samples": len(plant["inputs"]),
        "node_p50_us": 1e6 * rt["latency_s"]["median"],
        "node_p99_us": 1e6 * rt["latency_s"]["p99"],
        "rtt_p50_ms": 1e3 * plant["rtt_median_s"],
        "rtt_p99_ms": 1e3 * plant["rtt_p99_s"],
        "misses": rt["deadline_misses"],
        "lost": rt["state_losses"],
    }


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    model, task = (sys.argv[2], sys.argv[3]) if len(sys.argv) > 3 else ("cart_pole", "upright")
    controllers = sys.argv[4:] or ["smooth", "time-triggered", "rti", "ideal"]
    print(f"{model} {task}, {seconds} s each, the Cyclone DDS plant on the wall clock")
    print("controller      samples  node p50 µs  node p99 µs  round trip p50 ms  p99 ms  misses  lost")
    for c in controllers:
        r = run(model, task, c, seconds)
        print(f"{c:<15} {r['samples']:>7}  {r['node_p50_us']:>11.1f}  {r['node_p99_us']:>11.1f}  "
              f"{r['rtt_p50_ms']:>17.3f}  {r['rtt_p99_ms']:>6.3f}  {r['misses']:>6}  {r['lost']:>4}")


if __name__ == "__main__":
    main()
