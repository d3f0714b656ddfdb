"""A host-stall witness for the test session (tests/conftest.py starts it).

It sleeps 2 ms at a time under SCHED_FIFO 50 (below the controller's 80 and the plant's 79, so it
never delays them) and appends "monotonic_end_s stall_ms" to the file named by argv[1] whenever a
sleep ends more than 5 ms late: the VM was stalled, or every core was taken. CLOCK_MONOTONIC is
one clock for all processes, so the test session can tell whether a failed realtime test
overlapped such a stall. Exits when its parent (the pytest process) goes away.
"""
import os
import sys
import time


def main() -> int:
    path, parent = sys.argv[1], os.getppid()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except (PermissionError, OSError, AttributeError):
        pass                                   # without it, contention also reads as a stall
    period, late_ms = 0.002, 5.0
    with open(path, "a", buffering=1) as out:
        out.write("# witness started\n")
        checked = time.monotonic()
        while True:
            t0 = time.monotonic()
            time.sleep(period)
            t1 = time.monotonic()
            over = (t1 - t0 - period) * 1e3
            if over > late_ms:
                out.write(f"{t1:.6f} {over:.1f}\n")
            if t1 - checked > 1.0:
                checked = t1
                if os.getppid() != parent:
                    return 0


if __name__ == "__main__":
    sys.exit(main())
