"""Safety supervisor: torque clamp and slew limit, zero torque while latched, watchdogs and plausibility, the
latch cleared only by an explicit reset; the real-time clock's overrun accounting."""

import math

import pytest

from fivebar.controller.gateway.clock import LockStepClock, RealTimeClock
from fivebar.controller.gateway.config import Axis, Safety
from fivebar.controller.gateway.faults import Fault
from fivebar.controller.gateway.supervisor import AxisFeedback, Supervisor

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



class _CChecks:
    """The C cycle's supervision alone (gw_check_feedback, gw_limit) on the same axes and safety settings; the
    position arrives as the Python side's raw value (1e-5 rad per count: ``fb``), the velocity in rad/s."""

    def __init__(self, axes, safety, period):
        import ctypes

        from fivebar.controller.gateway import ccycle_lib

        self.lib, self.ct = ccycle_lib.library(), ctypes
        c = self.c = ccycle_lib.Cycle()
        c.period, c.sim = period, 1
        c.feedback_timeout_cycles, c.frozen_cycles = safety.feedback_timeout(period), safety.frozen_cycles
        c.heartbeat_timeout, c.max_joint_speed = safety.heartbeat_timeout, safety.max_joint_speed
        self.records = (ccycle_lib.FaultRec * 256)()
        c.faults, c.fault_cap = ctypes.cast(self.records, ctypes.POINTER(ccycle_lib.FaultRec)), 256
        for a, ax in zip(c.axis, axes):
            for f in (a.pos, a.vel):
                f.mul = f.div = f.post = 1.0
            a.pos.div = 1e5
            a.sign, a.gear, a.offset = 1.0, 1.0, 0.0
            a.q_min, a.q_max, a.tau_max, a.tau_rate_max = ax.q_min, ax.q_max, ax.tau_max, ax.tau_rate_max
            a.count_rad = 2 * math.pi / (ax.counts_per_rev * ax.gear_ratio)

    def check_feedback(self, k, now, fbs):
        c, ct = self.c, self.ct
        c.k_abs, c.sim_now = k, now
        for a, f in zip(c.axis, fbs):
            a.raw_pos, a.raw_vel = f.raw_position, f.dq
        meas = (ct.c_double * 4)()
        self.lib.gw_check_feedback(ct.byref(c), (ct.c_int * 2)(int(fbs[0].fresh), int(fbs[1].fresh)), meas)
        return [(meas[0], meas[2]), (meas[1], meas[3])]

    def limit(self, tau):
        ct = self.ct
        out = (ct.c_double * 2)()
        self.lib.gw_limit(ct.byref(self.c), (ct.c_double * 2)(*tau), out)
        return out[0], out[1]

    def faults(self):
        from fivebar.controller.gateway.ccycle_lib import FAULTS

        return [(FAULTS[r.fault], r.axis if r.axis >= 0 else None, int(r.cycle))
                for r in self.records[:self.c.fault_count]]


def _reading(q, dq):
    raw = round(q * 1e5) if math.isfinite(q) else q
    return fb(raw / 1e5 if math.isfinite(q) else q, dq, raw=raw)


def test_the_c_cycles_checks_and_the_python_supervisor_agree_cycle_by_cycle():
    """The same feedback, heartbeats and torques, 400 cycles of a fixed seed with every kind of bad reading mixed
    in (missing, NaN, out of range, a jump, a frozen position while the velocity says it moves, a silent drive, a
    non-finite torque): the C cycle's checks and the Python supervisor give the same measurements, the same torques
    and the same faults in the same cycles (the two copies are cross-checked, not kept equal by hand)."""
    import random

    rng = random.Random(25)
    seen = set()
    for trial in range(12):
        py, c = sup(), _CChecks(AXES, Safety(), H)
        clock = [0.0]
        py.now = lambda: clock[0]
        q = [0.5, 0.7]
        for k in range(400):
            clock[0] = now = k * H
            py.begin(k, now)
            if k % 100 == 0 and not (trial % 5 == 4 and k > 0):  # trials 4, 9: drives that fall silent
                for i in range(2):
                    py.heartbeat(i, now)
                    c.c.axis[i].last_heartbeat = now
            fbs = []
            for i in range(2):
                dq = rng.uniform(-3.0, 3.0)
                q[i] += dq * H
                f, r = _reading(q[i], dq), rng.random()
                if trial % 3 == 2 and i == 0 and k < 60:
                    f = _reading(0.5, 1.0)  # frozen while the velocity says it moves
                elif (trial % 4 == 1 and i == 1 and 200 <= k < 206) or r < 0.02 * (trial % 4):
                    f = fb(fresh=False)
                elif r < 0.003 * trial:
                    f = _reading(math.nan, dq)
                elif r < 0.004 * trial:
                    f = _reading(2.5, dq)
                elif r < 0.005 * trial:
                    f = _reading(q[i] + 0.2, dq)
                fbs.append(f)
            assert c.check_feedback(k, now, fbs) == py.check_feedback(fbs), (trial, k)
            tau = (rng.uniform(-2, 2), math.nan if trial == 7 and k == 300 else rng.uniform(-2, 2))
            assert c.limit(tau) == py.limit(tau), (trial, k)
            assert py.faulted == bool(c.c.latched), (trial, k, py.latched)
        want = [(f.fault, f.axis, f.cycle) for f in py.faults]
        assert c.faults() == want, trial
        seen |= {f for f, _, _ in want}
    # not vacuous: every per-cycle check of the supervisor fired in some trial
    assert seen >= {Fault.FEEDBACK_LOST, Fault.ENCODER_NAN, Fault.ENCODER_RANGE, Fault.ENCODER_JUMP,
                    Fault.FROZEN_ENCODER, Fault.HEARTBEAT_LOST, Fault.CONTROLLER_ERROR}, seen
