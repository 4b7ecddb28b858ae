"""Fault injection on the virtual bus, lock-step: every fault is detected, recorded, and answered with zero
torque and the protocol's quick stop in the cycle it is detected; what is only counted keeps running."""

import dataclasses
import math
import itertools

import pytest

from fivebar.controller.gateway import backends, config, loop
from fivebar.controller.gateway.backends import scenario_defaults
from fivebar.controller.gateway.injection import Injection
from fivebar.controller.gateway.faults import Fault

_channel = itertools.count()
START = scenario_defaults()
CONTROLLER = "fmu" if backends.DEFAULT_CONTROLLER_FMU.is_file() else "python"
PLANT = "fmu" if backends.DEFAULT_PLANT_FMU.is_file() else "python"
T_INJ = 0.1  # s of cyclic time at which the faults start


def make_cfg(proto):
    # The plant starts 1 mm beside the reference's start, so the controller commands a clearly non-zero torque
    # from the first cycle on (a zero torque after the fault is then the gateway's doing, not the trajectory's).
    plant = {"backend": PLANT, "params": {"init.x": START["init.x"] + 1e-3, "init.y": START["init.y"],
                                             "init.working_mode1": START["init.working_mode1"],
                                           "init.working_mode2": START["init.working_mode2"]}}
    # The budgets of a 10 ms drive watchdog (5 cycles, 5 ms: a bench's), not the shipped 50 ms of this host: the
    # counts below are those of the rules, whatever the shipped files choose.
    cfg = config.load(f"{proto}_sim")
    return cfg.with_(controller={"backend": CONTROLLER}, plant=plant, channel=f"faults-{next(_channel)}",
                     safety=dataclasses.replace(cfg.safety, drive_watchdog=0.01))


def wrap_controller(monkeypatch, on_step):
    """Every controller the gateway makes calls ``on_step(t, H)`` before each of its steps (a spy, a stall)."""
    make = backends.make_controller

    class Wrapped(backends.ControllerAdapter):
        def __init__(self, inner):
            self.inner = inner

        def set_measurements(self, *a):
            self.inner.set_measurements(*a)

        def do_step(self, t, H):
            on_step(t, H)
            return self.inner.do_step(t, H)

        def torques(self):
            return self.inner.torques()

        def restart(self, t):
            self.inner.restart(t)

        @property
        def can_save_state(self):  # the real-time cycle redoes the step before held cycles from it
            return self.inner.can_save_state

        def save_state(self):
            self.inner.save_state()

        def restore_state(self):
            self.inner.restore_state()

        def close(self):
            self.inner.close()
    monkeypatch.setattr(backends, "make_controller", lambda spec: Wrapped(make(spec)))


def run(proto, inject, duration=0.25, seed=0):
    injections = [Injection.parse(s) for s in ([inject] if isinstance(inject, str) else inject)]
    summary, gw = loop.run(make_cfg(proto), sim=True, duration=duration, injections=injections, seed=seed)
    return summary, gw


def torque_frames(gw, proto, cycle):
    """The torque commands on the bus in a cycle: {node: (payload, controlword or None)}."""
    import struct

    H = gw.cfg.period
    out = {}
    for ts, cid, data, is_rx in gw.recorder.frames:
        # the cycle's frames: from its deadline to the next (sent once its feedback is in, or its window closed)
        if math.floor(ts / H + 1e-9) != gw.k0 + cycle or is_rx:
            continue
        for ax in gw.cfg.axes:
            if proto == "cia402" and cid == 0x200 + ax.node_id:
                cw, pm = struct.unpack("<Hh", data)
                out[ax.node_id] = (pm, cw)
            if proto == "odrive" and cid == (ax.node_id << 5 | 0x0E):
                out[ax.node_id] = (struct.unpack("<f", data)[0], None)
            if proto == "odrive" and cid == (ax.node_id << 5 | 0x07):
                out[("state", ax.node_id)] = struct.unpack("<I", data)[0]
    return out


def assert_stopped_in_detection_cycle(gw, proto, summary, fault, can_send=True):
    """The fault is recorded; from its cycle on the commanded torque is zero and the quick stop is on the bus."""
    kinds = [f["fault"] for f in summary.faults]
    assert fault.value in kinds, kinds
    k = summary.latched["cycle"]
    rows = {r[0]: r for r in gw.recorder.rows}
    assert any(abs(rows[c][10]) + abs(rows[c][11]) > 2e-3 for c in range(max(0, k - 20), k)), \
        "the controller was commanding torque before the fault"
    for c in range(k, max(rows) + 1):
        r = rows[c]
        assert r[10] == 0.0 and r[11] == 0.0 and r[17] == 1, (c, r)
    if not can_send:
        assert all(torque_frames(gw, proto, c) == {} for c in range(k, max(rows) + 1))
        return
    frames = torque_frames(gw, proto, k)
    for ax in gw.cfg.axes:
        payload, cw = frames[ax.node_id]
        assert payload == 0
        if proto == "cia402":
            assert cw == 0x0002  # quick stop
        else:
            assert frames[("state", ax.node_id)] == 1  # Set_Axis_State(IDLE)


