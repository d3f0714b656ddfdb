"""Master and devices agree on the absolute cycle whatever the start-up order and however many
first SYNCs a device misses (SPEC section 4): the TIME object before every 100th SYNC carries that
SYNC's network time, and with the network time of cycle 0 (0x2F00, written at boot) and the
cycle period (0x1006) a device knows which cycle a SYNC is. The plant's truth, its fault
schedules and the controller's samples then name the same k.

Before this, the plant took its cycle count from the first SYNC counter it heard (8 bits) and
followed it modulo 256: a plant that missed the first 300 SYNCs ran 256 cycles off the master
(its truth and fault schedules misaligned, silently), which the assertions below catch.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from nodes import NodePair

from rtexo.config import load_config
from rtexo.fieldbus import cia301
from rtexo.supervisor import State
from sim_plant.faults import PlantFaults, parse_drive_faults
from ports import free_port

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
CFG = load_config()
DT = CFG.cycle.dt


def test_a_plant_that_missed_the_first_300_syncs_names_the_masters_cycle():
    """In process, cycle by cycle: SYNC and TIME to the plant dropped for k < 300. From the first
    SYNC it hears (k = 300, after TIME(300)) its truth names the controller's k, and a drive
    fault scheduled at plant time 0.8 s acts at the controller's cycle 800."""
    fault_at = 0.8
    pair = NodePair(faults=PlantFaults(DT, drives=parse_drive_faults(f"emcy:1@{fault_at}")))
    c, p = pair.c, pair.p
    truth_k = []
    emcy_k = None
    for k in range(1000):
        answers = []
        for can_id, data in c.sync(k):
            if k >= 300:                          # the first 300 SYNCs (and their TIMEs) never reach it
                answers += p.on_frame(can_id, data)
        if k >= 300:
            p.advance()
            truth_k.append((k, p.truth()[1] if p.aligned else None))
        for can_id, data in answers:
            c.receive(can_id, data)
            if can_id == cia301.emcy_id(CFG.device(CFG.joints[0].drive).node_id) and emcy_k is None:
                emcy_k = k
        commands = c.update(k)
        for can_id, data in commands:
            p.on_frame(can_id, data)
        if c.finished:
            break
    assert truth_k[0] == (300, 300), f"expected the plant's first truth at the master's k = 300, got {truth_k[0]}"
    assert all(k == tk for k, tk in truth_k), \
        f"expected the plant's k equal to the master's at every cycle, first difference {next((x for x in truth_k if x[0] != x[1]), None)}"
    expected = round(fault_at / DT)
    assert emcy_k == expected, f"expected the EMCY scheduled at {fault_at} s in the controller's cycle {expected}, got {emcy_k}"
    assert c.state == State.FAULT and "EMCY 0x1000" in c.fault_reason


def test_a_plant_that_ran_on_its_own_clock_takes_the_masters_cycle_when_sync_resumes():
    """The controller stops (SIGSTOP, a stall) for 120 cycles; after its silence limit the plant
    runs on its own clock for 110 of them (the arm and the drives' protections go on,
    run_without_sync). The first SYNC back, SYNC(k0 + 120), is cycle k0 + 120 for the plant too:
    the cycles it already ran on its own clock are not counted a second time from the SYNC
    counter's jump (they were: the plant then ran 110 cycles ahead of the master for the rest of
    the run, and a quick stop after the stall showed 100 cycles late in its truth)."""
    pair = NodePair()
    c, p = pair.c, pair.p

    def cycle(k):
        answers = []
        for can_id, data in c.sync(k):
            answers += p.on_frame(can_id, data)
        p.advance()
        for can_id, data in answers:
            c.receive(can_id, data)
        for can_id, data in c.update(k):
            p.on_frame(can_id, data)

    k0 = 350                                   # past a TIME (every 100th SYNC): the plant is aligned
    for k in range(k0 + 1):
        cycle(k)
    assert p.aligned and p.k == k0
    p.run_without_sync(110)                    # the master is silent; the plant's own clock runs on
    assert p.k == k0 + 110
    q_before = list(p.arm.q)
    for k in range(k0 + 120, k0 + 130):
        cycle(k)
        assert p.k == k, f"expected the plant at the master's cycle {k} after the resumed SYNC, it is at {p.k}"
        assert p.truth()[1] == k
    assert p.arm.q != q_before                 # the world went on over the 10 cycles not run on its own clock


