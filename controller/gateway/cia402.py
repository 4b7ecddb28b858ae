"""CiA 402 (IEC 61800-7-201) drive state machine codec: statusword decoding, controlword commands, the
transitions a drive makes on them, and the torque / position unit conversions of cyclic synchronous torque.

Pure functions, no I/O: the master (``drives``) and the simulated drive (``sim_drives``) both use them, and
the tests check them against the tables of the standard.
"""

from __future__ import annotations

import math
from enum import Enum

# Object indices used by cyclic synchronous torque (CST, mode 10).
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
ERROR_CODE = 0x603F
COMM_CYCLE_PERIOD = 0x1006  # CiA 301: SYNC period [us]
CONSUMER_HEARTBEAT = 0x1016  # CiA 301: sub n = (producer node id << 16) | consumer time [ms]
ABORT_CONNECTION = 0x6007  # CiA 402: reaction to a lost connection (heartbeat): 1 fault, 2 disable voltage, 3 quick stop
MASTER_NODE_ID = 0x7F  # the gateway's own node id: its heartbeat is 0x77F
QUICK_STOP_DECELERATION = 0x6085  # velocity units (0x606C) per second
SUPPORTED_DRIVE_MODES = 0x6502  # bit (mode - 1) per supported mode
ERROR_REGISTER = 0x1001
MODE_CST = 10


class State(str, Enum):
    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"


# Statusword: (mask, value) per state, bits 0-3, 5, 6 (standard table "state coded in the statusword").
_SW_DECODE: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)
SW_VOLTAGE_ENABLED = 0x0010
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_FOLLOWING = 0x1000  # cyclic synchronous modes, bit 12: the drive follows the target value

# The statusword a drive reports in each state (bit 4 voltage enabled once the power stage is on; bit 9 remote).
_SW_ENCODE: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0023 | SW_VOLTAGE_ENABLED,
    State.OPERATION_ENABLED: 0x0027 | SW_VOLTAGE_ENABLED,
    State.QUICK_STOP_ACTIVE: 0x0007 | SW_VOLTAGE_ENABLED,
    State.FAULT_REACTION_ACTIVE: 0x000F | SW_VOLTAGE_ENABLED,
    State.FAULT: 0x0008,
}


def decode_statusword(sw: int) -> State:
    """The drive state coded in a statusword (0x6041)."""
    for mask, value, state in _SW_DECODE:
        if sw & mask == value:
            return state
    # Every 7-bit pattern not in the table is reserved; a drive must not send one.
    raise ValueError(f"decode_statusword: 0x{sw:04X} codes no CiA 402 state")


def encode_statusword(state: State, remote: bool = True, warning: bool = False, following: bool = False) -> int:
    """The statusword a drive sends in ``state`` (``following``: bit 12 of a cyclic synchronous mode)."""
    return (_SW_ENCODE[state] | (SW_REMOTE if remote else 0) | (SW_WARNING if warning else 0)
            | (SW_FOLLOWING if following else 0))


class Command(str, Enum):
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch_on"
    ENABLE_OPERATION = "enable_operation"  # = "switch on + enable operation" (0x0F)
    DISABLE_VOLTAGE = "disable_voltage"
    QUICK_STOP = "quick_stop"
    DISABLE_OPERATION = "disable_operation"  # same bits as SWITCH_ON; meaning depends on the state
    FAULT_RESET = "fault_reset"


CW_FAULT_RESET = 0x0080
# Controlword per command (bits 0 switch on, 1 enable voltage, 2 quick stop (active low), 3 enable op, 7 reset).
CONTROLWORD_OF: dict[Command, int] = {
    Command.SHUTDOWN: 0x0006,
    Command.SWITCH_ON: 0x0007,
    Command.ENABLE_OPERATION: 0x000F,
    Command.DISABLE_VOLTAGE: 0x0000,
    Command.QUICK_STOP: 0x0002,
    Command.DISABLE_OPERATION: 0x0007,
    Command.FAULT_RESET: 0x0080,
}


def decode_controlword(cw: int, previous: int = 0) -> Command | None:
    """The device-control command coded in a controlword (fault reset needs a rising edge of bit 7)."""
    if cw & CW_FAULT_RESET and not previous & CW_FAULT_RESET:
        return Command.FAULT_RESET
    if cw & 0x0002 == 0:
        return Command.DISABLE_VOLTAGE
    if cw & 0x0006 == 0x0002:
        return Command.QUICK_STOP
    if cw & 0x0007 == 0x0006:
        return Command.SHUTDOWN
    if cw & 0x000F == 0x0007:
        return Command.SWITCH_ON  # also "disable operation" from Operation Enabled
    if cw & 0x000F == 0x000F:
        return Command.ENABLE_OPERATION
    return None


