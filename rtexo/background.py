"""File writes off the 1 kHz loop: a writer thread that takes whole byte chunks from a queue.

A write(2) to a file on a disk file system may block (ext4 journal commits, dirty-page
throttling while other processes write), and the loops' recordings (rtexo.recording.SampleLog),
their stall logs and the services' log lines were written from the loop's own thread, so a
slow disk would have stalled the cycle. The loop now only appends to an in-memory queue (a
C-implemented SimpleQueue: no lock held across a write); this thread does the system calls,
during which it does not hold the GIL, so a slow disk delays the file, never the cycle. (On
this VM's disk an A/B of 6 realtime rehearsals each way showed no difference in the loop's
figures: the host's own stalls dominate; the hazard is the one every RT loop avoids.) The
thread is started before the loop (before mlockall, with a small stack) and woken a few times
a second (64 KiB chunks, the per-second log lines). When the loop gets SCHED_FIFO, the thread
gets SCHED_FIFO 1 (rtexo.runtime.configure_realtime): at SCHED_OTHER, a CPU-bound neighbour
preempted it while it held the GIL and the loop waited (priority inversion). Beside
`python3 -c 'while True: pass'`, 3 of 13 runs of test_logs' drive-fault case had the loop
stall about 100 ms and the drive fault early at SCHED_OTHER; at SCHED_FIFO 1, 0 of 10.
"""
from __future__ import annotations

import atexit
import os
import queue
import threading

class BackgroundWriter:
    """Appends chunks to files in a daemon thread, in the order they were queued.
    ``write(f, data, flush)``: ``f`` an open file object (binary or text, as its data);
    ``call(fn)`` runs fn there; ``drain()`` (module) waits until what was queued is written."""

    def __init__(self, name: str = "rtexo-writer"):
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.errors = 0
        old = threading.stack_size()
        try:
            threading.stack_size(256 * 1024)      # under mlockall every page of a stack is locked
        except (ValueError, RuntimeError):
            pass
        try:
            self._thread = threading.Thread(target=self._drain, name=name, daemon=True)
            self._thread.start()
        finally:
            try:
                threading.stack_size(old)
            except (ValueError, RuntimeError):
                pass

    def write(self, f, data, flush: bool = False) -> None:
        self._q.put((f, data, flush))

    def call(self, fn) -> None:
        """Run ``fn()`` in the writer thread, after what was queued before it."""
        self._q.put((None, fn, False))

    def _drain(self) -> None:
        while True:
            f, data, flush = self._q.get()
            try:
                if f is None:
                    data()
                    continue
                f.write(data)
                if flush:
                    f.flush()
            except (OSError, ValueError):
                self.errors += 1          # a full disk or a closed file: counted, never raised in the loop

def shared() -> BackgroundWriter:
    """The process's writer thread (started on first use)."""
    global _SHARED
    if _SHARED is None or not _SHARED._thread.is_alive():
        _SHARED = BackgroundWriter()
        atexit.register(drain)                # what the loop queued is in its files when the process ends
        if _PRIORITY:
            realtime(_PRIORITY)
    return _SHARED


_SHARED: BackgroundWriter | None = None
_PRIORITY = 0                                  # SCHED_FIFO priority for the writer thread (0: leave it)


def realtime(priority: int) -> bool:
    """Run the process's writer thread (if started) at SCHED_FIFO ``priority`` (below the
    loop's): it then never holds the GIL while a CPU-bound neighbour runs in its place.
    -> whether it was set (it needs the permission the loop's own SCHED_FIFO needed). A thread
    started later is given the same priority."""
    global _PRIORITY
    _PRIORITY = priority
    if _SHARED is None or not _SHARED._thread.is_alive() or _SHARED._thread.native_id is None:
        return False
    try:
        os.sched_setscheduler(_SHARED._thread.native_id, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, OSError, AttributeError):
        return False


def drain() -> None:
    """Wait until everything queued so far is written (at the end of a run)."""
    if _SHARED is not None and _SHARED._thread.is_alive():
        done = threading.Event()
        _SHARED.call(done.set)
        done.wait(30.0)


__all__ = ["BackgroundWriter", "shared", "realtime", "drain"]
