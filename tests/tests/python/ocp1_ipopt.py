"""Reference solve of one OCP 1 with CasADi + IPOPT, for tests/tests/ocp1_ipopt.rs.

Reads the problem as JSON on stdin (the keys of bench/ocp1_casadi.py, which builds the
same multiple-shooting discretisation from the model's own model.py), solves it with
IPOPT to 1e-12, and prints {"status", "cost", "u0", "sigma"} as JSON.
"""

import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[3] / "bench"))

import ocp1_casadi  # noqa: E402


def main():
    req = json.load(sys.stdin)
    solve, unpack = ocp1_casadi.build(req, {"tol": 1e-12, "acceptable_tol": 1e-12, "max_iter": 3000})
    res, stats = solve()
    cost, _, u, sigma = unpack(res)
    print(json.dumps({"status": stats["return_status"], "cost": cost, "u0": [float(v) for v in u[0]], "sigma": sigma}))


if __name__ == "__main__":
    main()
