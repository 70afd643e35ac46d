"""The plant's side of the UDP link, with MuJoCo as the robot: the protocol of
`runtime/src/udp.rs` (sessions bound to the HELLO's address and id, the seq window, inputs
clamped to the box, non-finite inputs refused with ERROR, the watchdog falling back to the
model's safe input) and the plant's own disturbances."""

from __future__ import annotations

import dataclasses
import json
import math
import socket
import time
from dataclasses import dataclass
from typing import Optional, Tuple

import mujoco
import numpy as np

from . import wire
from .robots import Robot


@dataclass
class Disturbance:
    """What the plant adds that the controller's model does not know."""

    # Bound of the force on the end link [N], uniform in the ball, redrawn each sample.
    force: float = 0.0
    # Each servo's gain is (1 + g) times its design, g uniform in [-gain_error, gain_error]
    # (drawn once per session).
    gain_error: float = 0.0
    # Each measured state component gets uniform noise in [-noise, noise].
    noise: float = 0.0
    seed: int = 0


@dataclass
class Settings:
    """How the plant serves."""

    info: dict
    x0: np.ndarray
    disturbance: Disturbance
    loss: float = 0.0
    idle: float = 30.0
    watchdog: float = 0.2
    key: Optional[bytes] = None


@dataclass
class Stats:
    """Counters, with the keys of `smpc plant-sim`'s stats line, and the model mismatch
    measured at the joints."""

    received: int = 0
    dropped: int = 0
    dropped_in_session: int = 0
    malformed: int = 0
    foreign: int = 0
    stale: int = 0
    ahead: int = 0
    non_finite: int = 0
    clamped: int = 0
    sessions: int = 0
    samples: int = 0
    watchdog_trips: int = 0
    watchdog_latency_s: float = 0.0
    safe_samples: int = 0
    # The velocity servos against the controller's model (q_{k+1} = q_k + u delta): the
    # largest and the RMS joint-angle error per sample [rad], and the endpoint's [m]
    # (0 for torque motors, which have no servo).
    joint_step_error_max: float = 0.0
    joint_step_error_rms: float = 0.0
    endpoint_step_error_max: float = 0.0
    servo_gains: Tuple[float, ...] = ()
    gain_factors: Tuple[float, ...] = ()
    _sq: float = 0.0
    _n: int = 0


class _Sim:
    """One session's MuJoCo state, stepped a sample at a time."""

    def __init__(self, robot: Robot, s: Settings, stats: Stats):
        self.robot, self.s, self.stats = robot, s, stats
        self.rng = np.random.default_rng(s.disturbance.seed)
        nu = robot.model.nu
        g = s.disturbance.gain_error
        self.factors = 1.0 + (self.rng.uniform(-g, g, nu) if g > 0 else np.zeros(nu))
        stats.gain_factors = tuple(float(f) for f in self.factors)
        for i in range(nu):
            kv = robot.servo_gains[i] * self.factors[i]
            robot.model.actuator_gainprm[i, 0] = kv
            if robot.servo:
                robot.model.actuator_biasprm[i, 2] = -kv
        self.data = robot.reset(s.x0)
        # Scratch for the endpoint exact tracking would reach (kinematics only).
        self.scratch = mujoco.MjData(robot.model)
        self.steps = max(1, round(s.info["sample_period"] / robot.model.opt.timestep))
        self.measured = self._measure()

    def _measure(self) -> np.ndarray:
        x = self.robot.state_of(self.data)
        if self.s.disturbance.noise > 0:
            x = x + self.rng.uniform(-self.s.disturbance.noise, self.s.disturbance.noise, x.size)
        return x

    def step(self, u: np.ndarray) -> Optional[str]:
        """Applies `u` over one sample; None, or why the simulation failed."""
        r, d = self.robot, self.data
        before = r.state_of(d)
        d.ctrl[:] = r.command_of(u)
        if self.s.disturbance.force > 0:
            f = self.rng.normal(size=3)
            f *= self.s.disturbance.force * self.rng.uniform() ** (1 / 3) / np.linalg.norm(f)
            d.xfrc_applied[r.end_body, :3] = f
        mujoco.mj_step(r.model, d, nstep=self.steps)
        after = r.state_of(d)
        if not np.all(np.isfinite(after)):
            return f"MuJoCo's state is not finite after sample {self.stats.samples}"
        self.measured = self._measure()
        if r.angles is None:
            return None  # torque motors: no servo to lag
        delta = self.s.info["sample_period"]
        ang = r.angles
        err = np.abs((after[ang] - before[ang]) - u * delta).max()
        st = self.stats
        st.joint_step_error_max = max(st.joint_step_error_max, float(err))
        st._sq += float(err) ** 2
        st._n += 1
        st.joint_step_error_rms = math.sqrt(st._sq / st._n)
        predicted = _endpoint_prediction(r, self.scratch, before, u, delta)
        if predicted is not None:
            e = np.abs(after[r.endpoint] - predicted).max()
            st.endpoint_step_error_max = max(st.endpoint_step_error_max, float(e))
        return None


