"""Real EMG (../shared/data/biceps_bursts_1khz.csv, 28.5 s of biceps bursts from PLUX's
biosignalsnotebooks) through the pipeline: in process, over CAN between real processes, and with
clipped and flat segments spliced into a copy, which the quality monitor must flag within two
windows. The torque estimate stays finite and within its bound M_e2 = 8.5 Nm throughout."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtexo.config import load_config
from rtexo.emg import CLIPPING, FLAT, OK
from rtexo.supervisor import State
from rtexo.simulate import simulate

CSV = Path(__file__).resolve().parents[2] / "shared" / "data" / "biceps_bursts_1khz.csv"
CFG = load_config()
T = CFG.torque_limits
M_E2 = CFG.emg.M_e[1]
DT = CFG.cycle.dt
WINDOW = int(round(CFG.emg.quality.window_s * CFG.emg.sample_rate))
RAIL = 3.2767                     # the EMG frame's rail (mV); quality.clip_mV = 3.2 sits below it

pytestmark = pytest.mark.skipif(not CSV.exists(), reason=f"{CSV} is not here (the shared data folder)")


def _assert_estimate_bounded(tau_e1, tau_e2) -> None:
    assert np.all(np.isfinite(tau_e1)) and np.all(np.isfinite(tau_e2))
    assert np.all(tau_e1 == 0.0)                             # M_e1 = 0: the shoulder is free
    assert np.abs(tau_e2).max() <= M_E2


def test_real_emg_through_the_pipeline_in_process():
    result = simulate(CFG, "jsic", f"replay:{CSV}", duration=28.0)
    tau_e2 = result.column("tau_e2")
    _assert_estimate_bounded(result.column("tau_e1"), tau_e2)
    assert np.abs(result.column("tau1")).max() <= T[0] and np.abs(result.column("tau2")).max() <= T[1]
    # real bursts: the estimate does move with them, and the monitor passes the whole recording
    assert tau_e2.max() - tau_e2.min() > 1.0
    assert np.all(result.column("emg_status1") == OK) and np.all(result.column("emg_status2") == OK)
    assert result.counters["final_state"] == "STOPPED"


def _splice(tmp_path: Path, segments) -> Path:
    """A copy of the recording with ``segments`` [(kind, start s, end s)] replaced: ``clip`` (the
    signal amplified 1000 times, as a saturated amplifier, and clipped at the frame's rail) or ``flat`` (0 mV)."""
    lines = CSV.read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        t_text, x_text = line.split(",")
        t, x = float(t_text), float(x_text)
        for kind, start, end in segments:
            if start <= t < end:
                x = float(np.clip(1000.0 * x, -RAIL, RAIL)) if kind == "clip" else 0.0
        out.append(f"{t_text},{x:.6f}")
    path = tmp_path / "spliced.csv"
    path.write_text("\n".join(out) + "\n")
    return path


SEGMENTS = [("clip", 5.0, 6.0), ("flat", 13.0, 14.0), ("flat", 20.0, 21.0), ("clip", 22.0, 22.5)]


def test_spliced_clipping_and_flat_line_are_flagged_within_two_windows(tmp_path):
    """Clipping in a burst (5 s) and at rest (22 s), a flat line at rest (13 s) and in a burst
    (20 s): flagged within two windows, tau_e = 0 while flagged, OK again after each."""
    path = _splice(tmp_path, SEGMENTS)
    result = simulate(CFG, "jsic", f"replay:{path}", duration=28.0)
    k = result.column("k") + result.counters["run_k0"]      # the file's sample index
    status, tau_e2 = result.column("emg_status1").astype(int), result.column("tau_e2")
    _assert_estimate_bounded(result.column("tau_e1"), tau_e2)
    assert np.all(tau_e2[status != OK] == 0.0)
    for kind, start, end in SEGMENTS:
        code = CLIPPING if kind == "clip" else FLAT
        k0, k1 = int(round(start / DT)), int(round(end / DT))
        inside = (k >= k0) & (k < k1 + 2 * WINDOW)
        flagged = np.nonzero(inside & (status == code))[0]
        assert len(flagged), (kind, start)
        delay = int(k[flagged[0]]) - k0
        assert 0 <= delay <= 2 * WINDOW, (kind, start, delay)
        # flagged throughout the rest of the segment, and OK again within two windows after it
        assert np.all(status[(k >= k0 + delay) & (k < k1)] == code), (kind, start)
        assert np.all(status[(k >= k1 + 2 * WINDOW) & (k < k1 + 3 * WINDOW)] == OK), (kind, start)
        print(f"{kind} at {start:g} s flagged after {delay} samples")
    clean = np.ones_like(status, dtype=bool)
    for _, start, end in SEGMENTS:
        clean &= (k < start / DT) | (k >= end / DT + 2 * WINDOW)
    assert np.all(status[clean] == OK)                           # and nowhere else
    assert result.counters["final_state"] == "STOPPED"


@pytest.mark.realtime                  # conftest: run once more after a failure during a host stall
def test_real_emg_over_can_between_processes(tmp_path):
    """The realtime rehearsal's set-up for 5 s: sim-plant replays the file as EMG node 3, the
    controller estimates tau_e from the frames. Its estimate is the plant's (the same pipeline on
    the same quantised samples) but for lost or late frames."""
    from test_faults import _assert_rides_through, scenario
    run = scenario(tmp_path, human=f"replay:{CSV}", duration=5.0)
    _assert_rides_through(run)
    tau_e2 = run.col("tau_e2")
    _assert_estimate_bounded(run.col("tau_e1"), tau_e2)
    running = run.col("state") == State.RUNNING
    assert np.all(run.col("emg_status1")[running] == OK)
    truth = run.tcol("tau_e2")[[run.truth_at(x) for x in run.k[running]]]
    error = np.abs(tau_e2[running] - truth)
    assert np.median(error) < 0.01 and error.max() < 1.0, (np.median(error), error.max())
    assert tau_e2[running].max() - tau_e2[running].min() > 0.5           # the bursts come through