PROTOS = ["cia402", "odrive"]


@pytest.mark.parametrize("proto", PROTOS)
def test_ten_percent_dropped_feedback_is_counted_and_the_loop_keeps_running(proto):
    summary, gw = run(proto, "drop:0.1", duration=0.5)
    assert summary.faults == [] and summary.cycles == 500
    dropped = summary.counters["dropped_feedback"]
    assert 30 <= dropped <= 80  # axis 1: 500 cycles x 10 %
    # the controller held its last input on the cycles without feedback
    held = [r for r in gw.recorder.rows if not r[6]]
    assert held and all(r[2] == prev[2] for r, prev in zip(gw.recorder.rows[1:], gw.recorder.rows) if not r[6])


@pytest.mark.parametrize("proto", PROTOS)
def test_five_dropped_in_a_row_is_a_fault_four_is_not(proto):
    summary, _ = run(proto, f"drop_burst@{T_INJ}:4")
    assert summary.faults == [] and summary.counters["dropped_feedback"] == 4
    summary, gw = run(proto, f"drop_burst@{T_INJ}:5")
    assert summary.latched["fault"] == Fault.FEEDBACK_LOST.value
    assert summary.latched["cycle"] == round(T_INJ / gw.cfg.period) + 4  # the fifth missing cycle
    assert_stopped_in_detection_cycle(gw, proto, summary, Fault.FEEDBACK_LOST)


@pytest.mark.parametrize("proto", PROTOS)
def test_cycles_without_feedback_hold_the_torque_and_the_next_step_covers_the_gap(monkeypatch, proto):
    """Four cycles without feedback (within the budget): each holds the last torque and leaves the controller
    alone (a step on a held reading would tell its estimator the robot stood still); then the step before them is
    redone over the 5 periods its torque was really held, from the state saved before it (the C cycle's rule,
    gw_cycle.c controller_step), so the step after them begins at its own time with the measurement taken then.
    A controller that cannot save its state (the Python reference, lock-step only) has that step lengthened."""
    steps = []
    wrap_controller(monkeypatch, lambda t, H: steps.append((t, H)))
    summary, gw = run(proto, f"drop_burst@{T_INJ}:4")
    assert summary.faults == [] and summary.counters["feedback_held"] == 4
    k0 = round(T_INJ / gw.cfg.period)
    rows = gw.recorder.rows
    for k in range(k0, k0 + 4):
        assert rows[k][6] == 0  # the first axis had no feedback (the other had: the pair is what counts)
        assert (rows[k][10], rows[k][11]) == (rows[k0 - 1][10], rows[k0 - 1][11])  # the last command, held
    assert (rows[k0 + 4][10], rows[k0 + 4][11]) != (rows[k0 - 1][10], rows[k0 - 1][11])  # stepped again
    H = gw.cfg.period
    contiguous = lambda seq: all(abs(t1 - (t0 + h0)) < 1e-12 for (t0, h0), (t1, _) in zip(seq, seq[1:]))  # noqa
    if CONTROLLER == "fmu":
        assert len(steps) == summary.cycles - 4 + 1  # one step again
        redo = [j for j in range(1, len(steps)) if steps[j][0] == steps[j - 1][0]]
        assert len(redo) == 1, redo
        j = redo[0]
        assert steps[j - 1] == pytest.approx(((k0 - 1) * H, H)) and steps[j] == pytest.approx(((k0 - 1) * H, 5 * H))
        assert steps[j + 1] == pytest.approx(((k0 + 4) * H, H)) and rows[k0 + 4][1] == pytest.approx((k0 + 4) * H)
        assert contiguous(steps[:j - 1] + steps[j:])  # the redone step replaces the one it redoes
        assert summary.extra["controller_gaps"] == {"redone": 1, "stretched": 0, "longest_s": pytest.approx(4 * H)}
    else:
        assert len(steps) == summary.cycles - 4 and contiguous(steps)
        long = [(t, h) for t, h in steps if h > 1.5 * H]
        assert len(long) == 1 and long[0][0] == pytest.approx(k0 * H) and long[0][1] == pytest.approx(5 * H)
        assert summary.extra["controller_gaps"]["stretched"] == 1


