"""The fault matrix (SPEC section 6, docs/safety.md): every fault over real processes on a private
udp_loopback channel, with its defined reaction, its detection and reaction times, and |tau_i| <=
T_i throughout, read from the controller's recording and the plant's truth.

Each case starts ``sim-plant run`` (with ``--faults`` for the bus, ``--emg-fault`` and
``--drive-fault`` for its own faults, ``--truth``) and ``rtexo run --duration`` (``--record``,
``--stats``), provokes the fault, and reads both MCAP files. Times are counted in controller cycles
k (1 ms; the realtime loop skips cycles after a stall, so k is wall time since its start) and in
plant cycles (the SYNC count, the same k while the plant follows the SYNC).

Bounds carry a margin for this host, which stalls the whole VM for tens of ms now and then: a
stall adds its length to whatever is being timed. The logic under each bound is exact and is
asserted exactly where it can be (a stale fault names the cycles it counted; a drive's command
timeout is counted in SYNCs). Set RTEXO_FAULT_FIGURES=FILE.json to collect the measured figures
(docs/safety.md quotes them).
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from rtexo.cia402 import DriveState
from rtexo.config import load_config
from rtexo.emg import CLIPPING, FLAT, HUM, LEAD_OFF, OFFSET, OK, STATUS_NAMES
from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS
from rtexo.node import State
from rtexo.recording import TruncatedRecordingError, read_run

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
CFG = load_config()
T = CFG.robot.torque_limits
DT = CFG.cycle.dt
STALE = int(round(CFG.safety.stale_limit_s / DT))                # 100 cycles
CMD_TIMEOUT = int(round(CFG.drives.command_timeout_s / DT))       # 100 cycles
WINDOW = int(round(CFG.emg.quality.window_s * CFG.emg.sample_rate))   # 250 samples
STALL_MARGIN = 40          # cycles: this host stalls the VM for tens of ms now and then
QUICK_STOP_STATES = (DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE)


def _port() -> int:
    return random.randint(20000, 59999)


def _wait_for(path: Path, text: str, timeout: float, proc: subprocess.Popen | None = None) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return True
        if proc is not None and proc.poll() is not None:
            return text in path.read_text(errors="replace") if path.exists() else False
        time.sleep(0.02)
    return False


def _stop(p: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 15) -> int | None:
    if p.poll() is None:
        p.send_signal(sig)
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(timeout=5)
        return None


@dataclass
class Run:
    """Both recordings of one case and what the processes said."""
    dir: Path
    ctrl_exit: int | None
    plant_exit: int | None
    stats: dict
    ctrl_log: str
    plant_log: str
    state: np.ndarray = field(repr=False)        # controller samples, STATE_FIELDS columns
    truth: np.ndarray = field(repr=False)        # plant truth, TRUTH_FIELDS columns
    events: list = field(repr=False)             # (k, kind, text), k: controller cycle
    run_k0: int = 0
    zenoh: tuple[str, str] = ("", "")

    def col(self, name: str) -> np.ndarray:
        return self.state[:, STATE_FIELDS.index(name)]

    def tcol(self, name: str) -> np.ndarray:
        return self.truth[:, TRUTH_FIELDS.index(name)]

    @property
    def k(self) -> np.ndarray:
        """Controller cycle of each sample (the samples' own k counts from RUNNING)."""
        return self.col("k") + self.run_k0

    def first(self, mask) -> int | None:
        idx = np.nonzero(mask)[0]
        return int(idx[0]) if len(idx) else None

    def fault_k(self) -> int | None:
        for k, kind, _ in self.events:
            if kind == "fault":
                return int(k)
        return None

    def fault_text(self) -> str:
        return self.stats.get("fault") or ""

    def event_k(self, kind: str, words: str) -> int | None:
        for k, kd, text in self.events:
            if kd == kind and words in text:
                return int(k)
        return None

    def truth_at(self, k: int) -> int:
        """Index of the first truth row at or after plant cycle k."""
        return int(np.searchsorted(self.tcol("k"), k))


def _assert_torque_bounded(run: Run) -> None:
    """|tau_i| <= T_i in every sample of both recordings, commanded and applied."""
    for i in (1, 2):
        commanded = run.col(f"tau{i}")
        applied = run.tcol(f"tau{i}")
        assert np.all(np.isfinite(commanded)), f"non-finite commanded tau{i}"
        assert np.all(np.abs(commanded) <= T[i - 1]), f"commanded |tau{i}| {np.abs(commanded).max()} > {T[i - 1]}"
        assert np.all(np.abs(applied) <= T[i - 1]), f"applied |tau{i}| {np.abs(applied).max()} > {T[i - 1]}"


def _figures(name: str, **values) -> None:
    path = os.environ.get("RTEXO_FAULT_FIGURES")
    print(f"{name}: " + ", ".join(f"{k}={v}" for k, v in values.items()))
    if not path:
        return
    p = Path(path)
    data = json.loads(p.read_text()) if p.exists() else {}
    data[name] = values
    p.write_text(json.dumps(data, indent=1, default=str))


def scenario(tmp_path: Path, *, duration: float = 3.0, faults: str | None = None, emg_fault: str | None = None,
             drive_fault: str | None = None, config: Path | None = None, telemetry: bool = False,
             action=None, human: str | None = None, timeout: float = 30.0) -> Run:
    """Plant and controller on a private channel; ``action(run_dir, ctrl, plant, zenoh)`` runs once
    the controller is RUNNING (kill, stop, ...). -> both recordings."""
    channel = f"udp_loopback:239.74.163.2:{_port()}"
    zc, zp = f"tcp/127.0.0.1:{_port()}", f"tcp/127.0.0.1:{_port()}"
    cfg_args = ["--config", str(config)] if config else []
    tele = (lambda ep: ["--zenoh-listen", ep]) if telemetry else (lambda ep: ["--no-telemetry"])
    plant_args = ["-m", "sim_plant", "run", "--bus", channel, "--truth", str(tmp_path / "truth.mcap"),
                  *cfg_args, *tele(zp)]
    for opt, value in (("--faults", faults), ("--emg-fault", emg_fault), ("--drive-fault", drive_fault),
                       ("--human", human)):
        if value:
            plant_args += [opt, value]
    plant_log, ctrl_log = tmp_path / "plant.log", tmp_path / "controller.log"
    with plant_log.open("w") as fh:
        plant = subprocess.Popen([PY, *plant_args], cwd=ROOT, stdin=subprocess.DEVNULL, stdout=fh, stderr=fh)
    ctrl = None
    try:
        assert _wait_for(plant_log, "ready on", 30, plant), plant_log.read_text()
        with ctrl_log.open("w") as fh:
            ctrl = subprocess.Popen([PY, "-m", "rtexo", "run", "--bus", channel, "--duration", str(duration),
                                     "--record", str(tmp_path / "c.mcap"), "--stats", str(tmp_path / "stats.json"),
                                     *cfg_args, *tele(zc)], cwd=ROOT, stdin=subprocess.DEVNULL, stdout=fh, stderr=fh)
        if action is not None:
            assert _wait_for(ctrl_log, "-> RUNNING", 30, ctrl), ctrl_log.read_text()
            action(tmp_path, ctrl, plant, (zc, zp))
        try:
            ctrl_exit = ctrl.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            ctrl_exit = _stop(ctrl, signal.SIGKILL)
        time.sleep(0.3)                  # the drives see the controller's last frames, then its silence
        plant_exit = _stop(plant)
    finally:
        for p in (ctrl, plant):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=5)
    stats_path = tmp_path / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    c = read_run(tmp_path / "c.mcap") if (tmp_path / "c.mcap").exists() else None
    truth = read_run(tmp_path / "truth.mcap").truth
    return Run(tmp_path, ctrl_exit, plant_exit, stats, ctrl_log.read_text(), plant_log.read_text(),
               c.state if c is not None else np.zeros((0, len(STATE_FIELDS))), truth,
               list(c.events) if c is not None else [], (c.counters or {}).get("run_k0") or 0 if c else 0, (zc, zp))


