"""Control laws, chosen by name. Adding one is adding a module and a line in REGISTRY.

A law is a plain object: ``update(q, dq, ref, tau_e)`` with the measured joint state, the
reference of this cycle (q_d, q_d', q_d'', q_e, q_e', q_e'' as 2-tuples) and the EMG torque
estimate, returning ``(u1, u2, xi1, xi2, dxi1, dxi2)``: the unclamped command and the law's own
error (JS-IC: the impedance error (15); JS-TC: the tracking error; TS-IC: the task-space
impedance error). It knows nothing of time, buses or clocks; the runtime clamps u to +-T_i.
"""
from __future__ import annotations

from typing import Callable, Protocol

from rtexo.config import Config


class Law(Protocol):
    name: str
    error_space: str

    def update(self, q, dq, ref, tau_e) -> tuple[float, float, float, float, float, float]: ...


def _jsic(cfg: Config) -> Law:
    from rtexo.controllers.jsic import JSIC
    return JSIC(cfg)


def _jstc(cfg: Config) -> Law:
    from rtexo.controllers.jstc import JSTC
    return JSTC(cfg)


def _tsic(cfg: Config) -> Law:
    from rtexo.controllers.tsic import TSIC
    return TSIC(cfg)


REGISTRY: dict[str, Callable[[Config], Law]] = {"jsic": _jsic, "jstc": _jstc, "tsic": _tsic}
NAMES = tuple(REGISTRY)


def make(name: str, cfg: Config) -> Law:
    try:
        factory = REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}") from None
    return factory(cfg)