@pytest.mark.parametrize("proto", PROTOS)
def test_a_controller_that_cannot_save_its_state_has_the_step_after_the_gap_lengthened(monkeypatch, proto):
    """The Python reference cannot save its state: on the lock-step clock the C cycle runs it (no state callback),
    and the step after four cycles without feedback begins where the last one ended and is longer by the gap
    (stretched), the communication points contiguous."""
    steps = []
    wrap_controller(monkeypatch, lambda t, H: steps.append((t, H)))
    cfg = make_cfg(proto).with_(controller={"backend": "python"})
    summary, gw = loop.run(cfg, sim=True, duration=0.25, injections=[Injection.parse(f"drop_burst@{T_INJ}:4")])
    assert gw.clock.stats()["clock"] == "lockstep"
    assert summary.faults == [] and summary.counters["feedback_held"] == 4
    H, k0 = gw.cfg.period, round(T_INJ / gw.cfg.period)
    assert len(steps) == summary.cycles - 4
    assert all(abs(t1 - (t0 + h0)) < 1e-12 for (t0, h0), (t1, _) in zip(steps, steps[1:]))
    long = [(t, h) for t, h in steps if h > 1.5 * H]
    assert long == [(pytest.approx(k0 * H), pytest.approx(5 * H))]
    assert summary.extra["controller_gaps"] == {"redone": 0, "stretched": 1, "longest_s": pytest.approx(4 * H)}


@pytest.mark.parametrize("proto", PROTOS)
def test_a_waiting_controller_commands_zero_torque_without_a_fault(monkeypatch, proto):
    """Status 6 ("waiting for a measurement consistent with the reference start"): the cycle counts it, commands
    what the controller gives (zero) and latches nothing; from the first step with status 0 on, torque flows."""
    make = backends.make_controller

    class Waiting(backends.ControllerAdapter):
        def __init__(self, inner):
            self.inner, self.status = inner, 0

        def set_measurements(self, *a):
            self.inner.set_measurements(*a)

        def do_step(self, t, H):
            st = self.inner.do_step(t, H)
            self.status = 6 if t < 0.05 - 1e-9 else st
            return self.status

        def torques(self):
            return (0.0, 0.0) if self.status == 6 else self.inner.torques()

        def restart(self, t):
            self.inner.restart(t)

        def close(self):
            self.inner.close()
    monkeypatch.setattr(backends, "make_controller", lambda spec: Waiting(make(spec)))
    cfg = make_cfg(proto).with_(controller={"backend": "python"})
    summary, gw = loop.run(cfg, sim=True, duration=0.1)
    assert summary.faults == [] and summary.counters["controller_waiting"] == 50
    rows = gw.recorder.rows
    assert all(r[16] == 6 and r[10] == r[11] == 0.0 and r[17] == 0 for r in rows[:50])
    assert all(r[16] == 0 for r in rows[50:]) and any(r[10] != 0.0 for r in rows[50:])


@pytest.mark.parametrize("proto", PROTOS)
def test_frozen_encoder_is_a_fault(proto):
    summary, gw = run(proto, f"frozen@{T_INJ}")
    assert summary.latched["fault"] == Fault.FROZEN_ENCODER.value
    assert_stopped_in_detection_cycle(gw, proto, summary, Fault.FROZEN_ENCODER)


@pytest.mark.parametrize("proto,expected", [("cia402", Fault.ENCODER_RANGE), ("odrive", Fault.ENCODER_NAN)])
def test_nan_encoder_is_a_fault(proto, expected):
    # ODrive sends a float32 NaN; a CiA 402 INTEGER32 cannot, its drives send the INT32_MIN sentinel
    summary, gw = run(proto, f"nan@{T_INJ}")
    assert summary.latched["fault"] == expected.value
    assert summary.latched["cycle"] == round(T_INJ / gw.cfg.period)
    assert_stopped_in_detection_cycle(gw, proto, summary, expected)


@pytest.mark.parametrize("proto", PROTOS)
def test_out_of_range_encoder_is_a_fault(proto):
    summary, gw = run(proto, f"range@{T_INJ}")
    assert summary.latched["fault"] == Fault.ENCODER_RANGE.value
    assert summary.latched["cycle"] == round(T_INJ / gw.cfg.period)
    assert_stopped_in_detection_cycle(gw, proto, summary, Fault.ENCODER_RANGE)


