"""Run recordings (SPEC section 7): MCAP files of JSON messages with JSON schemas, so they open in
Foxglove.

One message per control cycle on ``rtexo/<robot>/state`` (the run's state fields plus ``seq``:
rtexo.fields for its joints and muscles, STATE_FIELDS for the paper's) and on
``rtexo/<robot>/plant/truth`` (its truth fields plus ``seq``), each channel's JSON schema naming
its fields in order, which is what the reader goes by; the controller's
events (k, kind, text) on ``rtexo/<robot>/event`` and, for Foxglove's Log panel, once more as
``foxglove.Log`` on ``rtexo/<robot>/log``; a live recording (rtexo-telemetry record) also holds
the 1 Hz loop statistics on ``rtexo/<robot>/timing`` (add_json_channel / add_json, read back with
read_json_messages); the run's description in a metadata record ``rtexo.run`` holding
``{"json": json.dumps(meta)}``. With the robot's description (RobotDescription: the URDF and the
joints q_i turns), the URDF goes in as an attachment and as one std_msgs/String-shaped message on
``rtexo/<robot>/robot_description`` (Foxglove's 3D panel: a URDF layer with that topic as its
source), and ``rtexo/<robot>/transforms`` carries foxglove.FrameTransforms of the arm: the fixed
joints once, the movable ones at the measured q, at TRANSFORMS_HZ.

Time: every message's ``log_time`` (and ``publish_time``) is the wall clock in ns since the Unix
epoch, so a recording lines up with video and other logs: ``epoch_ns`` (the wall clock at the
network's cycle 0, the controller's first SYNC; stored in the meta) plus the network time of the
message's cycle. The plant's truth carries that time as its ``t`` (k * dt); a state sample's t and
k count from the cycle RUNNING began, ``run_k0`` cycles later, so its network time is
(k + run_k0) * dt, and the truth and the state of one cycle share one log_time. The cycle time t
and k stay fields of every sample.

Floats are written as the shortest text that parses back to the same double (non-finite ones as
null), so reading a recording gives back the simulation's arrays bit for bit.

Chunks are zstd-compressed and handed to the operating system as soon as they are complete, so a
recorder that is killed mid-run leaves a file readable up to its last complete chunk
(``read_run(path, allow_truncated=True)``).
"""
from __future__ import annotations

import functools
import json
import os
import struct
import time
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Sequence

import msgspec
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import CompressionType, Writer

from rtexo import __version__, fields
from rtexo.fields import INT_FIELDS as _STATE_INT_FIELDS
from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS, TRUTH_INT_FIELDS
from rtexo.results import RunResult

INT_FIELDS = _STATE_INT_FIELDS | TRUTH_INT_FIELDS

META_RECORD = "rtexo.run"
DESCRIPTION_RECORD = "rtexo.robot_description"
TRANSFORMS_HZ = 50.0          # the arm's pose in the 3D panel: smooth to the eye, 2 % of the samples
CHUNK_BYTES = 1 << 20
MCAP_MAGIC = b"\x89MCAP0\r\n"


def state_topic(robot: str) -> str:
    return f"rtexo/{robot}/state"


def truth_topic(robot: str) -> str:
    return f"rtexo/{robot}/plant/truth"


def event_topic(robot: str) -> str:
    return f"rtexo/{robot}/event"


def timing_topic(robot: str) -> str:
    return f"rtexo/{robot}/timing"


def log_topic(robot: str) -> str:
    """The events as foxglove.Log messages, for Foxglove's Log panel."""
    return f"rtexo/{robot}/log"


def description_topic(robot: str) -> str:
    """The URDF, for the 3D panel's URDF layer (source: topic)."""
    return f"rtexo/{robot}/robot_description"


def transforms_topic(robot: str) -> str:
    """The arm's frames as foxglove.FrameTransforms."""
    return f"rtexo/{robot}/transforms"


class RecordingError(ValueError):
    """A recording that cannot be written or read; str() names the file and the problem."""


class TruncatedRecordingError(RecordingError):
    """A recording that ends before its footer (the recorder was not closed cleanly)."""

    def __init__(self, message: str, readable_state_samples: int):
        super().__init__(message)
        self.readable_state_samples = readable_state_samples


# ----------------------------------------------------------------------------------------------
# writing


def _json_schema(title: str, description: str, names: Sequence[str]) -> dict:
    integers = fields.int_fields(names)
    properties = {name: {"type": "integer"} if name in integers else {"type": ["number", "null"]}
                  for name in names}
    properties["seq"] = {"type": "integer", "description": "sequence number; a gap is a lost sample"}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": [*names, "seq"],
    }


def state_schema(names: Sequence[str] = STATE_FIELDS) -> dict:
    """The state topic's JSON schema for these fields (rtexo.fields.state_fields)."""
    return _json_schema("rtexo.StateSample", "Controller state sample of one cycle (SPEC section 7); "
                        "null is a non-finite number.", names)


def truth_schema(names: Sequence[str] = TRUTH_FIELDS) -> dict:
    """The truth topic's JSON schema for these fields (rtexo.fields.truth_fields)."""
    return _json_schema("rtexo.PlantTruth", "Plant ground truth of one cycle; null is a non-finite number.", names)


