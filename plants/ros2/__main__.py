"""`python -m plants.ros2 --model M [--task T] [...]`: a plant on ROS 2's topics, written
against Eclipse Cyclone DDS (not the Rust stack of `smpc ros2`), that closes the loop with
`smpc ros2`. It integrates the model (`smooth_mpc.Plant`) on the wall clock: at each sample
it publishes the state (`rt/<node>/state`, or `rt/joint_states` with `--joints`), waits for
the node's command (`rt/<node>/command`), applies it over the sample, and so on. It can
publish a goal mid-run (`--goal-at T:NAME=V,...` on `rt/<node>/goal`) and go silent
(`--silent-after S`: it stops publishing states and records the commands that still come).
Writes a JSON report (`--out`): the states, the inputs, each round trip state → command, the
silence's commands and the diagnostics seen. Bad arguments: ``error: ...`` and exit 2."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from cyclonedds.core import Policy, Qos, ReadCondition, SampleState, ViewState, InstanceState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from . import msgs

# ROS 2's default QoS: reliable, volatile, keep-last 10; CDR (XCDR1) as ROS 2 uses.
QOS = Qos(
    Policy.Reliability.Reliable(duration(seconds=1)),
    Policy.Durability.Volatile,
    Policy.History.KeepLast(10),
    Policy.DataRepresentation(use_cdrv0_representation=True),
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m plants.ros2", description=__doc__)
    p.add_argument("--model", required=True)
    p.add_argument("--task")
    p.add_argument("--duration", type=float, required=True, help="run length [s of model time]")
    p.add_argument("--node", default="/smpc", help="the node's full name (`/smpc`, `/ns/smpc`)")
    p.add_argument("--domain-id", type=int, default=0)
    p.add_argument("--joints", help="publish `joint_states` with these state names as joints (comma-separated)")
    p.add_argument("--velocities", default="",
                   help="state names published as the joints' velocities, in --joints order (comma-separated)")
    p.add_argument("--goal-at", action="append", default=[],
                   help="T:NAME=V,... publish this goal on ~/goal before the sample of run time T (repeatable)")
    p.add_argument("--target-at", action="append", default=[],
                   help="T:X,Y[,Z] publish this endpoint target on ~/target before the sample of run time T (repeatable)")
    p.add_argument("--param-at", action="append", default=[],
                   help="T:NAME=V,... publish these parameter values on ~/parameters at run time T (repeatable)")
    p.add_argument("--inject", action="append", default=[],
                   help="K:KIND publish a bad state message at sample K instead of the state: "
                        "short (one value too few), nan, missing (a joint left out), stale (a stamp 10 s old)")
    p.add_argument("--silent-after", type=float, help="stop publishing states at this run time [s]")
    p.add_argument("--listen", type=float, default=1.0, help="after going silent, record commands this long [s]")
    p.add_argument("--time-scale", type=float, default=1.0)
    p.add_argument("--out", required=True, help="the JSON report")
    return p


def _wait_matched(what, count, timeout=30.0):
    end = time.monotonic() + timeout
    while not count():
        if time.monotonic() > end:
            raise SystemExit(f"error: no peer matched {what} within {timeout} s")
        time.sleep(0.01)


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    import smooth_mpc

    plant = smooth_mpc.Plant(a.model, task=a.task)
    dt = plant.sample_period
    period = dt / a.time_scale
    samples = int(round(a.duration / dt))
    info = {m["name"]: m for m in smooth_mpc.models()}[a.model]
    states = info["state_names"]
    joints = a.joints.split(",") if a.joints else None
    velocities = [v for v in a.velocities.split(",") if v]

    dp = DomainParticipant(a.domain_id)
    node = a.node.rstrip("/")
    ns = node.rsplit("/", 1)[0]
    if joints:
        state_topic = Topic(dp, f"rt{ns}/joint_states", msgs.JointState)
    else:
        state_topic = Topic(dp, f"rt{node}/state", msgs.Float64MultiArray)
    state_w = DataWriter(dp, state_topic, qos=QOS)
    command_r = DataReader(dp, Topic(dp, f"rt{node}/command", msgs.Float64MultiArray), qos=QOS)
    goal_w = DataWriter(dp, Topic(dp, f"rt{node}/goal", msgs.JointState), qos=QOS)
    target_w = DataWriter(dp, Topic(dp, f"rt{node}/target", msgs.PointStamped), qos=QOS)
    param_w = DataWriter(dp, Topic(dp, f"rt{node}/parameters", msgs.JointState), qos=QOS)
    diag_r = DataReader(dp, Topic(dp, f"rt{ns}/diagnostics", msgs.DiagnosticArray), qos=QOS)
    plan_r = DataReader(dp, Topic(dp, f"rt{node}/plan", msgs.Path), qos=QOS)
    set_r = DataReader(dp, Topic(dp, f"rt{node}/predicted_set", msgs.Marker), qos=QOS)
    ws = WaitSet(dp)
    ws.attach(ReadCondition(command_r, SampleState.NotRead | ViewState.Any | InstanceState.Any))
    _wait_matched("the state topic", lambda: state_w.get_matched_subscriptions())
    _wait_matched("the command topic", lambda: command_r.get_matched_publications())
    if a.goal_at:
        _wait_matched("the goal topic", lambda: goal_w.get_matched_subscriptions())
    if a.target_at:
        _wait_matched("the target topic", lambda: target_w.get_matched_subscriptions())
    if a.param_at:
        _wait_matched("the parameters topic", lambda: param_w.get_matched_subscriptions())

    goals = []
    for g in a.goal_at:
        t_goal, spec = g.split(":", 1)
        pairs = [kv.split("=") for kv in spec.split(",")]
        goals.append((float(t_goal), [p[0] for p in pairs], [float(p[1]) for p in pairs]))
    for g in a.target_at:
        t_goal, spec = g.split(":", 1)
        goals.append((float(t_goal), "target", [float(v) for v in spec.split(",")]))
    for g in a.param_at:
        t_goal, spec = g.split(":", 1)
        pairs = [kv.split("=") for kv in spec.split(",")]
        goals.append((float(t_goal), "parameters", ([p[0] for p in pairs], [float(p[1]) for p in pairs])))
    goals.sort(key=lambda g: g[0])
    inject = {int(k): kind for k, kind in (i.split(":", 1) for i in a.inject)}

    def publish(x, bad=None):
        x = [float(v) for v in x]
        if bad == "nan":
            x[0] = math.nan
        if joints:
            names = list(joints) + ["unused_finger"]
            pos = [x[states.index(j)] for j in joints] + [0.0]
            vel = [x[states.index(v)] for v in velocities]
            vel = vel + [0.0] if vel else []
            if bad == "missing":
                names, pos, vel = names[1:], pos[1:], vel[1:]
            stamp = msgs.Time.now()
            if bad == "stale":
                stamp = msgs.Time(stamp.sec - 10, stamp.nanosec)
            state_w.write(msgs.JointState(header=msgs.Header(stamp=stamp), name=names, position=pos, velocity=vel))
        else:
            state_w.write(msgs.Float64MultiArray(data=x[:-1] if bad == "short" else x))

    diagnostics = []
    tools = {"plans": 0, "plan": None, "sets": 0, "set": None}

    def diagnose():
        for p in plan_r.take(N=64):
            if isinstance(p, msgs.Path):
                tools["plans"] += 1
                tools["plan"] = [[q.pose.position.x, q.pose.position.y, q.pose.position.z] for q in p.poses]
        for m in set_r.take(N=64):
            if isinstance(m, msgs.Marker):
                tools["sets"] += 1
                tools["set"] = {"type": int(m.type), "centre": [m.pose.position.x, m.pose.position.y, m.pose.position.z],
                                "diameter": m.scale.x, "frame": m.header.frame_id, "ns": m.ns}
        for d in diag_r.take(N=64):
            if not isinstance(d, msgs.DiagnosticArray):
                continue  # (a dispose or unregister: no data)
            for s in d.status:
                diagnostics.append({"level": int(s.level), "message": s.message,
                                    "values": {kv.key: kv.value for kv in s.values}})

    def command(timeout):
        end = time.monotonic() + timeout
        while True:
            got = [c for c in command_r.take(N=16) if isinstance(c, msgs.Float64MultiArray)]
            if got:
                return got[-1].data, len(got)
            left = end - time.monotonic()
            if left <= 0:
                return None, 0
            ws.wait(duration(seconds=min(left, 0.05)))

    xs, us, rtt, extra = [], [], [], 0
    x = plant.state
    t0 = time.monotonic()
    silent_at = None
    for k in range(samples):
        t = k * dt
        if a.silent_after is not None and t >= a.silent_after:
            silent_at = time.monotonic()
            break
        while goals and t >= goals[0][0] - 1e-9:
            _, what, values = goals.pop(0)
            if what == "target":
                p = (values + [0.0, 0.0])[:3]
                target_w.write(msgs.PointStamped(header=msgs.Header(stamp=msgs.Time.now()),
                                                 point=msgs.Point(*p)))
            elif what == "parameters":
                param_w.write(msgs.JointState(name=values[0], position=values[1]))
            else:
                goal_w.write(msgs.JointState(name=what, position=values))
        while time.monotonic() < t0 + k * period:
            time.sleep(max(0.0, min(1e-3, t0 + k * period - time.monotonic())))
        xs.append([float(v) for v in x])
        sent = time.monotonic()
        publish(x, inject.get(k))
        u, n = command(max(1.0, 10 * period))
        if u is None:
            print(f"error: no command for sample {k} within {max(1.0, 10 * period)} s", file=sys.stderr)
            break
        rtt.append(time.monotonic() - sent)
        # (After the round trip: decoding the tools' messages is not part of it.)
        diagnose()
        extra += n - 1
        us.append(list(u))
        x = plant.step(u)
    else:
        xs.append([float(v) for v in x])
        # The final state: the node records it (and answers no more).
        publish(x)
    silence = []
    if silent_at is not None:
        end = silent_at + a.listen
        while time.monotonic() < end:
            u, _ = command(end - time.monotonic())
            if u is not None:
                silence.append([time.monotonic() - silent_at, list(u)])
    time.sleep(0.2)
    diagnose()
    rtt_sorted = sorted(rtt)
    report = {
        "states": xs,
        "inputs": us,
        "rtt_s": rtt,
        "rtt_median_s": rtt_sorted[len(rtt) // 2] if rtt else math.nan,
        "rtt_p99_s": rtt_sorted[min(len(rtt) - 1, int(0.99 * len(rtt)))] if rtt else math.nan,
        "extra_commands": extra,
        "silence": silence,
        "diagnostics": diagnostics,
        "tools": tools,
    }
    with open(a.out, "w") as f:
        json.dump(report, f)
    print(f"plant: {len(us)} samples, round trip median {1e3 * report['rtt_median_s']:.3f} ms "
          f"p99 {1e3 * report['rtt_p99_s']:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
