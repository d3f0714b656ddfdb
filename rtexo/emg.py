"""EMG to joint torque (Sect. 2.3): causal pre-processing, the muscle model (rtexo/muscles: the
Hill model's activation (4) and force (5)-(10)), joint torque (11) and its bound (12); plus the
per-channel signal-quality monitor.

Everything runs sample by sample on plain floats with carried filter state, so the output at
sample k depends only on samples 0..k (the loop must be causal; filtfilt is offline only).
"""
from __future__ import annotations

import math

import numpy as np
from rtexo import muscles as muscle_models
from rtexo import libm
from rtexo.butterworth import butter_sos
from rtexo.gsf import sigma_s, sigma_s_array


class CausalSos:
    """A cascade of second-order sections in transposed direct form II, one sample at a time.

    The arithmetic is the one scipy.signal.sosfilt performs, so feeding a block sample by sample
    reproduces sosfilt on the block (tested).
    """

    __slots__ = ("_coef", "_z")

    def __init__(self, sos):
        self._coef = tuple((i, *(float(c) for c in (s[0], s[1], s[2], s[4], s[5]))) for i, s in
                           zip(range(0, 2 * len(sos), 2), sos))
        self._z = [0.0] * (2 * len(sos))      # each section's two delay states, in order

    def step(self, x: float) -> float:
        z = self._z
        for i, b0, b1, b2, a1, a2 in self._coef:
            y = b0 * x + z[i]
            z[i] = b1 * x - a1 * y + z[i + 1]
            z[i + 1] = b2 * x - a2 * y
            x = y
        return x

    def reset(self) -> None:
        z = self._z
        for i in range(len(z)):
            z[i] = 0.0


def design_highpass(cfg):
    """scipy.signal.butter(highpass_order, highpass_hz, "highpass", fs=sample_rate, output="sos"),
    bit for bit (rtexo/butterworth.py: the controller starts without importing scipy.signal)."""
    return butter_sos(cfg.highpass_order, cfg.highpass_hz, "highpass", cfg.sample_rate)


def design_lowpass(cfg):
    return butter_sos(cfg.lowpass_order, cfg.lowpass_hz, "lowpass", cfg.sample_rate)


class EnvelopeFilter:
    """High-pass, full-wave rectify, low-pass: raw EMG (mV) -> amplitude aEMG (mV)."""

    __slots__ = ("hp", "lp", "last_hp")

    def __init__(self, cfg):
        self.hp = CausalSos(design_highpass(cfg))
        self.lp = CausalSos(design_lowpass(cfg))
        self.last_hp = 0.0

    def step(self, raw: float) -> float:
        y = self.hp.step(raw)
        self.last_hp = y
        return self.lp.step(y if y >= 0.0 else -y)


# channel status codes, shared with the EMG frame's status byte
OK, FLAT, CLIPPING, OFFSET, LOST, HUM, LEAD_OFF = 0, 1, 2, 3, 4, 5, 6
STATUS_NAMES = {OK: "ok", FLAT: "flat", CLIPPING: "clipping", OFFSET: "offset", LOST: "lost", HUM: "hum",
                LEAD_OFF: "lead-off"}
# Mains hum (config emg.quality.mains_hz, hum_fraction): a window is "hum" when the mains line
# carries more than hum_fraction of the high-passed power. Rectified hum reads as muscle activity
# (0.05 mV of 50 Hz on a relaxed biceps is +1.3 Nm of tau_e); EMG alone puts 3 % on average and at
# most 20 % of its power in the 4 Hz around 50 Hz (synthetic and real biceps, 250-sample windows),
# so the default 0.6 leaves a wide margin.


