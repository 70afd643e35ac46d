"""OCP 1 (Eq. 9-10) as CasADi + IPOPT users write it: multiple shooting with RK4 sub-steps
of the model's own `model.py`, exact Hessians, IPOPT with MUMPS; and the same NLP for
fatrop (the structure-exploiting interior-point solver CasADi ships as a plugin).

Shared by `bench/peers.py` (the peer benchmark) and `runtime/tests/python/ocp1_ipopt.py`
(the SQP-vs-IPOPT test). The problem is a JSON object with keys model_py, params (name ->
value), dt, substeps, N, x0, x_ref, x_min, x_max, u_min, u_max, q, r, P, L, eps,
slack_weight and, optionally, state_bounds (the indices of bounded states; default all).
"""

import importlib.util
import types

import casadi as ca


def rk4(f, x, u, h, steps):
    """`steps` RK4 steps of length h of x' = f(x, u), the input held (CasADi or numbers)."""
    for _ in range(steps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def variable_bounds(req, fix_x0):
    """Bounds of the stacked (X, U) of the multiple-shooting NLP: the bounded states'
    boxes per stage (x_0 fixed to req["x0"] when `fix_x0`), every input's box."""
    nx, n = len(req["x0"]), req["N"]
    bounded = req.get("state_bounds", list(range(nx)))
    inf = float("inf")
    lbx, ubx = [], []
    for k in range(n + 1):
        for i in range(nx):
            if fix_x0 and k == 0:
                lo = hi = req["x0"][i]
            elif i in bounded:
                lo, hi = req["x_min"][k][i], req["x_max"][k][i]
            else:
                lo, hi = -inf, inf
            lbx.append(lo)
            ubx.append(hi)
    for k in range(n):
        lbx += list(req["u_min"][k])
        ubx += list(req["u_max"][k])
    return lbx, ubx


def dynamics(req, sym=ca.SX):
    """The model's f as a CasADi Function of (x, u) in `sym` symbols, from its `model.py`."""
    spec = importlib.util.spec_from_file_location("model", req["model_py"])
    model = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(model)
    nx, nu = len(req["x0"]), len(req["u_min"][0])
    xs, us = sym.sym("x", nx), sym.sym("u", nu)
    p = types.SimpleNamespace(**req["params"])
    return ca.Function("f", [xs, us], [ca.vertcat(*model.dynamics(xs, us, p))])


def build(req, ipopt_options=None):
    """Returns (solve, unpack): solve() runs IPOPT from the zero-input rollout and returns
    the raw result and the solver's stats; unpack(result) gives (cost, X, U, sigma)."""
    nx, nu, n = len(req["x0"]), len(req["u_min"][0]), req["N"]
    f = dynamics(req)
    h = req["dt"] / req["substeps"]

    def step(x, u):
        return rk4(f, x, u, h, req["substeps"])

    X = ca.SX.sym("X", nx, n + 1)
    U = ca.SX.sym("U", nu, n)
    sig = ca.SX.sym("sigma")
    Q, R = ca.diag(req["q"]), ca.diag(req["r"])
    P, L = ca.DM(req["P"]), ca.DM(req["L"])
    ref = [ca.DM(r) for r in req["x_ref"]]
    cost = 0
    for k in range(n):
        e = X[:, k] - ref[k]
        cost += ca.mtimes([e.T, Q, e]) + ca.mtimes([U[:, k].T, R, U[:, k]])
    e = X[:, n] - ref[n]
    cost += ca.mtimes([e.T, P, e]) + req["slack_weight"] * sig
    g = [X[:, k + 1] - step(X[:, k], U[:, k]) for k in range(n)]
    le = ca.mtimes(L, X[:, n] - ref[n])
    g.append(ca.dot(le, le) - (req["eps"] + sig) ** 2)
    w = ca.vertcat(ca.vec(X), ca.vec(U), sig)
    inf = float("inf")
    lbx, ubx = variable_bounds(req, fix_x0=True)
    lbx.append(0.0)
    ubx.append(inf)
    lbg = [0.0] * (nx * n) + [-inf]
    ubg = [0.0] * (nx * n) + [0.0]
    opts = {"print_level": 0, "sb": "yes"}
    opts.update(ipopt_options or {})
    solver = ca.nlpsol("ocp1", "ipopt", {"x": w, "f": cost, "g": ca.vertcat(*g)}, {"print_time": False, "ipopt": opts})
    # The zero-input rollout (the SQP's cold start).
    x = ca.DM(req["x0"])
    guess_x = [x]
    for _ in range(n):
        x = step(x, ca.DM.zeros(nu))
        guess_x.append(x)
    w0 = ca.vertcat(ca.vec(ca.horzcat(*guess_x)), ca.DM.zeros(nu * n), 0.0)

    def solve():
        res = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        return res, solver.stats()

    def unpack(res):
        wv = res["x"].full().ravel()
        xv = wv[: nx * (n + 1)].reshape((n + 1, nx))
        uv = wv[nx * (n + 1) : nx * (n + 1) + nu * n].reshape((n, nu))
        return float(res["f"]), xv, uv, float(wv[-1])

    return solve, unpack


def fatrop_problem(req, f=None):
    """The project's OCP 1 for fatrop (CasADi's `fatrop` plugin, its structure detected):
    the variables declared stage by stage (x_k, u_k; σ last) and each stage's gap constraint
    before its bounds, as fatrop's structure detection needs; x₀ and the reference window
    are Opti parameters. `f` is the model's f (CasADi SX Function; default: from its
    model.py). Returns (opti, X, U, sigma, x0, ref, cost, step): X and U lists of stage
    variables, `step` the RK4 map as an MX Function."""
    nx, nu, n = len(req["x0"]), len(req["u_min"][0]), req["N"]
    f = f if f is not None else dynamics(req)
    h = req["dt"] / req["substeps"]
    xs, us = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    fm = ca.Function("fm", [xs, us], [f(xs, us)])
    step = ca.Function("F", [xs, us], [rk4(fm, xs, us, h, req["substeps"])])
    opti = ca.Opti()
    X, U = [], []
    for k in range(n + 1):
        X.append(opti.variable(nx))
        if k < n:
            U.append(opti.variable(nu))
    sig = opti.variable()
    x0 = opti.parameter(nx)
    ref = opti.parameter(nx, n + 1)
    Q, R = ca.diag(req["q"]), ca.diag(req["r"])
    P, L = ca.DM(req["P"]), ca.DM(req["L"])
    bounded = req.get("state_bounds", list(range(nx)))
    cost = 0
    for k in range(n):
        e = X[k] - ref[:, k]
        cost += ca.mtimes([e.T, Q, e]) + ca.mtimes([U[k].T, R, U[k]])
    e = X[n] - ref[:, n]
    cost += ca.mtimes([e.T, P, e]) + req["slack_weight"] * sig
    opti.minimize(cost)
    opti.subject_to(X[0] == x0)
    for k in range(n):
        opti.subject_to(X[k + 1] == step(X[k], U[k]))
        for i in bounded:
            if k > 0:
                opti.subject_to(opti.bounded(req["x_min"][k][i], X[k][i], req["x_max"][k][i]))
        opti.subject_to(opti.bounded(ca.DM(req["u_min"][k]), U[k], ca.DM(req["u_max"][k])))
    for i in bounded:
        opti.subject_to(opti.bounded(req["x_min"][n][i], X[n][i], req["x_max"][n][i]))
    le = ca.mtimes(L, e)
    opti.subject_to(ca.dot(le, le) - (req["eps"] + sig) ** 2 <= 0)
    opti.subject_to(sig >= 0)
    opti.solver("fatrop", {"structure_detection": "auto", "expand": True, "print_time": False,
                           "error_on_fail": False, "fatrop": {"print_level": 0}})
    return opti, X, U, sig, x0, ref, cost, step


def rollout(step, x, nu, n):
    """The zero-input rollout of n samples from x (the SQP's cold start), as a list of n + 1
    states (numpy arrays); `step` maps (x, u) to the next state."""
    import numpy as np

    xs = [np.asarray(x, dtype=float).ravel()]
    for _ in range(n):
        xs.append(np.array(step(ca.DM(xs[-1]), ca.DM.zeros(nu))).ravel())
    return xs


def build_fatrop(req):
    """The project's OCP 1 at req's x₀ and reference for fatrop ([`fatrop_problem`]), from
    the same zero-input rollout as the SQP. Returns solve(): (cost, iterations, success)."""
    nx, nu, n = len(req["x0"]), len(req["u_min"][0]), req["N"]
    opti, X, U, sig, x0, ref, cost, step = fatrop_problem(req)
    opti.set_value(x0, ca.DM(req["x0"]))
    opti.set_value(ref, ca.horzcat(*[ca.DM(r) for r in req["x_ref"]]))
    for k, x in enumerate(rollout(step, req["x0"], nu, n)):
        opti.set_initial(X[k], x)
        if k < n:
            opti.set_initial(U[k], 0)
    opti.set_initial(sig, 0)

    def solve():
        try:
            opti.solve()
        except RuntimeError:
            return (float("nan"), -1, False)
        stats = opti.stats()
        return (float(opti.debug.value(cost)), int(stats.get("iter_count", -1)), bool(stats.get("success", False)))

    return solve
