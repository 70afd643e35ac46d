"""Stage 1 of `cargo xtask codegen`: a model's CasADi script -> instruction-list IR (JSON).

Run by the codegen crate with the project's pinned venv; never by hand. Reads a JSON
request on stdin (written by Rust from the validated model.yaml), imports the model's
`model.py`, builds the symbolic functions below with CasADi SX, and writes their
instruction lists and output sparsity to stdout as JSON, one instruction per line:

    ["input", w, arg, nz]   w <- input `arg`, nonzero `nz`
    ["output", w, out, nz]  output `out`, nonzero `nz` <- w
    ["const", w, value]     w <- value
    [op, w, a(, b)]         w <- op(w_a(, w_b))   (op is CasADi's OP_* name, lower case)

Errors in the user's script are printed with their traceback to stderr and exit code 2;
errors in what it returns (wrong type or shape) name the function and exit code 3.
"""

import importlib.util
import inspect
import json
import math
import sys
import traceback
import types

import casadi as ca

OPS = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}


class ModelError(Exception):
    """A problem with what model.py defines or returns."""


def load_module(path):
    spec = importlib.util.spec_from_file_location("smpc_model", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def as_column(value, fname, rows, what):
    if isinstance(value, (list, tuple)):
        value = ca.vertcat(*value)
    if isinstance(value, (int, float)):
        value = ca.SX(value)
    if isinstance(value, ca.DM):
        value = ca.SX(value)
    if isinstance(value, ca.MX):
        raise ModelError(f"{fname} returned a CasADi MX expression; build it from the SX arguments")
    if not isinstance(value, ca.SX):
        raise ModelError(f"{fname} returned {type(value).__name__}, expected a CasADi SX column or a list")
    shape = (value.size1(), value.size2())
    if rows is not None and shape != (rows, 1):
        raise ModelError(f"{fname} returned shape {shape}, expected ({rows}, 1) ({what})")
    if rows is None and (shape[1] != 1 or not 1 <= shape[0] <= 3):
        raise ModelError(f"{fname} returned shape {shape}, expected (npos, 1) with 1 <= npos <= 3")
    return ca.densify(value)


def export(fn, inputs):
    # Common-subexpression elimination across all outputs, then the instruction list.
    outs = ca.cse(fn.call(fn.sx_in()))
    fn = ca.Function(fn.name(), fn.sx_in(), outs)
    instrs = []
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins = list(fn.instruction_input(k))
        outs = list(fn.instruction_output(k))
        name = OPS.get(op)
        if name is None:
            raise ModelError(f"{fn.name()}: CasADi operation id {op} has no name")
        if name == "input":
            instrs.append(["input", outs[0], ins[0], ins[1]])
        elif name == "output":
            instrs.append(["output", ins[0], outs[0], outs[1]])
        elif name == "const":
            value = float(fn.instruction_constant(k))
            if value != value or value in (float("inf"), float("-inf")):
                raise ModelError(f"{fn.name()}: non-finite constant {value}")
            instrs.append(["const", outs[0], value])
        else:
            instrs.append([name, outs[0], *ins])
    outputs = []
    for i in range(fn.n_out()):
        sp = fn.sparsity_out(i)
        colind, row = sp.get_ccs()
        outputs.append({"rows": sp.size1(), "cols": sp.size2(), "colind": list(colind), "row": list(row)})
    return {"name": fn.name(), "inputs": inputs, "outputs": outputs, "instructions": instrs}


def build(req):
    module = load_module(req["model_py"])
    for name in ("dynamics", "endpoint"):
        if not callable(getattr(module, name, None)):
            raise ModelError(f"model.py must define a function `{name}`")
    nx, nu = len(req["states"]), len(req["inputs"])
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    p = ca.SX.sym("p", len(req["parameters"]))
    params = types.SimpleNamespace(**{n: p[i] for i, n in enumerate(req["parameters"])})

    try:
        f = module.dynamics(x, u, params)
    except Exception:
        raise_user("dynamics")
    f = as_column(f, "dynamics(x, u, p)", nx, "one row per state in model.yaml")
    try:
        e = module.endpoint(x, params)
    except Exception:
        raise_user("endpoint")
    npos = len(req["position_states"]) or None
    e = as_column(e, "endpoint(x, p)", npos, "one row per endpoint state in model.yaml")

    z = ca.vertcat(x, u)
    hess = [ca.hessian(f[i], z)[0] for i in range(nx)]
    xup = [x, u, p]
    fns = [
        (ca.Function("f", xup, [f]), ["x", "u", "p"]),
        (ca.Function("jac_x", xup, [ca.jacobian(f, x)]), ["x", "u", "p"]),
        (ca.Function("jac_u", xup, [ca.jacobian(f, u)]), ["x", "u", "p"]),
        (ca.Function("hessians", xup, hess), ["x", "u", "p"]),
        (ca.Function("endpoint", [x, p], [e]), ["x", "p"]),
        (ca.Function("endpoint_jac", [x, p], [ca.jacobian(e, x)]), ["x", "p"]),
    ]
    online = [p[req["parameters"].index(n)] for n in req.get("online", [])]
    for name, sym in zip(req.get("online", []), online):
        if ca.depends_on(f, sym):
            raise ModelError(
                f"dynamics(x, u, p) depends on the online parameter `{name}`: online parameters may enter "
                "path_constraints, terminal_constraints and outputs only (write it as a constant in model.yaml)"
            )
    constraints = {}
    path = named_constraints(module, "path_constraints", (x, u, params), [x, u, p], x, u)
    if path is not None:
        names, g = path
        constraints["path"] = constraint_info(names, g, x, u)
        fns += [
            (ca.Function("path", xup, [g]), ["x", "u", "p"]),
            (ca.Function("path_jac", xup, [ca.jacobian(g, x), ca.jacobian(g, u)]), ["x", "u", "p"]),
            (ca.Function("path_hess", xup, [ca.hessian(g[i], z)[0] for i in range(g.size1())]), ["x", "u", "p"]),
        ]
    terminal = named_constraints(module, "terminal_constraints", (x, params), [x, p], x, None)
    if terminal is not None:
        names, g = terminal
        constraints["terminal"] = constraint_info(names, g, x, None)
        fns += [
            (ca.Function("terminal", [x, p], [g]), ["x", "p"]),
            (ca.Function("terminal_jac", [x, p], [ca.jacobian(g, x)]), ["x", "p"]),
            (ca.Function("terminal_hess", [x, p], [ca.hessian(g[i], x)[0] for i in range(g.size1())]), ["x", "p"]),
        ]
    ir = {
        "format": 1,
        "casadi": ca.__version__,
        "model": req["name"],
        "functions": [export(fn, inputs) for fn, inputs in fns],
    }
    if constraints:
        ir["constraints"] = constraints
    if callable(getattr(module, "limits", None)):
        ir["limits"] = model_limits(module, req)
    return ir


def named_constraints(module, fname, args, symbols, x, u):
    """model.py's `fname(*args)` as (names, SX column), or None when it is not defined: a
    dict of name -> SX scalar g <= 0, each built from the function's own arguments."""
    fn = getattr(module, fname, None)
    if fn is None:
        return None
    if not callable(fn):
        raise ModelError(f"`{fname}` must be a function")
    sig = "(x, u, p)" if u is not None else "(x, p)"
    try:
        params = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        params = None
    if params is not None and not any(q.kind == q.VAR_POSITIONAL for q in params):
        names = [q.name for q in params]
        if len(names) != len(args):
            why = " (a terminal constraint cannot depend on u: the last stage has no input)" if u is None else ""
            raise ModelError(f"{fname} must take {sig}, found ({', '.join(names)}){why}")
    try:
        got = fn(*args)
    except Exception:
        raise_user(fname)
    if not isinstance(got, dict) or not got:
        kind = type(got).__name__ if not isinstance(got, dict) else "an empty dict"
        raise ModelError(f"{fname}{sig} must return a non-empty dict of name -> SX scalar g <= 0, not {kind}")
    allowed = ca.vertcat(*symbols)
    names, rows = [], []
    for name, g in got.items():
        if not isinstance(name, str) or not name.isidentifier() or name.startswith("_"):
            raise ModelError(f"{fname}{sig}: constraint name {name!r} is not an identifier (letters, digits, `_`)")
        if isinstance(g, (int, float)):
            g = ca.SX(g)
        if isinstance(g, ca.DM):
            g = ca.SX(g)
        if isinstance(g, ca.MX):
            raise ModelError(f"{fname}{sig}[{name!r}] is a CasADi MX expression; build it from the SX arguments")
        if not isinstance(g, ca.SX):
            raise ModelError(f"{fname}{sig}[{name!r}] is {type(g).__name__}, expected a CasADi SX scalar")
        if (g.size1(), g.size2()) != (1, 1):
            raise ModelError(
                f"{fname}{sig}[{name!r}] has shape ({g.size1()}, {g.size2()}): each constraint is one scalar g <= 0 "
                "(give each row its own name)"
            )
        for s in ca.symvar(g):
            if not ca.depends_on(allowed, s):
                extra = " (a terminal constraint reads x and p only, not u)" if u is None else ""
                raise ModelError(
                    f"{fname}{sig}[{name!r}] depends on the symbol `{s.name()}`, which is not an argument of {fname}{extra}"
                )
        if not ca.depends_on(g, x) and (u is None or not ca.depends_on(g, u)):
            raise ModelError(f"{fname}{sig}[{name!r}] depends on neither x nor u: a constant constraint constrains nothing")
        names.append(name)
        rows.append(g)
    return names, ca.densify(ca.vertcat(*rows))


def constraint_info(names, g, x, u):
    """Per constraint: its name, whether it is linear in (x, u) (a constant Jacobian) and
    whether it reads u."""
    z = x if u is None else ca.vertcat(x, u)
    out = []
    for i, name in enumerate(names):
        jac = ca.jacobian(g[i], z)
        out.append({
            "name": name,
            "linear": not ca.depends_on(jac, z),
            "input": u is not None and bool(ca.depends_on(g[i], u)),
        })
    return out


def model_limits(module, req):
    """model.py's `limits(p)` at the parameters' values: {state or input name: [lower,
    upper]} (e.g. a URDF's joint limits), for model.yaml's bounds written `urdf`."""
    values = req.get("parameter_values", [])
    params = types.SimpleNamespace(**dict(zip(req["parameters"], values)))
    try:
        got = module.limits(params)
    except Exception:
        raise_user("limits")
    names = list(req["states"]) + list(req["inputs"])
    if not isinstance(got, dict):
        raise ModelError(f"limits(p) must return a dict of state or input name to (lower, upper), not {type(got).__name__}")
    out = {}
    for name, lim in got.items():
        if name not in names:
            raise ModelError(f"limits(p): `{name}` is not a state or input (they are: {', '.join(names)})")
        try:
            lo, hi = (float(v) for v in lim)
        except (TypeError, ValueError):
            raise ModelError(f"limits(p)[{name!r}] must be two numbers (lower, upper), not {lim!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ModelError(f"limits(p)[{name!r}] = ({lo}, {hi}) is not finite (a continuous joint has no position limit): write that bound in model.yaml")
        if not lo <= hi:
            raise ModelError(f"limits(p)[{name!r}]: lower {lo} > upper {hi}")
        out[name] = [lo, hi]
    return dict(sorted(out.items()))


def raise_user(fname):
    # Drop this script's own frame: the user's file and line come first.
    etype, value, tb = sys.exc_info()
    tb = "".join(traceback.format_exception(etype, value, tb.tb_next if tb else None))
    print(f"model.py: {fname}(...) raised:\n{tb}", file=sys.stderr)
    sys.exit(2)


def write(ir, out):
    out.write("{\n")
    out.write(f'  "format": {ir["format"]},\n  "casadi": {json.dumps(ir["casadi"])},\n')
    out.write(f'  "model": {json.dumps(ir["model"])},\n')
    if "limits" in ir:
        out.write(f'  "limits": {json.dumps(ir["limits"])},\n')
    if "constraints" in ir:
        out.write(f'  "constraints": {json.dumps(ir["constraints"])},\n')
    out.write('  "functions": [\n')
    for i, fn in enumerate(ir["functions"]):
        out.write("    {\n")
        out.write(f'      "name": {json.dumps(fn["name"])},\n')
        out.write(f'      "inputs": {json.dumps(fn["inputs"])},\n')
        out.write(f'      "outputs": {json.dumps(fn["outputs"])},\n')
        out.write('      "instructions": [\n')
        lines = [f"        {json.dumps(ins)}" for ins in fn["instructions"]]
        out.write(",\n".join(lines))
        out.write("\n      ]\n    }" + ("," if i + 1 < len(ir["functions"]) else "") + "\n")
    out.write("  ]\n}\n")


def main():
    req = json.load(sys.stdin)
    try:
        ir = build(req)
    except ModelError as e:
        print(f"model.py: {e}", file=sys.stderr)
        sys.exit(3)
    except SystemExit:
        raise
    except Exception:
        # The script failed at import time (syntax error, raise at top level, ...).
        print(f"model.py raised:\n{traceback.format_exc()}", file=sys.stderr)
        sys.exit(2)
    write(ir, sys.stdout)


if __name__ == "__main__":
    main()
