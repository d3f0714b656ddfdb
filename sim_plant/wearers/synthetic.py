"""A synthetic wearer: a prescribed elbow-torque profile, split into biceps/triceps activations,
synthesised as raw surface EMG.

The EMG of muscle j is band-limited Gaussian noise with a Shwedyk-type spectrum
(s w_h^2 / ((s + w_l)(s + w_h)^2), median frequency near 80 Hz like real biceps) whose standard
deviation follows the activation, plus white baseline noise. The amplitude is calibrated so that
the configured pre-processing (high-pass, rectify, low-pass) recovers e_j MVC_j, with e_j the
normalised EMG that gives activation a_j through (4). Everything is seeded and generated in
fixed one-second blocks seeded by (seed, muscle, block), so the same seed gives the same samples
in any process, for any block.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import signal

from rtexo import muscles as muscle_models
from rtexo import libm
from rtexo.config import ConfigError
from rtexo.emg import JointTorqueBound, design_highpass
from rtexo.gsf import sigma_s_inverse
from rtexo.muscles.hill import inverse_activation
from rtexo.schema import Name, NonNegative, Positive, Section, integer, number

BLOCK = 1000


class Settings(Section):
    """The prescribed torque profile on one joint (Fig. 1-like: small for ramp_start_s, then a
    rise towards peak_nm) split between its muscles by co_contraction (the fraction of the
    activation the second and later muscles get relative to the first), and the synthetic
    sEMG: band-limited Gaussian noise (Shwedyk spectrum, poles f_low / f_high) whose standard
    deviation follows the activation, plus white baseline noise."""
    joint: Name = "elbow"
    seed: integer(ge=0) = 0
    baseline_nm: NonNegative = 0.4
    baseline_wobble_nm: NonNegative = 0.25
    wobble_hz: NonNegative = 0.35
    ramp_start_s: NonNegative = 8.0
    ramp_end_s: Positive = 36.0
    peak_nm: NonNegative = 8.3
    co_contraction: number(ge=0, le=1) = 0.6
    spectrum_f_low_hz: Positive = 60.0
    spectrum_f_high_hz: Positive = 120.0
    baseline_noise_mV: NonNegative = 0.004


def check(pc, w: Settings) -> None:
    cfg, src = pc.cfg, pc.cfg.source
    if w.joint not in cfg.joint_names:
        raise ConfigError(src, "plant.wearer.synthetic.joint", f"a joint name ({', '.join(cfg.joint_names)})", w.joint)
    if w.ramp_end_s <= w.ramp_start_s:
        raise ConfigError(src, "plant.wearer.synthetic.ramp_end_s", f"a time after ramp_start_s = {w.ramp_start_s:g}",
                          w.ramp_end_s)
    if w.spectrum_f_high_hz <= w.spectrum_f_low_hz:
        raise ConfigError(src, "plant.wearer.synthetic.spectrum_f_high_hz",
                          f"more than spectrum_f_low_hz = {w.spectrum_f_low_hz:g}", w.spectrum_f_high_hz)


def shaping_filter(f_low: float, f_high: float, fs: float):
    """Discrete (bilinear) Shwedyk spectrum shaping filter as SOS, normalised to unit output
    variance for unit white input."""
    wl, wh = 2 * math.pi * f_low, 2 * math.pi * f_high
    z, p, k = signal.bilinear_zpk([0.0], [-wl, -wh, -wh], wh * wh, fs)
    sos = signal.zpk2sos(z, p, k)
    _, h = signal.sosfreqz(sos, worN=8192, fs=fs)
    power = np.mean(np.abs(h) ** 2)  # variance of the output for unit white input
    sos[0, :3] /= math.sqrt(power)
    return sos


class Wearer:
    name = "synthetic"

    def __init__(self, pc, settings: Settings, arg: str | None = None):
        cfg = pc.cfg
        self.cfg = cfg
        w, emg = settings, cfg.emg
        self.w, self.dt, self.fs = w, cfg.cycle.dt, emg.sample_rate
        muscles = emg.muscles
        self.muscles = [muscle_models.make(m) for m in muscles]
        self.k_A = [m.k_A for m in self.muscles]
        self.mvc = [m.mvc for m in muscles]
        # activation split: the first muscle carries a, the others co_contraction * a
        self.share = [1.0 if j == 0 else w.co_contraction for j in range(len(muscles))]
        joint = w.joint
        self.joint = cfg.joint_index(joint)          # the joint the profile drives
        self.active_gain = sum(s * h.active_gain * h.moment_arms[joint] for s, h in zip(self.share, self.muscles)
                               if joint in h.moment_arms)
        self.passive = sum(h.passive_force * h.moment_arms[joint] for h in self.muscles if joint in h.moment_arms)
        if muscles and self.active_gain <= 0:
            raise ConfigError(cfg.source, "plant.wearer.synthetic.co_contraction",
                              f"a split whose net active torque on the {joint} is positive")
        self.bound = JointTorqueBound(emg)
        M_e = emg.M_e[self.joint]
        self.M_e, self.L_e = M_e, emg.L_e_ratio * M_e
        self.shape_sos = shaping_filter(w.spectrum_f_low_hz, w.spectrum_f_high_hz, self.fs)
        # calibration: std of the high-passed shaped noise, so HP + rectify + LP recovers e * MVC
        _, h_shape = signal.sosfreqz(self.shape_sos, worN=8192, fs=self.fs)
        _, h_hp = signal.sosfreqz(design_highpass(emg), worN=8192, fs=self.fs)
        hp_std = math.sqrt(np.mean(np.abs(h_shape * h_hp) ** 2))
        self.gain = 1.0 / (math.sqrt(2.0 / math.pi) * hp_std)
        self._zi = [np.zeros((self.shape_sos.shape[0], 2)) for _ in muscles]
        self.n_muscles = len(muscles)
        self._block_index = -1
        self._prepared: tuple | None = None    # (b, amplitudes): prepare(b)'s part of block b
        self._block: list[list[float]] = []
        self.saturated = False

    # --- the prescribed torque ---------------------------------------------------------------
    def period(self) -> float:
        return self.w.ramp_end_s + self.w.ramp_start_s

    def profile(self, t: float) -> float:
        """Elbow torque the wearer means to apply (Nm): baseline with a slow wobble, a cosine rise
        from ramp_start_s to peak_nm at ramp_end_s, then a relaxation of ramp_start_s; periodic."""
        w = self.w
        t = t % self.period()
        wobble = w.baseline_wobble_nm * math.sin(2 * math.pi * w.wobble_hz * t)
        rise = max(0.0, w.peak_nm - w.baseline_nm - w.baseline_wobble_nm)
        if t <= w.ramp_start_s:
            ramp = 0.0
        elif t <= w.ramp_end_s:
            ramp = rise * 0.5 * (1 - math.cos(math.pi * (t - w.ramp_start_s) / (w.ramp_end_s - w.ramp_start_s)))
        else:
            ramp = rise * 0.5 * (1 + math.cos(math.pi * (t - w.ramp_end_s) / w.ramp_start_s))
        return max(0.0, w.baseline_nm + wobble + ramp)

    def activations(self, t: float) -> list[float]:
        """Activations a_j that make the muscle model give profile(t) on the joint."""
        if self.M_e <= 0:
            return [0.0] * self.n_muscles
        u_target = float(sigma_s_inverse(self.profile(t), self.L_e, self.M_e))
        a = (u_target - self.passive) / self.active_gain
        if a > 1.0:
            self.saturated = True
        a = min(1.0, max(0.0, a))
        return [min(1.0, s * a) for s in self.share]

    def activations_block(self, t: np.ndarray) -> np.ndarray:
        """activations() for an array of times: (muscles, len(t)), vectorised (one block costs
        well under a millisecond, so the plant's answer to a SYNC never waits for it)."""
        w = self.w
        n = self.n_muscles
        if self.M_e <= 0 or n == 0:
            return np.zeros((n, len(t)))
        t = np.mod(t, self.period())
        wobble = w.baseline_wobble_nm * libm.sin(2 * np.pi * w.wobble_hz * t)
        rise = max(0.0, w.peak_nm - w.baseline_nm - w.baseline_wobble_nm)
        # the rise's and the relaxation's cosines only over their own stretch of the period
        ramp = np.zeros(len(t))
        up = (t > w.ramp_start_s) & (t <= w.ramp_end_s)
        tu = t[up]
        ramp[up] = rise * 0.5 * (1 - libm.cos(np.pi * (tu - w.ramp_start_s) / (w.ramp_end_s - w.ramp_start_s)))
        down = t > w.ramp_end_s
        td = t[down]
        ramp[down] = rise * 0.5 * (1 + libm.cos(np.pi * (td - w.ramp_end_s) / w.ramp_start_s))
        y = np.maximum(0.0, w.baseline_nm + wobble + ramp)
        u_target = sigma_s_inverse(y, self.L_e, self.M_e)
        a = (u_target - self.passive) / self.active_gain
        if np.any(a > 1.0):
            self.saturated = True
        a = np.clip(a, 0.0, 1.0)
        return np.array([np.minimum(1.0, s * a) for s in self.share])

    def activation_torque(self, k: int) -> list[float]:
        """(11)-(12) of the prescribed activations: the torque the wearer means, per joint."""
        a = self.activations(k * self.dt)
        names = self.cfg.joint_names
        u = [0.0] * len(names)
        for aj, h in zip(a, self.muscles):
            for joint in h.moment_arms:
                u[names.index(joint)] += h.torque_from_activation(aj, joint)
        return [self.bound.bound(i, x) for i, x in enumerate(u)]

    # --- raw EMG -----------------------------------------------------------------------------
    def block(self, b: int) -> np.ndarray:
        """Raw EMG (muscles, BLOCK) in mV for cycles [b BLOCK, (b + 1) BLOCK). Each block's noise
        is seeded by (seed, muscle, block), so any block can be asked for; the spectrum's shaping
        filter carries its state from one block to the next and restarts after a jump (a plant
        that joins the network late starts its wearer there)."""
        if b != self._block_index:
            self._make_block(b)
        return self._array

    def prepare(self, b: int) -> None:
        """The part of block(b) that needs nothing of the block before (the activations and their
        inverse of (4)), made ahead: the plant spreads the making of a block over cycles."""
        if b != self._block_index and (self._prepared is None or self._prepared[0] != b):
            self._prepared = (b, self._amplitudes(b))

    def _amplitudes(self, b: int) -> list[np.ndarray]:
        """The normalised EMG amplitude e per muscle over block b (inverse of (4))."""
        t = (b * BLOCK + np.arange(BLOCK)) / self.fs
        acts = self.activations_block(t)
        return [inverse_activation(acts[j], self.k_A[j], log1p=libm.log1p) for j in range(self.n_muscles)]

    def _make_block(self, b: int) -> None:
        n = BLOCK
        p, self._prepared = self._prepared, None
        amplitudes = p[1] if p is not None and p[0] == b else self._amplitudes(b)
        if b != self._block_index + 1:
            self._zi = [np.zeros((self.shape_sos.shape[0], 2)) for _ in range(self.n_muscles)]
        block = []
        for j in range(self.n_muscles):
            rng = np.random.default_rng([self.w.seed, j, b])
            white = rng.standard_normal(n)
            shaped, self._zi[j] = signal.sosfilt(self.shape_sos, white, zi=self._zi[j])
            e = amplitudes[j]                                                                  # inverse of (4)
            sigma = e * self.mvc[j] * self.gain
            raw = sigma * shaped + self.w.baseline_noise_mV * rng.standard_normal(n)
            block.append(raw)
        self._array = np.array(block).reshape(self.n_muscles, n)
        self._block = [row.tolist() for row in self._array]
        self._block_index = b

    def sample(self, k: int) -> tuple[float, ...]:
        b, i = divmod(k, BLOCK)
        self.block(b)
        return tuple(ch[i] for ch in self._block)

    def describe(self) -> dict:
        w = self.w
        return {"model": "synthetic", "joint": w.joint, "seed": w.seed, "peak_nm": w.peak_nm, "ramp_start_s": w.ramp_start_s,
                "ramp_end_s": w.ramp_end_s, "co_contraction": w.co_contraction,
                "spectrum_hz": [w.spectrum_f_low_hz, w.spectrum_f_high_hz],
                "mvc_mV": self.mvc, "mvc_source": "config", "activation_saturated": self.saturated}

