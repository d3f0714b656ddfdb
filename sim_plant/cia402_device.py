"""An emulated CiA 402 drive in cyclic synchronous torque mode: a CANopen slave (CanopenDevice)
whose object dictionary comes from config/eds/rtexo-cia402-drive.eds.

Objects (CiA 402-2): 0x6040 controlword drives the device-control state machine
(rtexo.cia402.next_state; fault reset on the rising edge of bit 7), 0x6041 statusword,
0x6060/0x6061 modes of operation (10 = cyclic synchronous torque; 0 = no mode; others aborted
with 0x06090030), 0x6502 supported modes (cst), 0x6064 position actual (increments),
0x606C velocity actual (increments per second), 0x6071 target torque and 0x6077 torque actual
(INTEGER16, per mille of 0x6076 motor rated torque in mNm), 0x6072 max torque (per mille),
0x6007 abort connection option, 0x605A quick stop option, 0x608F position encoder resolution
(increments / motor revolutions), 0x6091 gear ratio (motor / shaft revolutions), 0x603F error
code. Joint quantities: q = 2 pi increments / (increments per motor revolution x gear ratio),
joint torque = per mille / 1000 x rated torque x gear ratio.

Behaviour (sim_plant/drive.py's, on standard objects): torque only in Operation Enabled with
mode 10, saturated at min(T_i, 0x6072). Command timeout (no RPDO for ``command_timeout_s`` in
Operation Enabled while Operational with an RPDO valid) -> EMCY 0x8250 and the fault reaction.
The master's heartbeat lost (0x1016) while enabled -> EMCY 0x8130 and the reaction 0x6007
selects (0 none, 1 fault, 2 disable voltage, 3 quick stop); while disabled -> EMCY 0x8130 once,
nothing moves; NMT Stopped or reset communication while enabled is an abort connection too
(CiA 402 object 0x6007; EMCY 0x8100). Quick stop (0x605A = 1..3) and the fault reaction: bounded
damping on the drive's own velocity, |tau| = |b v| <= the limits, until standstill or
``quick_stop_max_s``, then the brake (Switch On Disabled / Fault); 0x605A = 0 disables at once.
The brake holds the joint whenever the drive produces no torque. A non-finite encoder reading
(``set_joint_state``) is EMCY 0x7305 and the fault reaction (Fault at once without a velocity);
the position object then holds the last valid reading.

The drive's loop runs in ``advance(dt)`` (protections, reaction end); SYNC applies the
synchronous RPDO (new target and controlword act at once) and samples the TPDOs. Per cycle the
plant calls ``set_joint_state(q, dq)``, ``advance(dt)``, then hands over the SYNC, and applies
``applied_torque`` over the next interval.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from canopen.objectdictionary import ObjectDictionary

from rtexo import cia402
from rtexo.cia402 import (FAULT, FAULT_REACTION_ACTIVE, OPERATION_ENABLED, QUICK_STOP_ACTIVE, SWITCH_ON_DISABLED,
                          DriveState)
from rtexo.fieldbus import cia301 as c3
from rtexo.fieldbus.cia301 import NmtState
from rtexo.gsf import actuator
from sim_plant.canopen_device import INITIALISING, OPERATIONAL, STOPPED, CanopenDevice, SdoAbort, od_key

ERROR_CODE, CONTROLWORD, STATUSWORD = 0x603F, 0x6040, 0x6041
ABORT_CONNECTION, QUICK_STOP_OPTION = 0x6007, 0x605A
MODES, MODES_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL, VELOCITY_ACTUAL = 0x6064, 0x606C
TARGET_TORQUE, MAX_TORQUE, RATED_TORQUE, TORQUE_ACTUAL = 0x6071, 0x6072, 0x6076, 0x6077
ENCODER_RESOLUTION, GEAR_RATIO = 0x608F, 0x6091

SUPPORTED_MODES = (0, cia402.MODE_CYCLIC_SYNC_TORQUE)
EMCY_ENCODER = 0x7305          # CiA 402: incremental sensor 1 fault
_I16 = (-(1 << 15), (1 << 15) - 1)
_I32 = (-(1 << 31), (1 << 31) - 1)
_TWO_PI = 2.0 * math.pi

_REACTING = (QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE)
_ENABLED = (OPERATION_ENABLED, QUICK_STOP_ACTIVE)


@dataclass(frozen=True)
class DriveLimits:
    """What the plant gives a drive: its joint's physics and protections (config ``drives``)."""
    torque_limit_nm: float          # T_i (3): the joint torque never exceeds it
    quick_stop_damping: float       # b, Nm s/rad, of the quick stop and fault reaction
    command_timeout_s: float        # no RPDO this long in Operation Enabled -> EMCY 0x8250
    quick_stop_max_s: float         # the reaction's longest time before the brake
    standstill_velocity: float      # rad/s: the reaction is complete