STATE_SCHEMA = state_schema()          # the paper's two joints and two muscles
TRUTH_SCHEMA = truth_schema()

EVENT_SCHEMA = json.dumps({
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "rtexo.Event",
    "description": "A controller event: a state transition, fault or warning, at controller cycle k "
                   "(counted from the controller's start, not from RUNNING as the samples' k is).",
    "type": "object",
    "properties": {"k": {"type": "integer"}, "kind": {"type": "string"}, "text": {"type": "string"},
                   "seq": {"type": "integer"}},
    "required": ["k", "kind", "text", "seq"],
}, indent=1).encode()


# Foxglove's well-known schema foxglove.Log (its JSON schema, as the Foxglove SDK generates it)
LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "description": "Timestamp of log message",
                      "properties": {"sec": {"type": "integer", "minimum": 0},
                                     "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
        "level": {"title": "foxglove.LogLevel", "description": "Log level", "oneOf": [
            {"title": "UNKNOWN", "const": 0}, {"title": "DEBUG", "const": 1}, {"title": "INFO", "const": 2},
            {"title": "WARNING", "const": 3}, {"title": "ERROR", "const": 4}, {"title": "FATAL", "const": 5}]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}
# the controller's event kinds (rtexo.supervisor) as foxglove.LogLevel: a FAULT is an error, as in the
# journal (rtexo.logs); the latched fault is not FATAL to the process, which stops gracefully
LOG_LEVELS = {"event": 2, "state": 2, "warning": 3, "fault": 4}


def log_message(event: tuple[int, str, str], stamp_ns: int, name: str = "controller") -> dict:
    """A controller event ``(k, kind, text)`` as a foxglove.Log message stamped ``stamp_ns``
    (wall clock, ns since the Unix epoch). There is no source location: file "" and line 0."""
    k, kind, text = event
    return {"timestamp": {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000},
            "level": LOG_LEVELS.get(kind, 2), "message": f"{kind}: {text} (cycle {k})",
            "name": name, "file": "", "line": 0}


# Foxglove's well-known foxglove.FrameTransforms, the structure of its published JSON schema
# (schemas/jsonschema/FrameTransforms.json of foxglove-sdk), descriptions shortened
_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_XYZ = {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}
FRAME_TRANSFORMS_SCHEMA = {
    "title": "foxglove.FrameTransforms",
    "description": "An array of FrameTransform messages",
    "type": "object",
    "properties": {"transforms": {"type": "array", "description": "Array of transforms", "items": {
        "title": "foxglove.FrameTransform",
        "description": "A transform between two reference frames in 3D space (the child frame in the parent's)",
        "type": "object",
        "properties": {
            "timestamp": {**_TIME, "description": "Timestamp of transform"},
            "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
            "child_frame_id": {"type": "string", "description": "Name of the child frame"},
            "translation": {"title": "foxglove.Vector3", "type": "object", "properties": _XYZ,
                            "required": ["x", "y", "z"], "description": "Translation component of the transform"},
            "rotation": {"title": "foxglove.Quaternion", "type": "object",
                         "properties": {**_XYZ, "w": {"type": "number"}}, "required": ["x", "y", "z", "w"],
                         "description": "Rotation component of the transform"}},
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]}}},
    "required": ["transforms"],
}
# the shape of ROS's std_msgs/String, which the 3D panel's URDF layer reads from a topic
STRING_SCHEMA = {"title": "std_msgs/String", "description": "The robot's URDF (robot_description)",
                 "type": "object", "properties": {"data": {"type": "string"}}, "required": ["data"]}


@dataclass(frozen=True)
class RobotDescription:
    """The arm of a recording, for Foxglove's 3D panel: the URDF (``urdf``, its text, and
    ``name``, the file's name) and the URDF joint each q_i of the samples turns (``joints``)."""
    urdf: str
    name: str
    joints: tuple[str, ...]

    @classmethod
    def from_file(cls, path: str | os.PathLike, joints: Sequence[str]) -> "RobotDescription":
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise RecordingError(f"{path}: cannot read the URDF ({exc})") from None
        return cls(text, path.name, tuple(joints))

    @classmethod
    def of(cls, cfg) -> "RobotDescription":
        """The configured arm: a URDF model's file; the closed form's is the paper's arm,
        config/urdf/paper2dof.urdf, whose joints q1, q2 turn in order."""
        model = cfg.robot.model
        if model.tag == "urdf":
            return cls.from_file(model.urdf_path(), cfg.joint_names)
        from rtexo import resources
        return cls.from_file(resources.config_path("urdf", "paper2dof.urdf"), ("shoulder", "elbow"))

    @classmethod
    def from_meta(cls, meta: dict) -> "RobotDescription | None":
        """The arm of the config a run's meta names (``meta["config"]``), if it can be read."""
        from rtexo.config import ConfigError, load_config
        source = meta.get("config")
        if not source:
            return None
        try:
            return cls.of(load_config(source))
        except (ConfigError, RecordingError):
            return None

    def frames(self):
        """Its joints' transforms (rtexo.dynamics.urdf.UrdfFrames); ModelError if it has none."""
        from rtexo.dynamics.urdf import UrdfFrames
        return UrdfFrames(self.name, self.joints, text=self.urdf)


