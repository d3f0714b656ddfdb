"""The controller node: one cycle, CAN frames in to torque frames out, with no clock and no I/O.

The runtime that owns the loop (rtexo/runtime.py for realtime and lockstep over CAN,
rtexo/simulate.py in-process) sends ``sync_frame(k)``, hands every received frame to
``ingest`` and calls ``cycle(k)`` once per cycle. The node only ever sees decoded frame values
and counts cycles, never seconds of wall time, so the same frames give bit-identical results
whatever carried them.

States (SPEC section 6): INIT -> CONNECTING (heartbeats and first frames from every node) ->
ENABLING (CiA 402 enable sequence) -> RUNNING -> STOPPING (the reference freezes and the law holds the arm for
``safety.stop_hold_s``, then "disable operation": the brakes take the load, torque 0) ->
STOPPED; any -> FAULT (latched: zero torque, quick stop, then the drives disable). The
torque sent is clamped to +-T_i in every state.
"""
from __future__ import annotations

import math
from collections import deque
from enum import IntEnum

from rtexo import cia402, controllers, protocol
from rtexo.cia402 import DriveState
from rtexo.config import Config
from rtexo.emg import STATUS_NAMES, EmgPipeline
from rtexo.gsf import actuator
from rtexo.impedance import ImpedanceFilter
from rtexo.trajectory import PaperTrajectory

NODES = (*protocol.DRIVE_NODES, protocol.EMG_NODE)


class State(IntEnum):
    INIT = 0
    CONNECTING = 1
    ENABLING = 2
    RUNNING = 3
    STOPPING = 4
    STOPPED = 5
    FAULT = 6


# a decoded state on its frame's raw rail (int32 position, int24 velocity): a non-finite reading
# (the negative rail is one raw step further out: |x| >= the positive rail catches both)
_P_MAX = ((1 << 31) - 1) * protocol.POSITION_SCALE
_V_MAX = ((1 << 23) - 1) * protocol.VELOCITY_SCALE


def max_acceleration(cfg: Config) -> float:
    """A bound on ||q''|| (rad/s^2) from the model's properties (Sect. 4.1): M q'' = tau - tau_e -
    C q' - F q' - g with ||M^-1|| <= 1 / mu_m, |tau_i| <= T_i, |tau_e,i| <= M_e,i, ||C|| <= k_c ||q'||,
    friction <= f_M ||q'||, |g_i| <= B_g,i, at the velocity limits (beyond them the node faults)."""
    p = cfg.robot.properties
    norm = lambda xs: math.sqrt(sum(x * x for x in xs))  # noqa: E731
    v = norm(cfg.robot.velocity_limits)
    return (norm(cfg.robot.torque_limits) + norm(cfg.emg.M_e) + norm(p.B_gi) + p.k_c * v * v + p.f_M * v) / p.mu_m


# plain ints for the hot path (enum attribute lookups cost more than the arithmetic around them)
_RUNNING, _STOPPING, _STOPPED, _FAULT = int(State.RUNNING), int(State.STOPPING), int(State.STOPPED), int(State.FAULT)
_OP_ENABLED = DriveState.OPERATION_ENABLED
_ENABLE_STEP = {DriveState.SWITCH_ON_DISABLED: cia402.CW_SHUTDOWN,
                DriveState.READY_TO_SWITCH_ON: cia402.CW_SWITCH_ON,
                DriveState.SWITCHED_ON: cia402.CW_ENABLE_OPERATION,
                DriveState.OPERATION_ENABLED: cia402.CW_ENABLE_OPERATION,
                DriveState.FAULT: cia402.CW_FAULT_RESET}


