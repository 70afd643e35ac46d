"""The MuJoCo models of the built-in robots, and how their states and inputs map onto
MuJoCo's joints.

* URDF models (`ur5_urdf`, `panda`) load the **same URDF** as their `model.py` (located
  the same way, by :func:`smpc_urdf.package_file`; a test compares the paths). The joints
  the model locks are removed and their bodies turned to the locked angle (locked means
  rigid); every driven joint gets a velocity servo.
* `three_link_planar` is an MJCF written from the model's parameters (its link lengths):
  three hinges about z in the horizontal plane, uniform rods.
* `torque_arm` (torque-driven, gravity acting) is an MJCF written from its parameters
  (masses, lengths, g) with torque motors: MuJoCo's rigid-body dynamics in place of the
  model's hand-written M, C, g.

Velocity servos (MuJoCo's ``velocity`` actuator, force = kv (u - q')) are what the velocity
interfaces of industrial arms are: the joint follows the commanded speed with the servo's
lag. Each servo's gain is computed from the robot's inertia at its start, kv_i = M_ii(q0) /
tau, so that every joint follows its command with the time constant ``tau``
(``--servo-tau``); gravity is compensated at the bodies (``gravcomp``), as those
interfaces do. The integrator is MuJoCo's ``implicitfast`` (stiff servos stay stable). All
contacts are off: the plant is the arm's dynamics, not its collisions.
"""

from __future__ import annotations

import math
import os
import re
import sys
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence

import mujoco
import numpy as np

_CODEGEN_PY = os.path.join(os.path.dirname(__file__), "..", "..", "codegen", "python")
if _CODEGEN_PY not in sys.path:
    sys.path.insert(0, os.path.abspath(_CODEGEN_PY))

from smpc_urdf import package_file  # noqa: E402

# The MuJoCo time step [s]: 1 ms, a hundred steps per sample of the 0.1 s models.
TIMESTEP = 1e-3


class RobotError(Exception):
    """A model that this plant cannot build."""


@dataclass
class UrdfRobot:
    """How a URDF model maps onto MuJoCo's joints."""

    package: str
    path: str
    driven: List[str]
    # Locked joint -> the model parameter holding its angle (or a number).
    locked: Dict[str, object]
    # The endpoint: a body's origin, in the frame of `relative_to` (None: the world).
    endpoint_body: str
    relative_to: Optional[str]
    # Index of the endpoint's first coordinate and of the first driven angle in the state.
    endpoint_at: int
    joints_at: int


URDF_ROBOTS: Dict[str, UrdfRobot] = {
    "ur5_urdf": UrdfRobot(
        package="example-robot-data",
        path="ur_description/urdf/ur5_robot.urdf",
        driven=["shoulder_pan_joint", "elbow_joint", "wrist_2_joint"],
        locked={"shoulder_lift_joint": "q2", "wrist_1_joint": "q4", "wrist_3_joint": "q6"},
        endpoint_body="tool0",
        relative_to="base",
        endpoint_at=0,
        joints_at=3,
    ),
    "panda": UrdfRobot(
        package="example-robot-data",
        path="panda_description/urdf/panda.urdf",
        driven=[f"panda_joint{i}" for i in range(1, 8)],
        locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
        endpoint_body="panda_hand_tcp",
        relative_to=None,
        endpoint_at=0,
        joints_at=3,
    ),
}


