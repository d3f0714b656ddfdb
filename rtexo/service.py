"""``rtexo run``: the controller as a service on a CAN bus (the CAN master).

Opens the bus, builds the controller's cycle (rtexo/cycle.py), hands both to the loop owner
(rtexo/runtime.py), optionally records its own MCAP. SIGTERM/SIGINT stop it gracefully (hold,
brakes, exit 0); a fault makes it command zero torque and quick stop, then exit 1.

Logs (rtexo/logs.py): one line per event with its cycle k and the controller state, at the
event's priority (a FAULT err, a degraded EMG channel or a second with overruns warning, a
state change notice), and the per-second loop statistics (info); text or JSON lines.

systemd (rtexo/sdnotify.py; no-ops unless started with $NOTIFY_SOCKET): READY=1 when the loop
reaches RUNNING, STATUS= once per statistics window, STOPPING=1 when it leaves RUNNING (a stop or
a fault: systemd's watchdog ends there, and the stop timeout covers the linger and the MCAP),
WATCHDOG=1 from the tail of the cycles at most every WatchdogSec/2, so a loop that stops cycling
stops the pings (docs/operations.md).
"""
from __future__ import annotations

import json
import logging
import os
import re
import signal
import time
from pathlib import Path

from typing import TYPE_CHECKING

from rtexo import compiled
from rtexo.logs import log_event, setup_logging
from rtexo.sdnotify import Notifier

if TYPE_CHECKING:                # the loop's modules load in run_controller: expand_path is for tools too
    from rtexo.config import Config
    from rtexo.cycle import Cycle
    from rtexo.runtime import ControllerLoop


class TelemetryUnavailable(RuntimeError):
    pass


class RecordPathError(ValueError):
    pass


def expand_path(pattern: str, now: float | None = None) -> str:
    """A recording path with its strftime fields (``out/run-%Y%m%d-%H%M%S.mcap``) filled in from
    the local time ``now`` (default: now), so every start of a service writes its own file;
    ``%%`` is a literal %. When the expanded name exists already (two starts in one second),
    ``-2``, ``-3``, ... go before the suffix. A path without ``%`` is used as it is."""
    if "%" not in pattern:
        return pattern
    path = Path(time.strftime(pattern, time.localtime(now)))
    n, candidate = 1, path
    while candidate.exists() or candidate.with_name(candidate.name + ".samples").exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return str(candidate)


# the loop's own messages are info, but for its refused real-time set-up (rtexo/runtime.py)
_LOOP_WARNING = re.compile(r"\bnot (permitted|set)\b")
# a state event's text (rtexo/supervisor.py): "<from> -> <to>[: why]"
_TRANSITION = re.compile(r"^[A-Z_]+ -> ([A-Z_]+)\b")


