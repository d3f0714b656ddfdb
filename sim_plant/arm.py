"""The arm's physics: (1) integrated with classical RK4 and a zero-order-held torque; a joint
whose brake is engaged is held (q' = 0), the other moves with the constrained dynamics."""
from __future__ import annotations

import math

from rtexo.model import forward_dynamics


class Arm:
    """State (q1, q2, q1', q2') of the 2-DOF arm; ``advance`` integrates one cycle."""

    __slots__ = ("theta", "q1", "q2", "dq1", "dq2", "substeps")

    def __init__(self, theta, q0, dq0, substeps: int = 2):
        self.theta = tuple(theta)
        self.q1, self.q2 = float(q0[0]), float(q0[1])
        self.dq1, self.dq2 = float(dq0[0]), float(dq0[1])
        self.substeps = substeps

    def advance(self, tau1: float, tau2: float, dt: float, locked=(False, False)) -> None:
        """Integrate H q'' + C q' + F q' + g = tau over dt, tau = drive torque - human torque."""
        if locked[0] or locked[1]:
            self._advance_locked(tau1, tau2, dt, locked)
            return
        th, f = self.theta, forward_dynamics
        h = dt / self.substeps
        q1, q2, v1, v2 = self.q1, self.q2, self.dq1, self.dq2
        for _ in range(self.substeps):
            a1, a2 = f(th, q1, q2, v1, v2, tau1, tau2)
            w1, w2 = v1 + 0.5 * h * a1, v2 + 0.5 * h * a2
            b1, b2 = f(th, q1 + 0.5 * h * v1, q2 + 0.5 * h * v2, w1, w2, tau1, tau2)
            x1, x2 = v1 + 0.5 * h * b1, v2 + 0.5 * h * b2
            c1, c2 = f(th, q1 + 0.5 * h * w1, q2 + 0.5 * h * w2, x1, x2, tau1, tau2)
            y1, y2 = v1 + h * c1, v2 + h * c2
            d1, d2 = f(th, q1 + h * x1, q2 + h * x2, y1, y2, tau1, tau2)
            q1 += h / 6.0 * (v1 + 2.0 * w1 + 2.0 * x1 + y1)
            q2 += h / 6.0 * (v2 + 2.0 * w2 + 2.0 * x2 + y2)
            v1 += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
            v2 += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        self.q1, self.q2, self.dq1, self.dq2 = q1, q2, v1, v2

    def _advance_locked(self, tau1: float, tau2: float, dt: float, locked) -> None:
        if locked[0] and locked[1]:
            self.dq1 = self.dq2 = 0.0
            return
        t1, t2, t3, t4, t5, t6, t7 = self.theta
        h = dt / self.substeps
        for _ in range(self.substeps):
            if locked[0]:           # shoulder held: elbow alone, t3 q2'' + t5 q2' + t7 sin(q1+q2) = tau2
                self.dq1 = 0.0

                def acc(q2, v2):
                    return (tau2 - t5 * v2 - t7 * math.sin(self.q1 + q2)) / t3
                q, v = self.q2, self.dq2
            else:                   # elbow held: (t1 + 2 t2 c2) q1'' + t4 q1' + g1 = tau1
                self.dq2 = 0.0

                def acc(q1, v1):
                    return (tau1 - t4 * v1 - t6 * math.sin(q1) - t7 * math.sin(q1 + self.q2)) / (t1 + 2 * t2 * math.cos(self.q2))
                q, v = self.q1, self.dq1
            k1q, k1v = v, acc(q, v)
            k2q, k2v = v + 0.5 * h * k1v, acc(q + 0.5 * h * k1q, v + 0.5 * h * k1v)
            k3q, k3v = v + 0.5 * h * k2v, acc(q + 0.5 * h * k2q, v + 0.5 * h * k2v)
            k4q, k4v = v + h * k3v, acc(q + h * k3q, v + h * k3v)
            q += h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
            v += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            if locked[0]:
                self.q2, self.dq2 = q, v
            else:
                self.q1, self.dq1 = q, v
