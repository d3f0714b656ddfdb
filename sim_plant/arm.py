"""The arm's physics: (1) integrated with classical RK4 and a zero-order-held torque."""
from __future__ import annotations

from rtexo.model import forward_dynamics


class Arm:
    """State (q1, q2, q1', q2') of the 2-DOF arm; ``advance`` integrates one cycle."""

    __slots__ = ("theta", "q1", "q2", "dq1", "dq2", "substeps")

    def __init__(self, theta, q0, dq0, substeps: int = 2):
        self.theta = tuple(theta)
        self.q1, self.q2 = float(q0[0]), float(q0[1])
        self.dq1, self.dq2 = float(dq0[0]), float(dq0[1])
        self.substeps = substeps

    def accel(self, tau1: float, tau2: float):
        return forward_dynamics(self.theta, self.q1, self.q2, self.dq1, self.dq2, tau1, tau2)

    def advance(self, tau1: float, tau2: float, dt: float) -> None:
        """Integrate H q'' + C q' + F q' + g = tau over dt, tau = drive torque - human torque."""
        th, f = self.theta, forward_dynamics
        h = dt / self.substeps
        q1, q2, v1, v2 = self.q1, self.q2, self.dq1, self.dq2
        for _ in range(self.substeps):
            a1, a2 = f(th, q1, q2, v1, v2, tau1, tau2)
            b1, b2 = f(th, q1 + 0.5 * h * v1, q2 + 0.5 * h * v2, v1 + 0.5 * h * a1, v2 + 0.5 * h * a2, tau1, tau2)
            w1, w2 = v1 + 0.5 * h * a1, v2 + 0.5 * h * a2
            c1, c2 = f(th, q1 + 0.5 * h * w1, q2 + 0.5 * h * w2, v1 + 0.5 * h * b1, v2 + 0.5 * h * b2, tau1, tau2)
            x1, x2 = v1 + 0.5 * h * b1, v2 + 0.5 * h * b2
            d1, d2 = f(th, q1 + h * x1, q2 + h * x2, v1 + h * c1, v2 + h * c2, tau1, tau2)
            y1, y2 = v1 + h * c1, v2 + h * c2
            q1 += h / 6.0 * (v1 + 2.0 * w1 + 2.0 * x1 + y1)
            q2 += h / 6.0 * (v2 + 2.0 * w2 + 2.0 * x2 + y2)
            v1 += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
            v2 += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        self.q1, self.q2, self.dq1, self.dq2 = q1, q2, v1, v2