class ControllerNode:
    def __init__(self, cfg: Config, controller: str = "jsic", mvc: tuple[float, ...] | None = None,
                 duration: float | None = None):
        self.cfg = cfg
        self.dt = dt = cfg.cycle.dt
        self.controller = controller
        self.law = controllers.make(controller, cfg)
        self.trajectory = PaperTrajectory(cfg.trajectory.omega)
        imp = cfg.impedance
        self.impedance = ImpedanceFilter(imp.H_E, imp.D_E, imp.K_E, dt)
        self.emg = EmgPipeline(cfg.emg, mvc)
        self.T = cfg.robot.torque_limits
        self.pos_lim = cfg.robot.position_limits
        self.vel_lim = cfg.robot.velocity_limits
        self.n_emg = len(cfg.emg.muscles)
        s = cfg.safety
        cyc = lambda seconds: max(1, int(round(seconds / dt)))  # noqa: E731
        self.stale_cycles = cyc(s.stale_limit_s)
        self.emg_stale_cycles = cyc(s.emg_stale_limit_s)
        self.hb_timeout_cycles = cyc(s.heartbeat_timeout_s)
        self.connect_cycles = cyc(s.connect_timeout_s)
        self.enable_cycles = cyc(s.enable_timeout_s)
        self.hold_cycles = cyc(s.stop_hold_s)
        self.hb_period_cycles = max(1, int(round(cfg.bus.heartbeat_period_s / dt)))
        self._hb_due = 0                              # the cycle our next heartbeat is due in
        self.run_cycles = None if duration is None else int(round(duration / dt))

        self.state = State.INIT
        self.events: deque = deque(maxlen=1000)      # (k, kind, text), drained by the runtime
        self.fault_reason: str | None = None
        self.k = -1
        self.gap = 1
        self.k_state = 0                              # cycle the current state began
        self.run_k0: int | None = None                # cycle RUNNING began (t = 0)
        self.stop_requested = False
        # newest decoded inputs and the cycle each was last fresh in
        self.position = [0.0, 0.0]
        self.velocity = [0.0, 0.0]
        self.state_counter: list[int | None] = [None, None]
        self.last_fresh = [None, None]
        self.drive_state = [DriveState.NOT_READY_TO_SWITCH_ON] * 2
        self.emg_raw = (0.0, 0.0)
        self.emg_lead_off = 0                         # the EMG frame's lead-off bits (bit j: channel j)
        self.emg_counter: int | None = None
        self.emg_last_fresh: int | None = None
        self.emg_degraded = False
        self.hb_seen: dict[int, int] = {}             # node -> cycle of its last heartbeat
        self.hb_rx: dict[int, int] = {}               # node -> heartbeats received since last cycle
        self.tau_e = (0.0, 0.0)
        self.frames_in = self.frames_bad = self.frames_unknown = 0
        self.frames_late = 0                          # answers to an earlier SYNC after this one's
        self._expected = 0                            # the counter of the SYNC just sent
        self.stale_inputs = 0
        self.emcy_count = 0
        self._state_slot = {cid: i for i, cid in enumerate(protocol.STATE_IDS)}
        self._status_slot = {cid: i for i, cid in enumerate(protocol.STATUS_IDS)}
        self._hb_ids = {protocol.HEARTBEAT_BASE + n: n for n in NODES}
        self._emcy_ids = {protocol.EMCY_BASE + n: n for n in NODES}
        self._frozen = None
        self._max_step = tuple(2.0 * v * dt for v in self.vel_lim)
        self._max_dv = (max_acceleration(cfg) * dt,) * 2
        # EMG amplitudes and status as two-element views whatever the number of muscles
        self._emg_e = self.emg.e if self.n_emg == 2 else _Pad(self.emg.e, 0.0)
        self._emg_st = self.emg.status if self.n_emg == 2 else _Pad(self.emg.status, 0)

    # -- inputs -----------------------------------------------------------------------------
    def ingest(self, can_id: int, data: bytes) -> None:
        """Take one received frame; malformed and unknown frames are counted and dropped."""
        self.frames_in += 1
        slot = self._state_slot.get(can_id)
        if slot is not None:
            decoded = protocol.decode_state(data)
            if decoded is None:
                self.frames_bad += 1
                return
            p, v, c = decoded
            if abs(p) >= _P_MAX or abs(v) >= _V_MAX:
                # a value on the frame's rail is how an encoder reports a non-finite reading
                # (rtexo/protocol.py saturates infinities there): NaN/Inf anywhere -> FAULT
                self.frames_bad += 1
                self.fault(f"drive {slot + 1} reports a non-finite state (position {p:.7g} rad, "
                           f"velocity {v:.7g} rad/s: the frame's rail)")
                return
            if c != self._expected and self.state_counter[slot] == self._expected:
                self.frames_late += 1          # late: never replaces this cycle's fresh frame
                return
            lf = self.last_fresh[slot]
            if lf is not None:
                # plausibility: no joint moves faster than twice its velocity limit between frames,
                # nor changes its velocity faster than the model allows (a flipped bit in the
                # velocity would otherwise trip the velocity limit or jolt the law for a cycle)
                cycles = self.k + 2 - lf
                if abs(p - self.position[slot]) > self._max_step[slot] * cycles + 1e-3 or \
                        abs(v - self.velocity[slot]) > self._max_dv[slot] * cycles + 1e-2:
                    self.frames_bad += 1
                    return
            self.position[slot], self.velocity[slot], self.state_counter[slot] = p, v, c
            return
        if can_id == protocol.EMG_ID:
            decoded = protocol.decode_emg(data)
            if decoded is None:
                self.frames_bad += 1
                return
            if decoded[3] != self._expected and self.emg_counter == self._expected:
                self.frames_late += 1
                return
            self.emg_raw = (decoded[0], decoded[1])
            self.emg_lead_off = decoded[2] & 0x03
            self.emg_counter = decoded[3]
            return
        slot = self._status_slot.get(can_id)
        if slot is not None:
            decoded = protocol.decode_status(data)
            if decoded is None:
                self.frames_bad += 1
                return
            self.drive_state[slot] = cia402.state_from_statusword(decoded[0])
            return
        node = self._hb_ids.get(can_id)
        if node is not None:
            if protocol.decode_heartbeat(data) is None:
                self.frames_bad += 1
                return
            self.hb_rx[node] = self.hb_rx.get(node, 0) + 1
            return
        node = self._emcy_ids.get(can_id)
        if node is not None:
            decoded = protocol.decode_emcy(data)
            if decoded is None:
                self.frames_bad += 1
                return
            if decoded[0] != cia402.EMCY_NO_ERROR:
                self.emcy_count += 1
                self.fault(f"EMCY 0x{decoded[0]:04X} from node {node}")
            return
        if can_id in (protocol.SYNC_ID, *protocol.CMD_IDS, protocol.HEARTBEAT_BASE + protocol.CONTROLLER_NODE,
                      protocol.NMT_ID):
            return                     # our own traffic, seen on a shared bus
        self.frames_unknown += 1

    # -- commands from the runtime ----------------------------------------------------------
    def request_stop(self) -> None:
        """Graceful stop (SIGTERM/SIGINT, or the run's duration): ramp to zero, disable."""
        self.stop_requested = True

    def fault(self, reason: str) -> None:
        """Latch FAULT (e-stop, a lost node, EMCY, bad values); the first reason is kept."""
        if self.state == State.FAULT:
            return
        self.fault_reason = reason
        self._enter(State.FAULT, reason)

    @property
    def finished(self) -> bool:
        return self.state in (State.STOPPED, State.FAULT)

    def sync_frame(self, k: int):
        """SYNC(k), which the runtime sends before it hands over the frames that answer it."""
        self._expected = k & 0xFF
        return protocol.SYNC_ID, protocol.encode_sync(k)

    def _enter(self, state: State, why: str = "") -> None:
        self.events.append((self.k, "fault" if state == State.FAULT else "state",
                            f"{self.state.name} -> {state.name}" + (f": {why}" if why else "")))
        self.state = state
        self.k_state = self.k

    # -- one cycle --------------------------------------------------------------------------
    def cycle(self, k: int):
        """Cycle k (after SYNC(k) was sent and its frames collected).
        -> (frames to send, state sample tuple or None before RUNNING began)."""
        # cycles since the previous one: more than 1 when the loop owner skipped cycles after a
        # stall of this process (the runtime never bursts to catch up)
        self.gap = k - self.k
        self.k = k
        counter = k & 0xFF
        self._expected = (counter + 1) & 0xFF        # until sync_frame says which SYNC went out
        if self.hb_rx:
            for node in self.hb_rx:
                self.hb_seen[node] = k
            self.hb_rx.clear()
        sc = self.state_counter
        stale = 0
        if sc[0] == counter:
            self.last_fresh[0] = k
        else:
            stale = 1
        if sc[1] == counter:
            self.last_fresh[1] = k
        else:
            stale |= 2
        emg_fresh = self.emg_counter == counter
        if not emg_fresh:
            stale |= 4
        if stale and self.state >= _RUNNING:
            self.stale_inputs += 1
        self._supervise(k)

        # the EMG pipeline runs from the first EMG frame on (CONNECTING), not only in RUNNING
        emg = self.emg
        if emg_fresh:
            self.emg_last_fresh = k
            tau_e = emg.step(self.emg_raw[: self.n_emg], self.emg_lead_off)
            ok0, ok1 = emg.ok
            tau_e = (tau_e[0] if ok0 else 0.0, tau_e[1] if ok1 else 0.0)
            if self.emg_degraded and ok0 and ok1:
                self.emg_degraded = False
                self.events.append((k, "event", "EMG recovered: tau_e restored"))
            elif not self.emg_degraded and not (ok0 and ok1):
                self._emg_bad(k, "EMG channel " + ", ".join(
                    f"{m.name}: {STATUS_NAMES[s]}" for m, s in zip(self.cfg.emg.muscles, emg.status) if s))
            self.tau_e = tau_e
        else:
            if (self.emg_last_fresh is not None and k - self.emg_last_fresh > self.emg_stale_cycles
                    and not self.emg_degraded):
                self._emg_bad(k, f"EMG frames missing for {k - self.emg_last_fresh} cycles")
            if self.emg_degraded:
                self.tau_e = (0.0, 0.0)
            tau_e = self.tau_e
        state = self.state             # a bad channel faults here when configured so: act on it now

        frames = []
        if k >= self._hb_due:
            # due by the cycle count, not k % period: a stall that skips the cycle a heartbeat was
            # due in must not drop it (two skipped in a row tripped the drives' 250 ms consumer)
            self._hb_due = k + self.hb_period_cycles
            frames.append((protocol.HEARTBEAT_BASE + protocol.CONTROLLER_NODE,
                           protocol.encode_heartbeat(cia402.HB_OPERATIONAL)))
        if state < State.ENABLING:
            # NMT start, again every heartbeat period while connecting: a node that boots after
            # the first one (started after the controller, or power-cycled) would never start
            if state == State.CONNECTING and (k - self.k_state) % self.hb_period_cycles == 0:
                frames.append((protocol.NMT_ID, protocol.encode_nmt(cia402.NMT_START, 0)))
            self._commands(frames, 0.0, 0.0, cia402.CW_DISABLE_VOLTAGE, counter)
            return frames, None
        if state == State.ENABLING:
            for i in (0, 1):
                cw = _ENABLE_STEP.get(self.drive_state[i], cia402.CW_SHUTDOWN)
                frames.append((protocol.CMD_IDS[i], protocol.encode_command(0.0, cw, counter)))
            return frames, None
        if self.run_k0 is None:
            self._commands(frames, 0.0, 0.0, cia402.CW_QUICK_STOP, counter)
            return frames, None

        # RUNNING, STOPPING, STOPPED, FAULT after the run began: the law and a sample
        n = k - self.run_k0
        t = n * self.dt
        if state == _RUNNING:
            qd, dqd, ddqd = self.trajectory(t)
        else:                         # STOPPING and after: hold where the reference was
            qd, dqd, ddqd = self._frozen_reference()
        imp = self.impedance
        qe = (imp.qe[0], imp.qe[1])
        dqe = (imp.dqe[0], imp.dqe[1])
        ddqe = (imp.accel(0, tau_e[0]), imp.accel(1, tau_e[1]))
        q = (self.position[0], self.position[1])
        dq = (self.velocity[0], self.velocity[1])
        if stale & 3:
            # a joint whose frame is missing this cycle: its position carried on at its last
            # velocity over the missing cycles (held, a stale cycle read as a tracking error of
            # dq*dt, 1e-3 rad at 1 rad/s, and kicked the law for that cycle); the velocity is held
            lf, dt = self.last_fresh, self.dt
            q = tuple(q[i] + dq[i] * (k - lf[i]) * dt if stale & (1 << i) and lf[i] is not None else q[i]
                      for i in (0, 1))
        if state == _RUNNING or state == _STOPPING:
            u1, u2, xi1, xi2, dxi1, dxi2 = self.law.update(q, dq, (qd, dqd, ddqd, qe, dqe, ddqe), tau_e)
            if not (math.isfinite(u1) and math.isfinite(u2)):
                self.fault("the control law returned a non-finite torque")
                state = self.state
        else:
            u1 = u2 = xi1 = xi2 = dxi1 = dxi2 = 0.0
        imp.advance(0, tau_e[0])
        imp.advance(1, tau_e[1])
        T = self.T
        if state == _RUNNING:
            tau1, tau2, cw = actuator(u1, T[0]), actuator(u2, T[1]), cia402.CW_ENABLE_OPERATION
        elif state == _STOPPING:
            tau1, tau2, cw = actuator(u1, T[0]), actuator(u2, T[1]), cia402.CW_ENABLE_OPERATION
            if k - self.k_state >= self.hold_cycles:
                self._enter(State.STOPPED, "held, brakes engaged, drives disabled")
                tau1 = tau2 = 0.0
                cw = cia402.CW_SWITCH_ON          # disable operation: brake on, torque off
        elif state == _STOPPED:
            tau1 = tau2 = 0.0
            cw = cia402.CW_SWITCH_ON
        else:
            tau1 = tau2 = 0.0
            cw = cia402.CW_QUICK_STOP
        frames.append((protocol.CMD_IDS[0], protocol.encode_command(tau1, cw, counter)))
        frames.append((protocol.CMD_IDS[1], protocol.encode_command(tau2, cw, counter)))
        e, st = self._emg_e, self._emg_st
        sample = (t, n, q[0], q[1], dq[0], dq[1], qd[0], qd[1], dqd[0], dqd[1], ddqd[0], ddqd[1],
                  qe[0], qe[1], dqe[0], dqe[1], ddqe[0], ddqe[1], xi1, xi2, dxi1, dxi2,
                  tau_e[0], tau_e[1], u1, u2, tau1, tau2, e[0], e[1], st[0], st[1], stale, int(self.state))
        return frames, sample

    def _frozen_reference(self):
        """The reference at the cycle the stop began, at rest."""
        if self._frozen is None:
            qd, _, _ = self.trajectory((self.k_state - self.run_k0) * self.dt)
            self._frozen = (qd, (0.0, 0.0), (0.0, 0.0))
        return self._frozen

    def _commands(self, frames, tau1: float, tau2: float, cw: int, counter: int) -> None:
        frames.append((protocol.CMD_IDS[0], protocol.encode_command(actuator(tau1, self.T[0]), cw, counter)))
        frames.append((protocol.CMD_IDS[1], protocol.encode_command(actuator(tau2, self.T[1]), cw, counter)))

    def _emg_bad(self, k: int, why: str) -> None:
        if self.cfg.emg.on_bad_channel == "fault" and self.state == State.RUNNING:
            self.fault(why)
        else:
            self.emg_degraded = True
            self.events.append((k, "warning", f"{why}: tau_e degraded to 0"))

    def _supervise(self, k: int) -> None:
        """State transitions and the fault monitor for cycle k."""
        s = self.state
        if s == State.INIT:
            self._enter(State.CONNECTING, "waiting for heartbeats from nodes " + ", ".join(map(str, NODES)))
            return
        if s in (State.FAULT, State.STOPPED):
            return
        if s == State.CONNECTING:
            have_hb = all(n in self.hb_seen for n in NODES)
            have_frames = self.last_fresh[0] == k and self.last_fresh[1] == k and self.emg_counter == (k & 0xFF)
            if have_hb and have_frames:
                self._enter(State.ENABLING, "every node answers")
            elif k - self.k_state > self.connect_cycles:
                missing = [n for n in NODES if n not in self.hb_seen]
                self.fault(f"nodes {missing} never sent a heartbeat" if missing else "no cyclic frames from the nodes")
            return
        # a stall of this process as long as the stale limit: while it lasted nothing supervised
        # the drives, which held the last command; the frames after it are fresh, so the stale
        # check below cannot see it. At the limit itself (">="), so that a stall of exactly the
        # stale limit, which is also the drives' command timeout, has one outcome, not a race.
        if self.gap >= self.stale_cycles:
            self.fault(f"controller loop stalled for {self.gap} cycles (stale limit {self.stale_cycles})")
            return
        # heartbeat consumer (ENABLING onward). A node whose cyclic frames arrive is alive
        # whatever became of its heartbeats: on a lossy bus (10 % of frames lost, two heartbeats
        # in a row go missing 1 % of the time) only the nodes that really fell silent fault.
        for n in NODES:
            seen = self.hb_seen.get(n)
            if seen is not None and k - seen > self.hb_timeout_cycles:
                pdo = self.emg_last_fresh if n == protocol.EMG_NODE else self.last_fresh[n - 1]
                if pdo is None or k - pdo > self.hb_timeout_cycles:
                    self.fault(f"heartbeat of node {n} lost for {k - seen} cycles")
                    return
        for i in (0, 1):
            lf = self.last_fresh[i]
            if lf is None or k - lf > self.stale_cycles:
                self.fault(f"drive {i + 1} feedback stale for {k - (lf if lf is not None else self.k_state)} cycles")
                return
        if s == State.ENABLING:
            if all(d == DriveState.OPERATION_ENABLED for d in self.drive_state):
                self.run_k0 = k
                self._enter(State.RUNNING, "drives in Operation Enabled")
            elif k - self.k_state > self.enable_cycles:
                self.fault("drives did not reach Operation Enabled: "
                           + ", ".join(d.name for d in self.drive_state))
            return
        # RUNNING / STOPPING: limits and the drives' own state
        for i in (0, 1):
            if self.drive_state[i] != _OP_ENABLED:
                self.fault(f"drive {i + 1} left Operation Enabled ({self.drive_state[i].name})")
                return
            lo, hi = self.pos_lim[i]
            if not lo <= self.position[i] <= hi:
                self.fault(f"joint {i + 1} position {self.position[i]:.4f} rad outside [{lo:g}, {hi:g}]")
                return
            if abs(self.velocity[i]) > self.vel_lim[i]:
                self.fault(f"joint {i + 1} velocity {self.velocity[i]:.3f} rad/s beyond {self.vel_lim[i]:g}")
                return
        if s == State.RUNNING:
            if self.stop_requested or (self.run_cycles is not None and k - self.run_k0 >= self.run_cycles):
                self._enter(State.STOPPING, "stop requested" if self.stop_requested else "duration reached")


class _Pad:
    """Index a list of fewer than two items as two, padding with a constant."""

    __slots__ = ("items", "fill")

    def __init__(self, items, fill):
        self.items, self.fill = items, fill

    def __getitem__(self, i):
        return self.items[i] if i < len(self.items) else self.fill