@dataclass
class Robot:
    """A compiled MuJoCo model with the maps between it and the smpc model's vectors."""

    name: str
    model: mujoco.MjModel
    # qpos / qvel address of each driven joint, in the order of the model's inputs.
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    # Maps a state of the smpc model to the driven joints' angles, and back.
    joints_of_state: Callable[[np.ndarray], np.ndarray]
    state_of: Callable[[mujoco.MjData], np.ndarray]
    # Maps the model's input (velocities) to the servos' joint-velocity commands.
    command_of: Callable[[np.ndarray], np.ndarray]
    # The body a force disturbance pushes (the end link).
    end_body: int
    # Where the driven angles and the endpoint sit in the smpc state (velocity-driven
    # models; None for a torque-driven one, whose mismatch is not a servo's lag).
    angles: Optional[np.ndarray]
    endpoint: Optional[np.ndarray]
    # Velocity servos (True) or torque motors (False).
    servo: bool = True
    # Maps a state to the joints' rates (torque-driven models, whose state has them).
    rates_of_state: Optional[Callable[[np.ndarray], np.ndarray]] = None
    servo_gains: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def reset(self, x0: np.ndarray) -> mujoco.MjData:
        """Fresh data at the smpc state `x0` (joints, and rates where the state has them;
        the endpoint follows)."""
        data = mujoco.MjData(self.model)
        x0 = np.asarray(x0, dtype=float)
        data.qpos[self.qpos_adr] = self.joints_of_state(x0)
        if self.rates_of_state is not None:
            data.qvel[self.dof_adr] = self.rates_of_state(x0)
        mujoco.mj_forward(self.model, data)
        return data


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def _axis_angle(axis: Sequence[float], angle: float) -> np.ndarray:
    out = np.zeros(4)
    ax = np.asarray(axis, float)
    mujoco.mju_axisAngle2Quat(out, ax / np.linalg.norm(ax), angle)
    return out


def urdf_text(package: str, path: str) -> str:
    """The URDF of `package` with its `package://` mesh paths made absolute."""
    urdf = package_file(package, path)
    share = urdf[: urdf.index("/robots/")] if "/robots/" in urdf else os.path.dirname(urdf)
    with open(urdf, encoding="utf-8") as f:
        text = f.read()
    text = text.replace(f"package://{package}/", share + "/")
    # Keep the URDF's fixed links (the tool frames are bodies of their own) and drop the
    # visual meshes (nothing is rendered).
    opening = re.search(r"<robot\b[^>]*>", text)
    if opening is None:
        raise RobotError(f"{urdf}: no <robot> element")
    ext = '<mujoco><compiler fusestatic="false" discardvisual="true"/></mujoco>'
    return text[: opening.end()] + ext + text[opening.end() :]


def _finish(spec: mujoco.MjSpec, driven: Sequence[str], servo: bool = True) -> mujoco.MjModel:
    """Velocity servos with gravity compensation (or plain torque motors, gravity acting) on
    the driven joints, no contacts, the integrator."""
    spec.option.timestep = TIMESTEP
    # Stiff servos want the implicit integrator; motors the accurate one.
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST if servo else mujoco.mjtIntegrator.mjINT_RK4
    for g in spec.geoms:
        g.contype = 0
        g.conaffinity = 0
    if servo:
        for b in spec.bodies:
            if b.name != "world":
                b.gravcomp = 1.0
    for j in driven:
        act = spec.add_actuator()
        act.name = f"{'servo' if servo else 'motor'}_{j}"
        act.target = j
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        if servo:
            act.set_to_velocity(kv=1.0)
        else:
            act.set_to_motor()
        act.ctrllimited = 0
    return spec.compile()


def _set_gains(model: mujoco.MjModel, data: mujoco.MjData, dof_adr: np.ndarray, tau: float) -> np.ndarray:
    """kv_i = M_ii(q) / tau at the configuration of `data`."""
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    gains = np.array([full[d, d] / tau for d in dof_adr])
    for i, kv in enumerate(gains):
        model.actuator_gainprm[i, 0] = kv
        model.actuator_biasprm[i, 2] = -kv
    return gains


