"""The live telemetry tools (SPEC section 7): the recorder, tail and estop against a fake
controller and plant publishing over real zenoh sessions on tcp/127.0.0.1 (random ports), and the
loopback-only zenoh configs."""
from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rtexo.fields import INT_FIELDS, STATE_FIELDS, TRUTH_FIELDS, TRUTH_INT_FIELDS
from rtexo.recording import (TruncatedRecordingError, count_sequence_gaps, log_topic, read_json_messages, read_run,
                             state_topic, timing_topic, truth_topic, event_topic)
from rtexo.telemetry import (CONFIG_DIR, KIND_STATE, KIND_TRUTH, BatchPublisher, ControllerTelemetry, keys,
                             open_session, session_config)
from rtexo_tools.recorder import RotatingRecording, SequenceCount
from rtexo_tools.telemetry import main as telemetry

# conftest: run once more after a failure during a host stall; the publishers are in-process
# (no loop on the 1 kHz schedule): off the realtime group of make test (two workers)
pytestmark = [pytest.mark.realtime, pytest.mark.off_schedule]

REPO = Path(__file__).resolve().parents[1]
ROBOT = "paper2dof"
TOOL = [sys.executable, "-m", "rtexo_tools.telemetry"]


def free_port() -> int:
    while True:
        port = 20000 + random.randrange(20000)
        with socket.socket() as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
        return port


def state_sample(k: int) -> tuple:
    """A state sample whose every field says which cycle it is: t = k ms, field j = (j+1) k ms."""
    return tuple(float(k) if n in INT_FIELDS else k * 1e-3 if n == "t" else k * 1e-3 * (j + 1)
                 for j, n in enumerate(STATE_FIELDS))


def truth_sample(k: int) -> tuple:
    return tuple(float(k) if n in TRUTH_INT_FIELDS else k * 1e-3 if n == "t" else -k * 1e-3 * (j + 1)
                 for j, n in enumerate(TRUTH_FIELDS))


