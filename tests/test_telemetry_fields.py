"""Telemetry batches that name their fields (rtexo.telemetry, format version 2): named and
unnamed batches, the malformed ones, a subscriber that joins late, and the recorder writing a
4-joint arm's stream (config/exo4dof.yaml's fields) into an MCAP with that arm's schema, over
real zenoh sessions on tcp/127.0.0.1."""
from __future__ import annotations

import json
import struct
import time

import pytest
from mcap.reader import make_reader

from rtexo import fields
from rtexo.recording import read_run
from rtexo.telemetry import (KIND_STATE, KIND_TRUTH, NAMED, NAMES_EVERY, VERSION, BatchPublisher, ControllerTelemetry,
                             StreamDecoder, decode_batch, encode_batch, keys, open_session)
from rtexo_tools.recorder import Recorder, RotatingRecording
from test_telemetry_tools import free_port

# conftest: run once more after a failure during a host stall; the publishers are in-process
# (no loop on the 1 kHz schedule): off the realtime group of make test (two workers)
pytestmark = [pytest.mark.realtime, pytest.mark.off_schedule]

ROBOT = "exo4dof"
STATE4 = fields.state_fields(4, 3)          # config/exo4dof.yaml: 4 joints, 3 muscles
TRUTH4 = fields.truth_fields(4)
DT = 0.002


def sample(names, k: int) -> tuple:
    """Every field says which cycle it is: t = k dt, k, field j = (j+1) k / 1000."""
    ints = fields.int_fields(names)
    return tuple(k * DT if n == "t" else float(k) if n in ints else k * 1e-3 * (j + 1) for j, n in enumerate(names))


# ----------------------------------------------------------------------------------------------
# the format


def test_named_and_unnamed_batches_round_trip():
    rows = [sample(STATE4, k) for k in range(3)]
    named = encode_batch(KIND_STATE, 41, rows, STATE4)
    assert named[:2] == bytes([VERSION, KIND_STATE | NAMED])
    assert decode_batch(named) == (KIND_STATE, 41, rows, STATE4)
    unnamed = encode_batch(KIND_STATE, 44, rows, STATE4, named=False)
    # the batches between the named ones are the header and the doubles, as version 1's were
    assert len(unnamed) == 12 + 8 * len(STATE4) * 3 and unnamed[1] == KIND_STATE
    assert decode_batch(unnamed) == (KIND_STATE, 44, rows, None)        # its width from its length
    decoder = StreamDecoder(KIND_STATE)
    assert decoder.decode(unnamed).fields is None                        # before any names
    assert decoder.decode(named).fields == STATE4                        # 41..43: named
    assert decoder.decode(unnamed).fields == STATE4                      # 44..46 gets them
    truth = encode_batch(KIND_TRUTH, 0, [sample(TRUTH4, 0)], TRUTH4, named=False)
    assert decoder.decode(unnamed[:1] + bytes([KIND_STATE]) + truth[2:]).fields is None   # another width
    with pytest.raises(ValueError, match="a batch of kind 1, expected 0"):
        decoder.decode(truth)
    # the paper's fields by default, and an empty batch
    assert decode_batch(encode_batch(KIND_TRUTH, 7, [])) == (KIND_TRUTH, 7, [], fields.TRUTH_FIELDS)


def _named_payload(names_bytes: bytes, length: int | None = None, doubles: int = 1) -> bytes:
    n = len(names_bytes) if length is None else length
    return (struct.pack("<BBHQ", VERSION, KIND_STATE | NAMED, 1, 0) + struct.pack("<H", n) + names_bytes
            + struct.pack(f"<{doubles}d", *range(doubles)))


@pytest.mark.parametrize("payload, message", [
    (struct.pack("<BBHQ", VERSION, KIND_STATE | NAMED, 1, 0) + b"\x05", "shorter than its field names"),
    (_named_payload(b"t,k", length=200, doubles=0), "shorter than its field names"),
    (_named_payload(b"t,\xffk", doubles=2), "field names are not UTF-8"),
    (_named_payload(b"t,,k", doubles=3), "an empty field name"),
    (_named_payload(b"", doubles=1), "an empty field name"),
    (_named_payload(b"t,k", doubles=3), "length does not match its count"),
    (_named_payload(b"t,k", doubles=2)[:-3], "length does not match its count"),
    (struct.pack("<BBHQ", VERSION, KIND_STATE, 2, 0) + bytes(12), "length does not match its count"),
    (struct.pack("<BBHQ", 1, KIND_STATE, 0, 0), r"version 1, kind 0: not understood \(this rtexo reads version 2"),
    (struct.pack("<BBHQ", VERSION, 5 | NAMED, 0, 0), "kind 5: not understood"),
])
def test_malformed_batches_are_refused_in_one_line(payload, message):
    with pytest.raises(ValueError, match=message) as info:
        decode_batch(payload)
    assert "\n" not in str(info.value) and str(info.value).startswith("telemetry batch")


