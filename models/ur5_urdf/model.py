"""The UR5 of example-robot-data's URDF (`ur_description/urdf/ur5_robot.urdf`) with joints
2, 4 and 6 locked, as `ur5_locked` but with its kinematics read from the URDF (the URDF
front end `smpc_urdf`, adam-robotics' CasADi forward kinematics) instead of hand-written
Denavit-Hartenberg transforms.

Frames: the URDF's `base_link` is turned by pi about z against the DH base that UR's
controller (and `ur5_locked`) uses; the URDF's `base` link is that DH base, so the endpoint
is `tool0`'s origin in `base`. Then it equals `ur5_locked`'s flange centre (a test checks
1000 configurations). x = (px, py, pz, q1, q3, q5), x' = (J(q) u, u).
"""

import casadi as ca
from smpc_urdf import Robot

ROBOT = Robot.from_package("example-robot-data", "ur_description/urdf/ur5_robot.urdf")
DRIVEN = ["shoulder_pan_joint", "elbow_joint", "wrist_2_joint"]


def joints(x, p):
    """The URDF's joint vector: the driven angles from the state, the locked ones from p."""
    return ROBOT.joints(
        dict(zip(DRIVEN, [x[3], x[4], x[5]])),
        locked={"shoulder_lift_joint": p.q2, "wrist_1_joint": p.q4, "wrist_3_joint": p.q6},
    )


def endpoint(x, p):
    """tool0's origin in the `base` frame (UR's DH base)."""
    return ROBOT.position("tool0", joints(x, p), relative_to="base")


def dynamics(x, u, p):
    """x' = (J(q) u, u): the endpoint moves with the driven joints' velocities."""
    q = x[3:6]
    jac = ca.jacobian(endpoint(x, p), q)
    return ca.vertcat(ca.mtimes(jac, u), u)
