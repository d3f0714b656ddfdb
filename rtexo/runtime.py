"""The loop owner: the controller's fixed-step cycle over a CAN bus, in realtime or lockstep.
It moves frames and time; the cycle itself (rtexo/cycle.py) is written once and is the same in
both modes and in the in-process simulation.

realtime: absolute deadlines on the monotonic clock, k * dt from the start. Each cycle: wait
for the deadline; send SYNC(k); collect the devices' frames until deadline + collect window (or
until they are complete); run the cycle; send its frames; hand the sample to the sink; count. A
wake-up later than a period skips the missed cycles (k jumps; counted as overrun and skipped),
never bursts to catch up.

lockstep: as fast as possible and deterministic: SYNC(k+1) only after cycle k is done, and the
frames of k are awaited (with a fault timeout); the devices see exactly the frame sequence of
the in-process simulation (which is this loop over sim_plant's in-process bus), so the samples
are bit-identical to ``rtexo simulate``.
"""
from __future__ import annotations

import gc
import math
import os
import time
from dataclasses import dataclass, field

from rtexo.config import Config
from rtexo.cycle import Cycle
from rtexo.stall_log import StallLog
from rtexo.supervisor import State
from rtexo.transport import Transport


@dataclass
class Window:
    """One statistics window (default: one second of cycles)."""
    period: list = field(default_factory=list)
    latency: list = field(default_factory=list)
    compute: list = field(default_factory=list)
    overruns: int = 0
    overruns_after_cycle: int = 0
    skipped: int = 0
    stale: int = 0
    frames_in: int = 0
    frames_out: int = 0


def _summary(values: list) -> dict:
    """min / mean / p50 / p99 / max; a percentile is the nearest rank (no interpolation)."""
    if not values:
        return {"min": None, "mean": None, "p50": None, "p99": None, "max": None}
    s = sorted(values)
    rank = lambda q: s[min(len(s) - 1, max(0, int(math.ceil(q * len(s))) - 1))]  # noqa: E731
    return {"min": s[0], "mean": sum(s) / len(s), "p50": rank(0.5), "p99": rank(0.99), "max": s[-1]}


class LoopStats:
    """Per-window and whole-run loop statistics (seconds inside, microseconds in reports)."""

    def __init__(self, capacity: int):
        from array import array
        self.capacity = capacity
        self.period = array("d")
        self.latency = array("d")
        self.compute = array("d")
        self.window = Window()
        self.overruns = self.skipped = self.stale = 0
        # overruns the loop caused itself: the previous cycle's work after its commands
        # (telemetry, recording, statistics) still ran when this cycle was due. The rest are
        # late wake-ups from sleep (the scheduler, the host).
        self.overruns_after_cycle = 0
        self.after_cycle_k = array("q")   # the cycles whose work after the commands overran
        self.cycles = 0
        self.sync_k = array("q")          # cycle and monotonic time of every SYNC sent (latency),
        self.sync_t = array("d")          # of its answers complete (or the collect window closed)
        self.answers_t = array("d")       # and of its commands sent; between the two, when
        self.updated_t = array("d")       # Cycle.update returned (compute's parts: the update
        self.commands_t = array("d")      # and the send of its frames, the bus's system call)

    def add(self, period: float | None, latency: float, compute: float) -> None:
        self.cycles += 1
        w = self.window
        if period is not None:
            w.period.append(period)
            if len(self.period) < self.capacity:
                self.period.append(period)
        w.latency.append(latency)
        w.compute.append(compute)
        if len(self.latency) < self.capacity:
            self.latency.append(latency)
            self.compute.append(compute)

    def roll(self) -> dict:
        """Close the window: -> its summary (microseconds)."""
        w, self.window = self.window, Window()
        us = lambda d: {k: (None if v is None else round(v * 1e6, 2)) for k, v in d.items()}  # noqa: E731
        return {"cycles": len(w.latency), "period_us": us(_summary(w.period)),
                "latency_us": us(_summary(w.latency)), "compute_us": us(_summary(w.compute)),
                "overruns": w.overruns, "overruns_after_cycle": w.overruns_after_cycle, "skipped": w.skipped,
                "stale": w.stale, "frames_in": w.frames_in, "frames_out": w.frames_out}

    def run_summary(self) -> dict:
        us = lambda d: {k: (None if v is None else round(v * 1e6, 2)) for k, v in d.items()}  # noqa: E731
        late = sum(1 for v in self.latency if v > 500e-6)
        return {"cycles": self.cycles, "period_us": us(_summary(list(self.period))),
                "latency_us": us(_summary(list(self.latency))), "compute_us": us(_summary(list(self.compute))),
                "compute_update_us": us(_summary([u - a for a, u in zip(self.answers_t, self.updated_t)])),
                "compute_send_us": us(_summary([c - u for u, c in zip(self.updated_t, self.commands_t)])),
                "overruns": self.overruns, "overruns_after_cycle": self.overruns_after_cycle,
                "skipped": self.skipped, "stale_cycles": self.stale, "late_500us": late}


