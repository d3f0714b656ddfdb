"""The paper run end to end: the rtexo CLI simulates config/paper.yaml in one process, and the
exported CSV is checked against the paper's equations recomputed here independently."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtexo.config import load_config
from rtexo.fields import STATE_FIELDS

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "rtexo", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def _export(mcap: Path, csv_path: Path, process: bool = False) -> None:
    """The export command, as its own process (``process``: as users run it) or in this one."""
    if process:
        res = subprocess.run([sys.executable, "-m", "rtexo_tools.telemetry", "export", str(mcap), "--csv",
                              str(csv_path)], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        return
    from rtexo_tools.telemetry import main as telemetry
    assert telemetry(["export", str(mcap), "--csv", str(csv_path)]) == 0


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = np.array([[float(v) for v in row] for row in reader])
    return {name: rows[:, i] for i, name in enumerate(header)}, header


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = _run("simulate", "--config", "config/paper.yaml", "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    _export(out / "run.mcap", out / "run.csv", process=True)
    cols, header = _read_csv(out / "run.csv")
    return out, cols, header


def test_outputs_written(paper_run):
    out, _, header = paper_run
    for name in ("run.mcap", "report.json", "report.md", "fig1_muscle_torque.png", "fig2_errors.png",
                 "fig3_torques.png", "fig4_impedance.png"):
        assert (out / name).stat().st_size > 0, name
    assert tuple(header[: len(STATE_FIELDS)]) == STATE_FIELDS


def test_jsic_meets_the_paper_bounds(paper_run):
    _, c, _ = paper_run
    cfg = load_config()
    T1, T2 = cfg.torque_limits
    running = c["state"] == 3
    assert running.sum() == 36000 and np.all(np.diff(c["t"][running]) > 0)
    assert c["state"][-1] == 5                                                  # STOPPED at the end
    assert np.max(np.abs(c["u1"])) < T1 and np.max(np.abs(c["u2"])) < T2      # the law itself, not the clamp
    assert np.max(np.abs(c["qe2"])) <= 0.85
    last = running & (c["t"] >= 31.0)
    assert np.max(np.abs(c["xi1"][last])) < 1e-3 and np.max(np.abs(c["xi2"][last])) < 1e-3
    # the wearer really pushes: the estimate reaches most of the 8.5 Nm bound, never beyond it
    assert 7.5 < np.max(c["tau_e2"]) < 8.5
    assert np.all(c["tau_e1"] == 0.0)


def _sig_s(x, L, M):
    y = np.array(x, dtype=float)
    out = np.where(np.abs(y) <= L, y, np.sign(y) * L + (M - L) * np.tanh((y - np.sign(y) * L) / (M - L)))
    return out


def test_columns_satisfy_equations_15_14_21_22(paper_run):
    """Recompute (15), (14), (21)-(22) from the CSV alone with the paper's formulas."""
    _, cols, _ = paper_run
    law_ran = (cols["state"] == 3) | (cols["state"] == 4)          # RUNNING and STOPPING rows
    c = {name: v[law_ran] for name, v in cols.items()}
    running = c["state"] == 3
    cfg = load_config()
    th = cfg.robot.model.theta
    imp = cfg.impedance
    g = cfg.controllers.jsic

    def close(a, b):
        scale = np.maximum(1.0, np.maximum(np.abs(a), np.abs(b)))
        return np.max(np.abs(a - b) / scale)

    for i in (1, 2):
        # (15): xi = q - q_d - q_e ; xi' = q' - (q_d' + q_e')
        assert close(c[f"xi{i}"], c[f"q{i}"] - c[f"qd{i}"] - c[f"qe{i}"]) < 1e-6
        assert close(c[f"dxi{i}"], c[f"dq{i}"] - c[f"dqd{i}"] - c[f"dqe{i}"]) < 1e-6
        # (14): H_E q_e'' + D_E q_e' + K_E q_e = tau_e
        lhs = imp.H_E[i - 1] * c[f"ddqe{i}"] + imp.D_E[i - 1] * c[f"dqe{i}"] + imp.K_E[i - 1] * c[f"qe{i}"]
        assert close(lhs, c[f"tau_e{i}"]) < 1e-6
    # (48)-(49)
    w = cfg.trajectory.omega
    tr = c["t"][running]
    assert close(c["qd1"][running], math.pi / 2 + np.sin(w * tr)) < 1e-9
    assert close(c["qd2"][running], np.cos(w * tr)) < 1e-9
    # (21)-(22) with Y(q, q_h', q_h'') theta = H q_h'' + C(q, q_h') q_h' + F q_h' + g
    q1, q2 = c["q1"], c["q2"]
    v1, v2 = c["dqd1"] + c["dqe1"], c["dqd2"] + c["dqe2"]
    a1, a2 = c["ddqd1"] + c["ddqe1"], c["ddqd2"] + c["ddqe2"]
    c2, s2 = np.cos(q2), np.sin(q2)
    H11, H12, H22 = th[0] + 2 * th[1] * c2, th[1] * c2 + th[2], th[2]
    h = -th[1] * s2
    Cv1 = h * v2 * v1 + h * (v1 + v2) * v2
    Cv2 = -h * v1 * v1
    g1 = th[5] * np.sin(q1) + th[6] * np.sin(q1 + q2)
    g2 = th[6] * np.sin(q1 + q2)
    Y1 = H11 * a1 + H12 * a2 + Cv1 + th[3] * v1 + g1
    Y2 = H12 * a1 + H22 * a2 + Cv2 + th[4] * v2 + g2
    for i, Y in ((1, Y1), (2, Y2)):
        sP = _sig_s(g.K_P[i - 1] * c[f"xi{i}"], g.L_P[i - 1], g.M_P[i - 1])
        sD = np.clip(g.K_D[i - 1] * c[f"dxi{i}"], -g.M_D[i - 1], g.M_D[i - 1])
        u = -sP - sD + Y + c[f"tau_e{i}"]
        assert close(c[f"u{i}"], u) < 1e-6
        T = cfg.torque_limits[i - 1]
        assert close(c[f"tau{i}"], T * np.clip(c[f"u{i}"] / T, -1, 1)) < 1e-12     # (3)


