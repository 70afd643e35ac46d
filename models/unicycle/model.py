"""Unicycle: x = (x, y, theta), u = (v, omega); x' = v cos(theta), y' = v sin(theta),
theta' = omega. The endpoint is the position (x, y)."""

import casadi as ca


def dynamics(x, u, p):
    """x' = f(x, u)."""
    theta = x[2]
    return [u[0] * ca.cos(theta), u[0] * ca.sin(theta), u[1]]


def endpoint(x, p):
    """The robot's position."""
    return [x[0], x[1]]


def path_constraints(x, u, p):
    """A disc the robot keeps out of: its centre (cx, cy) may move while it runs."""
    return {"obstacle": p.radius**2 - (x[0] - p.cx) ** 2 - (x[1] - p.cy) ** 2}
