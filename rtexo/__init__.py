"""rtexo: bounded-action joint-space impedance control of an EMG-driven exoskeleton."""

__version__ = "0.1.0"