def test_command_acts_one_cycle_later(tmp_path):
    """SPEC 2: a command computed in cycle k acts on [k+1, k+2] (plant truth: applied torque)."""
    from rtexo.simulate import simulate
    cfg = load_config()
    r = simulate(cfg, "jsic", duration=0.05)
    for i, joint in enumerate(cfg.joints, start=1):
        drive = cfg.device(joint.drive)
        quantum = drive.rated_torque_mNm * drive.gear_ratio[0] / drive.gear_ratio[1] / 1e6   # Nm per per mille
        applied = r.truth_column(f"tau{i}")
        commanded = r.column(f"tau{i}")
        assert applied[0] == 0.0
        # the drive applies the command as the RPDO carries it: per mille of its rated torque,
        # rounded to the nearest quantum
        np.testing.assert_allclose(applied[1:], commanded[:-1], atol=quantum / 2 + 1e-12)
        assert np.max(np.abs(applied[1:] - commanded[:-1])) > 0 or quantum < 1e-9


def test_same_command_twice_gives_identical_csv(tmp_path):
    exports = []
    for n in (1, 2):
        out = tmp_path / f"run{n}"
        res = _run("simulate", "--duration", "3", "--out", str(out), "--quiet", "--no-figures")
        assert res.returncode == 0, res.stderr
        _export(out / "run.mcap", out / "run.csv")
        exports.append((out / "run.csv").read_bytes())
    assert exports[0] == exports[1] and len(exports[0]) > 100_000


BURSTS = Path(__file__).resolve().parents[2] / "shared" / "data" / "biceps_bursts_1khz.csv"
REFERENCE = json.loads((Path(__file__).with_name("data") / "reference_runs.json").read_text())["runs"]


_DIGESTS = """
import hashlib, sys
import numpy as np
from rtexo.config import load_config
from rtexo.simulate import simulate
controller, human, duration = sys.argv[1], sys.argv[2], float(sys.argv[3]) or None
r = simulate(load_config(None), controller, human, duration=duration, log=lambda *a, **k: None)
print(r.state.shape[0], *(hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest() for a in (r.state, r.truth)))
"""