def _clamp(x: int, lim: tuple[int, int]) -> int:
    return lim[0] if x < lim[0] else (lim[1] if x > lim[1] else x)


class Cia402Drive(CanopenDevice):
    """A CiA 402 cyclic-synchronous-torque drive at ``node_id``; see the module docstring."""

    def __init__(self, od: ObjectDictionary, node_id: int, limits: DriveLimits,
                 parameters: Mapping[tuple[int, int], int] | None = None):
        super().__init__(od, node_id, parameters)
        self.limits = limits
        self._timeout_us = round(limits.command_timeout_s * 1e6)
        self._stop_us = round(limits.quick_stop_max_s * 1e6)
        self._k_mode, self._k_target = od_key(MODES, 0), od_key(TARGET_TORQUE, 0)
        self._scaling_keys = tuple(od_key(i, s) for i, s in (
            (RATED_TORQUE, 0), (GEAR_RATIO, 1), (GEAR_RATIO, 2), (ENCODER_RESOLUTION, 1), (ENCODER_RESOLUTION, 2)))
        self._k_max_torque = od_key(MAX_TORQUE, 0)
        self._scaling_val: tuple[float, float, float] | None = None    # worked out when None
        for key in self._scaling_keys:
            self.add_writer(key >> 8, key & 0xFF, self._rescale)
        self.add_reader(STATUSWORD, 0, lambda: cia402.statusword(self.state))
        self.add_reader(MODES_DISPLAY, 0, lambda: self._values[self._k_mode])
        self.add_reader(POSITION_ACTUAL, 0, self._position_actual)
        self.add_reader(VELOCITY_ACTUAL, 0, self._velocity_actual)
        self.add_reader(TORQUE_ACTUAL, 0, self._torque_actual)
        self.add_writer(CONTROLWORD, 0, self._on_controlword)
        self.add_writer(MODES, 0, self._check_mode)
        self.on_reset_application()

    # -- the plant's side -------------------------------------------------------------------------
    def set_joint_state(self, q_rad: float, dq_rad_s: float) -> None:
        """The joint's angle and velocity now (before this cycle's SYNC and ``advance``)."""
        self._dq = dq_rad_s
        if math.isfinite(q_rad):
            self._q = q_rad
        if not (math.isfinite(q_rad) and math.isfinite(dq_rad_s)):
            self.fault(EMCY_ENCODER)
        self._check_reaction_end()

    @property
    def applied_torque(self) -> float:
        """Joint torque (Nm) the drive applies over the next interval: |.| <= T_i and 0x6072."""
        s = self.state
        if s == OPERATION_ENABLED:
            if self._values[self._k_mode] != cia402.MODE_CYCLIC_SYNC_TORQUE:
                return 0.0
            tau = self._values[self._k_target] * self._nm_per_mille()
        elif s in _REACTING:
            if not math.isfinite(self._dq):
                return 0.0
            tau = -self.limits.quick_stop_damping * self._dq
        else:
            return 0.0
        return actuator(tau, self.torque_limit_nm)

    @property
    def braked(self) -> bool:
        """The brake holds the joint: the drive produces no torque."""
        if self.state == OPERATION_ENABLED:
            return self._values[self._k_mode] != cia402.MODE_CYCLIC_SYNC_TORQUE
        return self.state not in _REACTING

    @property
    def torque_limit_nm(self) -> float:
        """min(T_i, 0x6072 max torque) at the joint."""
        return min(self.limits.torque_limit_nm, self._values[self._k_max_torque] * self._scaling()[1])

    @property
    def statusword(self) -> int:
        return cia402.statusword(self.state)

    def fault(self, code: int, register_bits: int | None = None) -> None:
        """A detected error (the drive's monitoring or the plant's fault schedule): EMCY, 0x603F,
        then the fault reaction if the drive is producing torque, else Fault at once."""
        s = self.state
        if s in (FAULT, FAULT_REACTION_ACTIVE):
            return
        self.emcy(code, register_bits)
        self._store(ERROR_CODE, 0, code)
        if s in _ENABLED:
            # a fault during a quick stop goes on with that stop: the time without the brake
            # stays within quick_stop_max_s
            if s != QUICK_STOP_ACTIVE:
                self._reaction_start_us = self.now_us
            self.state = FAULT_REACTION_ACTIVE
            self._check_reaction_end()
        else:
            self.state = FAULT

    # -- scaling (0x6076, 0x608F, 0x6091) ------------------------------------------------------------
    def _scaling(self) -> tuple[float, float, float]:
        """(gear ratio, joint Nm per 1 per mille of the rated torque, increments per joint rad)
        from the objects; worked out again after one of them was written (they are read several
        times a cycle, and written only by SDO in pre-operational, or reset)."""
        val = self._scaling_val
        if val is None:
            v = self._values
            rated, g1, g2, e1, e2 = (v[k] for k in self._scaling_keys)
            gear = g1 / g2
            val = self._scaling_val = (gear, rated * gear * 1e-6, e1 / e2 * gear / _TWO_PI)
        return val

    def _rescale(self, value) -> None:
        """A scaling object is written (the writer runs before the value is stored)."""
        self._scaling_val = None

    def _gear(self) -> float:
        return self._scaling()[0]

    def _nm_per_mille(self) -> float:
        """Joint Nm per 1 per mille of the motor rated torque (mNm)."""
        return self._scaling()[1]

    def _increments_per_rad(self) -> float:
        return self._scaling()[2]

    def _position_actual(self) -> int:
        return _clamp(round(self._q * self._increments_per_rad()), _I32)

    def _velocity_actual(self) -> int:
        dq = self._dq
        return _clamp(round(dq * self._increments_per_rad()), _I32) if math.isfinite(dq) else 0

    def _torque_actual(self) -> int:
        return _clamp(round(self.applied_torque / self._nm_per_mille()), _I16)

    # -- device control (CiA 402 6.2) ----------------------------------------------------------------
    def _check_mode(self, mode: int) -> None:
        if mode not in SUPPORTED_MODES:
            raise SdoAbort(c3.SDO_ABORT_VALUE)

    def _on_controlword(self, cw: int) -> None:
        previous, self._controlword = self._controlword, cw
        s = self.state
        if s == FAULT:
            if cw & cia402.CW_FAULT_RESET and not previous & cia402.CW_FAULT_RESET:
                self.state = SWITCH_ON_DISABLED
                self._store(ERROR_CODE, 0, 0)
                self.clear_error()
            return
        new = cia402.next_state(s, cw)
        if new != s:
            self._enter(new)

    def _enter(self, new: DriveState) -> None:
        if new == QUICK_STOP_ACTIVE and self.get(QUICK_STOP_OPTION) == 0:
            new = SWITCH_ON_DISABLED              # disable drive function: no deceleration
        self.state = new
        if new == QUICK_STOP_ACTIVE:
            self._reaction_start_us = self.now_us
            self._check_reaction_end()
        elif new == OPERATION_ENABLED:
            self._last_command_us = self.now_us

    def _check_reaction_end(self) -> None:
        """Quick stop / fault reaction complete: at standstill, or after quick_stop_max_s."""
        s = self.state
        if s not in _REACTING:
            return
        dq = self._dq
        if (not math.isfinite(dq) or abs(dq) < self.limits.standstill_velocity
                or self.now_us - self._reaction_start_us >= self._stop_us):
            self.state = FAULT if s == FAULT_REACTION_ACTIVE else SWITCH_ON_DISABLED

    def _abort_connection(self, code: int) -> None:
        """A communication loss while enabled: the reaction 0x6007 selects (CiA 402)."""
        option = self.get(ABORT_CONNECTION)
        if option == 1:
            self.fault(code)
            return
        if not self.error_active(code):
            self.emcy(code)
        if option == 2:
            self._enter(SWITCH_ON_DISABLED)
        elif option == 3 and self.state == OPERATION_ENABLED:
            self._enter(QUICK_STOP_ACTIVE)

    # -- CanopenDevice hooks -------------------------------------------------------------------------
    def on_reset_application(self) -> None:
        self._scaling_val = None                    # the objects are back at their power-on values
        self.state = SWITCH_ON_DISABLED           # after the self test (CiA 402 transition 1)
        self._controlword = 0
        self._q = 0.0
        self._dq = 0.0
        self._reaction_start_us = self.now_us
        self._last_command_us = self.now_us

    def on_advance(self, seconds: float) -> None:
        if (self.state == OPERATION_ENABLED and self.nmt_state == OPERATIONAL
                and self._rpdo_by_cob and self.now_us - self._last_command_us > self._timeout_us):
            self.fault(c3.EMCY_RPDO_TIMEOUT)
        self._check_reaction_end()

    def on_rpdo_received(self, number: int) -> None:
        self._last_command_us = self.now_us

    def on_state_change(self, state: NmtState) -> None:
        if state == OPERATIONAL:
            self._last_command_us = self.now_us
        elif state in (STOPPED, INITIALISING) and self.state in _ENABLED:
            self._abort_connection(c3.EMCY_COMMUNICATION)

    def on_heartbeat_lost(self, node_id: int) -> None:
        s = self.state
        if s in _ENABLED:
            self._abort_connection(c3.EMCY_HEARTBEAT)
        elif s not in (FAULT, FAULT_REACTION_ACTIVE):
            super().on_heartbeat_lost(node_id)      # a communication error only: EMCY once

    def on_heartbeat_resumed(self, node_id: int) -> None:
        if self.state not in (FAULT, FAULT_REACTION_ACTIVE):
            super().on_heartbeat_resumed(node_id)   # a latched fault keeps its error to the reset