class QualityMonitor:
    """Per-channel signal quality over tumbling windows: flat line / lead-off (high-passed RMS too
    small), clipping (too many samples at the rail), DC offset (|mean| of the raw signal too big),
    mains hum (the mains line, 50 or 60 Hz, from a Goertzel recurrence on the high-passed signal,
    holds more than hum_fraction of its power; 250 samples at 1 kHz are 12.5 periods of 50 Hz and
    15 of 60 Hz).

    The verdict of a window holds until the next window ends, so detection takes at most two
    windows. Clipping and offset are flagged as soon as the window so far already holds more
    clipped samples, or a larger sum, than a whole window may: a railed channel reads as full
    activation and an offset's step rings through the high-pass as a burst, so they must not wait
    for the window to end. O(1) work per sample and no drift (sums restart every window).
    """

    __slots__ = ("cfg", "n", "count", "sum_raw", "sum_sq_hp", "clipped", "clip_limit", "offset_limit",
                 "status", "g1", "g2", "g_coef", "hum_fraction", "clip_mV")

    def __init__(self, cfg, sample_rate: float):
        self.cfg = cfg
        self.n = max(1, int(round(cfg.window_s * sample_rate)))
        self.count = 0
        self.sum_raw = self.sum_sq_hp = 0.0
        self.clipped = 0
        self.clip_limit = cfg.clip_fraction * self.n
        self.offset_limit = cfg.offset_mV * self.n
        self.status = OK
        self.g1 = self.g2 = 0.0
        self.g_coef = 2.0 * math.cos(2.0 * math.pi * cfg.mains_hz / sample_rate)
        self.hum_fraction = cfg.hum_fraction
        self.clip_mV = cfg.clip_mV

    def step(self, raw: float, hp: float) -> int:
        self.count += 1
        self.sum_raw = sum_raw = self.sum_raw + raw
        self.sum_sq_hp += hp * hp
        limit = self.offset_limit
        if (sum_raw > limit or sum_raw < -limit) and self.clipped <= self.clip_limit:
            self.status = OFFSET          # (a railed channel sums up too: clipping comes first, as below)
        g1 = self.g1
        self.g1 = hp + self.g_coef * g1 - self.g2
        self.g2 = g1
        clip = self.clip_mV
        if raw >= clip or raw <= -clip:
            self.clipped += 1
            if self.clipped > self.clip_limit:
                self.status = CLIPPING
        if self.count >= self.n:
            n = self.count
            g1, g2 = self.g1, self.g2
            mains = 2.0 * (g1 * g1 + g2 * g2 - self.g_coef * g1 * g2) / (n * n)   # power of the 50 Hz line
            if self.clipped > self.clip_limit:                                   # (n == self.n)
                self.status = CLIPPING
            elif abs(self.sum_raw / n) > self.cfg.offset_mV:
                self.status = OFFSET
            elif mains > self.hum_fraction * self.sum_sq_hp / n:
                self.status = HUM
            elif math.sqrt(self.sum_sq_hp / n) < self.cfg.flat_rms_mV:
                self.status = FLAT
            else:
                self.status = OK
            self.count = self.clipped = 0
            self.sum_raw = self.sum_sq_hp = 0.0
            self.g1 = self.g2 = 0.0
        return self.status


class JointTorqueBound:
    """(12), (47): tau_e,i = sigma_e(u_e,i) = sigma_s(u_e,i; L_e,i, M_e,i); M_e,i = 0 means the
    joint is free (tau_e,i = 0)."""

    def __init__(self, cfg):
        self.M_e = tuple(cfg.M_e)
        self.L_e = tuple(cfg.L_e_ratio * M for M in cfg.M_e)

    def bound(self, i: int, u: float) -> float:
        return sigma_s(u, self.L_e[i], self.M_e[i]) if self.M_e[i] > 0.0 else 0.0

    def bound_array(self, i: int, u: np.ndarray) -> np.ndarray:
        return sigma_s_array(u, self.L_e[i], self.M_e[i]) if self.M_e[i] > 0.0 else np.zeros(len(u))


def joint_torques(cfg, joint_names: tuple[str, ...], e) -> list[float]:
    """(11)-(12) for normalised EMG amplitudes e (one per muscle, emg.muscles order), from the
    muscle models' definition, unfolded: tau_e,i = sigma_e(sum_j f_MT,j(e_j) r_ij)."""
    u = [0.0] * len(joint_names)
    for m, ej in zip(cfg.muscles, e):
        model = muscle_models.make(m)
        for joint in model.moment_arms:
            u[joint_names.index(joint)] += model.torque(ej, joint)
    bound = JointTorqueBound(cfg).bound
    return [bound(i, x) for i, x in enumerate(u)]


