"""Loop timing sanity (lenient: the benchmarks carry the numbers). A 3 s realtime run keeps the
1 kHz period on average, overruns stay rare, and the loop's own statistics agree with an
independent count of the SYNC frames a passive listener sees on the bus."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
import stalls

from rtexo.fieldbus import cia301
from rtexo.runtime import LoopStats, _summary
from rtexo.stall_log import ENV
from ports import free_port

pytestmark = pytest.mark.realtime     # conftest: run once more after a failure during a host stall

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def test_summary_statistics_by_hand():
    s = _summary([3.0, 1.0, 2.0, 4.0])
    assert s == {"min": 1.0, "mean": 2.5, "p50": 2.0, "p99": 4.0, "max": 4.0}
    assert _summary(list(range(1, 201)))["p99"] == 198 and _summary(list(range(1, 201)))["p50"] == 100
    stats = LoopStats(capacity=10)
    for i in range(12):
        stats.add(0.001, i * 1e-6, 2e-5)
    w = stats.roll()
    assert w["cycles"] == 12 and w["latency_us"]["max"] == 11.0 and w["period_us"]["mean"] == 1000.0
    assert len(stats.latency) == 10            # capped: the loop never grows without bound
    assert stats.roll()["cycles"] == 0


def test_three_seconds_at_1khz(tmp_path):
    """3 s of the realtime loop against the plant, with a passive listener counting SYNCs, and the
    plant frozen for 50 ms in the middle. The loop's figures agree with the bus; every tolerance
    for the host is this run's own record of its stalls (the loops' stall log)."""
    port = free_port()
    channel = f"udp_loopback:239.74.163.2:{port}"
    zen = lambda: f"tcp/127.0.0.1:{free_port()}"  # noqa: E731
    stall_log = tmp_path / "stalls.txt"
    env = {**os.environ, ENV: str(stall_log)}
    plant = subprocess.Popen([PY, "-m", "sim_plant", "run", "--bus", channel, "--quiet", "--zenoh-listen", zen()],
                             cwd=ROOT, stderr=subprocess.DEVNULL, env=env)
    listener = can.Bus(interface="udp_loopback", channel=f"239.74.163.2:{port}")
    syncs = []
    done = threading.Event()

    def count():
        while not done.is_set():
            msg = listener.recv(0.05)
            if msg is not None and msg.arbitration_id == cia301.SYNC_ID:
                syncs.append(msg.data[0])

    counter = threading.Thread(target=count, daemon=True)
    counter.start()
    try:
        ctrl = subprocess.Popen([PY, "-m", "rtexo", "run", "--bus", channel, "--duration", "3", "--quiet",
                                 "--stats", str(tmp_path / "loop.json"), "--zenoh-listen", zen()],
                                cwd=ROOT, stderr=subprocess.PIPE, text=True, env=env)
        deadline = time.monotonic() + 30
        while len(syncs) < 1000 and time.monotonic() < deadline:     # a second of cycles, both loops up
            time.sleep(0.01)
        os.kill(plant.pid, signal.SIGSTOP)
        time.sleep(0.05)
        os.kill(plant.pid, signal.SIGCONT)
        _, err = ctrl.communicate(timeout=60)
        time.sleep(0.2)
        stats = json.loads((tmp_path / "loop.json").read_text())
    finally:
        done.set()
        counter.join(timeout=2)
        listener.shutdown()
        plant.terminate()
        plant.wait(timeout=10)
    # this run's stall log is its own file: what the controller's loop recorded there is the
    # evidence conftest reruns a failure on (the plant's 50 ms is the test's own freeze)
    lines = [line.split() for line in stall_log.read_text().splitlines()] if stall_log.exists() else []
    own = [float(ms) for _, ms, _, who in lines if who == "rtexo"]
    plant_ms = [float(ms) for _, ms, _, who in lines if who == "sim-plant"]
    if own:
        stalls.note(max(own))
    assert ctrl.returncode == 0, err
    cycles, skipped, overruns = stats["cycles"], stats["skipped"], stats["overruns"]
    # every executed cycle sent one SYNC (plus the few of the final linger)
    linger = round(0.2 / 0.001)
    assert abs(len(syncs) - (cycles + linger)) <= 0.005 * cycles + 2, \
        f"expected {cycles} + {linger} SYNCs on the bus, the listener counted {len(syncs)}"
    # skipped cycles show up as jumps of the SYNC counter (CiA 301: 1..240) seen on the bus
    gaps = [(b - a) % 240 for a, b in zip(syncs, syncs[1:])]
    jumps = sum(g - 1 for g in gaps if g > 1)
    assert abs(jumps - skipped) <= 2, f"expected the SYNC counter to jump by the {skipped} skipped cycles, saw {jumps}"
    # 1 kHz: the periods between SYNCs add up to the cycles run and those skipped
    expected = 1000.0 * (cycles - 1 + skipped) / (cycles - 1)
    assert abs(stats["period_us"]["mean"] - expected) <= 0.005 * expected, \
        f"expected a mean period of {expected:.2f} us, got {stats['period_us']['mean']:.2f} us"
    assert cycles + skipped >= 3000, f"expected >= 3000 cycles run or skipped, got {cycles} + {skipped}"
    # compute's two parts, Cycle.update and the send, are measured apart: each within the whole
    comp, upd, send = stats["compute_us"], stats["compute_update_us"], stats["compute_send_us"]
    assert 0 < upd["min"] and 0 < send["min"] and upd["max"] <= comp["max"] and send["max"] <= comp["max"], \
        f"expected the update {upd} and the send {send} within compute {comp}"
    assert upd["mean"] + send["mean"] == pytest.approx(comp["mean"], rel=0.02), \
        f"expected the parts' means to add up to compute's: {upd['mean']} + {send['mean']} vs {comp['mean']}"
    # the stall log: one line per overrun of the controller's loop (each skipped at least a
    # cycle), and the plant's own line for the 50 ms it was frozen
    assert len(own) == overruns and overruns <= skipped, \
        f"expected one stall line per overrun ({overruns}, {skipped} cycles skipped), got {len(own)}"
    assert plant_ms and max(plant_ms) >= 45.0, \
        f"expected the plant's record of its 50 ms freeze (>= 45 ms), got {plant_ms}"


def test_overruns_the_loop_causes_after_its_commands_are_counted_apart():
    """A sample sink that takes 3 ms in three cycles (as a blocked telemetry put would) makes
    three overruns the loop caused itself after its commands went out: counted in
    overruns_after_cycle, apart from the wake-ups that come late from sleep.

    The sink stalls a cycle whose commands went out within a cycle of its deadline (from the
    500th, 1000th and 1500th sample on, at the first such cycle): one the host had already made
    later than that is late before its commands, which the loop rightly does not count as its
    own (this test's loop runs without SCHED_FIFO: a run on a busy host had one of its three
    stalls land on a cycle whose commands were 2 ms late)."""
    from rtexo.buses import open_bus
    from rtexo.config import load_config
    from rtexo.cycle import Cycle
    from rtexo.runtime import ControllerLoop
    from rtexo.transport import Transport
    port = free_port()
    plant = subprocess.Popen([PY, "-m", "sim_plant", "run", "--bus", f"udp_loopback:239.74.163.2:{port}",
                              "--quiet", "--no-telemetry"], cwd=ROOT, stderr=subprocess.DEVNULL)
    import os

    import msgspec
    cfg = load_config()
    # in this process: no SCHED_FIFO or mlockall, which the test session and every process it
    # starts afterwards would inherit
    cfg = cfg.replace(timing=msgspec.structs.replace(cfg.timing, sched_fifo_priority=0, mlockall=False),
                      # the plant starts beside it: its interpreter may take seconds on a busy host
                      bus=msgspec.structs.replace(cfg.bus, boot_timeout_s=30.0))
    node = Cycle(cfg, "jsic", duration=2.0)
    transport = Transport(open_bus("udp_loopback", f"239.74.163.2:{port}"))
    samples = [0]
    stalled = []                  # the cycles whose sink call was made to take 3 ms
    due = [500, 1000, 1500]       # from these samples on
    skipped_late = []             # cycles passed over: their commands went out a cycle late

    def sink(sample):
        samples[0] += 1
        if due and samples[0] >= due[0]:
            k = node.k
            if time.monotonic() < loop._t0 + (k + 1) * cfg.cycle.dt:     # the loop's clock and epoch
                due.pop(0)
                stalled.append(k)
                t = time.monotonic()
                while time.monotonic() - t < 0.003:
                    time.sleep(0.003 - (time.monotonic() - t))
            else:
                skipped_late.append(k)

    try:
        loop = ControllerLoop(cfg, node, transport, "realtime", sink=sink, log=lambda message: None)
        code = loop.run()
    finally:
        transport.close()
        plant.terminate()
        plant.wait(timeout=10)
    assert code == 0, node.supervisor.fault_reason
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    s = loop.stats
    assert s.overruns >= 3 and s.skipped >= 6                    # each 3 ms skips two or three cycles
    # every injected stall is counted as the loop's own, against the cycle it happened in; the
    # host may add overruns of its own (this process runs without SCHED_FIFO): those are real too
    # and are not this test's business
    counted = set(s.after_cycle_k)
    assert len(stalled) == 3, \
        f"expected 3 stalls injected, got {len(stalled)} ({len(skipped_late)} cycles passed over as late)"
    assert all(k in counted for k in stalled), \
        f"expected the stalled cycles {stalled} among those counted as after-cycle overruns, got {sorted(counted)}"
