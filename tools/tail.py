"""rtexo-telemetry tail: the live telemetry as a decimated table in the terminal.

A header with the chosen fields, once the stream has named its fields (rtexo.telemetry: its
first batch and every NAMES_EVERY-th name them, so a tail that joins late waits 0.1 s at most at
1 kHz), then, every 1/rate s, the latest sample received (a line only when a new sample came
in); the default columns are t, k and q, qd, tau (truth: q, tau_e, tau) of every joint the
stream has; the controller's events are printed as they arrive, as ``#`` lines
so the table stays machine-readable. The data subscriber keeps only the newest messages (a ring):
a slow terminal never backs up the publishers.
"""
from __future__ import annotations

import json
import math
import re
import sys
import time

from rtexo import fields as field_names
from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS
from rtexo.telemetry import KIND_STATE, KIND_TRUTH, StreamDecoder, keys, open_session

# the default columns: these of every joint the stream has (the paper's: t,k,q1,q2,qd1,qd2,tau1,tau2)
DEFAULT_COLUMNS = {KIND_STATE: ("q", "qd", "tau"), KIND_TRUTH: ("q", "tau_e", "tau")}
# a field of a state or truth sample of any size (rtexo.fields: joint i's columns end in i, muscle j's in j)
_STATE_NAME = re.compile(r"^(t|k|stale|state|(%s)[1-9]\d*)$"
                         % "|".join((*field_names.JOINT_COLUMNS, *field_names.MUSCLE_COLUMNS)))
_TRUTH_NAME = re.compile(r"^(t|k|(q|dq|tau_e|tau)[1-9]\d*|drive[1-9]\d*_state)$")
WIDTH = 12                    # "-1.23457e-05": the widest a 6-digit %g gets
RING_CAPACITY = 16
POLL_S = 0.02


class TailError(ValueError):
    """A key expression or field list tail cannot show."""


def resolve(keyexpr: str | None, robot: str) -> tuple[str, str, int]:
    """-> (data key expression, event key expression, batch kind) for KEYEXPR: ``state`` (the
    default), ``truth``, or a key expression ending in /state or /plant/truth."""
    k = keys(robot)
    if keyexpr in (None, "state"):
        return k["state"], k["event"], KIND_STATE
    if keyexpr in ("truth", "plant/truth"):
        return k["truth"], k["event"], KIND_TRUTH
    for suffix, kind in (("/plant/truth", KIND_TRUTH), ("/state", KIND_STATE)):
        if keyexpr.endswith(suffix) and len(keyexpr) > len(suffix):
            return keyexpr, keyexpr[: -len(suffix)] + "/event", kind
    raise TailError(f"KEYEXPR {keyexpr!r}: expected state, truth, or a key expression ending in "
                    f"/state or /plant/truth (e.g. {k['state']})")


def parse_fields(kind: int, spec: str | None) -> tuple[str, ...] | None:
    """--fields as names (None: the default columns), refused before connecting when a name is
    no field of ``kind`` for any number of joints; whether the stream has them (a q3 of a
    2-joint arm) shows once its names come (``choose_fields``)."""
    if spec is None:
        return None
    chosen = tuple(name.strip() for name in spec.split(",") if name.strip())
    pattern = _STATE_NAME if kind == KIND_STATE else _TRUTH_NAME
    unknown = [name for name in chosen if not pattern.match(name)]
    if unknown or not chosen:
        what, paper = ("state", STATE_FIELDS) if kind == KIND_STATE else ("truth", TRUTH_FIELDS)
        raise TailError(f"--fields: {'unknown field ' + ', '.join(unknown) if unknown else 'no fields'}; "
                        f"the {what} fields are {','.join(paper)} for the paper's 2 joints (joint i's "
                        "columns end in i)")
    return chosen


