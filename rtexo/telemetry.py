"""Zenoh telemetry (SPEC 7): key expressions, the wire format, sessions and the loop's publisher.

Keys under ``rtexo/<robot>/``: ``state`` (every cycle's sample, batched), ``timing`` (1 Hz loop
statistics, JSON), ``event`` (state changes, faults, warnings, JSON), ``plant/truth`` (the
plant's ground truth, batched) and ``cmd/estop`` (the only command the controller accepts).

Batches are binary, for any number of joints and muscles: a header ``<BBHQ`` (format version 2;
the kind, 0 state / 1 truth, with bit 7 set when the field names follow; the sample count; the
sequence number of the first sample), then, in a batch that carries them, the run's field names
(rtexo.fields: a u16 byte count and the names, comma-separated), then each sample's fields as
little-endian doubles. A publisher's first batch and every NAMES_EVERY-th after it carry the
names, so a subscriber that joins late learns them within NAMES_EVERY batches (0.1 s at 1 kHz),
in band on the same key: in order with the samples, and through any access control that lets
the samples through. The batches between are as compact as the paper's fixed-width ones were
(12 bytes of header and the doubles); StreamDecoder applies the names to them. Sequence numbers
count samples, so a recorder counts what it lost from the gaps. On the 1 kHz schedule publishing
uses congestion control DROP, never BLOCK: the loop never waits on a slow or frozen subscriber. A
lockstep run has no deadline, so its batches use BLOCK (``lossless``): its recording is complete
however busy the host is (under load zenoh drops a DROP put that waits for its queue more than
about a millisecond, and one lost batch would break the bit-identity of lockstep and simulate).
"""
from __future__ import annotations

import json
import re
import struct
import time
from array import array
from pathlib import Path
from typing import NamedTuple

from rtexo import resources
from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS

CONFIG_DIR = resources.config_dir()
DEFAULT_CONFIGS = {"controller": CONFIG_DIR / "zenoh-controller.json5",
                   "plant": CONFIG_DIR / "zenoh-plant.json5",
                   "tools": CONFIG_DIR / "zenoh-tools.json5"}
VERSION = 2
KIND_STATE, KIND_TRUTH = 0, 1
NAMED = 0x80            # in the kind byte: the field names follow the header
_HEADER = struct.Struct("<BBHQ")
_NAMES = struct.Struct("<H")
# the paper's fields (config/paper.yaml, the default everywhere): what a publisher sends unless
# given its run's fields
DEFAULT_FIELDS = {KIND_STATE: STATE_FIELDS, KIND_TRUTH: TRUTH_FIELDS}
# batches from one that carries the names to the next: 0.1 s at 1 kHz in batches of 10; a named
# batch of the paper's state is 169 bytes (6 %) longer, 0.6 % on average
NAMES_EVERY = 10


class TelemetryConfigError(ValueError):
    """A zenoh configuration rtexo refuses (the message says why)."""


def keys(robot: str) -> dict[str, str]:
    base = f"rtexo/{robot}"
    return {"state": f"{base}/state", "timing": f"{base}/timing", "event": f"{base}/event",
            "truth": f"{base}/plant/truth", "estop": f"{base}/cmd/estop"}


# ----------------------------------------------------------------------------------------------
# sessions


def session_config(role: str, path: str | None = None, listen: list[str] | None = None,
                   connect: list[str] | None = None):
    """Load a zenoh config (default: config/zenoh-<role>.json5), apply endpoint overrides, and
    refuse it if it would scout (multicast or gossip): discovery is always explicit here."""
    import zenoh
    source = Path(path) if path else DEFAULT_CONFIGS[role]
    try:
        conf = zenoh.Config.from_file(str(source))
    except Exception as exc:   # zenoh raises its own ZError for unreadable or invalid files
        raise TelemetryConfigError(f"{source}: not a usable zenoh config ({_zenoh_message(exc)})") from None
    for key, endpoints in (("listen", listen), ("connect", connect)):
        if endpoints is None:
            continue
        for endpoint in endpoints:
            check_endpoint(endpoint, listening=key == "listen")
        try:
            conf.insert_json5(f"{key}/endpoints", json.dumps(list(endpoints)))
        except Exception as exc:
            raise TelemetryConfigError(f"{key} endpoints {list(endpoints)}: {_zenoh_message(exc)}") from None
    check_config(conf, str(source))
    return conf


