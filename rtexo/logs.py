"""The services' logs through the standard ``logging`` module, one line per event, for a
terminal, a log shipper or the systemd journal.

Levels map to syslog priorities (syslog(3), as journald stores them in ``PRIORITY=``): a FAULT is
``err`` (3), an overrun or a degraded EMG channel ``warning`` (4), a state change ``notice`` (5;
logging has no NOTICE, it is added here at 25), the per-second statistics and other events
``info`` (6), debug 7.

Text lines (the default) read ``rtexo [   1.234 s] state: ENABLING -> RUNNING [k=812
state=RUNNING]``: seconds since logging was set up, the event's kind (fault, warning, state,
event; a record without a kind at warning or above says its level instead), the message, then
the cycle k and the controller state. When stderr is the journal's stream (systemd sets
``$JOURNAL_STREAM`` to its device:inode) each line starts with ``<N>``, journald's
SyslogLevelPrefix= convention, so ``journalctl -u rtexo-controller -p err`` lists the faults with
no journald library. ``fmt="json"`` writes one JSON object per line instead: ts, level,
priority, logger, kind, message, k, state, then every other field the call gave (on the
journal's stream with the same prefix, which journald strips: the JSON is the MESSAGE).

Logging is for the services' slow paths (events, the 1 s window): nothing here runs in a cycle.
"""
from __future__ import annotations

import json
import logging
import os
import sys
import time
from datetime import datetime, timezone
from typing import IO

NOTICE = 25
logging.addLevelName(NOTICE, "NOTICE")

# syslog priorities: LOG_CRIT 2, LOG_ERR 3, LOG_WARNING 4, LOG_NOTICE 5, LOG_INFO 6, LOG_DEBUG 7
_PRIORITIES = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (NOTICE, 5),
               (logging.INFO, 6))

# the controller's event kinds (rtexo.supervisor: state, fault, warning, event) and its statistics
KIND_LEVELS = {"fault": logging.ERROR, "warning": logging.WARNING, "state": NOTICE,
               "event": logging.INFO, "stats": logging.INFO}
# kinds a text line names before the message (the statistics line speaks for itself)
_NAMED_KINDS = frozenset({"fault", "warning", "state", "event"})
FORMATS = ("text", "json")

# attributes every LogRecord has: whatever else a record carries came as an extra
_RECORD_ATTRIBUTES = frozenset(vars(logging.makeLogRecord({}))) | {"message", "asctime", "taskName"}


def priority(levelno: int) -> int:
    """The syslog priority of a logging level (between two levels: the less severe one's)."""
    for threshold, value in _PRIORITIES:
        if levelno >= threshold:
            return value
    return 7


def log_event(logger: logging.Logger, kind: str, text: str, k: int | None = None,
              state: str | None = None, **fields) -> None:
    """One controller event as one line: ``kind`` (fault, warning, state, event, stats) picks
    the level; ``k`` (the cycle) and ``state`` (the controller state's name) travel as the
    record's extras ``k`` and ``state``, and so do ``fields``."""
    level = KIND_LEVELS.get(kind)
    if level is None:
        raise ValueError(f"log_event: kind {kind!r}: expected one of {', '.join(KIND_LEVELS)}")
    if logger.isEnabledFor(level):
        logger.log(level, text, extra={"kind": kind, "k": k, "state": state, **fields})


def extras(record: logging.LogRecord) -> dict:
    """The fields a record carries beyond logging's own (``k``, ``state``, ...)."""
    return {k: v for k, v in vars(record).items() if k not in _RECORD_ATTRIBUTES}


