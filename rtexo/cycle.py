"""One control cycle, CAN frames in to torque frames out: the cycle sequence, written once.

Every loop owner (rtexo/runtime.py in realtime and lockstep, the in-process simulation, the
tests, the benchmarks) runs a cycle k as

    for can_id, data in cycle.sync(k): send            # SYNC(k) opens cycle k
    for each frame received: cycle.receive(can_id, data)   # it belongs to cycle k
    cycle.complete(k)                                  # are all of cycle k's frames in?
    send(cycle.update(k))                              # read -> supervise -> estimate -> control -> write
    sample = cycle.sample()                            # the cycle's state sample, after the commands

and nothing else. ``update`` reads every hardware interface (rtexo/hardware), lets the
supervisor (rtexo/supervisor.py) move the state machine, runs the EMG estimator (rtexo/emg.py)
for tau_e, the controller (rtexo/control.py: reference, impedance filter, law, clamp) and writes
every drive's command. No clock, no I/O: only the frames and the cycle count, so the same frames
give bit-identical samples whatever carried them. Before the first cycle, ``boot(bus, epoch)``
configures and starts the devices (rtexo/master.py).
"""
from __future__ import annotations

from rtexo import fields, hardware
from rtexo.control import ControlChain
from rtexo.emg import STATUS_NAMES, EmgPipeline
from rtexo.hardware import cia402 as drive_kind
from rtexo.master import Master
from rtexo.supervisor import ENABLING, RUNNING, STOPPING, State, Supervisor, max_acceleration

_OPERATE = drive_kind.OPERATE


