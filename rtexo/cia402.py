"""CiA 402 drive states, controlwords and statuswords (the subset a cyclic-synchronous-torque
drive needs), shared by the controller (master side) and the drive emulation (sim_plant)."""
from __future__ import annotations

from enum import IntEnum


class DriveState(IntEnum):
    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# controlword (0x6040) commands
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080

# statusword (0x6041) values per state, with bit 9 "remote" set; mask 0x006F identifies the state
SW_REMOTE = 0x0200
_STATUSWORD = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0040,
    DriveState.READY_TO_SWITCH_ON: 0x0021,
    DriveState.SWITCHED_ON: 0x0023,
    DriveState.OPERATION_ENABLED: 0x0027,
    DriveState.QUICK_STOP_ACTIVE: 0x0007,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F,
    DriveState.FAULT: 0x0008,
}
_FROM_BITS = [(0x004F, 0x0040, DriveState.SWITCH_ON_DISABLED),
              (0x006F, 0x0021, DriveState.READY_TO_SWITCH_ON),
              (0x006F, 0x0023, DriveState.SWITCHED_ON),
              (0x006F, 0x0027, DriveState.OPERATION_ENABLED),
              (0x006F, 0x0007, DriveState.QUICK_STOP_ACTIVE),
              (0x004F, 0x000F, DriveState.FAULT_REACTION_ACTIVE),
              (0x004F, 0x0008, DriveState.FAULT),
              (0x004F, 0x0000, DriveState.NOT_READY_TO_SWITCH_ON)]

MODE_CYCLIC_SYNC_TORQUE = 10

# EMCY error codes (CiA 301 / 402)
EMCY_NO_ERROR = 0x0000
EMCY_HEARTBEAT = 0x8130       # life guard / heartbeat error
EMCY_RPDO_TIMEOUT = 0x8250    # RPDO timeout
EMCY_POSITION_LIMIT = 0x8611  # following / position limit
EMCY_GENERIC = 0x1000

# NMT
NMT_START = 0x01
NMT_STOP = 0x02
NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
HB_BOOTUP, HB_STOPPED, HB_OPERATIONAL, HB_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F


def statusword(state: DriveState) -> int:
    return _STATUSWORD[state] | SW_REMOTE


def state_from_statusword(sw: int) -> DriveState:
    for mask, value, state in _FROM_BITS:
        if sw & mask == value:
            return state
    return DriveState.NOT_READY_TO_SWITCH_ON


# the states as module constants (for the drive emulation too): an IntEnum member looked up on
# its class costs ~0.1 us in CPython 3.11, several times a cycle per drive on the hot paths
(NOT_READY_TO_SWITCH_ON, SWITCH_ON_DISABLED, READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED,
 QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE, FAULT) = DriveState


def next_state(state: DriveState, controlword: int) -> DriveState:
    """The device-control state machine's transitions driven by the controlword (CiA 402 fig. 5).
    Fault transitions (errors) are the drive's own and not handled here; fault reset is."""
    if state == FAULT:
        return SWITCH_ON_DISABLED if controlword & CW_FAULT_RESET else state
    if state == FAULT_REACTION_ACTIVE or state == NOT_READY_TO_SWITCH_ON:
        return state
    if not controlword & 0x0002:                       # disable voltage
        return SWITCH_ON_DISABLED
    if not controlword & 0x0004:                       # quick stop (bit 2 low)
        if state == OPERATION_ENABLED:
            return QUICK_STOP_ACTIVE
        return SWITCH_ON_DISABLED if state != QUICK_STOP_ACTIVE else state
    low = controlword & 0x000F
    if state == QUICK_STOP_ACTIVE:
        return state                                   # completes to SWITCH_ON_DISABLED by itself
    if low == 0x0006:                                  # shutdown
        return READY_TO_SWITCH_ON
    if low == 0x0007:                                  # switch on / disable operation
        return SWITCHED_ON if state == READY_TO_SWITCH_ON or state == SWITCHED_ON or state == OPERATION_ENABLED else state
    if low == 0x000F:                                  # enable operation (from switched on)
        if state == SWITCHED_ON or state == OPERATION_ENABLED:
            return OPERATION_ENABLED
        if state == READY_TO_SWITCH_ON:
            return SWITCHED_ON
        return state
    return state
