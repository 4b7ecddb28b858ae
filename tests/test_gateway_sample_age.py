"""Each joint reading at its own time (issue 23 item 4, the gateway side): the C cycle knows when each reading was
sampled (ODrive: its encoder estimates' arrival; CiA 402: the SYNC its TPDOs answer) and records its age at the
cycle's time (``Gateway.meas_age``, the record's age1/age2), checked against what the simulated drives really did."""

import math

import numpy as np
import pytest

from fivebar.controller.gateway import config, loop
from fivebar.controller.gateway.injection import Injection
from test_gateway_realtime import judged_run  # a run the host spoiled is run again, then fails (tests/ is on sys.path)

H = 0.001
ROUND_OFF = 1e-12  # times of about 0.1 s, differences of a few ms: a few ulps


def _gateway(proto, channel, **kw):
    cfg = config.load(f"{proto}_sim").with_(controller={"backend": "python"}, plant={"backend": "python"},
                                            channel=channel, **kw)
    return loop.build(cfg, sim=True)


def _cycles(gw, n, drive_sample_t):
    """n cycles one by one; after each, the time (drives' clock) at which each drive sampled the reading it sent
    in that cycle (``drive_sample_t(drive)``)."""
    out = []
    for _ in range(n):
        gw.advance(1)
        out.append([drive_sample_t(d) for d in gw.world.drives])
    return np.array(out)


def test_an_odrive_sampling_on_its_own_clock_gives_the_controller_the_readings_true_age():
    """Each simulated ODrive samples its estimate on its own clock, a different lead before the gateway's cycle;
    the age the cycle records for each joint is the cycle's time minus the drive's own sampling time."""
    gw = _gateway("odrive", "age-odrive")
    leads = (0.0004, 0.00075)
    try:
        for d, lead in zip(gw.world.drives, leads):
            d.sample_lead = lead
        gw.start()
        sampled = _cycles(gw, 40, lambda d: d.sent_sample_t)
        cycle_t = (gw.k0 + np.arange(40)) * H  # each cycle's deadline on the simulated clock (lock-step: no slip)
    finally:
        gw.safe_stop()
        gw.close()
    age = gw.meas_age.values()
    assert len(age) == 40 and gw.sup.faults == []
    # cycle 0: the plant has not moved yet, the estimate is the one of the tick itself
    assert age[0, 1:].tolist() == [0.0, 0.0]
    for i in range(2):
        assert np.allclose(age[1:, 1 + i], cycle_t[1:] - sampled[1:, i], rtol=0, atol=ROUND_OFF)
        assert np.allclose(age[1:, 1 + i], leads[i], rtol=0, atol=ROUND_OFF)


def test_cia402_readings_are_as_old_as_the_sync_they_answer():
    """A CiA 402 drive samples on SYNC: the age is the SYNC's (0 in lock-step, where the SYNC goes out at the
    cycle's deadline), and equals the cycle's time minus the drive's own sampling time."""
    gw = _gateway("cia402", "age-cia402")
    try:
        gw.start()
        sampled = _cycles(gw, 30, lambda d: d.sampled_at)
        cycle_t = (gw.k0 + np.arange(30)) * H
    finally:
        gw.safe_stop()
        gw.close()
    age = gw.meas_age.values()
    assert len(age) == 30 and gw.sup.faults == []
    for i in range(2):
        assert np.allclose(age[:, 1 + i], cycle_t - sampled[:, i], rtol=0, atol=ROUND_OFF)
        assert np.all(age[:, 1 + i] == 0.0)


@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_a_held_reading_ages_by_a_period_each_cycle_until_a_fresh_one_arrives(proto):
    """Cycles without feedback hold the last good reading: its age grows by one period per cycle, and the first
    fresh reading after them is as young as the drive sampled it."""
    lead = 0.0003 if proto == "odrive" else 0.0
    cfg = config.load(f"{proto}_sim").with_(controller={"backend": "fmu"}, plant={"backend": "python"},
                                            channel=f"age-held-{proto}")
    gw = loop.build(cfg, sim=True, injections=[Injection.parse("drop_burst@0.02:4")])
    try:
        for d in gw.world.drives:
            d.sample_lead = lead
        gw.start()
        gw.advance(40)
    finally:
        gw.safe_stop()
        gw.close()
    age, rows = gw.meas_age.values(), gw.recorder.rows
    fresh = np.array([[r[6], r[7]] for r in rows[:40]], dtype=bool)
    held = np.flatnonzero(~fresh[:, 0])
    assert len(held) == 4, held
    k_last = held[0] - 1  # the last fresh cycle before the burst
    for n, k in enumerate(held, start=1):
        assert age[k, 1] == pytest.approx(age[k_last, 1] + n * H, abs=ROUND_OFF)
    k_next = held[-1] + 1
    assert fresh[k_next, 0] and age[k_next, 1] == pytest.approx(lead if k_next > 0 else 0.0, abs=ROUND_OFF)