class Cycle:
    def __init__(self, cfg, controller: str = "jsic", duration: float | None = None):
        self.cfg = cfg
        self.controller = controller
        self.dt = dt = cfg.cycle.dt
        self.n = n = cfg.n_joints
        max_dv = max_acceleration(cfg) * dt
        self.drives = [hardware.make(cfg.device(j.drive), cfg, joint=i, max_step=2.0 * j.velocity_limit * dt,
                                     max_dv=max_dv) for i, j in enumerate(cfg.joints)]
        self.amplifiers = [hardware.make(d, cfg) for d in cfg.devices if hardware.role(d) == "emg"]
        self.amplifier = self.amplifiers[0] if self.amplifiers else None
        self.devices = (*self.drives, *self.amplifiers)
        self.supervisor = sup = Supervisor(cfg, self.drives, self.amplifiers, duration)
        for d in self.devices:
            d.on_fault = sup.fault
        self.chain = ControlChain(cfg, controller)
        muscles = cfg.emg.muscles
        self.muscle_names = tuple(m.name for m in muscles)
        self.emg = EmgPipeline(cfg.emg, cfg.joint_names) if muscles else None
        amp = self.amplifier
        order = tuple(amp.channels.index(m) for m in self.muscle_names) if amp is not None and muscles else ()
        self._emg_order = None if order == tuple(range(len(order))) else order
        self.emg_stale_cycles = max(1, int(round(cfg.safety.emg_stale_limit_s / dt)))
        self.tau_e = [0.0] * n
        self._zero = [0.0] * n
        self._emg_e = self.emg.e if self.emg else []
        self._emg_status = self.emg.status if self.emg else []
        self._emg_bit = 1 << n
        # the master's own services on the bus: boot, SYNC, TIME, heartbeat producer
        self.master = Master(cfg, self.devices)
        self.routes: dict = {}
        self.own_ids: frozenset = frozenset()
        self.state_fields, self.truth_fields = fields.for_config(cfg)
        self.k = -1
        self.gap = 1
        self.frames_in = self.frames_unknown = 0
        self.stale_inputs = 0
        # RUNNING cycles without fresh feedback whose missing answer came after the collect
        # window closed, before the next SYNC (late: the answer latency, the host); the rest of
        # stale_inputs were lost, or came later still
        self.stale_late = 0
        self._stale_k: int | None = None
        self._chain_k: int | None = None     # the last cycle the controller ran in (impedance filter)
        self._sample = None
        self._tau_e_held = self._zero

    # -- the loop owner's view --------------------------------------------------------------
    @property
    def state(self) -> State:
        return self.supervisor.state

    @property
    def finished(self) -> bool:
        return self.supervisor.finished

    @property
    def events(self):
        return self.supervisor.events

    @property
    def fault_reason(self) -> str | None:
        return self.supervisor.fault_reason

    @property
    def run_k0(self) -> int | None:
        return self.supervisor.run_k0

    def request_stop(self) -> None:
        self.supervisor.request_stop()

    def fault(self, reason: str) -> None:
        self.supervisor.fault(reason)

    def counters(self) -> dict:
        devs = self.devices
        return {"frames_in": self.frames_in, "frames_bad": sum(d.frames_bad for d in devs),
                "frames_unknown": self.frames_unknown, "frames_late": sum(d.frames_late for d in devs),
                "stale_cycles": self.stale_inputs, "stale_late_cycles": self.stale_late, "emcy": sum(d.emcy_count for d in devs),
                "final_state": self.state.name, "fault": self.supervisor.fault_reason,
                "run_k0": self.supervisor.run_k0}

    # -- boot -------------------------------------------------------------------------------
    def boot(self, bus, epoch_ns: int, log=print):
        """Configure and start the devices (the configuring NMT master), then route their frames
        by the mapping actually configured. -> the boot report."""
        report = self.master.boot(bus, epoch_ns, log)
        self.routes = {}
        own = set(self.master.own_ids())
        for d in self.devices:
            self.routes.update(d.routes())
            own.update(d.own_ids())
        self.own_ids = frozenset(own)
        return report

    # -- the sequence -----------------------------------------------------------------------
    def sync(self, k: int) -> list[tuple[int, bytes]]:
        """SYNC(k), with TIME before it when due: the frames that open cycle k; frames received
        from now on belong to it."""
        if self._stale_k is not None:
            # the previous stale cycle: its answers came after it closed (late) or never (lost)
            if any(d.late_k == self._stale_k for d in self.devices):
                self.stale_late += 1
            self._stale_k = None
        for d in self.devices:
            d.expect(k)
        self.supervisor.k = k             # a fault raised by a frame of cycle k is an event of k
        return self.master.sync_frames(k)

    def receive(self, can_id: int, data: bytes) -> None:
        """One received frame; malformed ones are counted by their interface and dropped."""
        self.frames_in += 1
        handler = self.routes.get(can_id)
        if handler is not None:
            handler(data)
        elif can_id not in self.own_ids:     # our own traffic, seen on a shared bus, is not unknown
            self.frames_unknown += 1

    def complete(self, k: int) -> bool:
        """All frames of cycle k are in: every TPDO due at SYNC(k), from every device."""
        for d in self.devices:
            if not d.complete(k):
                return False
        return True

    def update(self, k: int) -> list[tuple[int, bytes]]:
        """Cycle k after its frames were received -> the frames to send (the commands). The
        cycle's state sample is built by ``sample()``, after they went out."""
        # cycles since the previous one: more than 1 when the loop owner skipped cycles after a
        # stall of this process (it never bursts to catch up)
        self.gap = gap = k - self.k
        self.k = k
        stale = 0
        bit = 1
        for d in self.drives:
            d.read(k)
            if not d.fresh:
                stale |= bit
            bit <<= 1
        amp = self.amplifier
        if amp is not None:
            amp.read(k)
            if not amp.fresh:
                stale |= bit
        sup = self.supervisor
        if stale and sup.state >= RUNNING:
            self.stale_inputs += 1
            self._stale_k = k
        sup.update(k, gap)
        tau_e = self._estimate(k, amp)
        state = sup.state                  # a bad channel faults here when configured so: act on it now

        frames = []
        heartbeat = self.master.heartbeat(k)
        if heartbeat is not None:
            frames.append(heartbeat)
        run_k0 = sup.run_k0
        if state <= ENABLING or run_k0 is None:
            command = sup.drive_command(k)
            for d in self.drives:
                frames.append(d.write(k, command, 0.0))
            self._sample = None
            return frames

        # RUNNING, STOPPING, STOPPED, FAULT after the run began: the controller and a sample
        chain, dt = self.chain, self.dt
        if self._chain_k is not None:
            chain.advance(self._tau_e_held, (k - self._chain_k) * dt)
        self._chain_k, self._tau_e_held = k, tau_e
        n_run = k - run_k0
        t = n_run * dt
        ref = chain.reference(t, None if state == RUNNING else (sup.k_state - run_k0) * dt, tau_e)
        drives = self.drives
        # a joint whose frame is missing this cycle: carried on at its last velocity
        q = [d.position if d.fresh or d.last_fresh is None else d.position + d.velocity * (k - d.last_fresh) * dt
             for d in drives]
        dq = [d.velocity for d in drives]
        if state == RUNNING or state == STOPPING:
            u, xi, dxi = chain.update(q, dq, ref, tau_e, gap * dt)
            for x in u:
                if x - x != 0.0:                   # NaN or an infinity
                    sup.fault("the control law returned a non-finite torque")
                    break
        else:
            u = xi = dxi = self._zero
        command = sup.drive_command(k)
        tau = chain.clamp(u) if command == _OPERATE else self._zero
        for d, x in zip(drives, tau):
            frames.append(d.write(k, command, x))
        self._sample = (t, n_run, q, dq, ref, xi, dxi, tau_e, u, tau, stale)
        return frames

    def sample(self):
        """The state sample of the last cycle (rtexo/fields.py: state_fields), or None before
        RUNNING began: built after the commands went out, off the frames-in to commands-out path."""
        s = self._sample
        if s is None:
            return None
        t, n_run, q, dq, ref, xi, dxi, tau_e, u, tau, stale = s
        return (t, n_run, *q, *dq, *ref.qd, *ref.dqd, *ref.ddqd, *ref.qe, *ref.dqe, *ref.ddqe, *xi, *dxi,
                *tau_e, *u, *tau, *self._emg_e, *self._emg_status, stale, int(self.supervisor.state))

    def _estimate(self, k: int, amp) -> list:
        """tau_e of this cycle from the EMG (the pipeline runs from the first EMG frame on, in
        every state); a bad or missing channel degrades it to 0 (or faults, by config)."""
        emg, sup = self.emg, self.supervisor
        if emg is None:
            return self.tau_e
        if amp.fresh:
            samples = amp.samples()
            if self._emg_order is not None:
                samples = [samples[c] for c in self._emg_order]
            tau_e = emg.step(samples, amp.lead_off)
            ok = emg.ok
            if not all(ok):
                tau_e = [x if good else 0.0 for x, good in zip(tau_e, ok)]
                if not sup.emg_degraded:
                    sup.emg_bad(k, "EMG channel " + ", ".join(
                        f"{name}: {STATUS_NAMES[s]}" for name, s in zip(self.muscle_names, emg.status) if s))
            elif sup.emg_degraded:
                sup.emg_recovered(k)
            self.tau_e = tau_e
            return tau_e
        lf = amp.last_fresh
        if lf is not None and k - lf > self.emg_stale_cycles and not sup.emg_degraded:
            sup.emg_bad(k, f"EMG frames missing for {k - lf} cycles")
        if sup.emg_degraded:
            self.tau_e = self._zero
        return self.tau_e
