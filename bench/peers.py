"""The Python half of `cargo xtask bench-peers` (run by the xtask with the project's venv).

    peers.py time DIR ROUND REPS   solve DIR/problems.json with the peers, write DIR/python-ROUND.json
    peers.py memory SMPC OUT       peak resident memory of `SMPC demo --out OUT`, as JSON
    peers.py versions              the peers' versions, as JSON

Peers: Clarabel's Python API (its defaults, and the settings of the project's controller)
on the OCP 2 conic QP and on its pure-QP variant, OSQP's Python API on the pure QP (OSQP
has no second-order cone), and CasADi + IPOPT on OCP 1. Each QP solver object is set up
once and then given value-only updates, as in an MPC loop; the time is that of the solve
call alone, by time.perf_counter. OSQP warm-starts from the previous solve (what an MPC
user does with it); Clarabel, an interior-point method, cannot.
"""

import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import casadi
import clarabel
import numpy as np
import osqp
import scipy
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ocp1_casadi  # noqa: E402


def csc(m):
    return sp.csc_matrix((np.array(m["nzval"]), np.array(m["rowval"]), np.array(m["colptr"])), shape=(m["m"], m["n"]))


def cones(qp):
    kinds = {"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT, "soc": clarabel.SecondOrderConeT}
    return [kinds[k](n) for k, n in qp["cones"]]


def clarabel_settings(tuned):
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.presolve_enable = False
    if tuned:
        # The project's OCP 2 settings (runtime/control/src/qp.rs, ocp2_settings).
        s.equilibrate_enable = False
        s.iterative_refinement_enable = False
        s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-7
    return s


def time_clarabel(qps, reps, tuned):
    first = qps[0]
    solver = clarabel.DefaultSolver(csc(first["p"]), np.array(first["q"]), csc(first["a"]), np.array(first["b"]), cones(first), clarabel_settings(tuned))
    data = [(np.array(q["p"]["nzval"]), np.array(q["q"]), np.array(q["a"]["nzval"]), np.array(q["b"])) for q in qps]
    out = {"times": [], "objectives": [], "iterations": [], "failures": 0}
    for p, q, a, b in data:  # one untimed pass, as on the Rust side
        solver.update(P=p, q=q, A=a, b=b)
        solver.solve()
    for rep in range(reps):
        for p, q, a, b in data:
            solver.update(P=p, q=q, A=a, b=b)
            start = time.perf_counter()
            sol = solver.solve()
            out["times"].append(time.perf_counter() - start)
            if rep == 0:
                out["objectives"].append(float(sol.obj_val))
                out["iterations"].append(int(sol.iterations))
                out["failures"] += int(str(sol.status) not in ("Solved", "AlmostSolved"))
    return out


def osqp_form(qp):
    """Clarabel's Az + s = b, s in (zero, nonneg) as OSQP's l <= Az <= u."""
    b = np.array(qp["b"])
    lo = np.full(b.shape, -np.inf)
    row = 0
    for kind, n in qp["cones"]:
        if kind == "zero":
            lo[row : row + n] = b[row : row + n]
        elif kind != "nonneg":
            raise ValueError(f"OSQP cannot take a {kind} cone")
        row += n
    return lo, b


def time_osqp(qps, reps):
    first = qps[0]
    lo, hi = osqp_form(first)
    prob = osqp.OSQP()
    prob.setup(csc(first["p"]), np.array(first["q"]), csc(first["a"]), lo, hi, verbose=False, eps_abs=1e-7, eps_rel=1e-7, polishing=True, max_iter=200000, warm_starting=True)
    data = [(np.array(q["p"]["nzval"]), np.array(q["q"]), np.array(q["a"]["nzval"])) + osqp_form(q) for q in qps]
    out = {"times": [], "objectives": [], "iterations": [], "failures": 0}
    for p, q, a, lo, hi in data:  # one untimed pass, as on the Rust side
        prob.update(Px=p, q=q, Ax=a, l=lo, u=hi)
        prob.solve()
    for rep in range(reps):
        for p, q, a, lo, hi in data:
            prob.update(Px=p, q=q, Ax=a, l=lo, u=hi)
            start = time.perf_counter()
            res = prob.solve()
            out["times"].append(time.perf_counter() - start)
            if rep == 0:
                out["objectives"].append(float(res.info.obj_val))
                out["iterations"].append(int(res.info.iter))
                out["failures"] += int(res.info.status != "solved")
    return out


def time_ipopt(req, reps):
    solve, unpack = ocp1_casadi.build(req)
    out = {"times": [], "objectives": [], "iterations": [], "failures": 0}
    for rep in range(reps):
        start = time.perf_counter()
        res, stats = solve()
        out["times"].append(time.perf_counter() - start)
        if rep == 0:
            out["objectives"].append(unpack(res)[0])
            out["iterations"].append(int(stats["iter_count"]))
            out["failures"] += int(not stats["success"])
    return out


def time_fatrop(req, reps):
    solve = ocp1_casadi.build_fatrop(req)
    # One untimed solve first: CasADi finishes fatrop's set-up (structure detection,
    # expansion) in the first call.
    solve()
    out = {"times": [], "objectives": [], "iterations": [], "failures": 0}
    for rep in range(reps):
        start = time.perf_counter()
        cost, iterations, ok = solve()
        out["times"].append(time.perf_counter() - start)
        if rep == 0:
            out["objectives"].append(cost)
            out["iterations"].append(iterations)
            out["failures"] += int(not ok)
    return out


def cmd_time(directory, rnd, reps):
    problems = json.loads((directory / "problems.json").read_text())
    ocp2 = dict((name, qps) for name, qps in problems["ocp2"])
    results = []

    def add(solver, problem, timing):
        results.append({"solver": solver, "problem": problem, **timing})

    add("clarabel-py defaults", "ocp2", time_clarabel(ocp2["ocp2"], reps, tuned=False))
    add("clarabel-py tuned (the controller's settings)", "ocp2", time_clarabel(ocp2["ocp2"], reps, tuned=True))
    add("clarabel-py defaults", "ocp2_qp", time_clarabel(ocp2["ocp2_qp"], reps, tuned=False))
    add("osqp-py (eps 1e-7, polished, warm-started)", "ocp2_qp", time_osqp(ocp2["ocp2_qp"], reps))
    add("casadi + ipopt (mumps, exact Hessian)", "ocp1", time_ipopt(problems["ocp1"], max(2, -(-reps // 10))))
    add("casadi + fatrop (exact Hessian, structure detected)", "ocp1", time_fatrop(problems["ocp1"], max(2, -(-reps // 10))))
    (directory / f"python-{rnd}.json").write_text(json.dumps(results))


def cmd_memory(smpc, out):
    subprocess.run([smpc, "demo", "--out", out], check=True, stdout=subprocess.DEVNULL)
    kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print(json.dumps({"peak_rss_bytes": kib * 1024}))


def cmd_versions():
    print(json.dumps({"python": platform.python_version(), "clarabel": clarabel.__version__, "osqp": osqp.__version__, "casadi": casadi.__version__, "numpy": np.__version__, "scipy": scipy.__version__}))


def main(argv):
    if len(argv) == 4 and argv[0] == "time":
        cmd_time(Path(argv[1]), int(argv[2]), int(argv[3]))
    elif len(argv) == 3 and argv[0] == "memory":
        cmd_memory(argv[1], argv[2])
    elif argv == ["versions"]:
        cmd_versions()
    else:
        print(__doc__, file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main(sys.argv[1:])
