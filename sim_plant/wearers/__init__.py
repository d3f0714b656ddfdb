"""Wearer models, chosen by name: each yields one raw EMG sample per muscle per cycle (mV) and,
where it knows one, the torque its prescribed activation produces.

A wearer model has ``block(b) -> ndarray (muscles, 1000)`` (raw EMG in mV of every configured
muscle for cycles [1000 b, 1000 (b + 1)), asked for in order), ``sample(k)`` (one cycle's
samples, for tools and tests), ``activation_torque(k) -> (tau1, tau2) | None`` and
``describe() -> dict`` for the report. Adding one is adding a module and a line in REGISTRY.
"""
from __future__ import annotations

from typing import Callable, Protocol

from rtexo.config import Config


class Wearer(Protocol):
    name: str

    def block(self, b: int): ...

    def sample(self, k: int) -> tuple[float, ...]: ...

    def activation_torque(self, k: int) -> tuple[float, float] | None: ...

    def describe(self) -> dict: ...


def _synthetic(cfg: Config, arg: str | None) -> Wearer:
    from sim_plant.wearers.synthetic import SyntheticWearer
    return SyntheticWearer(cfg)


def _replay(cfg: Config, arg: str | None) -> Wearer:
    from sim_plant.wearers.replay import ReplayWearer
    return ReplayWearer(cfg, arg or cfg.wearer.replay_csv)


REGISTRY: dict[str, Callable[[Config, str | None], Wearer]] = {"synthetic": _synthetic, "replay": _replay}


def parse_spec(spec: str) -> tuple[str, str | None]:
    """'synthetic' or 'replay:PATH' -> (name, argument)."""
    name, _, arg = spec.partition(":")
    return name, (arg or None)


def make(spec: str, cfg: Config) -> Wearer:
    name, arg = parse_spec(spec)
    try:
        factory = REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown wearer model {name!r}; choose one of: synthetic, replay:CSV") from None
    return factory(cfg, arg)
