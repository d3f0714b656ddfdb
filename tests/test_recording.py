"""Recordings (SPEC section 7): MCAP with JSON schemas, bit-exact round trips, wall-clock
log_time, events as foxglove.Log, CSV export, files cut short by a killed recorder, and the export
command's errors; recordings of any number of joints and muscles (the reader goes by the file's
own field names), with the arm's URDF and its frames as foxglove.FrameTransforms."""
from __future__ import annotations

import json
import time

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from rtexo.fields import INT_FIELDS as STATE_INT_FIELDS
from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS
from rtexo.recording import INT_FIELDS
from rtexo.recording import (FRAME_TRANSFORMS_SCHEMA, LOG_SCHEMA, RecordingError, RobotDescription, RunWriter,
                             SampleLog, TruncatedRecordingError, count_sequence_gaps, description_topic,
                             event_topic, log_to_mcap, log_topic, read_meta, read_run, state_topic,
                             transforms_topic, truth_topic, write_run)
from rtexo.simulate import RunResult, simulate
from rtexo_tools.telemetry import main as telemetry

ROBOT = "paper2dof"
META = {"controller": "jsic", "config": "config/paper.yaml", "mode": "simulate"}


@pytest.fixture(scope="module")
def run(cfg):
    return simulate(cfg, "jsic", duration=0.5)


