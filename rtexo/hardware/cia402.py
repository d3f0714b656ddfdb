"""The hardware interface of a CiA 402 drive in cyclic synchronous torque mode (0x6060 = 10).

Boot (data for the configuring master): the mapping of the section (default: TPDO1 = position
actual 0x6064 + velocity actual 0x606C on every SYNC, TPDO2 = statusword 0x6041 every 10th
SYNC, RPDO1 = controlword 0x6040 + target torque 0x6071), 0x6060 = 10, 0x6007, 0x605A, the
actuator's data when the section gives it (rated torque 0x6076, encoder 0x608F, gear 0x6091) and
0x6072 = T_i in per mille; then 0x6076, 0x608F and 0x6091 read back for the scaling:
q = 2 pi increments / (increments per motor revolution x gear ratio), the same for velocity
(increments per second), and joint torque = per mille / 1000 x rated torque x gear ratio.

Hot path: a position jump no joint can make between frames, or a velocity change the model
cannot produce, is implausible and dropped; a joint whose frame is missing in a cycle is carried
on at its last velocity (held, a stale cycle would read as a tracking error of q' dt). The torque
command is quantised to the drive's per mille and never exceeds T_i after quantisation.
"""
from __future__ import annotations

import math

from rtexo import cia402
from rtexo.cia402 import DriveState
from rtexo.hardware.canopen import CanopenInterface, CanopenSettings, Identity, Pdo, parse_object
from typing import Literal

from rtexo.schema import FieldError, Positive, integer

ROLE = "drive"

POSITION, VELOCITY, STATUSWORD = (0x6064, 0), (0x606C, 0), (0x6041, 0)
CONTROLWORD, TARGET_TORQUE = (0x6040, 0), (0x6071, 0)
MODE, ABORT_CONNECTION, QUICK_STOP_OPTION, MAX_TORQUE = 0x6060, 0x6007, 0x605A, 0x6072
RATED_TORQUE, ENCODER, GEAR = 0x6076, 0x608F, 0x6091
DEVICE_TYPE_SERVO = 0x00020192          # CiA 402 (0x192), servo drive

# the CiA 402 enable sequence (fig. 5): the controlword that moves each state one step on
ENABLE_STEP = {DriveState.SWITCH_ON_DISABLED: cia402.CW_SHUTDOWN,
               DriveState.READY_TO_SWITCH_ON: cia402.CW_SWITCH_ON,
               DriveState.SWITCHED_ON: cia402.CW_ENABLE_OPERATION,
               DriveState.OPERATION_ENABLED: cia402.CW_ENABLE_OPERATION,
               DriveState.FAULT: cia402.CW_FAULT_RESET}

# what the supervisor asks of the drive (rtexo/supervisor.py drive_command)
DISABLE, ENABLE, OPERATE, HOLD_BRAKED, QUICK_STOP = range(5)
_CONTROLWORD = {DISABLE: cia402.CW_DISABLE_VOLTAGE, OPERATE: cia402.CW_ENABLE_OPERATION,
                HOLD_BRAKED: cia402.CW_SWITCH_ON, QUICK_STOP: cia402.CW_QUICK_STOP}


# the drive state of the statuswords the emulated and real drives report, looked up once
_STATE_OF = {cia402.statusword(state): state for state in DriveState}