TIMING_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "rtexo.Timing",
    "description": "The controller's loop statistics over the last window (about 1 s): period, "
                   "latency and compute percentiles in microseconds, overruns, skipped and stale "
                   "cycles, frame counts, the cost of publishing; t is the run time it was sent at.",
    "type": "object",
    "properties": {"t": {"type": "number"}, "seq": {"type": "integer"}},
    "required": ["seq"],
    "additionalProperties": True,
}


def _numpy_scalar(value):
    """msgspec encodes Python numbers only; numpy scalars become their Python equal."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot record a value of type {type(value).__name__}")


class _Channel:
    """One sample topic: its channel id, field names (``seq`` last) and the integer fields. The
    channel is registered with its first message (or at the file's close), so its fields can
    still change until then: a recorder learns them from the stream (rtexo.telemetry)."""

    def __init__(self, writer: Writer, topic: str, schema_of, names: Sequence[str]):
        self._writer, self.topic, self._schema_of = writer, topic, schema_of
        self._id: int | None = None
        self.count = 0
        self.rename(names)

    def rename(self, names: Sequence[str]) -> None:
        if self._id is not None:
            raise RecordingError(f"{self.topic}: its channel is written with fields {','.join(self.names[:-1])}; "
                                 "they cannot change")
        self.names = (*names, "seq")
        integers = fields.int_fields(names)
        self.int_names = tuple(n for n in names if n in integers)

    @property
    def written(self) -> bool:
        return self._id is not None

    @property
    def id(self) -> int:
        return self.register()

    def register(self) -> int:
        if self._id is None:
            schema = self._schema_of(self.names[:-1])
            schema_id = self._writer.register_schema(schema["title"], "jsonschema",
                                                     json.dumps(schema, indent=1).encode())
            self._id = self._writer.register_channel(self.topic, "json", schema_id)
        return self._id


class _ChunkFlushingFile:
    """An unbuffered file for mcap's Writer, which emits each finished chunk in one write: nothing
    complete is ever left in a process buffer when the recorder is killed."""

    def __init__(self, path: Path):
        self._file = open(path, "wb", buffering=0)

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            view = view[self._file.write(view):]
        return len(data)

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._file.close()


class RunWriter:
    """Streams one run into an MCAP file: ``add_state`` / ``add_truth`` per cycle and
    ``add_event`` per controller event, then ``close``.

    ``epoch_ns``: the wall clock (ns since the Unix epoch) at the network's cycle 0, the origin of
    every log_time (default: now, when the writer is created). ``run_k0`` and ``dt``: the network
    cycle where the state samples' t = 0 and the cycle period, which put a state sample at its
    network time; without ``dt`` a state sample is stamped at its own t (a recorder that does not
    know run_k0). ``meta`` is written first (with ``robot`` added unless present, and
    ``epoch_ns``), so even a file cut short says what run it holds. ``state_fields`` and
    ``truth_fields``: the samples' fields (rtexo.fields; default the paper's). ``description``:
    the arm (RobotDescription), recorded with its frames, which follow the q of the state samples
    (``pose_from="truth"``: of the truth, for a plant's recording) at ``transforms_hz``. Use as a
    context manager; the file is closed properly on an exception too.
    """

    def __init__(self, path: str | os.PathLike, meta: dict, robot: str = "paper2dof", *,
                 chunk_bytes: int = CHUNK_BYTES, epoch_ns: int | None = None, run_k0: int = 0,
                 dt: float | None = None, state_fields: Sequence[str] = STATE_FIELDS,
                 truth_fields: Sequence[str] = TRUTH_FIELDS, description: RobotDescription | None = None,
                 pose_from: str = "state", transforms_hz: float = TRANSFORMS_HZ):
        self.path = Path(path)
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        self.run_k0, self.dt = int(run_k0 or 0), dt
        self._run_t0 = self.run_k0 * dt if dt else 0.0      # network time of the samples' t = 0
        try:
            self._file = _ChunkFlushingFile(self.path)
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create the recording ({exc.strerror})") from None
        self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(library=f"rtexo {__version__}")
        meta = {"robot": robot, **meta, "epoch_ns": self.epoch_ns}
        self._writer.add_metadata(META_RECORD, {"json": json.dumps(meta, default=str)})
        self._state = _Channel(self._writer, state_topic(robot), state_schema, state_fields)
        self._truth = _Channel(self._writer, truth_topic(robot), truth_schema, truth_fields)
        schema_id = self._writer.register_schema("rtexo.Event", "jsonschema", EVENT_SCHEMA)
        self._event_channel = self._writer.register_channel(event_topic(robot), "json", schema_id)
        schema_id = self._writer.register_schema(LOG_SCHEMA["title"], "jsonschema", json.dumps(LOG_SCHEMA).encode())
        self._log_channel = self._writer.register_channel(log_topic(robot), "json", schema_id)
        self._events = 0
        self._json_counts: dict[int, int] = {}
        self._encode = msgspec.json.Encoder(enc_hook=_numpy_scalar).encode
        self._closed = False
        self._pose = None
        if description is not None:
            self._describe(robot, description, state_fields if pose_from == "state" else truth_fields,
                           transforms_hz)
            self._pose_channel = self._state if pose_from == "state" else self._truth

    def _describe(self, robot: str, d: RobotDescription, names: Sequence[str], hz: float) -> None:
        """The URDF (attachment, metadata, topic) and the transforms channel; the fixed joints'
        transforms go out with the first pose."""
        from rtexo.dynamics.base import ModelError
        try:
            frames = d.frames()
        except ModelError as exc:
            raise RecordingError(f"{self.path}: the robot description {d.name} cannot be drawn ({exc})") from None
        if len(d.joints) != fields.joint_count(names):
            raise RecordingError(f"{self.path}: the robot description turns {len(d.joints)} joints, the samples "
                                 f"have {fields.joint_count(names)}")
        data = d.urdf.encode()
        w, e = self._writer, self.epoch_ns
        w.add_attachment(create_time=e, log_time=e, name=d.name, media_type="application/xml", data=data)
        w.add_metadata(DESCRIPTION_RECORD, {"urdf": d.name, "joints": json.dumps(list(d.joints)),
                                            "root": frames.root, "transforms": transforms_topic(robot)})
        schema_id = w.register_schema(STRING_SCHEMA["title"], "jsonschema", json.dumps(STRING_SCHEMA).encode())
        channel = w.register_channel(description_topic(robot), "json", schema_id)
        w.add_message(channel, e, self._encode({"data": d.urdf}), e, 0)
        schema_id = w.register_schema(FRAME_TRANSFORMS_SCHEMA["title"], "jsonschema",
                                      json.dumps(FRAME_TRANSFORMS_SCHEMA).encode())
        self._pose = (w.register_channel(transforms_topic(robot), "json", schema_id), frames,
                      [names.index(f"q{i + 1}") for i in range(len(d.joints))], int(round(1e9 / hz)))
        self._pose_next = None
        self._poses = 0

    def _add_pose(self, sample: Sequence, stamp: int) -> None:
        channel, frames, columns, period = self._pose
        if self._pose_next is not None and stamp < self._pose_next:
            return
        q = [float(sample[c]) for c in columns]
        if not all(x - x == 0.0 for x in q):          # a non-finite q draws nothing
            return
        time_ = {"sec": stamp // 1_000_000_000, "nsec": stamp % 1_000_000_000}
        moving = frames.at(q)
        edges = moving if self._pose_next is not None else [*frames.fixed, *moving]
        message = {"transforms": [
            {"timestamp": time_, "parent_frame_id": parent, "child_frame_id": child,
             # to the micrometre and 1e-6 of the quaternion: the drawing, not the data (q is in the sample)
             "translation": {"x": round(x, 6), "y": round(y, 6), "z": round(z, 6)},
             "rotation": {"x": round(rx, 6), "y": round(ry, 6), "z": round(rz, 6), "w": round(rw, 6)}}
            for parent, child, (x, y, z), (rx, ry, rz, rw) in edges]}
        self._writer.add_message(channel, stamp, self._encode(message), stamp, self._poses & 0xFFFFFFFF)
        self._poses += 1
        self._pose_next = stamp + period if self._pose_next is None else self._pose_next + period
        if self._pose_next <= stamp:                 # after a gap in the samples: from this one on
            self._pose_next = stamp + period

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the operating system so far: the header and every complete chunk."""
        return self._file.tell()

    def add_json_channel(self, topic: str, schema: dict) -> int:
        """A further topic of JSON objects (e.g. the 1 Hz timing), with its JSON schema (its
        ``title`` names it); -> the channel id for add_json."""
        schema_id = self._writer.register_schema(schema.get("title", topic), "jsonschema",
                                                 json.dumps(schema, indent=1).encode())
        channel = self._writer.register_channel(topic, "json", schema_id)
        self._json_counts[channel] = 0
        return channel

    def stamp(self, network_time) -> int:
        """The log_time of network time ``network_time`` (s since cycle 0); the epoch itself for
        a time that is not a finite number."""
        try:
            stamp = self.epoch_ns + int(round(network_time * 1e9))
        except (TypeError, ValueError, OverflowError):
            return self.epoch_ns
        return stamp if 0 <= stamp < 1 << 64 else self.epoch_ns

    def add_json(self, channel: int, message: dict, t: float) -> None:
        """One JSON object on a channel of add_json_channel, stamped at ``t`` on the state
        samples' clock (run time); its ``seq`` is the count of messages on that channel so far."""
        seq = self._json_counts[channel]
        self._json_counts[channel] = seq + 1
        stamp = self.stamp(self._run_t0 + t)
        self._writer.add_message(channel, stamp, self._encode({**message, "seq": seq}), stamp,
                                 seq & 0xFFFFFFFF)

    def add_state(self, sample: Sequence, seq: int | None = None) -> None:
        """One cycle's sample in ``state_fields`` order; seq defaults to the count of samples so far."""
        if self.dt:
            try:            # from the cycle count, so the truth of the same cycle has the same stamp
                stamp = self.stamp((int(sample[1]) + self.run_k0) * self.dt)
            except (TypeError, ValueError, OverflowError, IndexError):
                stamp = self.epoch_ns
        else:
            stamp = self.stamp(sample[0] if len(sample) else None)
        self._add(self._state, sample, seq, stamp)

    def add_truth(self, sample: Sequence, seq: int | None = None) -> None:
        """One cycle's plant truth in ``truth_fields`` order (its t is network time); seq as for
        add_state."""
        self._add(self._truth, sample, seq, self.stamp(sample[0] if len(sample) else None))

    def add_event(self, event: tuple[int, str, str], t: float) -> None:
        """A controller event ``(k, kind, text)`` (rtexo.supervisor), stamped at ``t`` on the state
        samples' clock (run time, negative before RUNNING); written on the event topic and as
        foxglove.Log on the log topic."""
        k, kind, text = event
        event = (int(k), str(kind), str(text))
        stamp = self.stamp(self._run_t0 + t)
        sequence = self._events & 0xFFFFFFFF
        message = self._encode({"k": event[0], "kind": event[1], "text": event[2], "seq": self._events})
        self._writer.add_message(self._event_channel, stamp, message, stamp, sequence)
        self._writer.add_message(self._log_channel, stamp, self._encode(log_message(event, stamp)), stamp, sequence)
        self._events += 1

    def _add(self, channel: _Channel, sample: Sequence, seq: int | None, stamp: int) -> None:
        names = channel.names
        if len(sample) != len(names) - 1:
            raise ValueError(f"{channel.topic}: a sample has {len(names) - 1} values "
                             f"({', '.join(names[:-1])}), got {len(sample)}")
        if seq is None:
            seq = channel.count
        channel.count += 1
        message = dict(zip(names, sample))
        message["seq"] = seq
        for name in channel.int_names:
            message[name] = int(message[name])
        self._writer.add_message(channel.id, stamp, self._encode(message), stamp, seq & 0xFFFFFFFF)
        if self._pose is not None and channel is self._pose_channel:
            self._add_pose(sample, stamp)

    def set_fields(self, *, state_fields: Sequence[str] | None = None,
                   truth_fields: Sequence[str] | None = None) -> None:
        """The fields of the state or truth topic, while it has no sample yet (RecordingError
        once it has)."""
        for channel, names in ((self._state, state_fields), (self._truth, truth_fields)):
            if names is not None and tuple(names) != channel.names[:-1]:
                channel.rename(names)

    def fields_written(self, kind: str) -> bool:
        """Whether the ``kind`` ("state" or "truth") topic's fields are fixed: it has a sample."""
        return (self._state if kind == "state" else self._truth).written

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            for channel in (self._state, self._truth):      # a file always names both topics' fields
                channel.register()
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> "RunWriter":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def write_run(path: str | os.PathLike, result: RunResult, meta: dict, robot: str = "paper2dof", *,
              chunk_bytes: int = CHUNK_BYTES, epoch_ns: int | None = None,
              description: RobotDescription | None = None) -> None:
    """Record a finished run. The stored meta is ``meta`` with the result's controller, wearer,
    counters and wall_seconds filled in where ``meta`` does not give them, so read_run gives the
    whole RunResult back (its state and truth fields included). ``description``: the arm, for
    the 3D panel (default: the arm of the config ``meta["config"]`` names, when it can be read
    and has the samples' joints); its pose follows the state's q, or the truth's in a recording
    without state samples.

    ``epoch_ns``: the wall clock at the run's network cycle 0 (default: ``meta["epoch_ns"]``, so
    a recording written again keeps its times, else now). Events carry the controller's own cycle
    number k, the network cycle; the state samples count from ``counters["run_k0"]`` (dt from
    ``meta["dt"]``, else from the samples' t).
    """
    meta = {"controller": result.controller, "wearer": result.wearer, "counters": result.counters,
            "wall_seconds": result.wall_seconds, **meta}
    if epoch_ns is None:
        epoch_ns = meta.get("epoch_ns")
    states, truths = result.state.tolist(), result.truth.tolist()
    t = result.state_fields.index("t")
    dt = meta.get("dt") or (states[1][t] - states[0][t] if len(states) > 1 else 0.0)
    k0 = (result.counters or {}).get("run_k0") or 0       # the controller cycle where t = 0
    events = sorted((((event[0] - k0) * dt, event) for event in result.events), key=lambda item: item[0])
    pending = 0
    if description is None:
        description = RobotDescription.from_meta(meta)
        # the config's arm, unless the samples are of another (a recording made by other means)
        if description is not None and len(description.joints) != fields.joint_count(
                result.state_fields if states or not truths else result.truth_fields):
            description = None
    with RunWriter(path, meta, robot, chunk_bytes=chunk_bytes, epoch_ns=epoch_ns, run_k0=k0, dt=dt or None,
                   state_fields=result.state_fields, truth_fields=result.truth_fields, description=description,
                   pose_from="state" if states or not truths else "truth") as writer:
        # interleaved by time, as a live recorder sees them, so every chunk covers one time span
        for i in range(max(len(states), len(truths))):
            if i < len(states):
                while pending < len(events) and events[pending][0] <= states[i][t]:
                    writer.add_event(events[pending][1], events[pending][0])
                    pending += 1
                writer.add_state(states[i])
            if i < len(truths):
                writer.add_truth(truths[i])
        for stamp, event in events[pending:]:
            writer.add_event(event, stamp)


# ----------------------------------------------------------------------------------------------
# reading


def _row_type(name: str, names: Sequence[str]) -> type:
    # a field missing from a message (an older recording) reads as nan, like a null
    fields = [(n, float | None, None) for n in names] + [("seq", int | None, None)]
    return msgspec.defstruct(name, fields, forbid_unknown_fields=False)


class _EventRow(msgspec.Struct):
    k: int
    kind: str
    text: str


_EVENT_ROWS = msgspec.json.Decoder(list[_EventRow])


@functools.lru_cache(maxsize=32)
def _rows_decoder(names: tuple[str, ...]) -> msgspec.json.Decoder:
    return msgspec.json.Decoder(list[_row_type("SampleRow", names)])


_JSON_OBJECTS = msgspec.json.Decoder(list[dict])
_READ_ERRORS = (McapError, struct.error, zstandard.ZstdError, EOFError, ValueError, UnicodeDecodeError)


@dataclass
class _Scan:
    """What one pass over a recording found."""
    meta: dict | None = None
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    messages: dict[int, list[bytes]] = field(default_factory=dict)
    complete: bool = False
    good_bytes: int = 0          # end of the last record read whole
    size: int = 0
    problem: str = ""


def _open(path: Path):
    try:
        handle = open(path, "rb")
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{path}: is a directory, not a recording") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open ({exc.strerror})") from None
    if handle.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        handle.close()
        raise RecordingError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
    handle.seek(0)
    return handle


