"""Deployment (SPEC section 1): a plain, non-editable install works from any folder (configs, EDS,
DBC and zenoh configs are package data), `tools/` is not a top-level package `tools`, and the
controller service imports neither the simulator nor plotting."""
from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def test_the_package_list_is_every_package_of_the_tree():
    """pyproject lists packages by hand (config/ and tools/ install under other names): a new
    sub-package missing from it would be absent from a non-editable install."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.relative_to(ROOT).parent.parts) for top in ("rtexo", "sim_plant")
             for p in (ROOT / top).rglob("__init__.py")}
    assert found | {"rtexo_config", "rtexo_tools"} == listed


def test_rtexo_run_imports_neither_the_simulator_nor_plotting():
    code = ("import sys, rtexo.cli, rtexo.service, rtexo.runtime, rtexo.cycle, rtexo.telemetry, rtexo.recording;"
            "from rtexo.config import load_config; from rtexo.cycle import Cycle; Cycle(load_config(), 'jsic');"
            "import rtexo.cli as c; c.build_parser();"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('sim_plant', 'matplotlib', 'pinocchio'));"
            "print(','.join(bad))")
    res = subprocess.run([PY, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"rtexo run's import graph loads {res.stdout.strip()}"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The checkout installed the way pip installs a wheel (non-editable), into a folder of its
    own; run from an unrelated folder with that folder first on the path."""
    target = tmp_path_factory.mktemp("site")
    # RTEXO_PURE_PYTHON: the packaging is under test here, not the compiled hot path (setup.py;
    # tests/test_compiled.py), whose build would add half a minute to this fixture
    res = subprocess.run([PY, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                          "--target", str(target), str(ROOT)], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "RTEXO_PURE_PYTHON": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    return target


def _run(installed, tmp_path, *argv):
    env = dict(os.environ, PYTHONPATH=str(installed))
    return subprocess.run([PY, *argv], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)


def test_an_installed_copy_runs_from_any_folder_with_its_package_data(installed, tmp_path):
    res = _run(installed, tmp_path, "-c", "import rtexo, rtexo_config, rtexo.resources as r; "
               "print(rtexo.__file__); print(r.config_path('paper.yaml'))")
    assert res.returncode == 0, res.stderr
    module, data = res.stdout.split()
    assert module.startswith(str(installed)) and data.startswith(str(installed)) and Path(data).is_file()
    check = _run(installed, tmp_path, "-m", "rtexo", "check")
    assert check.returncode == 0, check.stderr
    assert "valid" in check.stdout
    load = _run(installed, tmp_path, "-m", "rtexo", "bus-load")
    assert load.returncode == 0, load.stderr
    sim = _run(installed, tmp_path, "-m", "rtexo", "simulate", "--duration", "1", "--out", "out", "--no-figures",
               "--quiet")
    assert sim.returncode == 0, sim.stderr
    assert (tmp_path / "out" / "run.mcap").stat().st_size > 10_000
    # the processes the rehearsal starts find their package data too
    reh = _run(installed, tmp_path, "-m", "rtexo", "rehearse", "--mode", "lockstep", "--duration", "1",
               "--out", "reh", "--no-figures", "--quiet")
    assert reh.returncode == 0, reh.stderr
    assert (tmp_path / "reh" / "run.mcap").stat().st_size > 10_000 and (tmp_path / "reh" / "report.md").is_file()


def test_tools_is_not_a_top_level_package_of_the_install(installed, tmp_path):
    assert not (installed / "tools").exists() and (installed / "rtexo_tools" / "telemetry.py").is_file()
    res = _run(installed, tmp_path, "-c", "import tools")
    assert res.returncode != 0 and "No module named 'tools'" in res.stderr


def test_every_command_has_a_version(installed, tmp_path):
    from rtexo import __version__
    for module in ("rtexo", "sim_plant", "rtexo_tools.telemetry"):
        res = _run(installed, tmp_path, "-m", module, "--version")
        assert res.returncode == 0 and __version__ in res.stdout, (module, res.stdout, res.stderr)
