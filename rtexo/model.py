"""The 2-DOF planar arm of Sect. 2.2 / 4.1: H, C, F, g of (1) and the regressor (45).

Pure functions of plain floats (theta is the 7-tuple (46)); gravity acts on q1. Used by the
controllers for compensation and, with the plant's own theta, by sim_plant for the physics.
"""
from __future__ import annotations

import math

Vec2 = tuple[float, float]
Mat2 = tuple[tuple[float, float], tuple[float, float]]


def H(theta, q2: float) -> Mat2:
    """Inertia matrix: [[t1 + 2 t2 c2, t2 c2 + t3], [t2 c2 + t3, t3]]."""
    c2 = math.cos(q2)
    h12 = theta[1] * c2 + theta[2]
    return ((theta[0] + 2.0 * theta[1] * c2, h12), (h12, theta[2]))


def C(theta, q2: float, dq1: float, dq2: float) -> Mat2:
    """Christoffel-form Coriolis matrix: [[h dq2, h (dq1 + dq2)], [-h dq1, 0]], h = -t2 s2."""
    h = -theta[1] * math.sin(q2)
    return ((h * dq2, h * (dq1 + dq2)), (-h * dq1, 0.0))


def H_dot(theta, q2: float, dq2: float) -> Mat2:
    """Time derivative of H along the motion (for the skew-symmetry check of Property 4)."""
    d = -theta[1] * math.sin(q2) * dq2
    return ((2.0 * d, d), (d, 0.0))


def g(theta, q1: float, q2: float) -> Vec2:
    """Gravity torque: [t6 sin q1 + t7 sin(q1 + q2), t7 sin(q1 + q2)]."""
    s12 = theta[6] * math.sin(q1 + q2)
    return (theta[5] * math.sin(q1) + s12, s12)


def regressor(q1: float, q2: float, dq1: float, dq2: float, ddq1: float, ddq2: float):
    """(45): the 2x7 regressor Y(q, dq, ddq), rows as tuples."""
    c2, s2 = math.cos(q2), math.sin(q2)
    s1, s12 = math.sin(q1), math.sin(q1 + q2)
    row1 = (ddq1, (2.0 * ddq1 + ddq2) * c2 - dq2 * (2.0 * dq1 + dq2) * s2, ddq2, dq1, 0.0, s1, s12)
    row2 = (0.0, ddq1 * c2 + dq1 * dq1 * s2, ddq1 + ddq2, 0.0, dq2, 0.0, s12)
    return row1, row2


def Y_theta(theta, q1: float, q2: float, v1: float, v2: float, a1: float, a2: float) -> Vec2:
    """(22): H(q) a + C(q, v) v + F v + g(q), expanded (equal to regressor(q, v, a) @ theta)."""
    t1, t2, t3, t4, t5, t6, t7 = theta
    c2, s2 = math.cos(q2), math.sin(q2)
    s12 = t7 * math.sin(q1 + q2)
    h12 = t2 * c2 + t3
    h = -t2 * s2
    y1 = (t1 + 2.0 * t2 * c2) * a1 + h12 * a2 + h * v2 * v1 + h * (v1 + v2) * v2 + t4 * v1 \
        + t6 * math.sin(q1) + s12
    y2 = h12 * a1 + t3 * a2 - h * v1 * v1 + t5 * v2 + s12
    return y1, y2


def forward_dynamics(theta, q1: float, q2: float, dq1: float, dq2: float, tau1: float, tau2: float) -> Vec2:
    """(1) solved for ddq: H ddq = tau - tau_e - C dq - F dq - g (tau here is the net torque)."""
    t1, t2, t3, t4, t5, t6, t7 = theta
    c2, s2 = math.cos(q2), math.sin(q2)
    s12 = t7 * math.sin(q1 + q2)
    h11 = t1 + 2.0 * t2 * c2
    h12 = t2 * c2 + t3
    h = -t2 * s2
    b1 = tau1 - (h * dq2 * dq1 + h * (dq1 + dq2) * dq2 + t4 * dq1 + t6 * math.sin(q1) + s12)
    b2 = tau2 - (-h * dq1 * dq1 + t5 * dq2 + s12)
    det = h11 * t3 - h12 * h12
    return (t3 * b1 - h12 * b2) / det, (h11 * b2 - h12 * b1) / det