def _port() -> int:
    return free_port()


def _stop(p: subprocess.Popen, sig=signal.SIGTERM) -> int | None:
    if p.poll() is None:
        p.send_signal(sig)
        try:
            return p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
    return p.wait()


def _wait_for(path: Path, text: str, timeout: float, proc: subprocess.Popen) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and text in path.read_text(errors="replace"):
            return True
        time.sleep(0.02)
    return path.exists() and text in path.read_text(errors="replace")


@pytest.mark.realtime
def test_a_plant_started_after_the_controller_names_the_same_cycles(tmp_path):
    """Between processes, the controller started first (it waits for the boot-ups), the plant a
    second later; lockstep (deterministic), 2.5 s. The plant's truth recording and the
    controller's recording name the same k: the measured joint angle of cycle k is the true one
    of cycle k to within one encoder increment; and the EMCY the plant schedules at 1.5 s of
    plant time faults the controller in its cycle 1500 (received with that cycle's frames)."""
    from rtexo.recording import read_run
    raw = yaml.safe_load((ROOT / "config" / "paper.yaml").read_text())
    raw["bus"]["boot_timeout_s"] = 30.0          # the plant's interpreter may take seconds to start here
    config = tmp_path / "late.yaml"
    config.write_text(yaml.safe_dump(raw, sort_keys=False))
    bus = f"udp_loopback:239.74.163.2:{_port()}"
    ctrl_log, plant_log = tmp_path / "controller.log", tmp_path / "plant.log"
    rec, truth = tmp_path / "c.mcap", tmp_path / "truth.mcap"
    with ctrl_log.open("w") as fh:
        ctrl = subprocess.Popen([PY, "-m", "rtexo", "run", "--config", str(config), "--bus", bus, "--mode", "lockstep",
                                 "--duration", "2.5", "--record", str(rec), "--stats", str(tmp_path / "stats.json"),
                                 "--no-telemetry"], cwd=ROOT, stdin=subprocess.DEVNULL, stdout=fh, stderr=fh)
    plant = None
    try:
        assert _wait_for(ctrl_log, "jsic on", 60, ctrl), ctrl_log.read_text()
        time.sleep(1.0)                            # the controller's boot is waiting for boot-ups by now
        with plant_log.open("w") as fh:
            plant = subprocess.Popen([PY, "-m", "sim_plant", "run", "--config", str(config), "--bus", bus,
                                      "--mode", "lockstep", "--truth", str(truth), "--drive-fault", "emcy:1@1.5",
                                      "--no-telemetry"], cwd=ROOT, stdin=subprocess.DEVNULL, stdout=fh, stderr=fh)
        ctrl_exit = ctrl.wait(timeout=180)
    finally:
        if ctrl.poll() is None:
            _stop(ctrl, signal.SIGKILL)
        if plant is not None:
            _stop(plant)
    log = ctrl_log.read_text()
    assert ctrl_exit == 1, log[-3000:]                       # the scheduled EMCY faults the run
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert "EMCY 0x1000" in (stats["fault"] or ""), stats["fault"]
    c, t = read_run(rec), read_run(truth)
    run_k0 = stats["run_k0"]
    k_ctrl = c.column("k").astype(int) + run_k0               # the controller's cycles of its samples
    by_k = {int(k): i for i, k in enumerate(t.truth_column("k"))}
    common = [(i, by_k[k]) for i, k in enumerate(k_ctrl) if k in by_k]
    assert len(common) > 1000, f"expected the truth to cover the controller's samples, {len(common)} in common"
    rad = 2 * np.pi / (16384 * 160)                           # drive 1's encoder increment at the joint
    q_ctrl = np.array([c.column("q1")[i] for i, _ in common])
    q_true = np.array([t.truth_column("q1")[j] for _, j in common])
    worst = float(np.max(np.abs(q_ctrl - q_true)))
    assert worst <= 1.01 * rad, f"expected the measured q1 of cycle k within one increment ({rad:.3g} rad) of the " \
                                f"true q1 of cycle k, got {worst:.3g} rad"
    fault_k = next(k for k, kind, text in c.events if kind == "fault")
    assert fault_k == round(1.5 / load_config().cycle.dt), f"expected the FAULT in cycle 1500, got {fault_k}"
