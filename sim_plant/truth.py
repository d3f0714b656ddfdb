"""The wearer's true joint torque, what acts on the arm: the plant's side of the EMG-to-torque
chain. By default (the paper's simulation) the same muscle model and pre-processing as the
controller's estimator, applied to the wearer's EMG a block at a time, so the estimate differs
from the truth only by transport, one cycle and quantisation.

Model mismatch (SPEC section 11; ``plant.wearer.mismatch``): the wearer is not the model the
controller compensates with. Each knob changes the truth only, never the EMG the controller
reads (except ``emg_noise_mV``, which changes only what it reads):

- ``hill``: the wearer's muscle parameters off the configured ones by a fraction,
  ``true = configured * (1 + fraction)``: f_M0 (scales the whole force (5), active and passive),
  k_A of (4), the normalised length l of (8) and (10), every moment arm of (11), and the MVC (the
  controller's calibration is off: the true normalised EMG is envelope / (MVC (1 + fraction)));
- ``activation``: first-order activation dynamics between the normalised EMG e (neural
  excitation) and the activation (4) acts on (Zajac 1989; CEINMS' twitch filter plays this
  part): ``a_f <- a_f + (1 - exp(-dt / tau)) (e - a_f)`` with tau = tau_act_ms while e > a_f
  (rising) and tau_deact_ms otherwise, exact for e held over a sample;
- ``delay_ms``: the electromechanical delay, the muscle's force lagging its EMG: the truth torque
  of sample k is that of sample k - d, d = round(delay / dt) (the first d samples carry the torque
  of a silent EMG, the passive one);
- ``emg_noise_mV``: white Gaussian noise of this standard deviation added by the EMG sensor to
  what the amplifier sends (seeded by ``seed``, muscle and block): the controller's estimate sees
  it, the muscles do not (sim_plant/wearers: ``NoisyWearer``).

The chain with mismatch: high-pass, rectify, low-pass (the configured filters), e = envelope /
MVC_true clipped to [0, 1], activation dynamics, (4)-(11) with the true parameters, (12), delay.
With no mismatch configured the truth is EmgBlockPipeline itself (bit for bit the paper's run).
"""
from __future__ import annotations

import math

import msgspec
import numpy as np
from scipy import signal

from rtexo import muscles as muscle_models
from rtexo import libm
from rtexo.config import ConfigError
from rtexo.emg import EmgBlockPipeline, JointTorqueBound, design_highpass, design_lowpass
from rtexo.schema import NonNegative, Positive, Section, integer, number

Fraction = number(gt=-1.0, le=10.0)


class HillOffsets(Section):
    """Relative errors of the wearer's true muscle parameters (every muscle): true = configured
    x (1 + fraction)."""
    f_M0: Fraction = 0.0
    k_A: Fraction = 0.0
    l: Fraction = 0.0
    moment_arm: Fraction = 0.0
    mvc: Fraction = 0.0


class ActivationDynamics(Section):
    """First-order activation dynamics, faster rising than falling (typical 10-20 / 40-60 ms)."""
    tau_act_ms: Positive = 15.0
    tau_deact_ms: Positive = 50.0


class Mismatch(Section):
    """How the wearer differs from the controller's model of the wearer (module docstring)."""
    hill: HillOffsets | None = None
    activation: ActivationDynamics | None = None
    delay_ms: number(ge=0.0, le=1000.0) = 0.0
    emg_noise_mV: NonNegative = 0.0
    seed: integer(ge=0) = 0

    @property
    def changes_truth(self) -> bool:
        h = self.hill
        return bool(self.activation is not None or self.delay_ms > 0.0 or self.emg_noise_mV > 0.0
                    or (h is not None and any(getattr(h, f) != 0.0 for f in h.__struct_fields__)))


def mismatch(pc) -> Mismatch | None:
    """The configured mismatch, None when there is none to apply."""
    m = getattr(pc.wearer, "mismatch", None)
    return m if m is not None and m.changes_truth else None


def true_muscles(pc, m: Mismatch):
    """The wearer's true muscle settings: emg.muscles with the Hill offsets applied; ConfigError
    with the key path when a parameter leaves its model's domain."""
    cfg = pc.cfg
    h = m.hill or HillOffsets()
    out = []
    for i, s in enumerate(cfg.emg.muscles):
        changes = {}
        for field, offset in (("f_M0", h.f_M0), ("k_A", h.k_A), ("l", h.l), ("mvc", h.mvc)):
            if offset and hasattr(s, field):
                changes[field] = getattr(s, field) * (1.0 + offset)
        if h.moment_arm:
            changes["moment_arms"] = {j: r * (1.0 + h.moment_arm) for j, r in s.moment_arms.items()}
        true = msgspec.structs.replace(s, **changes)
        k_A, l = getattr(true, "k_A", -1.0), getattr(true, "l", 1.0)
        if not -3.0 <= k_A < 0.0:
            raise ConfigError(cfg.source, "plant.wearer.mismatch.hill.k_A",
                              f"an offset that keeps muscle {s.name}'s k_A in [-3, 0) (4)", h.k_A)
        if not 0.5 < l <= 1.5:
            raise ConfigError(cfg.source, "plant.wearer.mismatch.hill.l",
                              f"an offset that keeps muscle {s.name}'s l in (0.5, 1.5] (8)", h.l)
        out.append(true)
    return out


