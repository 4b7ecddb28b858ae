"""The hardware code path: the real-time C cycle (controller/gateway/ccycle.py, fmu_src/gateway/gw_cycle.c).

Two clocks. On the simulated clock (loop.clock = "simulated": the same C cycle on simulated time, its bus two
hooks to the drives simulated in this process) the logic of lateness, stalls, held cycles and faults is tested
deterministically: an injected stall lasts exactly its length, a late cycle is exactly that late, whatever the host
does. On the wall clock (drives out of process behind ``udp_loopback``) a test asserts what holds whatever the host
does: the verdict agrees with the raw record (recomputed here from the C cycle's rows, not from its counters), a
latched fault is followed by zero torque and the quick stop, an injection is seen or the run shows why not (a
fault the host caused latched first: the faults a host stall can cause are named in HOST_FAULTS, the attempts are
reported, and every retry loop ends in pytest.fail). Crossings on the wall clock are the slow tests'.
"""

import ctypes
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import warnings

import can
import numpy as np
import pytest

from fivebar.controller.gateway import ccycle, ccycle_lib, ccycle_records, cia402, config, drive_sim, loop, odrive, rt
from fivebar.controller.gateway.injection import Injection
from fivebar.controller.gateway.faults import Fault

# what a host stall on the wall clock can latch (a late cycle beyond the budget; a drive process held up past the
# feedback or heartbeat timeout): a run that latched one of them before the moment under test is run again
HOST_FAULTS = frozenset({Fault.OVERRUN.value, Fault.FEEDBACK_LOST.value, Fault.HEARTBEAT_LOST.value})


def host_caused(f):
    """A fault a host stall can cause by itself (a summary's fault): one of HOST_FAULTS, or the drives' own watchdog
    firing because the gateway went quiet longer than safety.drive_watchdog (a start-up hand-over held up: CiA 402
    EMCY 0x8130 communication lost and the fault state it leaves, ODrive axis error 0x800, the watchdog timer)."""
    d = f["detail"]
    return (f["fault"] in HOST_FAULTS or "EMCY 0x8130" in d or "error code 0x8130" in d
            or "ODrive axis error 0x00000800" in d)


def injected_at(inj):
    """(summary, gw) -> True when the latched fault came before the injection: on the plant's time for a fault
    the drive process injects (the plant starts before the cyclic phase: gw.truth_shift), else on cyclic time."""
    from fivebar.controller.gateway.injection import SIM_FAULTS

    def before(summary, gw):
        t = summary.latched["t"] + (gw.truth_shift if inj.kind in SIM_FAULTS else 0.0)
        return t < inj.t - 1e-9
    return before


def rt_cfg(proto, **kw):
    return config.load(f"{proto}_sim").with_(clock="realtime", **kw)


def _sim_cfg(proto="cia402", **kw):
    """The shipped configuration on the simulated clock: the C cycle's logic, whatever the host does."""
    return config.load(f"{proto}_sim").with_(clock="simulated", **kw)


def raw_record(gw):
    """The C cycle's own rows of the run (ccycle_lib.REC_COLS), every one of them (the ring did not wrap)."""
    p = gw.c_cycle
    n = p.c.rec_count
    assert n <= len(p.rec) and gw.rows_lost == 0, (n, len(p.rec), gw.rows_lost)
    return p.rec[:n].copy()


def lateness_policy(lates, period, max_late, max_run):
    """The lateness rule, written again from its definition (not the C code): a cycle later than one period is
    late; late within max_late and at most max_run in a row, it is held; beyond either, an overrun. The held cycles
    and the first overrun cycle (or None)."""
    held, first_overrun, run = [], None, 0
    for k, late in enumerate(lates):
        if late <= period:
            run = 0
            continue
        run += 1
        if late > max_late or run > max_run:
            if first_overrun is None:
                first_overrun = k
        else:
            held.append(k)
    return held, first_overrun


def assert_verdict_agrees_with_record(summary, gw):
    """The summary's lateness verdict, recomputed from the raw record: the cycles held for lateness, the overrun
    (latched exactly at the first cycle beyond the budget, or not at all), the lateness statistics; every held
    cycle (late, or without the feedback of both axes) sent the last command again; then the stop after a latch."""
    R = ccycle_lib.R
    rec = raw_record(gw)
    assert summary.cycles == len(rec) and list(rec[:, R["k"]]) == list(range(len(rec)))
    period = gw.cfg.period
    max_late, max_run = gw.cfg.safety.late_budget(period)
    held, first_overrun = lateness_policy(rec[:, R["late"]], period, max_late, max_run)
    assert list(np.nonzero(rec[:, R["held"]] == 1)[0]) == held, "the cycles held for lateness"
    assert summary.late["held"] == len(held)
    overrun = [f for f in summary.faults if f["fault"] == Fault.OVERRUN.value]
    assert [f["cycle"] for f in overrun] == ([first_overrun] if first_overrun is not None else []), (overrun, held)
    st = gw.clock.stats()
    assert st["cycles"] == len(rec) and st["overruns"] == int(np.sum(rec[:, R["late"]] > period))
    assert st["lateness_max_us"] == pytest.approx(max(0.0, rec[:, R["late"]].max()) * 1e6) if len(rec) else True
    tau = rec[:, [R["tau_cmd1"], R["tau_cmd2"]]]
    for k in range(1, len(rec)):
        if rec[k, R["held"]] and not rec[k, R["faulted"]]:
            assert tuple(tau[k]) == tuple(tau[k - 1]), (k, rec[k])
    if summary.faults:
        assert summary.crossed in (False, None)
    assert_stopped_after_latch(summary, gw)


def assert_stopped_after_latch(summary, gw):
    """A latched fault is followed by zero torque in every cycle from the latch on, in the record and on the bus
    (CiA 402: controlword 0x0002 quick stop and 0 per mille in each command; ODrive: 0 N m and the IDLE request;
    bus-off or a failed send: nothing sent at all)."""
    if summary.latched is None:
        assert not summary.faults
        return
    R = ccycle_lib.R
    rec = raw_record(gw)
    k = summary.latched["cycle"]
    after = rec[k:]  # empty when the latch was the safe stop's (after the cyclic phase)
    assert np.all(after[:, [R["tau_cmd1"], R["tau_cmd2"]]] == 0.0), k
    assert np.all(after[:, R["faulted"]] == 1), k
    # each cycle's command went out as zero, or could not go out at all (NaN: a failed send, bus-off)
    pay = after[:, [R["payload1"], R["payload2"]]]
    assert np.all((pay == 0.0) | np.isnan(pay)), k
    if np.isnan(pay).any():
        assert {Fault.BUS_OFF.value, Fault.SEND_FAILED.value} & {f["fault"] for f in summary.faults}, summary.faults
    if not (pay == 0.0).any() and len(after):  # nothing reached the bus from the latch on
        return
    sent = [(cid, bytes(d)) for _, cid, d, rx in gw.recorder.frames if not rx]
    for ax in gw.cfg.axes:
        if gw.cfg.protocol == "cia402":
            qs = [d for cid, d in sent if cid == 0x200 + ax.node_id and d[:2] == b"\x02\x00"]
            assert qs and all(d[2:4] == b"\x00\x00" for d in qs), (ax.name, qs[:3])
        else:
            idle = odrive.arbitration_id(ax.node_id, odrive.Cmd.SET_AXIS_STATE)
            assert any(cid == idle and d[0] == 1 for cid, d in sent), ax.name


