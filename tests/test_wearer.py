"""sim_plant.wearers: the synthetic wearer (determinism, spectrum, calibration, torque profile) and
the replay of recorded EMG from CSV (the shared biceps recording and malformed files)."""
from __future__ import annotations

import csv
import msgspec
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from rtexo.emg import EmgPipeline, OK
from rtexo.muscles.hill import inverse_activation
from sim_plant import wearers
from sim_plant.wearers.replay import ReplayError
from sim_plant.wearers.synthetic import Wearer as SyntheticWearer

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
BURSTS = SHARED_DATA / "biceps_bursts_1khz.csv"

RUN = 36_000  # the paper's 36 s at 1 kHz


@pytest.fixture(scope="module")
def synthetic_run(cfg, pc):
    w = SyntheticWearer(pc, pc.wearer_section("synthetic"))
    raw = np.array([w.sample(k) for k in range(RUN)])
    return w, raw


# ------------------------------------------------------------------------------------------------
# synthetic wearer


def test_synthetic_wearer_is_deterministic_for_a_seed(cfg, synthetic_run, pc):
    _, raw = synthetic_run
    again = SyntheticWearer(pc, pc.wearer_section("synthetic"))
    np.testing.assert_array_equal(np.array([again.sample(k) for k in range(3000)]), raw[:3000])
    section = pc.wearer_section("synthetic")
    other = SyntheticWearer(pc, msgspec.structs.replace(section, seed=section.seed + 1))
    assert not np.array_equal(np.array([other.sample(k) for k in range(3000)]), raw[:3000])


def test_synthetic_wearer_is_made_by_name(cfg, pc):
    w = wearers.make("synthetic", pc)
    assert w.name == "synthetic" and len(w.sample(0)) == len(cfg.emg.muscles) == 2
    with pytest.raises(ValueError, match="synthetic, replay"):
        wearers.make("nobody", pc)


def test_any_block_can_be_asked_for_and_in_order_they_run_on(cfg, pc):
    """A plant that joins late starts its wearer where the network is: a block's noise depends
    on (seed, muscle, block) only; in order the spectrum's filter carries its state over, after a
    jump it restarts (so the jumped-to block differs from the in-order one only at its start)."""
    section = pc.wearer_section("synthetic")
    in_order = SyntheticWearer(pc, section)
    blocks = [in_order.block(b).copy() for b in range(6)]
    jumped = SyntheticWearer(pc, section)
    late = jumped.block(5).copy()
    assert not np.array_equal(late, blocks[5])                                   # the filter restarted
    np.testing.assert_allclose(late[:, 300:], blocks[5][:, 300:], rtol=0, atol=1e-9)   # its transient died out
    assert np.array_equal(jumped.block(5), late) and not np.array_equal(jumped.block(6), blocks[5])


def _median_frequency(x, fs):
    f, p = signal.welch(x, fs=fs, nperseg=1024)
    c = np.cumsum(p)
    return f[np.searchsorted(c, c[-1] / 2)]


@pytest.mark.parametrize("muscle", [0, 1])
def test_median_frequency_of_the_active_part_is_60_to_100_hz(cfg, synthetic_run, muscle):
    _, raw = synthetic_run
    mf = _median_frequency(raw[RUN - 10_000:, muscle], cfg.emg.sample_rate)   # 26-36 s: high activation
    assert 60.0 <= mf <= 100.0, mf


def test_envelope_tracks_e_times_mvc_during_the_ramp(cfg, synthetic_run, pc):
    w, raw = synthetic_run
    pipe = EmgPipeline(cfg.emg, cfg.joint_names)
    e_meas = np.empty((RUN, 2))
    for k in range(RUN):
        pipe.step((float(raw[k, 0]), float(raw[k, 1])))
        e_meas[k] = pipe.e
    acts = np.array([w.activations(k * cfg.cycle.dt) for k in range(RUN)])
    e_true = np.array([[inverse_activation(a, m.k_A) for a, m in zip(row, cfg.emg.muscles)] for row in acts])
    ramp = slice(int(pc.wearer_section("synthetic").ramp_start_s / cfg.cycle.dt), RUN)
    for j in range(2):
        err = np.mean(np.abs(e_meas[ramp, j] - e_true[ramp, j])) / np.mean(e_true[ramp, j])
        assert err < 0.15, (j, err)
        # and no bias: the calibration recovers e on average
        assert np.mean(e_meas[ramp, j]) / np.mean(e_true[ramp, j]) == pytest.approx(1.0, abs=0.05)