def journal_stream(stream: IO) -> bool:
    """True when ``stream`` is the journal's stream systemd handed this service
    (``$JOURNAL_STREAM`` is ``<device>:<inode>`` of it; a child's inherited stderr that was
    redirected elsewhere does not match)."""
    value = os.environ.get("JOURNAL_STREAM", "")
    try:
        device, inode = (int(part) for part in value.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (device, inode)


class TextFormatter(logging.Formatter):
    """``<program> [seconds] kind: message [k=.. state=..]``, with the ``<N>`` priority prefix
    when ``journal``. Other extras are for the JSON lines: the message already says them."""

    def __init__(self, program: str = "rtexo", journal: bool = False, t0: float | None = None):
        super().__init__()
        self.program, self.journal = program, journal
        self.t0 = time.time() if t0 is None else t0

    def format(self, record: logging.LogRecord) -> str:
        kind = getattr(record, "kind", None)
        if kind in _NAMED_KINDS:
            head = f"{kind}: "
        elif kind is None and record.levelno >= logging.WARNING:
            head = f"{record.levelname.lower()}: "
        else:
            head = ""
        k, state = getattr(record, "k", None), getattr(record, "state", None)
        tags = ([f"k={k}"] if k is not None else []) + ([f"state={state}"] if state else [])
        line = (f"{self.program} [{record.created - self.t0:8.3f} s] {head}{record.getMessage()}"
                + (f" [{' '.join(tags)}]" if tags else ""))
        if record.exc_info:
            line += " " + " | ".join(self.formatException(record.exc_info).splitlines())
        line = " ".join(line.splitlines())                 # one event, one line
        return f"<{priority(record.levelno)}>{line}" if self.journal else line


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ts (UTC, ISO 8601), level, priority, logger, kind, message, k,
    state, then the record's other extras; the ``<N>`` priority prefix when ``journal``."""

    def __init__(self, journal: bool = False):
        super().__init__()
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        document = {"ts": datetime.fromtimestamp(record.created, timezone.utc).isoformat(timespec="microseconds"),
                    "level": record.levelname, "priority": priority(record.levelno), "logger": record.name,
                    "kind": None, "message": record.getMessage(), "k": None, "state": None}
        document.update(extras(record))
        if record.exc_info:
            document["exception"] = self.formatException(record.exc_info)
        line = json.dumps(_nulled(document), default=str)
        return f"<{document['priority']}>{line}" if self.journal else line


def _nulled(document: dict) -> dict:
    """JSON has no NaN or infinity: such a field is written as null."""
    return {k: None if isinstance(v, float) and not (v == v and abs(v) != float("inf")) else v
            for k, v in document.items()}


class BackgroundStreamHandler(logging.StreamHandler):
    """A StreamHandler whose lines are formatted in the caller's thread and written by the
    process's writer thread (rtexo.background): a loop that logs never waits on a slow stderr
    (a file on a busy disk, a full pipe). Queued lines are written at exit."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            from rtexo import background
            background.shared().write(self.stream, self.format(record) + self.terminator, flush=True)
        except Exception:
            self.handleError(record)


def setup_logging(fmt: str = "text", level: int | str = logging.INFO, stream: IO | None = None, *,
                  program: str = "rtexo", logger: str = "rtexo", background: bool = False) -> logging.Handler:
    """Send the ``logger`` hierarchy's records at ``level`` and above to ``stream`` (default
    stderr) as ``fmt`` ("text" or "json") lines; -> the handler. Calling it again replaces the
    handler it installed before. The records do not also go to the root logger. ``background``:
    the lines are written by the writer thread (the services' 1 kHz loops)."""
    if fmt not in FORMATS:
        raise ValueError(f"log format {fmt!r}: expected text or json")
    stream = sys.stderr if stream is None else stream
    handler = BackgroundStreamHandler(stream) if background else logging.StreamHandler(stream)
    journal = journal_stream(stream)
    handler.setFormatter(JsonFormatter(journal) if fmt == "json" else TextFormatter(program, journal=journal))
    handler._rtexo = True                                  # type: ignore[attr-defined]
    target = logging.getLogger(logger)
    for old in [h for h in target.handlers if getattr(h, "_rtexo", False)]:
        target.removeHandler(old)
    target.addHandler(handler)
    target.setLevel(level)
    target.propagate = False
    return handler
