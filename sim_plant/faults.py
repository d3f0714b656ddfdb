"""Faults the plant itself produces, for the fault matrix (tests/test_faults.py) and for trying
the controller's reactions by hand: EMG amplifier faults (``sim-plant run --emg-fault``) and drive
errors (``--drive-fault``). Bus faults are the fault bus's (``--faults``, rtexo/buses/faulty.py).

Times are plant time: the SYNC count times dt, so 0 is the controller's first SYNC and its
RUNNING state begins a few cycles later.

EMG faults, ``KIND:CHANNEL@START[+DURATION][=VALUE]``, comma-separated; CHANNEL is ``ch1``,
``ch2`` or a muscle name from ``emg.muscles``; without ``+DURATION`` the fault lasts to the end:

| kind | what the amplifier sends from START | VALUE (default) |
| --- | --- | --- |
| ``leadoff`` | electrode off: the channel reads flat 0 and its lead-off bit in the EMG frame's status byte is set (bit 0: ch1, bit 1: ch2) | unused |
| ``flat`` | a flat line at VALUE, no status bit (a dead amplifier channel) | 0.0 mV |
| ``clip`` | the input amplified VALUE times and clipped at the ADC rail (+-3.2767 mV, the EMG frame's range) | 1000 |
| ``offset`` | VALUE added: a DC offset (half-cell potential of a drying electrode) | 1.0 mV |
| ``hum`` | VALUE * sin(2 pi 50 Hz t) added: mains hum | 0.05 mV |

The wearer's true torque (what acts on the arm) is computed from the clean EMG: these are faults
of the measurement, not of the muscle.

Drive faults, comma-separated:

| spec | what the drive does from START |
| --- | --- |
| ``emcy:DRIVE@START[=CODE]`` | detects an internal error: sends EMCY with CODE (default 0x1000, generic error) and runs its fault reaction (bounded damping, then FAULT with the brake on), as a real drive does on an overcurrent |
| ``nan:DRIVE@START`` | its encoder reading becomes non-finite: the drive reports an encoder fault (EMCY 0x7305, CiA 402 incremental sensor 1) and runs its fault reaction, as a real drive does |
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtexo import cia402
from rtexo import libm

EMG_KINDS = {"leadoff": 0.0, "flat": 0.0, "clip": 1000.0, "offset": 1.0, "hum": 0.05}
HUM_HZ = 50.0
LEADOFF_BIT = (0x01, 0x02)          # EMG amplifier status 0x2001: lead-off of channel 1, 2


class PlantFaultSpecError(ValueError):
    pass


@dataclass(frozen=True)
class EmgFault:
    kind: str
    channel: int                    # 0-based
    start_s: float
    duration_s: float | None        # None: to the end of the run
    value: float


@dataclass(frozen=True)
class DriveFault:
    kind: str                       # emcy or nan
    drive: int                      # 0-based
    start_s: float
    code: int = cia402.EMCY_GENERIC


def _seconds(text: str, what: str, item: str, option: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise PlantFaultSpecError(f"{option} {item!r}: {what} {text!r} is not a number of seconds") from None
    if not 0.0 <= x < 1e6:
        raise PlantFaultSpecError(f"{option} {item!r}: {what} {text!r}: expected seconds in [0, 1e6)")
    return x


def parse_emg_faults(text: str, muscles: list[str]) -> list[EmgFault]:
    """``leadoff:ch1@2.0,hum:triceps@1+0.5=0.1`` -> EmgFaults; PlantFaultSpecError names the item."""
    faults = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        kind, sep, rest = item.partition(":")
        if not sep or "@" not in rest:
            raise PlantFaultSpecError(f"--emg-fault {item!r}: expected KIND:CHANNEL@START[+DURATION][=VALUE], "
                                      "e.g. leadoff:ch1@2.0")
        if kind not in EMG_KINDS:
            raise PlantFaultSpecError(f"--emg-fault {item!r}: unknown kind {kind!r}; known: "
                                      + ", ".join(EMG_KINDS))
        channel_text, _, timing = rest.partition("@")
        names = {f"ch{i + 1}": i for i in range(len(muscles))} | {m: i for i, m in enumerate(muscles)}
        if channel_text not in names:
            raise PlantFaultSpecError(f"--emg-fault {item!r}: unknown channel {channel_text!r}; known: "
                                      + ", ".join(names))
        timing, has_value, value_text = timing.partition("=")
        start_text, has_duration, duration_text = timing.partition("+")
        start = _seconds(start_text, "start", item, "--emg-fault")
        duration = _seconds(duration_text, "duration", item, "--emg-fault") if has_duration else None
        value = EMG_KINDS[kind]
        if has_value:
            try:
                value = float(value_text)
            except ValueError:
                raise PlantFaultSpecError(f"--emg-fault {item!r}: value {value_text!r} is not a number") from None
            if not math.isfinite(value) or abs(value) > 1e6:
                raise PlantFaultSpecError(f"--emg-fault {item!r}: value {value_text!r}: expected a finite number")
        faults.append(EmgFault(kind, names[channel_text], start, duration, value))
    return faults


def parse_drive_faults(text: str) -> list[DriveFault]:
    """``emcy:1@2.0``, ``emcy:2@1.5=0x2310`` or ``nan:1@2.0`` -> DriveFaults."""
    faults = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        kind, sep, rest = item.partition(":")
        drive_text, at, timing = rest.partition("@")
        if kind not in ("emcy", "nan") or not sep or not at:
            raise PlantFaultSpecError(f"--drive-fault {item!r}: expected emcy:DRIVE@START[=CODE] or nan:DRIVE@START, "
                                      "e.g. emcy:1@2.0")
        if drive_text not in ("1", "2"):
            raise PlantFaultSpecError(f"--drive-fault {item!r}: drive {drive_text!r}: expected 1 or 2")
        start_text, has_code, code_text = timing.partition("=")
        code = cia402.EMCY_GENERIC
        if has_code and kind == "nan":
            raise PlantFaultSpecError(f"--drive-fault {item!r}: nan takes no code")
        if has_code:
            try:
                code = int(code_text, 0)
            except ValueError:
                raise PlantFaultSpecError(f"--drive-fault {item!r}: code {code_text!r}: expected e.g. 0x2310") from None
            if not 0 < code <= 0xFFFF:
                raise PlantFaultSpecError(f"--drive-fault {item!r}: code {code_text!r}: expected 0x0001..0xFFFF "
                                          "(0 means no error)")
        faults.append(DriveFault(kind, int(drive_text) - 1, _seconds(start_text, "start", item, "--drive-fault"), code))
    return faults


class PlantFaults:
    """The plant's own faults on a cycle grid: EMG blocks rewritten as the amplifier would send
    them (with the status byte per cycle), drive errors due at given cycles."""

    def __init__(self, dt: float, emg: list[EmgFault] = (), drives: list[DriveFault] = ()):
        self.dt = dt
        self.emg = list(emg)
        cycle = lambda s: int(round(s / dt))  # noqa: E731
        self._emg = [(f, cycle(f.start_s), None if f.duration_s is None else cycle(f.start_s + f.duration_s))
                     for f in self.emg]
        self.drive_due = sorted((cycle(f.start_s), f.kind, f.drive, f.code) for f in drives)

    def __bool__(self) -> bool:
        return bool(self._emg or self.drive_due)

    def emg_block(self, b: int, raw: np.ndarray, rail: float) -> tuple[np.ndarray, list[int] | None]:
        """Raw EMG (muscles, n) of the cycles [n b, n (b + 1)) -> (what the amplifier sends,
        the status byte per cycle or None when it is 0 throughout)."""
        if not self._emg:
            return raw, None
        n = raw.shape[1]
        k = b * n + np.arange(n)
        out = raw.copy()
        status = None
        for f, k0, k1 in self._emg:
            on = (k >= k0) if k1 is None else ((k >= k0) & (k < k1))
            if f.channel >= out.shape[0] or not on.any():
                continue
            x = out[f.channel]
            if f.kind == "leadoff":
                x[on] = 0.0
                if status is None:
                    status = np.zeros(n, dtype=np.int64)
                status[on] |= LEADOFF_BIT[f.channel]
            elif f.kind == "flat":
                x[on] = f.value
            elif f.kind == "clip":
                x[on] = np.clip(x[on] * f.value, -rail, rail)
            elif f.kind == "offset":
                x[on] += f.value
            elif f.kind == "hum":
                x[on] += f.value * libm.sin(2.0 * np.pi * HUM_HZ * k[on] * self.dt)
        return out, (None if status is None else status.tolist())
