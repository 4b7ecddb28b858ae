"""ODrive CAN Simple codec against the published layouts (firmware 0.6): ids node<<5|cmd, little-endian
float32 / uint32 payloads, 11-bit ids."""

import math
import struct

import pytest

from fivebar.controller.gateway import odrive
from fivebar.controller.gateway.config import Axis


def test_arbitration_id_is_node_shifted_by_five_or_command():
    assert odrive.arbitration_id(1, odrive.Cmd.SET_INPUT_VEL) == 0x02D
    assert odrive.arbitration_id(3, odrive.Cmd.SET_INPUT_TORQUE) == 0x06E
    assert odrive.arbitration_id(0x3F, odrive.Cmd.CLEAR_ERRORS) == 0x7F8
    assert odrive.split_id(0x06E) == (3, 0x0E)
    with pytest.raises(ValueError, match="64"):
        odrive.arbitration_id(64, odrive.Cmd.HEARTBEAT)


def test_set_input_vel_matches_the_documented_example():
    # odrive-can-protocol docs: node 1, velocity -2.5 rev/s, torque feed-forward 0.25 N m -> id 0x02D, 00 00 20 c0 00 00 80 3e
    m = odrive.set_input_vel(1, -2.5, 0.25)
    assert (m.arbitration_id, bytes(m.data)) == (0x02D, bytes.fromhex("000020c00000803e"))
    assert not m.is_extended_id and m.dlc == 8


def test_set_input_torque_is_one_float32():
    m = odrive.set_input_torque(2, 1.5)
    assert m.arbitration_id == 0x04E and bytes(m.data) == struct.pack("<f", 1.5) == bytes.fromhex("0000c03f")
    assert not m.is_extended_id


def test_heartbeat_layout_error_state_result_trajectory():
    # layout example of the odrive-can-protocol crate docs: 01 00 00 80 08 00 01 00 -> axis error 0x80000001, CLOSED_LOOP_CONTROL, trajectory done
    hb = odrive.decode_heartbeat(bytes.fromhex("0100008008000100"))
    assert hb == odrive.Heartbeat(0x80000001, odrive.AxisState.CLOSED_LOOP_CONTROL, 0, True)
    assert bytes(odrive.heartbeat(5, hb).data) == bytes.fromhex("0100008008000100")
    assert odrive.heartbeat(5, hb).arbitration_id == 0x0A1


def test_encoder_estimates_are_two_float32_turns_and_turns_per_second():
    m = odrive.encoder_estimates(1, 0.25, -1.0)
    assert m.arbitration_id == 0x029 and bytes(m.data) == bytes.fromhex("0000803e000080bf")
    assert odrive.decode_encoder_estimates(m.data) == (0.25, -1.0)


def test_axis_state_controller_mode_and_requests():
    assert bytes(odrive.set_axis_state(0, odrive.AxisState.CLOSED_LOOP_CONTROL).data) == b"\x08\x00\x00\x00"
    m = odrive.set_controller_mode(0, odrive.ControlMode.TORQUE_CONTROL, odrive.InputMode.PASSTHROUGH)
    assert m.arbitration_id == 0x00B and bytes(m.data) == bytes.fromhex("0100000001000000")
    r = odrive.request(1, odrive.Cmd.GET_ENCODER_ESTIMATES)
    assert r.is_remote_frame and r.dlc == 8 and r.arbitration_id == 0x029
    assert odrive.clear_errors(1).arbitration_id == 0x038
    assert odrive.estop(1).arbitration_id == 0x022 and len(odrive.estop(1).data) == 0


def test_float32_position_carries_a_2_17_count_grid_exactly():
    cpr = 2 ** 17
    for n in (0, 1, 27333, -53211, cpr // 2 - 1):
        turns = n / cpr
        assert odrive.float32(turns) == turns  # 24-bit mantissa: exact below 2^7 turns
    assert odrive.float32(0.1) != 0.1 and abs(odrive.float32(0.1) - 0.1) <= 0.1 * 2 ** -24


def test_units_gear_ratio_sign_and_offset():
    ax = Axis("q11", 1, gear_ratio=10.0, sign=-1, offset=0.5)
    q = 1.25
    motor = ax.motor_angle(q)
    assert motor == pytest.approx(-10.0 * (q - 0.5))
    assert ax.joint_angle(motor) == pytest.approx(q)
    assert ax.motor_torque(2.0) == pytest.approx(-0.2)  # a 10:1 gear divides the torque the motor must make
    assert ax.joint_torque(ax.motor_torque(2.0)) == pytest.approx(2.0)
    assert ax.joint_velocity(ax.motor_velocity(3.0)) == pytest.approx(3.0)
    # one motor turn is 1/10 of a joint turn
    assert ax.joint_angle(2 * math.pi) - ax.joint_angle(0.0) == pytest.approx(-2 * math.pi / 10)
