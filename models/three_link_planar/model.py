"""Three-link planar arm of the paper, Eq. 39: endpoint position and joint angles as states.

State x = (px, py, theta1, theta2, theta3), input u = (omega1, omega2, omega3) (joint
angular velocities). Each theta_i is the absolute angle of link i from the +x axis
(the paper's convention), so the endpoint moves as p' = sum_i L_i (-sin, cos)(theta_i) omega_i.
"""

import casadi as ca


def dynamics(x, u, p):
    """Continuous dynamics x' = f(x, u) (Eq. 39 without the disturbance e)."""
    th = x[2:5]
    lengths = [p.L1, p.L2, p.L3]
    px_dot = sum(-lengths[i] * ca.sin(th[i]) * u[i] for i in range(3))
    py_dot = sum(lengths[i] * ca.cos(th[i]) * u[i] for i in range(3))
    return [px_dot, py_dot, u[0], u[1], u[2]]


def endpoint(x, p):
    """Forward kinematics FK(theta): the endpoint that the states px, py track."""
    th = x[2:5]
    lengths = [p.L1, p.L2, p.L3]
    return [
        sum(lengths[i] * ca.cos(th[i]) for i in range(3)),
        sum(lengths[i] * ca.sin(th[i]) for i in range(3)),
    ]