def test_torque_profile_small_then_rising_to_the_bound(cfg, pc):
    w = SyntheticWearer(pc, pc.wearer_section("synthetic"))
    t = np.arange(0.0, 36.0, 0.001)
    prof = np.array([w.profile(float(ti)) for ti in t])
    assert prof[t < 8.0].max() < 1.0                       # baseline 0.4 + wobble 0.25
    assert prof[t >= 34.0].max() >= 8.0                    # near the end of the run
    assert prof.max() <= cfg.emg.M_e[1] and prof.min() >= 0.0
    # hand value: at 35 s the wobble peaks, ramp = 7.65 * (1 + cos(pi / 28)) / 2: 0.4 + 0.25 + 7.62594
    assert w.profile(35.0) == pytest.approx(0.4 + 0.25 + 7.65 * (1 + math.cos(math.pi / 28)) / 2, abs=1e-9)


def test_activation_torque_reproduces_the_profile(cfg, pc):
    w = SyntheticWearer(pc, pc.wearer_section("synthetic"))
    for k in range(0, RUN, 37):
        tau1, tau2 = w.activation_torque(k)
        assert tau1 == 0.0
        assert tau2 == pytest.approx(w.profile(k * cfg.cycle.dt), abs=1e-9)
    assert not w.saturated


# ------------------------------------------------------------------------------------------------
# replay of the shared recording

needs_bursts = pytest.mark.skipif(not BURSTS.exists(), reason=f"shared data file {BURSTS} is absent")


@pytest.fixture(scope="module")
def bursts_csv():
    with BURSTS.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["time_s", "biceps_mV"]
    return np.array([[float(v) for v in r] for r in rows[1:]])


