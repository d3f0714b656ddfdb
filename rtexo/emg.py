"""EMG to joint torque (Sect. 2.3): causal pre-processing, activation (4), Hill force (5)-(10),
joint torque (11) and its bound (12); plus the per-channel signal-quality monitor.

Everything runs sample by sample on plain floats with carried filter state, so the output at
sample k depends only on samples 0..k (the loop must be causal; filtfilt is offline only).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from rtexo.config import Emg, Muscle, Quality
from rtexo.gsf import sigma_s


class CausalSos:
    """A cascade of second-order sections in transposed direct form II, one sample at a time.

    The arithmetic is the one scipy.signal.sosfilt performs, so feeding a block sample by sample
    reproduces sosfilt on the block (tested).
    """

    __slots__ = ("_coef", "_state", "_sections")

    def __init__(self, sos):
        self._coef = [tuple(float(c) for c in (s[0], s[1], s[2], s[4], s[5])) for s in sos]
        self._state = [[0.0, 0.0] for _ in self._coef]
        self._sections = list(zip(self._coef, self._state))

    def step(self, x: float) -> float:
        for c, z in self._sections:
            y = c[0] * x + z[0]
            z[0] = c[1] * x - c[3] * y + z[1]
            z[1] = c[2] * x - c[4] * y
            x = y
        return x

    def reset(self) -> None:
        for z in self._state:
            z[0] = z[1] = 0.0


def design_highpass(cfg: Emg):
    return signal.butter(cfg.highpass_order, cfg.highpass_hz, "highpass", fs=cfg.sample_rate, output="sos")


def design_lowpass(cfg: Emg):
    return signal.butter(cfg.lowpass_order, cfg.lowpass_hz, "lowpass", fs=cfg.sample_rate, output="sos")


class EnvelopeFilter:
    """High-pass, full-wave rectify, low-pass: raw EMG (mV) -> amplitude aEMG (mV)."""

    __slots__ = ("hp", "lp", "last_hp")

    def __init__(self, cfg: Emg):
        self.hp = CausalSos(design_highpass(cfg))
        self.lp = CausalSos(design_lowpass(cfg))
        self.last_hp = 0.0

    def step(self, raw: float) -> float:
        y = self.hp.step(raw)
        self.last_hp = y
        return self.lp.step(y if y >= 0.0 else -y)


def activation(e: float, k_A: float) -> float:
    """(4): a = (exp(k_A e) - 1) / (exp(k_A) - 1)."""
    return (math.exp(k_A * e) - 1.0) / (math.exp(k_A) - 1.0)


def inverse_activation(a: float, k_A: float) -> float:
    """Inverse of (4): the normalised EMG amplitude e that gives activation a."""
    return math.log1p(a * (math.exp(k_A) - 1.0)) / k_A


@dataclass(frozen=True)
class HillMuscle:
    """(5)-(11) for one muscle with fixed normalised length (f_V = 1 by (9))."""
    k_A: float
    r: float
    active_gain: float      # f_A f_M0 cos(pennation): force per unit activation, N
    passive_force: float    # f_P f_M0 cos(pennation), N

    @classmethod
    def from_config(cls, m: Muscle) -> "HillMuscle":
        f_A = m.h[0] + m.h[1] * m.l + m.h[2] * m.l * m.l if 0.5 < m.l <= 1.5 else 0.0   # (8)
        f_P = math.exp(10.0 * m.l - 15.0)                                                  # (10)
        cos_p = math.cos(math.radians(m.pennation_deg))
        return cls(m.k_A, m.r, f_A * m.f_M0 * cos_p, f_P * m.f_M0 * cos_p)

    def force(self, a: float) -> float:
        """(5)-(7): f_MT = (f_A f_V f_M0 a + f_P f_M0) cos(pennation)."""
        return self.active_gain * a + self.passive_force

    def torque_from_activation(self, a: float) -> float:
        """One term of (11): f_MT r."""
        return self.force(a) * self.r

    def torque(self, e: float) -> float:
        return self.torque_from_activation(activation(e, self.k_A))


class TorqueModel:
    """(11)-(12): joint torques from the muscles' normalised EMG, bounded by sigma_e = sigma_s."""

    def __init__(self, cfg: Emg):
        self.muscles = [HillMuscle.from_config(m) for m in cfg.muscles]
        self.joints = [m.joint - 1 for m in cfg.muscles]
        self.M_e = cfg.M_e
        self.L_e = tuple(cfg.L_e_ratio * M for M in cfg.M_e)

    def u_e(self, e) -> list[float]:
        """(11): u_e,i = sum over the joint's muscles of f_MT,j r_j."""
        u = [0.0, 0.0]
        for muscle, joint, ej in zip(self.muscles, self.joints, e):
            u[joint] += muscle.torque(ej)
        return u

    def bound(self, i: int, u: float) -> float:
        """(12), (47): tau_e,i = sigma_s(u_e,i; L_e,i, M_e,i); M_e,i = 0 means the joint is free."""
        return sigma_s(u, self.L_e[i], self.M_e[i]) if self.M_e[i] > 0.0 else 0.0

    def tau_e(self, e) -> tuple[float, float]:
        u = self.u_e(e)
        return self.bound(0, u[0]), self.bound(1, u[1])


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
                 "status", "g1", "g2", "g_coef", "hum_fraction")

    def __init__(self, cfg: Quality, sample_rate: float):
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

    def step(self, raw: float, hp: float) -> int:
        self.count += 1
        self.sum_raw += raw
        self.sum_sq_hp += hp * hp
        if (self.sum_raw > self.offset_limit or self.sum_raw < -self.offset_limit) and self.clipped <= self.clip_limit:
            self.status = OFFSET          # (a railed channel sums up too: clipping comes first, as below)
        g0 = hp + self.g_coef * self.g1 - self.g2
        self.g2 = self.g1
        self.g1 = g0
        if raw >= self.cfg.clip_mV or raw <= -self.cfg.clip_mV:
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


