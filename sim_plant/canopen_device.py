"""A clockless CANopen slave (CiA 301) served from an object dictionary loaded from its EDS.

No threads, sockets or clock: the plant hands the device frames (``on_frame``) and time
(``advance``) and sends the frames each call returns. The device implements

- NMT slave (CiA 301 7.2.8): boot-up, pre-operational / operational / stopped, reset node
  (every object back to its power-on value, a new boot-up), reset communication (0x1000-0x1FFF
  back, a new boot-up). Power-on values are the EDS/DCF ParameterValue or DefaultValue, or the
  ``parameters`` given to the constructor (what a real device would have stored by 0x1010).
- SDO server (7.2.4) at 0x600+id / 0x580+id: expedited and segmented upload and download; block
  transfers are refused with 0x05040001 (CiA 301 allows a server without block support). Aborts:
  object missing 0x06020000, sub-index missing 0x06090011, read-only 0x06010002, write-only
  0x06010001, length 0x06070010, EDS LowLimit/HighLimit 0x06090032/0x06090031, per-object rules
  0x06090030, PDO parameters outside pre-operational 0x08000022 (a device choice CiA 301 allows;
  Turck BL20 and others do the same). No SDO service in Stopped (7.2.8).
- PDOs (7.2.2, 7.5.2.35-38): RPDOs decoded with the configured mapping; transmission type
  0-240 latched and applied at the next SYNC, 254/255 at once. TPDOs: 1-240 every n-th SYNC
  (from the SYNC whose counter equals the SYNC start value when 0x1019 > 0 and sub 6 > 0, else
  from the first SYNC in Operational), 0 on SYNC when the mapped data changed, 254/255 on change
  with inhibit time (sub 3, 100 us) and event timer (sub 5, ms) checked in ``advance``.
  Mapping rules follow CANopenNode (301/CO_PDO.c): mapping entries or sub 0 written while the
  PDO is valid, or entries while sub 0 != 0: 0x06010000; a COB-ID change while valid, an invalid
  transmission type, inhibit time or SYNC start value while valid, enabling an empty mapping, a
  restricted CAN-ID: 0x06090030; an object the EDS does not mark PDOMapping=1, of the wrong
  access for the direction, or mapped with other than its own length: 0x06040041; more than 8
  entries or 64 bits: 0x06040042.
- SYNC consumer 0x1005/0x1006/0x1019 (7.2.5), TIME consumer 0x1012 (7.2.6), EMCY producer
  0x1014 with the error register 0x1001 and the history 0x1003 (7.2.7, 7.5.2.2-4), heartbeat
  producer 0x1017 and consumer 0x1016 (7.2.8), identity 0x1018.
- Network time: 0x1006 (the cycle period, us) and the manufacturer object 0x2F00 (the network
  time of cycle 0, us since 1984-01-01, written by the master). A TIME message sent just before a
  SYNC carries that SYNC's network time T, so that SYNC is cycle k = ceil((T - t0) / period):
  TIME_OF_DAY truncates to whole milliseconds (canopen.timestamp does too), which puts T within
  (t - 1 ms, t], exact for any period >= 1 ms. ``cycle`` then counts on with every SYNC, by the
  SYNC counter's step when 0x1019 > 0 (SYNCs missed in between are counted; the same counter
  twice is a repeated SYNC and leaves it). A TIME names the next SYNC the device receives, so
  the master sends it just before the SYNC it names (a SYNC lost after a TIME shifts ``cycle``
  by one until the next TIME). ``cycle`` is the plant's bookkeeping, so SYNC and TIME update it
  in every NMT state; PDOs move only in Operational.

Subclasses add behaviour through object read/write callbacks (``add_reader``, ``add_writer``)
and the hooks ``on_state_change``, ``on_reset_application``, ``on_heartbeat_lost``,
``on_heartbeat_resumed``, ``on_rpdo_received`` and ``on_advance``; ``emcy`` reports an error.
"""
from __future__ import annotations

import struct
from functools import partial
from typing import Callable, Mapping

from canopen.objectdictionary import ODArray, ODRecord, ODVariable, ObjectDictionary, datatypes

from rtexo.fieldbus import cia301 as c3
from rtexo.fieldbus.cia301 import NmtState
from rtexo.fieldbus.od import STRUCT_FORMAT, FieldbusConfigError
from rtexo.fieldbus.pdo import MAX_ENTRIES, MAX_PDO_BITS, PdoCodec, PdoEntry, unpack_entry

Frame = tuple[int, bytes]

_RANGE = {"b": (-(1 << 7), (1 << 7) - 1), "h": (-(1 << 15), (1 << 15) - 1),
          "i": (-(1 << 31), (1 << 31) - 1), "q": (-(1 << 63), (1 << 63) - 1),
          "B": (0, (1 << 8) - 1), "H": (0, (1 << 16) - 1), "I": (0, (1 << 32) - 1),
          "Q": (0, (1 << 64) - 1)}
_STRING_TYPES = {datatypes.VISIBLE_STRING: "ascii", datatypes.UNICODE_STRING: "utf_16_le"}   # as canopen
_BYTES_TYPES = (datatypes.OCTET_STRING, datatypes.DOMAIN)

RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
ERROR_REGISTER, ERROR_HISTORY = 0x1001, 0x1003
SYNC_COB, CYCLE_PERIOD, TIME_COB, EMCY_COB = 0x1005, 0x1006, 0x1012, 0x1014
HB_CONSUMER, HB_PRODUCER, SYNC_OVERFLOW = 0x1016, 0x1017, 0x1019
NETWORK_TIME_OF_CYCLE_0 = 0x2F00
PDO_COUNT = 4


class SdoAbort(Exception):
    """Refuse an SDO access with a CiA 301 abort code (raised by object callbacks too)."""

    def __init__(self, code: int):
        super().__init__(f"SDO abort 0x{code:08X}: {c3.SDO_ABORT_TEXT.get(code, 'unknown')}")
        self.code = code


