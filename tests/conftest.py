"""Shared fixtures: everything builds from config/paper.yaml, the configuration of the paper."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import settings

import stalls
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
    return cfg.robot.model.theta


@pytest.fixture(scope="session")
def model(cfg):
    """The paper's closed-form arm behind the model interface."""
    from rtexo.dynamics import Paper2Dof
    return Paper2Dof(cfg.robot.model.theta)


@pytest.fixture(scope="session")
def pc(cfg):
    """The paper's configuration as the plant simulator sees it (its own section validated)."""
    from sim_plant.config import plant_config
    return plant_config(cfg)


# ----------------------------------------------------------------------------------------------
# host stalls: this VM's host takes 3-200 ms from it now and then (ANCHORS.md). A test marked
# `realtime` (real processes on a 1 kHz schedule) whose call fails while its own processes
# recorded a stall of more than stalls.STALL_MS (their loops' stall log, or what the test noted of
# them: tests/stalls.py) is run again, with fresh fixtures, at most MAX_RERUNS times, each time on
# such a proof; a failure with no stall of its own processes stands. Reruns and the witness's
# view of the host are reported (a "host stalls" section in the summary).

_RERUNS: list[str] = []
# a stall proven in the test's own processes each time; the host has stalled the same 11 s case
# twice in a row (~100 ms each, its controller's own record), so one rerun was not enough
MAX_RERUNS = 2

# `make test` (the gate) runs two pytest workers (pytest-xdist, --dist loadgroup). Every test that
# runs processes on the 1 kHz schedule (the `realtime` marker, and the files below) is in one
# group, run one after another in one worker: two realtime runs at once on two cores would take
# each other's CPU. The other worker runs the in-process tests (simulate, math, configs,
# lockstep) at normal priority while the services' loops run SCHED_FIFO: for them it is a
# CPU-bound neighbour, at nice 10 (pytest_runtest_setup below). (`make test-serial` runs
# everything in one process.)
NORMAL_PRIORITY_FILES = {"test_telemetry_tools.py"}   # in the other worker, at the normal priority
REALTIME_FILES = {"test_interop.py"}      # its drives are a sim-plant in realtime mode (a module fixture)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("off_schedule") is not None:
            continue                           # lockstep or in-process, in a file of realtime tests
        if item.get_closest_marker("realtime") is not None or item.path.name in REALTIME_FILES:
            item.add_marker(pytest.mark.xdist_group("realtime"))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    # make test (two workers): the realtime group is the long pole (its runs take wall-clock time; their
    # processes' start-up, reading and writing need the CPU when they need it). The worker running
    # an in-process test lowers its priority (nice 10, inherited by what the test starts); the one
    # running a realtime test takes the normal priority back. Lowering it back needs CAP_SYS_NICE
    # (root here and in CI); without it the worker stays where it is.
    if not hasattr(item.config, "workerinput"):
        return
    import os
    # test_telemetry_tools' robots publish at 1 kHz through DROP and the tests count every sample:
    # their zenoh threads keep the normal priority too
    normal = item.get_closest_marker("xdist_group") is not None or item.path.name in NORMAL_PRIORITY_FILES
    target = 0 if normal else 10
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) != target:
            os.setpriority(os.PRIO_PROCESS, 0, target)
    except OSError:
        pass


def pytest_configure(config):
    config.addinivalue_line("markers", "realtime: real processes on a 1 kHz schedule; run again "
                                       "after a failure that overlapped a host stall")
    config.addinivalue_line("markers", "off_schedule: no process on the 1 kHz schedule (lockstep, in-process) in "
                                       "a file of realtime tests: not in the realtime group of make test's two workers")
    import os
    import subprocess
    import sys
    import tempfile
    from rtexo.stall_log import ENV
    fd, log = tempfile.mkstemp(prefix="rtexo-process-stalls-", suffix=".txt")
    os.close(fd)
    stalls._session["stall_log"] = log
    os.environ[ENV] = log                     # every process the tests start records its stalls
    if hasattr(config, "workerinput"):        # an xdist worker: its own log (only its tests' processes)
        return
    fd, path = tempfile.mkstemp(prefix="rtexo-stalls-", suffix=".txt")
    os.close(fd)
    stalls._witness["path"] = path
    stalls._witness["proc"] = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("stall_witness.py")), path],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def pytest_unconfigure(config):
    if hasattr(config, "workerinput"):
        Path(stalls._session["stall_log"]).unlink(missing_ok=True)
        return
    proc = stalls._witness.get("proc")
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait(timeout=5)
    for path in (stalls._witness.get("path"), stalls._session.get("stall_log")):
        if path:
            Path(path).unlink(missing_ok=True)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    if item.get_closest_marker("realtime") is None:
        return None
    import time
    from _pytest.runner import runtestprotocol
    item.ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
    stalls.reset()
    t0 = time.monotonic()
    reports = runtestprotocol(item, nextitem=nextitem, log=False)
    reruns = []
    for attempt in range(1, MAX_RERUNS + 1):
        failed = any(r.failed for r in reports if r.when == "call")
        stall = stalls.longest(t0, time.monotonic()) if failed else 0.0
        if not (failed and stall > stalls.STALL_MS):
            break
        reruns.append(f"{item.nodeid}: failed while its processes recorded a stall of {stall:.0f} ms, "
                      f"run again ({attempt} of at most {MAX_RERUNS})")
        item._initrequest()                    # fresh fixtures for the next run
        stalls.reset()
        t0 = time.monotonic()
        reports = runtestprotocol(item, nextitem=nextitem, log=False)
    for report in reports:
        if report.when == "call":
            report.user_properties.extend(("host_stall_rerun", line) for line in reruns)
    for report in reports:
        item.ihook.pytest_runtest_logreport(report=report)
    item.ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
    return True


def pytest_runtest_logreport(report):
    # in the process that prints the summary (the xdist controller, or the only process)
    _RERUNS.extend(value for name, value in report.user_properties if name == "host_stall_rerun")


def pytest_terminal_summary(terminalreporter):
    seen = [ms for _, ms in stalls.witness_log() if ms > stalls.STALL_MS]
    own = [ms for _, ms in stalls.process_log() if ms > stalls.STALL_MS]
    if own:
        _RERUNS.insert(0, f"the services' loops recorded {len(own)} stall{'s' if len(own) > 1 else ''} "
                          f"over {stalls.STALL_MS:g} ms (longest {max(own):.0f} ms)")
    if _RERUNS or seen:
        terminalreporter.section("host stalls")
        if seen:
            terminalreporter.write_line(f"the witness saw {len(seen)} stall{'s' if len(seen) > 1 else ''} "
                                        f"over {stalls.STALL_MS:g} ms (longest {max(seen):.0f} ms)")
        for line in _RERUNS:
            terminalreporter.write_line(line)