class HostSpoiledRun(UserWarning):
    """A wall-clock run that a fault the host caused spoiled, run again (reported in pytest's warnings summary)."""


def judged_run(attempts, what, run, before=None, check=assert_verdict_agrees_with_record):
    """``run()`` -> (summary, gw) up to ``attempts`` times: a run whose latched fault the host caused (``host_caused``;
    before the moment under test, when ``before`` is given: ``injected_at(injection)``) is a run the host spoiled:
    again. Every run is checked first (``check``: its verdict against its record). Any other fault is the test's to
    judge: returned. After the attempts, pytest.fail naming them."""
    seen = []
    for _ in range(attempts):
        summary, gw = run()
        if check is not None:
            check(summary, gw)
        f = summary.latched
        if f is None or not host_caused(f) or (before is not None and not before(summary, gw)):
            return summary, gw
        seen.append(f"{f['fault']} at t = {f['t']:.3f} s ({f['detail']})")
        warnings.warn(HostSpoiledRun(f"{what}: attempt {len(seen)} of {attempts} run again: {seen[-1]}"))
    pytest.fail(f"{what}: {attempts} attempts, each latched a fault the host caused first: " + "; ".join(seen))


# --- the cross-process bus ------------------------------------------------------------------------------------
ECHO = textwrap.dedent("""
    import can, sys
    bus = can.Bus(interface="udp_loopback", channel=sys.argv[1])
    print("up", flush=True)
    while True:
        m = bus.recv(5.0)
        if m is None or m.arbitration_id == 0x7FF:
            break
        m.arbitration_id += 1
        bus.send(m)
    bus.shutdown()
""")


