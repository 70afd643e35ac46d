"""The MuJoCo plant (plants/mujoco/): the same kinematics as the models, the UDP protocol's
obligations at the robot (sessions, clamping, refusal, watchdog, keys), and `smpc run
--plant mujoco` on the three arms with the issue's figures."""

import importlib.util
import json
import math
import os
import pathlib
import socket
import subprocess
import sys
import time
import types

import casadi as ca
import mujoco
import numpy as np
import pytest

import smooth_mpc
from conftest import ROOT, cli_error

sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "codegen" / "python"))

from plants.mujoco import robots, wire  # noqa: E402
import smpc_urdf  # noqa: E402

ARMS = ["three_link_planar", "ur5_urdf", "panda"]


def info(model):
    return next(m for m in smooth_mpc.models() if m["name"] == model)


def model_script(model):
    spec = importlib.util.spec_from_file_location(f"model_{model}", ROOT / "models" / model / "model.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def model_endpoint(model):
    """The model's own endpoint (its model.py, as the codegen evaluates it) as a function."""
    m = info(model)
    mod = model_script(model)
    x = ca.SX.sym("x", m["nx"])
    p = types.SimpleNamespace(**m["parameters"])
    e = mod.endpoint(x, p)
    e = ca.vertcat(*e) if isinstance(e, (list, tuple)) else e
    return ca.Function("endpoint", [x], [e])


def test_the_plant_loads_the_models_urdf():
    for name, r in robots.URDF_ROBOTS.items():
        assert os.path.samefile(smpc_urdf.package_file(r.package, r.path), model_script(name).ROBOT.urdf), name


@pytest.mark.parametrize("model", ARMS)
def test_mujoco_kinematics_are_the_models(model):
    """MuJoCo's endpoint (from the URDF, or the MJCF of the parameters) against the model's
    endpoint at 300 random joint configurations inside the state box."""
    m = info(model)
    x0 = np.array(m["initial_state"])
    robot = robots.build(m, x0, 0.01)
    fk = model_endpoint(model)
    rng = np.random.default_rng(7)
    lo, hi = np.array(m["state_min"]), np.array(m["state_max"])
    worst = 0.0
    for _ in range(300):
        x = x0.copy()
        x[robot.angles] = rng.uniform(lo[robot.angles], hi[robot.angles])
        d = robot.reset(x)
        got = robot.state_of(d)
        worst = max(worst, float(np.abs(got[robot.endpoint] - np.array(fk(x)).ravel()).max()))
        assert np.allclose(got[robot.angles], x[robot.angles], atol=1e-12, rtol=0)
    print(f"{model}: max |MuJoCo endpoint - model endpoint| = {worst:.1e} m over 300 configurations")
    assert worst <= 1e-9


def test_rigid_body_dynamics_match_mujoco():
    """smpc_urdf's M(q) q'' + h = tau (adam) against MuJoCo's forward dynamics of the same
    URDF (UR5, all six joints, no damping or armature), at 50 random states and torques."""
    ur5 = smpc_urdf.Robot.from_package("example-robot-data", "ur_description/urdf/ur5_robot.urdf")
    n = len(ur5.joint_names)
    q, dq, tau = ca.SX.sym("q", n), ca.SX.sym("dq", n), ca.SX.sym("tau", n)
    f = ca.Function("f", [q, dq, tau], [ur5.rigid_body_dynamics(q, dq, tau)])
    spec = mujoco.MjSpec.from_string(robots.urdf_text("example-robot-data", "ur_description/urdf/ur5_robot.urdf"))
    for j in spec.joints:
        for attr in ("damping", "armature", "frictionloss"):
            setattr(j, attr, np.zeros_like(np.asarray(getattr(j, attr), dtype=float)))
        j.limited = 0
    spec.option.gravity = [0.0, 0.0, -9.80665]  # adam's standard gravity (MuJoCo's default is 9.81)
    for g in spec.geoms:
        g.contype = g.conaffinity = 0
    model = spec.compile()
    data = mujoco.MjData(model)
    names = [model.joint(i).name for i in range(model.njnt)]
    order = [names.index(j) for j in ur5.joint_names]
    rng = np.random.default_rng(3)
    worst, scale = 0.0, 0.0
    for _ in range(50):
        qv, dqv, tv = rng.uniform(-math.pi, math.pi, n), rng.uniform(-1, 1, n), rng.uniform(-20, 20, n)
        data.qpos[order], data.qvel[order], data.qfrc_applied[order] = qv, dqv, tv
        mujoco.mj_forward(model, data)
        ours = np.array(f(qv, dqv, tv)).ravel()[n:]
        worst = max(worst, float(np.abs(ours - data.qacc[order]).max()))
        scale = max(scale, float(np.abs(data.qacc).max()))
    print(f"UR5 rigid-body dynamics: max |q''(adam) - q''(MuJoCo)| = {worst:.1e} (|q''| up to {scale:.0f})")
    assert worst <= 1e-9 * max(scale, 1.0)


def test_velocity_dynamics_move_the_endpoint_as_mujoco():
    """smpc_urdf's velocity_dynamics x' = (J(q) u, u) for the Panda's tool centre point
    against MuJoCo's Jacobian of the same body (mj_jacBody) at 100 random configurations."""
    panda = model_script("panda")
    q = ca.SX.sym("q", 7)
    u = ca.SX.sym("u", 7)
    joints = panda.ROBOT.joints(dict(zip(panda.ARM, [q[i] for i in range(7)])),
                                locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0})
    f = ca.Function("f", [q, u], [panda.ROBOT.velocity_dynamics("panda_hand_tcp", joints, [q[i] for i in range(7)], u)])
    m = info("panda")
    robot = robots.build(m, np.array(m["initial_state"]), 0.01)
    body = robot.model.body("panda_hand_tcp").id
    rng = np.random.default_rng(5)
    lo, hi = np.array(m["state_min"])[3:], np.array(m["state_max"])[3:]
    worst = 0.0
    for _ in range(100):
        qv, uv = rng.uniform(lo, hi), rng.uniform(-0.3, 0.3, 7)
        x = np.array(m["initial_state"])
        x[3:] = qv
        d = robot.reset(x)
        jacp = np.zeros((3, robot.model.nv))
        mujoco.mj_jacBody(robot.model, d, jacp, None, body)
        ours = np.array(f(qv, uv)).ravel()
        worst = max(worst, float(np.abs(ours[:3] - jacp[:, robot.dof_adr] @ uv).max()))
        assert np.array_equal(ours[3:], uv)
    print(f"panda: max |J u (smpc_urdf) - J u (MuJoCo)| = {worst:.1e} m/s")
    assert worst <= 1e-12