class EmgPipeline:
    """Raw EMG samples (one per muscle) -> normalised amplitudes e, channel status, tau_e.

    The per-sample arithmetic is (4)-(12) with the constants folded: for muscle j,
    f_MT,j r_j = c1_j exp(k_A,j e_j) + c0_j with c1 = G r / (exp(k_A) - 1), c0 = (P - c1') r
    (G = f_A f_M0 cos(pennation), P = f_P f_M0 cos(pennation)); tests check it against the
    unfolded HillMuscle / TorqueModel.
    """

    def __init__(self, cfg: Emg, mvc: tuple[float, ...] | None = None):
        self.cfg = cfg
        mvc = mvc if mvc is not None else tuple(m.mvc for m in cfg.muscles)
        if any(v is None or v <= 0 for v in mvc):
            raise ValueError("every muscle needs a positive MVC before the pipeline can run")
        self.inv_mvc = tuple(1.0 / v for v in mvc)
        self.envelopes = [EnvelopeFilter(cfg) for _ in cfg.muscles]
        self.monitors = [QualityMonitor(cfg.quality, cfg.sample_rate) for _ in cfg.muscles]
        self.model = TorqueModel(cfg)
        self.e = [0.0] * len(cfg.muscles)
        self.status = [OK] * len(cfg.muscles)
        self.ok = [True, True]
        folded = []
        for m, joint in zip(self.model.muscles, self.model.joints):
            denom = math.exp(m.k_A) - 1.0
            c1 = m.active_gain * m.r / denom
            c0 = (m.passive_force - m.active_gain / denom) * m.r
            folded.append((m.k_A, c1, c0, joint))
        self._channels = list(zip(self.envelopes, self.monitors, self.inv_mvc, folded))

    def step(self, raw, lead_off: int = 0) -> tuple[float, float]:
        """One sample per muscle -> (tau_e1, tau_e2) per (11)-(12); updates e, status, ok.
        ``lead_off``: the amplifier's lead-off bits (bit j: channel j), from the EMG frame.

        A channel that is not OK has its envelope's low-pass restarted every sample, so when it
        recovers its amplitude rises from 0 rather than releasing what the fault left in the
        filter (a clipped second leaves the envelope at the rail for half a second)."""
        e, status = self.e, self.status
        u0 = u1 = 0.0
        bad0 = bad1 = False
        exp = math.exp
        for j, (x, (env, mon, inv, (k_A, c1, c0, joint))) in enumerate(zip(raw, self._channels)):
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
            torque = c1 * exp(k_A * ej) + c0
            if joint == 0:
                u0 += torque
                bad0 = bad0 or st != OK
            else:
                u1 += torque
                bad1 = bad1 or st != OK
        self.ok[0], self.ok[1] = not bad0, not bad1
        model = self.model
        return model.bound(0, u0), model.bound(1, u1)

    def joint_ok(self, joint_index: int) -> bool:
        return self.ok[joint_index]


class EmgBlockPipeline:
    """The same chain as EmgPipeline on blocks of samples (scipy sosfilt with carried state),
    without the quality monitor: the plant uses it for the wearer's true torque, which needs no
    sample-by-sample loop because the wearer's EMG does not depend on the arm."""

    def __init__(self, cfg: Emg, mvc: tuple[float, ...]):
        self.hp = design_highpass(cfg)
        self.lp = design_lowpass(cfg)
        self.zi_hp = [np.zeros((self.hp.shape[0], 2)) for _ in cfg.muscles]
        self.zi_lp = [np.zeros((self.lp.shape[0], 2)) for _ in cfg.muscles]
        self.inv_mvc = [1.0 / v for v in mvc]
        self.model = TorqueModel(cfg)
        self.muscles = self.model.muscles

    def process(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """raw: (muscles, n) in mV -> (tau_e1, tau_e2), each (n,)."""
        n = raw.shape[1]
        u = [np.zeros(n), np.zeros(n)]
        for j, (m, joint) in enumerate(zip(self.muscles, self.model.joints)):
            y, self.zi_hp[j] = signal.sosfilt(self.hp, raw[j], zi=self.zi_hp[j])
            env, self.zi_lp[j] = signal.sosfilt(self.lp, np.abs(y), zi=self.zi_lp[j])
            e = np.clip(env * self.inv_mvc[j], 0.0, 1.0)
            a = (np.exp(m.k_A * e) - 1.0) / (math.exp(m.k_A) - 1.0)                    # (4)
            u[joint] += (m.active_gain * a + m.passive_force) * m.r                       # (5)-(11)
        out = []
        for i in (0, 1):
            M, L = self.model.M_e[i], self.model.L_e[i]
            if M <= 0.0:
                out.append(np.zeros(n))
                continue
            x = u[i]
            tail = np.sign(x) * L + (M - L) * np.tanh((x - np.sign(x) * L) / (M - L)) if M > L else np.sign(x) * L
            out.append(np.where(np.abs(x) <= L, x, tail))                                 # (12)
        return out[0], out[1]