def test_udp_loopback_bus_carries_frames_between_processes_and_forgets_dead_endpoints(tmp_path):
    chan = tmp_path / "bus"
    bus = can.Bus(interface="udp_loopback", channel=str(chan))
    echo = subprocess.Popen([sys.executable, "-c", ECHO, str(chan)], stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout.readline().strip() == "up"
        sent = [can.Message(arbitration_id=0x180, data=b"\x01\x02\x03", is_extended_id=False),
                can.Message(arbitration_id=0x1ABCDE0, data=bytes(range(8)), is_extended_id=True),
                can.Message(arbitration_id=0x60, is_remote_frame=True, dlc=8, is_extended_id=False),
                can.Message(arbitration_id=0x100, data=bytes(range(12)), is_fd=True, bitrate_switch=True,
                            is_extended_id=False)]
        for m in sent:
            bus.send(m)
        got = [bus.recv(5.0) for _ in sent]
        for a, b in zip(sent, got):
            assert b is not None and b.arbitration_id == a.arbitration_id + 1
            assert (b.is_extended_id, b.is_remote_frame, b.is_fd, b.dlc) == (a.is_extended_id, a.is_remote_frame,
                                                                             a.is_fd, a.dlc)
            assert bytes(b.data) == bytes(a.data)
        assert bus.recv(0.0) is None  # a sender does not hear itself
        bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
        echo.wait(10)
    finally:
        if echo.poll() is None:
            echo.kill()
    # a killed process leaves its endpoint file behind: the next send drops it
    killed = subprocess.Popen([sys.executable, "-c", ECHO, str(chan)], stdout=subprocess.PIPE, text=True)
    assert killed.stdout.readline().strip() == "up"
    killed.kill()
    killed.wait()
    assert any(p.name.startswith(f"{killed.pid}-") for p in chan.iterdir())
    os.utime(chan)  # the directory's mtime is what makes a sender rescan
    bus.send(can.Message(arbitration_id=0x1, is_extended_id=False))
    assert not any(p.name.startswith(f"{killed.pid}-") for p in chan.iterdir())
    bus.shutdown()
    assert not list(chan.iterdir())


def test_a_stray_datagram_is_not_a_frame(tmp_path):
    import socket

    bus = can.Bus(interface="udp_loopback", channel=str(tmp_path))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.sendto(b"\x01", ("127.0.0.1", bus.port))  # too short
    s.sendto(b"\x00\x01\x00\x00\x00\x09" + bytes(9), ("127.0.0.1", bus.port))  # 9 data bytes, not FD
    assert bus.recv(0.2) is None
    s.close()
    bus.shutdown()


# --- the real-time run at small size, drives out of process -------------------------------------------------
@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_one_second_at_1khz_with_the_drives_out_of_process(proto):
    """0.9 s on the wall clock (it ends before the first crossing, planned at 0.9365 s: what happens at the
    singularity on the wall clock is the slow tests'; an ODrive run through it tripped the estimator's divergence
    check at 0.939 s in 1 of 20 runs, the README's known failure), the drives in their own process. Whatever the host does: 900 cycles, the
    verdict agrees with the record, the C cycle decodes and encodes as the Python codecs. On a run the host did
    not spoil (judged_run): torque reached the plant, and (CiA 402) pose and reference agree within 0.5 mm at the
    same instant (0.03-0.09 mm measured on the simulated clock's runs: the cycle is the same). The ODrive's
    accuracy on the wall clock is the slow test below's: its encoder estimates are sampled on the drive's own
    clock, up to a period before the cycle (their age told to the controller since issue 23 item 4; before, 2 of
    30 runs on a loaded host peaked at 0.98-1.5 mm)."""
    import dataclasses

    lines = []
    cfg = rt_cfg(proto)  # the shipped budgets (50 ms watchdog); the start-up is not under test here
    cfg = cfg.with_(safety=dataclasses.replace(cfg.safety, startup_timeout=2.0))
    summary, gw = judged_run(3, "0.9 s out of process", lambda: loop.run(cfg, sim=True, duration=0.9,
                                                                         announce=lines.append))
    assert summary.faults == [], summary.faults  # none but the host's, and those were run again
    assert summary.cycles == 900 and "out of process" in summary.drives
    assert gw.world is None and gw.truth is not None and len(gw.truth) > 800  # the plant ran in the other process
    assert any(line.startswith("real-time: SCHED_FIFO") for line in lines)
    assert set(summary.realtime) == {"SCHED_FIFO", "affinity", "mlockall"}
    # the controller commanded torque through the other process: the plant's applied torques are not all zero
    assert np.abs(gw.truth[:, 5:7]).max() > 0, summary.extra.get("drive_sim")
    # the verdict is controller.metrics' (a 0.9 s run ends before the crossing: evaluated, not crossed), on the cyclic
    # time: the plant started when both power stages were on, the cyclic phase once the gateway had seen it
    assert summary.metrics is not None and summary.crossed is False
    assert 0.0 <= gw.truth_shift < 1.0  # the shift is inside the run (2-93 ms measured)
    if proto == "cia402":
        assert summary.metrics["peak_error"] < 0.5e-3, (summary.metrics, gw.truth_shift)
    # the C cycle decodes by the descriptor table exactly as the Python codec does (every fresh position it fed
    # the controller is the Python decoding of a frame on the bus) and encodes the torque as the Python codec does
    ax = gw.cfg.axes
    if proto == "cia402":
        decoded = {cia402.counts_to_rad(int.from_bytes(d[2:6], "little", signed=True), ax[0].counts_per_rev)
                   for _, cid, d, rx in gw.recorder.frames if rx and cid == 0x180 + ax[0].node_id}
        encode = lambda i, tau: cia402.torque_to_permille(ax[i].motor_torque(tau), ax[i].rated_torque)  # noqa: E731
    else:
        nid = odrive.arbitration_id(ax[0].node_id, odrive.Cmd.GET_ENCODER_ESTIMATES)
        decoded = {odrive.decode_encoder_estimates(d)[0] * 2 * np.pi for _, cid, d, rx in gw.recorder.frames
                   if rx and cid == nid}
        encode = lambda i, tau: odrive.float32(ax[i].motor_torque(tau))  # noqa: E731
    fresh = [r for r in gw.recorder.rows if r[6]]
    assert fresh
    joint = {ax[0].joint_angle(v) for v in decoded}
    assert all(r[2] in joint for r in fresh), [r[2] for r in fresh if r[2] not in joint][:3]
    for r in gw.recorder.rows:
        if not r[17] and r[12] != "":
            assert (r[12], r[13]) == (encode(0, r[10]), encode(1, r[11])), r


@pytest.mark.slow
def test_odrive_out_of_process_accuracy_on_the_wall_clock_over_ten_runs():
    """The ODrive's wall-clock accuracy, counted: 10 runs of 0.9 s (drives out of process, the host's spoiled
    runs run again), each run's peak error against 0.5 mm; every count reported, none allowed over (the
    failure known before issue 23 item 4, when the drive's estimates were taken as of the cycle's time)."""
    import dataclasses
    cfg = rt_cfg("odrive")
    cfg = cfg.with_(safety=dataclasses.replace(cfg.safety, startup_timeout=2.0))
    peaks = []
    for k in range(10):
        summary, gw = judged_run(3, f"ODrive accuracy run {k}", lambda: loop.run(cfg, sim=True, duration=0.9))
        assert summary.faults == [], summary.faults
        peaks.append((summary.metrics["peak_error"], gw.truth_shift))
    over = [p for p in peaks if p[0] >= 0.5e-3]
    assert not over, f"{len(over)} of {len(peaks)} runs over 0.5 mm (peak, truth_shift): {over}"


def test_a_session_longer_than_the_c_records_is_logged_whole_by_the_drainer(monkeypatch):
    """The C cycle's rings hold 256 rows and 2048 frames here, the 1 s run has 1000 rows and ~7000 frames: the
    drainer thread reads them while the cycle runs, so every row and every frame reaches the recorder, once, in
    time order (the safe stop's frames after the cycle's), and nothing is counted lost."""
    monkeypatch.setattr(ccycle, "FRAME_CAPACITY", 2048)
    before = threading.active_count()
    summary, gw = judged_run(3, "the drainer's run", lambda: loop.run(rt_cfg("cia402"), sim=True, duration=1.0,
                                                                      stats_capacity=256), check=None)
    assert summary.faults == [], summary.faults
    assert threading.active_count() == before  # the drainer was joined
    assert gw.c_cycle.c.frame_count > 2048 and gw.c_cycle.c.rec_count == 1000
    assert gw.rows_lost == 0 and gw.frames_lost == 0
    assert summary.counters["rows_lost"] == 0 and summary.counters["frames_lost"] == 0
    assert [r[0] for r in gw.recorder.rows] == list(range(1000))
    t = [f[0] for f in gw.recorder.frames]
    assert all(a <= b for a, b in zip(t, t[1:])), "frames out of time order"
    assert len(gw.cost) == 256 and gw.cost.count == 1000  # the statistics rings keep their size


def test_one_thread_owns_the_bus_in_real_time(monkeypatch):
    """Every frame is received and every frame is sent by the thread that runs the loop, and no notifier
    thread exists (canopen's SDO client reads the bus itself while it waits)."""
    from fivebar.controller.gateway import bus as gwbus

    idents = set()
    for name in ("send", "_recv_internal"):
        orig = getattr(gwbus.GatewayBus, name)

        def wrapped(self, *a, _orig=orig, **k):
            idents.add(threading.get_ident())
            return _orig(self, *a, **k)
        monkeypatch.setattr(gwbus.GatewayBus, name, wrapped)
    monkeypatch.setattr(can, "Notifier", None)  # any use would raise
    before = threading.active_count()
    summary, gw = loop.run(rt_cfg("cia402"), sim=True, duration=0.2)
    assert idents == {threading.get_ident()} and threading.active_count() == before
    assert summary.cycles == 200
    assert_verdict_agrees_with_record(summary, gw)
    assert all(host_caused(f) for f in summary.faults), summary.faults


INJECTIONS = [
    ("cia402", "emcy@0.15", Fault.EMCY),
    ("odrive", "drop_burst@0.15:8", Fault.FEEDBACK_LOST),
    ("cia402", "frozen@0.15", Fault.FROZEN_ENCODER),
    ("odrive", "heartbeat_loss@0.15", Fault.HEARTBEAT_LOST),
    ("cia402", "bus_off@0.15", Fault.BUS_OFF),
    ("cia402", "range@0.15/1", Fault.ENCODER_RANGE),
    ("odrive", "controller_error@0.15", Fault.CONTROLLER_ERROR),
]


@pytest.mark.parametrize("proto,inject,fault", [(p, "drop_burst@0.15:30" if i.startswith("drop_burst") else i, f)
                                                 for p, i, f in INJECTIONS])
def test_fault_injection_works_out_of_process(proto, inject, fault):
    """The injection travels to the drive process (or the C cycle) and is seen; a run where a fault the host
    caused latched before the injection could not see it: again (judged_run, the attempts named). The shipped
    budgets of this kind of host (50 ms watchdog: 25 cycles without feedback, so 30 dropped here): the 5-cycle
    budget of a bench is what a shared host's stalls reach by themselves (feedback_lost before the injection)."""
    import dataclasses

    from test_gateway_faults import make_cfg  # the plant 1 mm off the reference start: it moves at once

    cfg = make_cfg(proto)
    cfg = cfg.with_(clock="realtime", safety=dataclasses.replace(cfg.safety, drive_watchdog=0.05))
    inj = Injection.parse(inject)
    summary, gw = judged_run(3, inject, lambda: loop.run(cfg, sim=True, duration=0.8, injections=[inj]),
                             before=injected_at(inj))
    kinds = [f["fault"] for f in summary.faults]
    assert fault.value in kinds, (kinds, summary.faults, summary.extra.get("drive_sim"))
    assert summary.latched is not None and summary.crossed is False
    assert_stopped_after_latch(summary, gw)


@pytest.mark.parametrize("proto,inject,fault", INJECTIONS)
def test_fault_injection_on_the_simulated_clock_latches_at_its_time(proto, inject, fault):
    """The same injections with the drives in this process on the simulated clock: seen, latched within a few
    cycles of the injection (the detection's own count: 8 cycles without feedback are not yet the 5-cycle budget
    before the fifth), no other fault first, then zero torque and the quick stop."""
    from test_gateway_faults import make_cfg

    inj = Injection.parse(inject)
    summary, gw = loop.run(make_cfg(proto).with_(clock="simulated"), sim=True, duration=0.6, injections=[inj])
    assert_verdict_agrees_with_record(summary, gw)
    assert summary.latched is not None and summary.latched["fault"] == fault.value, summary.faults
    assert inj.t - 1e-9 <= summary.latched["t"] <= inj.t + 0.4, summary.latched  # heartbeat: its 0.35 s timeout
    assert summary.crossed is False and gw.clock.stats()["lateness_max_us"] == 0.0


def test_a_bus_off_after_another_fault_leaves_nothing_on_the_bus():
    """An EMCY latches at 0.1 s (zero torque, quick stop), the bus goes off at 0.15 s: from then on no command goes
    out (payload NaN: not sent) and the record still shows zero torque."""
    from test_gateway_faults import make_cfg

    summary, gw = loop.run(make_cfg("cia402").with_(clock="simulated"), sim=True, duration=0.3,
                           injections=[Injection.parse("emcy@0.1"), Injection.parse("bus_off@0.15")])
    assert_verdict_agrees_with_record(summary, gw)
    assert [f["fault"] for f in summary.faults][:1] == ["emcy"] and "bus_off" in [f["fault"] for f in summary.faults]
    R = ccycle_lib.R
    rec = raw_record(gw)
    assert np.all(np.isnan(rec[150:, R["payload1"]])) and np.all(rec[100:150, R["payload1"]] == 0.0)


# --- stalls and late cycles: the C cycle on the simulated clock -------------------------------------------------
def test_the_simulated_clock_runs_the_c_cycle_on_time():
    """Nothing is late on simulated time: every cycle on its deadline, every feedback fresh, no fault."""
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=0.3)
    assert_verdict_agrees_with_record(summary, gw)
    R = ccycle_lib.R
    rec = raw_record(gw)
    assert summary.faults == [] and gw.clock.stats()["clock"] == "simulated"
    assert np.all(rec[:, R["late"]] == 0.0) and np.all(rec[:, [R["fresh1"], R["fresh2"]]] == 1)
    assert list(rec[:, R["t"]]) == pytest.approx([k * 1e-3 for k in range(300)])