def _assert_rides_through(run: Run) -> None:
    """Ride through: the run ends as asked (STOPPED, exit 0), no fault, the drives stay enabled
    until the controller disables them."""
    assert run.ctrl_exit == 0, run.ctrl_log[-3000:]
    assert run.stats["final_state"] == "STOPPED" and not run.stats["fault"], run.stats.get("fault")
    state = run.col("state")
    assert not np.any(state == State.FAULT)
    running = state == State.RUNNING
    # until the controller's last cycle: once it has exited, the drives lose its heartbeat and fault
    span = run.tcol("k") <= run.k[-1]
    for i in (1, 2):
        s = run.tcol(f"drive{i}_state")[span]
        assert not np.any(np.isin(s, [int(x) for x in (*QUICK_STOP_STATES, DriveState.FAULT)])), \
            f"drive {i} left Operation Enabled for a fault"
    assert running.sum() >= 0.9 * (run.col("t")[running][-1] / DT)


def _stale_runs(stale_bits: np.ndarray, bit: int) -> list[tuple[int, int]]:
    """(start index, length) of every run of consecutive samples with this stale bit set."""
    on = (stale_bits.astype(int) & bit) != 0
    runs, start = [], None
    for i, v in enumerate(on):
        if v and start is None:
            start = i
        elif not v and start is not None:
            runs.append((start, i - start))
            start = None
    if start is not None:
        runs.append((start, len(on) - start))
    return runs


def _assert_fault_reaction(run: Run, words: str, detected_k: int, *, max_reaction_cycles: int = 3 + STALL_MARGIN):
    """FAULT with this reason: latched, zero torque from the fault cycle, quick stop commanded;
    in the truth every drive that was enabled quick-stops (bounded damping) and ends with its
    brake on. -> (controller fault cycle, cycles from fault to both drives in a quick stop)."""
    assert run.ctrl_exit == 1, run.ctrl_log[-3000:]
    assert words in run.fault_text(), run.fault_text()
    fk = run.fault_k()
    assert fk is not None
    k = run.k
    after = k >= fk
    assert np.all(run.col("state")[after] == State.FAULT)
    assert np.all(run.col("tau1")[after] == 0.0) and np.all(run.col("tau2")[after] == 0.0)
    reaction = []
    for i in (1, 2):
        s = run.tcol(f"drive{i}_state")
        j = run.truth_at(detected_k)
        stopping = np.nonzero(np.isin(s[j:], [int(x) for x in QUICK_STOP_STATES]))[0]
        assert len(stopping), f"drive {i} never quick-stopped after cycle {detected_k}"
        reaction.append(int(run.tcol("k")[j + stopping[0]]) - fk)
        assert s[-1] in (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT), DriveState(int(s[-1])).name
    assert max(reaction) <= max_reaction_cycles, reaction
    return fk, max(reaction)


def test_experiment(tmp_path):
    spec = os.environ.get("XF", "")
    run = scenario(tmp_path, faults=spec or None, duration=float(os.environ.get("XD", "3")))
    print(run.stats.get("final_state"), run.stats.get("fault"), run.stats.get("frames_bad"), run.stats.get("stale_inputs"))
    print(run.ctrl_log[-1500:])
    _assert_torque_bounded(run)
