"""The loops' own record of their stalls, for whoever needs to tell a host stall from a defect.

A loop that wakes more than a period late (it then skips the missed cycles) notes the stall;
``flush()`` appends the noted ones, once a second and at the end, to the file named by the
environment variable ``RTEXO_STALL_LOG`` (nothing is written when it is unset), one line each:
``<monotonic time the loop woke, s> <stall, ms> <pid> <process>``. The monotonic clock is the
system's, so lines of several processes compare. The test suite sets it (tests/conftest.py) so a
failed timing test can be rerun only when its own processes recorded a stall.
"""
from __future__ import annotations

import os

ENV = "RTEXO_STALL_LOG"


class StallLog:
    __slots__ = ("who", "path", "pending")

    def __init__(self, who: str):
        self.who = who
        self.path = os.environ.get(ENV) or None
        self.pending: list[tuple[float, float]] = []
        if self.path is not None:
            from rtexo import background
            background.shared()                    # its thread starts now, before the loop

    def note(self, woke: float, seconds: float) -> None:
        if self.path is not None and len(self.pending) < 10_000:
            self.pending.append((woke, seconds))

    def flush(self) -> None:
        """Queue the noted stalls for the process's writer thread (rtexo.background): the loop
        never waits on the file."""
        if not self.pending or self.path is None:
            return
        from rtexo import background
        lines = "".join(f"{t:.6f} {s * 1e3:.3f} {os.getpid()} {self.who}\n" for t, s in self.pending)
        self.pending.clear()
        background.shared().call(lambda: _append(self.path, lines))


def _append(path: str, lines: str) -> None:
    try:
        with open(path, "a") as fh:                # one write of whole lines: appends do not interleave
            fh.write(lines)
    except OSError:
        pass                                       # diagnostics only: never a reason to fail