def test_the_torque_arms_dynamics_are_mujocos():
    """torque_arm's hand-written M(q) q'' + C q' + g = tau (its model.py) against MuJoCo's
    forward dynamics of the MJCF the plant writes from its parameters, at 200 random
    states and torques inside the box."""
    m = info("torque_arm")
    robot = robots.build(m, np.array(m["initial_state"]), 0.01)
    mod = model_script("torque_arm")
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    f = ca.Function("f", [x, u], [ca.vertcat(*mod.dynamics(x, u, types.SimpleNamespace(**m["parameters"])))])
    rng = np.random.default_rng(11)
    lo, hi = np.array(m["state_min"]), np.array(m["state_max"])
    worst, scale = 0.0, 0.0
    for _ in range(200):
        xv = rng.uniform(lo, hi)
        uv = rng.uniform(m["input_min"], m["input_max"])
        d = robot.reset(xv)
        d.ctrl[:] = uv
        mujoco.mj_forward(robot.model, d)
        ours = np.array(f(xv, uv)).ravel()[2:]
        worst = max(worst, float(np.abs(ours - d.qacc[robot.dof_adr]).max()))
        scale = max(scale, float(np.abs(ours).max()))
    print(f"torque_arm: max |q''(model.py) - q''(MuJoCo)| = {worst:.1e} (|q''| up to {scale:.0f})")
    assert worst <= 1e-9 * scale


# ---------------------------------------------------------------------------------------
# The protocol at the robot


