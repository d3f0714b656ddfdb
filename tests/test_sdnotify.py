"""rtexo.sdnotify against a real unix datagram socket standing in for systemd's NOTIFY_SOCKET:
the notifications' wire format, the abstract namespace, the watchdog's rate and its PID check;
then a real `rtexo run` (against `sim-plant run` over udp_loopback): READY=1 once RUNNING,
WATCHDOG=1 at the rate $WATCHDOG_USEC asks for, none while the process is frozen (SIGSTOP for
longer than WatchdogSec: systemd would kill it) and again after SIGCONT, STOPPING=1 on SIGTERM;
and the chain a hung loop starts: the drives' timeouts stop the arm (quick stop), and the
controller that comes back faults."""
from __future__ import annotations

import os
import re
import signal
import socket
import threading
import time
import uuid
from pathlib import Path

import pytest

import stalls
from rtexo.sdnotify import Notifier, Watchdog

pytestmark = pytest.mark.realtime     # conftest: run once more after a failure during a host stall

ROOT = Path(__file__).resolve().parents[1]


class Listener:
    """A bound AF_UNIX datagram socket collecting (monotonic arrival, message) in a thread."""

    def __init__(self, address: str):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(b"\0" + address[1:].encode() if address.startswith("@") else address)
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, str]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def pings(self, start: float = 0.0, end: float = float("inf")) -> list[float]:
        return [t for t, m in list(self.messages) if m == "WATCHDOG=1" and start <= t <= end]

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2)
        self.sock.close()


@pytest.fixture
def listener(tmp_path):
    sock = Listener(str(tmp_path / "notify.sock"))
    yield sock
    sock.close()


def wait_for(predicate, timeout: float) -> bool:
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_notifications_are_datagrams_of_assignments(listener):
    notifier = Notifier(listener.sock.getsockname())
    assert notifier.enabled
    assert notifier.ready("boot done") and notifier.status("RUNNING t=3.00 s\nsecond line")
    assert notifier.stopping()
    assert wait_for(lambda: len(listener.messages) == 3, 2.0)
    assert [m for _, m in listener.messages] == ["READY=1\nSTATUS=boot done",
                                                "STATUS=RUNNING t=3.00 s second line", "STOPPING=1"]
    notifier.close()


def test_the_abstract_namespace_is_addressed_with_an_at_sign():
    name = f"@rtexo-test-{uuid.uuid4().hex}"
    sock = Listener(name)
    try:
        notifier = Notifier.from_environment({"NOTIFY_SOCKET": name})
        assert notifier.ready()
        assert wait_for(lambda: [m for _, m in sock.messages] == ["READY=1"], 2.0)
    finally:
        sock.close()


def test_without_notify_socket_everything_is_a_no_op():
    notifier = Notifier.from_environment({})
    assert not notifier.enabled
    assert notifier.ready() is False and notifier.status("x") is False
    watchdog = notifier.watchdog({"WATCHDOG_USEC": "2000000"})
    assert not watchdog.enabled
    watchdog.tick(1e9)
    assert watchdog.pings == 0


def test_a_vanished_manager_is_counted_not_raised(tmp_path):
    notifier = Notifier(str(tmp_path / "nobody-listens.sock"))
    assert notifier.ready() is False and notifier.errors == 1