def _endpoint_prediction(r: Robot, d: mujoco.MjData, x: np.ndarray, u: np.ndarray, delta: float):
    """The endpoint where exact velocity tracking would put it after one sample (the
    joints moved by u delta, the endpoint from MuJoCo's kinematics there, in `d`)."""
    if r.endpoint is None:
        return None
    moved = x.copy()
    moved[r.angles] = x[r.angles] + u * delta
    d.qpos[r.qpos_adr] = r.joints_of_state(moved)
    mujoco.mj_kinematics(r.model, d)
    return r.state_of(d)[r.endpoint]


def serve(sock: socket.socket, robot: Robot, s: Settings) -> Stats:
    """Plays the robot over `sock` until the session's BYE or `idle` without a packet."""
    info = s.info
    nx, nu = info["nx"], info["nu"]
    umin, umax = np.array(info["input_min"]), np.array(info["input_max"])
    safe = np.array(info["safe_input"], dtype=float)
    stats = Stats(servo_gains=tuple(float(g) for g in robot.servo_gains))
    loss_rng = np.random.default_rng(s.disturbance.seed ^ 0x5EED)
    sim = _Sim(robot, s, stats)
    session: Optional[Tuple[tuple, int]] = None
    k, last_u, tripped = 0, safe.copy(), False
    last_valid: Optional[float] = None
    last_packet = time.monotonic()
    sock.settimeout(min(max(s.watchdog / 10, 5e-4), 0.05, s.idle))
    while True:
        now = time.monotonic()
        if last_valid is not None and session is not None and not tripped and now - last_valid > s.watchdog:
            tripped, last_u = True, safe.copy()
            stats.watchdog_trips += 1
            stats.watchdog_latency_s = max(stats.watchdog_latency_s, now - last_valid)
        if now - last_packet > s.idle:
            return stats
        try:
            data, src = sock.recvfrom(wire.MAX_PACKET + 1)
        except (socket.timeout, BlockingIOError, ConnectionResetError):
            continue
        last_packet = time.monotonic()
        stats.received += 1
        if s.loss > 0 and loss_rng.uniform() < s.loss:
            stats.dropped += 1
            stats.dropped_in_session += int(len(data) > 5 and data[5] == wire.INPUT and session is not None)
            continue
        try:
            p = wire.decode(data, s.key)
        except wire.WireError:
            stats.malformed += 1
            continue
        ours = session == (src, p.session)
        if p.kind == wire.HELLO and session is None:
            if len(p.values) != wire.MAX_VALUES:
                stats.malformed += 1  # unpadded: the answer would outgrow the request
                continue
            if p.values[0] != nx or p.values[1] != nu:
                reply = _error(p.session, f"model `{info['name']}` has nx = {nx}, nu = {nu}; "
                               f"HELLO asked for nx = {p.values[0]}, nu = {p.values[1]}")
            else:
                sim = _Sim(robot, s, stats)
                k, last_u, tripped, last_valid = 0, safe.copy(), False, None
                session = (src, p.session)
                stats.sessions += 1
                reply = wire.Packet(wire.STATE, p.session, 0, list(sim.measured))
        elif p.kind == wire.HELLO and ours and k == 0:
            reply = wire.Packet(wire.STATE, p.session, 0, list(sim.measured))
        elif not ours:
            stats.foreign += 1
            continue
        elif p.kind == wire.INPUT:
            j = p.seq
            vals = np.array(p.values)
            if len(p.values) != nu:
                reply = _error(p.session, f"INPUT with {len(p.values)} values, expected {nu}")
            elif not np.all(np.isfinite(vals)):
                i = int(np.flatnonzero(~np.isfinite(vals))[0])
                stats.non_finite += 1
                reply = _error(p.session, f"INPUT seq {j}: value {i} ({info['input_names'][i]}) "
                               f"is {_fmt(vals[i])}: refused, not applied")
            elif j < k:
                stats.stale += 1
                continue
            elif j > k + wire.SEQ_WINDOW:
                stats.ahead += 1
                continue
            else:
                u = np.clip(vals, umin, umax)
                stats.clamped += int(np.any(u != vals))
                held_safe = tripped
                last_valid, tripped = time.monotonic(), False
                failed = None
                while k <= j:
                    failed = sim.step(u if k == j else last_u)
                    if failed:
                        break
                    stats.safe_samples += int(k < j and held_safe)
                    k += 1
                    stats.samples += 1
                last_u = u
                reply = _error(p.session, failed) if failed else wire.Packet(
                    wire.STATE, p.session, k, list(sim.measured))
        elif p.kind == wire.BYE:
            return stats
        else:
            stats.malformed += 1
            continue
        if s.loss > 0 and loss_rng.uniform() < s.loss:
            stats.dropped += 1
            stats.dropped_in_session += int(reply.kind == wire.STATE and reply.seq > 0)
            continue
        try:
            sock.sendto(wire.encode(reply, s.key), src)
        except ConnectionRefusedError:
            pass


def _fmt(v: float) -> str:
    return "NaN" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def _error(session: int, message: str) -> wire.Packet:
    text = message.encode("utf-8")[: 8 * wire.MAX_VALUES]
    return wire.Packet(wire.ERROR, session, 0, text=text.decode("utf-8", "ignore").encode("utf-8"))


def stats_json(stats: Stats) -> str:
    """The stats as one JSON object (private fields left out)."""
    d = {k: v for k, v in dataclasses.asdict(stats).items() if not k.startswith("_")}
    return json.dumps(d)
