"""Closed-loop NMPC on the paper's track task with CasADi + IPOPT, the peer of issue 14's
"the terminal set costs on a moving reference" question.

Reads DIR/track.json (written by `smpc-peers track DIR`: the controller's OCP 1 data, the
reference x_ref(k delta) for every sample the loop needs, the plant's RK4 sub-steps and the
project's closed-loop total_cost per controller) and runs, on the same plant (RK4 of the
model's own `model.py`, no disturbance), three NMPC formulations with the controller's
stage cost sum_k |x_k - x_ref,k|^2_Q + |u_k|^2_R over the same horizon:

- "terminal set" : the project's OCP 1 as written (terminal cost P, terminal ellipsoid with
  its exact-penalty slack) - a cross-check: its J must be the project's ideal J;
- "no terminal set, terminal cost P" : the same without the ellipsoid and slack;
- "no terminal set, stage cost at N" : no terminal ingredient at all (Q at stage N).

Each is solved to IPOPT's defaults (MUMPS, exact Hessian), warm-started from the previous
sample's solution shifted by one; the first also with fatrop ("terminal set, fatrop",
CasADi's structure-exploiting interior point, one CasADi Function made by Opti). Each
solve is timed (wall clock of the call, time.perf_counter), as the project's own solves
are (summary.json's solve_time_s, which `smpc-peers track` records). The closed-loop J is summed exactly as `summary.json`'s
total_cost (rows k = 0..K, the last without an input). Writes DIR/nmpc.json:
{formulation: {"total_cost": J, "failures": n, "solves": K, "solve_median_s": .., "solve_p99_s": ..}}
and prints a table.
"""

import importlib.util
import json
import sys
import time
import types
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ocp1_casadi import fatrop_problem, rk4, rollout, variable_bounds  # noqa: E402


def load_model(path):
    spec = importlib.util.spec_from_file_location("model", path)
    model = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(model)
    return model


def build(req, f, formulation):
    """An NLP with parameters (x0, reference window); returns (solver, bounds, unpack)."""
    nx, nu, n = len(req["x0"]), len(req["u_min"][0]), req["N"]
    h = req["dt"] / req["substeps"]
    X = ca.SX.sym("X", nx, n + 1)
    U = ca.SX.sym("U", nu, n)
    sig = ca.SX.sym("sigma")
    x0 = ca.SX.sym("x0", nx)
    ref = ca.SX.sym("ref", nx, n + 1)
    Q, R = ca.diag(req["q"]), ca.diag(req["r"])
    P, L = ca.DM(req["P"]), ca.DM(req["L"])
    cost = 0
    for k in range(n):
        e = X[:, k] - ref[:, k]
        cost += ca.mtimes([e.T, Q, e]) + ca.mtimes([U[:, k].T, R, U[:, k]])
    e = X[:, n] - ref[:, n]
    g = [X[:, 0] - x0] + [X[:, k + 1] - rk4(f, X[:, k], U[:, k], h, req["substeps"]) for k in range(n)]
    lbg = [0.0] * (nx * (n + 1))
    ubg = [0.0] * (nx * (n + 1))
    if formulation == "terminal set":
        cost += ca.mtimes([e.T, P, e]) + req["slack_weight"] * sig
        le = ca.mtimes(L, e)
        g.append(ca.dot(le, le) - (req["eps"] + sig) ** 2)
        lbg.append(-float("inf"))
        ubg.append(0.0)
    elif formulation == "no terminal set, terminal cost P":
        cost += ca.mtimes([e.T, P, e])
    else:
        cost += ca.mtimes([e.T, Q, e])
    w = ca.vertcat(ca.vec(X), ca.vec(U), sig)
    inf = float("inf")
    # x_0 is an equality constraint here (a parameter), not a bound.
    lbx, ubx = variable_bounds(req, fix_x0=False)
    lbx.append(0.0)
    ubx.append(inf if formulation == "terminal set" else 0.0)
    nlp = {"x": w, "f": cost, "g": ca.vertcat(*g), "p": ca.vertcat(x0, ca.vec(ref))}
    solver = ca.nlpsol("nmpc", "ipopt", nlp, {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}})

    def unpack(wv):
        xv = wv[: nx * (n + 1)].reshape((n + 1, nx))
        uv = wv[nx * (n + 1) : nx * (n + 1) + nu * n].reshape((n, nu))
        return xv, uv

    return solver, (lbx, ubx, lbg, ubg), unpack


def build_fatrop(req, f):
    """The project's OCP 1 ("terminal set") for fatrop (`ocp1_casadi.fatrop_problem`), as
    one CasADi Function made by Opti: (x0, ref, X, U, sigma) -> (X, U, sigma), the initial
    guess in, the solution out."""
    opti, X, U, sig, x0, ref, _, _ = fatrop_problem(req, f)
    xm, um = ca.horzcat(*X), ca.horzcat(*U)
    return opti.to_function("ocp1_fatrop", [x0, ref, xm, um, sig], [xm, um, sig])