def test_a_gateway_stall_within_the_budget_is_ridden_through():
    """The gateway's cycle held up 15 ms at t = 0.3 s: the next cycle starts exactly 14 ms late, holds the last
    torque, the step before the stall is redone over the 16 ms its torque was held; no fault, and the robot stays
    on its reference."""
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=1.0, injections=[Injection.parse("stall@0.3:0.015")])
    assert_verdict_agrees_with_record(summary, gw)
    assert summary.faults == [] and summary.late["held"] == 1 and summary.late["last"] == [(301, pytest.approx(0.014))]
    assert summary.extra["controller_gaps"] == {"redone": 1, "stretched": 0, "longest_s": pytest.approx(0.015)}
    assert summary.metrics["peak_error"] < 1e-4, summary.metrics  # 0.026 mm


def test_a_gateway_stall_beyond_the_budget_is_an_overrun():
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=0.5, injections=[Injection.parse("stall@0.3:0.03")])
    assert_verdict_agrees_with_record(summary, gw)
    overrun = [f for f in summary.faults if f["fault"] == Fault.OVERRUN.value]
    assert [f["cycle"] for f in overrun] == [301] and overrun[0]["detail"] == (
        "cycle 301 started 29.00 ms late (budget safety.max_late = 25.00 ms)"), summary.faults
    assert summary.latched["cycle"] == 301


@pytest.mark.parametrize("ms,fault", [(15, None), (35, Fault.FEEDBACK_LOST)])
def test_a_drive_simulator_stall_holds_the_torque_until_the_feedback_timeout(ms, fault):
    """The drives held up (on their plant's time 0.3 s): the gateway hears nothing, holds the last torque and
    leaves the controller alone, up to 25 cycles (safety.feedback_timeout_cycles from the 50 ms watchdog); a
    longer silence is feedback_lost."""
    inj = Injection.parse(f"sim_stall@0.3:{ms / 1e3}")
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=0.6, injections=[inj])
    assert_verdict_agrees_with_record(summary, gw)
    if fault is None:
        assert summary.faults == [], summary.faults
        assert summary.counters["feedback_held"] == ms and summary.extra["controller_gaps"]["redone"] == 1
        assert summary.metrics["peak_error"] < 1e-4, summary.metrics
    else:
        assert summary.faults[0]["fault"] == fault.value, summary.faults
        assert "no feedback for 25 cycles" in summary.faults[0]["detail"], summary.faults


@pytest.mark.parametrize("proto,inject", [("cia402", "stall@0.93:0.02"), ("odrive", "sim_stall@0.93:0.02")])
def test_a_crossing_rides_through_a_20_ms_stall_at_the_singularity(proto, inject):
    """The first crossing is planned at t = 0.9365 s: a 20 ms hold of the torque right before it (the gateway's
    cycle held up, or the drives'), on the simulated clock: the whole crossing, crossed, no fault."""
    summary, gw = loop.run(_sim_cfg(proto), sim=True, injections=[Injection.parse(inject)])
    assert_verdict_agrees_with_record(summary, gw)
    assert summary.faults == [] and summary.crossed is True, (summary.faults, summary.metrics)
    assert summary.extra["controller_gaps"]["redone"] == 1