class PlantProcess:
    """`python -m plants.mujoco` on a free port, with a raw UDP client."""

    def __init__(self, model, *args, key=None):
        env = dict(os.environ, PYTHONPATH=f"{ROOT}:{os.environ.get('PYTHONPATH', '')}")
        self.p = subprocess.Popen(
            [sys.executable, "-m", "plants.mujoco", "--model", model, "--listen", "127.0.0.1:0",
             "--idle", "5", *map(str, args)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        line = self.p.stdout.readline()
        assert line.startswith("listening on "), (line, self.p.stderr.read())
        host, port = line.split()[-1].rsplit(":", 1)
        self.addr = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(1.0)
        self.key = key
        self.session = 0x1234_5678_9ABC_DEF0

    def send(self, kind, seq, values=(), key="same", session=None, sock=None):
        k = self.key if key == "same" else key
        pkt = wire.Packet(kind, self.session if session is None else session, seq, list(values))
        (sock or self.sock).sendto(wire.encode(pkt, k), self.addr)

    def recv(self, sock=None):
        try:
            data, _ = (sock or self.sock).recvfrom(wire.MAX_PACKET)
        except socket.timeout:
            return None
        return wire.decode(data, self.key)

    def hello(self, nx, nu):
        self.send(wire.HELLO, 0, [nx, nu] + [0.0] * (wire.MAX_VALUES - 2))
        return self.recv()

    def bye(self):
        self.send(wire.BYE, 0)
        out, err = self.p.communicate(timeout=20)
        stats = next(line for line in out.splitlines() if line.startswith("plant-sim stats: "))
        return json.loads(stats[len("plant-sim stats: "):]), err


def test_the_plant_keeps_the_protocol():
    m = info("three_link_planar")
    delta = m["sample_period"]
    plant = PlantProcess("three_link_planar", "--watchdog-ms", 150)
    # Wrong dims: ERROR, and no session.
    r = plant.hello(4, 3)
    assert r.kind == wire.ERROR and b"nx = 5, nu = 3" in r.text
    r = plant.hello(5, 3)
    assert r.kind == wire.STATE and r.seq == 0
    x0 = np.array(r.values)
    assert np.allclose(x0, m["initial_state"], atol=1e-12)
    # Another session id (and another socket) is ignored.
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.settimeout(0.3)
    plant.send(wire.INPUT, 0, [0.1, 0.1, 0.1], session=99, sock=other)
    assert plant.recv(other) is None
    # A non-finite input is refused with an ERROR that names it, and not applied.
    plant.send(wire.INPUT, 0, [0.0, float("nan"), 0.0])
    r = plant.recv()
    assert r.kind == wire.ERROR and b"value 1 (omega2) is NaN: refused" in r.text
    # An input outside the box is clamped: the angles move by at most u_max delta.
    plant.send(wire.INPUT, 0, [10.0, 0.0, 0.0])
    r = plant.recv()
    assert r.kind == wire.STATE and r.seq == 1
    moved = np.array(r.values)[2] - x0[2]
    assert abs(moved - m["input_max"][0] * delta) <= 0.1 * m["input_max"][0] * delta, moved
    # A replay is dropped.
    plant.send(wire.INPUT, 0, [0.0, 0.0, 0.0])
    assert plant.recv() is None
    # Silence past the watchdog: the samples of the gap are held at the safe input (zero
    # velocity), not at the last command.
    time.sleep(0.4)
    plant.send(wire.INPUT, 4, [0.0, 0.0, 0.0])
    r = plant.recv()
    assert r.kind == wire.STATE and r.seq == 5
    drift = np.array(r.values)[2] - x0[2] - moved
    assert abs(drift) <= 0.2 * m["input_max"][0] * delta, drift
    stats, err = plant.bye()
    assert stats["non_finite"] == 1 and stats["clamped"] == 1 and stats["stale"] == 1
    assert stats["foreign"] == 1 and stats["watchdog_trips"] == 1 and stats["safe_samples"] == 3
    assert stats["samples"] == 5 and stats["sessions"] == 1
    assert "unauthenticated" in err


def test_a_keyed_plant_drops_what_the_key_did_not_make(tmp_path):
    keyfile = tmp_path / "link.key"
    keyfile.write_bytes(os.urandom(16).hex().encode())
    key = wire.read_key(str(keyfile))
    plant = PlantProcess("ur5_urdf", "--key-file", keyfile, key=key)
    # Untagged and forged HELLOs: dropped, never answered.
    plant.send(wire.HELLO, 0, [6, 3] + [0.0] * 62, key=None)
    assert plant.recv() is None
    plant.send(wire.HELLO, 0, [6, 3] + [0.0] * 62, key=b"another key of 16+ bytes")
    assert plant.recv() is None
    r = plant.hello(6, 3)
    assert r.kind == wire.STATE
    stats, _ = plant.bye()
    assert stats["malformed"] == 2 and stats["sessions"] == 1


def test_bad_plant_arguments_are_errors(smpc, tmp_path):
    p = smpc("plant-sim", "--engine", "mujoco", "--model", "cart_pole", "--listen", "127.0.0.1:0", check=False)
    assert "model `cart_pole` has no MuJoCo plant (there are: three_link_planar, torque_arm, ur5_urdf, panda)" in p.stderr
    assert p.returncode == 2
    p = smpc("run", "--model", "three_link_planar", "--force", "1", "--out", tmp_path, check=False)
    assert cli_error(p) == "--force is a MuJoCo plant's: give --plant mujoco"
    p = smpc("run", "--model", "three_link_planar", "--plant", "mujoco", "--disturbance", "uniform",
             "--out", tmp_path, check=False)
    assert cli_error(p).startswith("--disturbance and --eta disturb the simulator")
    p = smpc("run", "--model", "three_link_planar", "--plant", "mujoco", "--gain-error", "1.5",
             "--out", tmp_path, check=False)
    assert p.returncode == 2 and "--gain-error 1.5 must be a fraction in [0, 1)" in p.stderr
    p = smpc("plant-sim", "--model", "three_link_planar", "--listen", "127.0.0.1:0", "--sensor-noise", "0.1",
             check=False)
    assert cli_error(p).startswith("--sensor-noise is a MuJoCo plant's")


# ---------------------------------------------------------------------------------------
# Closed loops: smpc run against MuJoCo

TASKS = {
    "three_link_planar": ["--task", "reach"],
    "ur5_urdf": ["--task", "reach", "--target=-0.35,-0.63,0.41"],
    "panda": ["--task", "reach_front"],
    "torque_arm": ["--task", "hold_tip"],
}


@pytest.mark.parametrize("model", ARMS + ["torque_arm"])
def test_smpc_run_against_mujoco(smpc, tmp_path, model):
    """The issue's figures: time scale 10, 0 deadline misses, 0 state violations, final
    error <= 0.02, J within 10 % of the simulated smooth run; the recording's counts. Also
    the torque-driven arm (torque motors, gravity acting in MuJoCo)."""
    sim, real = tmp_path / "sim", tmp_path / "mujoco"
    smpc("simulate", "--model", model, *TASKS[model], "--controller", "smooth", "--out", sim)
    # (A state may take 6 of the 10 ms period, not the default 3: the plant is Python, and
    # CI machines are shared.)
    p = smpc("run", "--model", model, *TASKS[model], "--time-scale", "10", "--plant", "mujoco",
             "--udp-timeout-ms", "6", "--out", real, "--mcap", real / "run.mcap")
    assert "unauthenticated" not in p.stderr  # the spawned plant shares a fresh key
    s = json.loads((sim / "summary.json").read_text())
    r = json.loads((real / "summary.json").read_text())
    plant = json.loads((real / "plant.json").read_text())
    rel = abs(r["total_cost"] - s["total_cost"]) / s["total_cost"]
    print(f"{model} vs MuJoCo: misses {r['deadline_misses']}, max state violation {r['max_state_violation']:.1e}, "
          f"final error {r['final_pos_err']:.2e} (simulated {s['final_pos_err']:.2e}), J {r['total_cost']:.5f} vs "
          f"{s['total_cost']:.5f} ({100 * rel:.2f} %), servo joint error per sample max "
          f"{plant['joint_step_error_max']:.2e} rad rms {plant['joint_step_error_rms']:.2e}, endpoint "
          f"{plant['endpoint_step_error_max']:.2e} m, states lost {r['realtime']['state_losses']}")
    assert r["status"] == "ok" and r["deadline_misses"] == 0
    assert r["max_state_violation"] == 0.0 and r["max_input_violation"] == 0.0
    assert r["final_pos_err"] <= 0.02
    assert rel <= 0.10
    assert r["realtime"]["state_losses"] == 0 and r["realtime"]["bad_states"] == 0
    # The plant simulated every sample, and the servos lag (a real model mismatch).
    rows = (real / "trajectory.csv").read_text().splitlines()[1:]
    assert plant["samples"] == len(rows) - 1 and plant["sessions"] == 1
    if model == "torque_arm":
        assert plant["joint_step_error_max"] == 0.0  # no servo: MuJoCo integrates the torques
    else:
        assert 0.0 < plant["joint_step_error_max"] < 0.05
    from test_mcap import check_against_csv
    check_against_csv(real / "run.mcap", real / "trajectory.csv", model, predicts=True)


def test_mujoco_disturbances_are_felt_and_survived(smpc, tmp_path):
    """The plant's own disturbances on the Panda: a force of up to 20 N on the hand, servo
    gains off by up to 30 %, sensor noise; the loop still ends near its target without
    violations or misses."""
    base, dist = tmp_path / "base", tmp_path / "dist"
    smpc("run", "--model", "panda", *TASKS["panda"], "--time-scale", "10", "--plant", "mujoco",
         "--udp-timeout-ms", "6", "--out", base)
    smpc("run", "--model", "panda", *TASKS["panda"], "--time-scale", "10", "--plant", "mujoco",
         "--udp-timeout-ms", "6", "--out", dist,
         "--force", "20", "--gain-error", "0.3", "--sensor-noise", "1e-4", "--seed", "5", "--allow-failures")
    b = json.loads((base / "plant.json").read_text())
    d = json.loads((dist / "plant.json").read_text())
    r = json.loads((dist / "summary.json").read_text())
    print(f"panda disturbed: final error {r['final_pos_err']:.2e}, J {r['total_cost']:.5f}, joint error per sample "
          f"max {d['joint_step_error_max']:.2e} (undisturbed {b['joint_step_error_max']:.2e}), gain factors "
          f"{[round(g, 3) for g in d['gain_factors']]}")
    assert d["joint_step_error_max"] > b["joint_step_error_max"]
    assert any(abs(g - 1) > 0.05 for g in d["gain_factors"]) and all(abs(g - 1) <= 0.3 for g in d["gain_factors"])
    assert r["deadline_misses"] == 0 and r["max_state_violation"] == 0.0
    # A 20 N push redrawn every sample moves the hand between two measurements (the wrist's
    # servos, tuned from its small inertia, are soft): the loop holds it within 5 cm.
    assert r["final_pos_err"] <= 0.05


@pytest.mark.parametrize("controller", ["rti", "ideal"])
def test_the_in_loop_controllers_run_against_mujoco(smpc, tmp_path, controller):
    """`smpc run --controller rti|ideal --plant mujoco` (the loop that solves between state
    and input): no misses, no violations, the UR5 at its target."""
    p = smpc("run", "--model", "ur5_urdf", *TASKS["ur5_urdf"], "--controller", controller, "--time-scale", "10",
             "--plant", "mujoco", "--udp-timeout-ms", "6", "--out", tmp_path)
    r = json.loads((tmp_path / "summary.json").read_text())
    print(f"ur5_urdf {controller} vs MuJoCo: final error {r['final_pos_err']:.2e}, J {r['total_cost']:.5f}, "
          f"latency p99 {1e6 * r['realtime']['latency_s']['p99']:.0f} us")
    assert r["status"] == "ok" and r["deadline_misses"] == 0 and r["max_state_violation"] == 0.0
    assert r["final_pos_err"] <= 0.02 and r["realtime"]["state_losses"] == 0
    rows = (tmp_path / "trajectory.csv").read_text().splitlines()[1:]
    assert json.loads((tmp_path / "plant.json").read_text())["samples"] == len(rows) - 1


def test_a_mujoco_plant_that_dies_mid_run_ends_the_run_in_safe_mode(smpc_bin, tmp_path):
    """The robot link when the peer dies: the MuJoCo plant is killed in the middle of an
    `smpc run`; the controller counts the lost states, applies the safe input past
    --max-lost, and ends the run with an error past --max-silence, its samples kept."""
    plant = PlantProcess("three_link_planar")
    run = subprocess.Popen(
        [str(smpc_bin), "run", "--model", "three_link_planar", "--time-scale", "10",
         "--plant", f"udp://{plant.addr[0]}:{plant.addr[1]}", "--udp-timeout-ms", "6",
         "--out", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(0.25)  # about 25 of the run's 60 samples of 10 ms
    plant.p.kill()
    plant.p.wait()
    out, err = run.communicate(timeout=30)
    assert run.returncode != 0, out
    s = json.loads((tmp_path / "summary.json").read_text())
    rt = s["realtime"]
    print(f"plant killed: exit {run.returncode}, status {s['status']}, state losses {rt['state_losses']}, "
          f"link safe samples {rt['link_safe_samples']}; {err.strip().splitlines()[-1]}")
    assert s["status"] == "error"
    assert rt["state_losses"] >= 10 and rt["link_safe_samples"] >= 1
    assert "error:" in err