def choose_fields(kind: int, chosen: tuple[str, ...] | None, names: tuple[str, ...]) -> tuple[str, ...]:
    """The columns to show of a stream with fields ``names``: ``chosen``, or the defaults for its
    joints; TailError for a chosen field the stream does not have."""
    if chosen is None:
        n = field_names.joint_count(names)
        wanted = ("t", "k", *(f"{c}{i}" for c in DEFAULT_COLUMNS[kind] for i in range(1, n + 1)))
        return tuple(name for name in wanted if name in names)
    missing = [name for name in chosen if name not in names]
    if missing:
        raise TailError(f"--fields: the stream has no {', '.join(missing)}; its fields are {','.join(names)}")
    return chosen


class Table:
    """Fixed-width columns of ``names`` from samples of ``all_names``: integers as integers, t
    in ms resolution, the rest as 6-digit %g."""

    def __init__(self, all_names: tuple[str, ...], names: tuple[str, ...]):
        integers = field_names.int_fields(all_names)
        self.columns = [(all_names.index(n), max(WIDTH, len(n)),
                         "d" if n in integers else ".3f" if n == "t" else ".6g") for n in names]
        self.header = " ".join(f"{n:>{w}}" for n, (_, w, _) in zip(names, self.columns))

    def row(self, sample) -> str:
        cells = []
        for index, width, form in self.columns:
            value = sample[index]
            if not math.isfinite(value):
                cells.append(f"{value!r:>{width}}")
            else:
                cells.append(f"{int(value) if form == 'd' else value:>{width}{form}}")
        return " ".join(cells)


def tail(keyexpr: str | None, robot: str, fields: str | None, *, rate: float, count: int | None,
         connect: list[str] | None, zenoh_config: str | None, out=None) -> int:
    """Print until ``count`` lines (or Ctrl-C); -> 0."""
    import zenoh
    out = out or sys.stdout
    data_key, event_key, kind = resolve(keyexpr, robot)
    chosen = parse_fields(kind, fields)
    for key in (data_key, event_key):
        try:
            zenoh.KeyExpr(key)
        except Exception:
            raise TailError(f"KEYEXPR {key!r}: not a valid zenoh key expression") from None
    # the header waits for the stream's names (its first batch, or within NAMES_EVERY batches
    # of joining); a publisher that starts again with other fields gets a header of its own
    decoder, table, table_of = StreamDecoder(kind), None, None
    session = open_session("tools", zenoh_config, connect=connect)
    try:
        data = session.declare_subscriber(data_key, zenoh.handlers.RingChannel(RING_CAPACITY))
        events = session.declare_subscriber(event_key, zenoh.handlers.FifoChannel(256))
        period, lines, latest = 1.0 / rate, 0, None
        next_line = time.monotonic() + period
        while count is None or lines < count:
            # every batch goes through the decoder, so it sees the names whenever they come
            while (sample := data.try_recv()) is not None:
                batch = _decode(decoder, sample)
                if batch is not None and batch.fields is not None and batch.samples:
                    latest = batch
            while (event := events.try_recv()) is not None:
                _print(out, "# event " + _event_text(event.payload.to_bytes()))
            now = time.monotonic()
            if now >= next_line:
                if latest is not None:
                    if latest.fields != table_of:
                        table, table_of = Table(latest.fields, choose_fields(kind, chosen, latest.fields)), latest.fields
                        _print(out, table.header)
                    _print(out, table.row(latest.samples[-1]))
                    latest = None
                    lines += 1
                next_line = max(next_line + period, now)
            time.sleep(max(0.0, min(POLL_S, next_line - time.monotonic())))
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:             # `| head` has seen enough
        sys.stdout = open("/dev/null", "w")
    finally:
        try:
            session.close()
        except Exception:
            pass
    return 0


def _decode(decoder: StreamDecoder, zenoh_sample):
    """The batch, or None for a malformed one (tail shows what it can)."""
    try:
        return decoder.decode(zenoh_sample.payload.to_bytes())
    except ValueError:
        return None


def _event_text(payload: bytes) -> str:
    try:
        event = json.loads(payload)
        return f"t={float(event['t']):.3f} k={int(event['k'])} {event['kind']}: {event['text']}"
    except (ValueError, KeyError, TypeError):
        return payload.decode("utf-8", "replace")


def _print(out, line: str) -> None:
    out.write(line + "\n")
    out.flush()
