"""In-process simulation: the controller node and the plant node in one process, frames passed
directly, no clock. The same nodes run over CAN in the services; only transport and time differ.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rtexo.config import Config
from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS
from rtexo.node import ControllerNode
from sim_plant import wearers
from sim_plant.node import PlantNode


@dataclass
class RunResult:
    controller: str
    state: np.ndarray            # (cycles, len(STATE_FIELDS)), float64
    truth: np.ndarray            # (cycles, len(TRUTH_FIELDS))
    wearer: dict = field(default_factory=dict)
    wall_seconds: float = 0.0
    counters: dict = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        return self.state[:, STATE_FIELDS.index(name)]

    def truth_column(self, name: str) -> np.ndarray:
        return self.truth[:, TRUTH_FIELDS.index(name)]


def simulate(cfg: Config, controller: str = "jsic", human: str = "synthetic",
             duration: float | None = None, progress=None) -> RunResult:
    wearer = wearers.make(human, cfg)
    mvc = tuple(getattr(wearer, "mvc", None) or (m.mvc for m in cfg.emg.muscles))
    ctrl = ControllerNode(cfg, controller, mvc)
    plant = PlantNode(cfg, wearer, mvc)
    steps = int(round((duration if duration is not None else cfg.cycle.duration) / cfg.cycle.dt))
    states, truths = [], []
    ingest, cycle = ctrl.ingest, ctrl.cycle
    on_sync, on_frame, advance = plant.on_sync, plant.on_frame, plant.advance
    add_state, add_truth = states.append, truths.append
    every = max(1, steps // 20)
    t0 = time.perf_counter()
    for k in range(steps):
        frames, truth = on_sync(k)
        for can_id, data in frames:
            ingest(can_id, data)
        commands, sample = cycle(k)
        for can_id, data in commands:
            on_frame(can_id, data)
        advance()
        add_state(sample)
        add_truth(truth)
        if progress is not None and k % every == 0:
            progress(k, steps)
    wall = time.perf_counter() - t0
    return RunResult(controller, np.array(states, dtype=np.float64), np.array(truths, dtype=np.float64),
                     wearer.describe(), wall,
                     {"frames_in": ctrl.frames_in, "frames_bad": ctrl.frames_bad, "stale_cycles": ctrl.stale_inputs})