def configure_realtime(cfg: Config, log) -> dict:
    """SCHED_FIFO, mlockall and CPU affinity when permitted, each with a clear log line when not."""
    t = cfg.timing
    got = {"sched_fifo": False, "mlockall": False, "affinity": None}
    if t.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(t.cpu_affinity))
            got["affinity"] = sorted(t.cpu_affinity)
        except (OSError, ValueError) as exc:
            log(f"CPU affinity {list(t.cpu_affinity)} not set: {exc}")
    if t.sched_fifo_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(t.sched_fifo_priority))
            got["sched_fifo"] = True
            # the writer thread (rtexo.background) takes the GIL a few times a second: at
            # SCHED_OTHER a CPU-bound neighbour could preempt it while it holds the GIL and keep
            # the loop waiting (priority inversion); at SCHED_FIFO 1 it runs at once, below the loop
            from rtexo import background
            background.realtime(1)
        except (PermissionError, OSError, AttributeError) as exc:
            log(f"SCHED_FIFO {t.sched_fifo_priority} not permitted ({exc}); running SCHED_OTHER, "
                "expect a worse tail (docs/timing.md)")
    if t.mlockall:
        try:
            import ctypes
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(3) != 0:        # MCL_CURRENT | MCL_FUTURE
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            got["mlockall"] = True
        except OSError as exc:
            log(f"mlockall not permitted ({exc}); pages may fault in the loop")
    return got