def _build_urdf(name: str, info: dict, tau: float) -> Robot:
    r = URDF_ROBOTS[name]
    spec = mujoco.MjSpec.from_string(urdf_text(r.package, r.path))
    params = info["parameters"]
    names = {j.name for j in spec.joints}
    for j in list(r.driven) + list(r.locked):
        if j not in names:
            raise RobotError(f"{name}: the URDF has no joint `{j}`")
    for jname, value in r.locked.items():
        angle = float(params[value]) if isinstance(value, str) else float(value)
        j = spec.joint(jname)
        body = j.parent
        if j.type == mujoco.mjtJoint.mjJNT_HINGE:
            if np.linalg.norm(j.pos) > 1e-12:
                raise RobotError(f"{name}: locked joint `{jname}` is off its body's origin")
            body.quat = _quat_mul(body.quat, _axis_angle(j.axis, angle))
        elif j.type == mujoco.mjtJoint.mjJNT_SLIDE:
            body.pos = np.asarray(body.pos) + angle * np.asarray(j.axis) / np.linalg.norm(j.axis)
        spec.delete(j)
    # A URDF's <mimic> joints become joint equalities: gone with the joints they tie.
    for eq in list(spec.equalities):
        if eq.name1 in r.locked or eq.name2 in r.locked:
            spec.delete(eq)
    model = _finish(spec, r.driven)
    qpos_adr = np.array([model.jnt_qposadr[model.joint(j).id] for j in r.driven])
    dof_adr = np.array([model.jnt_dofadr[model.joint(j).id] for j in r.driven])
    ee = model.body(r.endpoint_body).id
    rel = model.body(r.relative_to).id if r.relative_to else None
    n = len(r.driven)
    nx = info["nx"]

    def joints_of_state(x: np.ndarray) -> np.ndarray:
        return x[r.joints_at : r.joints_at + n]

    def state_of(d: mujoco.MjData) -> np.ndarray:
        x = np.zeros(nx)
        p = d.xpos[ee]
        if rel is not None:
            p = d.xmat[rel].reshape(3, 3).T @ (p - d.xpos[rel])
        x[r.endpoint_at : r.endpoint_at + 3] = p
        x[r.joints_at : r.joints_at + n] = d.qpos[qpos_adr]
        return x

    return Robot(
        name, model, qpos_adr, dof_adr, joints_of_state, state_of, lambda u: u, ee,
        angles=np.arange(r.joints_at, r.joints_at + n),
        endpoint=np.arange(r.endpoint_at, r.endpoint_at + 3),
    )


def three_link_mjcf(lengths: Sequence[float]) -> str:
    """The paper's planar arm (Eq. 39) as MJCF: hinges about z, each link a uniform rod of
    1 kg per metre along its x axis, the endpoint a site at the third link's tip."""
    body = ""
    for i, length in enumerate(lengths):
        body += (
            f'<body name="link{i + 1}" pos="{0 if i == 0 else lengths[i - 1]} 0 0">'
            f'<joint name="joint{i + 1}" type="hinge" axis="0 0 1"/>'
            f'<geom type="capsule" fromto="0 0 0 {length} 0 0" size="0.05" mass="{length}"/>'
        )
    body += f'<site name="endpoint" pos="{lengths[-1]} 0 0"/>'
    body += "</body>" * len(lengths)
    return f'<mujoco model="three_link_planar"><worldbody>{body}</worldbody></mujoco>'


def _build_three_link(info: dict, tau: float) -> Robot:
    params = info["parameters"]
    lengths = [float(params[k]) for k in ("L1", "L2", "L3")]
    spec = mujoco.MjSpec.from_string(three_link_mjcf(lengths))
    driven = ["joint1", "joint2", "joint3"]
    model = _finish(spec, driven)
    qpos_adr = np.array([model.jnt_qposadr[model.joint(j).id] for j in driven])
    dof_adr = np.array([model.jnt_dofadr[model.joint(j).id] for j in driven])
    site = model.site("endpoint").id
    nx = info["nx"]

    # The model's angles are absolute (from +x), MuJoCo's hinges relative to the parent.
    def joints_of_state(x: np.ndarray) -> np.ndarray:
        th = x[2:5]
        return np.array([th[0], th[1] - th[0], th[2] - th[1]])

    def state_of(d: mujoco.MjData) -> np.ndarray:
        x = np.zeros(nx)
        x[0:2] = d.site_xpos[site][:2]
        x[2:5] = np.cumsum(d.qpos[qpos_adr])
        return x

    def command_of(u: np.ndarray) -> np.ndarray:
        return np.array([u[0], u[1] - u[0], u[2] - u[1]])

    return Robot(
        "three_link_planar", model, qpos_adr, dof_adr, joints_of_state, state_of, command_of,
        model.body("link3").id, angles=np.arange(2, 5), endpoint=np.arange(0, 2),
    )