def run_controller(cfg: Config, *, bus: str | None, mode: str, controller: str, duration: float | None,
                   record: str | None, stats_path: str | None, quiet: bool = False,
                   telemetry: bool = True, zenoh_config: str | None = None, zenoh_listen: str | None = None,
                   wait_subscriber_s: float = 0.0, can_log: str | None = None, log_format: str = "text") -> int:
    """Run the controller until it stops (exit code 0) or faults (1). ``quiet``: faults only."""
    from rtexo.buses import open_configured, parse_bus
    from rtexo.cycle import Cycle
    from rtexo.runtime import ControllerLoop
    from rtexo.supervisor import State
    from rtexo.transport import Transport
    interface, channel = parse_bus(bus) if bus else (cfg.bus.interface, cfg.bus.channel)
    # the log lines are written by the writer thread (rtexo.background): the loop never waits on stderr
    setup_logging(log_format, logging.ERROR if quiet else logging.INFO, program="rtexo", background=True)
    logger = logging.getLogger("rtexo.controller")

    def log(msg: str) -> None:
        logger.log(logging.WARNING if _LOOP_WARNING.search(msg) else logging.INFO, msg)

    cycle = Cycle(cfg, controller, duration=duration)
    if record:                                            # an unwritable --record is a usage error
        record = expand_path(record)
        target = Path(record)
        if target.is_dir() or not target.parent.is_dir() or not os.access(target.parent, os.W_OK):
            raise RecordPathError(f"--record {record}: not a writable file path")
    transport = Transport(open_configured(cfg, bus))      # bus first: its errors leave nothing open
    tele = None
    if telemetry:
        from rtexo.telemetry import ControllerTelemetry, open_session
        try:
            session = open_session("controller", zenoh_config, listen=[zenoh_listen] if zenoh_listen else None)
        except Exception as exc:
            transport.close()
            raise TelemetryUnavailable(f"zenoh session could not open ({exc}); use --zenoh-listen "
                                       "tcp/127.0.0.1:PORT for another port, or --no-telemetry") from None
        tele = ControllerTelemetry(session, cfg.robot.name, fields=cycle.state_fields, lossless=mode == "lockstep")
        if wait_subscriber_s > 0:
            # a rehearsal starts its recorder first; wait for it so the first cycle is recorded too
            until = time.monotonic() + wait_subscriber_s
            while not tele.has_subscriber() and time.monotonic() < until:
                time.sleep(0.01)
            if not tele.has_subscriber():
                logger.warning(f"no telemetry subscriber after {wait_subscriber_s:g} s: starting without one")
    writer = None
    meta = {"process": "rtexo run", "controller": controller, "mode": mode,
            "config": str(Path(cfg.source).resolve()), "dt": cfg.cycle.dt, "bus": f"{interface}:{channel}"}
    if record:
        # the loop appends fixed-size binary records (about 1 us a sample); the MCAP is made after
        from rtexo.recording import SampleLog
        writer = SampleLog(record + ".samples", cycle.state_fields)
    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    notifier = Notifier.from_environment()
    watchdog = notifier.watchdog()
    notified = {"ready": False, "stopping": False}
    windows = []
    loop: ControllerLoop

    def on_window(w: dict) -> None:
        state, t = cycle.state.name, _run_time(cycle, cfg)
        if tele is not None:
            # the recorder and the live view stamp the stream with the controller's own clock
            w = dict(w, state=state, t=t, put_max_us=tele.window_roll(), epoch_ns=loop.epoch_ns,
                     run_k0=cycle.supervisor.run_k0, dt=cfg.cycle.dt)
            tele.timing(w)
        windows.append(w)
        p, lat, comp = w["period_us"], w["latency_us"], w["compute_us"]
        log_event(logger, "stats",
                  f"{state:<9} t={t:7.2f} s  period p99 {p['p99']} us max {p['max']} us  "
                  f"latency p99 {lat['p99']} us  compute p99 {comp['p99']} us  overruns {w['overruns']}  "
                  f"skipped {w['skipped']}  stale {w['stale']}  frames in {w['frames_in']} out {w['frames_out']}",
                  k=cycle.k, state=state, t=round(t, 3), period_p99_us=p["p99"], period_max_us=p["max"],
                  latency_p99_us=lat["p99"], compute_p99_us=comp["p99"], overruns=w["overruns"],
                  skipped=w["skipped"], stale=w["stale"])
        if w["overruns"]:
            log_event(logger, "warning",
                      f"{w['overruns']} overrun{'s' if w['overruns'] > 1 else ''} in the last second "
                      f"({w['skipped']} cycles skipped, {w['overruns_after_cycle']} after the loop's own work; "
                      f"period max {p['max']} us)", k=cycle.k, state=state, overruns=w["overruns"],
                      skipped=w["skipped"])
        notifier.status(f"{state} t={t:.1f} s period p99 {p['p99']} us overruns {w['overruns']} "
                        f"stale {w['stale']}")

    def on_event(k: int, kind: str, text: str) -> None:
        to = _TRANSITION.match(text) if kind in ("state", "fault") else None
        state = to.group(1) if to else cycle.state.name
        log_event(logger, kind, text, k=k, state=state)
        if tele is not None:
            tele.event(k, kind, text, _run_time(cycle, cfg))
        if writer is not None:
            writer.add_event((k, kind, text))
        if to is None:
            return
        if state == "RUNNING" and not notified["ready"]:
            notified["ready"] = True
            notifier.ready(f"RUNNING at cycle {k}")
        elif state in ("STOPPING", "STOPPED", "FAULT") and not notified["stopping"]:
            notified["stopping"] = True
            notifier.stopping(f"{state} at cycle {k}: {text}")

    sinks = [f for f in (writer.add if writer else None, tele.state.add if tele else None) if f is not None]
    if len(sinks) == 2:
        first, second = sinks

        def sink(sample):
            first(sample)
            second(sample)
    else:
        sink = sinks[0] if sinks else None
    loop = ControllerLoop(cfg, cycle, transport, mode, sink=sink, on_window=on_window, on_event=on_event,
                          stop=lambda: stop["now"], log=log, estop=tele.poll_estop if tele else None,
                          tick=watchdog.tick if watchdog.enabled else None)
    logger.info(f"{controller} on {interface}:{channel}, {mode}, "
                + (f"{duration:g} s" if duration is not None else "until stopped")
                + (f"; recording to {record}" if record else "")
                + (f"; systemd watchdog every {watchdog.interval:g} s" if watchdog.enabled else "")
                + f"; {compiled.summary()}")
    tracer = _can_trace(cfg, interface, channel, can_log, log) if can_log else None
    wall0, cpu0 = time.monotonic(), time.process_time()
    try:
        loop.run()
    finally:
        wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
        if not notified["stopping"]:               # a boot failure, or an exception in the loop
            notified["stopping"] = True
            notifier.stopping(f"{cycle.state.name}: the loop ended")
        if tracer is not None:
            _stop_trace(tracer, can_log, log)
        transport.close()
        if tele is not None:
            tele.close()
        if writer is not None:
            writer.close()
            from rtexo.recording import log_to_mcap
            meta["counters"] = cycle.counters()
            meta["epoch_ns"] = loop.epoch_ns
            n = log_to_mcap(record + ".samples", record, meta, cfg.robot.name, kind="state", epoch_ns=loop.epoch_ns)
            logger.info(f"recorded {n} samples to {record}")
    summary = loop.stats.run_summary()
    counters = cycle.counters()
    summary.update({"mode": mode, "controller": controller, "final_state": counters["final_state"],
                    "fault": counters["fault"], "frames_in": counters["frames_in"], "frames_bad": counters["frames_bad"],
                    "frames_unknown": counters["frames_unknown"], "frames_late": counters["frames_late"],
                    "stale_inputs": counters["stale_cycles"], "stale_late_cycles": counters["stale_late_cycles"],
                    "send_errors": transport.send_errors, "realtime": loop.rt, "run_k0": counters["run_k0"],
                    "epoch_ns": loop.epoch_ns, "boot_s": loop.boot_s, "record": record,
                    "publish": tele.put_stats() if tele else None,
                    "cpu_percent": round(100.0 * cpu / wall, 2) if wall > 0 else None,
                    "estop_at": tele.estop_at if tele else None,
                    "fault_at": loop.fault_at,
                    "watchdog_pings": watchdog.pings, "notify_errors": notifier.errors,
                    "windows": windows})
    notifier.close()
    if tele is not None:
        try:
            tele.session.close()
        except Exception:
            pass
    if stats_path:
        Path(stats_path).write_text(json.dumps(summary, indent=1))
        import numpy as np
        np.save(stats_path + ".latency.npy", np.frombuffer(loop.stats.latency, dtype=np.float64))
        np.save(stats_path + ".compute.npy", np.frombuffer(loop.stats.compute, dtype=np.float64))
        st = loop.stats                 # k, SYNC sent, its answers in, commands out (monotonic s)
        np.save(stats_path + ".sync.npy", np.c_[np.frombuffer(st.sync_k, dtype=np.int64).astype(float),
                                                 np.frombuffer(st.sync_t, dtype=np.float64),
                                                 np.frombuffer(st.answers_t, dtype=np.float64),
                                                 np.frombuffer(st.commands_t, dtype=np.float64)])
    lat = summary["latency_us"]
    logger.info(f"{cycle.state.name}: {summary['cycles']} cycles, latency p99 {lat['p99']} us max {lat['max']} us, "
                f"overruns {summary['overruns']}, skipped {summary['skipped']}, stale {summary['stale_cycles']}"
                + (f"; fault: {counters['fault']}" if counters["fault"] else ""),
                extra={"k": cycle.k, "state": cycle.state.name})
    from rtexo import background
    background.drain()                    # every queued line and record is out before the process goes on
    return 0 if cycle.state == State.STOPPED else 1


