"""CiA 402 codec: statusword for every state, controlword for every command, every transition of the device
control state machine, the enable path, and the CST unit conversions."""

import math

import pytest

from fivebar.controller.gateway import cia402
from fivebar.controller.gateway.cia402 import Command, State

# (state, statusword the standard's table gives with the don't-care bits cleared)
STATE_BITS = [
    (State.NOT_READY_TO_SWITCH_ON, 0x0000),
    (State.SWITCH_ON_DISABLED, 0x0040),
    (State.READY_TO_SWITCH_ON, 0x0021),
    (State.SWITCHED_ON, 0x0023),
    (State.OPERATION_ENABLED, 0x0027),
    (State.QUICK_STOP_ACTIVE, 0x0007),
    (State.FAULT_REACTION_ACTIVE, 0x000F),
    (State.FAULT, 0x0008),
]


@pytest.mark.parametrize("state,bits", STATE_BITS)
def test_statusword_codes_every_state_and_ignores_dont_care_bits(state, bits):
    assert cia402.decode_statusword(bits) is state
    # bits 4 (voltage enabled), 7 (warning), 8-15 are not part of the state code
    for extra in (0x0010, 0x0080, 0x0200, 0x0400, 0xFF00):
        if state in (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, State.FAULT,
                     State.FAULT_REACTION_ACTIVE):
            extra |= 0x0020 if extra == 0 else 0  # bit 5 is don't-care there too
        assert cia402.decode_statusword(bits | extra) is state
    assert cia402.decode_statusword(cia402.encode_statusword(state)) is state


def test_reserved_statusword_pattern_is_rejected():
    with pytest.raises(ValueError, match="0x0001"):
        cia402.decode_statusword(0x0001)


@pytest.mark.parametrize("cmd,cw", [(Command.SHUTDOWN, 0x06), (Command.SWITCH_ON, 0x07),
                                    (Command.ENABLE_OPERATION, 0x0F), (Command.DISABLE_VOLTAGE, 0x00),
                                    (Command.QUICK_STOP, 0x02)])
def test_controlword_commands_follow_the_standard_bit_patterns(cmd, cw):
    assert cia402.CONTROLWORD_OF[cmd] == cw
    assert cia402.decode_controlword(cw) is cmd
    # bits 4-6 and 8-15 are mode-specific / manufacturer bits: they do not change the command
    assert cia402.decode_controlword(cw | 0x0170) is cmd


def test_fault_reset_needs_a_rising_edge_of_bit_7():
    assert cia402.decode_controlword(0x80, previous=0x00) is Command.FAULT_RESET
    assert cia402.decode_controlword(0x80, previous=0x80) is not Command.FAULT_RESET


S = State
TRANSITIONS = [  # (from, controlword, to, transition number)
    (S.SWITCH_ON_DISABLED, 0x06, S.READY_TO_SWITCH_ON, 2),
    (S.READY_TO_SWITCH_ON, 0x07, S.SWITCHED_ON, 3),
    (S.SWITCHED_ON, 0x0F, S.OPERATION_ENABLED, 4),
    (S.READY_TO_SWITCH_ON, 0x0F, S.OPERATION_ENABLED, 4),  # one 0x0F: transitions 3 and 4 at once
    (S.OPERATION_ENABLED, 0x07, S.SWITCHED_ON, 5),
    (S.SWITCHED_ON, 0x06, S.READY_TO_SWITCH_ON, 6),
    (S.READY_TO_SWITCH_ON, 0x00, S.SWITCH_ON_DISABLED, 7),
    (S.READY_TO_SWITCH_ON, 0x02, S.SWITCH_ON_DISABLED, 7),
    (S.OPERATION_ENABLED, 0x06, S.READY_TO_SWITCH_ON, 8),
    (S.OPERATION_ENABLED, 0x00, S.SWITCH_ON_DISABLED, 9),
    (S.SWITCHED_ON, 0x00, S.SWITCH_ON_DISABLED, 10),
    (S.SWITCHED_ON, 0x02, S.SWITCH_ON_DISABLED, 10),
    (S.OPERATION_ENABLED, 0x02, S.QUICK_STOP_ACTIVE, 11),
    (S.QUICK_STOP_ACTIVE, 0x00, S.SWITCH_ON_DISABLED, 12),
    (S.FAULT, 0x80, S.SWITCH_ON_DISABLED, 15),
]


@pytest.mark.parametrize("start,cw,end,number", TRANSITIONS)
def test_every_device_control_transition(start, cw, end, number):
    assert cia402.transition(start, cw, previous_cw=0) == (end, number)


def test_quick_stop_active_returns_to_operation_only_with_option_codes_5_to_8():
    assert cia402.transition(S.QUICK_STOP_ACTIVE, 0x0F, 0x02, quick_stop_option=6) == (S.OPERATION_ENABLED, 16)
    assert cia402.transition(S.QUICK_STOP_ACTIVE, 0x0F, 0x02, quick_stop_option=2) == (S.QUICK_STOP_ACTIVE, None)


def test_commands_that_do_not_apply_leave_the_state():
    assert cia402.transition(S.SWITCH_ON_DISABLED, 0x0F) == (S.SWITCH_ON_DISABLED, None)
    assert cia402.transition(S.FAULT, 0x0F) == (S.FAULT, None)
    assert cia402.transition(S.FAULT, 0x80, previous_cw=0x80) == (S.FAULT, None)  # no edge, no reset


@pytest.mark.parametrize("start", [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.FAULT,
                                   S.QUICK_STOP_ACTIVE])
def test_enable_path_reaches_operation_enabled_from_every_state(start):
    state, cw, steps = start, 0, 0
    while state is not S.OPERATION_ENABLED:
        new_cw = cia402.command_towards_operation_enabled(state, cw)
        state, _ = cia402.transition(state, new_cw, cw)
        cw = new_cw
        steps += 1
        assert steps < 8
    assert cia402.command_towards_operation_enabled(state, cw) == 0x0F  # stays enabled


def test_torque_per_mille_of_rated_torque_rounds_to_nearest_and_saturates():
    assert cia402.torque_to_permille(0.5, 1.0) == 500
    assert cia402.torque_to_permille(0.0014, 1.0) == 1
    assert cia402.torque_to_permille(-0.0016, 1.0) == -2
    assert cia402.torque_to_permille(100.0, 1.0) == 32767
    assert cia402.torque_to_permille(-100.0, 1.0) == -32768
    assert cia402.permille_to_torque(250, 4.0) == pytest.approx(1.0)
    # the resolution is rated / 1000: the round-trip error is at most half of it
    for tau in (0.0123456, -0.98765, 0.0004999):
        assert abs(cia402.permille_to_torque(cia402.torque_to_permille(tau, 0.5), 0.5) - tau) <= 0.5 * 0.5 / 1000


def test_counts_round_trip_and_wrap_like_an_int32_counter():
    cpr = 2 ** 17
    assert cia402.rad_to_counts(2 * math.pi, cpr) == cpr
    assert cia402.rad_to_counts(-math.pi, cpr) == -cpr // 2
    assert cia402.counts_to_rad(cpr // 4, cpr) == pytest.approx(math.pi / 2)
    q = 1.2528308716  # an angle already on the encoder grid comes back exactly (to a double ulp)
    q_grid = round(q / (2 * math.pi / cpr)) * (2 * math.pi / cpr)
    assert cia402.counts_to_rad(cia402.rad_to_counts(q_grid, cpr), cpr) == pytest.approx(q_grid, abs=1e-15)
    assert cia402.rad_to_counts(2 * math.pi * 2 ** 31 / cpr, cpr) == -(2 ** 31)  # wraps
