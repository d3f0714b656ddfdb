"""rtexo-telemetry tail: the live telemetry as a decimated table in the terminal.

A header with the chosen fields, then, every 1/rate s, the latest sample received (a line only
when a new sample came in); the controller's events are printed as they arrive, as ``#`` lines
so the table stays machine-readable. The data subscriber keeps only the newest messages (a ring):
a slow terminal never backs up the publishers.
"""
from __future__ import annotations

import json
import math
import sys
import time

from rtexo.fields import INT_FIELDS, TRUTH_INT_FIELDS
from rtexo.telemetry import FIELDS, KIND_STATE, KIND_TRUTH, decode_batch, keys, open_session

DEFAULT_FIELDS = {KIND_STATE: ("t", "k", "q1", "q2", "qd1", "qd2", "tau1", "tau2"),
                  KIND_TRUTH: ("t", "k", "q1", "q2", "tau_e1", "tau_e2", "tau1", "tau2")}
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


def choose_fields(kind: int, spec: str | None) -> tuple[str, ...]:
    names = FIELDS[kind]
    if spec is None:
        return DEFAULT_FIELDS[kind]
    chosen = tuple(name.strip() for name in spec.split(",") if name.strip())
    unknown = [name for name in chosen if name not in names]
    if unknown or not chosen:
        what = "state" if kind == KIND_STATE else "truth"
        raise TailError(f"--fields: {'unknown field ' + ', '.join(unknown) if unknown else 'no fields'}; "
                        f"the {what} fields are {','.join(names)}")
    return chosen


class Table:
    """Fixed-width columns: integers as integers, t in ms resolution, the rest as 6-digit %g."""

    def __init__(self, kind: int, names: tuple[str, ...]):
        all_names = FIELDS[kind]
        integers = INT_FIELDS | TRUTH_INT_FIELDS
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
    names = choose_fields(kind, fields)
    for key in (data_key, event_key):
        try:
            zenoh.KeyExpr(key)
        except Exception:
            raise TailError(f"KEYEXPR {key!r}: not a valid zenoh key expression") from None
    table = Table(kind, names)
    session = open_session("tools", zenoh_config, connect=connect)
    try:
        data = session.declare_subscriber(data_key, zenoh.handlers.RingChannel(RING_CAPACITY))
        events = session.declare_subscriber(event_key, zenoh.handlers.FifoChannel(256))
        _print(out, table.header)
        period, lines, latest = 1.0 / rate, 0, None
        next_line = time.monotonic() + period
        while count is None or lines < count:
            while (sample := data.try_recv()) is not None:
                latest = sample
            while (event := events.try_recv()) is not None:
                _print(out, "# event " + _event_text(event.payload.to_bytes()))
            now = time.monotonic()
            if now >= next_line:
                if latest is not None:
                    row = _last_sample(latest, kind)
                    latest = None
                    if row is not None:
                        _print(out, table.row(row))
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


def _last_sample(zenoh_sample, kind: int):
    try:
        got_kind, _, samples = decode_batch(zenoh_sample.payload.to_bytes())
    except ValueError:
        return None
    return samples[-1] if samples and got_kind == kind else None


def _event_text(payload: bytes) -> str:
    try:
        event = json.loads(payload)
        return f"t={float(event['t']):.3f} k={int(event['k'])} {event['kind']}: {event['text']}"
    except (ValueError, KeyError, TypeError):
        return payload.decode("utf-8", "replace")


def _print(out, line: str) -> None:
    out.write(line + "\n")
    out.flush()
