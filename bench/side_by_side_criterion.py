#!/usr/bin/env python3
"""Criterion benches of two builds side by side (a change against an older commit):
`ROUNDS` rounds, the two bench binaries in alternating order, each running the benches
that `FILTER` selects; prints, per bench, both medians of the rounds' criterion medians and
their ratio.

    bench/side_by_side_criterion.py BASE_BENCH NEW_BENCH FILTER [ROUNDS [SECONDS]]

BASE_BENCH and NEW_BENCH are criterion bench executables (`cargo bench --no-run` prints
their paths), e.g. `runtime/benches/controllers.rs` of each commit; SECONDS is criterion's
measurement time per bench (8 by default).
"""

import json
import os
import statistics
import subprocess
import sys
import tempfile


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    bins = {"base": sys.argv[1], "new": sys.argv[2]}
    flt = sys.argv[3]
    rounds = int(sys.argv[4]) if len(sys.argv) > 4 else 6
    seconds = sys.argv[5] if len(sys.argv) > 5 else "8"
    homes = {k: tempfile.mkdtemp(prefix=f"criterion-{k}-") for k in bins}
    medians: dict = {}
    for r in range(rounds):
        for k in (["base", "new"] if r % 2 == 0 else ["new", "base"]):
            subprocess.run(
                [bins[k], "--bench", flt, "--noplot", "--measurement-time", seconds,
                 "--warm-up-time", "2"],
                check=True, capture_output=True, env={**os.environ, "CRITERION_HOME": homes[k]})
            for root, _, files in os.walk(homes[k]):
                if root.endswith(os.sep + "new") and "estimates.json" in files:
                    with open(os.path.join(root, "estimates.json")) as f:
                        m = json.load(f)["median"]["point_estimate"]
                    bench = os.path.relpath(os.path.dirname(root), homes[k])
                    medians.setdefault(bench, {}).setdefault(k, []).append(m)
    if not medians:
        sys.exit(f"no bench matched {flt!r}")
    for bench, m in sorted(medians.items()):
        b, n = statistics.median(m["base"]), statistics.median(m["new"])
        print(f"{bench}: base {b / 1e3:.2f} us, new {n / 1e3:.2f} us, new / base {n / b:.4f} "
              f"(medians of {rounds} rounds)")
        for k in bins:
            print(f"  {k} rounds [us]: " + " ".join(f"{v / 1e3:.1f}" for v in m[k]))


if __name__ == "__main__":
    main()