@pytest.mark.parametrize("proto", PROTOS)
def test_drive_fault_is_a_fault(proto):
    summary, gw = run(proto, f"drive_fault@{T_INJ}")
    kinds = {f["fault"] for f in summary.faults}
    if proto == "cia402":  # the EMCY arrives before the statusword shows Fault Reaction Active
        assert summary.latched["fault"] == Fault.EMCY.value and Fault.DRIVE_FAULT.value in kinds
    else:
        assert summary.latched["fault"] == Fault.DRIVE_FAULT.value
    assert_stopped_in_detection_cycle(gw, proto, summary, Fault(summary.latched["fault"]))


def test_cia402_emcy_alone_is_a_fault():
    summary, gw = run("cia402", f"emcy@{T_INJ}")
    assert summary.latched["fault"] == Fault.EMCY.value and summary.counters["emcy_frames"] == 1
    assert "0x4210" in summary.latched["detail"]
    assert_stopped_in_detection_cycle(gw, "cia402", summary, Fault.EMCY)


@pytest.mark.parametrize("proto", PROTOS)
def test_heartbeat_loss_is_a_fault(proto):
    summary, gw = run(proto, f"heartbeat_loss@{T_INJ}", duration=0.6)
    assert summary.latched["fault"] == Fault.HEARTBEAT_LOST.value
    # the last heartbeat came at most one heartbeat period before the loss, the timeout is 0.35 s
    assert T_INJ + 0.35 - 0.1 <= summary.latched["t"] <= T_INJ + 0.35 + 2e-3
    assert_stopped_in_detection_cycle(gw, proto, summary, Fault.HEARTBEAT_LOST)


@pytest.mark.parametrize("proto,expected", [("cia402", Fault.DRIVE_REBOOT), ("odrive", Fault.FEEDBACK_LOST)])
def test_drive_reboot_is_a_fault(proto, expected):
    # CiA 402: the boot-up message is the evidence; an ODrive goes silent while it restarts
    summary, gw = run(proto, f"reboot@{T_INJ}")
    assert summary.latched["fault"] == expected.value
    assert_stopped_in_detection_cycle(gw, proto, summary, expected)


@pytest.mark.parametrize("proto", PROTOS)
@pytest.mark.parametrize("kind,fault", [("send_fail", Fault.SEND_FAILED), ("bus_off", Fault.BUS_OFF)])
def test_send_failure_and_bus_off_are_faults(proto, kind, fault):
    summary, gw = run(proto, f"{kind}@{T_INJ}")
    assert summary.latched["fault"] == fault.value
    assert summary.latched["cycle"] == round(T_INJ / gw.cfg.period)
    # nothing can be sent any more: the record shows zero torque, and no torque frame left after the fault
    assert_stopped_in_detection_cycle(gw, proto, summary, fault, can_send=False)


@pytest.mark.parametrize("proto", PROTOS)
def test_controller_error_is_a_fault(proto):
    summary, gw = run(proto, f"controller_error@{T_INJ}")
    assert summary.latched["fault"] == Fault.CONTROLLER_ERROR.value
    assert "fmi2Error" in summary.latched["detail"]
    assert_stopped_in_detection_cycle(gw, proto, summary, Fault.CONTROLLER_ERROR)


@pytest.mark.parametrize("proto", PROTOS)
def test_malformed_frames_are_counted_and_ignored_until_the_watchdog_trips(proto):
    summary, _ = run(proto, f"malformed@{T_INJ}:3")
    assert summary.faults == [] and summary.counters["malformed_frames"] == 3
    summary, gw = run(proto, f"malformed@{T_INJ}:6")
    assert summary.counters["malformed_frames"] >= 5
    assert summary.latched["fault"] == Fault.FEEDBACK_LOST.value
    assert_stopped_in_detection_cycle(gw, proto, summary, Fault.FEEDBACK_LOST)


@pytest.mark.parametrize("proto", PROTOS)
def test_unknown_ids_in_the_drive_range_are_counted_and_ignored(proto):
    summary, gw = run(proto, f"unknown_id@{T_INJ}:3")
    assert summary.faults == [] and summary.counters["unknown_frames"] == 3
    assert summary.cycles == 250


