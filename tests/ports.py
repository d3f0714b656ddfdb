"""Ports for the tests' buses and zenoh sessions: below the kernel's ephemeral range and free now.

A random port in the ephemeral range (32768-60999 here) can be taken at any moment by the
kernel for an outgoing connection (zenoh's clients, the recorder's connections): a run failed
with "Address already in use" on a zenoh listener that way. Ports below the range are handed
out only on request, so only another test's choice can collide, and each choice is checked free
(TCP and UDP on 127.0.0.1) when it is made.
"""
from __future__ import annotations

import random
import socket

_LOW = 20000


def _ephemeral_low() -> int:
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


_HIGH = max(_LOW + 1000, _ephemeral_low()) - 1


def _free(port: int) -> bool:
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_port() -> int:
    """A port below the ephemeral range that nothing on this host holds now."""
    for _ in range(200):
        port = random.randint(_LOW, _HIGH)
        if _free(port):
            return port
    raise RuntimeError(f"no free port in {_LOW}..{_HIGH}")