class FakeRobot:
    """The controller and the plant as the tools see them: two sessions listening on 127.0.0.1,
    state and truth at 1 kHz in batches of 10, timing and an event once a second."""

    def __init__(self, sndbuf: int | None = None):
        self.ports = free_port(), free_port()
        option = f"#so_sndbuf={sndbuf}" if sndbuf else ""
        self.controller = open_session("controller", listen=[f"tcp/127.0.0.1:{self.ports[0]}{option}"])
        self.telemetry = ControllerTelemetry(self.controller, ROBOT)
        self.plant = open_session("plant", listen=[f"tcp/127.0.0.1:{self.ports[1]}{option}"])
        self.truth = BatchPublisher(self.plant, keys(ROBOT)["truth"], KIND_TRUTH)
        self.k = 0
        self.stopping = threading.Event()

    def connect(self, rcvbuf: int | None = None) -> list[str]:
        option = f"#so_rcvbuf={rcvbuf}" if rcvbuf else ""
        return ["--connect", *(f"tcp/127.0.0.1:{port}{option}" for port in self.ports)]

    def wait_for_subscriber(self, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.telemetry.state.pub.matching_status.matching and self.truth.pub.matching_status.matching:
                return True
            time.sleep(0.01)
        return False

    def run(self, seconds: float) -> None:
        start, n = time.perf_counter(), int(round(seconds * 1000))
        for i in range(n):
            if self.stopping.is_set():
                break
            k = self.k
            if k % 1000 == 0:
                self.telemetry.timing({"t": k * 1e-3, "period_us": {"p99": 12.0}, "overruns": 0})
                self.telemetry.event(k, "info", f"second {k // 1000}", k * 1e-3)
            self.telemetry.state.add(state_sample(k))
            self.truth.add(truth_sample(k))
            self.k += 1
            delay = start + (i + 1) * 1e-3 - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        self.telemetry.state.flush()
        self.truth.flush()

    def close(self) -> None:
        self.telemetry.close()
        self.controller.close()
        self.plant.close()


@pytest.fixture
def robot():
    fake = FakeRobot()
    yield fake
    fake.close()


def start_recorder(out: Path, fake: FakeRobot, *extra: str, rcvbuf: int | None = None) -> subprocess.Popen:
    return subprocess.Popen([*TOOL, "record", "--out", str(out), *fake.connect(rcvbuf), *extra], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(process: subprocess.Popen, signum=signal.SIGINT) -> tuple[int, str]:
    process.send_signal(signum)
    _, err = process.communicate(timeout=15)
    return process.returncode, err


def socket_inodes(pid: int | str = "self") -> set[str]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def net_table(name: str) -> list[dict]:
    """Rows of /proc/net/<name> (tcp, udp, ...): local address, state and inode."""
    rows = []
    for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
        cols = line.split()
        rows.append({"local": cols[1], "state": cols[3], "inode": cols[9]})
    return rows


def udp_sockets(pid) -> list[dict]:
    mine = socket_inodes(pid)
    return [row for name in ("udp", "udp6") for row in net_table(name) if row["inode"] in mine]


def listening_tcp(pid) -> list[str]:
    """Local addresses (hex ip:port) of the TCP sockets the process listens on."""
    mine = socket_inodes(pid)
    return [row["local"] for name in ("tcp", "tcp6") for row in net_table(name)
            if row["inode"] in mine and row["state"] == "0A"]


# ----------------------------------------------------------------------------------------------
# the recorder


def test_recorder_started_first_records_every_sample_with_json_schemas(robot, tmp_path):
    out, stats_path = tmp_path / "run.mcap", tmp_path / "stats.json"
    recorder = start_recorder(out, robot, "--stats", str(stats_path))
    time.sleep(1.0)
    assert recorder.poll() is None                      # waiting for the publishers, not failed
    assert robot.wait_for_subscriber()
    robot.run(2.5)
    # the recorder's process: no UDP socket at all (no scouting), listens on nothing
    assert udp_sockets(recorder.pid) == []
    assert listening_tcp(recorder.pid) == []
    robot.run(2.5)
    time.sleep(0.3)
    code, err = stop(recorder)
    assert code == 0, err
    assert "Traceback" not in err and "0 lost" in err

    stats = json.loads(stats_path.read_text())
    assert robot.k == 5000
    for topic in ("state", "truth"):
        assert stats[topic] == {"samples": 5000, "lost": 0, "first_seq": 0, "last_seq": 4999, "restarts": 0}
    assert stats["events"] == stats["timing"] == 5 and stats["bad"] == 0
    assert stats["files"] == [str(out)]

    run = read_run(out)
    assert count_sequence_gaps(out) == 0
    assert np.array_equal(run.state, np.array([state_sample(k) for k in range(5000)]))
    assert np.array_equal(run.truth, np.array([truth_sample(k) for k in range(5000)]))
    assert run.events == [(k, "info", f"second {k // 1000}") for k in range(0, 5000, 1000)]
    timing = read_json_messages(out, timing_topic(ROBOT))
    assert [m["t"] for m in timing] == [0.0, 1.0, 2.0, 3.0, 4.0] and timing[0]["period_us"] == {"p99": 12.0}
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert set(topics) == {state_topic(ROBOT), truth_topic(ROBOT), event_topic(ROBOT), timing_topic(ROBOT),
                           log_topic(ROBOT)}
    assert all(schema.encoding == "jsonschema" and json.loads(schema.data)["type"] == "object"
               for schema in topics.values())
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    assert summary.statistics.channel_message_counts == {
        next(i for i, c in summary.channels.items() if c.topic == topic): n
        for topic, n in ((state_topic(ROBOT), 5000), (truth_topic(ROBOT), 5000),
                         (event_topic(ROBOT), 5), (timing_topic(ROBOT), 5), (log_topic(ROBOT), 5))}


def test_frozen_recorder_never_blocks_the_publisher_and_counts_what_was_dropped(tmp_path):
    # small socket buffers, so that a 2 s freeze overflows them (the defaults on loopback absorb
    # more than 6 s of this traffic without a loss)
    robot = FakeRobot(sndbuf=32768)
    try:
        out, stats_path = tmp_path / "frozen.mcap", tmp_path / "stats.json"
        recorder = start_recorder(out, robot, "--stats", str(stats_path), rcvbuf=32768)
        assert robot.wait_for_subscriber()
        robot.run(1.0)
        recorder.send_signal(signal.SIGSTOP)
        frozen_from, first_put = robot.telemetry.state.seq, len(robot.telemetry.state.put_seconds)
        robot.run(2.0)
        frozen_puts = np.array(robot.telemetry.state.put_seconds[first_put:]) * 1e6
        recorder.send_signal(signal.SIGCONT)
        robot.run(1.0)
        time.sleep(0.3)
        code, err = stop(recorder)
        puts = robot.telemetry.put_stats()
    finally:
        robot.close()
    assert code == 0, err
    print(f"\nput() over the run: {puts}; during the freeze: p50 {np.median(frozen_puts):.1f} us, "
          f"p99 {np.percentile(frozen_puts, 99):.1f} us, max {frozen_puts.max():.1f} us")
    assert len(frozen_puts) == 200
    assert puts["errors"] == 0 and puts["max_us"] < 5000        # DROP: the loop never waits
    stats = json.loads(stats_path.read_text())
    state = stats["state"]
    assert state["lost"] > 0 and state["samples"] + state["lost"] == 4000 == robot.k
    assert state["first_seq"] == 0 and state["last_seq"] == 3999
    assert count_sequence_gaps(out) == state["lost"]
    k = read_run(out).column("k")
    missing = np.setdiff1d(np.arange(4000), k)
    assert len(missing) == state["lost"] and missing.min() >= frozen_from    # lost only in the freeze
    assert f"{state['lost']} lost" in err


def test_killed_recorder_leaves_a_file_readable_up_to_its_last_chunk(robot, tmp_path):
    out = tmp_path / "killed.mcap"
    recorder = start_recorder(out, robot, "--quiet")
    assert robot.wait_for_subscriber()
    robot.run(3.0)
    code, _ = stop(recorder, signal.SIGKILL)
    assert code == -signal.SIGKILL
    with pytest.raises(TruncatedRecordingError):
        read_run(out)
    run = read_run(out, allow_truncated=True)
    n = run.state.shape[0]
    assert 0 < n < 3000
    assert np.array_equal(run.state, np.array([state_sample(k) for k in range(n)]))


def test_rotation_by_duration_covers_the_run_without_gaps_between_files(robot, tmp_path):
    out, stats_path = tmp_path / "rot.mcap", tmp_path / "stats.json"
    recorder = start_recorder(out, robot, "--max-duration", "1", "--stats", str(stats_path), "--quiet")
    assert robot.wait_for_subscriber()
    robot.run(3.5)
    time.sleep(0.3)
    code, err = stop(recorder, signal.SIGTERM)
    assert code == 0, err
    files = json.loads(stats_path.read_text())["files"]
    assert files[:3] == [str(out), str(tmp_path / "rot-001.mcap"), str(tmp_path / "rot-002.mcap")]
    assert 3 <= len(files) <= 5
    runs = [read_run(path) for path in files]
    assert all(r.state.shape[0] > 0 for r in runs)
    assert np.array_equal(np.concatenate([r.column("k") for r in runs]), np.arange(3500))
    assert np.array_equal(np.concatenate([r.truth_column("k") for r in runs]), np.arange(3500))
    assert all(count_sequence_gaps(path) == 0 for path in files)


def test_rotation_by_size_keeps_files_near_the_limit_and_splits_no_batch(tmp_path):
    out = tmp_path / "size.mcap"
    recording = RotatingRecording(out, ROBOT, {"mode": "record"}, max_bytes=200_000)
    for seq0 in range(0, 8000, 10):
        recording.add_batch(KIND_STATE, seq0, [state_sample(k) for k in range(seq0, seq0 + 10)])
    recording.close()
    assert recording.paths[:2] == [out, tmp_path / "size-001.mcap"] and len(recording.paths) >= 4
    sizes = [path.stat().st_size for path in recording.paths]
    assert all(size <= 1.15 * 200_000 for size in sizes) and all(size >= 150_000 for size in sizes[:-1])
    ks = np.concatenate([read_run(path).column("k") for path in recording.paths])
    assert np.array_equal(ks, np.arange(8000))
    assert all(len(read_run(path).column("k")) % 10 == 0 for path in recording.paths)


def test_lost_samples_are_the_gaps_between_received_batches():
    count = SequenceCount()
    for seq0 in (500, 510, 540, 550):          # joined at 500: nothing before counts as lost
        count.take(seq0, 10)
    assert count.summary() == {"samples": 40, "lost": 20, "first_seq": 500, "last_seq": 559, "restarts": 0}
    count.take(0, 10)                          # the publisher started again
    assert (count.lost, count.restarts, count.last_seq) == (20, 1, 9)


# ----------------------------------------------------------------------------------------------
# tail and estop


def test_tail_prints_a_header_and_the_latest_samples(robot):
    publishing = threading.Thread(target=robot.run, args=(10.0,))
    publishing.start()
    try:
        started = time.monotonic()
        result = subprocess.run([*TOOL, "tail", "--fields", "t,k,q1,tau2", "--rate", "10", "--count", "3",
                                 "--connect", f"tcp/127.0.0.1:{robot.ports[0]}"],
                                cwd=REPO, capture_output=True, text=True, timeout=20)
        elapsed = time.monotonic() - started
    finally:
        robot.stopping.set()
        publishing.join(timeout=10)
    assert result.returncode == 0, result.stderr
    events = [line for line in result.stdout.splitlines() if line.startswith("#")]
    lines = [line for line in result.stdout.splitlines() if not line.startswith("#")]
    assert lines[0].split() == ["t", "k", "q1", "tau2"] and len(lines) == 4
    assert all(e.startswith("# event t=") and " info: second " in e for e in events)
    ks = []
    for line in lines[1:]:
        t, k, q1, tau2 = line.split()
        k = int(k)
        assert float(t) == pytest.approx(k * 1e-3, abs=5e-4)
        assert float(q1) == pytest.approx(3e-3 * k, rel=1e-5)
        assert float(tau2) == pytest.approx((STATE_FIELDS.index("tau2") + 1) * 1e-3 * k, rel=1e-5)
        ks.append(k)
    assert ks == sorted(set(ks)) and 0 < ks[-1] - ks[0] < 1000   # a line per ~100 ms
    print(f"\ntail --count 3 at 10 Hz: process start to exit {elapsed:.2f} s")
    assert elapsed < 2.0


def test_tail_refuses_unknown_fields_with_the_valid_ones(capsys):
    assert telemetry(["tail", "--fields", "q1,bogus", "--connect", "tcp/127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "unknown field bogus" in err and ",".join(STATE_FIELDS) in err
    assert telemetry(["tail", "truth", "--fields", "tau_e1,xi1"]) == 2
    assert ",".join(TRUTH_FIELDS) in capsys.readouterr().err


def test_estop_reaches_the_controller_and_fails_without_one(robot):
    """estop exits 0 only when the controller confirms the FAULT; a fake controller that polls
    the e-stop like the loop and answers with its fault event, then one that stays silent."""
    def controller(answer: bool):
        deadline = time.monotonic() + 10.0
        while robot.telemetry.poll_estop() is None and time.monotonic() < deadline:   # as the loop polls it
            time.sleep(0.001)
        if answer and robot.telemetry.estop_at is not None:
            robot.telemetry.event(1, "fault", f"RUNNING -> FAULT: e-stop: {robot.telemetry.estop_from}", 0.0)

    fake = threading.Thread(target=controller, args=(True,), daemon=True)
    fake.start()
    result = subprocess.run([*TOOL, "estop", "--reason", "wearer asked", "--connect",
                             f"tcp/127.0.0.1:{robot.ports[0]}"], cwd=REPO, capture_output=True, text=True,
                            timeout=20)
    fake.join(timeout=5)
    assert result.returncode == 0, result.stderr
    assert "confirmed" in result.stderr
    assert robot.telemetry.estop_at is not None and robot.telemetry.estop_from == "wearer asked"

    silent = FakeRobot()          # subscribed, but it never confirms (e.g. access control dropped it)
    try:
        result = subprocess.run([*TOOL, "estop", "--timeout", "1", "--connect", f"tcp/127.0.0.1:{silent.ports[0]}"],
                                cwd=REPO, capture_output=True, text=True, timeout=20)
    finally:
        silent.close()
    assert result.returncode == 1 and "did not confirm" in result.stderr and "OTHER MEANS" in result.stderr

    started = time.monotonic()
    result = subprocess.run([*TOOL, "estop", "--timeout", "1", "--connect", f"tcp/127.0.0.1:{free_port()}"],
                            cwd=REPO, capture_output=True, text=True, timeout=20)
    assert result.returncode == 1
    assert "no controller" in result.stderr and "Traceback" not in result.stderr
    assert 1.0 <= time.monotonic() - started < 6.0


# ----------------------------------------------------------------------------------------------
# errors and the loopback-only configs


@pytest.mark.parametrize("argv, message", [
    (["record", "--connect", "foo"], "endpoint 'foo': expected tcp/<host>:<port>"),
    (["record", "--connect", "tcp/127.0.0.1"], "expected tcp/<host>:<port>"),
    (["tail", "--connect", "udp/127.0.0.1:7447"], "UDP endpoints are refused"),
    (["estop", "--connect", "tcp/127.0.0.1:70000"], "port 70000 is not in 1..65535"),
    (["record", "--out", "/nonexistent-folder/run.mcap"], "cannot create the recording"),
    (["record", "--out", "{tmp}/run.mcap", "--stats", "/nonexistent-folder/s.json"], "does not exist"),
    (["record", "--out", "{tmp}/run.mcap", "--zenoh", "{tmp}/garbage.json5"], "not a usable zenoh config"),
    (["estop", "--zenoh", "{tmp}/scouting.json5"], "scouting.multicast.enabled must be false"),
])
def test_errors_are_one_line_and_exit_2(argv, message, tmp_path, capsys):
    (tmp_path / "garbage.json5").write_text("{ mode: ")
    (tmp_path / "scouting.json5").write_text('{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    assert telemetry([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtexo-telemetry: error: ") and message in err and "Traceback" not in err
    assert not (tmp_path / "run.mcap").exists()          # nothing half-made


def test_every_shipped_zenoh_config_is_loopback_only_and_never_scouts():
    configs = sorted(CONFIG_DIR.glob("*.json5"))
    assert {p.name for p in configs} >= {"zenoh-controller.json5", "zenoh-plant.json5", "zenoh-tools.json5"}
    for path in configs:
        conf = session_config("tools", str(path))
        get = lambda key: json.loads(conf.get_json(key))          # noqa: E731
        assert get("scouting/multicast/enabled") is False and get("scouting/gossip/enabled") is False, path
        if path.name.startswith("zenoh-multihost-"):
            continue        # documented multi-host examples (docs/deployment.md): not a default
        for endpoint in get("listen/endpoints") + get("connect/endpoints"):
            assert endpoint.startswith("tcp/127.0.0.1:"), (path, endpoint)
    for role in ("controller", "plant"):
        conf = session_config(role)
        assert json.loads(conf.get_json("transport/link/tx/queue/congestion_control/drop/wait_before_drop")) <= 1000


def test_open_sessions_make_no_udp_socket_and_listen_on_loopback_only():
    before = {row["inode"] for row in udp_sockets("self")}
    port = free_port()
    sessions = [open_session("controller", listen=[f"tcp/127.0.0.1:{port}"]),
                open_session("tools", connect=[f"tcp/127.0.0.1:{port}"])]
    try:
        time.sleep(0.2)
        assert [row for row in udp_sockets("self") if row["inode"] not in before] == []
        assert f"0100007F:{port:04X}" in listening_tcp("self")
        assert all(address.startswith("0100007F:") for address in listening_tcp("self"))
    finally:
        for session in sessions:
            session.close()