@pytest.fixture(scope="module")
def recording(run, tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    write_run(path, run, META, robot=ROBOT)
    return path


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def test_round_trip_is_bit_exact(run, recording):
    back = read_run(recording)
    cycles = run.state.shape[0]
    assert cycles >= 500                                  # 0.5 s RUNNING, then the graceful stop
    assert back.state.shape == run.state.shape == (cycles, len(STATE_FIELDS))
    assert back.truth.shape == run.truth.shape == (cycles, len(TRUTH_FIELDS))
    assert back.state.dtype == back.truth.dtype == np.float64
    for name in STATE_FIELDS:
        assert np.array_equal(back.column(name), run.column(name), equal_nan=True), name
    for name in TRUTH_FIELDS:
        assert np.array_equal(back.truth_column(name), run.truth_column(name), equal_nan=True), name
    assert np.array_equal(bits(back.state), bits(run.state))       # -0.0 and the last ulp too
    assert np.array_equal(bits(back.truth), bits(run.truth))
    assert back.controller == "jsic"
    assert back.wearer == run.wearer and back.wearer["model"] == "synthetic"
    assert back.counters == run.counters and back.wall_seconds == run.wall_seconds
    assert back.events == run.events and any("RUNNING" in text for _, _, text in back.events)


def test_meta_is_stored_as_one_json_string(recording):
    meta = read_meta(recording)
    assert meta["config"] == "config/paper.yaml" and meta["mode"] == "simulate"
    assert meta["robot"] == ROBOT and meta["controller"] == "jsic"
    with open(recording, "rb") as f:
        (record,) = [r for r in make_reader(f).iter_metadata() if r.name == "rtexo.run"]
    assert list(record.metadata) == ["json"]
    assert json.loads(record.metadata["json"]) == meta


def test_channels_carry_json_schemas_foxglove_can_use(run, recording):
    with open(recording, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    by_topic = {c.topic: c for c in summary.channels.values()}
    assert set(by_topic) == {state_topic(ROBOT), truth_topic(ROBOT), event_topic(ROBOT), log_topic(ROBOT),
                             description_topic(ROBOT), transforms_topic(ROBOT)}
    assert by_topic[state_topic(ROBOT)].topic == "rtexo/paper2dof/state"
    assert by_topic[truth_topic(ROBOT)].topic == "rtexo/paper2dof/plant/truth"
    for topic, names in ((state_topic(ROBOT), STATE_FIELDS), (truth_topic(ROBOT), TRUTH_FIELDS)):
        channel = by_topic[topic]
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        doc = json.loads(schema.data)
        assert doc["type"] == "object"
        assert list(doc["properties"]) == [*names, "seq"]
        for name in names:
            want = "integer" if name in INT_FIELDS else ["number", "null"]
            assert doc["properties"][name]["type"] == want, name
        assert summary.statistics.channel_message_counts[channel.id] == run.state.shape[0]
    events = by_topic[event_topic(ROBOT)]
    assert events.message_encoding == "json" and summary.schemas[events.schema_id].encoding == "jsonschema"
    assert list(json.loads(summary.schemas[events.schema_id].data)["properties"]) == ["k", "kind", "text", "seq"]
    log = by_topic[log_topic(ROBOT)]
    assert log.message_encoding == "json" and summary.schemas[log.schema_id].name == "foxglove.Log"
    assert json.loads(summary.schemas[log.schema_id].data)["required"] == ["timestamp", "level", "message",
                                                                           "name", "file", "line"]
    assert summary.statistics.channel_message_counts[log.id] == len(run.events)


def run_rows(path, topic=None) -> list:
    with open(path, "rb") as f:
        return [(m.log_time, m.publish_time, json.loads(m.data))
                for _, _, m in make_reader(f).iter_messages(topics=[topic or state_topic(ROBOT)])]


def test_messages_are_one_per_cycle_with_ints_as_ints_and_time_from_t(run, recording, cfg):
    messages = run_rows(recording)
    assert len(messages) == run.state.shape[0]
    log_time, publish_time, sample = messages[123]
    assert sample["seq"] == 123 and sample["k"] == run.column("k")[123] and sample["t"] == run.column("t")[123]
    # the wall clock at cycle 0, plus the network time of the sample's cycle (k counts from RUNNING)
    epoch, k0 = read_meta(recording)["epoch_ns"], run.counters["run_k0"]
    assert k0 > 0
    assert log_time == publish_time == epoch + round((123 + k0) * cfg.cycle.dt * 1e9)
    for name in STATE_INT_FIELDS:
        assert type(sample[name]) is int, name
    assert type(sample["q1"]) is float and sample["q1"] == run.column("q1")[123]


def test_log_time_is_the_wall_clock_in_ns_since_the_epoch(run, tmp_path):
    before = time.time_ns()
    write_run(tmp_path / "now.mcap", run, META)
    after = time.time_ns()
    epoch = read_meta(tmp_path / "now.mcap")["epoch_ns"]
    assert before <= epoch <= after                      # default: when the writer was made
    first = run_rows(tmp_path / "now.mcap")[0][0]
    assert 0 < first - epoch < 10 * 1e9                  # cycle run_k0, seconds after cycle 0


def test_state_and_truth_of_one_cycle_share_a_log_time(run, tmp_path, cfg):
    epoch = 1_700_000_000_123_456_789
    path = tmp_path / "epoch.mcap"
    write_run(path, run, META, robot=ROBOT, epoch_ns=epoch)
    assert read_meta(path)["epoch_ns"] == epoch
    state, truth = run_rows(path), run_rows(path, truth_topic(ROBOT))
    k0 = run.counters["run_k0"]
    for i in (0, 1, 250, len(state) - 1):
        assert truth[i][2]["k"] == state[i][2]["k"] + k0            # the same cycle ...
        assert state[i][0] == truth[i][0] == epoch + round(truth[i][2]["t"] * 1e9)   # ... the same time
    assert [m[0] for m in state] == sorted(m[0] for m in state)
    assert state[1][0] - state[0][0] == round(cfg.cycle.dt * 1e9)
    # written again from what it reads back (as a rehearsal does), a recording keeps its times
    again = tmp_path / "again.mcap"
    write_run(again, read_run(path), read_meta(path), robot=ROBOT)
    assert run_rows(again) == state


def test_events_are_also_foxglove_log_messages(run, tmp_path):
    epoch = 1_700_000_000_000_000_000
    path = tmp_path / "log.mcap"
    write_run(path, run, META, robot=ROBOT, epoch_ns=epoch)
    events, logs = run_rows(path, event_topic(ROBOT)), run_rows(path, log_topic(ROBOT))
    assert len(logs) == len(events) == len(run.events) >= 4
    for (log_time, publish_time, log), (event_time, _, event) in zip(logs, events):
        jsonschema.validate(log, LOG_SCHEMA)
        assert log_time == publish_time == event_time
        assert log["timestamp"] == {"sec": log_time // 10**9, "nsec": log_time % 10**9}
        assert log["level"] == {"state": 2, "event": 2, "warning": 3, "fault": 4}[event["kind"]]
        assert event["text"] in log["message"] and f"cycle {event['k']}" in log["message"]
    running = next(i for i, (_, _, e) in enumerate(events) if e["text"].startswith("ENABLING -> RUNNING"))
    assert logs[running][0] == run_rows(path)[0][0]     # RUNNING began in the first sample's cycle
    assert all(e[0] < logs[running][0] for e in logs[:running])


def test_non_finite_floats_are_null_and_read_back_as_nan(run, tmp_path):
    state = run.state.copy()
    state[7, STATE_FIELDS.index("u1")] = np.nan
    state[8, STATE_FIELDS.index("u2")] = np.inf
    state[9, STATE_FIELDS.index("q1")] = -0.0
    path = tmp_path / "odd.mcap"
    write_run(path, RunResult("jsic", state, run.truth), {})
    with open(path, "rb") as f:
        payloads = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[state_topic(ROBOT)])]
    assert payloads[7]["u1"] is None and payloads[8]["u2"] is None
    back = read_run(path).state
    assert np.isnan(back[7, STATE_FIELDS.index("u1")]) and np.isnan(back[8, STATE_FIELDS.index("u2")])
    assert np.signbit(back[9, STATE_FIELDS.index("q1")])
    state[8, STATE_FIELDS.index("u2")] = np.nan                  # JSON has no infinity
    assert np.array_equal(back, state, equal_nan=True)


def test_csv_export_has_the_spec_header_and_exact_values(run, recording, tmp_path):
    out = tmp_path / "run.csv"
    assert telemetry(["export", str(recording), "--csv", str(out)]) == 0
    lines = out.read_text(encoding="ascii").splitlines()
    assert lines[0] == ",".join(STATE_FIELDS)
    assert lines[0].startswith("t,k,q1,q2,dq1,dq2,qd1,qd2,dqd1,dqd2,ddqd1,ddqd2,qe1,qe2,dqe1,dqe2,"
                               "ddqe1,ddqe2,xi1,xi2,dxi1,dxi2,tau_e1,tau_e2,u1,u2,tau1,tau2")
    assert len(lines) == 1 + run.state.shape[0]
    cells = [line.split(",") for line in lines[1:]]
    k = STATE_FIELDS.index("k")
    assert cells[42][k] == str(int(run.column("k")[42])) == "42"      # integers without ".0"
    parsed = np.array([[float(c) for c in row] for row in cells])
    assert np.array_equal(bits(parsed), bits(run.state))


def test_truth_export_and_identical_bytes_for_identical_recordings(run, recording, tmp_path):
    first, second = tmp_path / "a.csv", tmp_path / "b.csv"
    assert telemetry(["export", str(recording), "--csv", str(first)]) == 0
    again = tmp_path / "again.mcap"
    write_run(again, run, META, robot=ROBOT)
    assert telemetry(["export", str(again), "--csv", str(second)]) == 0
    assert first.read_bytes() == second.read_bytes()
    truth = tmp_path / "truth.csv"
    assert telemetry(["export", str(recording), "--truth", "--csv", str(truth)]) == 0
    lines = truth.read_text().splitlines()
    assert lines[0] == ",".join(TRUTH_FIELDS) and len(lines) == 1 + run.truth.shape[0]
    assert np.array_equal(np.array([[float(c) for c in line.split(",")] for line in lines[1:]]), run.truth)


@pytest.fixture(scope="module")
def truncated(run, tmp_path_factory):
    """A recording in small chunks, cut at half its bytes, like a recorder killed mid-run."""
    folder = tmp_path_factory.mktemp("cut")
    whole = folder / "whole.mcap"
    write_run(whole, run, META, robot=ROBOT, chunk_bytes=32 * 1024)
    data = whole.read_bytes()
    cut = folder / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    return cut


def test_a_truncated_recording_is_refused_by_default_with_what_is_left(run, truncated):
    with pytest.raises(TruncatedRecordingError) as caught:
        read_run(truncated)
    message = str(caught.value)
    assert str(truncated) in message and "truncated" in message and "not closed cleanly" in message
    assert 0 < caught.value.readable_state_samples < run.state.shape[0]
    assert f"{caught.value.readable_state_samples} state samples" in message


def test_a_truncated_recording_reads_up_to_its_last_complete_chunk(run, truncated):
    with pytest.raises(TruncatedRecordingError) as caught:
        read_run(truncated)
    part = read_run(truncated, allow_truncated=True)
    n = part.state.shape[0]
    assert n == caught.value.readable_state_samples
    cycles = run.state.shape[0]
    assert 0.3 * cycles < n < 0.7 * cycles              # about half, whole chunks only
    assert np.array_equal(bits(part.state), bits(run.state[:n]))
    m = part.truth.shape[0]
    assert abs(m - n) <= 1 and np.array_equal(part.truth, run.truth[:m])
    assert read_meta(truncated)["controller"] == "jsic"             # meta is written first


def test_export_of_a_truncated_recording_needs_allow_truncated(truncated, tmp_path, capsys):
    out = tmp_path / "part.csv"
    assert telemetry(["export", str(truncated), "--csv", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtexo-telemetry: error: ") and "--allow-truncated" in err and not out.exists()
    assert telemetry(["export", str(truncated), "--allow-truncated", "--csv", str(out)]) == 0
    assert "warning" in capsys.readouterr().err
    n = read_run(truncated, allow_truncated=True).state.shape[0]
    assert len(out.read_text().splitlines()) == 1 + n


def test_a_live_recording_is_readable_up_to_its_last_complete_chunk(run, tmp_path):
    # the writer stays open, as a recorder does until it is killed: complete chunks are on disk
    path = tmp_path / "live.mcap"
    writer = RunWriter(path, META, ROBOT, chunk_bytes=16 * 1024)
    for state, truth in zip(run.state.tolist(), run.truth.tolist()):
        writer.add_state(state)
        writer.add_truth(truth)
    cycles = run.state.shape[0]
    try:
        part = read_run(path, allow_truncated=True)
        # only the chunk being filled is missing: 16 KiB hold about 14 cycles of ~1.1 kB each
        assert cycles - 30 <= part.state.shape[0] < cycles
        assert np.array_equal(part.state, run.state[: part.state.shape[0]])
    finally:
        writer.close()
    assert read_run(path).state.shape[0] == cycles


def test_sequence_gaps_count_lost_samples(run, tmp_path):
    path = tmp_path / "gaps.mcap"
    lost = {10, 11, 57}
    with RunWriter(path, META, ROBOT) as writer:
        for seq, state in enumerate(run.state.tolist()[:100]):
            if seq not in lost:
                writer.add_state(state, seq=seq)
    assert count_sequence_gaps(path) == 3
    assert read_run(path).state.shape[0] == 97


def test_no_gaps_in_a_complete_run(recording):
    assert count_sequence_gaps(recording) == 0


def test_a_sample_of_the_wrong_width_is_refused(tmp_path):
    with RunWriter(tmp_path / "w.mcap", META, ROBOT) as writer:
        with pytest.raises(ValueError, match=f"rtexo/paper2dof/state: a sample has {len(STATE_FIELDS)} values"):
            writer.add_state((0.0, 1))


@pytest.mark.parametrize("make, problem", [
    (lambda p: None, "no such file"),
    (lambda p: p.write_text("t,k\n0.0,0\n"), "not an MCAP file"),
    (lambda p: p.write_bytes(b""), "not an MCAP file"),
])
def test_unreadable_files_raise_recording_error_naming_them(tmp_path, make, problem):
    path = tmp_path / "run.mcap"
    make(path)
    with pytest.raises(RecordingError, match=problem) as caught:
        read_run(path)
    assert str(path) in str(caught.value)
    with pytest.raises(RecordingError, match=problem):
        read_meta(path)


def test_export_errors_are_one_line_and_exit_2(recording, tmp_path, capsys):
    missing = tmp_path / "missing.mcap"
    assert telemetry(["export", str(missing), "--csv", str(tmp_path / "out.csv")]) == 2
    err = capsys.readouterr().err
    assert err == f"rtexo-telemetry: error: {missing}: no such file\n"
    not_mcap = tmp_path / "notes.txt"
    not_mcap.write_text("hello\n")
    assert telemetry(["export", str(not_mcap), "--csv", str(tmp_path / "out.csv")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert telemetry(["export", str(recording), "--csv", str(tmp_path / "no" / "such" / "dir.csv")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtexo-telemetry: error: --csv ") and "cannot write" in err
    assert "Traceback" not in err


def test_help_teaches_with_examples(capsys):
    assert telemetry(["--help"]) == 0
    out = capsys.readouterr().out
    assert "rtexo-telemetry export out/simulate/run.mcap --csv run.csv" in out
    assert "export" in out and "report" in out and "plot" in out
    assert telemetry(["export"]) == 2
    assert "RUN.mcap" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# any number of joints and muscles; the arm for Foxglove's 3D panel

EXO = "exo4dof"


@pytest.fixture(scope="module")
def exo_run():
    from pathlib import Path

    from rtexo.config import load_config
    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "exo4dof.yaml")
    return cfg, simulate(cfg, "jsic", duration=0.3)


@pytest.fixture(scope="module")
def exo_recording(exo_run, tmp_path_factory):
    cfg, run = exo_run
    path = tmp_path_factory.mktemp("exo") / "run.mcap"
    write_run(path, run, {"controller": "jsic", "config": cfg.source, "dt": cfg.cycle.dt}, robot=EXO)
    return path


def _frames_at(transforms: list[dict], root: str) -> dict:
    """Each frame's pose in the root frame, composed from parent -> child transforms."""
    import pinocchio as pin
    edges = {t["child_frame_id"]: (t["parent_frame_id"], pin.SE3(
        pin.Quaternion(t["rotation"]["w"], t["rotation"]["x"], t["rotation"]["y"], t["rotation"]["z"]).matrix(),
        np.array([t["translation"][a] for a in "xyz"]))) for t in transforms}
    poses = {root: pin.SE3.Identity()}
    while len(poses) < len(edges) + 1:
        for child, (parent, pose) in edges.items():
            if parent in poses and child not in poses:
                poses[child] = poses[parent] * pose
    return poses


def test_a_recording_of_four_joints_and_three_muscles_reads_back_with_its_own_fields(exo_run, exo_recording):
    _, run = exo_run
    assert run.state_fields != STATE_FIELDS and "q4" in run.state_fields and "emg_status3" in run.state_fields
    back = read_run(exo_recording)
    assert back.state_fields == run.state_fields and back.truth_fields == run.truth_fields
    assert np.array_equal(bits(back.state), bits(run.state)) and np.array_equal(bits(back.truth), bits(run.truth))
    with open(exo_recording, "rb") as f:
        summary = make_reader(f).get_summary()
    state = next(c for c in summary.channels.values() if c.topic == state_topic(EXO))
    doc = json.loads(summary.schemas[state.schema_id].data)
    assert list(doc["properties"]) == [*run.state_fields, "seq"]
    assert doc["properties"]["emg_status3"]["type"] == "integer" and doc["properties"]["q4"]["type"] != "integer"


def test_the_urdf_and_the_frames_are_in_the_recording(exo_run, exo_recording):
    """The mcap reader finds the URDF (attachment, and the topic Foxglove's URDF layer reads) and
    foxglove.FrameTransforms at 50 Hz that put the hand where the model's kinematics does."""
    from rtexo.dynamics import UrdfModel
    cfg, run = exo_run
    urdf = cfg.robot.model.urdf_path()
    text = open(urdf, encoding="utf-8").read()
    with open(exo_recording, "rb") as f:
        reader = make_reader(f)
        (attachment,) = list(reader.iter_attachments())
        f.seek(0)
        (description,) = [m for m in make_reader(f).iter_metadata() if m.name == "rtexo.robot_description"]
        f.seek(0)
        (urdf_message,) = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(
            topics=[description_topic(EXO)])]
        f.seek(0)
        poses = [(m.log_time, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages(
            topics=[transforms_topic(EXO)])]
    assert attachment.name == "exo4dof.urdf" and attachment.media_type == "application/xml"
    assert attachment.data.decode() == text and urdf_message["data"] == text
    assert json.loads(description.metadata["joints"]) == list(cfg.joint_names)
    samples = run.state.shape[0]
    assert len(poses) == -(-samples // 10)              # 500 Hz samples, 50 Hz poses: every 10th
    assert poses[1][0] - poses[0][0] == 20_000_000
    for _, message in poses:
        jsonschema.validate(message, FRAME_TRANSFORMS_SCHEMA)
    first = poses[0][1]["transforms"]
    assert {t["child_frame_id"] for t in first} >= {"handle", "human_forearm", "flexion_link", "forearm"}
    assert len(poses[1][1]["transforms"]) == 4                     # the movable joints only, after the first
    model = UrdfModel(urdf, cfg.joint_names, "handle")
    static = [t for t in first if t["child_frame_id"] not in {"flexion_link", "abduction_link", "upper_arm",
                                                              "forearm"}]
    for i in (0, 7, len(poses) - 1):
        stamp, message = poses[i]
        q = [run.state[10 * i, run.state_fields.index(f"q{j + 1}")] for j in range(4)]
        hand = _frames_at([*static, *message["transforms"]], "base_link")["handle"].translation
        assert np.abs(hand - model.forward_kinematics(q)).max() < 1e-5      # the transforms' 1e-6 rounding


def test_the_exoskeletons_layout_shows_what_its_recording_holds(exo_run, exo_recording):
    """config/foxglove/exo4dof.json against a real 4-DOF recording, read with the mcap reader:
    every plotted path is a number in the latest message of its topic, the URDF layer's topic
    holds the URDF (std_msgs/String's shape), and the 3D panel follows a frame the transforms name."""
    from pathlib import Path
    cfg, _ = exo_run
    exo = json.loads((Path(__file__).resolve().parents[1] / "config" / "foxglove" / "exo4dof.json").read_text())
    with open(exo_recording, "rb") as f:
        latest = {channel.topic: json.loads(message.data) for _, channel, message in make_reader(f).iter_messages()}
        f.seek(0)
        frames = set()
        for _, _, m in make_reader(f).iter_messages(topics=[transforms_topic(EXO)]):
            for t in json.loads(m.data)["transforms"]:
                frames |= {t["parent_frame_id"], t["child_frame_id"]}
    plotted = 0
    for pid, panel in exo["configById"].items():
        for series in panel.get("paths", ()):
            try:
                float(series["value"])                      # a bound: a horizontal line
                continue
            except ValueError:
                pass
            topic, path = series["value"].split(".", 1)
            if topic.endswith("/timing"):
                continue                                   # the live view's and rtexo-telemetry record's
            node = latest[topic]
            for part in path.split("."):
                node = node[part]                          # a KeyError names a path the data lacks
            assert isinstance(node, (int, float)), (pid, series["value"])
            plotted += 1
    assert plotted >= 4 + 4 + 4 + 3                        # tau_e with truth, xi, tau and Fig. 4, at least
    arm = exo["configById"]["3D!arm"]
    (layer,) = [layer for layer in arm["layers"].values() if layer["layerId"] == "foxglove.Urdf"]
    assert latest[layer["topic"]]["data"] == open(cfg.robot.model.urdf_path(), encoding="utf-8").read()
    assert arm["followTf"] in frames and set(arm["topics"]) == {transforms_topic(EXO)}


def test_the_paper_recording_grows_little_with_its_arm(run, tmp_path):
    plain, drawn = tmp_path / "plain.mcap", tmp_path / "drawn.mcap"
    write_run(plain, run, {"controller": "jsic"}, robot=ROBOT)          # no config named: no description
    write_run(drawn, run, META, robot=ROBOT)
    with open(plain, "rb") as f:
        assert transforms_topic(ROBOT) not in {c.topic for c in make_reader(f).get_summary().channels.values()}
    # the URDF once uncompressed (the attachment) and once in a chunk, then about 60 bytes a pose
    # (compressed): +118 kB (+1.0 %) over the 36 s run, measured; here 0.5 s
    urdf = len(RobotDescription.of(load_config_paper()).urdf)
    poses = -(-run.state.shape[0] // 20)
    extra = drawn.stat().st_size - plain.stat().st_size
    assert 0 < extra < 2 * urdf + 4096 + 100 * poses, (extra, urdf, poses)


def test_a_sample_log_of_any_width_becomes_a_recording_with_its_fields(exo_run, tmp_path):
    cfg, run = exo_run
    log = SampleLog(tmp_path / "run.samples", run.state_fields)
    for sample in run.state.tolist():
        log.add(sample)
    log.add_event((3, "state", "ENABLING -> RUNNING"))
    log.close()
    target = tmp_path / "run.mcap"
    meta = {"controller": "jsic", "config": cfg.source, "counters": run.counters, "dt": cfg.cycle.dt}
    assert log_to_mcap(tmp_path / "run.samples", target, meta, EXO) == run.state.shape[0]
    back = read_run(target)
    assert back.state_fields == run.state_fields and np.array_equal(bits(back.state), bits(run.state))
    assert back.truth.shape == (0, len(back.truth_fields)) and "drive4_state" in back.truth_fields
    assert back.events == [(3, "state", "ENABLING -> RUNNING")]


def test_a_description_that_does_not_fit_the_samples_is_refused(exo_run, tmp_path):
    cfg, run = exo_run
    paper = RobotDescription.of(load_config_paper())
    with pytest.raises(RecordingError, match="turns 2 joints, the samples have 4"):
        RunWriter(tmp_path / "x.mcap", {}, EXO, state_fields=run.state_fields, truth_fields=run.truth_fields,
                  description=paper)


def load_config_paper():
    from rtexo.config import load_config
    return load_config()
