#!/usr/bin/env python3
"""OCP 2 of the paper's arm, two builds of `smpc-peers` side by side (a change against its
parent): `ROUNDS` rounds, the two binaries in alternating order, each timing the 15 exported
instances `REPS` times; prints each binary's median of its round medians, their ratio, and
whether the objectives (bit for bit) and iteration counts agree.

    smpc-peers export DIR          # once, with either binary
    bench/side_by_side.py BASE_BIN NEW_BIN DIR [ROUNDS [REPS]]
"""

import json
import statistics
import subprocess
import sys


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    bins = {"base": sys.argv[1], "new": sys.argv[2]}
    out = sys.argv[3]
    rounds = int(sys.argv[4]) if len(sys.argv) > 4 else 30
    reps = sys.argv[5] if len(sys.argv) > 5 else "40"
    medians = {k: [] for k in bins}
    answers = {}
    for r in range(rounds):
        for k in (["base", "new"] if r % 2 == 0 else ["new", "base"]):
            subprocess.run([bins[k], "time", out, "99", reps, "smooth-mpc Riccati IPM ocp2"],
                           check=True, capture_output=True)
            with open(f"{out}/rust-99.json") as f:
                d = json.load(f)[0]
            medians[k].append(statistics.median(d["times"]))
            answers[k] = ([float(v).hex() for v in d["objectives"]], d["iterations"])
    for k in bins:
        print(f"{k}: {1e6 * statistics.median(medians[k]):.2f} us per solve (median of {rounds} round medians)")
    print(f"new / base: {statistics.median(medians['new']) / statistics.median(medians['base']):.4f}")
    print(f"objectives bit for bit: {answers['base'][0] == answers['new'][0]}; "
          f"iterations: {answers['base'][1] == answers['new'][1]}")


if __name__ == "__main__":
    main()
