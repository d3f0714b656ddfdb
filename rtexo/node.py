"""The controller node: one cycle, CAN frames in to torque frames out, with no clock and no I/O.

The runtime that owns the loop (in-process simulation now, realtime and lockstep over CAN
later) hands it every received frame with ``ingest`` and calls ``cycle(k)`` once per cycle.
Because the node only ever sees decoded frame values, the same frames give bit-identical
results whatever carried them.
"""
from __future__ import annotations

from rtexo import controllers, protocol
from rtexo.config import Config
from rtexo.emg import EmgPipeline
from rtexo.gsf import actuator
from rtexo.impedance import ImpedanceFilter
from rtexo.trajectory import PaperTrajectory

# CiA 402 controlword "enable operation" (0x000F): switch on, enable voltage, quick stop off, enable
CW_ENABLE_OPERATION = 0x000F


class ControllerNode:
    def __init__(self, cfg: Config, controller: str = "jsic", mvc: tuple[float, ...] | None = None):
        self.cfg = cfg
        self.dt = cfg.cycle.dt
        self.law = controllers.make(controller, cfg)
        self.trajectory = PaperTrajectory(cfg.trajectory.omega)
        imp = cfg.impedance
        self.impedance = ImpedanceFilter(imp.H_E, imp.D_E, imp.K_E, self.dt)
        self.emg = EmgPipeline(cfg.emg, mvc)
        self.T = cfg.robot.torque_limits
        self.n_emg = len(cfg.emg.muscles)
        # newest decoded inputs, each with the SYNC counter it answers (None: nothing yet)
        self.position = [0.0, 0.0]
        self.velocity = [0.0, 0.0]
        self.state_counter: list[int | None] = [None, None]
        self.emg_raw = (0.0,) * 2
        self.emg_counter: int | None = None
        self.tau_e = (0.0, 0.0)
        self.frames_in = self.frames_bad = self.frames_unknown = self.stale_inputs = 0
        self._state_slot = {cid: i for i, cid in enumerate(protocol.STATE_IDS)}

    def ingest(self, can_id: int, data: bytes) -> None:
        """Take one received frame; malformed frames are counted and dropped."""
        self.frames_in += 1
        slot = self._state_slot.get(can_id)
        if slot is not None:
            decoded = protocol.decode_state(data)
            if decoded is None:
                self.frames_bad += 1
                return
            self.position[slot], self.velocity[slot], self.state_counter[slot] = decoded
        elif can_id == protocol.EMG_ID:
            decoded = protocol.decode_emg(data)
            if decoded is None:
                self.frames_bad += 1
                return
            self.emg_raw = (decoded[0], decoded[1])
            self.emg_counter = decoded[3]
        else:
            self.frames_unknown += 1

    def cycle(self, k: int):
        """Compute cycle k: -> (command frames, state sample tuple in fields.STATE_FIELDS order)."""
        counter = k & 0xFF
        stale = 0
        if self.state_counter[0] != counter:
            stale |= 1
        if self.state_counter[1] != counter:
            stale |= 2
        emg = self.emg
        if self.emg_counter == counter:
            tau_e = emg.step(self.emg_raw[: self.n_emg])
            if not emg.joint_ok(1):
                tau_e = (tau_e[0], 0.0)
            if not emg.joint_ok(0):
                tau_e = (0.0, tau_e[1])
            self.tau_e = tau_e
        else:
            stale |= 4
            tau_e = self.tau_e          # hold the previous estimate; staleness is counted
        if stale:
            self.stale_inputs += 1

        t = k * self.dt
        qd, dqd, ddqd = self.trajectory(t)
        imp = self.impedance
        qe = (imp.qe[0], imp.qe[1])
        dqe = (imp.dqe[0], imp.dqe[1])
        ddqe = (imp.accel(0, tau_e[0]), imp.accel(1, tau_e[1]))
        q = (self.position[0], self.position[1])
        dq = (self.velocity[0], self.velocity[1])
        u1, u2, xi1, xi2, dxi1, dxi2 = self.law.update(q, dq, (qd, dqd, ddqd, qe, dqe, ddqe), tau_e)
        tau1 = actuator(u1, self.T[0])
        tau2 = actuator(u2, self.T[1])
        imp.advance(0, tau_e[0])
        imp.advance(1, tau_e[1])

        frames = ((protocol.CMD_IDS[0], protocol.encode_command(tau1, CW_ENABLE_OPERATION, counter)),
                  (protocol.CMD_IDS[1], protocol.encode_command(tau2, CW_ENABLE_OPERATION, counter)))
        e = emg.e
        st = emg.status
        sample = (t, k, q[0], q[1], dq[0], dq[1], qd[0], qd[1], dqd[0], dqd[1], ddqd[0], ddqd[1],
                  qe[0], qe[1], dqe[0], dqe[1], ddqe[0], ddqe[1], xi1, xi2, dxi1, dxi2,
                  tau_e[0], tau_e[1], u1, u2, tau1, tau2,
                  e[0] if self.n_emg > 0 else 0.0, e[1] if self.n_emg > 1 else 0.0,
                  st[0] if self.n_emg > 0 else 0, st[1] if self.n_emg > 1 else 0, stale)
        return frames, sample
