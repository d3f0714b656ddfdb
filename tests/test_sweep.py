"""rtexo sweep (rtexo/sweep.py): the grid language, one row per run, each row the single
`rtexo simulate` of its config bit for bit, faults and mismatch as keys, bad specs as one line
and exit 2, and the Dask path against a local two-worker cluster (slow; skipped without dask)."""
from __future__ import annotations

import csv
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtexo import sweep
from rtexo.config import read_yaml

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "config" / "paper.yaml")


def _digest(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


# ------------------------------------------------------------------------------------------------
# the grid


def test_grid_values():
    g = sweep.parse_grid("controllers.jsic.K_P=[[400, 120], [200, 60]]; seed=1..3; emg.lowpass_hz=lin(2, 4, 3);"
                         "controllers.jsic.K_D[1]=log(1, 100, 3); controller=tsic")
    assert g == {"controllers.jsic.K_P": [[400, 120], [200, 60]], "plant.wearer.synthetic.seed": [1, 2, 3],
                 "emg.lowpass_hz": [2.0, 3.0, 4.0], "controllers.jsic.K_D[1]": [1.0, 10.0, 100.0],
                 "controller": ["tsic"]}
    runs = sweep.expand(g)
    assert len(runs) == 2 * 3 * 3 * 3 * 1
    assert runs[0] == {"controllers.jsic.K_P": [400, 120], "plant.wearer.synthetic.seed": 1, "emg.lowpass_hz": 2.0,
                       "controllers.jsic.K_D[1]": 1.0, "controller": "tsic"}
    assert runs[-1]["controllers.jsic.K_P"] == [200, 60] and runs[1]["controllers.jsic.K_D[1]"] == 10.0


def test_random_sample_is_seeded_and_inside_its_distributions():
    g = sweep.parse_grid("plant.wearer.mismatch.delay_ms=uniform(0, 100);controllers.jsic.K_P[0]=loguniform(10, 1000);"
                         "seed=randint(1, 5);controller=[jsic, tsic]")
    a, b, c = sweep.expand(g, 200, seed=4), sweep.expand(g, 200, seed=4), sweep.expand(g, 200, seed=5)
    assert a == b and a != c and len(a) == 200
    d = np.array([r["plant.wearer.mismatch.delay_ms"] for r in a])
    k = np.array([r["controllers.jsic.K_P[0]"] for r in a])
    assert d.min() >= 0 and d.max() < 100 and 20 < d.mean() < 80
    assert k.min() >= 10 and k.max() <= 1000 and 50 < np.exp(np.mean(np.log(k))) < 200     # log-uniform: median 100
    assert {r["plant.wearer.synthetic.seed"] for r in a} == {1, 2, 3, 4, 5}
    assert {r["controller"] for r in a} == {"jsic", "tsic"}


def test_grid_file(tmp_path):
    f = tmp_path / "grid.yaml"
    f.write_text("controller: [jsic, jstc]\nseed: '1..2'\nplant.wearer.mismatch.hill.f_M0: 0.2\n")
    assert sweep.parse_grid(f"@{f}") == {"controller": ["jsic", "jstc"], "plant.wearer.synthetic.seed": [1, 2],
                                         "plant.wearer.mismatch.hill.f_M0": [0.2]}


@pytest.mark.parametrize("spec, words", [
    ("", "empty"),
    ("K_P", "KEY=VALUES"),
    ("controllers.jsic.K_P=[", "not YAML"),
    ("seed=5..1", "empty"),
    ("controllers..K_P=[1]", "dotted config key"),
    ("emg.lowpass_hz=lin(1, 2)", "3 numbers"),
    ("emg.lowpass_hz=log(0, 2, 3)", "positive"),
    ("seed=[1];seed=[2]", "twice"),
    ("emg.lowpass_hz=uniform(3, 1)", "LO < HI"),
    ("emg.lowpass_hz=[]", "empty"),
])
def test_bad_grid_is_one_line(spec, words):
    with pytest.raises(sweep.SweepError) as info:
        sweep.expand(sweep.parse_grid(spec))
    assert words in str(info.value) and "\n" not in str(info.value)


def test_a_distribution_needs_sample():
    with pytest.raises(sweep.SweepError, match="--sample"):
        sweep.expand(sweep.parse_grid("emg.lowpass_hz=uniform(1, 3)"))


def test_set_path_creates_sections_and_sets_list_items():
    raw = {"controllers": {"jsic": {"K_P": [400.0, 120.0]}}, "plant": {"wearer": {}}}
    sweep.set_path(raw, "controllers.jsic.K_P[1]", 60.0)
    sweep.set_path(raw, "plant.wearer.mismatch.hill.f_M0", 0.1)
    assert raw == {"controllers": {"jsic": {"K_P": [400.0, 60.0]}},
                   "plant": {"wearer": {"mismatch": {"hill": {"f_M0": 0.1}}}}}
    with pytest.raises(sweep.SweepError, match=r"\[5\]"):
        sweep.set_path(raw, "controllers.jsic.K_P[5]", 1.0)


# ------------------------------------------------------------------------------------------------
# the runs


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Six lanes over two processes: gains, a wearer seed, the controller, a mismatch, a drive fault."""
    raw = read_yaml(PAPER)
    runs = [{"controllers.jsic.K_P": [400.0, 120.0]}, {"controllers.jsic.K_P": [200.0, 60.0], "seed": 8},
            {"controller": "tsic"}, {"plant.wearer.mismatch.hill.f_M0": 0.2, "plant.wearer.mismatch.delay_ms": 30},
            {"drive_fault": "emcy:2@0.5", "duration": 1.0}, {"controller": "jstc", "human": "synthetic"}]
    runs = [{sweep.ALIASES.get(k, k): v for k, v in r.items()} for r in runs]
    result = sweep.sweep(raw, PAPER, runs, "jsic", 0.8, workers=2, digests=True)
    out = tmp_path_factory.mktemp("sweep")
    sweep.write_outputs(result, ["controllers.jsic.K_P", "plant.wearer.synthetic.seed", "controller"], out)
    return raw, runs, result, out


def test_every_row_is_the_single_simulate_run_of_its_config(small):
    from rtexo import report
    from rtexo.simulate import plant_faults, simulate
    raw, runs, result, _ = small
    assert result["meta"]["errors"] == 0 and result["meta"]["executor"] == "local processes x 2"
    for run, row in zip(runs, result["rows"]):
        cfg = sweep.run_config(raw, PAPER, run)
        single = simulate(cfg, run.get("controller", "jsic"), None, run.get("duration", 0.8),
                          faults=plant_faults(cfg, None, run.get("drive_fault")), log=lambda *a: None)
        assert row["state_sha256"] == _digest(single.state), run
        assert row["truth_sha256"] == _digest(single.truth), run
        m = report.metrics(single, cfg)
        assert row["rms"] == m["rms"] and row["max_abs_u2"] == m["max_abs_u"][1]


def test_rows_carry_keys_metrics_verdicts_and_faults(small):
    _, runs, result, out = small
    rows = result["rows"]
    assert [r["run"] for r in rows] == list(range(6))
    assert [r["controller"] for r in rows] == ["jsic", "jsic", "tsic", "jsic", "jsic", "jstc"]
    assert rows[0]["controllers.jsic.K_P"] == "[400.0, 120.0]"
    assert rows[0]["bounds_ok"] and rows[0]["u_within_T"] and rows[0]["final_state"] == "STOPPED"
    assert rows[2]["u_within_T"] is False and rows[2]["cycles_u2_ge_T"] > 0       # TS-IC beyond T_2 at the start
    assert rows[4]["final_state"] == "FAULT" and "drive" in rows[4]["fault"] and rows[4]["duration_s"] < 0.6
    assert rows[3]["rms"] != rows[0]["rms"]                                         # the mismatch acts
    for r in rows:
        assert r["rms_transient"] is not None and r["max_abs_u1"] > 0
    with (out / "sweep.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 6 and table[1]["plant.wearer.synthetic.seed"] == "8"
    assert float(table[0]["rms"]) == rows[0]["rms"]
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["meta"]["runs"] == 6 and doc["meta"]["vectorised"] is False        # mixed controllers: processes
    assert doc["meta"]["plots"] == []           # no key has a number in two rows: nothing to plot against


def _cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "rtexo", "sweep", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_cli_sweep_writes_the_table(tmp_path):
    res = _cli("--grid", "controllers.jsic.K_D[1]=[2, 4]", "--duration", "0.3", "--workers", "2",
               "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "sweep: 2/2 runs" in res.stderr
    with (tmp_path / "sweep.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["controllers.jsic.K_D[1]"] for r in rows] == ["2", "4"] and rows[0]["rms"] != rows[1]["rms"]
    assert (tmp_path / "sweep_controllers_jsic_K_D_1.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("args, words", [
    (("--grid", "seed=5..1"), "empty"),
    (("--grid", "controllers.jsic.K_P=[[1, 2, 3]]"), "run 0"),                  # 3 items for 2 joints
    (("--grid", "controllers.jsic.KP=[1]"), "run 0"),                           # unknown key
    (("--grid", "controller=[nope]"), "controller 'nope'"),
    (("--grid", "seed=1", "--cluster", "tcp://127.0.0.1:1"), "dask"),
])
def test_cli_bad_input_is_one_line_and_exit_2(args, words, tmp_path, capsys):
    from rtexo.cli import main
    try:
        import dask.distributed  # noqa: F401
        if "--cluster" in args:
            pytest.skip("dask is installed: --cluster connects instead")
    except ImportError:
        pass
    assert main(["sweep", *args, "--out", str(tmp_path), "--quiet"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("rtexo: error: "), lines
    assert not (tmp_path / "sweep.csv").exists()


@pytest.mark.slow
def test_dask_cluster_of_two_local_workers_gives_the_same_rows(small):
    distributed = pytest.importorskip("dask.distributed")
    raw, runs, result, _ = small
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0", protocol="tcp") as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        for w in cluster.workers.values():
            assert w.address.startswith("tcp://127.0.0.1:")
        on_dask = sweep.sweep(raw, PAPER, runs, "jsic", 0.8, cluster=cluster.scheduler_address, digests=True)
        lanes = sweep.sweep(raw, PAPER, LANES, "jsic", 0.8, cluster=cluster.scheduler_address, digests=True)
    assert lanes["meta"]["vectorised"] and lanes["meta"]["executor"].startswith("vectorised lanes, 2 groups on dask")
    local = sweep.sweep(raw, PAPER, LANES, "jsic", 0.8, workers=1, vectorise=False, digests=True)
    assert [r["state_sha256"] for r in lanes["rows"]] == [r["state_sha256"] for r in local["rows"]]
    assert on_dask["meta"]["executor"].startswith("dask tcp://127.0.0.1:")
    for a, b in zip(result["rows"], on_dask["rows"]):
        assert a["state_sha256"] == b["state_sha256"] and a["truth_sha256"] == b["truth_sha256"]


def test_a_bad_fault_spec_is_refused_before_any_run():
    with pytest.raises(sweep.SweepError, match="run 1 .*drive"):
        sweep.sweep(read_yaml(PAPER), PAPER, [{}, {"drive_fault": "emcy:drive9@1"}], duration=0.1)


# ------------------------------------------------------------------------------------------------
# vectorised lanes: numpy over runs, each lane the single run bit for bit

LANES = [{}, {"controllers.jsic.K_P": [200.0, 300.0]}, {"controllers.jsic.K_D[1]": 0.5},
         {"controllers.jsic.M_P": [30.0, 1.5], "controllers.jsic.L_P": [27.0, 1.2]},
         {"controllers.jsic.K_P[0]": 900.0, "controllers.jsic.M_D": [20.0, 1.0]}]


def test_vectorised_lanes_are_the_single_runs_bit_for_bit():
    from rtexo.simulate import simulate
    raw = read_yaml(PAPER)
    assert sweep.vector_lanes(raw, LANES, "jsic")
    engine = sweep.JsicLanes(raw, PAPER, LANES, 1.5)
    assert engine.run() == list(range(len(LANES))) and engine.verified and engine.fallback == []
    for n, run in enumerate(LANES):
        state, truth = engine.arrays(n)
        single = simulate(sweep.run_config(raw, PAPER, run), "jsic", duration=1.5, log=lambda *a: None)
        assert state.tobytes() == single.state.tobytes(), run          # every bit, -0.0 included
        assert truth.tobytes() == single.truth.tobytes(), run
    # the lanes differ where their gains act: the gain-dependent columns are not the pilot's
    assert not np.array_equal(engine.arrays(1)[0], engine.arrays(0)[0])


def test_a_sweep_of_gains_runs_as_lanes_and_its_rows_are_the_single_runs():
    from rtexo import report
    from rtexo.simulate import simulate
    raw = read_yaml(PAPER)
    result = sweep.sweep(raw, PAPER, LANES, "jsic", 1.0, workers=2, digests=True)
    meta = result["meta"]
    assert meta["vectorised"] and meta["vectorised_lanes"] == 5 and meta["executor"].startswith("vectorised lanes, 2")
    for run, row in zip(LANES, result["rows"]):
        cfg = sweep.run_config(raw, PAPER, run)
        single = simulate(cfg, "jsic", duration=1.0, log=lambda *a: None)
        assert row["lane"] == "vectorised" and row["state_sha256"] == _digest(single.state)
        assert row["truth_sha256"] == _digest(single.truth)
        assert row["rms"] == report.metrics(single, cfg)["rms"]


def test_a_lane_that_would_fault_runs_on_the_cycle_code():
    """Joint 2's velocity limit at 3.5 rad/s: the paper's gains stay below it, M_D2 = 0.3 Nm does
    not (the supervisor faults): that lane leaves the vectorised path and runs the cycle code."""
    raw = read_yaml(PAPER)
    raw["joints"][1]["velocity_limit"] = 3.5
    runs = [{}, {"controllers.jsic.M_D": [40.0, 0.3]}]
    engine = sweep.JsicLanes(raw, PAPER, runs, 2.0)
    assert engine.run() == [0] and engine.fallback == [1] and engine.verified
    rows = sweep.run_lanes(raw, PAPER, runs, "jsic", 2.0)
    assert [r["lane"] for r in rows] == ["vectorised", "cycle code"]
    assert rows[0]["final_state"] == "STOPPED" and rows[1]["final_state"] == "FAULT"
    assert "velocity" in rows[1]["fault"]


def test_only_gain_sweeps_of_jsic_on_the_paper_arm_are_lanes():
    raw = read_yaml(PAPER)
    assert sweep.vector_lanes(raw, [{}, {"controllers.jsic.K_P[1]": 60.0}], "jsic")
    assert not sweep.vector_lanes(raw, [{}, {"controllers.jsic.K_P[1]": 60.0}], "tsic")
    assert not sweep.vector_lanes(raw, [{}, {"plant.wearer.synthetic.seed": 3}], "jsic")
    assert not sweep.vector_lanes(raw, [{}, {"controller": "jstc"}], "jsic")
    assert not sweep.vector_lanes(raw, [{"duration": 1.0}, {"duration": 2.0}], "jsic")


def test_lanes_in_several_numpy_passes_give_the_rows_of_one(monkeypatch):
    """run_lanes splits a group into passes by the bytes of samples they hold (sweep.LANE_BYTES):
    passes of 2 lanes (2, 2, 1) give the rows of one pass of 5, digests included."""
    raw = read_yaml(PAPER)
    one = sweep.run_lanes(raw, PAPER, LANES, "jsic", 1.0, digests=True)
    per_lane = (len(sweep.JsicLanes.STATE_COLS) + len(sweep.JsicLanes.TRUTH_COLS)) * 1201 * 8
    monkeypatch.setattr(sweep, "LANE_BYTES", 2 * per_lane + 1)
    several = sweep.run_lanes(raw, PAPER, LANES, "jsic", 1.0, digests=True)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert [r["lane"] for r in several] == ["vectorised"] * len(LANES)
    assert strip(several) == strip(one)
