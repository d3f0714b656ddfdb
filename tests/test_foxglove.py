"""The Foxglove pieces: the layout in config/foxglove (its panels, and message paths that exist
in a recording and in the live view), and the live view itself: a real publisher process sends
state batches at 1 kHz over zenoh, `rtexo-telemetry foxglove` runs as a subprocess, and a
websocket-client speaks Foxglove's WebSocket protocol to it (serverInfo, advertise, subscribe,
binary messageData) and gets every sample back, with its values and the wall clock. And the
recording a rehearsal leaves (run.mcap, what one opens in Foxglove) is on the wall clock."""
from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import pytest
import websocket
from mcap.reader import make_reader

from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS
from rtexo.recording import LOG_SCHEMA, RunWriter, log_topic, state_topic, timing_topic, truth_topic
from rtexo_tools.foxglove_bridge import BridgeError, StreamClock, check_host
from rtexo_tools.telemetry import main as telemetry
from test_operations import log_times, tolerant_config
from ports import free_port

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
LAYOUT = ROOT / "config" / "foxglove" / "rtexo.json"
ROBOT = "paper2dof"
# The SDK's server speaks the foxglove.websocket.v1 protocol under its current name: it refuses
# a client that offers only the old name (config/foxglove/README.md).
SUBPROTOCOL = "foxglove.sdk.v1"

# what the publisher sends for cycle k, and what the test expects back
SAMPLE = """
import math
from rtexo.fields import INT_FIELDS, STATE_FIELDS
def sample(k):
    values = []
    for i, name in enumerate(STATE_FIELDS):
        if name == "t":
            values.append(k * 1e-3)
        elif name == "k":
            values.append(float(k))
        elif name in INT_FIELDS:
            values.append(float((k + i) % 5))
        elif name == "u1" and k % 250 == 7:
            values.append(float("nan"))
        else:
            values.append(math.sin(0.01 * k + i) * 10 ** (i % 4))
    return tuple(values)
"""
PUBLISHER = SAMPLE + """
import sys, time
from rtexo import telemetry
listen, seconds = sys.argv[1], float(sys.argv[2])
session = telemetry.open_session("controller", listen=[listen])
tele = telemetry.ControllerTelemetry(session, "paper2dof")
until = time.monotonic() + 30
while not tele.has_subscriber() and time.monotonic() < until:      # the bridge's subscriber
    time.sleep(0.01)
tele.event(812, "state", "ENABLING -> RUNNING: drives in Operation Enabled", 0.0)
t0 = time.monotonic()
for k in range(int(seconds * 1000)):
    delay = t0 + k * 1e-3 - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    tele.state.add(sample(k))
    if k % 1000 == 999:
        tele.timing({"t": k * 1e-3, "latency_us": {"p99": 12.5}, "compute_us": {"p99": 40.0}})
tele.state.flush()
tele.event(812 + k, "fault", "RUNNING -> FAULT: e-stop: test", k * 1e-3)
time.sleep(0.5)
tele.close()
session.close()
"""
namespace: dict = {}
exec(SAMPLE, namespace)
sample = namespace["sample"]


# ----------------------------------------------------------------------------------------------
# the layout


def layout_leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"direction", "first", "second", "splitPercentage"} and node["direction"] in ("row", "column")
    return layout_leaves(node["first"]) + layout_leaves(node["second"])


@pytest.fixture(scope="module")
def layout():
    return json.loads(LAYOUT.read_text())


def test_layout_is_a_foxglove_layout_with_the_papers_figures(layout):
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    panels = layout["configById"]
    leaves = layout_leaves(layout["layout"])
    assert sorted(leaves) == sorted(panels) and len(set(leaves)) == len(leaves)
    assert {p.split("!")[0] for p in panels} == {"3D", "Plot", "RosOut", "RawMessages"}
    titles = " | ".join(p.get("foxglovePanelTitle", "") for p in panels.values())
    for figure in ("Fig. 1", "Fig. 2", "Fig. 3", "Fig. 4"):
        assert figure in titles
    assert panels["RosOut!events"]["topicToRender"] == log_topic(ROBOT)
    assert panels["RawMessages!state"]["topicPath"] == state_topic(ROBOT)
    for pid, config in panels.items():
        if pid.startswith("Plot!"):
            assert config["xAxisVal"] == "timestamp"
            assert all(p["timestampMethod"] == "receiveTime" and p["enabled"] for p in config["paths"])


