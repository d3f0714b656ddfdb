"""A synthetic wearer: a prescribed elbow-torque profile, split into biceps/triceps activations,
synthesised as raw surface EMG.

The EMG of muscle j is band-limited Gaussian noise with a Shwedyk-type spectrum
(s w_h^2 / ((s + w_l)(s + w_h)^2), median frequency near 80 Hz like real biceps) whose standard
deviation follows the activation, plus white baseline noise. The amplitude is calibrated so that
the configured pre-processing (high-pass, rectify, low-pass) recovers e_j MVC_j, with e_j the
normalised EMG that gives activation a_j through (4). Everything is seeded and generated in
fixed one-second blocks, so the same seed gives the same samples in any process.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import signal

from rtexo.config import Config, ConfigError
from rtexo.emg import HillMuscle, design_highpass
from rtexo.gsf import sigma_s

BLOCK = 1000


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


def _inverse_sigma_s(y: float, L: float, M: float) -> float:
    if abs(y) <= L:
        return y
    y = max(-M * (1 - 1e-9), min(M * (1 - 1e-9), y))
    return math.copysign(L + (M - L) * math.atanh((abs(y) - L) / (M - L)), y)


class SyntheticWearer:
    name = "synthetic"

    def __init__(self, cfg: Config):
        self.cfg = cfg
        w, emg = cfg.wearer, cfg.emg
        self.w, self.dt, self.fs = w, cfg.cycle.dt, emg.sample_rate
        muscles = emg.muscles
        for i, m in enumerate(muscles):
            if m.mvc is None:
                raise ConfigError(cfg.source, f"emg.muscles[{i}].mvc",
                                  "a positive MVC amplitude in mV (the synthetic wearer scales its EMG by it)")
        self.hill = [HillMuscle.from_config(m) for m in muscles]
        self.k_A = [m.k_A for m in muscles]
        self.mvc = [m.mvc for m in muscles]
        # activation split: the first muscle of the elbow carries a, the others co_contraction * a
        self.share = [1.0 if j == 0 else w.co_contraction for j in range(len(muscles))]
        self.elbow = 1  # index of the joint the profile drives
        self.active_gain = sum(s * h.active_gain * h.r for s, h, m in zip(self.share, self.hill, muscles)
                               if m.joint - 1 == self.elbow)
        self.passive = sum(h.passive_force * h.r for h, m in zip(self.hill, muscles) if m.joint - 1 == self.elbow)
        if muscles and self.active_gain <= 0:
            raise ConfigError(cfg.source, "wearer.co_contraction",
                              "a split whose net active torque on the elbow is positive")
        M_e = emg.M_e[self.elbow]
        self.M_e, self.L_e = M_e, emg.L_e_ratio * M_e
        self.shape_sos = shaping_filter(w.spectrum_f_low_hz, w.spectrum_f_high_hz, self.fs)
        # calibration: std of the high-passed shaped noise, so HP + rectify + LP recovers e * MVC
        _, h_shape = signal.sosfreqz(self.shape_sos, worN=8192, fs=self.fs)
        _, h_hp = signal.sosfreqz(design_highpass(emg), worN=8192, fs=self.fs)
        hp_std = math.sqrt(np.mean(np.abs(h_shape * h_hp) ** 2))
        self.gain = 1.0 / (math.sqrt(2.0 / math.pi) * hp_std)
        self._rng = [np.random.default_rng([w.seed, j]) for j in range(len(muscles))]
        self._zi = [np.zeros((self.shape_sos.shape[0], 2)) for _ in muscles]
        self._block_index = -1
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
        """Activations a_j that make the Hill model give profile(t) on the elbow."""
        if self.M_e <= 0:
            return [0.0] * len(self.hill)
        u_target = _inverse_sigma_s(self.profile(t), self.L_e, self.M_e)
        a = (u_target - self.passive) / self.active_gain
        if a > 1.0:
            self.saturated = True
        a = min(1.0, max(0.0, a))
        return [min(1.0, s * a) for s in self.share]

    def activations_block(self, t: np.ndarray) -> np.ndarray:
        """activations() for an array of times: (muscles, len(t)), vectorised (one block costs
        well under a millisecond, so the plant's answer to a SYNC never waits for it)."""
        w = self.w
        n = len(self.hill)
        if self.M_e <= 0 or n == 0:
            return np.zeros((n, len(t)))
        t = np.mod(t, self.period())
        wobble = w.baseline_wobble_nm * np.sin(2 * np.pi * w.wobble_hz * t)
        rise = max(0.0, w.peak_nm - w.baseline_nm - w.baseline_wobble_nm)
        up = rise * 0.5 * (1 - np.cos(np.pi * (t - w.ramp_start_s) / (w.ramp_end_s - w.ramp_start_s)))
        down = rise * 0.5 * (1 + np.cos(np.pi * (t - w.ramp_end_s) / w.ramp_start_s))
        ramp = np.where(t <= w.ramp_start_s, 0.0, np.where(t <= w.ramp_end_s, up, down))
        y = np.maximum(0.0, w.baseline_nm + wobble + ramp)
        L, M = self.L_e, self.M_e
        yc = np.clip(y, -M * (1 - 1e-9), M * (1 - 1e-9))
        tail = np.sign(yc) * (L + (M - L) * np.arctanh(np.clip((np.abs(yc) - L) / (M - L), 0.0, 1.0 - 1e-16)))
        u_target = np.where(np.abs(y) <= L, y, tail)
        a = (u_target - self.passive) / self.active_gain
        if np.any(a > 1.0):
            self.saturated = True
        a = np.clip(a, 0.0, 1.0)
        return np.array([np.minimum(1.0, s * a) for s in self.share])

    def activation_torque(self, k: int) -> tuple[float, float]:
        a = self.activations(k * self.dt)
        u = [0.0, 0.0]
        for aj, h, m in zip(a, self.hill, self.cfg.emg.muscles):
            u[m.joint - 1] += h.torque_from_activation(aj)
        M_e, r = self.cfg.emg.M_e, self.cfg.emg.L_e_ratio
        return tuple(sigma_s(u[i], r * M_e[i], M_e[i]) if M_e[i] > 0 else 0.0 for i in range(2))

    # --- raw EMG -----------------------------------------------------------------------------
    def block(self, b: int) -> np.ndarray:
        """Raw EMG (muscles, BLOCK) in mV for cycles [b BLOCK, (b + 1) BLOCK); blocks in order."""
        if b != self._block_index:
            if b != self._block_index + 1:
                raise ValueError("the synthetic wearer produces blocks in order (0, 1, 2, ...)")
            self._make_block(b)
        return self._array

    def _make_block(self, b: int) -> None:
        n = BLOCK
        t = (b * n + np.arange(n)) / self.fs
        acts = self.activations_block(t)
        block = []
        for j in range(len(self.hill)):
            rng = self._rng[j]
            white = rng.standard_normal(n)
            shaped, self._zi[j] = signal.sosfilt(self.shape_sos, white, zi=self._zi[j])
            e = np.log1p(acts[j] * (math.exp(self.k_A[j]) - 1.0)) / self.k_A[j]      # inverse of (4)
            sigma = e * self.mvc[j] * self.gain
            raw = sigma * shaped + self.w.baseline_noise_mV * rng.standard_normal(n)
            block.append(raw)
        self._array = np.array(block).reshape(len(self.hill), n)
        self._block = [row.tolist() for row in self._array]
        self._block_index = b

    def sample(self, k: int) -> tuple[float, ...]:
        b, i = divmod(k, BLOCK)
        self.block(b)
        return tuple(ch[i] for ch in self._block)

    def describe(self) -> dict:
        w = self.w
        return {"model": "synthetic", "seed": w.seed, "peak_nm": w.peak_nm, "ramp_start_s": w.ramp_start_s,
                "ramp_end_s": w.ramp_end_s, "co_contraction": w.co_contraction,
                "spectrum_hz": [w.spectrum_f_low_hz, w.spectrum_f_high_hz],
                "mvc_mV": self.mvc, "mvc_source": "config", "activation_saturated": self.saturated}

