"""Two-link planar arm under gravity, torque-driven: x = (q1, q2, dq1, dq2), u = (tau1, tau2).

Uniform rods (centre of mass at half length, inertia m l^2 / 12), q1 from the horizontal,
q2 relative to link 1, gravity along -y. With a = I1 + I2 + m1 lc1^2 + m2 (l1^2 + lc2^2),
b = m2 l1 lc2, d = I2 + m2 lc2^2 the mass matrix is

    M(q) = [[a + 2 b cos q2, d + b cos q2], [d + b cos q2, d]],

C(q, dq) dq = b sin q2 (-dq2 (2 dq1 + dq2), dq1^2) and g(q) the gravity torques, so
q'' = M(q)^-1 (tau - C dq - g), written with the determinant as is natural.
"""

import casadi as ca


def dynamics(x, u, p):
    """x' = f(x, u): the rigid-body dynamics solved for the joint accelerations."""
    q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
    lc1, lc2 = p.l1 / 2, p.l2 / 2
    i1, i2 = p.m1 * p.l1**2 / 12, p.m2 * p.l2**2 / 12
    a = i1 + i2 + p.m1 * lc1**2 + p.m2 * (p.l1**2 + lc2**2)
    b = p.m2 * p.l1 * lc2
    d = i2 + p.m2 * lc2**2
    m11 = a + 2 * b * ca.cos(q2)
    m12 = d + b * ca.cos(q2)
    m22 = d
    h1 = -b * ca.sin(q2) * dq2 * (2 * dq1 + dq2)
    h2 = b * ca.sin(q2) * dq1**2
    g1 = (p.m1 * lc1 + p.m2 * p.l1) * p.g * ca.cos(q1) + p.m2 * lc2 * p.g * ca.cos(q1 + q2)
    g2 = p.m2 * lc2 * p.g * ca.cos(q1 + q2)
    r1 = u[0] - h1 - g1
    r2 = u[1] - h2 - g2
    det = m11 * m22 - m12**2
    ddq1 = (m22 * r1 - m12 * r2) / det
    ddq2 = (-m12 * r1 + m11 * r2) / det
    return [dq1, dq2, ddq1, ddq2]


def endpoint(x, p):
    """The tip of link 2."""
    q1, q2 = x[0], x[1]
    return [
        p.l1 * ca.cos(q1) + p.l2 * ca.cos(q1 + q2),
        p.l1 * ca.sin(q1) + p.l2 * ca.sin(q1 + q2),
    ]
