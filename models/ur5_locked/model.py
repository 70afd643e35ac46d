"""UR5 with joints 2, 4 and 6 locked: a 3-DOF velocity-driven arm with a 3-D endpoint.

Standard Denavit-Hartenberg parameters of the UR5 (Universal Robots' published table):
T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i). Joints 2 (shoulder), 4 (wrist 1) and 6 (wrist 3)
are held at the angles q2, q4, q6 of model.yaml; joints 1 (base), 3 (elbow) and 5 (wrist 2)
are driven by velocity. As in the paper's planar arm, the endpoint (flange centre) is part
of the state: x = (px, py, pz, q1, q3, q5), x' = (J(q) u, u) with J = d FK / d(q1, q3, q5).
"""

import casadi as ca


def dh(theta, d, a, alpha):
    """One standard DH transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st = ca.cos(theta), ca.sin(theta)
    ca_, sa = ca.cos(alpha), ca.sin(alpha)
    return ca.vertcat(
        ca.horzcat(ct, -st * ca_, st * sa, a * ct),
        ca.horzcat(st, ct * ca_, -ct * sa, a * st),
        ca.horzcat(0, sa, ca_, d),
        ca.horzcat(0, 0, 0, 1),
    )


def flange(q1, q3, q5, p):
    """Forward kinematics of the flange centre in the base frame."""
    q = [q1, p.q2, q3, p.q4, q5, p.q6]
    d = [p.d1, 0, 0, p.d4, p.d5, p.d6]
    a = [0, p.a2, p.a3, 0, 0, 0]
    alpha = [ca.pi / 2, 0, 0, ca.pi / 2, -ca.pi / 2, 0]
    t = ca.SX.eye(4)
    for i in range(6):
        t = ca.mtimes(t, dh(q[i], d[i], a[i], alpha[i]))
    return t[0:3, 3]


def dynamics(x, u, p):
    """x' = (J(q) u, u): the endpoint moves with the driven joints' velocities."""
    q = x[3:6]
    fk = flange(q[0], q[1], q[2], p)
    jac = ca.jacobian(fk, q)
    return ca.vertcat(ca.mtimes(jac, u), u)


def endpoint(x, p):
    """Forward kinematics FK(q): the endpoint that the states px, py, pz track."""
    return flange(x[3], x[4], x[5], p)
