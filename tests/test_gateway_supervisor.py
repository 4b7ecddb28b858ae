"""The gateway's one supervisor, the C cycle's (gw_check_feedback, gw_limit of libfivebar_gwcycle through ctypes:
the functions the cycle calls each cycle): torque clamp and slew limit, zero torque while latched, watchdogs and
plausibility; the latch's record and its explicit reset (Python: supervisor.Supervisor, between runs); the
clocks' accounting."""

import math
from typing import NamedTuple

import pytest

from fivebar.controller.gateway.clock import RealTimeClock, SimulatedClock
from fivebar.controller.gateway.config import Axis, Safety
from fivebar.controller.gateway.faults import Fault
from fivebar.controller.gateway.supervisor import Supervisor

AXES = (Axis("q11", 1, tau_max=1.0, tau_rate_max=100.0, q_min=-1.0, q_max=2.0),
        Axis("q21", 2, tau_max=1.0, tau_rate_max=100.0, q_min=-1.0, q_max=2.0))
H = 0.001


class Feedback(NamedTuple):
    """One drive's reading in one cycle as the C cycle decodes it: fresh, the raw position, the velocity."""

    fresh: bool
    q: float
    dq: float
    raw_position: float


def fb(q=0.5, dq=0.0, raw=None, fresh=True):
    if raw is None:
        raw = round(q * 1e5) if math.isfinite(q) else q
    return Feedback(fresh, q, dq, raw)


class _CChecks:
    """The C cycle's supervision alone (gw_check_feedback, gw_limit) on the same axes and safety settings; the
    position arrives as the Python side's raw value (1e-5 rad per count: ``fb``), the velocity in rad/s."""

    def __init__(self, axes, safety, period):
        self.k, self.now = 0, 0.0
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

    def check(self, fbs):
        """One cycle's checks at cycle self.k (then the next), time self.now (heartbeats)."""
        out = self.check_feedback(self.k, self.now, fbs)
        self.k += 1
        return out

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


    @property
    def faulted(self):
        return bool(self.c.latched)

    def latched(self):
        from fivebar.controller.gateway.ccycle_lib import FAULTS

        return FAULTS[self.c.latched] if self.c.latched else None

    def latch(self, fault):
        """A fault latched as the cycle is handed one (ccycle's fill: the code of the latched fault)."""
        from fivebar.controller.gateway.ccycle_lib import FAULTS

        self.c.latched = FAULTS.index(fault)

    def reset(self):
        """The explicit reset as the gateway hands it to the next run (Supervisor.reset, ccycle's fill): the latch
        cleared, the watchdogs' counts too."""
        self.c.latched = 0
        for a in self.c.axis:
            a.missed = a.same = a.has_last_raw = a.has_last_q = 0
            a.implied = 0.0

    def heartbeat(self, axis, t):
        self.c.axis[axis].last_heartbeat = t


def sup():
    """The C checks, cycle by cycle (``check``: one cycle's feedback at cycle k, time now)."""
    return _CChecks(AXES, Safety(), H)


def test_torque_is_slew_limited_then_clamped():
    s = sup()
    # 100 N m/s at 1 ms: 0.1 N m per cycle
    assert s.limit((5.0, -5.0)) == pytest.approx((0.1, -0.1), abs=1e-15)
    for _ in range(20):
        out = s.limit((5.0, -5.0))
    assert out == (1.0, -1.0)  # clamped at tau_max


def test_zero_torque_at_once_on_a_fault_and_until_reset():
    s = sup()
    for _ in range(20):
        s.limit((0.8, 0.8))
    s.latch(Fault.DRIVE_FAULT)  # as the cycle latches a drive's fault (or the start-up hands one over)
    assert s.limit((0.8, 0.8)) == (0.0, 0.0)  # no slew on the way down
    s.check([fb(), fb()])
    assert s.faulted and s.limit((0.8, 0.8)) == (0.0, 0.0)
    s.reset()
    assert not s.faulted and s.limit((0.8, 0.8)) == pytest.approx((0.1, 0.1), abs=1e-15)  # slew again from zero


def test_the_fault_record_survives_an_explicit_reset():
    """The latch between runs (Python: a fault of the start-up or the safe stop, the C cycle's faults absorbed):
    the first fault since the last reset is the latched one, a reset clears it and the watchdogs' counts, the
    record is kept."""
    s = Supervisor(AXES, Safety(), H)
    s.trip(Fault.DRIVE_FAULT, 0, "test")
    s.trip(Fault.EMCY, 0, "second")
    assert s.faulted and s.latched.fault is Fault.DRIVE_FAULT
    s.watch[0].missed, s.watch[0].last_q = 3, 0.4
    s.reset()
    assert not s.faulted and s.watch[0].missed == 0 and s.watch[0].last_q is None
    assert [f.fault for f in s.faults] == [Fault.DRIVE_FAULT, Fault.EMCY]  # the record survives the reset


