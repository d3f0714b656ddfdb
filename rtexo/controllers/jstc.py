"""JS-TC, the adaptive SP-SD+ tracking controller of ref. [7] as the paper uses it, (52)-(55).

It tracks q_d and ignores the wearer's torque, which is why it fails once tau_e grows. The
adaptation (53) is integrated with forward Euler at the cycle period (a discrete controller).
"""
from __future__ import annotations

from rtexo.config import Config
from rtexo.gsf import sigma_h, sigma_s
from rtexo.model import regressor


class JSTC:
    name = "jstc"
    error_space = "joint tracking error q - q_d, rad"

    def __init__(self, cfg: Config):
        g = cfg.controllers.jstc
        self.dt = cfg.cycle.dt
        self.K_P, self.K_D = g.K_P, g.K_D
        self.L_P, self.M_P, self.M_D = g.L_P, g.M_P, g.M_D
        self.M_a = g.M_a
        self.L_a = tuple(g.L_a_ratio * m for m in g.M_a)
        self.Gamma, self.epsilon = g.Gamma, g.epsilon
        self.phi = list(g.phi0)

    def theta_hat(self):
        """(54)-(55): theta_hat = s_a(phi), sigma_al = sigma_s(.; L_al, M_al)."""
        return tuple(sigma_s(p, L, M) for p, L, M in zip(self.phi, self.L_a, self.M_a))

    def update(self, q, dq, ref, tau_e):
        qd, dqd, ddqd = ref[0], ref[1], ref[2]
        e1, e2 = q[0] - qd[0], q[1] - qd[1]
        de1, de2 = dq[0] - dqd[0], dq[1] - dqd[1]
        Y1, Y2 = regressor(q[0], q[1], dqd[0], dqd[1], ddqd[0], ddqd[1])
        th = self.theta_hat()
        sP1 = sigma_s(self.K_P[0] * e1, self.L_P[0], self.M_P[0])
        sP2 = sigma_s(self.K_P[1] * e2, self.L_P[1], self.M_P[1])
        u1 = -sP1 - sigma_h(self.K_D[0] * de1, self.M_D[0]) + sum(y * t for y, t in zip(Y1, th))   # (52)
        u2 = -sP2 - sigma_h(self.K_D[1] * de2, self.M_D[1]) + sum(y * t for y, t in zip(Y2, th))
        s1, s2 = de1 + self.epsilon * sP1, de2 + self.epsilon * sP2
        dt, phi, G = self.dt, self.phi, self.Gamma
        for l in range(7):                                                                          # (53)
            phi[l] -= dt * G[l] * (Y1[l] * s1 + Y2[l] * s2)
        return u1, u2, e1, e2, de1, de2