class Settings(CanopenSettings, tag="cia402", tag_field="kind"):
    """A CiA 402 drive (the common CANopen fields, then the actuator's data and the options)."""
    eds: str = "rtexo-cia402-drive.eds"
    identity: Identity = Identity(vendor_id=0x5254584F, product_code=0x402, device_type=DEVICE_TYPE_SERVO)
    rated_torque_mNm: Positive | None = None              # 0x6076, written when given
    gear_ratio: tuple[integer(ge=1), integer(ge=1)] | None = None            # 0x6091: motor : shaft revolutions
    encoder_increments: tuple[integer(ge=1), integer(ge=1)] | None = None    # 0x608F: increments : motor revolutions
    rated_torque_unit: Literal["mNm", "uNm"] = "mNm"           # 0x6076's unit (CiA 402: mNm; some drives uNm)
    velocity_unit: Literal["increments/s", "rpm"] = "increments/s"   # 0x606C (rpm: of the motor shaft)
    abort_connection_option: integer(ge=-32768, le=32767) = 1   # 0x6007: 1 fault (the drive quick-stops)
    quick_stop_option: integer(ge=-32768, le=32767) = 2         # 0x605A
    rpdo: tuple[Pdo, ...] = (Pdo(objects=(0x6040, 0x6071)),)
    tpdo: tuple[Pdo, ...] = (Pdo(objects=(0x6064, 0x606C)), Pdo(objects=(0x6041,), transmission=10, sync_start=1))

    def __post_init__(self):
        super().__post_init__()
        tx = [parse_object(o) for p in self.tpdo for o in p.objects]
        for key, name in ((POSITION, "position actual value"), (VELOCITY, "velocity actual value"),
                          (STATUSWORD, "statusword")):
            if key not in tx:
                raise FieldError("tpdo", f"0x{key[0]:04X} ({name}) mapped in a TPDO: the controller needs it",
                                 [list(p.objects) for p in self.tpdo])
        for i, p in enumerate(self.tpdo):
            if (POSITION in map(parse_object, p.objects) or VELOCITY in map(parse_object, p.objects)) \
                    and p.transmission != 1:
                raise FieldError(f"tpdo[{i}].transmission", "1 (every SYNC) for the TPDO with position or velocity",
                                 p.transmission)
        rx = [parse_object(o) for p in self.rpdo for o in p.objects]
        if len(self.rpdo) != 1 or sorted(rx) != sorted([CONTROLWORD, TARGET_TORQUE]):
            raise FieldError("rpdo", "one RPDO with 0x6040 (controlword) and 0x6071 (target torque), and nothing else",
                             [list(p.objects) for p in self.rpdo])


