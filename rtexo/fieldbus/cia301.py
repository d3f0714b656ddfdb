"""CiA 301 (CANopen application layer) constants and frame codecs: no I/O, no objects per call.

The one definition used by the controller's hot path and by the emulated devices (sim_plant):
the predefined connection set, NMT commands and states (7.2.8), SYNC (7.2.5), TIME (7.2.6),
EMCY (7.2.7), heartbeat (7.2.8) and the SDO abort codes (7.2.4).
Decoders return None for a frame of the wrong length (never raise on bus input).
"""
from __future__ import annotations

import struct
from enum import IntEnum

# -- predefined connection set (CiA 301): function code + node id --------------------------------
NMT_ID = 0x000
SYNC_ID = 0x080
TIME_ID = 0x100
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)      # TPDO1..4
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)      # RPDO1..4
SDO_TX_BASE = 0x580                           # server -> client
SDO_RX_BASE = 0x600                           # client -> server
HEARTBEAT_BASE = 0x700

NODE_ID_MIN, NODE_ID_MAX = 1, 127


def emcy_id(node_id: int) -> int:
    return EMCY_BASE + node_id


def tpdo_id(number: int, node_id: int) -> int:
    """Default COB-ID of TPDO ``number`` (1..4)."""
    return TPDO_BASE[number - 1] + node_id


def rpdo_id(number: int, node_id: int) -> int:
    """Default COB-ID of RPDO ``number`` (1..4)."""
    return RPDO_BASE[number - 1] + node_id


def sdo_tx_id(node_id: int) -> int:
    return SDO_TX_BASE + node_id


def sdo_rx_id(node_id: int) -> int:
    return SDO_RX_BASE + node_id


def heartbeat_id(node_id: int) -> int:
    return HEARTBEAT_BASE + node_id


def restricted_can_id(can_id: int) -> bool:
    """CAN-IDs a PDO must not use (CiA 301 restricted CAN-IDs: NMT, SYNC/EMCY, TIME, SDO, LSS,
    NMT error control)."""
    return (can_id <= 0x07F or 0x101 <= can_id <= 0x180 or 0x581 <= can_id <= 0x5FF
            or 0x601 <= can_id <= 0x67F or 0x6E0 <= can_id <= 0x6FF or can_id >= 0x701)


# COB-ID bits (CiA 301 7.5.2.5 SYNC 0x1005, 7.5.2.15 TIME 0x1012, 7.5.2.35-38 PDO)
COB_ID_MASK = 0x7FF                # 11-bit CAN-ID
COB_ID_INVALID = 1 << 31           # PDO / EMCY: not valid
COB_ID_NO_RTR = 1 << 30            # PDO: no RTR allowed
COB_ID_FRAME = 1 << 29             # 29-bit CAN-ID (not supported by these devices)
SYNC_GENERATE = 1 << 30            # 0x1005: this device is the SYNC producer
TIME_CONSUMER = 1 << 31            # 0x1012: this device consumes TIME
TIME_PRODUCER = 1 << 30            # 0x1012: this device produces TIME

# PDO transmission types (CiA 301 7.5.2.35/37, communication parameter sub 2)
TT_SYNC_ACYCLIC = 0                # on SYNC, when the data changed
TT_SYNC_MAX = 240                  # 1..240: every n-th SYNC
TT_EVENT_MANUFACTURER = 254
TT_EVENT_PROFILE = 255

# -- NMT (CiA 301 7.2.8) ------------------------------------------------------------------------
NMT_START = 0x01
NMT_STOP = 0x02
NMT_ENTER_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """NMT states as the heartbeat carries them (CiA 301 7.2.8)."""
    INITIALISING = 0x00            # the boot-up message
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


_nmt = struct.Struct("<BB")


def encode_nmt(command: int, node_id: int = 0) -> bytes:
    """NMT node control; node_id 0 addresses every node."""
    return _nmt.pack(command & 0xFF, node_id & 0xFF)


def decode_nmt(data: bytes) -> tuple[int, int] | None:
    """-> (command, node_id) or None."""
    return _nmt.unpack(data) if len(data) == 2 else None


# -- heartbeat (CiA 301 7.2.8): one byte, the NMT state (bit 7 is node guarding's toggle) -
_BYTE = tuple(bytes((i,)) for i in range(256))


def encode_heartbeat(state: int) -> bytes:
    return _BYTE[state & 0x7F]


_HEARTBEAT_STATES = frozenset(int(s) for s in NmtState)


def decode_heartbeat(data: bytes) -> int | None:
    """-> the NMT state, or None for a frame that is no heartbeat: another length, or a state CiA
    301 does not define (a corrupted frame must not read as a device that left operational)."""
    if len(data) != 1:
        return None
    state = data[0] & 0x7F
    return state if state in _HEARTBEAT_STATES else None


# -- SYNC (CiA 301 7.2.5): no data, or a counter 1..0x1019 ---------------------------------
def sync_counter(k: int, overflow: int) -> int:
    """The SYNC counter of cycle k (1..overflow, 0x1019), 0 when SYNC carries none."""
    return k % overflow + 1 if overflow else 0


