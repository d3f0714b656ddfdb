"""The impedance relation (13)-(14): H_E q_e'' + D_E q_e' + K_E q_e = tau_e, per joint.

Discretised exactly for a torque held over each step (zero-order hold), so the filter is
unconditionally stable and its (q_e, q_e') are the continuous solution at the sample instants;
q_e'' is reported from (14) itself, so the recorded columns satisfy (14) to rounding. A step may
span several cycles (the loop skipped cycles after a stall): its matrices are those of the
elapsed time, not of one cycle.
"""
from __future__ import annotations

from rtexo.libm import expm

_PREPARED_GAPS = 8                  # steps of up to 8 cycles find their matrices computed


class ImpedanceFilter:
    __slots__ = ("h", "d", "k", "dt", "_coef", "qe", "dqe", "_cache")

    def __init__(self, H_E, D_E, K_E, dt: float):
        self.h, self.d, self.k = tuple(H_E), tuple(D_E), tuple(K_E)
        self.dt = dt
        self._cache: dict[float, list] = {}
        self._coef = self._coefficients(dt)
        for n in range(2, _PREPARED_GAPS + 1):   # the gaps after a stall, ready before the loop runs
            self._coefficients(n * dt)
        self.qe = [0.0] * len(self.h)
        self.dqe = [0.0] * len(self.h)

    def _coefficients(self, period: float) -> list:
        coef = self._cache.get(period)
        if coef is None:
            coef = []
            for h, d, k in zip(self.h, self.d, self.k):
                # the augmented matrix exponential gives Ad and Bd of x' = A x + B tau in one
                # call; rtexo.libm.expm, not scipy's, whose BLAS products differ between CPUs
                M = [[0.0, period, 0.0],
                     [-k / h * period, -d / h * period, 1.0 / h * period],
                     [0.0, 0.0, 0.0]]
                E = expm(M)
                coef.append((E[0][0], E[0][1], E[0][2], E[1][0], E[1][1], E[1][2]))
            if len(self._cache) < 64:        # skipped-cycle gaps are few and small
                self._cache[period] = coef
        return coef

    def accel(self, i: int, tau_e: float) -> float:
        """(14) solved for q_e'' at the current state."""
        return (tau_e - self.d[i] * self.dqe[i] - self.k[i] * self.qe[i]) / self.h[i]

    def advance(self, tau_e, period: float) -> None:
        """Move (q_e, q_e') of every joint ``period`` ahead with tau_e held over it."""
        coef = self._coef if period == self.dt else self._coefficients(period)
        qe, dqe = self.qe, self.dqe
        for i, (a00, a01, b0, a10, a11, b1) in enumerate(coef):
            q, v, t = qe[i], dqe[i], tau_e[i]
            qe[i] = a00 * q + a01 * v + b0 * t
            dqe[i] = a10 * q + a11 * v + b1 * t