@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_before_any_reading_the_age_is_unknown_not_zero(proto):
    """The supervisor hands the cycle no sampling time before the first reading: NaN, never a made-up 0."""
    gw = _gateway(proto, f"age-none-{proto}")
    try:
        assert all(math.isnan(w.t_sample) for w in gw.sup.watch)
        gw.start()
        gw.advance(2)
    finally:
        gw.safe_stop()
        gw.close()
    assert all(math.isfinite(w.t_sample) for w in gw.sup.watch)


@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_on_the_wall_clock_the_age_is_the_kernels_arrival_stamp_or_the_syncs(proto):
    """Drives out of process on the wall clock: a CiA 402 reading is as old as its SYNC, which goes out after the
    deadline (age <= 0, no later than the lateness budget allows); an ODrive's estimate, sent on the drive's own
    clock once a period, is stamped by the kernel as it arrives, also while the cycle sleeps: at most a period
    old (plus the host's jitter), no younger than the feedback window's end (taken in the window: sampled after
    the deadline). Measured once, drives' phase as it fell: p5-p95 of 0.57-0.67 ms old, where the time the cycle
    read the frames (at its start) would have said <= 0."""
    import dataclasses

    cfg = config.load(f"{proto}_sim").with_(clock="realtime")
    cfg = cfg.with_(safety=dataclasses.replace(cfg.safety, startup_timeout=2.0))
    summary, gw = judged_run(3, f"{proto} ages on the wall clock", lambda: loop.run(cfg, sim=True, duration=0.3))
    assert summary.faults == [], summary.faults  # none but the host's, and those were run again
    age, rows = gw.meas_age.values(), gw.recorder.rows
    fresh = np.array([[r[6], r[7]] for r in rows[:len(age)]], dtype=bool)
    for i in range(2):
        a = age[fresh[:, i], 1 + i]
        assert len(a) > 250 and np.all(np.isfinite(a))
        if proto == "cia402":
            assert np.all(a <= 0.0) and np.all(a >= -cfg.safety.late_budget(H)[0]), (a.min(), a.max())
        else:
            lo, hi = np.percentile(a, [5, 95])
            assert -cfg.feedback_window <= lo and hi <= H + 2e-4, (lo, hi)


@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_the_controller_fmu_receives_each_readings_true_age(proto):
    """The C cycle sets the controller FMU's q11_meas_age, q21_meas_age each step (its own fmi2SetReal): what the
    FMU holds after each cycle is the cycle's time minus when the simulated drive sampled the reading (ODrive: its
    own clock's lead; CiA 402: the SYNC, 0 in lock-step)."""
    cfg = config.load(f"{proto}_sim").with_(controller={"backend": "fmu"}, plant={"backend": "python"},
                                            channel=f"age-fmu-{proto}")
    gw = loop.build(cfg, sim=True)
    leads = (0.00035, 0.0008) if proto == "odrive" else (0.0, 0.0)
    f = gw.controller.f
    vrs = [f.vr("q11_meas_age"), f.vr("q21_meas_age")]
    truth, told = [], []
    try:
        for d, lead in zip(gw.world.drives, leads):
            d.sample_lead = lead
        gw.start()
        for k in range(30):
            gw.advance(1)
            t_k = (gw.k0 + k) * H
            truth.append([t_k - (d.sent_sample_t if proto == "odrive" else d.sampled_at) for d in gw.world.drives])
            told.append(f.fmu.getReal(vrs))
    finally:
        gw.safe_stop()
        gw.close()
    assert gw.sup.faults == [] and gw.c_cycle.c.n_meas == 6
    assert np.allclose(np.array(told), np.array(truth), rtol=0, atol=ROUND_OFF)
    assert np.allclose(np.array(told)[1:], leads, rtol=0, atol=ROUND_OFF)


def test_the_python_controller_receives_the_ages_through_the_cycles_callback(monkeypatch):
    """The Python reference (the cycle's callback) gets the same ages: the recorded age, from 0 on."""
    from fivebar.controller.gateway import backends

    got = []
    make = backends.make_controller

    def recording(spec):
        c = make(spec)
        inner = c.set_measurements

        def set_measurements(*a):
            got.append(a[4:])
            inner(*a)
        c.set_measurements = set_measurements
        return c
    monkeypatch.setattr(backends, "make_controller", recording)
    gw = _gateway("odrive", "age-python")
    try:
        for d in gw.world.drives:
            d.sample_lead = 0.0006
        gw.start()
        gw.advance(20)
    finally:
        gw.safe_stop()
        gw.close()
    age = gw.meas_age.values()
    assert len(got) == 20 and gw.sup.faults == []
    assert np.allclose(np.array(got), np.maximum(age[:, 1:], 0.0), rtol=0, atol=ROUND_OFF)
    assert np.allclose(np.array(got)[1:], 0.0006, rtol=0, atol=ROUND_OFF)