@needs_bursts
def test_replay_of_the_biceps_recording(cfg, bursts_csv, pc):
    w = wearers.make(f"replay:{BURSTS}", pc)
    d = w.describe()
    assert d["samples"] == len(bursts_csv) == 28519 and d["file_rate_hz"] == pytest.approx(1000.0)
    assert d["muscles_in_file"] == [True, False]
    samples = np.array([w.sample(k) for k in range(len(bursts_csv) + 10)])
    np.testing.assert_allclose(samples[: len(bursts_csv), 0], bursts_csv[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(samples[len(bursts_csv):, 0], bursts_csv[:10, 1], rtol=0, atol=1e-12)  # loops
    # triceps is silent: white baseline noise of the configured standard deviation, not a flat line
    tri = samples[:, 1]
    assert tri.std() == pytest.approx(pc.wearer_section("replay").baseline_noise_mV, rel=0.05)
    assert abs(tri.mean()) < 0.2 * pc.wearer_section("replay").baseline_noise_mV


@needs_bursts
def test_replay_passes_the_quality_monitor(cfg, pc):
    w = wearers.make(f"replay:{BURSTS}", pc)
    pipe = EmgPipeline(cfg.emg, cfg.joint_names)
    seen = set()
    for k in range(10_000):
        pipe.step(w.sample(k))
        seen.add(tuple(pipe.status))
    assert seen == {(OK, OK)}             # the silent triceps is not read as lead-off


# ------------------------------------------------------------------------------------------------
# malformed replay files

MALFORMED = {
    "empty": ("", "empty"),
    "missing_time": ("t,biceps_mV\n0.000,0.1\n0.001,0.2\n", "time_s"),
    "no_muscle_column": ("time_s,deltoid_mV\n0.000,0.1\n0.001,0.2\n", "biceps_mV"),
    "non_numeric": ("time_s,biceps_mV\n0.000,0.1\n0.001,abc\n", "not a number"),
    "truncated_row": ("time_s,biceps_mV\n0.000,0.1\n0.001\n0.002,0.3\n", "line 3"),
    "non_increasing_time": ("time_s,biceps_mV\n0.000,0.1\n0.002,0.2\n0.002,0.3\n", "increase"),
    "one_sample": ("time_s,biceps_mV\n0.000,0.1\n", "two samples"),
    "not_finite": ("time_s,biceps_mV\n0.000,0.1\n0.001,inf\n", "finite"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_csv_raises_replay_error_naming_the_file(cfg, tmp_path, case, pc):
    text, what = MALFORMED[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ReplayError) as info:
        wearers.make(f"replay:{path}", pc)
    assert str(path) in str(info.value)
    assert what in str(info.value)


def test_missing_csv_raises_replay_error(cfg, tmp_path, pc):
    path = tmp_path / "absent.csv"
    with pytest.raises(ReplayError, match="no such file") as info:
        wearers.make(f"replay:{path}", pc)
    assert str(path) in str(info.value)


def test_replay_resamples_a_500_hz_file_linearly(cfg, tmp_path, pc):
    path = tmp_path / "slow.csv"
    path.write_text("time_s,biceps_mV\n" + "".join(f"{i * 0.002:.3f},{i * 0.01:.4f}\n" for i in range(6)))
    w = wearers.make(f"replay:{path}", pc)
    # 0 .. 0.010 s at 1 kHz: 11 samples on the line 5 mV/s * t
    assert w.describe()["samples"] == 11
    assert [w.sample(k)[0] for k in range(11)] == pytest.approx([0.005 * k for k in range(11)], abs=1e-12)


def test_replay_keeps_every_sample_of_a_1khz_file(cfg, tmp_path, pc):
    path = tmp_path / "n1002.csv"
    path.write_text("time_s,biceps_mV\n" + "".join(f"{i / 1000:.3f},{i * 1e-3:.6f}\n" for i in range(1002)))
    w = wearers.make(f"replay:{path}", pc)
    assert w.describe()["samples"] == 1002
    assert w.sample(1001)[0] == pytest.approx(1.001)


def test_replay_accepts_a_trailing_blank_line(cfg, tmp_path, pc):
    path = tmp_path / "blank_line.csv"
    path.write_text("time_s,biceps_mV\n0.000,0.1\n0.001,0.2\n\n", encoding="utf-8")
    assert wearers.make(f"replay:{path}", pc).describe()["samples"] == 2


def test_the_plant_makes_each_emg_block_in_stages_ahead_of_it():
    """A block of the wearer's EMG costs more than a cycle's slack (sim_plant/node.py, PREFETCH):
    the plant makes it over the last cycles of the block before, one stage a cycle (the wearer's
    activations, its raw EMG, the true torque), and the block boundary finds it made. Stage by
    stage, by the cycle each piece of work ran in."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parent))
    from nodes import NodePair
    from sim_plant import node as plant_node
    pair = NodePair()
    plant = pair.p
    calls = []
    for obj, name in ((plant.wearer, "_amplitudes"), (plant.wearer, "_make_block"), (plant.truth_emg, "process")):
        f = getattr(obj, name)
        setattr(obj, name, lambda *a, _f=f, _n=name: (calls.append((_n, plant.k)), _f(*a))[1])
    for _ in range(2100):
        pair.step()
    B, P = plant_node.BLOCK, plant_node.PREFETCH
    later = [(name, k % B) for name, k in calls if k is not None and k >= B - P - 1]
    # blocks 1 and 2: stage s in the advance of cycle k = B - P - 1 + s (of the block before),
    # the one that integrates [k, k + 1]; nothing of the making at the boundary itself
    assert later == [("_amplitudes", B - P - 1), ("_make_block", B - P), ("process", B - P + 1)] * 2, later


@pytest.mark.parametrize("lost", [996, 997, 998, 999])
def test_a_sync_lost_while_a_block_is_made_ahead_leaves_the_block_as_it_is(lost):
    """A lost SYNC runs no advance() in its cycle, so that cycle's stage of the next block's
    making runs with the next one: the block after the boundary is the same EMG and true torque
    as with no SYNC lost (a stage skipped once crashed the plant on a missing piece)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parent))
    from nodes import NodePair
    blocks = []
    for skip in (None, lost):
        pair = NodePair()
        for k in range(1003):
            if k != skip:
                pair.step(k=k)
        blocks.append((pair.p._block, pair.p._emg_q, pair.p._tau_true))
    assert blocks[0][0] == 1
    assert blocks[1] == blocks[0]