def _run_time(cycle: Cycle, cfg: Config) -> float:
    run_k0 = cycle.supervisor.run_k0
    return 0.0 if run_k0 is None else (cycle.k - run_k0) * cfg.cycle.dt


def _can_trace(cfg: Config, interface: str, channel: str, path: str, log):
    """``--can-log FILE``: python-can's own logger (``python -m can.logger``) on the same bus, as
    a process of its own, so the trace costs the 1 kHz loop nothing; the format follows the file
    name (.blf, .asc, .log: candump's, .csv, ...). It starts before the boot, so the trace has it."""
    import subprocess
    import sys
    cmd = [sys.executable, "-m", "can.logger", "-i", interface, "-c", channel, "-f", path]
    if interface not in ("udp_loopback", "virtual"):
        cmd += ["-b", str(cfg.bus.bitrate)]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    time.sleep(0.5)                      # the logger's bus is open before the boot's first frame
    if proc.poll() is not None:
        raise RecordPathError(f"--can-log {path}: python-can's logger did not start: "
                              f"{(proc.stderr.read() or b'').decode(errors='replace').strip()[-300:]}")
    log(f"CAN trace to {path} (python -m can.logger, pid {proc.pid})")
    return proc


def _stop_trace(proc, path: str, log) -> None:
    import signal
    import subprocess
    time.sleep(0.2)                      # the last frames of the linger
    proc.send_signal(signal.SIGINT)      # the logger closes its file on KeyboardInterrupt
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
    log(f"CAN trace closed: {path}")
