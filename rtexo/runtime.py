"""The loop owner: the controller's fixed-step cycle over a CAN bus, in realtime or lockstep.

realtime: absolute deadlines on the monotonic clock, k * dt from the start. Each cycle: wait
for the deadline; send SYNC(k); collect the nodes' frames until deadline + collect window; run
the node; send its frames; hand the sample to the sink; count. A wake-up later than a period
skips the missed cycles (k jumps; counted as overrun and skipped), never bursts to catch up.

lockstep: as fast as possible and deterministic: SYNC(k+1) only after cycle k is done, and the
frames of k are awaited (with a fault timeout); the nodes see exactly the frame sequence of the
in-process simulation, so the samples are bit-identical to ``rtexo simulate``.
"""
from __future__ import annotations

import gc
import math
import os
import time
from dataclasses import dataclass, field

from rtexo import protocol
from rtexo.config import Config
from rtexo.node import ControllerNode, State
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
        self.cycles = 0
        self.sync_k = array("q")          # cycle and monotonic time of every SYNC sent (latency),
        self.sync_t = array("d")          # of its answers complete (or the collect window closed)
        self.answers_t = array("d")       # and of its commands sent
        self.commands_t = array("d")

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
    """Runs a ControllerNode over a Transport until the node finishes (or fails)."""

    def __init__(self, cfg: Config, node: ControllerNode, transport: Transport, mode: str,
                 sink=None, on_window=None, on_event=None, stop=None, log=print, estop=None):
        if mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode {mode!r}: expected realtime or lockstep")
        self.cfg, self.node, self.tx, self.mode = cfg, node, transport, mode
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
        self.fault_at: float | None = None    # monotonic time the loop saw the node enter FAULT

    # -- helpers ----------------------------------------------------------------------------
    def _ingest_all(self) -> int:
        frames = self.tx.poll()
        ingest = self.node.ingest
        for can_id, data in frames:
            ingest(can_id, data)
        return len(frames)

    def _drain_events(self) -> None:
        ev = self.node.events
        while ev:
            k, kind, text = ev.popleft()
            if self.on_event is not None:
                self.on_event(k, kind, text)

    def _finish(self, k: int) -> None:
        """After STOPPED or FAULT: keep the bus alive a little so the drives hear it."""
        node, tx = self.node, self.tx
        for j in range(1, self.linger_cycles + 1):
            sync_id, sync = node.sync_frame(k + j)
            tx.send(sync_id, sync)
            time.sleep(self.dt)
            self._ingest_all()
            frames, _ = node.cycle(k + j)
            for can_id, data in frames:
                tx.send(can_id, data)
        self._drain_events()

    def _after_cycle(self, sample, frames, n_in: int, period, late: float, compute: float) -> bool:
        """Everything after the commands went out: telemetry (its cost is not in ``compute``),
        statistics, events, stop and e-stop requests, the 1 s window. -> True when finished."""
        node, stats = self.node, self.stats
        if sample is not None:
            if self.sink is not None:
                self.sink(sample)
            if sample[-2]:
                stats.window.stale += 1
                stats.stale += 1
        stats.add(period, late, compute)
        w = stats.window
        w.frames_in += n_in
        w.frames_out += len(frames) + 1
        if node.events:
            self._drain_events()
        if node.finished:
            if node.state == State.FAULT and self.fault_at is None:
                self.fault_at = time.monotonic()
            return True
        if self.stop is not None and self.stop():
            node.request_stop()
        if self.estop is not None:
            why = self.estop()
            if why is not None:
                node.fault(f"e-stop: {why}")
        if len(w.latency) >= self.per_window:
            summary = stats.roll()
            if self.on_window is not None:
                self.on_window(summary)
            gc.collect(0)
        return False

    # -- the loops --------------------------------------------------------------------------
    def run(self) -> int:
        """-> exit code: 0 stopped gracefully, 1 fault."""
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
        self._finish(k)
        return 0 if self.node.state == State.STOPPED else 1

    def _run_realtime(self) -> int:
        node, tx, stats, dt = self.node, self.tx, self.stats, self.dt
        collect = self.cfg.timing.collect_window_s
        spin = self.cfg.timing.spin_s if self.rt["sched_fifo"] else 0.0
        # poll the bus while the answers are due rather than sleep in select(): waking a halted
        # vCPU costs a KVM guest without halt-polling ~70 us a hop (docs/timing.md)
        poll_only = self.cfg.timing.collect_spin and self.rt["sched_fifo"]
        clock = time.monotonic
        t0 = clock() + 0.01
        k = 0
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
                if commands_out <= deadline + dt < ended:    # still busy after the commands
                    stats.overruns_after_cycle += 1
                    stats.window.overruns_after_cycle += 1
                missed = int(late // dt)
                k += missed
                stats.skipped += missed
                stats.overruns += 1
                stats.window.overruns += 1
                stats.window.skipped += missed
                deadline = t0 + k * dt
                late = now - deadline
            sync_id, sync = node.sync_frame(k)
            tx.send(sync_id, sync)
            timed = len(stats.sync_t) < stats.capacity
            if timed:
                stats.sync_k.append(k)
                stats.sync_t.append(now)
            period = None if last_sync is None else now - last_sync
            last_sync = now
            # collect until the window closes or the cycle's frames are complete
            until = deadline + collect
            counter = k & 0xFF
            n_in = 0
            while True:
                n_in += self._ingest_all()
                if node.emg_counter == counter and node.state_counter[0] == counter and node.state_counter[1] == counter:
                    break
                left = until - clock()
                if left <= 0:
                    break
                if not poll_only:
                    tx.wait(left)
            c0 = clock()
            frames, sample = node.cycle(k)
            for can_id, data in frames:
                tx.send(can_id, data)
            c1 = clock()                      # compute: frames in -> commands on the bus
            if timed:
                stats.answers_t.append(c0)
                stats.commands_t.append(c1)
            if self._after_cycle(sample, frames, n_in, period, late, c1 - c0):
                return k
            commands_out, ended = c1, clock()
            k += 1

    def _run_lockstep(self) -> int:
        node, tx = self.node, self.tx
        timeout = self.cfg.timing.lockstep_timeout_s
        clock = time.monotonic
        emg_hb = protocol.HEARTBEAT_BASE + protocol.EMG_NODE
        k = 0
        operational = False          # after NMT start went out, bursts end with the EMG frame
        last = None
        while True:
            sync_id, sync = node.sync_frame(k)
            now = clock()
            tx.send(sync_id, sync)
            period = None if last is None else now - last
            last = now
            counter = k & 0xFF
            until = now + timeout
            done = False
            n_in = 0
            while not done:
                for can_id, data in tx.poll():
                    node.ingest(can_id, data)
                    n_in += 1
                    if operational:
                        done = node.emg_counter == counter and can_id == protocol.EMG_ID
                    else:
                        done = can_id == emg_hb
                if done:
                    break
                left = until - clock()
                if left <= 0:
                    node.fault(f"lockstep: no complete answer to SYNC({k}) within {timeout:g} s")
                    break
                tx.wait(left)
            c0 = clock()
            frames, sample = node.cycle(k)
            for can_id, data in frames:
                tx.send(can_id, data)
                if can_id == protocol.NMT_ID:
                    operational = True
            c1 = clock()
            if self._after_cycle(sample, frames, n_in, period, 0.0, c1 - c0):
                return k
            k += 1
