"""Host-stall evidence for the test session: what tests/conftest.py reruns a failed `realtime`
test on, and what it reports.

Evidence that counts for a rerun is the test's own processes' record: the loops of `rtexo run`
and `sim-plant run` append every stall of theirs (a wake-up more than a period late) to the file
in $RTEXO_STALL_LOG (rtexo/stall_log.py), which the session sets for every process it starts;
and what a test notes of its processes (``note``: the plant's longest stall from its exit line,
the controller's worst wake-up). The witness (tests/stall_witness.py, SCHED_FIFO 50, 2 ms sleeps)
only reports: a stall it saw in its own process proves nothing about the test's."""
from __future__ import annotations

STALL_MS = 10.0          # off schedule longer than this: the host stalled it
_noted: list[float] = []
_intended: list[tuple[float, float]] = []   # (monotonic start, end) s: the test froze its own process
_witness: dict = {}      # "path" of its log, "proc"
_session: dict = {}      # "stall_log": the processes' own stall log


def note(ms: float) -> None:
    """A process of the running test was off its schedule for ``ms``."""
    _noted.append(ms)


def intended(t0: float, t1: float) -> None:
    """The running test itself froze one of its processes over [t0, t1] (SIGSTOP): a stall of it
    there is the test's doing, not the host's, and is no evidence for a rerun."""
    _intended.append((t0, t1))


def reset() -> None:
    _noted.clear()
    _intended.clear()


def _read(path: str | None) -> list[tuple[float, float]]:
    """(monotonic end s, length ms) of each line of a stall log."""
    if not path:
        return []
    try:
        with open(path) as fh:
            return [(float(parts[0]), float(parts[1])) for parts in (line.split() for line in fh)
                    if len(parts) >= 2 and not parts[0].startswith("#")]
    except (OSError, ValueError):
        return []


def witness_log() -> list[tuple[float, float]]:
    """(monotonic end s, length ms) of every late wake-up the witness logged."""
    return _read(_witness.get("path"))


def process_log() -> list[tuple[float, float]]:
    """(monotonic time the loop woke, stall ms) of every stall the services' loops recorded."""
    return _read(_session.get("stall_log"))


def longest(t0: float, t1: float) -> float:
    """The longest stall (ms) the running test's own processes recorded in [t0, t1]."""
    seen = [ms for end, ms in process_log() if end >= t0 and end - ms / 1e3 <= t1 + 0.1
            and not any(end - ms / 1e3 <= b + 0.1 and end >= a for a, b in _intended)]
    return max(seen + _noted, default=0.0)


def witnessed(t0: float, t1: float) -> float:
    """The longest stall (ms) the witness saw in [t0, t1] (reported, not evidence)."""
    seen = [ms for end, ms in witness_log() if end >= t0 and end - ms / 1e3 <= t1 + 0.1]
    return max(seen, default=0.0)
