"""The controller's telemetry over real zenoh sessions on 127.0.0.1: what it publishes, the
network e-stop (the only command it accepts), and the loopback-only defaults."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rtexo import telemetry
from rtexo.fields import STATE_FIELDS
from ports import free_port

pytestmark = pytest.mark.realtime     # conftest: run once more after a failure during a host stall

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _ports():
    return (f"udp_loopback:239.74.163.2:{free_port()}",
            f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}")


def _start(channel, zc, zp, *ctrl_args):
    plant = subprocess.Popen([PY, "-m", "sim_plant", "run", "--bus", channel, "--quiet", "--zenoh-listen", zp],
                             cwd=ROOT, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    ctrl = subprocess.Popen([PY, "-m", "rtexo", "run", "--bus", channel, "--zenoh-listen", zc, "--quiet", *ctrl_args],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return plant, ctrl


def _kill(*procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


def test_batches_round_trip():
    samples = [tuple(float(i * 100 + j) for j in range(len(STATE_FIELDS))) for i in range(3)]
    payload = telemetry.encode_batch(telemetry.KIND_STATE, 41, samples)
    kind, seq0, rows, names = telemetry.decode_batch(payload)
    assert (kind, seq0, rows, names) == (telemetry.KIND_STATE, 41, samples, STATE_FIELDS)
    for bad in (payload[:5], payload[:-1], b"\x01" + payload[1:]):
        with pytest.raises(ValueError):
            telemetry.decode_batch(bad)


def test_default_configs_are_loopback_only_and_never_scout():
    for role in ("controller", "plant", "tools"):
        conf = telemetry.session_config(role)
        assert telemetry._get(conf, "scouting/multicast/enabled") is False
        assert telemetry._get(conf, "scouting/gossip/enabled") is False
        for ep in (telemetry._get(conf, "listen/endpoints") or []) + (telemetry._get(conf, "connect/endpoints") or []):
            assert ep.startswith("tcp/127.0.0.1:"), (role, ep)


def test_a_scouting_config_is_refused(tmp_path):
    bad = tmp_path / "z.json5"
    bad.write_text('{mode: "peer", listen: {endpoints: ["tcp/127.0.0.1:0"]}, scouting: {multicast: {enabled: true}}}')
    with pytest.raises(telemetry.TelemetryConfigError, match="multicast"):
        telemetry.session_config("controller", str(bad))


def test_state_is_published_every_cycle_and_estop_faults_within_5ms(tmp_path):
    channel, zc, zp = _ports()
    plant, ctrl = _start(channel, zc, zp, "--stats", str(tmp_path / "loop.json"))
    got = {"seqs": [], "timing": 0, "events": [], "truth": 0}
    session = telemetry.open_session("tools", connect=[zc, zp])
    keys = telemetry.keys("paper2dof")

    def on_state(sample):
        kind, seq0, rows, _ = telemetry.decode_batch(bytes(sample.payload.to_bytes()))
        got["seqs"].extend(range(seq0, seq0 + len(rows)))

    def on_truth(sample):
        got["truth"] += len(telemetry.decode_batch(bytes(sample.payload.to_bytes()))[2])

    subs = [session.declare_subscriber(keys["state"], on_state),
            session.declare_subscriber(keys["truth"], on_truth),
            session.declare_subscriber(keys["timing"], lambda s: got.__setitem__("timing", got["timing"] + 1)),
            session.declare_subscriber(keys["event"], lambda s: got["events"].append(json.loads(bytes(s.payload.to_bytes()))))]
    try:
        deadline = time.monotonic() + 30       # the controller starts and the tools connect
        while time.monotonic() < deadline and ctrl.poll() is None and not (
                len(got["seqs"]) > 2500 and got["truth"] > 2500 and got["timing"] >= 2):
            time.sleep(0.05)
        # only the e-stop key is a command: anything else under cmd/ is ignored
        session.put("rtexo/paper2dof/cmd/reset", b"please")
        session.put("rtexo/paper2dof/cmd/torque", b"200")
        time.sleep(0.5)
        assert ctrl.poll() is None, "a non-e-stop command must not change anything"
        put_at = time.monotonic()            # CLOCK_MONOTONIC is one clock for every process here
        session.put(keys["estop"], b"test e-stop")
        code = ctrl.wait(timeout=10)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        _kill(ctrl, plant)
    assert code == 1
    stats = json.loads((tmp_path / "loop.json").read_text())
    assert "e-stop" in stats["fault"] and "test e-stop" in stats["fault"]
    # FAULT within 5 ms of receipt (SPEC), on the controller's own clock: the loop polls the
    # e-stop subscriber every cycle. The hop from this process's put to the receipt is zenoh's
    # and the host's (its threads run at normal priority on a busy 2-core host: 5 ms has been
    # seen with no stall recorded): a lenient sanity bound here
    assert stats["estop_at"] is not None and stats["fault_at"] is not None
    receipt_to_fault = stats["fault_at"] - stats["estop_at"]
    assert 0 <= receipt_to_fault <= 0.005, f"expected FAULT within 5 ms of the e-stop's receipt, got {1e3 * receipt_to_fault:.2f} ms"
    hop = stats["estop_at"] - put_at
    assert 0 <= hop <= 0.05, f"expected the e-stop delivered within 50 ms of the put, got {1e3 * hop:.2f} ms"
    seqs = got["seqs"]
    assert len(seqs) > 2000 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))     # no gap
    assert got["truth"] > 2000 and got["timing"] >= 2
    assert any(e["kind"] == "fault" and "e-stop" in e["text"] for e in got["events"])


def test_controller_runs_without_any_subscriber_and_opens_no_udp_socket_for_zenoh(tmp_path):
    channel, zc, zp = _ports()
    plant, ctrl = _start(channel, zc, zp, "--duration", "2")
    try:
        time.sleep(1.5)
        udp = subprocess.run(["ss", "-uapn"], capture_output=True, text=True).stdout
        mine = [line for line in udp.splitlines() if f"pid={ctrl.pid}," in line]
        # the one UDP socket is the CAN bus (the multicast group), never a zenoh endpoint
        assert all("239.74.163.2" in line for line in mine), mine
        assert ctrl.wait(timeout=20) == 0
    finally:
        _kill(ctrl, plant)
