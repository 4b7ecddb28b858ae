"""The hardware code path: real-time clock, drives out of process (``drive_sim``) behind a bus that crosses
processes (``udp_loopback``, or vcan where the kernel has it), one thread owning the bus.

No timing is asserted (a loaded host may make any cycle late): the runs must complete, and the supervisor's
verdicts must agree with its own lateness statistics. The full 4.8 s crossings are marked slow.
"""

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import can
import numpy as np
import pytest

from controller.gateway import config, drive_sim, loop, rt
from controller.gateway.sim_drives import Injection
from controller.gateway.supervisor import Fault


def rt_cfg(proto, **kw):
    return config.load(f"{proto}_sim").with_(clock="realtime", **kw)


def assert_verdict_agrees_with_lateness(summary, gw):
    """An overrun fault latched if and only if the lateness statistics exceed the budget."""
    st = gw.clock.stats()
    max_late, max_run = gw.cfg.safety.late_budget(gw.cfg.period)
    beyond = st["lateness_max_us"] > max_late * 1e6 or summary.late["longest_run"] > max_run
    overrun = [f for f in summary.faults if f["fault"] == Fault.OVERRUN.value]
    assert bool(overrun) == beyond, (st, summary.late, overrun)
    # every late cycle is held (within budget) or beyond it (then the overrun latched)
    assert summary.late["held"] <= st["overruns"]
    if not overrun:
        assert summary.late["held"] == st["overruns"]
    assert st["cycles"] == summary.cycles  # start-up and safe-stop ticks are counted apart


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
    # A host stall may latch a fault (overrun, feedback lost) before any torque: run again. The start-up timeout
    # (not under test here) is relaxed for the same reason.
    for _ in range(5):
        lines = []
        summary, gw = loop.run(rt_cfg(proto, safety=config.Safety(startup_timeout=2.0)), sim=True, duration=1.0,
                               announce=lines.append)
        assert_verdict_agrees_with_lateness(summary, gw)
        if np.abs(gw.truth[:, 5:7]).max() > 0:
            break
    assert summary.cycles == 1000 and "out of process" in summary.drives
    assert gw.world is None and gw.truth is not None and len(gw.truth) > 900  # the plant ran in the other process
    assert any(line.startswith("real-time: SCHED_FIFO") for line in lines)
    assert set(summary.realtime) == {"SCHED_FIFO", "affinity", "mlockall"}
    assert_verdict_agrees_with_lateness(summary, gw)
    # the controller commanded torque through the other process: the plant's applied torques are not all zero
    assert np.abs(gw.truth[:, 5:7]).max() > 0
    # the verdict is controller.metrics' (a 1 s run ends mid-crossing: evaluated, not crossed)
    assert summary.metrics is not None and summary.crossed is False


def test_one_thread_owns_the_bus_in_real_time(monkeypatch):
    """Every frame is received and every frame is sent by the thread that runs the loop, and no notifier
    thread exists (canopen's SDO client reads the bus itself while it waits)."""
    from controller.gateway import bus as gwbus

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