_ENDPOINT = re.compile(r"(?P<proto>tcp|tls|ws)/(?P<host>\[[0-9A-Fa-f:.]+\]|[^\s/:\[\]?#]+):(?P<port>\d{1,5})"
                       r"([?#]\S*)?")


def check_endpoint(endpoint: str, listening: bool = False) -> None:
    """An endpoint given on a command line: ``tcp/<host>:<port>`` (or tls/, ws/; port 0, any free
    port, only to listen on), which zenoh would otherwise accept and then retry forever when it
    has no port, or refuse with a trace."""
    match = _ENDPOINT.fullmatch(endpoint) if isinstance(endpoint, str) else None
    if match is None:
        if isinstance(endpoint, str) and endpoint.split("/", 1)[0] in ("udp", "quic"):
            raise TelemetryConfigError(f"endpoint {endpoint!r}: UDP endpoints are refused, use tcp/")
        raise TelemetryConfigError(f"endpoint {endpoint!r}: expected tcp/<host>:<port>, "
                                   "e.g. tcp/127.0.0.1:7447")
    if not (0 if listening else 1) <= int(match["port"]) < 65536:
        raise TelemetryConfigError(f"endpoint {endpoint!r}: port {match['port']} is not in 1..65535")


def _zenoh_message(exc: Exception) -> str:
    """zenoh's error text without the Rust source locations it appends."""
    return re.sub(r" at /\S+:\d+\.?", "", str(exc)).strip()


def _get(conf, key: str):
    try:
        return json.loads(conf.get_json(key))
    except Exception:
        return None


def check_config(conf, source: str = "zenoh config") -> None:
    if _get(conf, "scouting/multicast/enabled") is not False:
        raise TelemetryConfigError(f"{source}: scouting.multicast.enabled must be false "
                                   "(rtexo never discovers peers by multicast)")
    if _get(conf, "scouting/gossip/enabled") is not False:
        raise TelemetryConfigError(f"{source}: scouting.gossip.enabled must be false")
    for ep in _get(conf, "listen/endpoints") or []:
        if isinstance(ep, str) and ep.startswith("udp/"):
            raise TelemetryConfigError(f"{source}: listen endpoint {ep}: UDP endpoints are refused, use tcp/")
        host = ep.split("/", 1)[-1].rsplit(":", 1)[0] if isinstance(ep, str) else ""
        if host in ("0.0.0.0", "[::]", "::", ""):
            raise TelemetryConfigError(f"{source}: listen endpoint {ep}: listening on every interface is refused; "
                                       "name the one address to listen on (docs/deployment.md)")


def open_session(role: str, path: str | None = None, listen: list[str] | None = None,
                 connect: list[str] | None = None):
    import zenoh
    return zenoh.open(session_config(role, path, listen, connect))


# ----------------------------------------------------------------------------------------------
# wire format


def names_block(fields) -> bytes:
    """The field names as a batch carries them: a little-endian u16 byte count, then the names
    in sample order, comma-separated, UTF-8. ValueError for a name that would not survive it."""
    names = tuple(fields)
    if not names:
        raise ValueError("telemetry fields: expected at least one field name")
    for name in names:
        if not isinstance(name, str) or not name or "," in name or name != name.strip():
            raise ValueError(f"telemetry fields: {name!r} is not a field name (non-empty, no comma or "
                             "surrounding space)")
    data = ",".join(names).encode("utf-8")
    if len(data) > 0xFFFF:
        raise ValueError(f"telemetry fields: {len(names)} names take {len(data)} bytes, at most 65535 fit")
    return _NAMES.pack(len(data)) + data


def encode_batch(kind: int, seq0: int, samples, fields=None, *, named: bool = True) -> bytes:
    """One batch of ``samples`` (sequences in ``fields`` order; default the paper's fields of the
    kind), numbered from ``seq0``; ``named``: carrying the names (as a publisher's first batch)."""
    names = tuple(fields) if fields is not None else DEFAULT_FIELDS[kind]
    pack = struct.Struct("<%dd" % len(names)).pack
    flags = NAMED if named else 0
    out = bytearray(_HEADER.pack(VERSION, kind | flags, len(samples), seq0))
    if named:
        out += names_block(names)
    for s in samples:
        if len(s) != len(names):
            raise ValueError(f"telemetry batch: a sample has {len(s)} values, the fields are {len(names)}")
        out += pack(*s)
    return bytes(out)


