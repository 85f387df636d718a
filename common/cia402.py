"""CiA 402 drive profile shared by the base service's CANopen master and the simulator's drive.

One place defines the object dictionary, the PDO mapping, the controlword commands and the
statusword decoding, so the master (services/base/wheel_drives.py) and the emulated drive
(services/sim/drive_emulator.py) cannot drift apart. Pure: builds objects, reads no clock or file.

Units: velocities (0x60FF target, 0x606C actual) in encoder counts per second, accelerations
(0x6083, 0x6084, 0x6085) in counts per second squared, position (0x6064) in encoder counts (int32,
wraps), as for a drive whose velocity and position factors are 1 (CiA 402 "increments").

Default PDO mapping (the master also writes it by SDO before NMT start, so a real drive with other
defaults ends up with the same layout):

- RPDO1 0x200+node (master -> drive, asynchronous, type 255): controlword u16, target velocity i32
- TPDO1 0x180+node (drive -> master, on every SYNC, type 1): statusword u16, position actual i32
- TPDO2 0x280+node (drive -> master, on every SYNC, type 1): velocity actual i32
"""

from __future__ import annotations

import enum

from canopen import objectdictionary as od

# --- object indices -------------------------------------------------------------------------
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT_TIME = 0x1016
PRODUCER_HEARTBEAT_TIME = 0x1017
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION_CODE = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
PROFILE_ACCELERATION = 0x6083
PROFILE_DECELERATION = 0x6084
QUICK_STOP_DECELERATION = 0x6085
MAX_PROFILE_VELOCITY = 0x607F
TARGET_VELOCITY = 0x60FF

PROFILE_VELOCITY_MODE = 3
#: device type 0x1000: profile 402, "servo drive" type bits
DEVICE_TYPE_VALUE = 0x00020192
#: quick stop option 6: decelerate on the quick stop ramp and stay in QUICK STOP ACTIVE
QUICK_STOP_OPTION_STAY = 6

# --- controlword commands (CiA 402 table "device control commands") -------------------------
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_DISABLE_OPERATION = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080
CW_HALT = 0x0100

# --- statusword bits --------------------------------------------------------------------------
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # active low: 0 means a quick stop is in progress
SW_SWITCH_ON_DISABLED = 1 << 6
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_SPEED_ZERO = 1 << 12  # profile velocity mode: speed is zero

#: EMCY error code for a heartbeat (life guard) event, CiA 301
EMCY_HEARTBEAT = 0x8130


class DriveState(enum.Enum):
    """The CiA 402 power state machine states."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


#: (mask, value) of the statusword for each state, CiA 402 table "state coding"
_STATE_CODING: tuple[tuple[int, int, DriveState], ...] = (
    (0x004F, 0x0000, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x004F, 0x0040, DriveState.SWITCH_ON_DISABLED),
    (0x006F, 0x0021, DriveState.READY_TO_SWITCH_ON),
    (0x006F, 0x0023, DriveState.SWITCHED_ON),
    (0x006F, 0x0027, DriveState.OPERATION_ENABLED),
    (0x006F, 0x0007, DriveState.QUICK_STOP_ACTIVE),
    (0x004F, 0x000F, DriveState.FAULT_REACTION_ACTIVE),
    (0x004F, 0x0008, DriveState.FAULT),
)

#: the statusword state bits each state sets (for the drive side)
STATE_BITS: dict[DriveState, int] = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0040,
    DriveState.READY_TO_SWITCH_ON: 0x0021,
    DriveState.SWITCHED_ON: 0x0023,
    DriveState.OPERATION_ENABLED: 0x0027,
    DriveState.QUICK_STOP_ACTIVE: 0x0007,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F,
    DriveState.FAULT: 0x0008,
}


def decode_state(statusword: int) -> DriveState:
    """The power state a statusword reports (CiA 402 state coding)."""
    for mask, value, state in _STATE_CODING:
        if statusword & mask == value:
            return state
    return DriveState.NOT_READY_TO_SWITCH_ON


# --- PDO mapping ------------------------------------------------------------------------------
#: (pdo number, COB-ID base, transmission type, [(index, subindex, bits), ...])
RPDO_MAPPING: tuple[tuple[int, int, int, tuple[tuple[int, int, int], ...]], ...] = (
    (1, 0x200, 255, ((CONTROLWORD, 0, 16), (TARGET_VELOCITY, 0, 32))),
)
TPDO_MAPPING: tuple[tuple[int, int, int, tuple[tuple[int, int, int], ...]], ...] = (
    (1, 0x180, 1, ((STATUSWORD, 0, 16), (POSITION_ACTUAL, 0, 32))),
    (2, 0x280, 1, ((VELOCITY_ACTUAL, 0, 32),)),
)


def map_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (0x16xx/0x1Axx sub-index value): index << 16 | subindex << 8 | bits."""
    return (index << 16) | (subindex << 8) | bits