def test_a_fault_of_the_safe_stop_is_stamped_after_the_last_cycle():
    """An EMCY that arrives during the safe stop after the C cycle's 300 cycles (Python handles it) is stamped with
    the cycle after the last one and its time, not with a stale cycle (it was cycle 0, ahead of every C fault)."""
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=0.3, injections=[Injection.parse("emcy@0.3")])
    assert [(f["fault"], f["cycle"], f["t"]) for f in summary.faults] == [("emcy", 300, pytest.approx(0.3))]
    assert_verdict_agrees_with_record(summary, gw)  # no cycle of the record after the latch: nothing to stop there


def _slow_controller(monkeypatch, t_slow, seconds):
    """The controller takes ``seconds`` once, in the step at cyclic time ``t_slow`` (the simulated clock moves on
    by that much while it runs): the next cycle starts late by that much minus one period."""
    from fivebar.controller.gateway import clock as gwclock
    from test_gateway_faults import wrap_controller

    clocks = []
    init = gwclock.SimulatedClock.__init__

    def remember(self, *a, **k):
        init(self, *a, **k)
        clocks.append(self)
    monkeypatch.setattr(gwclock.SimulatedClock, "__init__", remember)

    fired = []

    def stall(t, H):
        if abs(t - t_slow) < 1e-9 and not fired:  # once: not again in the step's redo after the late cycle
            fired.append(t)
            clocks[-1].delay(seconds)
    wrap_controller(monkeypatch, stall)


def test_a_late_cycle_within_budget_holds_the_last_torque_in_the_c_cycle(monkeypatch):
    """A 2.5 ms step at t = 0.1 s: the next cycle starts exactly 1.5 ms late, within the 5 ms budget: the gateway
    sends the last torque again, counts and logs it, and no overrun latches."""
    from test_gateway_faults import make_cfg

    _slow_controller(monkeypatch, 0.1, 0.0025)
    summary, gw = loop.run(make_cfg("cia402").with_(clock="simulated"), sim=True, duration=0.3)
    assert_verdict_agrees_with_record(summary, gw)
    assert summary.faults == [] and summary.late["held"] == 1
    assert summary.late["last"] == [(101, pytest.approx(0.0015))]
    rows = gw.recorder.rows
    assert (rows[101][10], rows[101][11]) == (rows[100][10], rows[100][11])  # the last command, held
    assert (rows[102][10], rows[102][11]) != (rows[100][10], rows[100][11])  # stepped again


def test_beyond_the_budget_the_c_cycle_latches_an_overrun_with_quick_stop(monkeypatch):
    from test_gateway_faults import make_cfg

    _slow_controller(monkeypatch, 0.1, 0.008)
    summary, gw = loop.run(make_cfg("cia402").with_(clock="simulated"), sim=True, duration=0.3)
    assert_verdict_agrees_with_record(summary, gw)  # zero torque and the quick stop from the latch on
    overrun = [f for f in summary.faults if f["fault"] == Fault.OVERRUN.value]
    assert [f["cycle"] for f in overrun] == [101] and summary.latched["cycle"] == 101
    assert overrun[0]["detail"] == "cycle 101 started 7.00 ms late (budget safety.max_late = 5.00 ms)"
    # the cycle after the slow step, on the cyclic clock: the 8 ms the step took are in its time
    assert gw.recorder.rows[101][1] == pytest.approx(0.1 + 0.008)


def test_the_c_cycle_redoes_the_step_before_cycles_without_feedback():
    """Three cycles without the first drive's feedback (its simulator drops them, within the 5-cycle budget):
    they hold the last torque, and the controller FMU (canGetAndSetFMUstate) has its step before them redone over
    the real gap from the state saved before it."""
    from test_gateway_faults import make_cfg

    summary, gw = loop.run(make_cfg("cia402").with_(clock="simulated"), sim=True, duration=0.3,
                           injections=[Injection.parse("drop_burst@0.15:3")])
    assert_verdict_agrees_with_record(summary, gw)  # held cycles repeat the command
    assert summary.faults == [] and summary.counters["feedback_held"] == 3
    assert summary.extra["controller_gaps"] == {"redone": 1, "stretched": 0, "longest_s": pytest.approx(0.003)}
    assert [r[0] for r in gw.recorder.rows if not r[6]] == [150, 151, 152]