def encode_sync(counter: int = 0) -> bytes:
    """counter 0: a SYNC without counter (0x1019 = 0); 1..240 otherwise."""
    return _BYTE[counter] if counter else b""


def decode_sync(data: bytes) -> int | None:
    """-> the counter (1..240), 0 for a SYNC without counter, None for a malformed SYNC."""
    n = len(data)
    if n == 0:
        return 0
    return data[0] if n == 1 else None


# -- TIME (CiA 301 7.2.6): TIME_OF_DAY, 28-bit ms after midnight + 16-bit days since 1984 -
CANOPEN_EPOCH_UNIX_S = 441763200   # 1984-01-01T00:00:00Z, as canopen.timestamp.OFFSET
MS_PER_DAY = 86_400_000
US_PER_DAY = 86_400_000_000
_time = struct.Struct("<LH")


def encode_time(ms_after_midnight: int, days: int) -> bytes:
    return _time.pack(ms_after_midnight & 0x0FFFFFFF, days & 0xFFFF)


def decode_time(data: bytes) -> tuple[int, int] | None:
    """-> (ms after midnight, days since 1984-01-01) or None (the 4 reserved bits are ignored)."""
    if len(data) != 6:
        return None
    ms, days = _time.unpack(data)
    return ms & 0x0FFFFFFF, days