@pytest.mark.parametrize("proto", PROTOS)
def test_fault_latches_until_an_explicit_reset_then_torque_resumes(proto):
    gw = loop.build(make_cfg(proto), sim=True, injections=[Injection.parse(f"drop_burst@{T_INJ}:5")])
    try:
        gw.start()
        gw.advance(200)
        assert gw.sup.faulted
        latched_at = gw.sup.latched.cycle
        # still latched long after the feedback came back
        assert all(r[17] == 1 and r[10] == 0.0 for r in gw.recorder.rows if r[0] >= latched_at)
        gw.reset_faults()
        gw.advance(50)
        assert not gw.sup.faulted
        tail = gw.recorder.rows[-20:]
        assert all(r[17] == 0 for r in tail) and any(r[10] != 0.0 for r in tail)
    finally:
        gw.safe_stop()
        gw.close()


def test_a_drive_whose_rated_torque_differs_from_the_configuration_is_refused():
    # per-mille torque would be scaled wrongly: the gateway reads 0x6076 back and stops before enabling
    from dataclasses import replace

    from fivebar.controller.gateway import backends
    from fivebar.controller.gateway.drives import StartupError
    from fivebar.controller.gateway.loop import Gateway
    from fivebar.controller.gateway.sim_drives import SimWorld

    cfg = make_cfg("cia402")
    drive_cfg = cfg.with_(axes=(replace(cfg.axes[0], rated_torque=2.0), cfg.axes[1]))
    world = SimWorld(drive_cfg, backends.make_plant(cfg.plant))
    gw = Gateway(cfg, backends.make_controller(cfg.controller), world=world)
    try:
        with pytest.raises(StartupError, match="0x6076 = 2 N m, the configuration says 1 N m"):
            gw.start()
    finally:
        gw.safe_stop()
        gw.close()


@pytest.mark.parametrize("proto", PROTOS)
def test_garbage_on_every_drive_id_is_counted_and_never_crashes_the_loop(proto):
    import can

    gw = loop.build(make_cfg(proto), sim=True)
    try:
        gw.start()
        nid = gw.cfg.axes[0].node_id
        if proto == "cia402":  # short EMCY, empty heartbeat, short SDO reply, short TPDOs, unknown function code
            junk = [(0x80 + nid, b"\x10"), (0x700 + nid, b""), (0x580 + nid, b"\x43"), (0x180 + nid, b"\x00\x01"),
                    (0x280 + nid, b"\x00"), (0x480 + nid, b"\x00")]
        else:  # short heartbeat and estimates, an unknown command id
            junk = [(nid << 5 | 0x01, b"\x00"), (nid << 5 | 0x09, b"\x00\x00"), (nid << 5 | 0x1E, b"")]
        for cid, data in junk:
            gw.world.bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        gw.advance(20)
    finally:
        gw.safe_stop()
        gw.close()
    c = gw.sup.counters
    assert c.malformed_frames + c.unknown_frames == len(junk)
    assert gw.cycles == 20 and not gw.sup.faulted


def test_an_odrive_that_disarms_on_its_watchdog_during_start_up_is_armed_again_and_the_run_goes_on(caplog):
    # A host stall longer than safety.drive_watchdog while the gateway brings the drives up (20 cycles without a
    # command, the drives' watchdog is 10 ms) disarms them with AXIS_ERROR_WATCHDOG_TIMER_EXPIRED; the start-up,
    # still at zero torque, arms them again instead of timing out with the drives idle.
    import logging

    from fivebar.controller.gateway import odrive
    from fivebar.controller.gateway.loop import Gateway
    from fivebar.controller.gateway.sim_drives import SimWorld

    cfg = make_cfg("odrive")
    assert cfg.safety.drive_watchdog <= 0.01
    world = SimWorld(cfg, backends.make_plant(cfg.plant))
    gw = Gateway(cfg, backends.make_controller(cfg.controller), world=world)
    enable = gw.proto.enable_step
    calls = {"n": 0}

    def stalled_enable_step():
        calls["n"] += 1
        if 3 <= calls["n"] < 23:
            return False  # the gateway is held up: nothing reaches the drives
        return enable()

    gw.proto.enable_step = stalled_enable_step
    seen = []
    dispatch = gw.proto.dispatch

    def watching_dispatch(msg):
        dispatch(msg)
        seen.extend(hb.axis_error for hb in gw.proto.hb if hb is not None)

    gw.proto.dispatch = watching_dispatch
    try:
        with caplog.at_level(logging.WARNING, logger="fivebar.controller.gateway.drives"):
            n = gw.start()
        assert odrive.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED in seen  # the stall did disarm the drives
        assert gw.proto.rearms >= 1 and "disarmed on its watchdog" in caplog.text
        assert gw.proto.cyclic and n * cfg.period < cfg.safety.startup_timeout
        gw.advance(50)
        assert not gw.sup.faulted, gw.sup.latched
    finally:
        gw.safe_stop()
        gw.close()
