"""ODrive CAN Simple protocol codec (firmware 0.6 layouts): arbitration ids and payloads, no I/O.

Frame id = node_id << 5 | cmd_id (11-bit standard id); payloads little-endian; floats are IEEE-754 float32.
Position in motor turns [rev], velocity [rev/s], torque at the motor [N m].
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import can


class Cmd(IntEnum):
    GET_VERSION = 0x000
    HEARTBEAT = 0x001
    ESTOP = 0x002
    GET_ERROR = 0x003
    SET_AXIS_STATE = 0x007
    GET_ENCODER_ESTIMATES = 0x009
    SET_CONTROLLER_MODE = 0x00B
    SET_INPUT_POS = 0x00C
    SET_INPUT_VEL = 0x00D
    SET_INPUT_TORQUE = 0x00E
    GET_IQ = 0x014
    REBOOT = 0x016
    GET_BUS_VOLTAGE_CURRENT = 0x017
    CLEAR_ERRORS = 0x018


class AxisState(IntEnum):
    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8


# AxisError WATCHDOG_TIMER_EXPIRED: the axis disarmed because no command reached it within
# axis.config.watchdog_timeout (ODrive firmware 0.5/0.6)
AXIS_ERROR_WATCHDOG_TIMER_EXPIRED = 0x800


class ControlMode(IntEnum):
    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1


MAX_NODE_ID = 0x3F  # 6 bits of node id above the 5-bit command id

# Expected payload length per received frame type (a drive's frame with another length is malformed).
PAYLOAD_LEN = {Cmd.HEARTBEAT: 8, Cmd.GET_ENCODER_ESTIMATES: 8, Cmd.GET_ERROR: 8, Cmd.GET_IQ: 8,
               Cmd.SET_INPUT_TORQUE: 4, Cmd.SET_AXIS_STATE: 4, Cmd.SET_CONTROLLER_MODE: 8,
               Cmd.CLEAR_ERRORS: 1, Cmd.REBOOT: 1, Cmd.ESTOP: 0, Cmd.GET_BUS_VOLTAGE_CURRENT: 8}

_F32 = struct.Struct("<f")
_2F32 = struct.Struct("<ff")
_U32 = struct.Struct("<I")
_2U32 = struct.Struct("<II")
_HB = struct.Struct("<IBBBB")


def arbitration_id(node_id: int, cmd: int) -> int:
    """node_id << 5 | cmd."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"odrive: node id {node_id} must be in 0..{MAX_NODE_ID}")
    return (node_id << 5) | (cmd & 0x1F)


def split_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, cmd) of an 11-bit id."""
    return arbitration_id >> 5, arbitration_id & 0x1F


def _msg(node_id: int, cmd: int, data: bytes = b"", remote: bool = False, dlc: int | None = None) -> can.Message:
    return can.Message(arbitration_id=arbitration_id(node_id, cmd), data=data, is_extended_id=False,
                       is_remote_frame=remote, dlc=dlc if dlc is not None else len(data))


def set_input_torque(node_id: int, torque: float) -> can.Message:
    """Set_Input_Torque (0x0E): float32 torque [N m]."""
    return _msg(node_id, Cmd.SET_INPUT_TORQUE, _F32.pack(torque))


def set_input_vel(node_id: int, vel: float, torque_ff: float = 0.0) -> can.Message:
    """Set_Input_Vel (0x0D): float32 velocity [rev/s], float32 torque feed-forward [N m]."""
    return _msg(node_id, Cmd.SET_INPUT_VEL, _2F32.pack(vel, torque_ff))


def set_axis_state(node_id: int, state: AxisState) -> can.Message:
    """Set_Axis_State (0x07): uint32 requested state."""
    return _msg(node_id, Cmd.SET_AXIS_STATE, _U32.pack(int(state)))


def set_controller_mode(node_id: int, control: ControlMode, input_mode: InputMode) -> can.Message:
    """Set_Controller_Mode (0x0B): uint32 control mode, uint32 input mode."""
    return _msg(node_id, Cmd.SET_CONTROLLER_MODE, _2U32.pack(int(control), int(input_mode)))


def clear_errors(node_id: int) -> can.Message:
    """Clear_Errors (0x18): uint8 identify = 0."""
    return _msg(node_id, Cmd.CLEAR_ERRORS, b"\x00")


def estop(node_id: int) -> can.Message:
    """Estop (0x02): no payload; the axis disarms and reports ESTOP_REQUESTED."""
    return _msg(node_id, Cmd.ESTOP)


def reboot(node_id: int) -> can.Message:
    """Reboot (0x16): uint8 action 0 = reboot."""
    return _msg(node_id, Cmd.REBOOT, b"\x00")


def request(node_id: int, cmd: Cmd) -> can.Message:
    """An RTR request for a Get_* message (the drive answers with the data frame)."""
    return _msg(node_id, cmd, remote=True, dlc=PAYLOAD_LEN.get(cmd, 8))


@dataclass(frozen=True)
class Heartbeat:
    axis_error: int
    axis_state: int
    procedure_result: int
    trajectory_done: bool


def heartbeat(node_id: int, hb: Heartbeat) -> can.Message:
    """Heartbeat (0x01): uint32 axis error, uint8 axis state, uint8 procedure result, uint8 trajectory done."""
    return _msg(node_id, Cmd.HEARTBEAT, _HB.pack(hb.axis_error, hb.axis_state, hb.procedure_result,
                                                 int(hb.trajectory_done), 0))


def decode_heartbeat(data: bytes) -> Heartbeat:
    err, state, proc, done, _ = _HB.unpack(bytes(data))
    return Heartbeat(err, state, proc, bool(done & 1))


def encoder_estimates(node_id: int, pos_rev: float, vel_rev_s: float) -> can.Message:
    """Get_Encoder_Estimates (0x09): float32 position [rev], float32 velocity [rev/s]."""
    return _msg(node_id, Cmd.GET_ENCODER_ESTIMATES, _2F32.pack(pos_rev, vel_rev_s))


def decode_encoder_estimates(data: bytes) -> tuple[float, float]:
    return _2F32.unpack(bytes(data))


def decode_f32(data: bytes) -> float:
    return _F32.unpack(bytes(data))[0]


def decode_u32(data: bytes) -> int:
    return _U32.unpack(bytes(data[:4]))[0]


def decode_2u32(data: bytes) -> tuple[int, int]:
    return _2U32.unpack(bytes(data))


def error_frame(node_id: int, active_errors: int, disarm_reason: int) -> can.Message:
    """Get_Error (0x03): uint32 active errors, uint32 disarm reason."""
    return _msg(node_id, Cmd.GET_ERROR, _2U32.pack(active_errors, disarm_reason))


def float32(x: float) -> float:
    """x rounded to the nearest float32, as the payload carries it."""
    return _F32.unpack(_F32.pack(x))[0]