def test_field_names_that_would_not_survive_the_block_are_refused():
    for bad in (("t", "q,1"), ("t", ""), ("t", " q1"), ()):
        with pytest.raises(ValueError, match="telemetry fields"):
            encode_batch(KIND_STATE, 0, [], bad)
    with pytest.raises(ValueError, match="a sample has 3 values, the fields are 2"):
        encode_batch(KIND_STATE, 0, [(1.0, 2.0, 3.0)], ("t", "k"))


# ----------------------------------------------------------------------------------------------
# over zenoh


@pytest.fixture
def sessions():
    """A controller session listening on a free port of 127.0.0.1 and a tools session on it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    controller = open_session("controller", listen=[endpoint])
    tools = open_session("tools", connect=[endpoint])
    yield controller, tools
    tools.close()
    controller.close()


def _wait_matching(*publishers) -> None:
    deadline = time.monotonic() + 10
    while not all(p.matching_status.matching for p in publishers):
        assert time.monotonic() < deadline, "the subscriber never matched"
        time.sleep(0.01)


def _received(receiver, count: int, timeout: float = 10.0) -> list:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < count and time.monotonic() < deadline:
        sample_ = receiver.try_recv()
        if sample_ is None:
            time.sleep(0.002)
        else:
            got.append(sample_)
    return got


def test_a_late_subscriber_learns_the_names_within_names_every_batches(sessions):
    import zenoh
    controller, tools = sessions
    key = keys(ROBOT)["state"]
    subscriber = tools.declare_subscriber(key, zenoh.handlers.FifoChannel(1024))
    publisher = BatchPublisher(controller, key, KIND_STATE, batch=10, fields=STATE4, lossless=True)
    _wait_matching(publisher.pub)
    batches = 3 * NAMES_EVERY
    for k in range(10 * batches):
        publisher.add(sample(STATE4, k))
    payloads = [bytes(s.payload.to_bytes()) for s in _received(subscriber, batches)]
    assert len(payloads) == batches
    named = [i for i, p in enumerate(payloads) if p[1] & NAMED]
    assert named == [0, NAMES_EVERY, 2 * NAMES_EVERY]
    assert publisher.bytes == sum(map(len, payloads))
    for joined in range(1, NAMES_EVERY + 1):          # joined at batch `joined`: names at the next named one
        decoder = StreamDecoder(KIND_STATE)
        learned = next(i for i, p in enumerate(payloads[joined:], joined) if decoder.decode(p).fields)
        assert learned == NAMES_EVERY and learned - joined < NAMES_EVERY
        for p in payloads[learned + 1:]:
            batch = decoder.decode(p)
            assert batch.fields == STATE4
            assert batch.samples == [sample(STATE4, k) for k in range(batch.seq0, batch.seq0 + 10)]
    # a publisher that starts again (its numbering goes back) is unnamed until its names come
    again = BatchPublisher(controller, key, KIND_STATE, batch=10, fields=STATE4[:-1], lossless=True)
    _wait_matching(again.pub)
    for k in range(20):
        again.add(sample(STATE4[:-1], k))
    first, second = (decoder.decode(bytes(s.payload.to_bytes())) for s in _received(subscriber, 2))
    assert first.fields == STATE4[:-1] and second.fields == STATE4[:-1]


def _publish_arm(controller, tools, cycles: int) -> list:
    """A 4-joint controller (state, a timing message with its clock) and plant (truth), both
    from cycle 0, as the recorder's subscriber receives them: the zenoh samples. These tests
    publish in bursts, not at 1 kHz, and test the names, not the loss: their publishers are
    lossless (BLOCK; with DROP a busy host dropped 15 of 61 batches of a burst)."""
    import zenoh
    subscriber = tools.declare_subscriber(f"rtexo/{ROBOT}/**", zenoh.handlers.FifoChannel(4096))
    tele = ControllerTelemetry(controller, ROBOT, fields=STATE4, lossless=True)
    truth = BatchPublisher(controller, keys(ROBOT)["truth"], KIND_TRUTH, fields=TRUTH4, lossless=True)
    _wait_matching(tele.state.pub, truth.pub)
    tele.timing({"t": 0.0, "epoch_ns": 1_700_000_000 * 10**9, "run_k0": 0, "dt": DT})
    for k in range(cycles):
        tele.state.add(sample(STATE4, k))
        truth.add(sample(TRUTH4, k))
    return _received(subscriber, 1 + 2 * cycles // 10)


def _recorded(path) -> tuple[dict, dict]:
    """-> ({topic: schema field names}, {topic: seqs})"""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {c.topic: list(json.loads(summary.schemas[c.schema_id].data)["properties"])
                   for c in summary.channels.values()}
        seqs: dict = {}
        for _, channel, message in reader.iter_messages(topics=[f"rtexo/{ROBOT}/state", f"rtexo/{ROBOT}/plant/truth"]):
            seqs.setdefault(channel.topic, []).append(json.loads(message.data)["seq"])
    return schemas, seqs


def test_the_recorder_records_a_four_joint_stream_with_its_fields(sessions, tmp_path):
    samples = _publish_arm(*sessions, cycles=300)
    assert len(samples) == 61
    # joined late for the state: its first 3 batches are lost, the next 7 wait for the names
    # that come with batch 10; the truth from its first batch
    state_key = keys(ROBOT)["state"]
    state_batches = [i for i, s in enumerate(samples) if str(s.key_expr) == state_key]
    late = [s for i, s in enumerate(samples) if i not in state_batches[:3]]
    out = tmp_path / "rec.mcap"
    recording = RotatingRecording(out, ROBOT, {"mode": "record"})
    recorder = Recorder(recording, ROBOT)
    for s in late:
        recorder.take(s)
    recorder.finish()
    recording.close()
    stats = recorder.stats()
    assert stats["files"] == [str(out)] and stats["bad"] == 0 and stats["problems"] == []
    assert stats["fields"] == {"state": STATE4, "truth": TRUTH4} and stats["unnamed"] == {"state": 0, "truth": 0}
    assert stats["state"]["first_seq"] == 30 and stats["epoch_source"] == "controller"
    schemas, seqs = _recorded(out)
    assert schemas[f"rtexo/{ROBOT}/state"] == [*STATE4, "seq"]
    assert schemas[f"rtexo/{ROBOT}/plant/truth"] == [*TRUTH4, "seq"]
    assert seqs[f"rtexo/{ROBOT}/state"] == list(range(30, 300))          # the held batches too, in order
    assert seqs[f"rtexo/{ROBOT}/plant/truth"] == list(range(300))
    run = read_run(out)
    assert run.state_fields == STATE4 and run.truth_fields == TRUTH4
    assert run.state.tolist() == [list(sample(STATE4, k)) for k in range(30, 300)]
    assert run.truth_column("tau4").tolist() == [sample(TRUTH4, k)[TRUTH4.index("tau4")] for k in range(300)]


def test_batches_whose_names_never_come_are_counted_not_recorded(sessions, tmp_path):
    samples = _publish_arm(*sessions, cycles=100)        # 10 batches a stream: only the first named
    state_key = keys(ROBOT)["state"]
    first_state = next(i for i, s in enumerate(samples) if str(s.key_expr) == state_key)
    out = tmp_path / "rec.mcap"
    recording = RotatingRecording(out, ROBOT, {"mode": "record"})
    recorder = Recorder(recording, ROBOT)
    for i, s in enumerate(samples):
        if i != first_state:
            recorder.take(s)
    recorder.finish()
    recording.close()
    stats = recorder.stats()
    assert stats["unnamed"] == {"state": 90, "truth": 0} and stats["state"]["samples"] == 90
    assert stats["problems"] == [f"{state_key}: 90 samples came before their stream's field names (no batch "
                                 "naming them came): not recorded"]
    schemas, seqs = _recorded(out)
    assert f"rtexo/{ROBOT}/state" not in seqs and seqs[f"rtexo/{ROBOT}/plant/truth"] == list(range(100))
    # the state channel is opened with the fields the truth's 4 joints imply, not the paper's
    assert fields.joint_count(schemas[f"rtexo/{ROBOT}/state"]) == 4


def test_tail_shows_every_joint_of_the_stream():
    from rtexo_tools.tail import TailError, choose_fields, parse_fields
    assert choose_fields(KIND_STATE, None, STATE4) == ("t", "k", "q1", "q2", "q3", "q4", "qd1", "qd2", "qd3", "qd4",
                                                       "tau1", "tau2", "tau3", "tau4")
    assert choose_fields(KIND_STATE, None, fields.STATE_FIELDS) == ("t", "k", "q1", "q2", "qd1", "qd2", "tau1", "tau2")
    chosen = parse_fields(KIND_STATE, "t,q3,emg_status3")          # a 4-joint arm's, before its names came
    assert choose_fields(KIND_STATE, chosen, STATE4) == ("t", "q3", "emg_status3")
    with pytest.raises(TailError, match="the stream has no q3, emg_status3; its fields are t,k,q1,q2,dq1"):
        choose_fields(KIND_STATE, chosen, fields.STATE_FIELDS)


def test_a_run_writer_takes_fields_until_its_first_sample(tmp_path):
    from rtexo.recording import RecordingError, RunWriter
    with RunWriter(tmp_path / "a.mcap", {}, ROBOT) as writer:
        writer.add_event((0, "info", "before any sample"), 0.0)
        writer.set_fields(state_fields=STATE4, truth_fields=TRUTH4)
        writer.add_state(sample(STATE4, 0))
        with pytest.raises(RecordingError, match="rtexo/exo4dof/state: its channel is written with fields t,k,q1"):
            writer.set_fields(state_fields=fields.STATE_FIELDS)
    run = read_run(tmp_path / "a.mcap")             # the truth topic named though it has no sample
    assert run.state_fields == STATE4 and run.truth_fields == TRUTH4 and run.truth.shape == (0, len(TRUTH4))
