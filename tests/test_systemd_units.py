"""config/systemd: the units pass `systemd-analyze verify` without a single complaint (it
reports ignored keys and bad values on stderr and still exits 0, so silence is the check), ask
for what the services need (notify + watchdog, realtime capabilities, no root, a sandbox that
leaves the recordings writable, no restart of the controller after a fault), and the sysusers.d
file creates the account they run as. Over real processes: the plant's notifications, and the
recording per start that the units' --record pattern gives (on the network epoch, the plant's
truth on the same stamps)."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNITS = ROOT / "config" / "systemd"
NAMES = ("rtexo-controller.service", "rtexo-plant.service")
INSTALLED_BIN = "/opt/rtexo/.venv/bin/"      # where the units expect the venv (README.md)
VENV_BIN = Path(sys.executable).parent

ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed (apt-get install systemd)")


def settings(text: str) -> dict[str, list[str]]:
    """Every `Key=value` of a unit file (a key may repeat), section names dropped."""
    found: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")) and "=" in line:
            key, value = line.split("=", 1)
            found.setdefault(key.strip(), []).append(value.strip())
    return found


def one(unit: dict, key: str) -> str:
    assert key in unit, f"{key}= is missing"
    return unit[key][-1]


def installable_copies(tmp_path: Path, edit=lambda text: text) -> list[Path]:
    """The units with ExecStart pointing at this checkout's venv instead of /opt/rtexo: verify
    checks that the command exists, and the tests must not need an installation."""
    copies = []
    for name in NAMES:
        text = (UNITS / name).read_text()
        assert INSTALLED_BIN in text, f"{name}: ExecStart does not use {INSTALLED_BIN}"
        copy = tmp_path / name
        copy.write_text(edit(text.replace(INSTALLED_BIN, f"{VENV_BIN}/")))
        copies.append(copy)
    return copies


def verify(paths: list[Path]) -> subprocess.CompletedProcess:
    return subprocess.run([ANALYZE, "verify", "--man=no", *map(str, paths)], capture_output=True, text=True,
                          timeout=60)


@needs_analyze
def test_units_verify_without_a_complaint(tmp_path):
    for program in ("rtexo", "sim-plant"):
        if not (VENV_BIN / program).exists():
            pytest.skip(f"{VENV_BIN / program} is not installed (pip install -e . in the venv)")
    done = verify(installable_copies(tmp_path))
    assert done.returncode == 0, done.stderr
    ours = [line for line in (done.stdout + done.stderr).splitlines() if str(tmp_path) in line or "rtexo" in line]
    assert ours == [], "\n".join(ours)


@needs_analyze
def test_verify_does_catch_a_mistake(tmp_path):
    # the check above is worth something only if a typo shows: a misspelt key and a bad value
    done = verify(installable_copies(tmp_path, lambda t: t.replace("WatchdogSec=1s", "WatchdogSec=soon")
                                     .replace("NoNewPrivileges=", "NoNewPrivilege=")))
    assert "Failed to parse sec value, ignoring: soon" in done.stderr
    assert "Unknown key 'NoNewPrivilege'" in done.stderr
    missing = tmp_path / "missing"
    missing.mkdir()
    (missing / NAMES[0]).write_text((UNITS / NAMES[0]).read_text())     # /opt/rtexo is not installed here
    done = verify([missing / NAMES[0]])
    assert done.returncode != 0 and "/opt/rtexo/.venv/bin/rtexo" in done.stderr


@pytest.mark.parametrize("name", NAMES)
def test_units_notify_and_run_unprivileged_with_realtime_capabilities(name):
    unit = settings((UNITS / name).read_text())
    assert one(unit, "Type") == "notify" and one(unit, "NotifyAccess") == "main"
    assert one(unit, "WatchdogSec") == "1s"
    assert one(unit, "User") == one(unit, "Group") == "rtexo"
    assert set(one(unit, "AmbientCapabilities").split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert set(one(unit, "CapabilityBoundingSet").split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert one(unit, "LimitMEMLOCK") == "infinity" and int(one(unit, "LimitRTPRIO")) >= 80
    assert one(unit, "RestrictRealtime") == "no"          # yes would forbid SCHED_FIFO
    assert "CPUSchedulingPolicy" not in unit              # the loop sets FIFO for itself only
    for key, value in (("ProtectSystem", "strict"), ("ProtectHome", "yes"), ("PrivateTmp", "yes"),
                       ("NoNewPrivileges", "yes"), ("PrivateDevices", "yes")):
        assert one(unit, key) == value, key
    assert set(one(unit, "RestrictAddressFamilies").split()) == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_CAN",
                                                                 "AF_NETLINK"}
    assert one(unit, "ReadWritePaths") == "/var/lib/rtexo" and "rtexo/recordings" in one(unit, "StateDirectory")
    exec_start = one(unit, "ExecStart")
    # a recording per start: %% is systemd's escape for the strftime fields rtexo expands
    assert "/var/lib/rtexo/recordings/" in exec_start and "%%Y%%m%%d-%%H%%M%%S.mcap" in exec_start
    assert "%Y" not in exec_start.replace("%%", "")


def test_the_controller_is_not_restarted_after_a_fault_and_the_plant_is():
    controller = settings((UNITS / "rtexo-controller.service").read_text())
    plant = settings((UNITS / "rtexo-plant.service").read_text())
    assert one(controller, "Restart") == "no"
    assert one(plant, "Restart") == "on-failure"
    assert "rtexo-plant.service" in one(controller, "After")
    assert one(controller, "ExecStart").startswith(INSTALLED_BIN + "rtexo run ")
    assert one(plant, "ExecStart").startswith(INSTALLED_BIN + "sim-plant run ")


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="systemd-sysusers is not installed")
def test_sysusers_creates_the_service_account(tmp_path):
    (tmp_path / "etc").mkdir()
    done = subprocess.run(["systemd-sysusers", f"--root={tmp_path}", str(UNITS / "rtexo-sysusers.conf")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    (entry,) = [line.split(":") for line in (tmp_path / "etc" / "passwd").read_text().splitlines()
                if line.startswith("rtexo:")]
    assert entry[0] == "rtexo" and int(entry[2]) != 0 and entry[5] == "/var/lib/rtexo"
    assert entry[6].endswith("nologin")
    assert any(line.startswith("rtexo:") for line in (tmp_path / "etc" / "group").read_text().splitlines())


@pytest.mark.realtime
def test_the_plant_notifies_ready_and_pings_from_its_loop(tmp_path):
    """rtexo-plant.service is Type=notify with a watchdog too: sim-plant sends READY=1 once its
    bus is open, WATCHDOG=1 from its loop while it waits for SYNC (it runs the drives' clocks
    even then), STATUS= once a second, STOPPING=1 on SIGTERM."""
    import os
    import re
    import signal
    import time

    from test_operations import Service, channel
    from test_sdnotify import Listener, wait_for
    listener = Listener(str(tmp_path / "notify.sock"))
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify.sock"), WATCHDOG_USEC="400000")
    env.pop("WATCHDOG_PID", None)
    plant = Service("-m", "sim_plant", "run", "--bus", channel(), "--no-telemetry", env=env)
    try:
        assert wait_for(lambda: any(m.startswith("READY=1") for _, m in listener.messages), 30.0), plant.lines
        ready_at = next(t for t, m in listener.messages if m.startswith("READY=1"))
        plant.wait_line("ready on")
        time.sleep(1.2)
        pings = listener.pings(ready_at, ready_at + 1.2)
        assert 3 <= len(pings) <= 8, pings                  # every 0.2 s at most
        statuses = [m for _, m in listener.messages if m.startswith("STATUS=")]
        assert statuses and re.match(r"STATUS=waiting for SYNC; drives SWITCH_ON_DISABLED", statuses[0]), statuses
        assert plant.stop(signal.SIGTERM) == 0, plant.lines
        assert wait_for(lambda: listener.messages[-1][1].startswith("STOPPING=1"), 5.0), listener.messages[-3:]
    finally:
        plant.kill()
        listener.close()


@pytest.mark.realtime
def test_a_recording_per_start_on_the_network_epoch(tmp_path):
    import json
    import re
    import time

    from test_operations import ROBOT, channel, controller, log_times, plant, tolerant_config
    """Two starts with the same --record pattern (the units' own, strftime fields) write two files; each has log_time on the wall
    clock at its run: state sample k at epoch + (k + run_k0) dt, the truth of that cycle at the
    same stamp, the events at their cycle."""
    pattern = str(tmp_path / "run-%Y%m%d-%H%M%S.mcap")
    bus, config = channel(), tolerant_config(tmp_path)
    sim = plant(bus, "--config", config, "--no-telemetry", "--truth", str(tmp_path / "truth-%H%M%S.mcap"))
    stats = tmp_path / "loop.json"
    try:
        before = time.time_ns()
        first = controller(bus, "--config", config, "--no-telemetry", "--duration", "0.5", "--record", pattern,
                           "--stats", str(stats))
        assert first.wait() == 0, "\n".join(first.lines)
        second = controller(bus, "--config", config, "--no-telemetry", "--duration", "0.3", "--record", pattern)
        assert second.wait() == 0, "\n".join(second.lines)
        after = time.time_ns()
    finally:
        assert sim.stop() == 0, "\n".join(sim.lines)
    runs = sorted(tmp_path.glob("run-*.mcap"))
    assert len(runs) == 2, runs                          # the second start did not overwrite the first
    assert all(re.fullmatch(r"run-\d{8}-\d{6}(-\d+)?\.mcap", run.name) for run in runs), runs
    assert runs[0].name in first.wait_line("recorded ") and runs[1].name in second.wait_line("recorded ")
    loop = json.loads(stats.read_text())
    epoch, run_k0 = loop["epoch_ns"], loop["run_k0"]
    assert before < epoch < after and loop["record"] == str(runs[0])

    from rtexo.recording import read_meta, read_run
    assert read_meta(runs[0])["epoch_ns"] == epoch
    times = log_times(runs[0])
    state = read_run(runs[0])
    ks = state.column("k").astype(int)
    assert times[f"rtexo/{ROBOT}/state"] == [epoch + round((k + run_k0) * 1e6) for k in ks]
    assert all(before < t < after for topic in times.values() for t in topic)
    events = times[f"rtexo/{ROBOT}/log"]
    # INIT -> CONNECTING in the first cycle the loop ran: cycle 0, unless the boot took longer than
    # its budget (timing.boot_budget_s; a host stall during the boot), then the cycle the clock had
    # reached (rtexo/runtime.py boot)
    import numpy as np
    first_k = int(np.load(str(stats) + ".sync.npy")[0, 0])
    assert events == sorted(events) and events[0] == epoch + first_k * 10**6, \
        f"first event at {events[0] - epoch} ns after the epoch, the first cycle ({first_k}) at {first_k * 10**6} ns"

    # the plant's truth: the epoch the master wrote to its devices (0x2F00, in us), so the truth of
    # cycle k carries the state's stamp of cycle k to the microsecond
    (truth_file,) = tmp_path.glob("truth-*.mcap")
    truth_epoch = read_meta(truth_file)["epoch_ns"]
    assert abs(truth_epoch - epoch) < 1000
    truth = read_run(truth_file).truth
    truth_stamp = dict(zip(truth[:, 1].astype(int).tolist(), log_times(truth_file)[f"rtexo/{ROBOT}/plant/truth"]))
    k = int(ks[100]) + run_k0
    assert abs(truth_stamp[k] - times[f"rtexo/{ROBOT}/state"][100]) < 1000
