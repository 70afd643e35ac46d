"""The URDF models (built by the URDF front end `smpc_urdf`): their joint bounds are the
URDF's limits, and their kinematics are the URDF's (adam-robotics') at the generated code's
output, through `smpc`."""

import pathlib
import sys

import numpy as np
import pytest

import smooth_mpc
from conftest import ROOT

sys.path.insert(0, str(ROOT / "codegen" / "python"))
from smpc_urdf import Robot  # noqa: E402

PANDA = ("example-robot-data", "panda_description/urdf/panda.urdf")


def test_the_pandas_joint_bounds_are_its_urdfs_limits():
    robot = Robot.from_package(*PANDA)
    m = next(m for m in smooth_mpc.models() if m["name"] == "panda")
    for i in range(7):
        lim = robot.limits(f"panda_joint{i + 1}")
        name = f"q{i + 1}"
        j = m["state_names"].index(name)
        assert (m["state_min"][j], m["state_max"][j]) == (lim["lower"], lim["upper"]), name
        # The speeds are a fraction of the URDF's limits, never above them.
        k = m["input_names"].index(f"w{i + 1}")
        assert 0 < m["input_max"][k] <= lim["velocity"] and m["input_min"][k] == -m["input_max"][k]


def test_the_pandas_endpoint_is_the_urdfs_tool_centre_point(smpc, tmp_path):
    """A smooth run's endpoint (trajectory.csv's ref-free columns are states; the endpoint
    states px, py, pz) against adam's forward kinematics of the recorded joint angles."""
    import casadi as ca

    smpc("simulate", "--model", "panda", "--task", "reach_front", "--controller", "smooth", "--duration", "2",
         "--out", tmp_path)
    lines = (tmp_path / "trajectory.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = np.array([[float(c) if c else np.nan for c in line.split(",")] for line in lines[1:]])
    robot = Robot.from_package(*PANDA)
    q = ca.SX.sym("q", 7)
    fk = ca.Function("fk", [q], [robot.position("panda_hand_tcp", robot.joints(
        {f"panda_joint{i + 1}": q[i] for i in range(7)}, locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}))])
    qi = [header.index(f"q{i + 1}") for i in range(7)]
    pi = [header.index(n) for n in ("px", "py", "pz")]
    worst = max(float(np.max(np.abs(np.array(fk(r[qi])).ravel() - r[pi]))) for r in rows)
    print(f"panda: max |p - FK_urdf(q)| along the run = {worst:.2e} m")
    # The endpoint states are integrated (RK4) beside the angles: they follow FK to the
    # integration error of the run.
    assert worst < 1e-6
