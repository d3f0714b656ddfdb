"""Shared fixtures: everything builds from config/paper.yaml, the configuration of the paper."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import settings

from rtexo.config import load_config

REPO = Path(__file__).resolve().parents[1]
PAPER_YAML = REPO / "config" / "paper.yaml"

# The numeric properties run pure-Python loops whose first call may be slow (imports, scipy
# designs); a per-example deadline would only make them flaky.
# `pytest --hypothesis-profile=stress` searches ten times harder.
settings.register_profile("rtexo", deadline=None)
settings.register_profile("stress", deadline=None, max_examples=1000)
settings.load_profile("rtexo")


@pytest.fixture(scope="session")
def paper_yaml_path() -> Path:
    return PAPER_YAML


@pytest.fixture(scope="session")
def paper_yaml() -> dict:
    """The raw YAML of the paper's config, for tests that mutate it (copy before changing)."""
    return yaml.safe_load(PAPER_YAML.read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def cfg():
    """The validated paper configuration (frozen, so sharing it across tests is safe)."""
    return load_config(PAPER_YAML)


@pytest.fixture(scope="session")
def theta(cfg):
    """The arm's dynamic parameters (46)."""
    return cfg.robot.theta


# ----------------------------------------------------------------------------------------------
# host stalls: this VM's host takes 3-200 ms from it now and then (ANCHORS.md). A test marked
# `realtime` (real processes on a 1 kHz schedule) whose call fails while the witness saw a stall
# of more than STALL_MS is run once more, with fresh fixtures; a failure with no stall, or a
# second failure, stands. The rerun is reported (a "host stall" line in the summary).

STALL_MS = 10.0
_WITNESS: dict = {}


def pytest_configure(config):
    config.addinivalue_line("markers", "realtime: real processes on a 1 kHz schedule; run once more "
                                       "after a failure that overlapped a host stall")
    import subprocess
    import sys
    import tempfile
    if hasattr(config, "workerinput"):
        return
    fd, path = tempfile.mkstemp(prefix="rtexo-stalls-", suffix=".txt")
    import os
    os.close(fd)
    _WITNESS["path"] = path
    _WITNESS["proc"] = subprocess.Popen([sys.executable, str(Path(__file__).with_name("stall_witness.py")), path],
                                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL)
    _WITNESS["reruns"] = []


def pytest_unconfigure(config):
    proc = _WITNESS.get("proc")
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait(timeout=5)
    if _WITNESS.get("path"):
        Path(_WITNESS["path"]).unlink(missing_ok=True)


def _stalls_between(t0: float, t1: float) -> float:
    """The longest stall (ms) the witness saw end in [t0, t1 + 0.1] (or overlap it)."""
    path = _WITNESS.get("path")
    if not path:
        return 0.0
    longest = 0.0
    try:
        with open(path) as fh:
            for line in fh:
                if line.startswith("#"):
                    continue
                end, ms = (float(x) for x in line.split())
                if end >= t0 and end - ms / 1e3 <= t1 + 0.1:
                    longest = max(longest, ms)
    except (OSError, ValueError):
        return 0.0
    return longest


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    if item.get_closest_marker("realtime") is None or "proc" not in _WITNESS:
        return None
    import time
    from _pytest.runner import runtestprotocol
    item.ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
    t0 = time.monotonic()
    reports = runtestprotocol(item, nextitem=nextitem, log=False)
    t1 = time.monotonic()
    failed = any(r.failed for r in reports if r.when == "call")
    stall = _stalls_between(t0, t1) if failed else 0.0
    if failed and stall > STALL_MS:
        _WITNESS["reruns"].append(f"{item.nodeid}: failed during a host stall of {stall:.0f} ms, run once more")
        item._initrequest()                    # fresh fixtures for the second run
        reports = runtestprotocol(item, nextitem=nextitem, log=False)
    for report in reports:
        item.ihook.pytest_runtest_logreport(report=report)
    item.ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
    return True


def pytest_terminal_summary(terminalreporter):
    stalls = _stalls_over(STALL_MS)
    if _WITNESS.get("reruns") or stalls:
        terminalreporter.section("host stalls")
        if stalls:
            terminalreporter.write_line(f"the witness saw {len(stalls)} stall{'s' if len(stalls) > 1 else ''} "
                                        f"over {STALL_MS:g} ms (longest {max(stalls):.0f} ms)")
        for line in _WITNESS.get("reruns", []):
            terminalreporter.write_line(line)


def _stalls_over(ms: float) -> list[float]:
    path = _WITNESS.get("path")
    try:
        with open(path) as fh:
            return [float(line.split()[1]) for line in fh if not line.startswith("#") and float(line.split()[1]) > ms]
    except (OSError, ValueError, TypeError, IndexError):
        return []