class Interface(CanopenInterface):
    role = ROLE

    def __init__(self, settings: Settings, cfg, *, joint: int, max_step: float, max_dv: float):
        super().__init__(settings, cfg, f"drive {joint + 1}")
        self.joint = joint                      # index of the joint it moves
        self.T = cfg.joints[joint].torque_limit
        self.max_step, self.max_dv = max_step, max_dv
        self.position = 0.0
        self.velocity = 0.0
        self.drive_state = DriveState.NOT_READY_TO_SWITCH_ON
        self.rad_per_increment = self.rad_s_per_velocity_unit = self.nm_per_permille = None
        self._fresh_k: int | None = None        # the cycle of the last accepted position

    # -- boot -----------------------------------------------------------------------------
    def boot_writes(self, cfg) -> dict:
        s = self.settings
        w = {f"0x{MODE:04X}": cia402.MODE_CYCLIC_SYNC_TORQUE, f"0x{ABORT_CONNECTION:04X}": s.abort_connection_option,
             f"0x{QUICK_STOP_OPTION:04X}": s.quick_stop_option}
        if s.rated_torque_mNm is not None:
            w[f"0x{RATED_TORQUE:04X}"] = int(round(s.rated_torque_mNm * (1 if s.rated_torque_unit == "mNm" else 1000)))
        if s.gear_ratio is not None:
            w[f"0x{GEAR:04X}:1"], w[f"0x{GEAR:04X}:2"] = s.gear_ratio
        if s.encoder_increments is not None:
            w[f"0x{ENCODER:04X}:1"], w[f"0x{ENCODER:04X}:2"] = s.encoder_increments
        if s.rated_torque_mNm is not None and s.gear_ratio is not None:
            w[f"0x{MAX_TORQUE:04X}"] = max_torque_permille(self.T, s.rated_torque_mNm, s.gear_ratio)
        w.update(s.writes)
        return w

    def boot_reads(self):
        return ((RATED_TORQUE, 0), (ENCODER, 1), (ENCODER, 2), (GEAR, 1), (GEAR, 2))

    def optional_objects(self):
        # a drive without 0x608F / 0x6091 (some keep them in their own motor data) is scaled by
        # the section's encoder_increments and gear_ratio
        return (QUICK_STOP_OPTION, ABORT_CONNECTION, ENCODER, GEAR)

    def configured(self, report) -> None:
        super().configured(report)
        from rtexo.fieldbus.od import FieldbusConfigError
        v, s = report.values, self.settings

        def ratio(index, configured, name):
            if (index, 1) in v and (index, 2) in v and v[(index, 2)]:
                return v[(index, 1)] / v[(index, 2)]
            if configured is None:
                raise FieldbusConfigError(f"{s.name} (node {s.node_id}): its EDS has no 0x{index:04X} and the "
                                          f"section gives no {name}: the joint cannot be scaled")
            return configured[0] / configured[1]
        increments = ratio(ENCODER, s.encoder_increments, "encoder_increments")
        gear = ratio(GEAR, s.gear_ratio, "gear_ratio")
        self.rad_per_increment = 2.0 * math.pi / (increments * gear)
        self.rad_s_per_velocity_unit = self.rad_per_increment if s.velocity_unit == "increments/s" else \
            2.0 * math.pi / 60.0 / gear
        # joint torque per per mille of the rated torque (0x6076 in mNm or uNm) x gear ratio
        self.nm_per_permille = v[(RATED_TORQUE, 0)] * gear / (1e6 if s.rated_torque_unit == "mNm" else 1e9)
        self._raw_max = int(self.T / self.nm_per_permille)
        while self._raw_max * self.nm_per_permille > self.T:
            self._raw_max -= 1
        self._inv_q = 1.0 / self.nm_per_permille
        cob, codec = self.rpdos[0]
        keys = [(e.index, e.subindex) for e in codec.entries]
        self._rpdo = (cob, codec.pack, keys.index(CONTROLWORD), keys.index(TARGET_TORQUE))
        self._position, self._velocity = self.locate(POSITION), self.locate(VELOCITY)
        self._statusword = self.locate(STATUSWORD)

    def plausibility(self, tpdo):
        keys = tpdo.keys
        ip = keys.index(POSITION) if POSITION in keys else None
        iv = keys.index(VELOCITY) if VELOCITY in keys else None
        if ip is None and iv is None:
            return None
        rad, vel = self.rad_per_increment, self.rad_s_per_velocity_unit

        def accept(decoded) -> bool:
            # no joint moves faster than twice its velocity limit between frames, nor changes its
            # velocity faster than the model allows (a flipped bit in the velocity would otherwise
            # trip the velocity limit or jolt the law for a cycle)
            lf = self.last_fresh
            if lf is None:
                return True
            cycles = self._k + 1 - lf
            if ip is not None and abs(decoded[ip] * rad - self.position) > self.max_step * cycles + 1e-3:
                return False
            if iv is not None and abs(decoded[iv] * vel - self.velocity) > self.max_dv * cycles + 1e-2:
                return False
            return True
        return accept

    # -- the cycle ------------------------------------------------------------------------
    def read(self, k: int) -> None:
        CanopenInterface.read(self, k)      # (not super(): the compiled build, rtexo/hardware/*.pxd)
        if self.fresh:
            t, i = self._position
            self.position = t.data[i] * self.rad_per_increment
            t, i = self._velocity
            self.velocity = t.data[i] * self.rad_s_per_velocity_unit
        t, i = self._statusword
        if t.rx_k == k:
            self.drive_state = _STATE_OF.get(t.data[i]) or cia402.state_from_statusword(t.data[i])

    def bridged_position(self, k: int, dt: float) -> float:
        """The position the law uses: a missing frame's joint carried on at its last velocity."""
        if self.fresh or self.last_fresh is None:
            return self.position
        return self.position + self.velocity * (k - self.last_fresh) * dt

    def write(self, k: int, command: int, torque: float) -> tuple[int, bytes]:
        """The RPDO of cycle k: ``command`` is one of DISABLE, ENABLE, OPERATE, HOLD_BRAKED,
        QUICK_STOP; the torque is clamped to +-T_i and quantised to per mille within it."""
        cw = ENABLE_STEP.get(self.drive_state, cia402.CW_SHUTDOWN) if command == ENABLE else _CONTROLWORD[command]
        raw = round(torque * self._inv_q) if torque == torque else 0
        m = self._raw_max
        raw = m if raw > m else (-m if raw < -m else raw)
        cob, pack, i_cw, i_tq = self._rpdo
        values = [0, 0]
        values[i_cw], values[i_tq] = cw, raw
        return cob, pack(*values)


def max_torque_permille(T: float, rated_mNm: float, gear: tuple[int, int]) -> int:
    """0x6072 for a joint limit T_i: the largest per mille whose joint torque is within T_i."""
    q = rated_mNm * (gear[0] / gear[1]) / 1e6
    raw = int(T / q)
    while raw * q > T:
        raw -= 1
    return raw