def _parse_meta(path: Path, record: Metadata) -> dict:
    try:
        meta = json.loads(record.metadata["json"])
    except (KeyError, ValueError):
        raise RecordingError(f"{path}: the {META_RECORD} metadata record has no valid 'json' entry") from None
    if not isinstance(meta, dict):
        raise RecordingError(f"{path}: the {META_RECORD} metadata is not a JSON object")
    return meta


def _scan(path: Path, *, messages: bool = True) -> _Scan:
    """Read records in file order up to the footer or the first damage, keeping message payloads.

    The framing (opcode, length, body) is walked here rather than by mcap's StreamReader, which
    builds an object per message and per message-index entry: this reads a 36 s run in about half
    the time, and a cut-off record is simply where reading stops. Schema, channel, chunk and
    metadata bodies are parsed by mcap's own record classes.
    """
    scan = _Scan()
    with _open(path) as handle:
        scan.size = os.fstat(handle.fileno()).st_size
        position = scan.good_bytes = handle.seek(len(MCAP_MAGIC))
        while True:
            head = handle.read(9)
            if len(head) < 9:
                scan.problem = "the file ends mid-record" if head else "the file ends without a footer"
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            body = handle.read(length) if position + 9 + length <= scan.size else b""
            if len(body) < length:
                scan.problem = f"the file ends inside a {_record_name(opcode)} record"
                break
            try:
                if opcode == Opcode.CHUNK:
                    if messages:
                        _take_chunk(scan, Chunk.read(_stream(body)))
                elif opcode == Opcode.METADATA:
                    record = Metadata.read(_stream(body))
                    if record.name == META_RECORD:
                        scan.meta = _parse_meta(path, record)
                        if not messages:
                            return scan
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                    _take_record(scan, opcode, body)
            except RecordingError:
                raise
            except _READ_ERRORS as exc:
                scan.problem = f"a damaged {_record_name(opcode)} record ({exc or type(exc).__name__})"
                break
            position = scan.good_bytes = position + 9 + length
            if opcode == Opcode.FOOTER:
                scan.complete = True
                break
    return scan