@pytest.mark.parametrize("guard", ["sync_watchdog", "heartbeat_consumer"])
def test_killing_the_gateway_switches_the_simulated_drives_off_by_themselves(tmp_path, guard):
    """The gateway process dies mid-run (SIGKILL: no safe stop). The drives stop producing torque by
    themselves: by their SYNC watchdog (safety.drive_watchdog, 10 ms), or, with that watchdog out of the way
    (2 s), by their heartbeat consumer (0x1016, which the gateway configured: 0.35 s) with the 0x6007 reaction
    (quick stop)."""
    chan = str(tmp_path / "bus")
    wd = 0.01 if guard == "sync_watchdog" else 2.0
    script = tmp_path / "gw.py"
    script.write_text(textwrap.dedent(f"""
        from fivebar.controller.gateway import config, loop
        cfg = config.load("cia402_sim").with_(clock="realtime", interface="udp_loopback", channel={chan!r},
                                              safety=config.Safety(drive_watchdog={wd!r}, startup_timeout=2.0,
                                                                   feedback_timeout_cycles=50))
        loop.run(cfg, sim=False, duration=60.0, announce=lambda line: print(line, flush=True))
    """))
    cfg = config.load("cia402_sim").with_(clock="realtime", interface="udp_loopback", channel=chan,
                                          safety=config.Safety(drive_watchdog=wd))
    # a killed process cannot remove its temporary folders (the FMUs it unpacked): they go into one the test removes
    gw_tmp = tmp_path / "gateway-tmp"
    gw_tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(gw_tmp)}

    def one_run():
        with drive_sim.DriveSimProcess(cfg) as sim:
            gwp = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env)
            try:
                assert gwp.stdout.readline().startswith("real-time: ")
                time.sleep(1.2)  # configuration, enable sequence, then cyclic
                gwp.send_signal(signal.SIGKILL)
                gwp.wait()
                time.sleep(0.7)
            finally:
                if gwp.poll() is None:
                    gwp.kill()
            truth = sim.stop()
        return truth, sim.stats

    # A host stall can make the gateway latch a fault and switch the drives off itself before the kill (its
    # torque then stops before its last SYNC), or hold the enable sequence past the kill: such a run says nothing
    # about the drives' own guard, run again (the attempts named). The gateway's own start-up and feedback timeouts
    # are relaxed for the same reason: they are not under test.
    attempts = []
    for _ in range(5):
        truth, st = one_run()
        tau = np.abs(truth[:, 5:7]).max(axis=1)
        on = np.nonzero(tau > 0)[0]
        if len(on) <= 50:
            attempts.append(f"{len(on)} plant steps with torque before the kill (the enable sequence unfinished)")
            continue
        # the last SYNC on the plant's time scale; torque off within the guard's time after it
        t_last_sync = st["last_sync_tick"] * cfg.period - st["plant_start_t"]
        t_off = truth[on[-1], 0] - t_last_sync
        if t_off < 0:
            attempts.append(f"torque off {-t_off * 1e3:.1f} ms before the last SYNC (the gateway stopped it)")
            continue
        t_sync = st["last_sync_tick"] * cfg.period  # on the drives' clock (t_abs)
        if any(t is not None and t < t_sync for t in st["quick_stop_started"]):
            # the gateway latched a fault and quick-stopped the drives before the kill (a braking ramp can end
            # after the last SYNC): the drives' own guard was not what stopped them
            attempts.append(f"the gateway quick-stopped the drives before the kill ({st['quick_stop_started']}, "
                            f"last SYNC {t_sync:.3f} s)")
            continue
        break
    else:
        pytest.fail(f"5 attempts, none judged the drives' own guard: {'; '.join(attempts)}")
    assert truth[-1, 0] - truth[on[-1], 0] > 0.1, st  # and stayed off
    assert st["faults"] == ["0x8130", "0x8130"], st  # both drives: EMCY 0x8130, communication lost
    if guard == "sync_watchdog":
        # within the watchdog of the last SYNC, plus how late the simulator's own watchdog check ran (its process
        # held up by the host: a drive's watchdog is hardware, the simulator's is not; it measures that delay)
        delay = max(d or 0.0 for d in st["watchdog_delay"])
        assert t_off <= wd + 2 * cfg.period + delay and st["states"] == ["fault", "fault"], (t_off, delay, st)
    else:
        # the consumer time after the last heartbeat: quick stop (0x6007 = 3), a braking ramp until standstill,
        # then the 0x605A = 2 reaction (Switch On Disabled)
        for t_qs in st["quick_stop_started"]:
            assert 0.2 < t_qs - st["last_sync_tick"] * cfg.period <= 0.35 + 0.1 + 0.01, (t_qs, st)
            assert t_off >= t_qs - st["last_sync_tick"] * cfg.period - 0.01, (t_off, t_qs, st)
        assert st["states"] == ["switch_on_disabled"] * 2, st


def test_lateness_budget_defaults_derive_from_the_drive_watchdog():
    s = config.Safety()
    assert s.late_budget(0.001) == (0.005, 5)
    assert config.Safety(drive_watchdog=0.02).late_budget(0.001) == (0.01, 10)
    assert config.Safety(drive_watchdog=0.02).late_budget(0.002) == (0.01, 5)
    assert config.Safety(max_late=0.002, max_consecutive_late=2).late_budget(0.001) == (0.002, 2)


def _policy(period=0.001, **safety):
    """A C cycle structure with the lateness budget of these safety settings (the policy alone, no bus)."""
    c = ccycle_lib.Cycle()
    c.period = period
    c.max_late, c.max_consecutive_late = config.Safety(**safety).late_budget(period)
    c.faults, c.fault_cap = ctypes.cast((ccycle_lib.FaultRec * 8)(), ctypes.POINTER(ccycle_lib.FaultRec)), 8
    return c


def test_the_c_lateness_policy_holds_within_budget_and_counts():
    c = _policy()
    assert ccycle.late_policy(c, 0.0004) == (0, 0) and c.late_held == 0
    assert ccycle.late_policy(c, 0.003) == (1, 0)  # 3 ms late: within max_late = 5 ms, held
    assert c.late_held == 1 and c.late_run == 1 and not c.latched
    assert ccycle.late_policy(c, 0.0) == (0, 0) and c.late_run == 0 and c.late_run_max == 1


@pytest.mark.parametrize("lates,why,words", [
    ([0.006], 1, "started 6.00 ms late (budget safety.max_late = 5.00 ms)"),
    ([0.002] * 6, 2, "6 late cycles in a row (budget safety.max_consecutive_late = 5)"),
])
def test_the_c_lateness_policy_beyond_the_budget_is_an_overrun(lates, why, words):
    c = _policy()
    out = [ccycle.late_policy(c, late) for late in lates]
    assert out[-1] == (2, why) and all(o == (1, 0) for o in out[:-1])
    assert ccycle_lib.FAULTS[c.latched] is Fault.OVERRUN and c.fault_count == 1

    class _Gw:  # what fault_detail reads
        cfg = config.load("cia402_sim")
        controller = None
    assert words in ccycle_records.fault_detail(_Gw, c.faults[0], [])


def test_a_redone_step_is_the_step_the_gap_would_have_been():
    """What the C cycle's redo relies on: from the FMU state saved before a step, the same inputs give the same
    torque whatever the step size (the torque is the sample's, the step size only carries the prediction on),
    and the redone step leaves the controller exactly where one step over the whole gap would have."""
    from fivebar.controller.gateway import backends

    H = 0.001
    a, b = backends.FmuController(), backends.FmuController()
    plant = backends.make_plant({"backend": "fmu"})
    t = 0.0
    for _ in range(300):  # under way: the estimator, the integrator and the reference carry state
        q = plant.joints()
        for c in (a, b):
            c.set_measurements(*q)
            assert c.do_step(t, H) == 0
        assert a.torques() == b.torques()
        plant.set_torques(*a.torques())
        plant.do_step(t, H)
        t += H
    q = plant.joints()
    saved = a.f.fmu.getFMUstate()
    a.set_measurements(*q)
    a.do_step(t, H)
    first = a.torques()
    a.f.fmu.setFMUstate(saved)  # the gap: the torque was held 4 periods, not one
    a.set_measurements(*q)
    a.do_step(t, 4 * H)
    assert a.torques() == first
    a.f.fmu.freeFMUstate(saved)
    b.set_measurements(*q)
    b.do_step(t, 4 * H)
    for j in range(4):
        plant.set_torques(*first)
        plant.do_step(t + j * H, H)
    t += 4 * H
    for _ in range(3):
        q = plant.joints()
        for c in (a, b):
            c.set_measurements(*q)
            assert c.do_step(t, H) == 0
        assert a._out == b._out  # torque, status, estimate: bit for bit
        plant.set_torques(*a.torques())
        plant.do_step(t, H)
        t += H
    a.close()
    b.close()
    plant.close()


