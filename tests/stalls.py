"""Host-stall evidence for the test session: what tests/conftest.py reruns a failed `realtime`
test on. Two sources: the session's witness (tests/stall_witness.py: the VM stalled, or every
core was taken) and what a test's own processes report (``note``: the plant's longest stall, the
controller's worst wake-up), which the witness may miss when only one process was held up."""
from __future__ import annotations

STALL_MS = 10.0          # off schedule longer than this: the host stalled it
_noted: list[float] = []
_witness: dict = {}      # "path" of its log, "proc"


def note(ms: float) -> None:
    """A process of the running test was off its schedule for ``ms``."""
    _noted.append(ms)


def reset() -> None:
    _noted.clear()


def witness_log() -> list[tuple[float, float]]:
    """(monotonic end s, length ms) of every late wake-up the witness logged."""
    try:
        with open(_witness["path"]) as fh:
            return [(float(a), float(b)) for a, b in (line.split() for line in fh if not line.startswith("#"))]
    except (KeyError, OSError, ValueError):
        return []


def longest(t0: float, t1: float) -> float:
    """The longest stall (ms) noted by the running test or seen by the witness in [t0, t1]."""
    seen = [ms for end, ms in witness_log() if end >= t0 and end - ms / 1e3 <= t1 + 0.1]
    return max(seen + _noted, default=0.0)