def encode_time_us(us: int) -> bytes:
    """Network time in microseconds since 1984-01-01 -> TIME frame. TIME_OF_DAY has 1 ms
    resolution: the microseconds are truncated, as canopen.timestamp.TimeProducer does."""
    days, rest = divmod(us, US_PER_DAY)
    return _time.pack(rest // 1000, days & 0xFFFF)


def decode_time_us(data: bytes) -> int | None:
    """TIME frame -> network time in microseconds since 1984-01-01 (a whole millisecond)."""
    if len(data) != 6:
        return None
    ms, days = _time.unpack(data)
    return days * US_PER_DAY + (ms & 0x0FFFFFFF) * 1000


# -- EMCY (CiA 301 7.2.7): error code, error register (0x1001), 5 manufacturer bytes -------
_emcy = struct.Struct("<HB5s")

EMCY_NO_ERROR = 0x0000             # error reset / no error
EMCY_GENERIC = 0x1000
EMCY_COMMUNICATION = 0x8100        # communication, generic
EMCY_HEARTBEAT = 0x8130            # life guard / heartbeat error
EMCY_PROTOCOL = 0x8200
EMCY_PDO_LENGTH = 0x8210           # PDO not processed due to length error
EMCY_PDO_LENGTH_EXCEEDED = 0x8220  # PDO length exceeded
EMCY_SYNC_LENGTH = 0x8240          # unexpected SYNC data length
EMCY_RPDO_TIMEOUT = 0x8250

# error register 0x1001 bits (CiA 301 7.5.2.2)
ER_GENERIC = 0x01
ER_CURRENT = 0x02
ER_VOLTAGE = 0x04
ER_TEMPERATURE = 0x08
ER_COMMUNICATION = 0x10
ER_DEVICE_PROFILE = 0x20
ER_MANUFACTURER = 0x80


def encode_emcy(error_code: int, error_register: int, manufacturer: bytes = b"") -> bytes:
    """8 bytes; ``manufacturer`` is padded with zeros (or cut) to 5 bytes."""
    return _emcy.pack(error_code & 0xFFFF, error_register & 0xFF, manufacturer)


def decode_emcy(data: bytes) -> tuple[int, int, bytes] | None:
    """-> (error code, error register, manufacturer-specific 5 bytes) or None."""
    return _emcy.unpack(data) if len(data) == 8 else None


def error_register_bits(error_code: int) -> int:
    """The 0x1001 bits an error code sets (CiA 301 7.2.7 error code classes; generic is always set)."""
    group = error_code >> 12
    if group == 0x2:
        return ER_GENERIC | ER_CURRENT
    if group == 0x3:
        return ER_GENERIC | ER_VOLTAGE
    if group == 0x4:
        return ER_GENERIC | ER_TEMPERATURE
    if error_code >> 8 in (0x81, 0x82):
        return ER_GENERIC | ER_COMMUNICATION
    if group == 0x8 or group == 0x7:   # monitoring (CiA 402: 0x86xx..), sensor modules
        return ER_GENERIC | ER_DEVICE_PROFILE
    if error_code >> 8 == 0xFF:
        return ER_GENERIC | ER_MANUFACTURER
    return ER_GENERIC


# -- SDO (CiA 301 7.2.4) --------------------------------------------------------------------------
SDO_ABORT_TOGGLE = 0x05030000              # toggle bit not alternated
SDO_ABORT_TIMEOUT = 0x05040000             # SDO protocol timed out
SDO_ABORT_COMMAND = 0x05040001             # client/server command specifier not valid or unknown
SDO_ABORT_BLOCK_SIZE = 0x05040002
SDO_ABORT_SEQUENCE = 0x05040003
SDO_ABORT_CRC = 0x05040004
SDO_ABORT_OUT_OF_MEMORY = 0x05040005
SDO_ABORT_UNSUPPORTED_ACCESS = 0x06010000  # unsupported access to an object
SDO_ABORT_WRITE_ONLY = 0x06010001          # attempt to read a write only object
SDO_ABORT_READ_ONLY = 0x06010002           # attempt to write a read only object
SDO_ABORT_NO_OBJECT = 0x06020000           # object does not exist in the object dictionary
SDO_ABORT_NOT_MAPPABLE = 0x06040041        # object cannot be mapped to the PDO
SDO_ABORT_PDO_LENGTH = 0x06040042          # number and length of the objects would exceed the PDO
SDO_ABORT_INCOMPATIBLE = 0x06040043        # general parameter incompatibility
SDO_ABORT_DEVICE_INCOMPATIBLE = 0x06040047
SDO_ABORT_HARDWARE = 0x06060000
SDO_ABORT_LENGTH = 0x06070010              # data type does not match, length does not match
SDO_ABORT_LENGTH_HIGH = 0x06070012
SDO_ABORT_LENGTH_LOW = 0x06070013
SDO_ABORT_NO_SUBINDEX = 0x06090011         # sub-index does not exist
SDO_ABORT_VALUE = 0x06090030               # invalid value for parameter (download only)
SDO_ABORT_VALUE_HIGH = 0x06090031          # value of parameter written too high
SDO_ABORT_VALUE_LOW = 0x06090032           # value of parameter written too low
SDO_ABORT_MAX_BELOW_MIN = 0x06090036
SDO_ABORT_NO_SDO_CONNECTION = 0x060A0023   # resource not available: SDO connection
SDO_ABORT_GENERAL = 0x08000000
SDO_ABORT_STORE = 0x08000020               # data cannot be transferred or stored
SDO_ABORT_LOCAL_CONTROL = 0x08000021       # ... because of local control
SDO_ABORT_DEVICE_STATE = 0x08000022        # ... because of the present device state
SDO_ABORT_OD_GENERATION = 0x08000023
SDO_ABORT_NO_DATA = 0x08000024             # no data available

SDO_ABORT_TEXT = {
    SDO_ABORT_TOGGLE: "toggle bit not alternated",
    SDO_ABORT_TIMEOUT: "SDO protocol timed out",
    SDO_ABORT_COMMAND: "command specifier not valid or unknown",
    SDO_ABORT_BLOCK_SIZE: "invalid block size",
    SDO_ABORT_SEQUENCE: "invalid sequence number",
    SDO_ABORT_CRC: "CRC error",
    SDO_ABORT_OUT_OF_MEMORY: "out of memory",
    SDO_ABORT_UNSUPPORTED_ACCESS: "unsupported access to an object",
    SDO_ABORT_WRITE_ONLY: "attempt to read a write only object",
    SDO_ABORT_READ_ONLY: "attempt to write a read only object",
    SDO_ABORT_NO_OBJECT: "object does not exist in the object dictionary",
    SDO_ABORT_NOT_MAPPABLE: "object cannot be mapped to the PDO",
    SDO_ABORT_PDO_LENGTH: "number and length of the objects to be mapped would exceed PDO length",
    SDO_ABORT_INCOMPATIBLE: "general parameter incompatibility",
    SDO_ABORT_DEVICE_INCOMPATIBLE: "general internal incompatibility in the device",
    SDO_ABORT_HARDWARE: "access failed due to a hardware error",
    SDO_ABORT_LENGTH: "data type does not match, length of service parameter does not match",
    SDO_ABORT_LENGTH_HIGH: "data type does not match, length of service parameter too high",
    SDO_ABORT_LENGTH_LOW: "data type does not match, length of service parameter too low",
    SDO_ABORT_NO_SUBINDEX: "sub-index does not exist",
    SDO_ABORT_VALUE: "invalid value for parameter",
    SDO_ABORT_VALUE_HIGH: "value of parameter written too high",
    SDO_ABORT_VALUE_LOW: "value of parameter written too low",
    SDO_ABORT_MAX_BELOW_MIN: "maximum value is less than minimum value",
    SDO_ABORT_NO_SDO_CONNECTION: "resource not available: SDO connection",
    SDO_ABORT_GENERAL: "general error",
    SDO_ABORT_STORE: "data cannot be transferred or stored to the application",
    SDO_ABORT_LOCAL_CONTROL: "data cannot be transferred or stored because of local control",
    SDO_ABORT_DEVICE_STATE: "data cannot be transferred or stored because of the present device state",
    SDO_ABORT_OD_GENERATION: "object dictionary dynamic generation fails or no object dictionary",
    SDO_ABORT_NO_DATA: "no data available",
}

_abort = struct.Struct("<BHBL")


def encode_sdo_abort(index: int, subindex: int, code: int) -> bytes:
    """The abort transfer request/response (command specifier 4)."""
    return _abort.pack(0x80, index, subindex, code)
