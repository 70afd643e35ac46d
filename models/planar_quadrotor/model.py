"""Planar quadrotor: x = (x, z, theta, vx, vz, omega), u = (u1, u2) rotor thrusts.

    vx' = -(u1 + u2) sin(theta) / mass,  vz' = (u1 + u2) cos(theta) / mass - g,
    omega' = (u1 - u2) arm / inertia.
The endpoint is the position (x, z).
"""

import casadi as ca


def dynamics(x, u, p):
    """x' = f(x, u)."""
    theta = x[2]
    thrust = u[0] + u[1]
    return [
        x[3],
        x[4],
        x[5],
        -thrust * ca.sin(theta) / p.mass,
        thrust * ca.cos(theta) / p.mass - p.g,
        (u[0] - u[1]) * p.arm / p.inertia,
    ]


def endpoint(x, p):
    """The quadrotor's position."""
    return [x[0], x[1]]
