"""rtexo.report and rtexo.figures: metrics against hand-derived values and direct numpy
computations, the violation rule, and the files written."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rtexo import report
from rtexo.config import load_config
from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS
from rtexo.figures import write_figures
from rtexo.supervisor import State
from rtexo.simulate import RunResult, simulate

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def runs(cfg):
    return {name: simulate(cfg, name, duration=2.0) for name in ("jsic", "jstc", "tsic")}


def handmade(controller: str, t: np.ndarray, **columns) -> RunResult:
    """A RunResult with the given state columns (everything else 0), for values derivable by hand."""
    state = np.zeros((len(t), len(STATE_FIELDS)))
    truth = np.zeros((len(t), len(TRUTH_FIELDS)))
    state[:, STATE_FIELDS.index("t")] = t
    state[:, STATE_FIELDS.index("state")] = State.RUNNING
    truth[:, TRUTH_FIELDS.index("t")] = t
    for name, values in columns.items():
        state[:, STATE_FIELDS.index(name)] = values
    return RunResult(controller, state, truth, {"model": "handmade"}, 0.5)


def periodic_t(periods: int = 3, per_period: int = 4000) -> np.ndarray:
    # a multiple of 4 samples per period, so that sin reaches exactly 1 at a sample
    return np.arange(periods * per_period) * (2 * math.pi / per_period)


# ----------------------------------------------------------------------------------------------
# (60)-(61)


def test_rms_of_one_sine_component_is_one_over_sqrt_two(cfg):
    t = periodic_t()
    m = report.metrics(handmade("jsic", t, xi1=np.sin(t)), cfg)
    assert m["rms"] == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert m["rms_components"] == pytest.approx([1 / math.sqrt(2), 0.0], abs=1e-9)


def test_rms_normalises_each_component_by_its_own_peak(cfg):
    # 5 sin and 0.002 cos normalise to sin and cos: mean(sin^2 + cos^2) = 1
    t = periodic_t()
    m = report.metrics(handmade("jsic", t, xi1=5 * np.sin(t), xi2=0.002 * np.cos(t)), cfg)
    assert m["rms"] == pytest.approx(1.0, rel=1e-9)
    assert m["normalisation_max_abs_xi"] == pytest.approx([5.0, 0.002], rel=1e-12)


def test_rms_of_a_square_wave_is_one(cfg):
    t = periodic_t(2, 1000)
    m = report.metrics(handmade("jsic", t, xi2=np.where(np.sin(t) >= 0, -0.3, 0.3)), cfg)
    assert m["rms"] == pytest.approx(1.0, rel=1e-12)


def test_metrics_match_numpy_on_a_real_run(cfg, runs):
    r = runs["jsic"]
    m = report.metrics(r, cfg)
    run = r.column("state") == State.RUNNING
    # 2 s of RUNNING, then the graceful stop's torque ramp: the paper's metrics cover RUNNING only
    assert m["running_cycles"] == int(np.count_nonzero(run)) == 2000 and m["duration_s"] == pytest.approx(2.0)
    assert m["cycles"] > 2000 and m["final_state"] == "STOPPED" and m["fault"] is None
    xi = np.stack([r.column("xi1"), r.column("xi2")], axis=1)[run]
    e = xi / np.abs(xi).max(axis=0)
    assert m["rms"] == pytest.approx(float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), rel=1e-12)
    assert m["max_abs_u"] == pytest.approx([np.abs(r.column("u1")).max(), np.abs(r.column("u2")).max()])
    assert m["max_abs_tau"] == pytest.approx([np.abs(r.column("tau1")).max(), np.abs(r.column("tau2")).max()])
    assert m["max_abs_ddqe"][1] == pytest.approx(np.abs(r.column("ddqe2")).max())
    assert m["max_abs_tau_e"][1] == pytest.approx(np.abs(r.column("tau_e2")).max())
    # the run is shorter than the 5 s window: final |xi| is the max over the whole run
    assert m["final_abs_xi"] == pytest.approx(np.abs(xi).max())
    assert m["stale_cycles"] == int(np.count_nonzero(r.column("stale")))
    assert m["error_space"].startswith("joint impedance error")
    # JS-IC starts 0.57 rad and 0.5 rad away: the normalised error is far from 0 and below its bound
    assert 0.05 < m["rms"] < math.sqrt(2)


def test_samples_after_running_do_not_enter_the_paper_metrics(cfg):
    t = periodic_t()
    xi1 = np.sin(t)
    state = np.full(len(t), float(State.RUNNING))
    xi1[-100:], state[-100:] = 50.0, State.STOPPING           # a stop ramp with a large error
    r = handmade("jsic", t, xi1=xi1, state=state)
    m = report.metrics(r, cfg)
    # the RUNNING part is sin over 3 periods minus its last 100 samples
    e = np.sin(t[:-100])
    assert m["rms"] == pytest.approx(float(np.sqrt(np.mean(e * e))), rel=1e-12)
    assert m["normalisation_max_abs_xi"][0] == pytest.approx(1.0)
    assert m["running_cycles"] == len(t) - 100 and m["cycles"] == len(t)


def test_final_xi_uses_the_last_five_seconds(cfg):
    t = np.arange(10_000) * cfg.cycle.dt             # 10 s
    xi1 = np.where(t < 4.9995, 1.0, 1e-3)             # large until 5 s, small in the last 5 s
    m = report.metrics(handmade("jsic", t, xi1=xi1, xi2=np.full_like(t, -2e-4)), cfg)
    assert m["final_abs_xi_components"] == pytest.approx([1e-3, 2e-4])
    assert m["final_abs_xi"] == pytest.approx(1e-3)


def test_error_growth_time_and_tau_e2_there(cfg):
    t = np.arange(21_000) * cfg.cycle.dt
    xi2 = 1e-3 * np.sin(t) + np.where(t >= 15.0, 0.05 * (t - 15.0), 0.0)
    tau_e2 = 0.5 + 0.25 * t
    m = report.metrics(handmade("jstc", t, xi2=xi2, tau_e2=tau_e2), cfg)
    ref = np.abs(xi2[(t >= 7.0) & (t < 8.0)]).max()
    k = np.flatnonzero((t >= 8.0) & (np.abs(xi2) > 10 * ref))[0]
    assert m["error_growth_reference_abs_xi2"] == pytest.approx(ref)
    assert m["error_growth_time_s"] == pytest.approx(t[k])
    assert 15.0 < m["error_growth_time_s"] < 15.5
    assert m["error_growth_tau_e2_nm"] == pytest.approx(tau_e2[k])


def test_no_error_growth_when_the_error_stays_small(cfg):
    t = np.arange(12_000) * cfg.cycle.dt
    m = report.metrics(handmade("jsic", t, xi2=1e-3 * np.sin(t)), cfg)
    assert m["error_growth_time_s"] is None and m["error_growth_tau_e2_nm"] is None


# ----------------------------------------------------------------------------------------------
# bounds and violations


def test_jsic_asking_for_T_or_more_is_a_violation(cfg):
    t = np.arange(100) * cfg.cycle.dt
    u1 = np.where(np.arange(100) == 50, 250.0, 10.0)
    u2 = np.where(np.arange(100) >= 90, -15.0, 1.0)   # exactly -T2 counts: |u| >= T
    m = report.metrics(handmade("jsic", t, u1=u1, u2=u2, tau1=np.clip(u1, -200, 200), tau2=u2), cfg)
    assert m["cycles_u_at_or_beyond_T"] == [1, 10]
    assert report.bounds_violated(m)
    assert any(v.startswith("(24) |u1| < T1") for v in m["violations"])
    assert any(v.startswith("(24) |u2| < T2") and "10 cycles" in v for v in m["violations"])


@pytest.mark.parametrize("controller", ["jstc", "tsic"])
def test_comparison_controllers_beyond_T_is_an_observation(cfg, controller):
    t = np.arange(100) * cfg.cycle.dt
    u1 = np.full(100, 1000.0)
    m = report.metrics(handmade(controller, t, u1=u1, tau1=np.full(100, 200.0)), cfg)
    assert m["cycles_u_at_or_beyond_T"] == [100, 0]
    assert not report.bounds_violated(m)
    assert any(o.startswith("(24) |u1| < T1") for o in m["observations"])


def test_a_torque_beyond_the_clamp_is_a_violation_for_every_controller(cfg):
    t = np.arange(10) * cfg.cycle.dt
    m = report.metrics(handmade("tsic", t, u2=np.full(10, 30.0), tau2=np.full(10, 15.5)), cfg)
    assert report.bounds_violated(m)
    assert any(v.startswith("clamp |tau2| <= T2") for v in m["violations"])


def test_impedance_bound_exceeded_is_reported_not_a_violation(cfg):
    """Assumption 4 is a premise of (24), not a torque bound: observed, never exit 3."""
    t = np.arange(10) * cfg.cycle.dt
    m = report.metrics(handmade("jsic", t, dqe2=np.full(10, 0.2)), cfg)
    assert m["violations"] == [] and not report.bounds_violated(m)
    assert any("B_ev" in o for o in m["observations"])


def test_real_runs_keep_their_claims(cfg, runs):
    jsic, tsic = report.metrics(runs["jsic"], cfg), report.metrics(runs["tsic"], cfg)
    assert jsic["violations"] == [] and not report.bounds_violated(jsic)
    # TS-IC asks for more than T_i at the start, as the paper expects: observed, not violated
    assert tsic["cycles_u_at_or_beyond_T"] == [int(np.count_nonzero(np.abs(runs["tsic"].column(f"u{i}")) >= T))
                                               for i, T in ((1, 200.0), (2, 15.0))]
    assert sum(tsic["cycles_u_at_or_beyond_T"]) > 0
    assert not report.bounds_violated(tsic) and tsic["observations"]


def test_metrics_of_an_empty_run(cfg):
    empty = RunResult("jsic", np.zeros((0, len(STATE_FIELDS))), np.zeros((0, len(TRUTH_FIELDS))))
    m = report.metrics(empty, cfg)
    assert m["cycles"] == 0 and not report.bounds_violated(m)


def test_metrics_of_four_joints_without_plant_truth():
    """A recording of the controller alone (its own black box, a recorder without a plant) of
    config/exo4dof.yaml: the metrics of its 4 joints, the envelope left unchecked, not crashed on."""
    from rtexo import fields
    exo = load_config(Path(__file__).resolve().parents[1] / "config" / "exo4dof.yaml")
    names, truth_names = fields.for_config(exo)
    t = np.arange(3000) * exo.cycle.dt
    state = np.zeros((len(t), len(names)))
    state[:, names.index("t")] = t
    state[:, names.index("state")] = State.RUNNING
    state[:, names.index("u3")] = state[:, names.index("tau3")] = 2.5 * np.sin(t)
    run = RunResult("jsic", state, np.zeros((0, len(truth_names))), {}, 0.0, {}, [], names, truth_names)
    m = report.metrics(run, exo)
    assert m["running_cycles"] == 3000 and len(m["max_abs_u"]) == 4
    assert m["max_abs_u"][2] == pytest.approx(2.5 * np.abs(np.sin(t)).max())
    assert m["q_range"] is None and m["max_abs_dq"] is None and m["max_abs_tau_e_truth"] is None
    assert m["unchecked"] == ["the envelope (q, dq): no plant truth was recorded"]
    assert not [b for b in m["bounds"] if b["kind"] == "envelope"]
    assert "clamp |tau4| <= T4" in [b["name"] for b in m["bounds"]] and not report.bounds_violated(m)


# ----------------------------------------------------------------------------------------------
# files


def test_reports_and_figures_are_written(cfg, runs, tmp_path):
    results = list(runs.values())
    paths = write_figures(results, cfg, tmp_path)
    names = ["fig1_muscle_torque.png", "fig2_errors.png", "fig3_torques.png", "fig4_impedance.png"]
    assert [p.name for p in paths] == names
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 10_000, p.name

    doc = report.write_reports(results, cfg, tmp_path, extra={"human": "synthetic"})
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert on_disk == doc
    assert set(doc["controllers"]) == {"jsic", "jstc", "tsic"}
    assert doc["config"] == cfg.source and doc["wearer"]["model"] == "synthetic"
    assert doc["error_definitions"]["tsic"].endswith(", m")
    assert doc["table2"]["rms"]["jsic"] == pytest.approx(report.metrics(runs["jsic"], cfg)["rms"])
    assert doc["figures"] == names
    faulted = any(r.counters.get("fault") for r in results)
    assert doc["table2"]["comparable"] is (not faulted)
    assert doc["gains"]["jsic"]["K_P"] == list(cfg.controllers.jsic.K_P)
    assert doc["bounds_violated"] is False
    md = (tmp_path / "report.md").read_text()
    assert "JS-IC: PASS" in md and "Table 2" in md and "Table 1" in md
    for name in names:
        assert f"]({name})" in md


def test_single_run_report_has_no_table2_and_no_missing_figures(cfg, runs, tmp_path):
    doc = report.write_reports([runs["jsic"]], cfg, tmp_path)
    assert "table2" not in doc and doc["figures"] == []
    assert "](fig" not in (tmp_path / "report.md").read_text()


def test_violations_reach_the_json_and_the_summary(cfg, tmp_path):
    t = np.arange(100) * cfg.cycle.dt
    bad = handmade("jsic", t, u1=np.full(100, 201.0), tau1=np.full(100, 200.0))
    doc = report.write_reports([bad], cfg, tmp_path)
    assert doc["bounds_violated"] is True and doc["controllers"]["jsic"]["violations"]
    assert "JS-IC: FAIL" in (tmp_path / "report.md").read_text()


# ----------------------------------------------------------------------------------------------
# RMS per phase (issue 13, item 7)


def test_rms_per_phase_by_hand(cfg):
    """xi1 = 2 on [0, 2), 0.5 on [2, 8), 0.1 on [8, 12); xi2 = 0.02 throughout. Normalised by the
    run's maxima (2 and 0.02): e1 = 1, 0.25, 0.05 and e2 = 1, so the phases' RMS are sqrt(1 + 1),
    sqrt(0.0625 + 1), sqrt(0.0025 + 1); the physical ones sqrt(4 + 4e-4), sqrt(0.25 + 4e-4),
    sqrt(0.01 + 4e-4)."""
    t = np.arange(12000) * 1e-3
    xi1 = np.where(t < 2, 2.0, np.where(t < 8, 0.5, 0.1))
    m = report.metrics(handmade("jsic", t, xi1=xi1, xi2=np.full(len(t), 0.02)), cfg)
    phases = {p["phase"]: p for p in m["rms_phases"]}
    assert [p["phase"] for p in m["rms_phases"]] == ["transient", "quiet", "growing_tau_e"]
    assert [phases[k]["samples"] for k in phases] == [2000, 6000, 4000]
    assert phases["transient"]["rms_normalised"] == pytest.approx(math.sqrt(2.0), rel=1e-12)
    assert phases["quiet"]["rms_normalised"] == pytest.approx(math.sqrt(1.0625), rel=1e-12)
    assert phases["growing_tau_e"]["rms_normalised"] == pytest.approx(math.sqrt(1.0025), rel=1e-12)
    assert phases["transient"]["rms_physical"] == pytest.approx(math.sqrt(4.0004), rel=1e-12)
    assert phases["quiet"]["rms_physical"] == pytest.approx(math.sqrt(0.2504), rel=1e-12)
    assert phases["growing_tau_e"]["rms_physical"] == pytest.approx(math.sqrt(0.0104), rel=1e-12)
    assert phases["transient"]["to_s"] == 2.0 and phases["growing_tau_e"]["to_s"] is None
    # the whole-run normalisation: the phases' squares add up to (61)
    total = sum(p["samples"] * p["rms_normalised"] ** 2 for p in m["rms_phases"])
    assert total == pytest.approx(12000 * m["rms"] ** 2, rel=1e-12)


def test_rms_per_phase_reaches_both_reports(cfg, runs, tmp_path):
    doc = report.write_reports(list(runs.values()), cfg, tmp_path)
    for name, m in doc["controllers"].items():
        assert [p["phase"] for p in m["rms_phases"]] == ["transient", "quiet", "growing_tau_e"]
        assert m["rms_phases"][0]["samples"] == 2000 and m["rms_phases"][1]["samples"] == 0
        assert doc["table2"]["rms_phases"][name]["transient"]["rms_normalised"] == pytest.approx(m["rms"], rel=1e-12)
    md = (tmp_path / "report.md").read_text()
    assert "RMS (61) over transient 0-2 s" in md and "RMS of the error over growing tau_e 8 s-end" in md


def test_fast_column_reductions_equal_numpys_to_the_bit():
    """metrics' per-column peaks, column views and row slices (the sweep calls metrics once per
    lane) give what numpy's reductions over axis 0 and boolean indexing give, bit for bit: NaN,
    signed zeros and infinities included."""
    rng = np.random.default_rng(7)
    a = rng.standard_normal((1000, 3))
    a[5, 0], a[6, 1], a[7, 2], a[8, 2] = np.nan, -0.0, np.inf, -np.inf
    for x in (a, a[:, :2], np.asfortranarray(a), a[::3], np.zeros((4, 2)) * -1.0):
        assert report._peak(x).tobytes() == np.max(np.abs(x), axis=0).tobytes()
        for f in (np.min, np.max):
            assert report._by_column(f, x).tobytes() == f(x, axis=0).tobytes()
    fields = ("t", "xi1", "xi2", "u1", "xi3")
    s = rng.standard_normal((50, len(fields)))
    view = report._columns(s, fields, ["xi1", "xi2"])
    assert view.base is s and np.array_equal(view, np.stack([s[:, 1], s[:, 2]], axis=1))
    assert np.array_equal(report._columns(s, fields, ["xi1", "xi2", "xi3"]), s[:, [1, 2, 4]])
    block = np.zeros(50, dtype=bool)
    block[10:40] = True
    assert report._rows(block) == slice(10, 40)
    gappy = block.copy()
    gappy[20] = False
    for mask in (gappy, np.zeros(50, dtype=bool)):
        assert report._rows(mask) is mask
    assert np.array_equal(s[report._rows(block)], s[block])