def od_key(index: int, subindex: int) -> int:
    """The device's dictionary key of index:subindex."""
    return index << 8 | subindex


# bumped whenever the identifiers any device consumes may change (CanopenDevice.consumes): the
# plant's routing table (sim_plant/node.py) holds while it stays
ROUTING_EPOCH = [0]

# NMT states as module constants (for the behaviour subclasses too): an IntEnum member looked up
# on its class costs ~0.1 us in CPython 3.11, several times a frame on the hot paths
INITIALISING, STOPPED = NmtState.INITIALISING, NmtState.STOPPED
OPERATIONAL, PRE_OPERATIONAL = NmtState.OPERATIONAL, NmtState.PRE_OPERATIONAL


class _Tpdo:
    __slots__ = ("number", "cob_id", "valid", "trans_type", "inhibit_us", "event_us", "sync_start",
                 "codec", "getters", "last", "countdown", "allowed_at", "event_at")

    def __init__(self, number: int):
        self.number = number
        self.cob_id = 0
        self.valid = False
        self.trans_type = c3.TT_EVENT_PROFILE
        self.inhibit_us = self.event_us = self.sync_start = 0
        self.codec: PdoCodec | None = None
        self.getters: tuple = ()
        self.last: bytes | None = None      # data of the last transmission (change detection)
        self.countdown: int | None = None   # SYNCs to the next transmission; None: not started
        self.allowed_at = 0                 # inhibit time: no transmission before this (us)
        self.event_at = 0                   # event timer: transmit at this time (us)

    def sample(self) -> bytes:
        return self.codec.pack(*[g() for g in self.getters])


class _Rpdo:
    __slots__ = ("number", "cob_id", "valid", "trans_type", "codec", "targets", "pending")

    def __init__(self, number: int):
        self.number = number
        self.cob_id = 0
        self.valid = False
        self.trans_type = c3.TT_EVENT_PROFILE
        self.codec: PdoCodec | None = None
        self.targets: tuple = ()            # (key, ODVariable) per mapped object
        self.pending: tuple | None = None   # a synchronous RPDO's values, applied at the next SYNC


class _Consumer:
    __slots__ = ("timeout_us", "last_us", "lost")

    def __init__(self, timeout_us: int):
        self.timeout_us = timeout_us
        self.last_us: int | None = None     # monitoring starts with the first heartbeat
        self.lost = False


