"""Writes demo.json from an `smpc demo --out DIR` run: per run, summary.json without its
wall-clock fields and an FNV-1a 64 hash of trajectory.csv without its `solve_time_s`
column. `runtime/tests/cli.rs` compares a fresh demo with it bit for bit.

    python3 runtime/tests/golden/make_demo_golden.py DIR > runtime/tests/golden/demo.json
"""

import json
import sys

WALL_CLOCK = {"solve_time_s"}


def fnv1a64(data: bytes) -> str:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


def stripped_csv(text: str) -> str:
    rows = [line.split(",") for line in text.splitlines()]
    drop = rows[0].index("solve_time_s")
    return "\n".join(",".join(c for i, c in enumerate(r) if i != drop) for r in rows) + "\n"


out = {}
for task in ["reach", "track"]:
    for ctrl in ["ideal", "time-triggered", "smooth", "rti"]:
        d = f"{sys.argv[1]}/{task}/{ctrl}"
        s = json.load(open(f"{d}/summary.json"))
        for k in WALL_CLOCK:
            s.pop(k, None)
        traj = stripped_csv(open(f"{d}/trajectory.csv").read())
        out[f"{task}/{ctrl}"] = {"summary": s, "trajectory_fnv1a64": fnv1a64(traj.encode())}
print(json.dumps(out, indent=1, sort_keys=True))
