"""Reference solve of one OCP 1 with CasADi + IPOPT, for runtime/tests/ocp1_ipopt.rs.

Reads the problem as JSON on stdin, builds the same multiple-shooting discretisation
(RK4 with the same sub-steps) from the model's own model.py, solves it with IPOPT, and
prints {"status", "cost", "u0"} as JSON.
"""

import importlib.util
import json
import sys
import types

import casadi as ca


def main():
    req = json.load(sys.stdin)
    spec = importlib.util.spec_from_file_location("model", req["model_py"])
    model = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(model)
    nx, nu, n = len(req["x0"]), len(req["u_min"][0]), req["N"]
    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    p = types.SimpleNamespace(**req["params"])
    f = ca.Function("f", [xs, us], [ca.vertcat(*model.dynamics(xs, us, p))])
    h = req["dt"] / req["substeps"]

    def step(x, u):
        for _ in range(req["substeps"]):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    opti = ca.Opti()
    X = opti.variable(nx, n + 1)
    U = opti.variable(nu, n)
    sig = opti.variable()
    Q, R = ca.diag(req["q"]), ca.diag(req["r"])
    P, L = ca.DM(req["P"]), ca.DM(req["L"])
    ref = [ca.DM(r) for r in req["x_ref"]]
    cost = 0
    for k in range(n):
        e = X[:, k] - ref[k]
        cost += ca.mtimes([e.T, Q, e]) + ca.mtimes([U[:, k].T, R, U[:, k]])
    e = X[:, n] - ref[n]
    cost += ca.mtimes([e.T, P, e]) + req["slack_weight"] * sig
    opti.minimize(cost)
    opti.subject_to(X[:, 0] == ca.DM(req["x0"]))
    for k in range(n):
        opti.subject_to(X[:, k + 1] == step(X[:, k], U[:, k]))
        opti.subject_to(opti.bounded(ca.DM(req["u_min"][k]), U[:, k], ca.DM(req["u_max"][k])))
    for k in range(1, n + 1):
        opti.subject_to(opti.bounded(ca.DM(req["x_min"][k]), X[:, k], ca.DM(req["x_max"][k])))
    opti.subject_to(sig >= 0)
    le = ca.mtimes(L, X[:, n] - ref[n])
    opti.subject_to(ca.dot(le, le) <= (req["eps"] + sig) ** 2)
    opti.set_initial(X, ca.repmat(ca.DM(req["x0"]), 1, n + 1))
    opti.set_initial(U, 0)
    opti.set_initial(sig, 0)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-12, "acceptable_tol": 1e-12, "max_iter": 3000, "sb": "yes"})
    sol = opti.solve()
    print(json.dumps({
        "status": opti.stats()["return_status"],
        "cost": float(sol.value(cost)),
        "u0": [float(v) for v in ca.DM(sol.value(U[:, 0])).full().ravel()],
        "sigma": float(sol.value(sig)),
    }))


if __name__ == "__main__":
    main()