def _numpy_dispatch() -> list[str]:
    """The CPU features numpy dispatches to on this machine above its baseline (AVX2, AVX-512)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:                                  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def _digests(controller: str, human: str, duration: float = 0.0, baseline: bool = False) -> list[str]:
    """(rows, state digest, truth digest) of a simulate run in a fresh process; ``baseline``:
    with numpy's dispatch turned down to its baseline (NPY_DISABLE_CPU_FEATURES)."""
    import os
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": " ".join(_numpy_dispatch()) if baseline else ""}
    res = subprocess.run([sys.executable, "-c", _DIGESTS, controller, human, str(duration)], capture_output=True,
                         text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stdout.split()


def test_the_run_does_not_depend_on_the_cpus_simd_level():
    """numpy picks its ufunc loops by the CPU (AVX2, AVX-512): a run whose numbers went through
    them would differ from machine to machine in the last bits (rtexo/libm.py). A 4 s run with
    numpy's dispatch on and turned down to its baseline has the same digests. (The reference
    digests below are checked at the baseline, so they hold on every CPU.)"""
    if not _numpy_dispatch():
        pytest.skip("numpy dispatches nothing above its baseline on this CPU")
    on, off = _digests("jsic", "synthetic", 4.0), _digests("jsic", "synthetic", 4.0, baseline=True)
    assert on == off, f"(rows, state, truth digests) with numpy's {_numpy_dispatch()} on: {on}, off: {off}"


@pytest.mark.parametrize("controller, human", [
    ("jsic", "synthetic"),
    pytest.param("jstc", "synthetic", marks=pytest.mark.slow),
    pytest.param("tsic", "synthetic", marks=pytest.mark.slow),
    pytest.param("jsic", "replay", marks=pytest.mark.slow)])
def test_the_paper_run_is_bit_identical_to_its_reference_recording(controller, human):
    """The reference recordings (tests/data/reference_runs.json) hold the arrays' digests of each
    run, recorded before the code was restructured and re-recorded when the numbers changed on
    purpose: the same numbers, bit for bit. The run is made with numpy's CPU dispatch at its
    baseline, so the digests are those of every machine (rtexo/libm.py; the test above holds
    the dispatched run equal to it)."""
    spec = "synthetic" if human == "synthetic" else f"replay:{BURSTS}"
    if human == "replay" and not BURSTS.exists():
        pytest.skip(f"{BURSTS} is not here (../shared/data)")
    rows, state, truth = _digests(controller, spec, baseline=True)
    ref = REFERENCE[f"{controller}/{human}"]
    assert int(rows) == ref["rows"], f"{rows} samples, the reference has {ref['rows']}"
    assert state == ref["state_sha256"], "the state samples differ from the reference recording's"
    assert truth == ref["truth_sha256"], "the plant's truth samples differ from the reference recording's"


# ------------------------------------------------------------------------------------------------
# skipped cycles: every integrator advances by the elapsed time (issue 13, item 1)


def _run_with_skips(cfg, controller: str, duration: float, skips: dict[int, int]):
    """The lockstep loop of rtexo simulate (rtexo/runtime.py) over the in-process plant, except
    that after cycle k the loop owner goes on with cycle k + skips[k], as after a stall of the
    controller (it never bursts to catch up): the SYNCs in between are never sent, and the plant
    integrates the missed cycles when the SYNC counter jumps. The in-process plant answers each
    SYNC at once, so every frame of the cycle is in when update runs (after a skip the drives'
    every-10th-SYNC statusword TPDO keeps its count of SYNCs received, so complete(k) is not
    awaited: as in realtime, the cycle runs with what came). -> (samples, the cycle)."""
    import time

    from rtexo.cycle import Cycle
    from rtexo.transport import Transport
    from sim_plant import wearers
    from sim_plant.config import plant_config
    from sim_plant.inprocess import PlantBus
    from sim_plant.node import PlantNode
    pc = plant_config(cfg)
    cycle = Cycle(cfg, controller, duration=duration)
    bus = PlantBus(PlantNode(pc, wearers.make("synthetic", pc)))
    tx = Transport(bus)
    cycle.boot(bus, time.time_ns(), log=lambda *a: None)
    samples, k = [], 0
    while not cycle.finished:
        tx.send_many(cycle.sync(k))
        for can_id, data in tx.poll():
            cycle.receive(can_id, data)
        tx.send_many(cycle.update(k))
        s = cycle.sample()
        if s is not None:
            samples.append(s)
        k += skips.get(k, 1)
    return np.array(samples, dtype=np.float64), cycle


def _exact_14(h, d, k, x0, v0, tau, T):
    """(14) over T with tau held, by the matrix exponential of the 2x2 system (not the augmented
    form rtexo.impedance uses): x(T) = e^{AT} x0 + A^-1 (e^{AT} - I) B tau."""
    from scipy.linalg import expm
    A = np.array([[0.0, 1.0], [-k / h, -d / h]])
    E = expm(A * T)
    return E @ [x0, v0] + np.linalg.solve(A, (E - np.eye(2)) @ [0.0, tau / h])


SKIPS = {1500: 5, 2600: 9, 3100: 3}   # cycles 1501-1504, 2601-2608 (RUNNING), 3101-3102 (STOPPING) never happen


@pytest.fixture(scope="module")
def skipped(cfg):
    return {c: _run_with_skips(cfg, c, 3.0, SKIPS) for c in ("jsic", "jstc")}


def test_skipped_cycles_are_gaps_in_the_samples(cfg, skipped):
    state, cycle = skipped["jsic"]
    col = cycle.state_fields.index
    t = state[:, col("t")]
    gaps = np.round(np.diff(t) / cfg.cycle.dt).astype(int)
    assert sorted(set(gaps)) == [1, 3, 5, 9] and list(gaps).count(1) == len(gaps) - 3
    assert cycle.counters()["final_state"] == "STOPPED"


def test_impedance_filter_advances_by_the_elapsed_time(cfg, skipped):
    """q_e of every recorded cycle is (14) integrated exactly from the previous one over the time
    between them, with that cycle's tau_e held (SPEC 2.5), skips included."""
    state, cycle = skipped["jsic"]
    col = cycle.state_fields.index
    law_ran = np.isin(state[:, col("state")], (3, 4))                        # RUNNING, STOPPING
    s = state[law_ran]
    t, qe, dqe, tau = s[:, col("t")], s[:, col("qe2")], s[:, col("dqe2")], s[:, col("tau_e2")]
    imp = cfg.impedance
    h, d, k = imp.H_E[1], imp.D_E[1], imp.K_E[1]
    assert qe[0] == 0.0 and dqe[0] == 0.0
    errors, one_cycle = [], []
    for i in range(1, len(t)):
        T = t[i] - t[i - 1]
        ref = _exact_14(h, d, k, qe[i - 1], dqe[i - 1], tau[i - 1], T)
        errors.append(np.max(np.abs(ref - (qe[i], dqe[i]))))
        if T > 1.5 * cfg.cycle.dt:        # what the code did before: one cycle's worth whatever the gap
            one_cycle.append(np.max(np.abs(_exact_14(h, d, k, qe[i - 1], dqe[i - 1], tau[i - 1], cfg.cycle.dt)
                                           - (qe[i], dqe[i]))))
    assert max(errors) < 1e-12
    assert len(one_cycle) == 3 and min(one_cycle) > 1e4 * max(errors)


def test_jstc_adaptation_advances_by_the_elapsed_time(cfg, skipped):
    """(53) re-integrated from the recorded samples with forward Euler over the time between
    updates gives the law's final phi; one dt per update (the old behaviour) does not."""
    from rtexo.dynamics import Paper2Dof
    from rtexo.gsf import sigma_s
    state, cycle = skipped["jstc"]
    col = cycle.state_fields.index
    # the cycles the law ran in: RUNNING, STOPPING and the one whose commands ended the stop
    # (its sample shows STOPPED), i.e. the samples with a command
    s = state[(state[:, col("u1")] != 0.0) | (state[:, col("u2")] != 0.0)]
    assert len(s) == len(state) and state[-1, col("state")] == 5
    g = cfg.controllers.jstc
    model = Paper2Dof(cfg.robot.model.theta)
    t = s[:, col("t")]
    periods = np.diff(t, prepend=t[0] - cfg.cycle.dt)           # the first update follows ENABLING's cycle
    assert sorted(set(np.round(periods / cfg.cycle.dt).astype(int))) == [1, 3, 5, 9]

    def integrate(periods):
        phi = list(g.phi0)
        for row, p in zip(s, periods):
            q = (row[col("q1")], row[col("q2")])
            e = [q[i] - row[col(f"qd{i + 1}")] for i in range(2)]
            de = [row[col(f"dq{i + 1}")] - row[col(f"dqd{i + 1}")] for i in range(2)]
            Y = model.regressor(q, (row[col("dqd1")], row[col("dqd2")]), (row[col("ddqd1")], row[col("ddqd2")]))
            sv = [de[i] + g.epsilon * sigma_s(g.K_P[i] * e[i], g.L_P[i], g.M_P[i]) for i in range(2)]
            for m in range(len(phi)):
                phi[m] -= p * g.Gamma[m] * sum(Y[i][m] * sv[i] for i in range(2))
        return np.array(phi)

    law_phi = np.array(cycle.chain.law.phi)
    np.testing.assert_allclose(integrate(periods), law_phi, rtol=1e-12, atol=1e-15)
    stuck = integrate(np.full(len(periods), cfg.cycle.dt))
    moved = np.abs(law_phi - np.array(g.phi0))
    assert np.max(np.abs(stuck - law_phi) / moved) > 1e-4      # the check would have caught it