class EmgPipeline:
    """Raw EMG samples (one per muscle, in emg.muscles order) -> normalised amplitudes e, channel
    status, tau_e per joint, sample by sample (the controller's estimator).

    Per sample and muscle j: envelope (high-pass, rectify, low-pass), e_j = envelope / MVC_j
    clipped to [0, 1], and f_MT,j r_ij for every joint i the muscle spans, in the folded form
    c1 exp(k_A e) + c0 the muscle model derives from its definition (rtexo/muscles); then (11) and
    (12). ``ok[i]`` is False while a channel of a muscle acting on joint i is not OK.
    """

    def __init__(self, cfg, joint_names: tuple[str, ...]):
        self.cfg = cfg
        self.n_joints = len(joint_names)
        models = [muscle_models.make(m) for m in cfg.muscles]
        self.inv_mvc = tuple(1.0 / m.mvc for m in cfg.muscles)
        self.envelopes = [EnvelopeFilter(cfg) for _ in cfg.muscles]
        self.monitors = [QualityMonitor(cfg.quality, cfg.sample_rate) for _ in cfg.muscles]
        self.bound = JointTorqueBound(cfg).bound
        self.e = [0.0] * len(cfg.muscles)
        self.status = [OK] * len(cfg.muscles)
        self.ok = [True] * self.n_joints
        terms = []
        for model in models:
            folded = [(joint_names.index(j), *model.folded(j)) for j in model.moment_arms]
            terms.append((folded[0][1], tuple((i, c1, c0) for i, _, c1, c0 in folded)))
        self._channels = list(zip(self.envelopes, self.monitors, self.inv_mvc, terms))

    def step(self, raw, lead_off: int = 0) -> list[float]:
        """One sample per muscle -> tau_e per joint, (11)-(12); updates e, status, ok.
        ``lead_off``: the amplifier's lead-off bits (bit j: channel j), from the EMG frame.

        A channel that is not OK has its envelope's low-pass restarted every sample, so when it
        recovers its amplitude rises from 0 rather than releasing what the fault left in the
        filter (a clipped second leaves the envelope at the rail for half a second)."""
        e, status, n = self.e, self.status, self.n_joints
        u = [0.0] * n
        bad = [False] * n
        exp = math.exp
        for j, (x, (env, mon, inv, (k_A, terms))) in enumerate(zip(raw, self._channels)):
            a_emg = env.step(x)
            st = mon.step(x, env.last_hp)
            if lead_off and lead_off >> j & 1:
                st = LEAD_OFF
            if st:
                env.lp.reset()
            status[j] = st
            ej = a_emg * inv
            ej = 0.0 if ej < 0.0 else (1.0 if ej > 1.0 else ej)
            e[j] = ej
            x_exp = exp(k_A * ej)
            for i, c1, c0 in terms:
                u[i] += c1 * x_exp + c0
                if st != OK:
                    bad[i] = True
        ok, bound = self.ok, self.bound
        for i in range(n):
            ok[i] = not bad[i]
        return [bound(i, u[i]) for i in range(n)]


class EmgBlockPipeline:
    """The same chain on blocks of samples (scipy sosfilt with carried state, the muscle model on
    arrays), without the quality monitor: the plant uses it for the wearer's true torque, which
    needs no sample-by-sample loop because the wearer's EMG does not depend on the arm."""

    def __init__(self, cfg, joint_names: tuple[str, ...]):
        from scipy.signal import sosfilt     # here: the live controller needs no scipy.signal
        self._sosfilt = sosfilt
        self.hp = design_highpass(cfg)
        self.lp = design_lowpass(cfg)
        self.zi_hp = [np.zeros((self.hp.shape[0], 2)) for _ in cfg.muscles]
        self.zi_lp = [np.zeros((self.lp.shape[0], 2)) for _ in cfg.muscles]
        self.inv_mvc = [1.0 / m.mvc for m in cfg.muscles]
        self.models = [muscle_models.make(m) for m in cfg.muscles]
        self.joint_names = tuple(joint_names)
        self.bound = JointTorqueBound(cfg)

    def process(self, raw: np.ndarray) -> list[np.ndarray]:
        """raw: (muscles, n) in mV -> tau_e per joint, each (n,)."""
        n = raw.shape[1]
        u = [np.zeros(n) for _ in self.joint_names]
        sosfilt = self._sosfilt
        for j, model in enumerate(self.models):
            y, self.zi_hp[j] = sosfilt(self.hp, raw[j], zi=self.zi_hp[j])
            env, self.zi_lp[j] = sosfilt(self.lp, np.abs(y), zi=self.zi_lp[j])
            e = np.clip(env * self.inv_mvc[j], 0.0, 1.0)
            for joint in model.moment_arms:
                u[self.joint_names.index(joint)] += model.torque(e, joint, exp=libm.exp)      # (4)-(11)
        return [self.bound.bound_array(i, x) for i, x in enumerate(u)]                    # (12)
