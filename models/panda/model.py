"""A Franka Emika Panda of example-robot-data's URDF (`panda_description/urdf/panda.urdf`),
its 7 arm joints driven by velocity, the gripper's fingers held closed; the kinematics read
from the URDF by the URDF front end `smpc_urdf` (adam-robotics). The endpoint is the tool
centre point `panda_hand_tcp` in the base link `panda_link0`, part of the state as in the
paper's arm: x = (px, py, pz, q1..q7), x' = (J(q) u, u).
"""

import casadi as ca
from smpc_urdf import Robot

ROBOT = Robot.from_package("example-robot-data", "panda_description/urdf/panda.urdf")
ARM = [f"panda_joint{i}" for i in range(1, 8)]


def joints(x):
    """The URDF's joint vector: the arm's angles from the state, the fingers closed."""
    return ROBOT.joints(dict(zip(ARM, [x[3 + i] for i in range(7)])),
                        locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0})


def limits(p):
    """The URDF's position limits of the arm's joints: the bounds of q1..q7 that
    model.yaml writes `urdf`."""
    return {f"q{i + 1}": (ROBOT.limits(j)["lower"], ROBOT.limits(j)["upper"]) for i, j in enumerate(ARM)}


def endpoint(x, p):
    """The tool centre point's position in the base link."""
    return ROBOT.position("panda_hand_tcp", joints(x))


def dynamics(x, u, p):
    """x' = (J(q) u, u)."""
    q = x[3:10]
    jac = ca.jacobian(endpoint(x, p), q)
    return ca.vertcat(ca.mtimes(jac, u), u)
