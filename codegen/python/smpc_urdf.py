"""A URDF front end for `model.py`: CasADi expressions of a robot described in a URDF.

`cargo xtask codegen` puts this folder on `sys.path` before it imports a model script, so a
`model.py` writes::

    from smpc_urdf import Robot

    ROBOT = Robot.from_package("example-robot-data", "ur_description/urdf/ur5_robot.urdf")

    def endpoint(x, p):
        q = ROBOT.joints({"shoulder_pan_joint": x[3], ...}, locked={"shoulder_lift_joint": p.q2})
        return ROBOT.position("tool0", q)

The kinematics and dynamics are adam-robotics' (its CasADi backend), evaluated on the SX
symbols the codegen passes in, so they become SX expressions of the model's states, inputs
and parameters like any hand-written model. Two settings:

* velocity-driven joints (the paper's): q' = u, the endpoint moving with J(q) u
  (:meth:`Robot.velocity_dynamics`);
* full rigid-body dynamics M(q) q'' + h(q, q') = tau (:meth:`Robot.rigid_body_dynamics`,
  adam's mass matrix and bias force; q'' by a linear solve).

:meth:`Robot.limits` reads the joints' position and velocity limits (and effort) from the
URDF, for `model.yaml`'s bounds.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import xml.etree.ElementTree as ET
from typing import Dict, Mapping, Optional, Sequence

import casadi as ca


class UrdfError(Exception):
    """A URDF that cannot be used as asked (a missing file, joint or frame)."""


def package_file(package: str, path: str) -> str:
    """The file `path` shipped by the installed Python distribution `package` (e.g.
    example-robot-data's URDFs under `cmeel.prefix/share/example-robot-data/robots`)."""
    try:
        files = importlib.metadata.files(package) or []
    except importlib.metadata.PackageNotFoundError:
        raise UrdfError(f"the Python package `{package}` is not installed (it is pinned in codegen/requirements.txt)") from None
    suffix = "/" + path.lstrip("/")
    for f in files:
        if ("/" + str(f)).endswith(suffix):
            found = str(f.locate())
            if os.path.exists(found):
                return found
    raise UrdfError(f"`{package}` ships no file `{path}`")


class Robot:
    """A robot of a URDF: its joints (in the URDF's order), their limits, and adam's
    CasADi kinematics and dynamics over them."""

    def __init__(self, urdf: str):
        if not os.path.exists(urdf):
            raise UrdfError(f"no URDF at {urdf}")
        self.urdf = urdf
        root = ET.parse(urdf).getroot()
        self._joints = {}
        self.joint_names = []
        for j in root.findall("joint"):
            if j.get("type") in ("revolute", "continuous", "prismatic"):
                name = j.get("name")
                self.joint_names.append(name)
                lim = j.find("limit")
                get = (lambda k, d: float(lim.get(k, d))) if lim is not None else (lambda k, d: d)
                self._joints[name] = {
                    "type": j.get("type"),
                    "lower": get("lower", -math.inf) if j.get("type") != "continuous" else -math.inf,
                    "upper": get("upper", math.inf) if j.get("type") != "continuous" else math.inf,
                    "velocity": get("velocity", math.inf),
                    "effort": get("effort", math.inf),
                }
        self.frames = [link.get("name") for link in root.findall("link")]
        from adam.casadi import KinDynComputations

        self._kd = KinDynComputations(urdf, self.joint_names)
        self._base = ca.SX.eye(4)

    @classmethod
    def from_package(cls, package: str, path: str) -> "Robot":
        """The robot of the URDF `path` in the installed Python package `package`."""
        return cls(package_file(package, path))

    def limits(self, joint: str) -> Dict[str, float]:
        """The joint's `lower`, `upper` (position), `velocity` and `effort` limits from the
        URDF (infinite where it gives none)."""
        if joint not in self._joints:
            raise UrdfError(f"{self.urdf}: no movable joint `{joint}` (joints: {', '.join(self.joint_names)})")
        return dict(self._joints[joint])

    def joints(self, driven: Mapping[str, ca.SX], locked: Optional[Mapping[str, object]] = None) -> ca.SX:
        """The joint vector in the URDF's order from the driven joints' expressions and the
        locked joints' values (numbers or parameters); every movable joint must be named
        once."""
        locked = dict(locked or {})
        names = set(driven) | set(locked)
        unknown = sorted(names - set(self.joint_names))
        if unknown:
            raise UrdfError(f"{self.urdf}: no movable joint {', '.join(map(repr, unknown))} (joints: {', '.join(self.joint_names)})")
        both = sorted(set(driven) & set(locked))
        if both:
            raise UrdfError(f"joints both driven and locked: {', '.join(both)}")
        missing = [j for j in self.joint_names if j not in names]
        if missing:
            raise UrdfError(f"joints neither driven nor locked: {', '.join(missing)}")
        return ca.vertcat(*[driven[j] if j in driven else locked[j] for j in self.joint_names])

    def _frame(self, frame: str) -> None:
        if frame not in self.frames:
            raise UrdfError(f"{self.urdf}: no link `{frame}` (links: {', '.join(self.frames)})")

    def transform(self, frame: str, q: ca.SX) -> ca.SX:
        """The 4x4 pose of link `frame` in the base frame at joint vector `q`."""
        self._frame(frame)
        return self._kd.forward_kinematics(frame, self._base, q)

    def position(self, frame: str, q: ca.SX, relative_to: Optional[str] = None) -> ca.SX:
        """Forward kinematics: the origin of link `frame` in the root link's frame, or in
        link `relative_to`'s (e.g. UR's `base`, turned by pi against `base_link`)."""
        t = self.transform(frame, q)
        if relative_to is not None:
            r = self.transform(relative_to, q)
            rot, org = r[0:3, 0:3], r[0:3, 3]
            return ca.mtimes(rot.T, t[0:3, 3] - org)
        return t[0:3, 3]

    def velocity_dynamics(self, frame: str, q: ca.SX, driven: Sequence[ca.SX], u: ca.SX, with_endpoint: bool = True) -> ca.SX:
        """Velocity-driven joints: x' = (J(q) u, u) with J the Jacobian of the frame's
        position in the driven joints (`with_endpoint`: the endpoint is part of the state,
        first, as in the paper's arm), or x' = u."""
        qd = ca.vertcat(*driven)
        if not with_endpoint:
            return u
        jac = ca.jacobian(self.position(frame, q), qd)
        return ca.vertcat(ca.mtimes(jac, u), u)

    def rigid_body_dynamics(self, q: ca.SX, dq: ca.SX, tau: ca.SX) -> ca.SX:
        """Full rigid-body dynamics of all joints (none locked): x = (q, q'), x' = (q',
        M(q)^-1 (tau - h(q, q'))) with adam's mass matrix and bias force (gravity along -z)."""
        m = self._kd.mass_matrix(self._base, q)[6:, 6:]
        h = self._kd.bias_force(self._base, q, ca.SX.zeros(6), dq)[6:]
        return ca.vertcat(dq, ca.solve(m, tau - h))