_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_CHANNEL = struct.Struct("<H")


def _record_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"unknown (opcode {opcode:#x})"


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(BytesIO(body))


def _take_chunk(scan: _Scan, chunk: Chunk) -> None:
    """All records of a chunk whose data is whole (CRC-checked), or none of them."""
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(size)
    records, position = [], 0
    while position < size:
        if position + 9 > size:
            raise McapError("a record header runs past the end of its chunk")
        opcode, length = _RECORD_HEAD.unpack_from(data, position)
        position += 9
        if position + length > size:
            raise McapError("a record runs past the end of its chunk")
        records.append((opcode, data[position:position + length]))
        position += length
    for opcode, body in records:
        _take_record(scan, opcode, body)


def _take_record(scan: _Scan, opcode: int, body: bytes) -> None:
    if opcode == Opcode.MESSAGE:
        # channel_id u16, sequence u32, log_time u64, publish_time u64, then the payload
        (channel_id,) = _MESSAGE_CHANNEL.unpack_from(body)
        scan.messages.setdefault(channel_id, []).append(body[22:])
    elif opcode == Opcode.CHANNEL:
        channel = Channel.read(_stream(body))
        scan.channels[channel.id] = channel
    elif opcode == Opcode.SCHEMA:
        schema = Schema.read(_stream(body))
        scan.schemas[schema.id] = schema