@pytest.mark.parametrize("proto,inject,fault", [
    ("cia402", "emcy@0.15", Fault.EMCY),
    ("odrive", "drop_burst@0.15:8", Fault.FEEDBACK_LOST),
    ("cia402", "frozen@0.15", Fault.FROZEN_ENCODER),
    ("odrive", "heartbeat_loss@0.15", Fault.HEARTBEAT_LOST),
    ("cia402", "bus_off@0.15", Fault.BUS_OFF),
])
def test_fault_injection_works_out_of_process(proto, inject, fault):
    from test_gateway_faults import make_cfg  # the plant 1 mm off the reference start: it moves at once

    cfg = make_cfg(proto).with_(clock="realtime")
    inj = Injection.parse(inject)
    for _ in range(3):  # a host stall may latch another fault before the injection: that run judges nothing
        summary, gw = loop.run(cfg, sim=True, duration=0.8, injections=[inj])
        if not (summary.latched and summary.latched["t"] < inj.t and summary.latched["fault"] != fault.value):
            break
    kinds = [f["fault"] for f in summary.faults]
    assert fault.value in kinds, kinds
    assert summary.latched is not None and summary.crossed is False
    k = next(f["cycle"] for f in summary.faults if f["fault"] == fault.value)
    # from the latch on, zero torque is commanded
    assert all(r[10] == 0.0 and r[11] == 0.0 for r in gw.recorder.rows[max(k, summary.latched["cycle"]):])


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
        from controller.gateway import config, loop
        cfg = config.load("cia402_sim").with_(clock="realtime", interface="udp_loopback", channel={chan!r},
                                              safety=config.Safety(drive_watchdog={wd!r}, startup_timeout=2.0,
                                                                   feedback_timeout_cycles=50))
        loop.run(cfg, sim=False, duration=60.0, announce=lambda line: print(line, flush=True))
    """))
    cfg = config.load("cia402_sim").with_(clock="realtime", interface="udp_loopback", channel=chan,
                                          safety=config.Safety(drive_watchdog=wd))
    def one_run():
        with drive_sim.DriveSimProcess(cfg) as sim:
            gwp = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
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
    # torque then stops before its last SYNC): that run says nothing about the drives' own guard, run again.
    # The gateway's own start-up and feedback timeouts are relaxed for the same reason: they are not under test.
    for _ in range(5):
        truth, st = one_run()
        tau = np.abs(truth[:, 5:7]).max(axis=1)
        on = np.nonzero(tau > 0)[0]
        if len(on) <= 50:  # a loaded host: the enable sequence had not finished by the kill
            continue
        # the last SYNC on the plant's time scale; torque off within the guard's time after it
        t_last_sync = st["last_sync_tick"] * cfg.period - st["plant_start_t"]
        t_off = truth[on[-1], 0] - t_last_sync
        if t_off >= 0:
            break
    assert len(on) > 50  # it produced torque under the gateway's control
    assert truth[-1, 0] - truth[on[-1], 0] > 0.1  # and stayed off
    assert st["faults"] == ["0x8130", "0x8130"]  # both drives: EMCY 0x8130, communication lost
    if guard == "sync_watchdog":
        assert t_off <= wd + 2 * cfg.period and st["states"] == ["fault", "fault"]
    else:
        # the consumer time after the last heartbeat: quick stop (0x6007 = 3), a braking ramp until standstill,
        # then the 0x605A = 2 reaction (Switch On Disabled)
        for t_qs in st["quick_stop_started"]:
            assert 0.2 < t_qs - st["last_sync_tick"] * cfg.period <= 0.35 + 0.1 + 0.01
            assert t_off >= t_qs - st["last_sync_tick"] * cfg.period - 0.01
        assert st["states"] == ["switch_on_disabled"] * 2


def test_lateness_budget_defaults_derive_from_the_drive_watchdog():
    s = config.Safety()
    assert s.late_budget(0.001) == (0.005, 5)
    assert config.Safety(drive_watchdog=0.02).late_budget(0.001) == (0.01, 10)
    assert config.Safety(drive_watchdog=0.02).late_budget(0.002) == (0.01, 5)
    assert config.Safety(max_late=0.002, max_consecutive_late=2).late_budget(0.001) == (0.002, 2)


def _forced_realtime_gateway(proto="cia402"):
    """A lock-step gateway whose clock reports the lateness the test sets (the policy, not the host, under
    test)."""
    from test_gateway_faults import make_cfg

    gw = loop.build(make_cfg(proto), sim=True)
    gw.start()
    gw.clock.realtime = True
    gw.clock.last_late = 0.0
    return gw


def test_a_late_cycle_within_budget_holds_the_last_torque_and_is_counted():
    gw = _forced_realtime_gateway()
    try:
        for _ in range(20):
            gw.cycle()
        before = gw.recorder.rows[-1]
        gw.clock.last_late = 0.003  # 3 ms late: within max_late = 5 ms
        gw.cycle()
        held = gw.recorder.rows[-1]
        assert not gw.sup.faulted and gw.late_held == 1 and gw.late_run == 1
        assert (held[10], held[11]) == (before[10], before[11])  # the last torque, not the controller's new one
        assert list(gw.late_log) == [(20, 0.003)]
        gw.clock.last_late = 0.0
        gw.cycle()
        assert gw.late_run == 0 and not gw.sup.faulted
    finally:
        gw.safe_stop()
        gw.close()


@pytest.mark.parametrize("lates,words", [
    ([0.006], "started 6.00 ms late (budget safety.max_late = 5.00 ms)"),
    ([0.002] * 6, "6 late cycles in a row (budget safety.max_consecutive_late = 5)"),
])
def test_beyond_the_budget_is_an_overrun_fault_with_quick_stop(lates, words):
    gw = _forced_realtime_gateway()
    try:
        for _ in range(5):
            gw.cycle()
        for late in lates:
            gw.clock.last_late = late
            gw.cycle()
        assert gw.sup.faulted and gw.sup.latched.fault is Fault.OVERRUN and words in gw.sup.latched.detail
        row = gw.recorder.rows[-1]
        assert row[10] == 0.0 and row[11] == 0.0 and row[12] == 0  # zero torque, quick stop (per-mille 0)
    finally:
        gw.safe_stop()
        gw.close()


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


# --- full crossings on the wall clock ------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_full_realtime_crossing_out_of_process(proto):
    summary, gw = loop.run(rt_cfg(proto), sim=True)
    assert summary.cycles == 4800
    assert_verdict_agrees_with_lateness(summary, gw)
    if not summary.faults:
        assert summary.crossed, summary.metrics["reason"]
