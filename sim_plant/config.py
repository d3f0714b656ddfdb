"""The plant simulator's own config section (``plant:``): the arm's initial state and integrator,
the emulated drives' protections and the wearer. The controller never reads it; rtexo/config.py
validates the rest of the file and hands this section over raw, and it crosses into the
simulator once, here, with the same key-path errors. Wearer models own their sub-sections
(``plant.wearer.<model>``), registered in sim_plant/wearers.
"""
from __future__ import annotations

from typing import Literal, Union

import msgspec

from rtexo.config import Config, ConfigError, RobotModel, convert, per_joint_fields
from rtexo.schema import Number, Positive, Section, integer, number, per_joint


class Drives(Section):
    """The emulated CiA 402 drives' own protections."""
    quick_stop_damping: per_joint(Positive)   # Nm s/rad: bounded damping on the drive's own velocity
    command_timeout_s: number(gt=0, le=10) = 0.1
    quick_stop_max_s: number(gt=0, le=10) = 0.3
    standstill_velocity: Positive = 0.02


def _wearer_type():
    from sim_plant import wearers
    names = tuple(wearers.settings_types())
    models = [(name, Union[cls, None], None) for name, cls in wearers.settings_types().items()]
    from sim_plant import truth
    common = [("model", Literal[names], "synthetic"),
              ("torque_source", Literal["emg_model", "activation"], "emg_model"),
              ("mismatch", Union[truth.Mismatch, None], None)]
    return msgspec.defstruct("Wearer", common + models, bases=(Section,), frozen=True,
                             forbid_unknown_fields=True, kw_only=True)


# which wearer model produces the EMG (each owns its sub-section), and what acts on the arm:
# emg_model (the paper's simulation), the Hill model applied to the wearer's own EMG through the
# same pre-processing; activation, the Hill model of the prescribed activation, so estimation
# noise acts as a disturbance; mismatch: how the wearer differs from the controller's model of
# the wearer (sim_plant/truth.py)
Wearer = _wearer_type()


class PlantSection(Section):
    initial_q: per_joint(Number)
    initial_dq: per_joint(Number)
    drives: Drives
    wearer: Wearer
    substeps: integer(ge=1, le=100) = 2      # RK4 sub-steps per cycle
    # the plant's own rigid-body model (model mismatch): theta of the closed form (robot.model
    # kind paper2dof), or a model section of any kind (e.g. a URDF with other masses)
    theta: tuple[Number, ...] | None = None
    model: RobotModel | None = None
    spin_poll: bool = True    # busy-poll the bus while frames are due (realtime, SCHED_FIFO only)
    prepare_answer: bool = True   # make the next SYNC's answer once the commands are in (PlantNode.prepare)


class PlantConfig:
    """The whole configuration as the simulator sees it: the controller's (``.cfg``, with the
    joints, devices and muscles) and its own section (``.plant``)."""

    def __init__(self, cfg: Config, plant: PlantSection):
        self.cfg, self.plant = cfg, plant

    def model(self):
        """A new rigid-body model of the arm the plant integrates (rtexo.dynamics; one per node:
        a URDF model's buffers serve one thread): plant.model, or robot.model with plant.theta."""
        from rtexo import dynamics
        plant, robot = self.plant, self.cfg.robot.model
        if plant.model is not None:
            return dynamics.make(self.cfg, plant.model, "plant.model")
        if plant.theta is not None:
            return dynamics.make(self.cfg, msgspec.structs.replace(robot, theta=plant.theta), "plant.theta")
        return dynamics.make(self.cfg)

    @property
    def wearer(self):
        return self.plant.wearer

    def wearer_section(self, model: str):
        """The settings of wearer model ``model`` (its sub-section; defaults when absent)."""
        section = getattr(self.plant.wearer, model)
        if section is None:
            from sim_plant import wearers
            return convert({}, wearers.settings_types()[model], self.cfg.source, f"plant.wearer.{model}")
        return section


def plant_config(cfg: Config) -> PlantConfig:
    """Validate the ``plant:`` section of ``cfg``; ConfigError with its key path."""
    section = convert(cfg.plant, PlantSection, cfg.source, "plant")
    n = cfg.n_joints
    for path, value in per_joint_fields(section, "plant"):
        if value is not None and len(value) != n:
            raise ConfigError(cfg.source, path, f"a list of {n} items, one per joint ({', '.join(cfg.joint_names)})",
                              list(value))
    if section.theta is not None:
        robot = cfg.robot.model
        if section.model is not None or robot.tag != "paper2dof":
            raise ConfigError(cfg.source, "plant.theta", "no theta here unless robot.model is the closed form "
                              "(kind paper2dof) and plant.model is absent: give the plant's own model as "
                              "plant.model", list(section.theta))
        if len(section.theta) != len(robot.theta):
            raise ConfigError(cfg.source, "plant.theta", f"a list of {len(robot.theta)} numbers "
                              "(the robot model's parameters)", list(section.theta))
    pc = PlantConfig(cfg, section)
    pc.model()                                 # its errors now, with their key paths
    from sim_plant import wearers
    wearers.check(pc)
    return pc


def load(path=None) -> PlantConfig:
    from rtexo.config import load_config
    return plant_config(load_config(path))