class Batch(NamedTuple):
    kind: int                                 # KIND_STATE or KIND_TRUTH
    seq0: int                                 # sequence number of the first sample
    samples: list                             # tuples of floats, in the order of fields
    fields: tuple[str, ...] | None            # the field names (None: not known)


def decode_batch(payload: bytes) -> Batch:
    """-> the batch, its ``fields`` the names it carries (None if it carries none; its width is
    then the payload's); raises ValueError on a malformed payload."""
    size = len(payload)
    if size < _HEADER.size:
        raise ValueError("telemetry batch shorter than its header")
    version, flags, n, seq0 = _HEADER.unpack_from(payload)
    kind = flags & ~NAMED
    if version != VERSION or kind not in DEFAULT_FIELDS:
        raise ValueError(f"telemetry batch of version {version}, kind {kind}: not understood "
                         f"(this rtexo reads version {VERSION}, kinds {sorted(DEFAULT_FIELDS)})")
    offset, names = _HEADER.size, None
    if flags & NAMED:
        if size < offset + _NAMES.size:
            raise ValueError("telemetry batch shorter than its field names")
        (length,) = _NAMES.unpack_from(payload, offset)
        offset += _NAMES.size
        if size < offset + length:
            raise ValueError("telemetry batch shorter than its field names")
        try:
            names = tuple(bytes(payload[offset:offset + length]).decode("utf-8").split(","))
        except UnicodeDecodeError:
            raise ValueError("telemetry batch: its field names are not UTF-8") from None
        if not all(names):
            raise ValueError("telemetry batch: an empty field name")
        offset += length
        width = len(names)
    else:
        width = (size - offset) // (8 * n) if n else 0
        if n and width < 1:
            raise ValueError("telemetry batch length does not match its count")
    if size != offset + 8 * width * n:
        raise ValueError("telemetry batch length does not match its count")
    rec = struct.Struct("<%dd" % width)
    return Batch(kind, seq0, [rec.unpack_from(payload, offset + i * rec.size) for i in range(n)], names)


class StreamDecoder:
    """The batches of one key as a subscriber gets them: the field names come with a publisher's
    first batch and every NAMES_EVERY-th after it; the batches between carry none and get the
    names last seen. A publisher that starts again (its numbering goes back) or sends samples of
    another width forgets them until its names come; ``decode`` then gives ``fields`` None."""

    def __init__(self, kind: int | None = None):
        self.kind = kind
        self.fields: tuple[str, ...] | None = None
        self._last_seq: int | None = None

    def decode(self, payload: bytes) -> Batch:
        batch = decode_batch(payload)
        if self.kind is not None and batch.kind != self.kind:
            raise ValueError(f"a batch of kind {batch.kind}, expected {self.kind}")
        if self._last_seq is not None and batch.seq0 <= self._last_seq:
            self.fields = None                                   # another publisher, or the same again
        if batch.fields is not None:
            self.fields = batch.fields
        elif self.fields is not None and batch.samples and len(batch.samples[0]) != len(self.fields):
            self.fields = None
        if batch.samples:
            self._last_seq = batch.seq0 + len(batch.samples) - 1
        return batch._replace(fields=self.fields)