def _decode(path: Path, scan: _Scan, topic: str, decoder: msgspec.json.Decoder) -> list:
    ids = [c.id for c in scan.channels.values() if c.topic == topic]
    for i in ids:
        if scan.channels[i].message_encoding != "json":
            raise RecordingError(f"{path}: topic {topic} is encoded as "
                                 f"{scan.channels[i].message_encoding!r}, expected 'json'")
    payloads = [data for i in ids for data in scan.messages.get(i, ())]
    try:
        return decoder.decode(b"[" + b",".join(payloads) + b"]")
    except msgspec.DecodeError as exc:
        raise RecordingError(f"{path}: a message on {topic} is not valid ({exc})") from None


def _fields(path: Path, scan: _Scan, topic: str, default: tuple[str, ...]) -> tuple[str, ...]:
    """The sample fields of a topic as its channel's JSON schema names them (in order, ``seq``
    left out); ``default`` for a topic the file does not have."""
    for channel in scan.channels.values():
        if channel.topic != topic:
            continue
        schema = scan.schemas.get(channel.schema_id)
        try:
            names = tuple(n for n in json.loads(schema.data)["properties"] if n != "seq")
        except (AttributeError, KeyError, TypeError, ValueError):
            raise RecordingError(f"{path}: the schema of topic {topic} does not name its fields") from None
        if not names or not all(isinstance(n, str) for n in names):
            raise RecordingError(f"{path}: the schema of topic {topic} names no fields")
        return names
    return default


