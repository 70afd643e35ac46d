"""A smooth campaign on a local Ray instance of 2 CPUs against the local `smpc campaign
--jobs 2`, one after the other in one run: wall time of each (the whole command, start to
merged files, Ray's start and shutdown included; and the runs alone, as each command
reports them), runs per second, and whether the results are identical (campaign.json and
envelope.csv byte for byte, campaign.csv but for its three wall-time columns).

    cargo build --release && .venv/bin/python python/bench/ray_campaign.py [--runs 1000]
"""

import argparse
import os
import pathlib
import re
import shutil
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
WALL = {"solve_median_s", "solve_p99_s", "solve_max_s"}


def csv_without_wall(path: pathlib.Path) -> list:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, h in enumerate(header) if h not in WALL]
    return [[c for i, c in enumerate(line.split(",")) if i in keep] for line in lines]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--model", default="cart_pole")
    ap.add_argument("--task", default="upright")
    ap.add_argument("--out", default=str(ROOT / "out" / "ray-bench"))
    a = ap.parse_args()
    smpc = os.environ.get("SMPC_BIN", str(ROOT / "target" / "release" / "smpc"))
    out = pathlib.Path(a.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    flags = ["--model", a.model, "--task", a.task, "--controllers", "smooth", "--runs", str(a.runs),
             "--disturbance", "uniform"]
    env = dict(os.environ, CI="1")
    rows = []
    for name, cmd in [
        ("smpc campaign --jobs 2", [smpc, "campaign", *flags, "--jobs", "2", "--out", str(out / "local")]),
        ("Ray, local instance of 2 CPUs", [sys.executable, "-m", "smooth_mpc.campaign", "--num-cpus", "2", *flags,
                                           "--out", str(out / "ray")]),
    ]:
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            sys.exit(f"{name} failed:\n{p.stderr}")
        runs_s = float(re.search(r"runs in ([0-9.]+) s", p.stdout).group(1))
        rows.append((name, wall, runs_s))
    same = all((out / "local" / f).read_bytes() == (out / "ray" / f).read_bytes()
               for f in ("campaign.json", "envelope.csv"))
    same_csv = csv_without_wall(out / "local" / "campaign.csv") == csv_without_wall(out / "ray" / "campaign.csv")
    print(f"{a.runs} runs, {a.model} {a.task}, smooth, uniform disturbance (declared eta)")
    print("| backend | whole command | runs/s | the runs alone | runs/s |")
    print("|---|---|---|---|---|")
    for name, wall, runs_s in rows:
        print(f"| {name} | {wall:.1f} s | {a.runs / wall:.1f} | {runs_s:.1f} s | {a.runs / runs_s:.1f} |")
    print(f"campaign.json and envelope.csv byte-identical: {same}; campaign.csv identical but for its wall-time columns: {same_csv}")
    if not (same and same_csv):
        sys.exit(1)


if __name__ == "__main__":
    main()