@pytest.mark.parametrize("name, config", [("rtexo.json", "paper.yaml"), ("exo4dof.json", "exo4dof.yaml")])
def test_the_shipped_layouts_are_the_generators_for_their_configs(name, config, tmp_path):
    """config/foxglove/*.json are `rtexo-telemetry layout --config ...` of their configs, byte for byte."""
    out = tmp_path / name
    assert telemetry(["layout", "--config", str(ROOT / "config" / config), "--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == (ROOT / "config" / "foxglove" / name).read_text(encoding="utf-8"), \
        f"config/foxglove/{name} differs from the generated layout: regenerate it with " \
        f"rtexo-telemetry layout --config config/{config} --out config/foxglove/{name}"


def test_layout_of_the_exoskeleton_has_every_joint_and_the_arm_in_3d():
    from rtexo.config import load_config
    from rtexo.recording import description_topic, transforms_topic
    from rtexo_tools.layout import layout as make_layout
    cfg = load_config(ROOT / "config" / "exo4dof.yaml")
    exo = make_layout(cfg)
    panels, robot = exo["configById"], cfg.robot.name
    assert sorted(layout_leaves(exo["layout"])) == sorted(panels)
    S, T = state_topic(robot), truth_topic(robot)
    for i, limit in enumerate(cfg.torque_limits, start=1):
        assert plotted(panels[f"Plot!fig3joint{i}"]) == ({f"{S}.tau{i}"}, {limit, -limit})
    assert plotted(panels["Plot!fig2"]) == ({f"{S}.xi{i}" for i in range(1, 5)}, set())
    # Fig. 1: tau_e of the joints with muscles (M_e > 0: shoulder flexion and the elbow), with M_e
    assert plotted(panels["Plot!fig1"]) == ({f"{S}.tau_e1", f"{T}.tau_e1", f"{S}.tau_e4", f"{T}.tau_e4"},
                                            {cfg.emg.M_e[0], cfg.emg.M_e[3]})
    assert plotted(panels["Plot!fig4"]) == ({f"{S}.qe4", f"{S}.dqe4", f"{S}.ddqe4"}, set())
    arm = panels["3D!arm"]
    urdf = next(layer for layer in arm["layers"].values() if layer["layerId"] == "foxglove.Urdf")
    assert urdf["sourceType"] == "topic" and urdf["topic"] == description_topic(robot) and urdf["visible"]
    assert arm["topics"] == {transforms_topic(robot): {"visible": True}}
    assert arm["followTf"] == "base_link"


def plotted(panel: dict) -> tuple[set[str], set[float]]:
    """(message paths, reference-line values) of a Plot panel."""
    paths, lines = set(), set()
    for p in panel["paths"]:
        try:
            lines.add(float(p["value"]))
        except ValueError:
            paths.add(p["value"])
    return paths, lines


def test_layout_plots_the_figures_fields_with_the_configs_bounds(layout, cfg):
    panels = layout["configById"]
    S, T = state_topic(ROBOT), truth_topic(ROBOT)
    torque_limits = getattr(cfg, "torque_limits", None) or cfg.robot.torque_limits
    assert plotted(panels["Plot!fig1"]) == ({f"{S}.tau_e2", f"{T}.tau_e2"}, {cfg.emg.M_e[1]})
    assert plotted(panels["Plot!fig2"]) == ({f"{S}.xi1", f"{S}.xi2"}, set())
    assert plotted(panels["Plot!fig3joint1"]) == ({f"{S}.tau1"}, {torque_limits[0], -torque_limits[0]})
    assert plotted(panels["Plot!fig3joint2"]) == ({f"{S}.tau2"}, {torque_limits[1], -torque_limits[1]})
    assert plotted(panels["Plot!fig4"]) == ({f"{S}.qe2", f"{S}.dqe2", f"{S}.ddqe2"}, set())


def test_every_path_of_the_layout_exists_in_a_recording(layout, tmp_path):
    path = tmp_path / "run.mcap"
    with RunWriter(path, {"controller": "jsic"}, ROBOT) as writer:
        timing = writer.add_json_channel(timing_topic(ROBOT), {"title": "rtexo.Timing", "type": "object"})
        writer.add_state(sample(0))
        writer.add_truth(tuple(float(i) for i in range(len(TRUTH_FIELDS))))
        writer.add_event((0, "fault", "x"), 0.0)
        writer.add_json(timing, {"latency_us": {"p99": 1.0}, "compute_us": {"p99": 1.0},
                                 "period_us": {"max": 1.0}}, 0.0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        schemas = {c.topic: reader.get_summary().schemas[c.schema_id].name
                   for c in reader.get_summary().channels.values()}
        latest = {channel.topic: json.loads(message.data) for _, channel, message in reader.iter_messages()}
    assert schemas[log_topic(ROBOT)] == "foxglove.Log"
    for config in layout["configById"].values():
        for value in plotted(config)[0] if "paths" in config else ():
            topic, field_path = value.split(".", 1)
            node = latest[topic]
            for part in field_path.split("."):
                node = node[part]                  # a KeyError names a path the data does not have
            assert isinstance(node, (int, float)), value


# ----------------------------------------------------------------------------------------------
# the live view


def test_the_live_view_refuses_to_listen_beyond_loopback_unless_asked(capsys):
    for host in ("127.0.0.1", "::1", "[::1]", "localhost"):
        check_host(host, allow_remote=False)
    for host in ("0.0.0.0", "::", "192.168.1.10"):
        with pytest.raises(BridgeError, match="--allow-remote"):
            check_host(host, allow_remote=False)
        check_host(host, allow_remote=True)
    assert telemetry(["foxglove", "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtexo-telemetry: error: --host 0.0.0.0: serving the live view on every interface")
    assert err.count("\n") == 1


def test_stream_clock_takes_the_least_delayed_batch_and_never_goes_back():
    clock = StreamClock()
    clock.batch(0, 10, 0.009, 1_000_000_000_000 + 12_000_000)     # arrived 3 ms after its last sample
    assert clock.epoch == 1_000_003_000_000
    clock.batch(10, 10, 0.019, 1_000_000_000_000 + 20_000_000)     # 1 ms: a better estimate
    assert clock.epoch == 1_000_001_000_000
    clock.batch(20, 10, 0.029, 1_000_000_000_000 + 90_000_000)     # a late batch changes nothing
    assert clock.epoch == 1_000_001_000_000
    assert clock.stamp(0.029, 0) == 1_000_030_000_000
    assert clock.stamp(0.020, 0) == 1_000_030_000_000             # never backwards
    assert clock.stamp(float("nan"), 0) == 1_000_030_000_000
    clock.batch(0, 10, 0.009, 2_000_000_000_000)                   # the publisher restarted
    assert clock.epoch == 2_000_000_000_000 - 9_000_000


class Lines(threading.Thread):
    def __init__(self, stream):
        super().__init__(daemon=True)
        self.stream, self.lines = stream, []
        self.start()

    def run(self):
        for line in iter(self.stream.readline, ""):
            self.lines.append(line)


def wait_for(predicate, timeout: float):
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    return predicate()


def recv_json(ws) -> dict:
    frame = ws.recv()
    assert isinstance(frame, str), "expected a JSON text frame"
    return json.loads(frame)


@pytest.mark.realtime
def test_a_client_gets_every_published_sample_through_the_live_view():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    bridge = subprocess.Popen([sys.executable, "-m", "rtexo_tools.telemetry", "foxglove", "--port", "0", "--connect",
                               endpoint], cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True)
    publisher = None
    ws = None
    err = Lines(bridge.stderr)
    try:
        serving = wait_for(lambda: next((m for m in map(re.compile(r"on ws://127\.0\.0\.1:(\d+) ").search,
                                                        err.lines) if m), None), 30.0)
        assert serving, "".join(err.lines)
        url = f"ws://127.0.0.1:{serving.group(1)}"
        with pytest.raises(websocket.WebSocketBadStatusException):     # the old name alone is refused
            websocket.create_connection(url, subprotocols=["foxglove.websocket.v1"], timeout=10)
        ws = websocket.create_connection(url, subprotocols=[SUBPROTOCOL], timeout=10)
        assert ws.getsubprotocol() == SUBPROTOCOL
        info = recv_json(ws)
        assert info["op"] == "serverInfo" and info["name"] == f"rtexo {ROBOT}"
        channels = {}
        while len(channels) < 5:
            advertise = recv_json(ws)
            assert advertise["op"] == "advertise"
            channels.update({c["topic"]: c for c in advertise["channels"]})
        state, log = channels[state_topic(ROBOT)], channels[log_topic(ROBOT)]
        assert state["encoding"] == "json" and state["schemaEncoding"] == "jsonschema"
        assert state["schemaName"] == "rtexo.StateSample"
        assert list(json.loads(state["schema"])["properties"]) == [*STATE_FIELDS, "seq"]
        assert log["schemaName"] == "foxglove.Log" and json.loads(log["schema"]) == LOG_SCHEMA
        assert {truth_topic(ROBOT), timing_topic(ROBOT), f"rtexo/{ROBOT}/event"} <= set(channels)
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": state["id"]},
                                                                 {"id": 2, "channelId": log["id"]}]}))
        time.sleep(0.3)                              # the subscription reaches the server first

        publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER, endpoint, "3"], cwd=ROOT, env=env,
                                     stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        samples, logs = [], []
        until = time.monotonic() + 40
        while time.monotonic() < until and not any(entry["level"] == 4 for _, entry in logs):
            frame = ws.recv()
            if isinstance(frame, str):
                continue                             # status or further advertisements
            opcode, subscription, stamp = struct.unpack_from("<BIQ", frame)
            assert opcode == 1
            message = (stamp, json.loads(frame[13:]))
            (samples if subscription == 1 else logs).append(message)
            if subscription == 1:
                assert abs(stamp - time.time_ns()) < 5e9      # the wall clock
        assert publisher.wait(timeout=30) == 0, publisher.stderr.read()
    finally:
        if ws is not None:
            ws.close()
        for proc in (publisher, bridge):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in (publisher, bridge):
            if proc is not None:
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
    assert bridge.returncode == 0, "".join(err.lines)

    seqs = [message["seq"] for _, message in samples]
    assert len(seqs) >= 1000                                         # at least 1 s of samples
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))         # no gap
    for _, message in samples:
        expected = sample(message["seq"])
        for name, value in zip(STATE_FIELDS, expected):
            if value != value:
                assert message[name] is None                         # nan travels as null
            else:
                assert message[name] == value and type(message[name]) is (int if name in
                                                                          ("k", "emg_status1", "emg_status2",
                                                                           "stale", "state") else float), name
    stamps = [stamp for stamp, _ in samples]
    assert stamps == sorted(stamps)
    spacing = sorted(b - a for a, b in zip(stamps, stamps[1:]))
    assert spacing[len(spacing) // 2] == 1_000_000                   # one cycle: 1 ms apart
    levels = {entry["level"]: entry for _, entry in logs}
    assert set(levels) == {2, 4}
    for stamp, entry in logs:
        jsonschema.validate(entry, LOG_SCHEMA)
        assert entry["timestamp"] == {"sec": stamp // 10**9, "nsec": stamp % 10**9}
    assert levels[4]["message"].startswith("fault: RUNNING -> FAULT: e-stop: test (cycle ")
    summary = err.lines[-1]
    assert f"state {3000} samples (0 lost, {3000} sent)" in summary, summary


@pytest.mark.realtime
def test_a_rehearsal_recording_is_on_the_wall_clock(tmp_path):
    started = time.time_ns()
    out = tmp_path / "rehearse"
    res = subprocess.run([PY, "-m", "rtexo", "rehearse", "--config", tolerant_config(tmp_path), "--duration", "1",
                          "--out", str(out), "--quiet", "--no-figures"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    ended = time.time_ns()
    assert res.returncode == 0, res.stderr
    times = log_times(out / "run.mcap")
    stamps = [t for topic in times.values() for t in topic]
    assert len(times[f"rtexo/{ROBOT}/state"]) >= 1000 and times[f"rtexo/{ROBOT}/log"]
    assert all(abs(t - ended) < 60e9 for t in stamps)               # within a minute, not 1970
    assert abs(min(stamps) - time.time_ns()) < 60e9
    # the recorder's own file carries the controller's epoch
    loop = json.loads((out / "raw" / "loop.json").read_text())
    from rtexo.recording import read_meta
    assert read_meta(out / "raw" / "telemetry.mcap")["epoch_ns"] == loop["epoch_ns"]
    assert read_meta(out / "run.mcap").get("epoch_ns") == loop["epoch_ns"], \
        "expected run.mcap stamped on the controller's epoch, not the time of the merge"
