"""The impedance relation (13)-(14): H_E q_e'' + D_E q_e' + K_E q_e = tau_e, per joint.

Discretised exactly for a torque held over each cycle (zero-order hold), so the filter is
unconditionally stable and its (q_e, q_e') are the continuous solution at the sample instants;
q_e'' is reported from (14) itself, so the recorded columns satisfy (14) to rounding.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm


class ImpedanceFilter:
    __slots__ = ("h", "d", "k", "_coef", "qe", "dqe")

    def __init__(self, H_E, D_E, K_E, dt: float):
        self.h, self.d, self.k = tuple(H_E), tuple(D_E), tuple(K_E)
        self._coef = []
        for h, d, k in zip(self.h, self.d, self.k):
            # augmented matrix exponential gives Ad and Bd of x' = A x + B tau in one call
            M = np.zeros((3, 3))
            M[0, 1] = 1.0
            M[1, 0], M[1, 1], M[1, 2] = -k / h, -d / h, 1.0 / h
            E = expm(M * dt)
            self._coef.append(tuple(float(v) for v in (E[0, 0], E[0, 1], E[0, 2], E[1, 0], E[1, 1], E[1, 2])))
        self.qe = [0.0] * len(self.h)
        self.dqe = [0.0] * len(self.h)

    def accel(self, i: int, tau_e: float) -> float:
        """(14) solved for q_e'' at the current state."""
        return (tau_e - self.d[i] * self.dqe[i] - self.k[i] * self.qe[i]) / self.h[i]

    def advance(self, i: int, tau_e: float) -> None:
        """Move joint i's (q_e, q_e') one cycle ahead with tau_e held over the cycle."""
        a00, a01, b0, a10, a11, b1 = self._coef[i]
        q, v = self.qe[i], self.dqe[i]
        self.qe[i] = a00 * q + a01 * v + b0 * tau_e
        self.dqe[i] = a10 * q + a11 * v + b1 * tau_e