class BatchPublisher:
    """Collects samples of ``fields`` (default: the paper's fields of ``kind``) and puts them in
    batches of ``batch``; the first batch and every ``names_every``-th carry the field names.
    Every put is timed (the loop statistics show what publishing costs). Never blocks (DROP
    congestion control) unless ``lossless`` (BLOCK: for runs without a deadline, lockstep)."""

    def __init__(self, session, key: str, kind: int, batch: int = 10, fields=None, names_every: int = NAMES_EVERY,
                 lossless: bool = False):
        import zenoh
        self.fields = tuple(fields) if fields is not None else DEFAULT_FIELDS[kind]
        self._names = names_block(self.fields)
        if names_every < 1:
            raise ValueError(f"names_every {names_every}: expected at least 1")
        self.lossless = lossless
        congestion = zenoh.CongestionControl.BLOCK if lossless else zenoh.CongestionControl.DROP
        self.pub = session.declare_publisher(key, congestion_control=congestion,
                                             encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM)
        self.kind, self.batch, self.names_every = kind, batch, names_every
        self._rec = struct.Struct("<%dd" % len(self.fields))
        self._buf = bytearray(_HEADER.size + self._rec.size * batch)
        self._n = 0
        self.seq = 0
        self.batches = 0
        self.bytes = 0                  # payload bytes put
        self.put_seconds = array("d")
        self.errors = 0
        self.window_max = 0.0           # the slowest put since the last window_roll()

    def add(self, sample) -> None:
        self._rec.pack_into(self._buf, _HEADER.size + self._n * self._rec.size, *sample)
        self._n += 1
        if self._n == self.batch:
            self.flush()

    def flush(self) -> None:
        n = self._n
        if not n:
            return
        end = _HEADER.size + n * self._rec.size
        if self.batches % self.names_every:
            _HEADER.pack_into(self._buf, 0, VERSION, self.kind, n, self.seq)
            payload = bytes(self._buf[:end])
        else:
            _HEADER.pack_into(self._buf, 0, VERSION, self.kind | NAMED, n, self.seq)
            view = memoryview(self._buf)
            payload = b"".join((view[:_HEADER.size], self._names, view[_HEADER.size:end]))
        t0 = time.perf_counter()
        try:
            self.pub.put(payload)
        except Exception:       # a closed or broken session must never stop the loop
            self.errors += 1
        dt = time.perf_counter() - t0
        if len(self.put_seconds) < 10_000_000:
            self.put_seconds.append(dt)
        if dt > self.window_max:
            self.window_max = dt
        self.seq += n
        self.batches += 1
        self.bytes += len(payload)
        self._n = 0


class ControllerTelemetry:
    """The controller's side: state batches of ``fields`` (the cycle's state_fields; default the
    paper's), 1 Hz timing, events, and the e-stop subscriber. ``lossless``: the state batches
    use BLOCK congestion control (lockstep: no deadline to keep)."""

    def __init__(self, session, robot: str, batch: int = 10, fields=None, lossless: bool = False):
        import zenoh
        self.session = session
        self.keys = keys(robot)
        self.state = BatchPublisher(session, self.keys["state"], KIND_STATE, batch, fields=fields, lossless=lossless)
        self._timing = session.declare_publisher(self.keys["timing"], congestion_control=zenoh.CongestionControl.DROP)
        self._event = session.declare_publisher(self.keys["event"], congestion_control=zenoh.CongestionControl.DROP)
        self.estop_at: float | None = None       # monotonic time the loop took the first e-stop
        self.estop_from: str = ""
        # a FIFO subscriber polled by the loop, not a callback: a callback would run a Python
        # thread in the controller process, and a thread that holds the GIL when the loop wakes
        # delays the cycle (measured: wake-up p99 67 us instead of 18 us)
        self._estop = session.declare_subscriber(self.keys["estop"])

    def poll_estop(self) -> str | None:
        """Called once a cycle (about 0.1 us): -> the e-stop reason once one has arrived."""
        if self.estop_at is None:
            sample = self._estop.try_recv()
            if sample is None:
                return None
            self.estop_at = time.monotonic()
            try:
                self.estop_from = bytes(sample.payload.to_bytes()).decode("utf-8", "replace")[:200]
            except Exception:
                self.estop_from = ""
        return self.estop_from or "from the network"

    def timing(self, summary: dict) -> None:
        try:
            self._timing.put(json.dumps(summary))
        except Exception:
            pass

    def event(self, k: int, kind: str, text: str, t: float) -> None:
        try:
            self._event.put(json.dumps({"k": k, "kind": kind, "text": text, "t": t}))
        except Exception:
            pass

    def has_subscriber(self) -> bool:
        try:
            return bool(self.state.pub.matching_status.matching)
        except Exception:
            return False

    def window_roll(self) -> float:
        """-> the slowest put (microseconds) since the previous call."""
        m, self.state.window_max = self.state.window_max, 0.0
        return round(1e6 * m, 2)

    def put_stats(self) -> dict:
        s = sorted(self.state.put_seconds)
        if not s:
            return {"puts": 0}
        return {"puts": len(s), "p50_us": round(1e6 * s[len(s) // 2], 2),
                "p99_us": round(1e6 * s[min(len(s) - 1, int(0.99 * len(s)))], 2), "max_us": round(1e6 * s[-1], 2),
                "samples": self.state.seq, "errors": self.state.errors,
                "bytes_per_batch": round(self.state.bytes / self.state.batches, 1), "fields": len(self.state.fields)}

    def close(self) -> None:
        self.state.flush()
        for entity in (self._estop,):
            try:
                entity.undeclare()
            except Exception:
                pass