def torque_arm_mjcf(m1: float, m2: float, l1: float, l2: float, g: float) -> str:
    """The `torque_arm` model (two uniform rods in a vertical plane, gravity along -y) as
    MJCF: hinges about z, each link's inertial written as the model's (centre of mass at
    half length, m l^2 / 12 about it)."""

    def link(i: int, m: float, length: float, at: float) -> str:
        inertia = m * length**2 / 12
        return (
            f'<body name="link{i}" pos="{at} 0 0">'
            f'<joint name="joint{i}" type="hinge" axis="0 0 1"/>'
            f'<inertial pos="{length / 2} 0 0" mass="{m}" diaginertia="{1e-9 * inertia} {inertia} {inertia}"/>'
            f'<geom type="capsule" fromto="0 0 0 {length} 0 0" size="0.02" mass="0"/>'
        )

    body = link(1, m1, l1, 0) + link(2, m2, l2, l1) + f'<site name="endpoint" pos="{l2} 0 0"/></body></body>'
    return (
        f'<mujoco model="torque_arm"><option gravity="0 {-g} 0"/>'
        f"<worldbody>{body}</worldbody></mujoco>"
    )


def _build_torque_arm(info: dict) -> Robot:
    p = info["parameters"]
    spec = mujoco.MjSpec.from_string(torque_arm_mjcf(p["m1"], p["m2"], p["l1"], p["l2"], p["g"]))
    driven = ["joint1", "joint2"]
    model = _finish(spec, driven, servo=False)
    qpos_adr = np.array([model.jnt_qposadr[model.joint(j).id] for j in driven])
    dof_adr = np.array([model.jnt_dofadr[model.joint(j).id] for j in driven])
    nx = info["nx"]

    def state_of(d: mujoco.MjData) -> np.ndarray:
        x = np.zeros(nx)
        x[0:2] = d.qpos[qpos_adr]
        x[2:4] = d.qvel[dof_adr]
        return x

    return Robot(
        "torque_arm", model, qpos_adr, dof_adr, lambda x: x[0:2], state_of, lambda u: u,
        model.body("link2").id, angles=None, endpoint=None, servo=False, rates_of_state=lambda x: x[2:4],
    )


BUILDERS = ["three_link_planar", "torque_arm", *URDF_ROBOTS]


def build(info: dict, x0: np.ndarray, tau: float) -> Robot:
    """The MuJoCo robot of the smpc model `info` (an entry of ``smooth_mpc.models()``), its
    servos tuned at the start `x0` for the time constant `tau` [s]."""
    name = info["name"]
    if tau <= 0 or not math.isfinite(tau):
        raise RobotError(f"--servo-tau {tau} must be a positive number of seconds")
    if name == "three_link_planar":
        robot = _build_three_link(info, tau)
    elif name == "torque_arm":
        robot = _build_torque_arm(info)
        robot.servo_gains = np.ones(robot.model.nu)  # the motors' gains: torque = ctrl
        return robot
    elif name in URDF_ROBOTS:
        robot = _build_urdf(name, info, tau)
    else:
        raise RobotError(
            f"model `{name}` has no MuJoCo plant (there are: {', '.join(BUILDERS)}); "
            "`smpc plant-sim --engine model` simulates any model"
        )
    robot.servo_gains = _set_gains(robot.model, robot.reset(x0), robot.dof_adr, tau)
    return robot
