"""JS-IC, the paper's joint-space impedance controller with bounded actions (21)-(22)."""
from __future__ import annotations

from rtexo.config import Config
from rtexo.gsf import sigma_h, sigma_s
from rtexo.model import Y_theta


class JSIC:
    name = "jsic"
    error_space = "joint impedance error xi = q - q_d - q_e (15), rad"

    def __init__(self, cfg: Config):
        g = cfg.controllers.jsic
        self.theta = cfg.robot.theta
        self.K_P, self.K_D = g.K_P, g.K_D
        self.L_P, self.M_P, self.M_D = g.L_P, g.M_P, g.M_D

    def update(self, q, dq, ref, tau_e):
        """(21): u = -s_P(K_P xi) - s_D(K_D xi') + Y(q, q_h', q_h'') theta + tau_e."""
        qd, dqd, ddqd, qe, dqe, ddqe = ref
        xi1 = q[0] - qd[0] - qe[0]                      # (15)
        xi2 = q[1] - qd[1] - qe[1]
        dxi1 = dq[0] - (dqd[0] + dqe[0])                # xi' = q' - q_h'
        dxi2 = dq[1] - (dqd[1] + dqe[1])
        y1, y2 = Y_theta(self.theta, q[0], q[1], dqd[0] + dqe[0], dqd[1] + dqe[1],
                         ddqd[0] + ddqe[0], ddqd[1] + ddqe[1])          # (22)
        K_P, K_D, L_P, M_P, M_D = self.K_P, self.K_D, self.L_P, self.M_P, self.M_D
        u1 = -sigma_s(K_P[0] * xi1, L_P[0], M_P[0]) - sigma_h(K_D[0] * dxi1, M_D[0]) + y1 + tau_e[0]
        u2 = -sigma_s(K_P[1] * xi2, L_P[1], M_P[1]) - sigma_h(K_D[1] * dxi2, M_D[1]) + y2 + tau_e[1]
        return u1, u2, xi1, xi2, dxi1, dxi2
