"""`python -m plants.mujoco --model M --listen ADDR [...]`: a MuJoCo robot behind the UDP
link, for `smpc run --plant udp://ADDR` (also `smpc plant-sim --engine mujoco`, which runs
this). Prints ``listening on HOST:PORT`` once bound and, when the session ends, a summary
line and ``plant-sim stats: {json}``. Bad arguments: ``error: ...`` and exit 2."""

from __future__ import annotations

import argparse
import math
import socket
import sys

MAX_WAIT_S = 3600.0


class ArgError(Exception):
    """A bad argument (the message names it)."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m plants.mujoco", description=__doc__)
    p.add_argument("--model", required=True, help="a built-in model with a MuJoCo plant")
    p.add_argument("--listen", required=True, help="HOST:PORT to listen on (port 0: any)")
    p.add_argument("--task", help="start where this task of the model starts")
    p.add_argument("--loss", type=float, default=0.0, help="probability of dropping each datagram")
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbances and the loss")
    p.add_argument("--force", type=float, default=0.0,
                   help="bound of a random force on the end link [N], redrawn each sample")
    p.add_argument("--gain-error", type=float, default=0.0,
                   help="servo gains off by up to this fraction (each, uniform)")
    p.add_argument("--noise", type=float, default=0.0,
                   help="uniform measurement noise on each state component, up to this")
    p.add_argument("--servo-tau", type=float, default=0.01,
                   help="time constant of the velocity servos [s] (their gains follow)")
    p.add_argument("--idle", type=float, default=30.0, help="exit after this many s without a packet")
    p.add_argument("--watchdog-ms", type=float,
                   help="no valid INPUT for this long -> the safe input [default: two samples]")
    p.add_argument("--key-file", help="the pre-shared key (as smpc run --key-file)")
    return p


def _check(name: str, v: float, lo: float, hi: float, what: str, lo_open: bool = False,
           hi_open: bool = False) -> None:
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise ArgError(f"{name} {v} must be {what}")


def _address(text: str) -> tuple:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or int(port) > 65535:
        raise ArgError(f"--listen {text}: not HOST:PORT")
    return (host.strip("[]") or "127.0.0.1", int(port))


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    try:
        return _run(a)
    except ArgError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _run(a) -> int:
    try:
        import mujoco  # noqa: F401
        import numpy as np
        import smooth_mpc
    except ImportError as e:
        raise ArgError(
            f"the MuJoCo plant needs the Python package `{e.name}` (pinned in codegen/requirements.txt; "
            "`cargo xtask venv` installs it into .venv, whose python `smpc` uses, or set $SMPC_PYTHON)"
        ) from None

    from . import robots, serve, wire

    models = {m["name"]: m for m in smooth_mpc.models()}
    if a.model not in models:
        raise ArgError(f"unknown model `{a.model}` (models with a MuJoCo plant: {', '.join(robots.BUILDERS)})")
    info = models[a.model]
    _check("--loss", a.loss, 0.0, 1.0, "a probability in [0, 1)", hi_open=True)
    _check("--force", a.force, 0.0, 1e6, "a force bound in [0, 1e6] N")
    _check("--gain-error", a.gain_error, 0.0, 1.0, "a fraction in [0, 1)", hi_open=True)
    _check("--noise", a.noise, 0.0, 1e3, "a bound in [0, 1e3]")
    _check("--servo-tau", a.servo_tau, 0.0, 10.0, "a time constant in (0, 10] s", lo_open=True)
    _check("--idle", a.idle, 0.0, MAX_WAIT_S, f"a positive number of seconds up to {MAX_WAIT_S}", lo_open=True)
    watchdog_ms = a.watchdog_ms if a.watchdog_ms is not None else 2e3 * info["sample_period"]
    _check("--watchdog-ms", watchdog_ms, 0.0, 1e3 * MAX_WAIT_S, "a positive number of milliseconds", lo_open=True)
    if a.task is None or a.task in ("reach", "track"):
        x0 = np.array(info["initial_state"])
    elif a.task in info["tasks"]:
        x0 = smooth_mpc.Plant(a.model, task=a.task).state
    else:
        known = ", ".join(["reach", "track", *info["tasks"]])
        raise ArgError(f"--task {a.task}: model `{a.model}` has no such task (there are: {known})")
    try:
        key = wire.read_key(a.key_file) if a.key_file else None
    except wire.WireError as e:
        raise ArgError(str(e)) from None
    try:
        robot = robots.build(info, x0, a.servo_tau)
    except robots.RobotError as e:
        raise ArgError(str(e)) from None
    addr = _address(a.listen)
    sock = socket.socket(socket.AF_INET6 if ":" in addr[0] else socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(addr)
    except OSError as e:
        raise ArgError(f"--listen {a.listen}: cannot bind ({e.strerror})") from None
    host, port = sock.getsockname()[:2]
    print(f"listening on {host}:{port}", flush=True)
    if key is None:
        print("warning: the link is unauthenticated (no --key-file)", file=sys.stderr)
    settings = serve.Settings(
        info=info,
        x0=x0,
        disturbance=serve.Disturbance(a.force, a.gain_error, a.noise, a.seed),
        loss=a.loss,
        idle=a.idle,
        watchdog=watchdog_ms * 1e-3,
        key=key,
    )
    stats = serve.serve(sock, robot, settings)
    if stats.watchdog_trips:
        print(
            f"warning: plant-sim: the watchdog fired {stats.watchdog_trips} time(s) (longest silence "
            f"{1e3 * stats.watchdog_latency_s:.1f} ms, limit {watchdog_ms} ms): the safe input "
            f"{info['safe_input']} was held",
            file=sys.stderr,
        )
    print(
        f"plant-sim (mujoco): {stats.received} datagrams received, {stats.dropped} dropped (loss injection), "
        f"{stats.malformed} malformed, {stats.foreign} foreign, {stats.stale} stale, {stats.ahead} ahead, "
        f"{stats.non_finite} non-finite inputs, {stats.clamped} clamped, {stats.samples} samples simulated, "
        f"{stats.watchdog_trips} watchdog trips, {stats.safe_samples} safe samples; "
        + (
            f"servo tracking: joint error per sample max {stats.joint_step_error_max:.3e} rad "
            f"(rms {stats.joint_step_error_rms:.3e}), endpoint {stats.endpoint_step_error_max:.3e}"
            if robot.servo
            else "torque motors"
        ),
        flush=True,
    )
    print(f"plant-sim stats: {serve.stats_json(stats)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