class CanopenDevice:
    """A CiA 301 slave at ``node_id`` serving ``od``; see the module docstring."""

    def __init__(self, od: ObjectDictionary, node_id: int,
                 parameters: Mapping[tuple[int, int], int | float | str | bytes] | None = None):
        if not c3.NODE_ID_MIN <= node_id <= c3.NODE_ID_MAX:
            raise FieldbusConfigError(f"node id {node_id} is outside 1..127")
        self.od = od
        self.node_id = node_id
        self._vars: dict[int, ODVariable] = {}
        self._indices: set[int] = set()
        for index in od:
            obj = od[index]
            self._indices.add(index)
            if isinstance(obj, (ODRecord, ODArray)):
                for sub, var in obj.subindices.items():
                    self._vars[od_key(index, sub)] = var
            else:
                self._vars[od_key(index, 0)] = obj
        extra = [f"0x{i:04X}" for i in self._indices if RPDO_COMM <= i < TPDO_MAP + 0x200 and i & 0x1FF >= PDO_COUNT]
        if extra:
            raise FieldbusConfigError(f"node {node_id}: the device serves PDOs 1..{PDO_COUNT}; "
                                      f"the EDS has {', '.join(extra)}")
        self._struct = {k: struct.Struct("<" + STRUCT_FORMAT[v.data_type])
                        for k, v in self._vars.items() if v.data_type in STRUCT_FORMAT}
        self._history = sum(1 for k in self._vars if k >> 8 == ERROR_HISTORY and k & 0xFF)
        self._power_on = {k: self._initial(v) for k, v in self._vars.items()}
        for (index, sub), value in (parameters or {}).items():
            self._power_on[od_key(index, sub)] = self._check_parameter(index, sub, value)
        self._values: dict[int, object] = dict(self._power_on)
        self._readers: dict[int, Callable[[], object]] = {}
        self._writers: dict[int, Callable[[object], None]] = {}
        self._readers[od_key(ERROR_REGISTER, 0)] = self._error_register
        self.nmt_state = INITIALISING
        self.now_us = 0                      # the device's time: the sum of advance() steps
        self.cycle: int | None = None        # absolute cycle of the last SYNC (module docstring)
        self.network_time_us: int | None = None   # the last TIME received, us since 1984-01-01
        self._next_cycle: int | None = None
        self._last_counter = 0
        self._errors: dict[int, int] = {}    # active error code -> its 0x1001 bits
        self._out: list[Frame] = []
        self._tpdos = [_Tpdo(n) for n in range(1, PDO_COUNT + 1)]
        self._rpdos = [_Rpdo(n) for n in range(1, PDO_COUNT + 1)]
        self._rpdo_by_cob: dict[int, _Rpdo] = {}
        self._sync_rpdos: tuple[_Rpdo, ...] = ()      # valid, synchronous (applied at SYNC)
        self._sync_tpdos: tuple[_Tpdo, ...] = ()      # valid, synchronous (sent on SYNC)
        self._event_tpdos: tuple[_Tpdo, ...] = ()     # valid, event-driven (254, 255)
        self._consumers: dict[int, _Consumer] = {}
        self._sdo_reset()
        self._comm_init()
        self._hb_restart()

    # -- object dictionary ----------------------------------------------------------------------
    def _initial(self, var: ODVariable):
        value = var.value if var.value is not None else var.default
        if value is not None:
            return value
        if var.data_type in _STRING_TYPES:
            return ""
        if var.data_type in _BYTES_TYPES:
            return b""
        return 0.0 if var.data_type in (datatypes.REAL32, datatypes.REAL64) else 0

    def _check_parameter(self, index: int, sub: int, value):
        var = self._vars.get(od_key(index, sub))
        where = f"node {self.node_id}: parameter 0x{index:04X}:{sub:02X}"
        if var is None:
            raise FieldbusConfigError(f"{where} is not in the object dictionary")
        fmt = STRUCT_FORMAT.get(var.data_type)
        if fmt in _RANGE:
            lo, hi = _RANGE[fmt]
            if var.min is not None:
                lo = max(lo, var.min)
            if var.max is not None:
                hi = min(hi, var.max)
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise FieldbusConfigError(f"{where} ({var.name}) = {value!r}: expected an integer in {lo}..{hi}")
        elif fmt is not None and not isinstance(value, (int, float)):
            raise FieldbusConfigError(f"{where} ({var.name}) = {value!r}: expected a number")
        return value

    def get(self, index: int, subindex: int = 0):
        """The current value of an object (live objects through their reader)."""
        key = od_key(index, subindex)
        reader = self._readers.get(key)
        return reader() if reader is not None else self._values[key]

    def _store(self, index: int, subindex: int, value) -> None:
        """The device's own firmware sets an object (no SDO rules)."""
        self._values[od_key(index, subindex)] = value

    def add_reader(self, index: int, subindex: int, reader: Callable[[], object]) -> None:
        """The object's value is computed live by ``reader()`` (SDO uploads and TPDOs)."""
        self._readers[od_key(index, subindex)] = reader

    def add_writer(self, index: int, subindex: int, writer: Callable[[object], None]) -> None:
        """``writer(value)`` runs on every write (SDO or RPDO) after the EDS limits and before the
        value is stored; it may refuse with ``SdoAbort`` (an RPDO value refused is ignored)."""
        self._writers[od_key(index, subindex)] = writer

    def _encode(self, key: int, var: ODVariable, value) -> bytes:
        s = self._struct.get(key)
        if s is not None:
            return s.pack(value)
        if var.data_type in _STRING_TYPES:
            return str(value).encode(_STRING_TYPES[var.data_type], "replace")
        return bytes(value)

    def _decode(self, key: int, var: ODVariable, data: bytes):
        s = self._struct.get(key)
        if s is not None:
            if len(data) != s.size:
                raise SdoAbort(c3.SDO_ABORT_LENGTH)
            return s.unpack(data)[0]
        if var.data_type in _STRING_TYPES:
            return bytes(data).decode(_STRING_TYPES[var.data_type], "replace")
        return bytes(data)

    def _lookup(self, index: int, subindex: int) -> tuple[int, ODVariable]:
        key = od_key(index, subindex)
        var = self._vars.get(key)
        if var is None:
            raise SdoAbort(c3.SDO_ABORT_NO_SUBINDEX if index in self._indices else c3.SDO_ABORT_NO_OBJECT)
        return key, var

    def _sdo_read(self, index: int, subindex: int) -> bytes:
        key, var = self._lookup(index, subindex)
        if not var.readable:
            raise SdoAbort(c3.SDO_ABORT_WRITE_ONLY)
        if index == ERROR_HISTORY and subindex > self._values[od_key(ERROR_HISTORY, 0)]:
            raise SdoAbort(c3.SDO_ABORT_NO_DATA)     # beyond the recorded errors (CiA 301 7.5.2.4)
        data = self._encode(key, var, self.get(index, subindex))
        if not data:
            raise SdoAbort(c3.SDO_ABORT_NO_DATA)
        return data

    def _sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        key, var = self._lookup(index, subindex)
        if not var.writable:
            raise SdoAbort(c3.SDO_ABORT_READ_ONLY)
        value = self._decode(key, var, data)
        if RPDO_COMM <= index < TPDO_MAP + 0x200:
            if self.nmt_state != PRE_OPERATIONAL:
                raise SdoAbort(c3.SDO_ABORT_DEVICE_STATE)
            self._check_pdo_write(index, subindex, value)
        elif index < 0x2000:
            self._check_comm_write(index, subindex, value)
        self._write(key, var, value)
        if index < 0x2000:
            self._after_comm_write(index)

    def _write(self, key: int, var: ODVariable, value) -> None:
        """EDS limits, the object's writer, then store (the path of SDO and RPDO writes)."""
        if var.min is not None and value < var.min:
            raise SdoAbort(c3.SDO_ABORT_VALUE_LOW)
        if var.max is not None and value > var.max:
            raise SdoAbort(c3.SDO_ABORT_VALUE_HIGH)
        writer = self._writers.get(key)
        if writer is not None:
            writer(value)
        self._values[key] = value

    # -- communication objects: rules before a write, effects after -------------------------------
    def _check_comm_write(self, index: int, subindex: int, value) -> None:
        v = self._values
        if index == SYNC_COB and value & (c3.SYNC_GENERATE | c3.COB_ID_FRAME):
            raise SdoAbort(c3.SDO_ABORT_VALUE)       # a consumer only; 11-bit identifiers only
        if index == TIME_COB and value & (c3.TIME_PRODUCER | c3.COB_ID_FRAME):
            raise SdoAbort(c3.SDO_ABORT_VALUE)
        if index == EMCY_COB:
            old = v[od_key(EMCY_COB, 0)]
            if value & c3.COB_ID_FRAME or (not old & c3.COB_ID_INVALID and not value & c3.COB_ID_INVALID
                                           and (old ^ value) & c3.COB_ID_MASK):
                raise SdoAbort(c3.SDO_ABORT_VALUE)   # CiA 301 7.5.2.17: change only while invalid
        if index == SYNC_OVERFLOW:
            if value == 1:
                raise SdoAbort(c3.SDO_ABORT_VALUE)   # 0 or 2..240
            if v[od_key(CYCLE_PERIOD, 0)]:
                raise SdoAbort(c3.SDO_ABORT_DEVICE_STATE)   # CiA 301 7.5.2.22: only while 0x1006 = 0
        if index == ERROR_HISTORY and value != 0:
            raise SdoAbort(c3.SDO_ABORT_VALUE)       # writing 0 clears the history, nothing else
        if index == HB_CONSUMER and subindex:
            if value >> 24:
                raise SdoAbort(c3.SDO_ABORT_VALUE)
            node, ms = value >> 16 & 0xFF, value & 0xFFFF
            for s in range(1, v[od_key(HB_CONSUMER, 0)] + 1):
                other = v[od_key(HB_CONSUMER, s)]
                if s != subindex and ms and other & 0xFFFF and other >> 16 & 0xFF == node:
                    raise SdoAbort(c3.SDO_ABORT_INCOMPATIBLE)   # one entry per node (7.5.2.19)

    def _after_comm_write(self, index: int) -> None:
        if index == ERROR_HISTORY:
            for s in range(1, self._history + 1):
                self._values[od_key(ERROR_HISTORY, s)] = 0
        elif index == HB_PRODUCER:
            self._hb_restart()
        elif index == HB_CONSUMER:
            self._consumers_init()
        elif RPDO_COMM <= index < TPDO_MAP + 0x200:
            self._pdo_init(index)
        else:
            self._comm_init()

    def _check_pdo_write(self, index: int, subindex: int, value) -> None:
        tx = index >= TPDO_COMM
        n = index & 0x1FF
        comm = (TPDO_COMM if tx else RPDO_COMM) + n
        cob = self._values[od_key(comm, 1)]
        valid = not cob & c3.COB_ID_INVALID
        mapping = (TPDO_MAP if tx else RPDO_MAP) + n
        count = self._values[od_key(mapping, 0)]
        if index == mapping:
            if valid or (subindex and count):
                raise SdoAbort(c3.SDO_ABORT_UNSUPPORTED_ACCESS)
            if subindex:
                if value:
                    self._check_map_entry(unpack_entry(value), tx)
            else:
                self._check_mapping(mapping, value, tx)
            return
        if subindex == 1:
            if value & c3.COB_ID_FRAME or value & 0x1FFFF800:
                raise SdoAbort(c3.SDO_ABORT_VALUE)   # 11-bit CAN-IDs only
            if not value & c3.COB_ID_INVALID:
                can = value & c3.COB_ID_MASK
                if (valid and can != cob & c3.COB_ID_MASK) or c3.restricted_can_id(can) or not count:
                    raise SdoAbort(c3.SDO_ABORT_VALUE)
        elif subindex == 2:
            if c3.TT_SYNC_MAX < value < c3.TT_EVENT_MANUFACTURER:
                raise SdoAbort(c3.SDO_ABORT_VALUE)   # reserved / RTR-only types are not supported
        elif subindex in (3, 6) and valid:
            raise SdoAbort(c3.SDO_ABORT_VALUE)       # inhibit time, SYNC start: only while invalid

    def _check_map_entry(self, entry: PdoEntry, tx: bool) -> ODVariable:
        key = od_key(entry.index, entry.subindex)
        var = self._vars.get(key)
        if var is None:
            raise SdoAbort(c3.SDO_ABORT_NO_SUBINDEX if entry.index in self._indices else c3.SDO_ABORT_NO_OBJECT)
        s = self._struct.get(key)
        if (not var.pdo_mappable or not (var.readable if tx else var.writable)
                or s is None or s.size * 8 != entry.bits):
            raise SdoAbort(c3.SDO_ABORT_NOT_MAPPABLE)
        return var

    def _check_mapping(self, mapping: int, count: int, tx: bool) -> None:
        if count > MAX_ENTRIES:
            raise SdoAbort(c3.SDO_ABORT_PDO_LENGTH)
        bits = 0
        for s in range(1, count + 1):
            value = self._values[od_key(mapping, s)]
            if not value:
                raise SdoAbort(c3.SDO_ABORT_NOT_MAPPABLE)
            entry = unpack_entry(value)
            self._check_map_entry(entry, tx)
            bits += entry.bits
        if bits > MAX_PDO_BITS:
            raise SdoAbort(c3.SDO_ABORT_PDO_LENGTH)

    # -- runtime state built from the communication objects -------------------------------------
    def _routing_changed(self) -> None:
        ROUTING_EPOCH[0] += 1

    @property
    def sync_cob(self) -> int:
        """The identifier of the SYNC this device consumes (0x1005)."""
        return self._sync_cob

    def consumes(self, cob_id: int) -> bool:
        """Whether a frame with this identifier can do anything in the device (NMT, its SDO
        server, SYNC, TIME, its RPDOs, a heartbeat it monitors); the answer holds until
        ``ROUTING_EPOCH`` changes."""
        if self.nmt_state == INITIALISING:
            return False
        return (cob_id == c3.NMT_ID or cob_id == c3.sdo_rx_id(self.node_id) or cob_id == self._sync_cob
                or cob_id == self._time_cob or cob_id in self._rpdo_by_cob
                or (c3.HEARTBEAT_BASE < cob_id <= c3.HEARTBEAT_BASE + c3.NODE_ID_MAX
                    and cob_id - c3.HEARTBEAT_BASE in self._consumers))

    def _comm_init(self) -> None:
        self._routing_changed()
        v = self._values    # an optional object the EDS lacks: the service as CiA 301 predefines it
        self._sync_cob = v.get(od_key(SYNC_COB, 0), c3.SYNC_ID) & c3.COB_ID_MASK
        time_cob = v.get(od_key(TIME_COB, 0), 0)
        self._time_cob = time_cob & c3.COB_ID_MASK if time_cob & c3.TIME_CONSUMER else -1
        emcy_cob = v.get(od_key(EMCY_COB, 0), c3.emcy_id(self.node_id))
        self._emcy_cob = -1 if emcy_cob & c3.COB_ID_INVALID else emcy_cob & c3.COB_ID_MASK
        self._sync_overflow = v.get(od_key(SYNC_OVERFLOW, 0), 0)
        self._period_us = v.get(od_key(CYCLE_PERIOD, 0), 0)
        self._t0_key = od_key(NETWORK_TIME_OF_CYCLE_0, 0)

    def _hb_restart(self) -> None:
        self._hb_period_us = self._values.get(od_key(HB_PRODUCER, 0), 0) * 1000
        self._hb_due = self.now_us + self._hb_period_us

    def _consumers_init(self) -> None:
        self._routing_changed()
        old = self._consumers
        self._consumers = {}
        if HB_CONSUMER not in self._indices:
            return
        for s in range(1, self._values[od_key(HB_CONSUMER, 0)] + 1):
            value = self._values[od_key(HB_CONSUMER, s)]
            node, ms = value >> 16 & 0xFF, value & 0xFFFF
            if ms and c3.NODE_ID_MIN <= node <= c3.NODE_ID_MAX:
                c = _Consumer(ms * 1000)
                if node in old:                   # a new time for a monitored node goes on
                    c.last_us, c.lost = old[node].last_us, old[node].lost
                self._consumers[node] = c

    def _pdo_init(self, index: int) -> None:
        n = index & 0x1FF
        if index >= TPDO_COMM:
            self._tpdo_init(self._tpdos[n])
        else:
            self._rpdo_init(self._rpdos[n])

    def _codec(self, mapping: int, tx: bool):
        v = self._values
        entries = [unpack_entry(v[od_key(mapping, s)]) for s in range(1, v[od_key(mapping, 0)] + 1)]
        try:
            for e in entries:
                self._check_map_entry(e, tx)
            codec = PdoCodec.from_od(entries, self.od)
        except (SdoAbort, FieldbusConfigError):
            return None                           # an EDS default that cannot be served
        return codec if entries else None

    def _tpdo_init(self, t: _Tpdo) -> None:
        v = self._values
        comm, n = TPDO_COMM + t.number - 1, t.number - 1
        if od_key(comm, 1) not in v or od_key(TPDO_MAP + n, 0) not in v:
            t.valid = False                       # the EDS has fewer TPDOs
            self._tpdos_changed()
            return
        cob = v[od_key(comm, 1)]
        t.cob_id = cob & c3.COB_ID_MASK
        t.trans_type = v[od_key(comm, 2)]
        t.inhibit_us = v.get(od_key(comm, 3), 0) * 100
        t.event_us = v.get(od_key(comm, 5), 0) * 1000
        t.sync_start = v.get(od_key(comm, 6), 0)
        t.codec = self._codec(TPDO_MAP + n, True)
        t.valid = not cob & c3.COB_ID_INVALID and t.codec is not None
        t.getters = tuple(self._readers.get(k) or partial(v.__getitem__, k)
                          for k in (od_key(e.index, e.subindex) for e in (t.codec.entries if t.codec else ())))
        t.last, t.countdown, t.allowed_at, t.event_at = None, None, 0, 0
        self._tpdos_changed()

    def _rpdo_init(self, r: _Rpdo) -> None:
        v = self._values
        comm, n = RPDO_COMM + r.number - 1, r.number - 1
        if od_key(comm, 1) not in v or od_key(RPDO_MAP + n, 0) not in v:
            r.valid = False                       # the EDS has fewer RPDOs
            self._rpdos_changed()
            return
        cob = v[od_key(comm, 1)]
        r.cob_id = cob & c3.COB_ID_MASK
        r.trans_type = v[od_key(comm, 2)]
        r.codec = self._codec(RPDO_MAP + n, False)
        r.valid = not cob & c3.COB_ID_INVALID and r.codec is not None
        r.targets = tuple((od_key(e.index, e.subindex), self._vars[od_key(e.index, e.subindex)])
                          for e in (r.codec.entries if r.codec else ()))
        r.pending = None
        self._rpdos_changed()

    def _rpdos_changed(self) -> None:
        self._rpdo_by_cob = {p.cob_id: p for p in self._rpdos if p.valid}
        self._sync_rpdos = tuple(p for p in self._rpdos if p.valid and p.trans_type <= c3.TT_SYNC_MAX)
        self._routing_changed()

    def _tpdos_changed(self) -> None:
        self._sync_tpdos = tuple(t for t in self._tpdos if t.valid and t.trans_type <= c3.TT_SYNC_MAX)
        self._event_tpdos = tuple(t for t in self._tpdos if t.valid and t.trans_type >= c3.TT_EVENT_MANUFACTURER)

    # -- NMT --------------------------------------------------------------------------------------
    def power_on(self) -> list[Frame]:
        """Initialisation (every object to its power-on value), the boot-up message, then
        pre-operational (CiA 301 7.2.8)."""
        self._reset(application=True)
        return self._drain()

    def _reset(self, application: bool) -> None:
        self._set_state(INITIALISING)   # the hooks see the device as it was
        if application:
            self._values.update(self._power_on)
            self._errors.clear()
            self.cycle = self._next_cycle = None
            self._last_counter = 0
            self.on_reset_application()
        else:
            self._values.update((k, v) for k, v in self._power_on.items() if k >> 8 < 0x2000)
        self._sdo_reset()
        self._comm_init()
        self._hb_restart()
        self._consumers = {}
        self._consumers_init()
        for t in self._tpdos:
            self._tpdo_init(t)
        for r in self._rpdos:
            self._rpdo_init(r)
        self._out.append((c3.heartbeat_id(self.node_id), c3.encode_heartbeat(INITIALISING)))
        self._set_state(PRE_OPERATIONAL)

    def _set_state(self, state: NmtState) -> None:
        if state == self.nmt_state:
            return
        if state == INITIALISING or self.nmt_state == INITIALISING:
            self._routing_changed()
        self.nmt_state = state
        if state == OPERATIONAL:
            for t in self._tpdos:
                t.last, t.countdown, t.allowed_at, t.event_at = None, None, 0, 0
        else:
            for r in self._rpdos:
                r.pending = None
        if state == STOPPED:
            self._sdo_reset()
        self.on_state_change(state)

    def _on_nmt(self, data: bytes) -> None:
        decoded = c3.decode_nmt(data)
        if decoded is None or decoded[1] not in (0, self.node_id):
            return
        command = decoded[0]
        if command == c3.NMT_START:
            self._set_state(OPERATIONAL)
        elif command == c3.NMT_STOP:
            self._set_state(STOPPED)
        elif command == c3.NMT_ENTER_PRE_OPERATIONAL:
            self._set_state(PRE_OPERATIONAL)
        elif command == c3.NMT_RESET_NODE:
            self._reset(application=True)
        elif command == c3.NMT_RESET_COMMUNICATION:
            self._reset(application=False)

    # -- frames in --------------------------------------------------------------------------------
    def on_frame(self, cob_id: int, data: bytes) -> list[Frame]:
        """One received CAN frame -> the frames to send (all services but the clock's)."""
        state = self.nmt_state
        if state == INITIALISING:
            return []                               # not powered on
        if cob_id == self._sync_cob:
            counter = c3.decode_sync(data)
            return self.on_sync(counter) if counter is not None else self._drain()
        r = self._rpdo_by_cob.get(cob_id)
        if r is not None:
            if state == OPERATIONAL:
                self._on_rpdo(r, data)
        elif cob_id == c3.NMT_ID:
            self._on_nmt(data)
        elif cob_id == c3.sdo_rx_id(self.node_id):
            if state != STOPPED:
                self._on_sdo(data)
        elif cob_id == self._time_cob:
            self._on_time(data)
        elif c3.HEARTBEAT_BASE < cob_id <= c3.HEARTBEAT_BASE + c3.NODE_ID_MAX:
            c = self._consumers.get(cob_id - c3.HEARTBEAT_BASE)
            if c is not None and c3.decode_heartbeat(data) is not None:
                c.last_us = self.now_us
                if c.lost:
                    c.lost = False
                    self.on_heartbeat_resumed(cob_id - c3.HEARTBEAT_BASE)
        return self._drain()

    def _on_rpdo(self, r: _Rpdo, data: bytes) -> None:
        values = r.codec.unpack(data)
        if values is None:
            if len(data) < r.codec.size:            # CiA 301 7.2.2: not processed
                if c3.EMCY_PDO_LENGTH not in self._errors:
                    self.emcy(c3.EMCY_PDO_LENGTH)
                return
            if c3.EMCY_PDO_LENGTH_EXCEEDED not in self._errors:
                self.emcy(c3.EMCY_PDO_LENGTH_EXCEEDED)
            values = r.codec.struct.unpack_from(data)   # the mapped bytes are used
        elif self._errors and (c3.EMCY_PDO_LENGTH in self._errors or c3.EMCY_PDO_LENGTH_EXCEEDED in self._errors):
            self.clear_error(c3.EMCY_PDO_LENGTH)
            self.clear_error(c3.EMCY_PDO_LENGTH_EXCEEDED)
        self.on_rpdo_received(r.number)
        if r.trans_type <= c3.TT_SYNC_MAX:
            r.pending = values
        else:
            self._apply_rpdo(r, values)

    def _apply_rpdo(self, r: _Rpdo, values: tuple) -> None:
        for (key, var), value in zip(r.targets, values):
            try:
                self._write(key, var, value)
            except SdoAbort:
                pass                                # a refused value is ignored, as no SDO can say so

    def _on_time(self, data: bytes) -> None:
        us = c3.decode_time_us(data)
        if us is None:
            return
        self.network_time_us = us
        period = self._period_us
        if period and self._t0_key in self._values:
            self._next_cycle = -((self._values[self._t0_key] - us) // period)   # ceil((T - t0) / P)

    def on_sync(self, counter: int | None = 0) -> list[Frame]:
        """SYNC (counter 1..240, or 0/None without): cycle bookkeeping; in Operational, apply the
        synchronous RPDOs received since the last SYNC, then transmit the synchronous TPDOs."""
        if self.nmt_state == INITIALISING:
            return []
        counter = counter or 0
        if self._next_cycle is not None:
            self.cycle, self._next_cycle = self._next_cycle, None
        elif self.cycle is not None:
            n = self._sync_overflow
            self.cycle += (counter - self._last_counter) % n if n and counter and self._last_counter else 1
        self._last_counter = counter
        if self.nmt_state != OPERATIONAL:
            return self._drain()
        for r in self._sync_rpdos:
            if r.pending is not None:
                values, r.pending = r.pending, None
                self._apply_rpdo(r, values)
        start = self._sync_overflow and counter
        out = self._out
        for t in self._sync_tpdos:
            if t.trans_type == c3.TT_SYNC_ACYCLIC:
                data = t.sample()
                if data != t.last:
                    t.last = data
                    out.append((t.cob_id, data))
                continue
            if t.countdown is None:
                if start and t.sync_start and counter != t.sync_start:
                    continue
                t.countdown = 1
            t.countdown -= 1
            if t.countdown == 0:
                t.countdown = t.trans_type
                out.append((t.cob_id, t.sample()))
        return self._drain()

    # -- time -------------------------------------------------------------------------------------
    def advance(self, seconds: float) -> list[Frame]:
        """``seconds`` of device time passed: heartbeat consumer timeouts, the subclass's own
        loop (``on_advance``), heartbeat producer, event-driven TPDOs -> the frames to send."""
        now = self.now_us = self.now_us + round(seconds * 1e6)
        if self.nmt_state == INITIALISING:
            return []
        for node, c in self._consumers.items():
            if c.last_us is not None and not c.lost and now - c.last_us > c.timeout_us:
                c.lost = True
                self.on_heartbeat_lost(node)
        self.on_advance(seconds)
        if self._hb_period_us and now >= self._hb_due:
            self._out.append((c3.heartbeat_id(self.node_id), c3.encode_heartbeat(self.nmt_state)))
            self._hb_due += self._hb_period_us
            if self._hb_due <= now:                 # a long step: no burst to catch up
                self._hb_due = now + self._hb_period_us
        if self.nmt_state == OPERATIONAL:
            for t in self._event_tpdos:
                if now >= t.allowed_at:
                    data = t.sample()
                    if data != t.last or (t.event_us and now >= t.event_at):
                        t.last = data
                        t.allowed_at = now + t.inhibit_us
                        t.event_at = now + t.event_us
                        self._out.append((t.cob_id, data))
        return self._drain()

    def _drain(self) -> list[Frame]:
        out, self._out = self._out, []
        return out

    def reads_as_time(self, cob_id: int) -> bool:
        """A frame with this identifier reaches the TIME consumer and nothing else (``on_frame``
        tries SYNC, the RPDOs, NMT and SDO first: an RPDO configured on 0x100 takes a TIME)."""
        return (cob_id == self._time_cob and cob_id != self._sync_cob and cob_id not in self._rpdo_by_cob
                and cob_id != c3.NMT_ID and cob_id != c3.sdo_rx_id(self.node_id))

    def time_names_counted_cycle(self) -> bool:
        """After a TIME that came once this device had counted its SYNC (PlantNode's prepared
        answer): True when it names the cycle counted (it is then dropped, as consumed by that
        SYNC), or names none (no 0x1006 or epoch); False when it names another."""
        if self._next_cycle is None:
            return True
        if self._next_cycle != self.cycle:
            return False
        self._next_cycle = None
        return True

    # -- a state to go back to (sim_plant/node.py, PlantNode.prepare) ---------------------------
    # What a device's time and SYNC change: its attributes, the object values, the active errors,
    # the frames not yet drained, each TPDO's schedule, each RPDO's pending values and each
    # heartbeat consumer's watch. The rest (the dictionary's description, the codecs, the mapping
    # and the SDO server) changes only through frames, which a snapshot's holder never hands the
    # device before restoring or dropping it. tests/test_plant_prepare.py holds this list to the
    # device's mutable attributes.
    SNAPSHOT_CONTAINERS = ("_values", "_errors", "_out", "_tpdos", "_rpdos", "_consumers")

    def snapshot(self) -> tuple:
        """-> what ``restore`` puts back."""
        return (self.__dict__.copy(), self._values.copy(), self._errors.copy(), self._out.copy(),
                [(t.countdown, t.last, t.allowed_at, t.event_at) for t in self._tpdos],
                [r.pending for r in self._rpdos],
                [(c, c.last_us, c.lost) for c in self._consumers.values()])

    def restore(self, snap: tuple) -> None:
        attrs, values, errors, out, tpdos, rpdos, consumers = snap
        self.__dict__.clear()
        self.__dict__.update(attrs)
        for live, saved in ((self._values, values), (self._errors, errors)):
            live.clear()          # in place: the TPDOs' getters hold the values' dict itself
            live.update(saved)
        self._out = out
        for t, (countdown, last, allowed_at, event_at) in zip(self._tpdos, tpdos):
            t.countdown, t.last, t.allowed_at, t.event_at = countdown, last, allowed_at, event_at
        for r, pending in zip(self._rpdos, rpdos):
            r.pending = pending
        for c, last_us, lost in consumers:
            c.last_us, c.lost = last_us, lost

    # -- EMCY (CiA 301 7.2.7) -----------------------------------------------------------------------
    def _error_register(self) -> int:
        register = 0
        for bits in self._errors.values():
            register |= bits
        return register

    def error_active(self, code: int) -> bool:
        return code in self._errors

    def emcy(self, code: int, register_bits: int | None = None, manufacturer: bytes = b"") -> None:
        """Report an error: 0x1001 gains its bits (generic always), 0x1003 records it newest
        first, and the EMCY goes out with the next frames returned (not while Stopped or while
        0x1014 is invalid)."""
        bits = c3.error_register_bits(code) if register_bits is None else register_bits | c3.ER_GENERIC
        self._errors[code] = bits
        size = self._history
        if size:
            v = self._values
            for s in range(size, 1, -1):
                v[od_key(ERROR_HISTORY, s)] = v[od_key(ERROR_HISTORY, s - 1)]
            v[od_key(ERROR_HISTORY, 1)] = (int.from_bytes(manufacturer[:2].ljust(2, b"\0"), "little") << 16) | code
            v[od_key(ERROR_HISTORY, 0)] = min(v[od_key(ERROR_HISTORY, 0)] + 1, size)
        self._send_emcy(code, manufacturer)

    def clear_error(self, code: int | None = None) -> None:
        """An error (or every error, code None) is gone: EMCY 0x0000 with what 0x1001 still holds."""
        if code is None:
            if not self._errors:
                return
            self._errors.clear()
        elif self._errors.pop(code, None) is None:
            return
        self._send_emcy(c3.EMCY_NO_ERROR, b"")

    def _send_emcy(self, code: int, manufacturer: bytes) -> None:
        if self._emcy_cob >= 0 and self.nmt_state in (PRE_OPERATIONAL, OPERATIONAL):
            self._out.append((self._emcy_cob, c3.encode_emcy(code, self._error_register(), manufacturer)))

    # -- hooks for behaviour subclasses ---------------------------------------------------------------
    def on_state_change(self, state: NmtState) -> None:
        """The NMT state changed (INITIALISING marks a reset)."""

    def on_reset_application(self) -> None:
        """Power-on or reset node: the application's own state back to its start."""

    def on_heartbeat_lost(self, node_id: int) -> None:
        """A heartbeat consumer timed out (CiA 301 7.2.8): EMCY 0x8130 once."""
        if c3.EMCY_HEARTBEAT not in self._errors:
            self.emcy(c3.EMCY_HEARTBEAT)

    def on_heartbeat_resumed(self, node_id: int) -> None:
        """A heartbeat that had timed out is back: its error is cleared."""
        if not any(c.lost for c in self._consumers.values()):
            self.clear_error(c3.EMCY_HEARTBEAT)

    def on_rpdo_received(self, number: int) -> None:
        """RPDO ``number`` (1..4) arrived with a usable length (before it is latched/applied)."""

    def on_advance(self, seconds: float) -> None:
        """The device's own loop, once per ``advance``."""

    # -- SDO server (CiA 301 7.2.4) ---------------------------------------------------------------
    def _sdo_reset(self) -> None:
        self._sdo_mode = 0                  # 0 idle, 1 segmented upload, 2 segmented download
        self._sdo_index = self._sdo_sub = 0
        self._sdo_toggle = 0
        self._sdo_buffer = bytearray()
        self._sdo_size: int | None = None
        self._sdo_pos = 0

    def _on_sdo(self, data: bytes) -> None:
        if not data:
            return
        if len(data) < 8:
            data = bytes(data) + bytes(8 - len(data))
        command = data[0]
        ccs = command >> 5
        tx = c3.sdo_tx_id(self.node_id)
        if ccs in (1, 2, 5, 6):             # initiate: a new transfer replaces any other
            self._sdo_reset()
            self._sdo_index = data[1] | data[2] << 8
            self._sdo_sub = data[3]
        try:
            if ccs == 2:
                response = self._sdo_initiate_upload()
            elif ccs == 3:
                response = self._sdo_upload_segment(command)
            elif ccs == 1:
                response = self._sdo_initiate_download(command, data)
            elif ccs == 0:
                response = self._sdo_download_segment(command, data)
            elif ccs == 4:
                self._sdo_reset()           # the client aborted
                return
            else:
                raise SdoAbort(c3.SDO_ABORT_COMMAND)   # block transfer is not supported
        except SdoAbort as e:
            response = c3.encode_sdo_abort(self._sdo_index, self._sdo_sub, e.code)
            self._sdo_reset()
        self._out.append((tx, response))

    def _sdo_header(self, command: int) -> bytearray:
        r = bytearray(8)
        r[0] = command
        r[1] = self._sdo_index & 0xFF
        r[2] = self._sdo_index >> 8
        r[3] = self._sdo_sub
        return r

    def _sdo_initiate_upload(self) -> bytes:
        data = self._sdo_read(self._sdo_index, self._sdo_sub)
        n = len(data)
        if n <= 4:
            r = self._sdo_header(0x43 | (4 - n) << 2)
            r[4:4 + n] = data
            return bytes(r)
        r = self._sdo_header(0x41)
        r[4:8] = n.to_bytes(4, "little")
        self._sdo_mode, self._sdo_buffer, self._sdo_pos = 1, bytearray(data), 0
        return bytes(r)

    def _sdo_upload_segment(self, command: int) -> bytes:
        if self._sdo_mode != 1:
            raise SdoAbort(c3.SDO_ABORT_COMMAND)
        if command & 0x10 != self._sdo_toggle:
            raise SdoAbort(c3.SDO_ABORT_TOGGLE)
        chunk = self._sdo_buffer[self._sdo_pos:self._sdo_pos + 7]
        self._sdo_pos += len(chunk)
        last = self._sdo_pos >= len(self._sdo_buffer)
        r = bytearray(8)
        r[0] = self._sdo_toggle | (7 - len(chunk)) << 1 | last
        r[1:1 + len(chunk)] = chunk
        self._sdo_toggle ^= 0x10
        if last:
            self._sdo_reset()
        return bytes(r)

    def _sdo_initiate_download(self, command: int, data: bytes) -> bytes:
        index, sub = self._sdo_index, self._sdo_sub
        if command & 0x02:                  # expedited
            if command & 0x01:
                size = 4 - (command >> 2 & 0x03)
            else:                           # size not indicated: the object's own length
                key, var = self._lookup(index, sub)
                s = self._struct.get(key)
                size = s.size if s is not None and s.size <= 4 else 4
            self._sdo_write(index, sub, data[4:4 + size])
        else:
            key, var = self._lookup(index, sub)
            if not var.writable:
                raise SdoAbort(c3.SDO_ABORT_READ_ONLY)
            self._sdo_mode = 2
            self._sdo_size = int.from_bytes(data[4:8], "little") if command & 0x01 else None
            s = self._struct.get(key)
            if s is not None and self._sdo_size is not None and self._sdo_size != s.size:
                raise SdoAbort(c3.SDO_ABORT_LENGTH)
        return bytes(self._sdo_header(0x60))

    def _sdo_download_segment(self, command: int, data: bytes) -> bytes:
        if self._sdo_mode != 2:
            raise SdoAbort(c3.SDO_ABORT_COMMAND)
        toggle = command & 0x10
        if toggle != self._sdo_toggle:
            raise SdoAbort(c3.SDO_ABORT_TOGGLE)
        self._sdo_buffer += data[1:8 - (command >> 1 & 0x07)]
        if command & 0x01:                  # the last segment
            if self._sdo_size is not None and len(self._sdo_buffer) != self._sdo_size:
                raise SdoAbort(c3.SDO_ABORT_LENGTH)
            self._sdo_write(self._sdo_index, self._sdo_sub, bytes(self._sdo_buffer))
            self._sdo_reset()
        else:
            self._sdo_toggle ^= 0x10
        r = bytearray(8)
        r[0] = 0x20 | toggle
        return bytes(r)