def test_watchdog_interval_is_half_the_timeout_and_checks_the_pid(listener):
    notifier = Notifier(listener.sock.getsockname())
    mine = notifier.watchdog({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": str(os.getpid())})
    assert mine.interval == 1.5
    assert Watchdog.from_environment(notifier, {"WATCHDOG_USEC": "400000"}).interval == 0.2
    for other in ({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "1"}, {"WATCHDOG_USEC": "0"},
                  {"WATCHDOG_USEC": "soon"}, {}):
        assert not notifier.watchdog(other).enabled, other
    # once per interval of the caller's clock, however often it ticks
    for i in range(10_001):                         # 10 s of 1 kHz cycles
        mine.tick(100.0 + i * 1e-3)
    assert mine.pings == 7                          # at 100.0, 101.5, ..., 109.0
    assert wait_for(lambda: len(listener.pings()) == 7, 2.0)
    notifier.close()


def _notify_env(listener, watchdog_usec: int) -> dict:
    env = dict(os.environ, NOTIFY_SOCKET=listener.sock.getsockname(), WATCHDOG_USEC=str(watchdog_usec))
    env.pop("WATCHDOG_PID", None)              # systemd sets it to the main pid: unset, any pid may ping
    return env


def _messages(listener, prefix: str) -> list[tuple[float, str]]:
    return [(t, m) for t, m in list(listener.messages) if m.startswith(prefix)]


def test_a_real_controller_notifies_ready_pings_while_it_cycles_and_not_while_frozen(listener, tmp_path):
    from test_operations import channel, controller, plant, tolerant_config
    # limits far beyond the freeze: the loop picks up where it stopped, and the pings with it
    bus, config = channel(), tolerant_config(tmp_path, limit_s=5.0)
    sim = plant(bus, "--config", config, "--no-telemetry")
    ctrl = controller(bus, "--config", config, "--no-telemetry", env=_notify_env(listener, 400_000))
    try:
        assert wait_for(lambda: _messages(listener, "READY=1"), 30.0), "\n".join(ctrl.lines)
        (ready_at, ready), = _messages(listener, "READY=1")
        running = ctrl.wait_line("-> RUNNING", timeout=5.0)
        k = re.search(r"READY=1\nSTATUS=RUNNING at cycle (\d+)$", ready).group(1)
        assert f"[k={k} state=RUNNING]" in running                    # READY=1 at the cycle RUNNING began
        time.sleep(1.5)
        running_pings = listener.pings(ready_at, ready_at + 1.5)
        # WatchdogSec 0.4 s: a ping every 0.2 s at most, 7 or 8 in 1.5 s; a host stall may cost some
        assert 4 <= len(running_pings) <= 9, running_pings

        ctrl.proc.send_signal(signal.SIGSTOP)
        stopped = time.monotonic()
        time.sleep(1.0)                                               # longer than WatchdogSec
        resumed = time.monotonic()
        ctrl.proc.send_signal(signal.SIGCONT)
        stalls.intended(stopped, resumed)                 # our SIGSTOP: no rerun on it
        # a frozen loop sends nothing (a ping sent just before SIGSTOP may be read a little late)
        assert listener.pings(stopped + 0.1, resumed) == []
        time.sleep(1.0)
        after = listener.pings(resumed, resumed + 1.0)
        assert len(after) >= 3, after
        assert after[0] - resumed < 0.5                               # overdue: the first cycle sends it
        assert ctrl.proc.poll() is None, "\n".join(ctrl.lines)       # the loop went on, no fault

        assert ctrl.stop() == 0, "\n".join(ctrl.lines)
        (stop_at, stopping), = _messages(listener, "STOPPING=1")
        assert stopping.startswith("STOPPING=1\nSTATUS=STOPPING at cycle ")
        statuses = [m for _, m in _messages(listener, "STATUS=")]      # one per statistics window
        assert len(statuses) >= 2 and all(re.match(r"STATUS=\w+ t=[-\d.]+ s period p99 ", m) for m in statuses)
        # never more often than once per half WatchdogSec, from READY to STOPPING
        assert len(listener.pings(ready_at, stop_at)) <= (stop_at - ready_at) / 0.2 + 2
    finally:
        ctrl.kill()
        sim.stop()


def test_a_hung_loop_stops_the_pings_the_drives_quick_stop_and_the_controller_faults(listener, tmp_path):
    """The chain of docs/operations.md on real processes: the controller frozen (SIGSTOP) sends no
    WATCHDOG=1 (systemd would kill it after WatchdogSec); its drives see no torque command for
    their command timeout and run their fault reaction (a quick stop, then FAULT with the brake),
    without the controller; a controller that comes back finds its feedback stale and faults
    (STOPPING=1, exit 1) instead of driving on."""
    from rtexo.cia402 import DriveState
    from rtexo.recording import read_run
    from test_operations import channel, controller, plant, tolerant_config
    limit = 0.3
    bus, config = channel(), tolerant_config(tmp_path, limit_s=limit)
    truth = tmp_path / "truth.mcap"
    sim = plant(bus, "--config", config, "--no-telemetry", "--truth", str(truth))
    ctrl = controller(bus, "--config", config, "--no-telemetry", env=_notify_env(listener, 400_000))
    try:
        assert wait_for(lambda: _messages(listener, "READY=1"), 30.0), "\n".join(ctrl.lines)
        time.sleep(0.5)
        ctrl.proc.send_signal(signal.SIGSTOP)
        stopped = time.monotonic()
        time.sleep(1.2)                                   # beyond WatchdogSec and every drive timeout
        resumed = time.monotonic()
        ctrl.proc.send_signal(signal.SIGCONT)
        stalls.intended(stopped, resumed)                 # our SIGSTOP: no rerun on it
        assert listener.pings(stopped + 0.1, resumed) == []
        assert ctrl.wait(timeout=30) == 1, "\n".join(ctrl.lines)
    finally:
        ctrl.kill()
        assert sim.stop() == 0, "\n".join(sim.lines)
    (_, stopping), = _messages(listener, "STOPPING=1")
    assert stopping.startswith("STOPPING=1\nSTATUS=FAULT at cycle "), stopping
    fault = ctrl.wait_line("fault: RUNNING -> FAULT")
    assert "stale" in fault or "heartbeat" in fault or "left Operation Enabled" in fault or "EMCY" in fault, fault
    # the drives, from the plant's ground truth: from the last cycle they were enabled, the fault
    # reaction within the command timeout (plant cycles: the plant runs on its own clock meanwhile)
    rows = read_run(truth).truth
    k = rows[:, 1]
    for column in (10, 11):                                             # drive1_state, drive2_state
        state = rows[:, column]
        enabled = (state == DriveState.OPERATION_ENABLED).nonzero()[0]
        last_on = enabled[-1]
        reaction = (state[last_on:] == DriveState.FAULT_REACTION_ACTIVE).nonzero()[0]
        assert len(reaction), "no fault reaction while the controller was frozen"
        assert k[last_on + reaction[0]] - k[last_on] <= limit / 1e-3 + 2
        assert state[-1] == DriveState.FAULT