def _rows(path: Path, scan: _Scan, topic: str, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """-> (values in `names` order, float64 with nan for null; seq numbers, -1 where absent)."""
    rows = _decode(path, scan, topic, _rows_decoder(names))
    to_tuple = msgspec.structs.astuple
    table = np.array([to_tuple(row) for row in rows], dtype=np.float64).reshape(len(rows), len(names) + 1)
    seq = np.array([-1 if row.seq is None else row.seq for row in rows], dtype=np.int64)
    return table[:, :-1].copy(), seq


def _robot(path: Path, scan: _Scan, robot: str | None) -> str:
    if robot is None and scan.meta is not None:
        robot = scan.meta.get("robot")
    if robot is not None:
        return robot
    robots = sorted({c.topic.split("/")[1] for c in scan.channels.values()
                     if c.topic.startswith("rtexo/") and c.topic.endswith("/state")})
    if len(robots) != 1:
        raise RecordingError(f"{path}: cannot tell which robot to read "
                             f"({'no rtexo/<robot>/state topic' if not robots else 'topics for ' + ', '.join(robots)}); "
                             "pass robot=")
    return robots[0]


def _load(path: str | os.PathLike, robot: str | None, allow_truncated: bool):
    path = Path(path)
    scan = _scan(path)
    if not scan.complete and not allow_truncated:
        try:
            topic = state_topic(_robot(path, scan, robot))
            readable = len(_rows(path, scan, topic, _fields(path, scan, topic, STATE_FIELDS))[0])
        except RecordingError:
            readable = 0
        raise TruncatedRecordingError(
            f"{path}: recording is truncated: it ends after byte {scan.good_bytes} of {scan.size} "
            f"without a footer ({scan.problem}), so it was not closed cleanly; "
            f"{readable} state samples in complete chunks are readable", readable)
    if scan.meta is None:
        raise RecordingError(f"{path}: no {META_RECORD} metadata record (not an rtexo recording?)")
    robot = _robot(path, scan, robot)
    names = (_fields(path, scan, state_topic(robot), STATE_FIELDS),
             _fields(path, scan, truth_topic(robot), TRUTH_FIELDS))
    state, state_seq = _rows(path, scan, state_topic(robot), names[0])
    truth, _ = _rows(path, scan, truth_topic(robot), names[1])
    events = [(e.k, e.kind, e.text) for e in _decode(path, scan, event_topic(robot), _EVENT_ROWS)]
    return scan, state, state_seq, truth, events, names


def read_run(path: str | os.PathLike, robot: str | None = None, *,
             allow_truncated: bool = False) -> RunResult:
    """Read a recording back into a RunResult, its arrays in the fields the file's schemas name
    (``state_fields``, ``truth_fields``: any number of joints and muscles).

    A file cut short (no footer) raises TruncatedRecordingError unless ``allow_truncated``, which
    returns the samples of every complete chunk. ``robot`` defaults to the recorded one.
    """
    scan, state, _, truth, events, (state_names, truth_names) = _load(path, robot, allow_truncated)
    meta = scan.meta
    # a plant's truth recording names no controller
    return RunResult(meta.get("controller", ""), state, truth, meta.get("wearer", {}),
                     float(meta.get("wall_seconds", 0.0)), meta.get("counters", {}), events,
                     state_names, truth_names)


def read_json_messages(path: str | os.PathLike, topic: str, *, allow_truncated: bool = False) -> list[dict]:
    """Every message of a JSON topic (e.g. timing_topic(robot)) in file order, as dicts."""
    path = Path(path)
    scan = _scan(path)
    if not scan.complete and not allow_truncated:
        raise TruncatedRecordingError(f"{path}: recording is truncated: it ends after byte "
                                      f"{scan.good_bytes} of {scan.size} without a footer ({scan.problem})", 0)
    return _decode(path, scan, topic, _JSON_OBJECTS)


def read_meta(path: str | os.PathLike) -> dict:
    """The meta dict a recording was written with (plus ``robot``); reads only up to it."""
    path = Path(path)
    scan = _scan(path, messages=False)
    if scan.meta is None:
        why = f" before the file ends ({scan.problem})" if scan.problem else ""
        raise RecordingError(f"{path}: no {META_RECORD} metadata record{why} (not an rtexo recording?)")
    return scan.meta


def count_sequence_gaps(path: str | os.PathLike, robot: str | None = None, *,
                        allow_truncated: bool = False) -> int:
    """Lost samples: seq numbers missing between the first and last state sample recorded."""
    seq = _load(path, robot, allow_truncated)[2]
    seq = np.unique(seq[seq >= 0])
    return 0 if len(seq) == 0 else int(seq[-1] - seq[0] + 1 - len(seq))


# ----------------------------------------------------------------------------------------------
# the in-loop sample log: what a 1 kHz loop can afford


class SampleLog:
    """Fixed-size binary records (little-endian doubles, one per field) appended in the loop at
    about a microsecond a sample into a 64 KiB buffer, which goes to the file whole through the
    process's writer thread (rtexo.background: a slow disk never stalls the loop); events go to a
    JSON-lines side file, queued at once. ``close()`` writes what is left and waits for it.
    ``to_mcap`` turns both into a recording after the loop. A killed process leaves both files
    readable up to the last whole record (read_sample_log)."""

    MAGIC = b"RTEXO-SAMPLES-1\n"
    CHUNK = 1 << 16

    def __init__(self, path: str | os.PathLike, fields: Sequence[str]):
        from rtexo import background
        self.path = Path(path)
        self.fields = tuple(fields)
        self._pack = struct.Struct("<%dd" % len(self.fields)).pack
        self._writer = background.shared()
        self._f = open(self.path, "wb")       # a chunk is larger than its buffer: written through
        self._f.write(self.MAGIC + json.dumps({"fields": self.fields}).encode() + b"\n")
        self._events = open(str(self.path) + ".events", "w", encoding="utf-8")
        self._buf = bytearray()
        self.count = 0

    def add(self, sample: Sequence) -> None:
        buf = self._buf
        buf += self._pack(*sample)
        self.count += 1
        if len(buf) >= self.CHUNK:
            self._writer.write(self._f, bytes(buf))
            buf.clear()

    def add_event(self, event: tuple[int, str, str]) -> None:
        self._writer.write(self._events, json.dumps(list(event)) + "\n", flush=True)

    def close(self) -> None:
        from rtexo import background
        if self._buf:
            self._writer.write(self._f, bytes(self._buf))
            self._buf.clear()
        background.drain()
        for f in (self._f, self._events):
            try:
                f.close()
            except OSError:
                pass


def read_sample_log(path: str | os.PathLike) -> tuple[tuple[str, ...], np.ndarray, list]:
    """-> (fields, samples (n, fields), events); a cut-off last record is dropped."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read the sample log ({exc.strerror})") from None
    if not data.startswith(SampleLog.MAGIC):
        raise RecordingError(f"{path}: not an rtexo sample log")
    end = data.index(b"\n", len(SampleLog.MAGIC))
    fields = tuple(json.loads(data[len(SampleLog.MAGIC):end])["fields"])
    body = data[end + 1:]
    size = 8 * len(fields)
    n = len(body) // size
    samples = np.frombuffer(body[: n * size], dtype="<f8").reshape(n, len(fields)).copy()
    events = []
    ev_path = Path(str(path) + ".events")
    if ev_path.exists():
        for line in ev_path.read_text(encoding="utf-8").splitlines():
            try:
                k, kind, text = json.loads(line)
                events.append((int(k), str(kind), str(text)))
            except (ValueError, TypeError):
                continue              # a line cut off by a kill
    return fields, samples, events


def log_to_mcap(log_path: str | os.PathLike, target: str | os.PathLike, meta: dict, robot: str,
                kind: str = "state", remove: bool = True, epoch_ns: int | None = None) -> int:
    """Convert a SampleLog of state samples (kind "state") or plant truth ("truth") into an MCAP
    recording with the log's own fields (``epoch_ns`` and the state samples' ``meta["counters"]
    ["run_k0"]`` as for write_run); -> the number of samples. The log files are removed once the
    MCAP is closed."""
    names, samples, events = read_sample_log(log_path)
    n = fields.joint_count(names)
    if kind not in ("state", "truth") or not n or "t" not in names:
        raise RecordingError(f"{log_path}: fields {names} are not {kind} samples of a number of joints")
    if kind == "state":
        other = fields.truth_fields(n)
        result = RunResult(meta.get("controller", ""), samples, np.zeros((0, len(other))), meta.get("wearer", {}),
                           0.0, meta.get("counters", {}), events, names, other)
    else:
        other = fields.state_fields(n, 0)
        result = RunResult(meta.get("controller", ""), np.zeros((0, len(other))), samples, meta.get("wearer", {}),
                           0.0, meta.get("counters", {}), events, other, names)
    write_run(target, result, meta, robot, epoch_ns=epoch_ns)
    if remove:
        for p in (Path(log_path), Path(str(log_path) + ".events")):
            try:
                p.unlink()
            except OSError:
                pass
    return samples.shape[0]