class ControllerLoop:
    """Runs a Cycle over a Transport until the supervisor finishes (or fails)."""

    def __init__(self, cfg: Config, cycle: Cycle, transport: Transport, mode: str,
                 sink=None, on_window=None, on_event=None, stop=None, log=print, estop=None, linger: bool = True,
                 tick=None):
        if mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode {mode!r}: expected realtime or lockstep")
        self.cfg, self.cycle, self.tx, self.mode = cfg, cycle, transport, mode
        self.linger = linger                  # after the end, keep the bus alive (services; not simulate)
        self.tick = tick                      # tick(monotonic now) from every cycle's tail (a watchdog)
        self._stale = cycle.state_fields.index("stale")
        self.sink = sink                      # sink(sample) for each recorded sample
        self.on_window = on_window            # on_window(summary dict) once per second
        self.on_event = on_event              # on_event(k, kind, text)
        self.stop = stop                      # stop() -> True requests the graceful stop
        self.estop = estop                    # estop() -> reason text once an e-stop arrived
        self.log = log
        self.dt = cfg.cycle.dt
        self.stats = LoopStats(capacity=10_000_000)
        self.rt = {"sched_fifo": False, "mlockall": False, "affinity": None}
        self.linger_cycles = max(1, int(round(cfg.safety.fault_linger_s / self.dt)))
        self.per_window = int(round(1.0 / self.dt))
        self.fault_at: float | None = None    # monotonic time the loop saw the cycle enter FAULT
        self.events: list = []                # (k, kind, text) of every event, in order
        self.epoch_ns: int | None = None      # the wall clock (Unix ns) of cycle 0
        self._t0 = 0.0
        self.boot_report = None
        self.boot_s: float | None = None
        self.stall_log = StallLog("rtexo")

    # -- helpers ----------------------------------------------------------------------------
    def _ingest_all(self) -> int:
        frames = self.tx.poll()
        receive = self.cycle.receive
        for can_id, data in frames:
            receive(can_id, data)
        return len(frames)

    def _drain_events(self) -> None:
        ev = self.cycle.events
        while ev:
            event = ev.popleft()
            self.events.append(event)
            if self.on_event is not None:
                self.on_event(*event)

    def _finish(self, k: int) -> None:
        """After STOPPED or FAULT: keep the bus alive a little so the drives hear it."""
        cycle, tx = self.cycle, self.tx
        for j in range(1, self.linger_cycles + 1 if self.linger else 1):
            for can_id, data in cycle.sync(k + j):
                tx.send(can_id, data)
            time.sleep(self.dt)
            self._ingest_all()
            tx.send_many(cycle.update(k + j))
        self._drain_events()

    def _after_cycle(self, sample, frames, n_in: int, period, late: float, compute: float) -> bool:
        """Everything after the commands went out: telemetry (its cost is not in ``compute``),
        statistics, events, stop and e-stop requests, the 1 s window. -> True when finished."""
        cycle, stats = self.cycle, self.stats
        if sample is not None:
            if self.sink is not None:
                self.sink(sample)
            if sample[self._stale]:
                stats.window.stale += 1
                stats.stale += 1
        stats.add(period, late, compute)
        w = stats.window
        w.frames_in += n_in
        w.frames_out += len(frames) + 1
        if cycle.events:
            self._drain_events()
        if cycle.finished:
            if cycle.state == State.FAULT and self.fault_at is None:
                self.fault_at = time.monotonic()
            return True
        if self.stop is not None and self.stop():
            cycle.request_stop()
        if self.estop is not None:
            why = self.estop()
            if why is not None:
                cycle.fault(f"e-stop: {why}")
        if len(w.latency) >= self.per_window:
            self.stall_log.flush()
            summary = stats.roll()
            if self.on_window is not None:
                self.on_window(summary)
            gc.collect(0)
        if self.tick is not None:
            self.tick(time.monotonic())
        return False

    # -- the loops --------------------------------------------------------------------------
    def boot(self) -> bool:
        """The configuring master's boot, before the first cycle: the devices are configured over
        SDO and started. In realtime the network time of cycle 0 is ``timing.boot_budget_s``
        ahead (written to the devices at boot, so it is chosen before); a boot that takes longer
        starts the loop at the cycle the clock has reached. -> False on a boot failure (the
        cycle's fault holds the one-line reason)."""
        from rtexo.fieldbus.master import BootError
        from rtexo.fieldbus.od import FieldbusConfigError
        budget = self.cfg.timing.boot_budget_s if self.mode == "realtime" else 0.0
        self.epoch_ns = time.time_ns() + int(budget * 1e9)
        self._t0 = time.monotonic() + budget
        t = time.monotonic()
        try:
            self.boot_report = self.cycle.boot(self.tx.bus, self.epoch_ns, self.log)
        except (BootError, FieldbusConfigError) as exc:
            reason = str(exc)
            self.cycle.fault(reason if reason.startswith("boot") else f"boot: {reason}")
            self._drain_events()
            return False
        self.boot_s = time.monotonic() - t
        return True

    def run(self) -> int:
        """-> exit code: 0 stopped gracefully, 1 fault (the boot's included)."""
        if not self.boot():
            return 1
        if self.mode == "realtime":
            self.rt = configure_realtime(self.cfg, self.log)
        # start-up objects move to the permanent generation; the loop creates no reference
        # cycles, so the automatic collector is off while it runs and a young-generation pass is
        # made once a second in the slack after a cycle (a safety net that costs microseconds)
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            k = self._run_realtime() if self.mode == "realtime" else self._run_lockstep()
        finally:
            gc.enable()
            gc.unfreeze()
            self.stall_log.flush()
        self._finish(k)
        return 0 if self.cycle.state == State.STOPPED else 1

    def _run_realtime(self) -> int:
        cycle, tx, stats, dt = self.cycle, self.tx, self.stats, self.dt
        collect = self.cfg.timing.collect_window_s
        spin = self.cfg.timing.spin_s if self.rt["sched_fifo"] else 0.0
        # poll the bus while the answers are due rather than sleep in select(): waking a halted
        # vCPU costs a KVM guest without halt-polling ~70 us a hop (docs/timing.md)
        poll_only = self.cfg.timing.collect_spin and self.rt["sched_fifo"]
        # ... bounded: a plant sharing this CPU at a lower priority could not answer while we spin
        collect_spin = min(collect, self.cfg.timing.collect_spin_s)
        clock = time.monotonic
        t0 = self._t0                          # the monotonic time of cycle 0 (the network epoch)
        k = max(0, math.ceil((clock() + 0.001 - t0) / dt))
        last_sync = None
        commands_out = ended = 0.0            # the previous cycle: commands sent, work done
        while True:
            deadline = t0 + k * dt
            now = clock()
            if deadline - now > spin:
                time.sleep(deadline - now - spin)
            while clock() < deadline:
                pass
            now = clock()
            late = now - deadline
            if late > dt:                                    # skip, never burst
                self.stall_log.note(now, late)
                if commands_out <= deadline + dt < ended:    # still busy after the commands
                    stats.overruns_after_cycle += 1
                    stats.window.overruns_after_cycle += 1
                    if len(stats.after_cycle_k) < 10_000:
                        stats.after_cycle_k.append(k - 1)       # the cycle whose tail ran late
                missed = int(late // dt)
                k += missed
                stats.skipped += missed
                stats.overruns += 1
                stats.window.overruns += 1
                stats.window.skipped += missed
                deadline = t0 + k * dt
                late = now - deadline
            # what arrived after the last cycle closed belongs to it (late TPDOs are counted and
            # dropped, heartbeats and EMCY still count), not to the cycle this SYNC opens
            self._ingest_all()
            tx.send_many(cycle.sync(k))
            timed = len(stats.sync_t) < stats.capacity
            if timed:
                stats.sync_k.append(k)
                stats.sync_t.append(now)
            period = None if last_sync is None else now - last_sync
            last_sync = now
            # collect until the window closes or the cycle's frames are complete
            until = deadline + collect
            spin_until = deadline + collect_spin if poll_only else deadline
            n_in = 0
            complete = cycle.complete
            while True:
                n_in += self._ingest_all()
                if complete(k):
                    break
                t = clock()
                left = until - t
                if left <= 0:
                    break
                if t >= spin_until:
                    tx.wait(left)
            c0 = clock()
            frames = cycle.update(k)
            cu = clock()
            tx.send_many(frames)
            c1 = clock()                      # compute: frames in -> commands on the bus
            sample = cycle.sample()
            if timed:
                stats.answers_t.append(c0)
                stats.updated_t.append(cu)
                stats.commands_t.append(c1)
            if self._after_cycle(sample, frames, n_in, period, late, c1 - c0):
                return k
            commands_out, ended = c1, clock()
            k += 1

    def _run_lockstep(self) -> int:
        cycle, tx = self.cycle, self.tx
        timeout = self.cfg.timing.lockstep_timeout_s
        clock = time.monotonic
        receive, complete, update = cycle.receive, cycle.complete, cycle.update
        k = 0
        last = None
        while True:
            now = clock()
            tx.send_many(cycle.sync(k))
            period = None if last is None else now - last
            last = now
            until = now + timeout
            n_in = 0
            while True:
                for can_id, data in tx.poll():
                    receive(can_id, data)
                    n_in += 1
                if complete(k):
                    break
                left = until - clock()
                if left <= 0:
                    cycle.fault(f"lockstep: no complete answer to SYNC({k}) within {timeout:g} s")
                    break
                tx.wait(left)
            c0 = clock()
            frames = update(k)
            tx.send_many(frames)
            c1 = clock()
            sample = cycle.sample()
            if self._after_cycle(sample, frames, n_in, period, 0.0, c1 - c0):
                return k
            k += 1
