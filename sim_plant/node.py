"""The plant node: drives, arm and EMG amplifier behind CAN frames, with no clock and no I/O.

On SYNC(k) every node samples and transmits; each drive applies, over [k, k+1], the newest
command it held at SYNC(k) (CiA 402 cyclic synchronous torque: a command received after SYNC(k)
is latched at SYNC(k+1)), saturated at T_i. The arm is integrated over the cycle with the drive
torque minus the wearer's torque.
"""
from __future__ import annotations

from rtexo import protocol
from rtexo.config import Config
from rtexo.emg import EmgPipeline
from rtexo.gsf import actuator
from sim_plant.arm import Arm


class PlantNode:
    def __init__(self, cfg: Config, wearer, mvc: tuple[float, ...] | None = None):
        self.cfg = cfg
        self.dt = cfg.cycle.dt
        theta = cfg.plant.theta or cfg.robot.theta
        self.arm = Arm(theta, cfg.plant.initial_q, cfg.plant.initial_dq, cfg.plant.substeps)
        self.wearer = wearer
        self.T = cfg.robot.torque_limits
        self.pending: list[float | None] = [None, None]
        self.applied = [0.0, 0.0]
        self.n_emg = len(cfg.emg.muscles)
        self.use_activation = cfg.wearer.torque_source == "activation"
        if self.use_activation and wearer.activation_torque(0) is None:
            raise ValueError(f"wearer model {wearer.name!r} has no activation torque; "
                             "use wearer.torque_source: emg_model")
        self.truth_emg = EmgPipeline(cfg.emg, mvc if mvc is not None else getattr(wearer, "mvc", None))
        self.tau_e = (0.0, 0.0)
        self.k = -1
        self._cmd_slot = {cid: i for i, cid in enumerate(protocol.CMD_IDS)}

    def on_sync(self, k: int):
        """SYNC(k): latch commands, sample every node -> (frames to send, truth tuple)."""
        self.k = k
        for i in (0, 1):
            if self.pending[i] is not None:
                self.applied[i] = actuator(self.pending[i], self.T[i])
                self.pending[i] = None
        raw = self.wearer.sample(k)
        q = [protocol.quantize_emg(x) for x in raw]
        while len(q) < 2:
            q.append(0.0)
        tau_e = self.truth_emg.step(q[: self.n_emg])
        self.tau_e = self.wearer.activation_torque(k) if self.use_activation else tau_e
        counter = k & 0xFF
        arm = self.arm
        frames = ((protocol.STATE_IDS[0], protocol.encode_state(arm.q1, arm.dq1, counter)),
                  (protocol.STATE_IDS[1], protocol.encode_state(arm.q2, arm.dq2, counter)),
                  (protocol.EMG_ID, protocol.encode_emg(q[0], q[1], 0, counter)))
        truth = (k * self.dt, k, arm.q1, arm.q2, arm.dq1, arm.dq2, self.tau_e[0], self.tau_e[1],
                 self.applied[0], self.applied[1])
        return frames, truth

    def on_frame(self, can_id: int, data: bytes) -> None:
        slot = self._cmd_slot.get(can_id)
        if slot is None:
            return
        decoded = protocol.decode_command(data)
        if decoded is not None:
            self.pending[slot] = decoded[0]

    def advance(self) -> None:
        """Integrate the arm over [k, k+1] with the applied torques and the wearer's torque."""
        self.arm.advance(self.applied[0] - self.tau_e[0], self.applied[1] - self.tau_e[1], self.dt)