def test_realtime_grants_are_reported_and_given_back():
    was = os.sched_getscheduler(0), os.sched_getaffinity(0)
    granted = rt.acquire(10, -1, lock_memory=False)
    try:
        assert set(granted) == {"SCHED_FIFO", "affinity", "mlockall"}
        assert granted["mlockall"] == "not requested"
        for k in ("SCHED_FIFO", "affinity"):
            assert granted[k].startswith(("granted", "refused"))
        if granted["SCHED_FIFO"].startswith("granted"):
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
        assert rt.describe(granted).startswith("real-time: SCHED_FIFO ")
    finally:
        rt.release(granted)
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == was


# --- crossings on the wall clock: the slow tests ---------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("proto,inject", [("cia402", None), ("odrive", None), ("cia402", "stall@0.93:0.02"),
                                          ("odrive", "sim_stall@0.93:0.02")])
def test_full_realtime_crossing_out_of_process(proto, inject):
    """The whole crossing on the wall clock, the drives out of process (with a 20 ms stall right before the first
    crossing, at 0.9365 s): crossed, no fault; runs the host spoiled (judged_run) are named in the failure."""
    inj = [Injection.parse(inject)] if inject else []
    summary, gw = judged_run(3, f"{proto} crossing {inject or ''}", lambda: loop.run(rt_cfg(proto), sim=True,
                                                                                    injections=inj))
    assert summary.cycles == 4800
    assert summary.faults == [] and summary.crossed, (summary.faults, summary.metrics)


def test_the_real_time_cycle_refuses_a_transport_it_does_not_speak():
    cfg = config.load("cia402_sim").with_(clock="realtime", interface="virtual", channel="rt-refused")
    gw = loop.build(cfg, sim=False)
    try:
        with pytest.raises(ccycle_lib.CycleError, match="speaks udp_loopback and socketcan, not bus.interface = 'virtual'"):
            gw.c_cycle.fill(gw, 1)
    finally:
        gw.close()


# --- the C cycle's records: read while written ---------------------------------------------------------------
def test_a_ring_entry_the_producer_reused_while_it_was_copied_is_lost_not_read():
    """read_ring: a ring of 4 written up to count 6 (entries 2..5 held); the producer publishes up to 9 while the
    copy is made: entries 2..5 may each have been overwritten meanwhile (entry j + 4 reuses j's slot), so none is
    returned and all 6 are counted lost. The entry a whole ring behind is never read: its slot is the next one
    written."""
    buf = np.arange(4.0)  # slot j % 4
    counts = iter([6, 9])
    new, done, lost = ccycle_records.read_ring(buf, 0, lambda: next(counts))
    assert (len(new), done, lost) == (0, 6, 6)
    counts = iter([6, 6])
    buf[:] = [4.0, 5.0, 2.0, 3.0]  # entries 2..5
    new, done, lost = ccycle_records.read_ring(buf, 3, lambda: next(counts))
    assert list(new) == [3.0, 4.0, 5.0] and (done, lost) == (6, 0)  # less than a ring behind: all of it
    counts = iter([6, 6])
    new, done, lost = ccycle_records.read_ring(buf, 1, lambda: next(counts))
    # entry 1 was overwritten before the read, and entry 2's slot is the one entry 6 is written into next (it may
    # be under way: unpublished): both lost
    assert list(new) == [3.0, 4.0, 5.0] and (done, lost) == (6, 2)
    counts = iter([7, 8])  # entry 7 written meanwhile into entry 3's slot, entry 8 perhaps under way into 4's
    new, done, lost = ccycle_records.read_ring(np.array([4.0, 5.0, 6.0, 3.0]), 3, lambda: next(counts))
    assert list(new) == [5.0, 6.0] and (done, lost) == (7, 2)


def test_a_run_whose_records_overflowed_has_no_verdict():
    """The C record holds 64 rows (nothing drains it on the simulated clock until the end): 236 of the 300 rows
    were overwritten, the summary counts them and the run has no verdict."""
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=0.3, stats_capacity=64)
    assert summary.cycles == 300 and summary.counters["rows_lost"] == 300 - 64
    assert summary.crossed is None and "236 cycle rows" in summary.extra["crossed_unknown"], summary.extra
    assert [r[0] for r in gw.recorder.rows] == list(range(236, 300))  # the last 64, once each


def test_the_drainer_never_hands_a_row_on_twice_when_handing_on_fails(monkeypatch):
    """A row or frame is marked read before it is handed on: a recorder that raises on one row loses that row (its
    error is reported by the drainer), and the next drain goes on after it instead of appending the rows before
    it again."""
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=0.1)
    p = gw.c_cycle
    assert len(gw.recorder.rows) == 100
    gw.recorder.rows.clear()
    p.rows_done = 0
    real = gw.recorder.cycle
    calls = []

    def flaky(row):
        calls.append(row[0])
        if len(calls) == 10:
            raise OSError("disk full")
        real(row)
    monkeypatch.setattr(gw.recorder, "cycle", flaky)
    with pytest.raises(OSError):
        ccycle_records.drain(gw, running=False)
    ccycle_records.drain(gw, running=False)
    assert [r[0] for r in gw.recorder.rows] == [k for k in range(100) if k != 9]
    assert calls == list(range(100))


def test_the_controller_fmus_messages_in_the_cycle_go_to_a_c_ring(tmp_path):
    """gw_fmu_log, the controller FMU's logger in the C cycle: while gw_run runs (in_cycle) a message is formatted
    into the ring (no Python called); the drainer copies it into the FMU's FmuLog; outside the cycle a message is
    forwarded at once. The gateway's controller FMU is instantiated with it."""
    from fivebar.controller.fmu_log import FmuLog

    lib = ccycle_lib.library()
    sink = FmuLog("controller")
    ring = ccycle_records.RingLog(lambda: sink)
    log_fn = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                              ctypes.c_char_p, ctypes.c_double)(ctypes.cast(lib.gw_fmu_log, ctypes.c_void_p).value)
    env = ctypes.addressof(ring.s)
    ring.s.in_cycle = 1
    log_fn(env, b"controller", 1, b"logStatusWarning", b"t = %.4f s: in the cycle", 0.25)
    assert ring.s.count == 1 and not sink.messages  # in the ring, not yet in Python
    ring.drain(running=False)
    assert list(sink.messages) == [("Warning", "logStatusWarning", "t = 0.2500 s: in the cycle")], sink.messages
    ring.s.in_cycle = 0
    log_fn(env, b"controller", 3, b"logStatusError", b"outside: %g", 2.0)
    assert ring.s.count == 1 and list(sink.messages)[-1] == ("Error", "logStatusError", "outside: 2")
    for _ in range(ccycle_records.LOG_CAPACITY + 3):  # a full ring: the oldest are overwritten and counted
        ring.s.in_cycle = 1
        log_fn(env, b"controller", 1, b"logStatusWarning", b"again %g", 1.0)
    ring.drain(running=False)
    assert ring.lost == 3 and len(sink.messages) == min(sink.messages.maxlen, 2 + ccycle_records.LOG_CAPACITY)
    # the gateway's controller FMU logs through the C logger (it was instantiated again with it)
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=0.05)
    f = gw.controller.f
    assert gw.c_cycle.ring_log is not None and f.c_logger == (ctypes.cast(lib.gw_fmu_log, ctypes.c_void_p).value,
                                                              ctypes.addressof(gw.c_cycle.ring_log.s))
    assert summary.counters["fmu_messages_lost"] == 0


