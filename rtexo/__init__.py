"""rtexo: bounded-action joint-space impedance control of an EMG-driven exoskeleton."""

__version__ = "0.1.0"

from rtexo import compiled as _compiled   # noqa: E402 - before any hot module is imported

_compiled.install()