def consumer_heartbeat_entry(producer_node_id: int, time_ms: int) -> int:
    """A 0x1016 sub-index value: watch producer_node_id, time out after time_ms (CiA 301)."""
    if not 1 <= producer_node_id <= 127 or not 0 <= time_ms <= 0xFFFF:
        raise ValueError(f"bad consumer heartbeat entry node={producer_node_id} ms={time_ms}")
    return (producer_node_id << 16) | time_ms


def _var(name: str, index: int, subindex: int, data_type: int, access: str, default: int) -> od.ODVariable:
    var = od.ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    return var


def _record(name: str, index: int, members: list[tuple[str, int, str, int]]) -> od.ODRecord:
    record = od.ODRecord(name, index)
    record.add_member(_var("Highest sub-index supported", index, 0, od.UNSIGNED8, "ro", len(members)))
    for sub, (mname, dtype, access, default) in enumerate(members, start=1):
        record.add_member(_var(mname, index, sub, dtype, access, default))
    return record


def object_dictionary(node_id: int, max_velocity_cps: int = 200_000) -> od.ObjectDictionary:
    """The object dictionary of one emulated CiA 402 drive (also the master's view of it)."""
    if not 1 <= node_id <= 127:
        raise ValueError(f"node id {node_id} outside 1..127")
    dictionary = od.ObjectDictionary()
    dictionary.node_id = node_id
    add = dictionary.add_object
    add(_var("Device type", DEVICE_TYPE, 0, od.UNSIGNED32, "ro", DEVICE_TYPE_VALUE))
    add(_var("Error register", ERROR_REGISTER, 0, od.UNSIGNED8, "ro", 0))
    add(_record("Consumer heartbeat time", CONSUMER_HEARTBEAT_TIME,
                [("Consumer heartbeat time 1", od.UNSIGNED32, "rw", 0)]))
    add(_var("Producer heartbeat time", PRODUCER_HEARTBEAT_TIME, 0, od.UNSIGNED16, "rw", 0))
    for number, cob_base, trans_type, entries in RPDO_MAPPING + TPDO_MAPPING:
        is_rx = cob_base in (0x200, 0x300, 0x400, 0x500)
        com_index = (0x1400 if is_rx else 0x1800) + number - 1
        map_index = (0x1600 if is_rx else 0x1A00) + number - 1
        kind = "RPDO" if is_rx else "TPDO"
        add(_record(f"{kind}{number} communication parameter", com_index, [
            ("COB-ID", od.UNSIGNED32, "rw", cob_base + node_id),
            ("Transmission type", od.UNSIGNED8, "rw", trans_type),
        ]))
        slots = [map_entry(*e) for e in entries] + [0] * (8 - len(entries))
        mapping = _record(f"{kind}{number} mapping parameter", map_index,
                          [(f"Mapped object {i}", od.UNSIGNED32, "rw", v) for i, v in enumerate(slots, 1)])
        mapping[0].access_type = "rw"
        mapping[0].default = len(entries)
        add(mapping)
    add(_var("Controlword", CONTROLWORD, 0, od.UNSIGNED16, "rw", 0))
    add(_var("Statusword", STATUSWORD, 0, od.UNSIGNED16, "ro", 0))
    add(_var("Quick stop option code", QUICK_STOP_OPTION_CODE, 0, od.INTEGER16, "rw", QUICK_STOP_OPTION_STAY))
    add(_var("Modes of operation", MODES_OF_OPERATION, 0, od.INTEGER8, "rw", 0))
    add(_var("Modes of operation display", MODES_OF_OPERATION_DISPLAY, 0, od.INTEGER8, "ro", 0))
    add(_var("Position actual value", POSITION_ACTUAL, 0, od.INTEGER32, "ro", 0))
    add(_var("Velocity actual value", VELOCITY_ACTUAL, 0, od.INTEGER32, "ro", 0))
    add(_var("Max profile velocity", MAX_PROFILE_VELOCITY, 0, od.UNSIGNED32, "rw", max_velocity_cps))
    add(_var("Profile acceleration", PROFILE_ACCELERATION, 0, od.UNSIGNED32, "rw", 100_000))
    add(_var("Profile deceleration", PROFILE_DECELERATION, 0, od.UNSIGNED32, "rw", 100_000))
    add(_var("Quick stop deceleration", QUICK_STOP_DECELERATION, 0, od.UNSIGNED32, "rw", 400_000))
    add(_var("Target velocity", TARGET_VELOCITY, 0, od.INTEGER32, "rw", 0))
    return dictionary