def check(pc) -> None:
    """Cross-checks of plant.wearer.mismatch (sim_plant/config.py calls it)."""
    m = mismatch(pc)
    if m is None:
        return
    if pc.wearer.torque_source != "emg_model":
        raise ConfigError(pc.cfg.source, "plant.wearer.mismatch",
                          "no mismatch with torque_source activation (it acts on the emg_model truth)",
                          pc.wearer.torque_source)
    true_muscles(pc, m)


class MismatchedTruth:
    """The truth chain with the wearer's own parameters, dynamics and delay (module docstring);
    ``process(raw)`` as EmgBlockPipeline's, carrying every state from block to block."""

    def __init__(self, pc, m: Mismatch, wearer=None):
        cfg = pc.cfg
        emg = cfg.emg
        self.dt = dt = cfg.cycle.dt
        self.wearer = wearer
        self.noise = m.emg_noise_mV > 0.0
        self.hp, self.lp = design_highpass(emg), design_lowpass(emg)
        n_m = len(emg.muscles)
        self.zi_hp = [np.zeros((self.hp.shape[0], 2)) for _ in range(n_m)]
        self.zi_lp = [np.zeros((self.lp.shape[0], 2)) for _ in range(n_m)]
        muscles = true_muscles(pc, m)
        self.models = [muscle_models.make(s) for s in muscles]
        self.inv_mvc = [1.0 / s.mvc for s in muscles]
        self.joint_names = cfg.joint_names
        self.bound = JointTorqueBound(emg)
        act = m.activation
        self.act = None
        if act is not None:
            self.act = (1.0 - math.exp(-dt / (act.tau_act_ms * 1e-3)), 1.0 - math.exp(-dt / (act.tau_deact_ms * 1e-3)))
        self.a_f = [0.0] * n_m
        self.delay = int(round(m.delay_ms * 1e-3 / dt))
        rest = self._torques([np.zeros(1) for _ in range(n_m)])
        self.tail = [np.full(self.delay, r[0]) for r in rest]

    def _torques(self, e) -> list[np.ndarray]:
        """(4)-(12) of normalised EMG amplitudes e (one array per muscle)."""
        n = len(e[0]) if e else 0
        u = [np.zeros(n) for _ in self.joint_names]
        for ej, model in zip(e, self.models):
            for joint in model.moment_arms:
                u[self.joint_names.index(joint)] += model.torque(ej, joint, exp=libm.exp)
        return [self.bound.bound_array(i, x) for i, x in enumerate(u)]

    def _dynamics(self, j: int, e: np.ndarray) -> np.ndarray:
        up, down = self.act
        a = self.a_f[j]
        out = []
        for x in e.tolist():
            a += (up if x > a else down) * (x - a)
            out.append(a)
        self.a_f[j] = a
        return np.array(out)

    def process(self, raw: np.ndarray) -> list[np.ndarray]:
        """raw: (muscles, n) in mV -> true tau per joint, each (n,)."""
        if self.noise:
            if self.wearer is None or getattr(self.wearer, "clean", None) is None:
                raise RuntimeError("plant.wearer.mismatch.emg_noise_mV: the truth model needs the wearer's clean EMG; "
                                   "build it as sim_plant.truth.make(pc, wearer) with the wearer sim_plant.wearers.make "
                                   "returned")
            from sim_plant.emg_device import SCALE_MV
            raw = np.clip(np.round(self.wearer.clean / SCALE_MV), -32768, 32767) * SCALE_MV
        e = []
        for j in range(len(self.models)):
            y, self.zi_hp[j] = signal.sosfilt(self.hp, raw[j], zi=self.zi_hp[j])
            env, self.zi_lp[j] = signal.sosfilt(self.lp, np.abs(y), zi=self.zi_lp[j])
            ej = np.clip(env * self.inv_mvc[j], 0.0, 1.0)
            e.append(self._dynamics(j, ej) if self.act is not None else ej)
        tau = self._torques(e)
        if self.delay:
            n = raw.shape[1]
            out = []
            for i, x in enumerate(tau):
                buf = np.concatenate([self.tail[i], x])
                out.append(buf[:n])
                self.tail[i] = buf[n:]
            tau = out
        return tau


def make(pc, wearer=None):
    """The truth model of a plant configuration: -> an object with ``process(raw) -> [tau per
    joint]`` for a block of raw EMG (muscles, n) in mV, carrying its state from block to block.
    ``wearer``: the plant's wearer (sim_plant.wearers.make), needed for ``emg_noise_mV`` (the
    truth sees the EMG before the sensor's noise)."""
    m = mismatch(pc)
    if m is None:
        cfg = pc.cfg
        return EmgBlockPipeline(cfg.emg, cfg.joint_names)
    return MismatchedTruth(pc, m, wearer)
