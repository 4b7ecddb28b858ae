"""Safety supervisor: torque clamp and slew limit, zero torque while latched, watchdogs and plausibility, the
latch cleared only by an explicit reset; the real-time clock's overrun accounting."""

import math

from controller.gateway.clock import LockStepClock, RealTimeClock
from controller.gateway.config import Axis, Safety
from controller.gateway.faults import Fault
from controller.gateway.supervisor import AxisFeedback, Supervisor

AXES = (Axis("q11", 1, tau_max=1.0, tau_rate_max=100.0, q_min=-1.0, q_max=2.0),
        Axis("q21", 2, tau_max=1.0, tau_rate_max=100.0, q_min=-1.0, q_max=2.0))
H = 0.001


def sup():
    return Supervisor(AXES, Safety(), H)


def fb(q=0.5, dq=0.0, raw=None, fresh=True):
    if raw is None:
        raw = round(q * 1e5) if math.isfinite(q) else q
    return AxisFeedback(fresh=fresh, q=q, dq=dq, raw_position=raw)


def test_torque_is_slew_limited_then_clamped():
    s = sup()
    # 100 N m/s at 1 ms: 0.1 N m per cycle
    assert s.limit((5.0, -5.0)) == (0.1, -0.1)
    for _ in range(20):
        out = s.limit((5.0, -5.0))
    assert out == (1.0, -1.0)  # clamped at tau_max


def test_zero_torque_at_once_on_a_fault_and_until_reset():
    s = sup()
    for _ in range(20):
        s.limit((0.8, 0.8))
    s.trip(Fault.DRIVE_FAULT, 0, "test")
    assert s.limit((0.8, 0.8)) == (0.0, 0.0)  # no slew on the way down
    s.check_feedback([fb(), fb()])
    assert s.faulted and s.limit((0.8, 0.8)) == (0.0, 0.0)
    s.reset()
    assert not s.faulted and s.limit((0.8, 0.8)) == (0.1, 0.1)  # and the slew limit applies again from zero
    assert [f.fault for f in s.faults] == [Fault.DRIVE_FAULT]  # the record survives the reset


def test_non_finite_controller_torque_is_a_fault():
    s = sup()
    assert s.limit((math.nan, 0.2)) == (0.0, 0.0)
    assert s.latched.fault is Fault.CONTROLLER_ERROR


def test_missing_feedback_holds_the_last_value_and_trips_after_the_timeout():
    s = sup()
    assert s.check_feedback([fb(0.3), fb(0.4)]) == [(0.3, 0.0), (0.4, 0.0)]
    for n in range(4):
        assert s.check_feedback([fb(fresh=False), fb(0.4)])[0] == (0.3, 0.0)
        assert not s.faulted
    s.check_feedback([fb(fresh=False), fb(0.4)])
    assert s.latched.fault is Fault.FEEDBACK_LOST and s.latched.axis == 0
    assert s.counters.dropped_feedback == 5


def test_range_nan_and_jump_checks():
    s = sup()
    s.check_feedback([fb(2.5), fb()])
    assert s.latched.fault is Fault.ENCODER_RANGE
    s = sup()
    s.check_feedback([fb(), fb(math.nan)])
    assert s.latched.fault is Fault.ENCODER_NAN and s.latched.axis == 1
    s = sup()
    s.check_feedback([fb(0.5), fb()])
    s.check_feedback([fb(0.6), fb()])  # 0.1 rad in 1 ms = 100 rad/s > 40 rad/s
    assert s.latched.fault is Fault.ENCODER_JUMP


def test_frozen_position_trips_only_while_the_velocity_says_it_moves():
    s = sup()
    for _ in range(50):  # at rest: the same position forever is fine
        s.check_feedback([fb(0.5, 0.0, raw=100), fb()])
    assert not s.faulted
    for k in range(25):
        s.check_feedback([fb(0.5, 0.5, raw=100), fb()])
    assert s.latched.fault is Fault.FROZEN_ENCODER


def test_a_joint_that_reverses_within_one_count_is_not_frozen():
    """At a velocity reversal the position rightly stays within one count while the velocity passes through
    zero: the motion the velocity implies (its integral) is under a count, though the last velocity times the
    window is not (a real crossing tripped on that at 0.54 s)."""
    s = sup()
    for k in range(41):  # dq from -0.01 to +0.01 rad/s: the implied motion sums to 0
        s.check_feedback([fb(0.5, -0.01 + 0.0005 * k, raw=100), fb()])
    assert not s.faulted
    assert 0.01 * s.safety.frozen_cycles * s.period > 2 * 2 * math.pi / 131072  # the old rule would have tripped


def test_heartbeat_watchdog_uses_the_clock_the_heartbeats_carry():
    s = sup()
    now = [10.0]
    s.now = lambda: now[0]
    s.heartbeat(0, 10.0)
    s.heartbeat(1, 10.0)
    now[0] = 10.3
    s.check_feedback([fb(), fb()])
    assert not s.faulted
    s.heartbeat(1, 10.3)
    now[0] = 10.36
    s.check_feedback([fb(), fb()])
    assert s.latched.fault is Fault.HEARTBEAT_LOST and s.latched.axis == 0


def test_lockstep_clock_never_sleeps_and_advances_the_world():
    seen = []
    c = LockStepClock(H, seen.append)
    for k in range(3):
        c.wait_until(k * H)
    assert seen == [0.0, H, 2 * H] and c.now() == 2 * H and c.stats()["overruns"] == 0


def test_realtime_clock_counts_a_deadline_missed_by_more_than_a_period_as_an_overrun():
    c = RealTimeClock(H, spin=0.0)
    c.wait_until(c.now() - 0.01)  # 10 ms in the past: 10 periods late
    st = c.stats()
    assert st["overruns"] == 1 and st["cycles"] == 1 and c.lateness[0] >= 0.01
    # the schedule slipped: the next deadline is one period after the late cycle, not ten periods ago
    assert c.slip >= 0.01 and c.deadline(1.0) == 1.0 + c.slip