def closed_loop_fatrop(track):
    """The project's OCP 1 in the same loop with fatrop, warm-started from the shifted
    solution; its solve times."""
    req = track["ocp"]
    f = dynamics_of(req)
    solve = build_fatrop(req, f)
    nx, nu, n = len(req["x0"]), len(req["u_min"][0]), req["N"]
    refs = np.array(track["reference"])
    q, r = np.array(req["q"]), np.array(req["r"])
    hp = req["dt"] / track["plant_substeps"]
    x = np.array(req["x0"], dtype=float)
    xg, ug, sg = np.array(rollout(model_step(req, f), x, nu, n)).T, np.zeros((nu, n)), 0.0
    # One untimed solve: CasADi finishes fatrop's set-up (structure detection, allocation).
    solve(x, refs[0 : n + 1].T, xg, ug, sg)
    total, failures, times = 0.0, 0, []
    for k in range(track["samples"]):
        window = refs[k : k + n + 1].T
        start = time.perf_counter()
        xv, uv, sv = solve(x, window, xg, ug, sg)
        times.append(time.perf_counter() - start)
        xv, uv = np.array(xv), np.array(uv)
        if not (np.all(np.isfinite(xv)) and np.all(np.isfinite(uv))):
            failures += 1
        u = uv[:, 0]
        e = x - refs[k]
        total += float(e @ (q * e) + u @ (r * u))
        x = np.array(rk4(f, ca.DM(x), ca.DM(u), hp, track["plant_substeps"])).ravel()
        xg = np.hstack([xv[:, 1:], xv[:, -1:]])
        ug = np.hstack([uv[:, 1:], uv[:, -1:]])
        sg = float(sv)
    e = x - refs[track["samples"]]
    total += float(e @ (q * e))
    return {"total_cost": total, "failures": failures, "solves": track["samples"], **time_stats(times)}


def time_stats(times):
    """Median and p99 (nearest rank) of the warm solve times [s]: the first (cold) solve
    left out, as `smpc-peers track` does for the project's."""
    t = np.sort(np.array(times[1:]))
    return {"solve_median_s": float(np.median(t)), "solve_p99_s": float(t[min(len(t) - 1, int(np.ceil(0.99 * len(t))) - 1)])}


def model_step(req, f):
    """The controller's RK4 map of one sample (req's sub-steps) on numbers."""
    return lambda x, u: rk4(f, x, u, req["dt"] / req["substeps"], req["substeps"])


def dynamics_of(req):
    model = load_model(req["model_py"])
    p = types.SimpleNamespace(**req["params"])
    xs, us = ca.SX.sym("x", len(req["x0"])), ca.SX.sym("u", len(req["u_min"][0]))
    return ca.Function("f", [xs, us], [ca.vertcat(*model.dynamics(xs, us, p))])


def closed_loop(track, formulation):
    req = track["ocp"]
    f = dynamics_of(req)
    solver, (lbx, ubx, lbg, ubg), unpack = build(req, f, formulation)
    nx, nu, n = len(req["x0"]), len(req["u_min"][0]), req["N"]
    refs = np.array(track["reference"])
    q, r = np.array(req["q"]), np.array(req["r"])
    hp = req["dt"] / track["plant_substeps"]
    x = np.array(req["x0"], dtype=float)
    # Cold start: the zero-input rollout (the project's SQP starts there too).
    guess = rollout(model_step(req, f), x, nu, n)
    w0 = np.concatenate([np.array(guess).ravel(), np.zeros(nu * n), [0.0]])
    total, failures, times = 0.0, 0, []
    for k in range(track["samples"]):
        window = refs[k : k + n + 1].T
        start = time.perf_counter()
        res = solver(x0=w0, p=np.concatenate([x, window.ravel(order="F")]), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        times.append(time.perf_counter() - start)
        if not solver.stats()["success"]:
            failures += 1
        wv = res["x"].full().ravel()
        xv, uv = unpack(wv)
        u = uv[0]
        e = x - refs[k]
        total += float(e @ (q * e) + u @ (r * u))
        x = np.array(rk4(f, ca.DM(x), ca.DM(u), hp, track["plant_substeps"])).ravel()
        # Warm start: the solution shifted by one stage, its last stage repeated.
        xs_next = np.vstack([xv[1:], xv[-1:]])
        us_next = np.vstack([uv[1:], uv[-1:]])
        w0 = np.concatenate([xs_next.ravel(), us_next.ravel(), [wv[-1]]])
    e = x - refs[track["samples"]]
    total += float(e @ (q * e))
    return {"total_cost": total, "failures": failures, "solves": track["samples"], **time_stats(times)}


FORMULATIONS = ["terminal set", "no terminal set, terminal cost P", "no terminal set, stage cost at N"]
# The project's OCP 1 ("terminal set") with fatrop in place of IPOPT.
FATROP = "terminal set, fatrop"


def main():
    if len(sys.argv) not in (2, 3) or (len(sys.argv) == 3 and sys.argv[2] not in ("track", "reach")):
        sys.exit("usage: nmpc_track.py DIR [track|reach]  (DIR/track.json or DIR/reach.json from "
                 "`smpc-peers track|reach DIR`; writes DIR/nmpc.json or DIR/nmpc-reach.json)")
    d = Path(sys.argv[1])
    loop = sys.argv[2] if len(sys.argv) == 3 else "track"
    track = json.loads((d / f"{loop}.json").read_text())
    out = {name: closed_loop(track, name) for name in FORMULATIONS}
    out[FATROP] = closed_loop_fatrop(track)
    (d / ("nmpc.json" if loop == "track" else f"nmpc-{loop}.json")).write_text(json.dumps(out, indent=1))
    project = dict(track["total_cost"])
    times = {n: (m, p) for n, m, p in track.get("solve_time_s", [])}
    print("| loop | total_cost | failed solves | solve median / p99 [ms] |")
    print("|---|---|---|---|")
    for name, j in project.items():
        m, p = times.get(name, (float("nan"), float("nan")))
        print(f"| smooth-mpc {name} | {j:.6f} | - | {1e3 * m:.3f} / {1e3 * p:.3f} |")
    for name, res in out.items():
        solver = "fatrop" if name == FATROP else "ipopt"
        print(f"| casadi + {solver} NMPC, {name} | {res['total_cost']:.6f} | {res['failures']} of {res['solves']} | "
              f"{1e3 * res['solve_median_s']:.3f} / {1e3 * res['solve_p99_s']:.3f} |")


if __name__ == "__main__":
    main()