_S = State
# (state, command) -> (next state, transition number) of the device control state machine
_TRANSITIONS: dict[tuple[State, Command], tuple[State, int]] = {
    (_S.SWITCH_ON_DISABLED, Command.SHUTDOWN): (_S.READY_TO_SWITCH_ON, 2),
    (_S.READY_TO_SWITCH_ON, Command.SWITCH_ON): (_S.SWITCHED_ON, 3),
    # "switch on + enable operation" (0x0F) from Ready to Switch On: transitions 3 then 4 at once
    (_S.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): (_S.OPERATION_ENABLED, 4),
    (_S.SWITCHED_ON, Command.ENABLE_OPERATION): (_S.OPERATION_ENABLED, 4),
    (_S.OPERATION_ENABLED, Command.SWITCH_ON): (_S.SWITCHED_ON, 5),
    (_S.SWITCHED_ON, Command.SHUTDOWN): (_S.READY_TO_SWITCH_ON, 6),
    (_S.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): (_S.SWITCH_ON_DISABLED, 7),
    (_S.READY_TO_SWITCH_ON, Command.QUICK_STOP): (_S.SWITCH_ON_DISABLED, 7),
    (_S.OPERATION_ENABLED, Command.SHUTDOWN): (_S.READY_TO_SWITCH_ON, 8),
    (_S.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): (_S.SWITCH_ON_DISABLED, 9),
    (_S.SWITCHED_ON, Command.DISABLE_VOLTAGE): (_S.SWITCH_ON_DISABLED, 10),
    (_S.SWITCHED_ON, Command.QUICK_STOP): (_S.SWITCH_ON_DISABLED, 10),
    (_S.OPERATION_ENABLED, Command.QUICK_STOP): (_S.QUICK_STOP_ACTIVE, 11),
    (_S.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): (_S.SWITCH_ON_DISABLED, 12),
    (_S.FAULT, Command.FAULT_RESET): (_S.SWITCH_ON_DISABLED, 15),
}


def transition(state: State, cw: int, previous_cw: int = 0, quick_stop_option: int = 2) -> tuple[State, int | None]:
    """The drive's next state and the transition number (2-12, 15, 16) for controlword ``cw``; (state, None) if
    the command does not apply in this state. Automatic transitions (0, 1, 13, 14) are the drive's own."""
    cmd = decode_controlword(cw, previous_cw)
    S = State
    if cmd is None:
        return state, None
    if state is S.QUICK_STOP_ACTIVE and cmd is Command.ENABLE_OPERATION and quick_stop_option >= 5:
        return S.OPERATION_ENABLED, 16  # only when the quick stop option code keeps the drive in QSA
    return _TRANSITIONS.get((state, cmd), (state, None))


def command_towards_operation_enabled(state: State, last_cw: int) -> int:
    """The controlword that moves a drive one step along the path to Operation Enabled (fault reset needs the
    bit-7 edge, so it alternates 0x0000 / 0x0080)."""
    S = State
    if state is S.FAULT:
        return 0x0000 if last_cw & CW_FAULT_RESET else CW_FAULT_RESET
    if state in (S.SWITCH_ON_DISABLED, S.NOT_READY_TO_SWITCH_ON):
        return CONTROLWORD_OF[Command.SHUTDOWN]
    if state is S.READY_TO_SWITCH_ON:
        return CONTROLWORD_OF[Command.SWITCH_ON]
    if state is S.QUICK_STOP_ACTIVE:
        return CONTROLWORD_OF[Command.DISABLE_VOLTAGE]
    return CONTROLWORD_OF[Command.ENABLE_OPERATION]  # Switched On, Operation Enabled


# --- Units of cyclic synchronous torque ----------------------------------------------------------------------
# Target torque 0x6071 and torque actual 0x6077 are INTEGER16 in per-mille of the rated torque 0x6076 (mN m);
# the motor shaft sees tau_joint / gear_ratio. Position actual 0x6064 is INTEGER32 encoder counts of the motor.

INT16_MIN, INT16_MAX = -32768, 32767
INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1


def torque_to_permille(tau_motor: float, rated_torque: float) -> int:
    """Motor torque [N m] -> 0x6071 value [per-mille of rated torque], rounded to nearest and saturated to int16."""
    v = round(1000.0 * tau_motor / rated_torque)
    return max(INT16_MIN, min(INT16_MAX, v))


def permille_to_torque(value: int, rated_torque: float) -> float:
    """0x6071 / 0x6077 value [per-mille] -> motor torque [N m]."""
    return value * rated_torque / 1000.0


def rad_to_counts(angle_motor: float, counts_per_rev: int) -> int:
    """Motor angle [rad] -> 0x6064 counts, rounded to nearest, wrapped as INTEGER32 like a drive's counter."""
    c = round(angle_motor * counts_per_rev / (2.0 * math.pi))
    return (c - INT32_MIN) % 2 ** 32 + INT32_MIN


def counts_to_rad(counts: int, counts_per_rev: int) -> float:
    """0x6064 counts -> motor angle [rad]."""
    return counts * (2.0 * math.pi) / counts_per_rev
