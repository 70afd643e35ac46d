"""Pendulum on a cart (acados' pendulum_on_cart example): x = (p, theta, v, omega), u = F.

theta = 0 is upright; the pole's mass m_pole sits at distance l from the hinge. The cart
(mass m_cart) is pushed by F; friction is neglected:

    p'' = (-m l sin(theta) omega^2 + m g cos(theta) sin(theta) + F) / (M + m - m cos^2(theta))
    theta'' = (-m l cos sin omega^2 + F cos(theta) + (M + m) g sin(theta)) / (l (M + m - m cos^2))

The denominator is at least M > 0 everywhere, so the certified bounds need no more than
interval division.
"""

import casadi as ca


def dynamics(x, u, p):
    """x' = f(x, u)."""
    theta, v, omega = x[1], x[2], x[3]
    force = u[0]
    big, m = p.m_cart, p.m_pole
    s, c = ca.sin(theta), ca.cos(theta)
    den = big + m - m * c * c
    acc = (-m * p.l * s * omega * omega + m * p.g * c * s + force) / den
    alpha = (-m * p.l * c * s * omega * omega + force * c + (big + m) * p.g * s) / (p.l * den)
    return [v, omega, acc, alpha]


def endpoint(x, p):
    """The tip of the pole (its mass), in the plane of the track."""
    return [x[0] - p.l * ca.sin(x[1]), p.l * ca.cos(x[1])]


def path_constraints(x, u, p):
    """A cart-position limit inside the track, |p| <= p_max (linear in x), softened in
    model.yaml: a task may ask the cart to stay nearer the centre than the track allows."""
    return {"cart_right": x[0] - p.p_max, "cart_left": -x[0] - p.p_max}