def test_non_finite_controller_torque_is_a_fault():
    s = sup()
    assert s.limit((math.nan, 0.2)) == (0.0, 0.0)
    assert s.latched() is Fault.CONTROLLER_ERROR


def test_missing_feedback_holds_the_last_value_and_trips_after_the_timeout():
    s = sup()
    assert s.check([fb(0.3), fb(0.4)]) == [(0.3, 0.0), (0.4, 0.0)]
    for n in range(4):
        assert s.check([fb(fresh=False), fb(0.4)])[0] == (0.3, 0.0)
        assert not s.faulted
    s.check([fb(fresh=False), fb(0.4)])
    assert s.faults()[0][:2] == (Fault.FEEDBACK_LOST, 0)
    assert s.c.dropped_feedback == 5


def test_range_nan_and_jump_checks():
    s = sup()
    s.check([fb(2.5), fb()])
    assert s.latched() is Fault.ENCODER_RANGE
    s = sup()
    s.check([fb(), fb(math.nan)])
    assert s.faults()[0][:2] == (Fault.ENCODER_NAN, 1)
    s = sup()
    s.check([fb(0.5), fb()])
    s.check([fb(0.6), fb()])  # 0.1 rad in 1 ms = 100 rad/s > 40 rad/s
    assert s.latched() is Fault.ENCODER_JUMP


def test_a_jump_is_judged_over_the_time_since_the_last_good_reading():
    """0.1 rad after 5 ms (cycles that skipped ahead: the deadlines a late cycle passed) is 20 rad/s: no jump."""
    s = sup()
    s.check([fb(0.5), fb()])
    s.k += 4
    s.check([fb(0.6), fb()])
    assert not s.faulted


def test_frozen_position_trips_only_while_the_velocity_says_it_moves():
    s = sup()
    for _ in range(50):  # at rest: the same position forever is fine
        s.check([fb(0.5, 0.0, raw=50000), fb()])
    assert not s.faulted
    for k in range(25):
        s.check([fb(0.5, 0.5, raw=50000), fb()])
    assert s.latched() is Fault.FROZEN_ENCODER


def test_a_joint_that_reverses_within_one_count_is_not_frozen():
    """At a velocity reversal the position rightly stays within one count while the velocity passes through
    zero: the motion the velocity implies (its integral) is under a count, though the last velocity times the
    window is not (a real crossing tripped on that at 0.54 s)."""
    s = sup()
    for k in range(41):  # dq from -0.01 to +0.01 rad/s: the implied motion sums to 0
        s.check([fb(0.5, -0.01 + 0.0005 * k, raw=50000), fb()])
    assert not s.faulted
    assert 0.01 * Safety().frozen_cycles * H > 2 * 2 * math.pi / 131072  # the old rule would have tripped


def test_heartbeat_watchdog_uses_the_clock_the_heartbeats_carry():
    s = sup()
    s.heartbeat(0, 10.0)
    s.heartbeat(1, 10.0)
    s.now = 10.3
    s.check([fb(), fb()])
    assert not s.faulted
    s.heartbeat(1, 10.3)
    s.now = 10.36
    s.check([fb(), fb()])
    assert s.faults()[0][:2] == (Fault.HEARTBEAT_LOST, 0)


def test_a_fault_is_recorded_once_per_latch_with_its_cycle():
    """The same fault on the same axis is one record per latch, in the cycle it was seen."""
    s = sup()
    for _ in range(3):
        s.check([fb(2.5), fb()])
    assert s.faults() == [(Fault.ENCODER_RANGE, 0, 0)]


def test_the_lockstep_clock_never_sleeps_and_advances_the_world():
    """Lock-step is the simulated clock with nothing injected: every wait arrives at its deadline, at once, the
    world advanced to it, nothing late."""
    import time

    seen = []
    c = SimulatedClock(H, advance=seen.append, name="lockstep")
    w0 = time.perf_counter()
    for k in range(3):
        c.wait_until(k * H)
    assert time.perf_counter() - w0 < 0.5  # no sleeping (three waits of 1 ms of simulated time)
    assert seen == [0.0, H, 2 * H] and c.now() == 2 * H
    st = c.stats()
    assert st["overruns"] == 0 and st["lateness_max_us"] == 0.0 and st["clock"] == "lockstep"


def test_realtime_clock_counts_a_deadline_missed_by_more_than_a_period_as_an_overrun():
    c = RealTimeClock(H, spin=0.0)
    c.wait_until(c.now() - 0.01)  # 10 ms in the past: 10 periods late
    st = c.stats()
    assert st["overruns"] == 1 and st["cycles"] == 1 and c.lateness[0] >= 0.01
    # the schedule slipped: the next deadline is one period after the late cycle, not ten periods ago
    assert c.slip >= 0.01 and c.deadline(1.0) == 1.0 + c.slip