def test_a_descriptor_that_would_trap_is_refused_with_one_sentence():
    """gw_validate: a descriptor with own_step = 0 (a modulo by zero in the dispatch) is refused by name before
    any cycle runs, as is a field beyond its frame."""
    cfg = _sim_cfg()
    gw = loop.build(cfg, sim=True)
    try:
        gw.start()
        c = gw.c_cycle.fill(gw, 1)
        lib = ccycle_lib.library()
        assert lib.gw_validate(ctypes.byref(c)) == 0, c.error
        c.axis[1].own_step = 0
        assert lib.gw_validate(ctypes.byref(c)) == -1
        assert c.error.decode() == "gw_run: axis[1].own_step = 0 must be >= 1"
        c.axis[1].own_step = 0x80
        c.axis[0].pos.offset = 6  # its 4 bytes beyond the 6-byte TPDO1
        assert lib.gw_validate(ctypes.byref(c)) == -1 and "axis[0].pos.offset = 6" in c.error.decode(), c.error
    finally:
        gw.safe_stop()
        gw.close()


# --- the gap after held cycles, and what the gateway refuses ---------------------------------------------------
def _spy_steps(monkeypatch):
    """Every controller step (t, H) and the measurement it was given, in call order."""
    from test_gateway_faults import wrap_controller

    calls = []
    wrap_controller(monkeypatch, lambda t, H: calls.append((t, H)))
    return calls


def test_after_a_stall_the_step_begins_at_its_own_time_with_the_measurement_taken_then(monkeypatch):
    """The C cycle held up 15 ms at t = 0.3 s (simulated clock: exactly that long): the cycle after it holds the
    last torque (14 ms late, within the 25 ms budget), then the step before the stall is redone from the state saved
    before it over the 15 ms its torque was really held, and the next step begins at that cycle's own time, the
    measurement taken then: the controller's communication points stay on the plant's clock."""
    calls = _spy_steps(monkeypatch)
    summary, gw = loop.run(_sim_cfg(), sim=True, duration=0.5, injections=[Injection.parse("stall@0.3:0.015")])
    assert summary.faults == [] and summary.late["held"] == 1 and summary.late["last"] == [(301, pytest.approx(0.014))]
    assert summary.extra["controller_gaps"] == {"redone": 1, "stretched": 0, "longest_s": pytest.approx(0.015)}
    H = gw.cfg.period
    redo = [j for j in range(1, len(calls)) if calls[j][0] == calls[j - 1][0]]
    assert len(redo) == 1
    j = redo[0]
    assert calls[j - 1] == pytest.approx((0.3, H)) and calls[j] == pytest.approx((0.3, 0.016))
    assert calls[j + 1] == pytest.approx((0.316, H))
    rows = gw.recorder.rows
    after = next(r for r in rows if r[1] > 0.3 + 1e-9 and r[16] == 0 and r[0] > 301)
    assert after[1] == pytest.approx(0.316)  # the cycle that stepped at 0.316 s had its own fresh feedback
    assert after[6] == 1 and after[7] == 1
    assert summary.metrics["peak_error"] < 1e-3, summary.metrics


def test_a_controller_that_cannot_save_its_state_is_refused_in_real_time():
    """The Python reference cannot save its state: stepped after a stall it would begin at the gap's start with a
    measurement from its end (off by the robot's speed times the gap). The real-time cycle
    refuses it with one sentence, on the simulated clock as on the wall clock; lock-step runs it (no stall there)."""
    from fivebar.controller.gateway.backends import BackendRefused

    cfg = _sim_cfg(controller={"backend": "python"})
    with pytest.raises(BackendRefused, match=r"^the PythonReferenceController cannot save its state: the real-time "
                                             r"cycle redoes the step before held cycles"):
        loop.run(cfg, sim=True, duration=0.1, injections=[Injection.parse("stall@0.05:0.015")])
    summary, _ = loop.run(cfg.with_(clock="lockstep"), sim=True, duration=0.05)
    assert summary.cycles == 50 and summary.faults == []


@pytest.mark.parametrize("code", [1, 2])
def test_the_gateway_refuses_a_pose_source_it_does_not_wire(code):
    """est.pose_source = 1 (external) or 2 (fused) makes the controller estimate from an external pose or a camera;
    the gateway feeds it the encoders only, so it refuses the configuration with one sentence, on any clock."""
    from fivebar.controller.gateway.backends import BackendRefused

    cfg = _sim_cfg(controller={"backend": "fmu", "params": {"est.method": 1, "est.pose_source": code}})
    for clock in ("lockstep", "simulated"):
        with pytest.raises(BackendRefused, match=rf"^controller.params: est.pose_source = {code} estimates from .*"
                                                 r"which the gateway does not wire"):
            loop.build(cfg.with_(clock=clock), sim=True)


def test_the_cli_refuses_what_the_gateway_cannot_run_with_status_2(tmp_path):
    """`fivebar hil`: the fused pose source, and the Python controller in real time: exit status 2, one line."""
    base = (config.EXAMPLES_DIR / "cia402_sim.toml").read_text()
    fused = tmp_path / "fused.toml"
    fused.write_text(base.replace('[controller.params]', '[controller.params]\n"est.method" = 1\n'
                                  '"est.pose_source" = 2\n', 1))
    for args, words in [(["--config", str(fused)], "est.pose_source = 2"),
                        (["--config", "cia402_sim", "--controller", "python", "--realtime"],
                         "cannot save its state")]:
        p = subprocess.run([sys.executable, "-m", "fivebar.ssp.cli", "hil", "--sim", "cia402", "--duration", "0.05",
                            "--out", str(tmp_path / "out"), *args], capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
        err = p.stderr.strip().splitlines()
        assert len(err) == 1 and words in err[0], p.stderr
