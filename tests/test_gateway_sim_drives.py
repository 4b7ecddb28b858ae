"""The simulated drives answer as the real protocols do: the CiA 402 drive is a canopen LocalNode with the
shipped EDS (SDO, NMT, heartbeat, PDO mapping written by the master, TPDOs only when operational and only on
SYNC); the simulated ODrive follows the CAN Simple axis state machine, answers RTR requests and latches
errors until Clear_Errors."""

import dataclasses
import itertools

import canopen
import pytest

from fivebar.controller.gateway import cia402, config, loop, odrive
from fivebar.controller.gateway.cia402 import State

_channel = itertools.count()


def gateway(proto):
    cfg = config.load(f"{proto}_sim")  # a 10 ms drive watchdog: the silences below are counted against it
    cfg = cfg.with_(controller={"backend": "python"}, plant={"backend": "python"}, channel=f"simdrv-{next(_channel)}",
                    safety=dataclasses.replace(cfg.safety, drive_watchdog=0.01))
    return loop.build(cfg, sim=True)


def test_shipped_eds_is_a_cst_servo_drive():
    od = canopen.import_od(str(config.DEFAULT_EDS), 5)
    assert od[0x1000].default == 0x00020192  # CiA 402 device profile, servo
    assert od[0x6502].default == 1 << 9  # cyclic synchronous torque, the only mode it implements
    assert od[cia402.QUICK_STOP_DECELERATION].default > 0 and od[cia402.QUICK_STOP_OPTION].default == 2
    assert od[0x1800][1].default == 0x185 and od[0x1400][1].default == 0x205  # $NODEID-relative COB-IDs
    for index in (0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6076, 0x6077, 0x603F, 0x1017):
        assert index in od
    assert od[0x6071].data_type == canopen.objectdictionary.INTEGER16
    assert od[0x6064].data_type == canopen.objectdictionary.INTEGER32


def test_master_configuration_is_stored_in_the_drive_and_reads_back_over_sdo():
    gw = gateway("cia402")
    try:
        gw.start()
        node = gw.proto.nodes[0]
        assert node.sdo[cia402.MODES_DISPLAY].raw == cia402.MODE_CST
        assert node.sdo[0x1017].raw == 100
        assert node.sdo[0x1A00][0].raw == 3
        assert [node.sdo[0x1A00][s].raw for s in (1, 2, 3)] == [0x60410010, 0x60640020, 0x60770010]
        assert [node.sdo[0x1A01][s].raw for s in (1, 2)] == [0x606C0020, 0x603F0010]
        assert node.sdo[0x1400][2].raw == 255 and node.sdo[0x1800][2].raw == 1
        assert cia402.decode_statusword(node.sdo[cia402.STATUSWORD].raw) is State.OPERATION_ENABLED
        with pytest.raises(canopen.SdoAbortedError):  # read-only object
            node.sdo[cia402.STATUSWORD].raw = 0
    finally:
        gw.close()


def test_tpdos_only_on_sync_and_only_when_operational_and_reset_node_restores_the_eds():
    gw = gateway("cia402")
    try:
        gw.start()
        frames = gw.recorder.frames
        drive = gw.world.drives[0]
        n0 = len(frames)
        gw.world.advance_to(gw.clock.now())  # time passes, no SYNC: no PDO
        assert not any(cid == 0x181 for _, cid, _, _ in frames[n0:])
        gw.proto.network.sync.transmit()
        assert sum(cid in (0x181, 0x281) for _, cid, _, _ in frames[n0:]) == 2
        gw.proto.nodes[0].nmt.send_command(0x80)  # PRE-OPERATIONAL: PDOs stop, SDO still answers
        n1 = len(frames)
        gw.proto.network.sync.transmit()
        assert not any(cid in (0x181, 0x281) for _, cid, _, _ in frames[n1:])
        gw.proto.nodes[0].nmt.send_command(0x81)  # reset node: boot-up, EDS defaults, Switch On Disabled
        assert any(cid == 0x701 and data == b"\x00" for _, cid, data, _ in frames[n1:])
        assert drive.state is State.SWITCH_ON_DISABLED
        assert gw.proto.nodes[0].sdo[0x1017].raw == 0 and gw.proto.nodes[0].sdo[0x1A01][0].raw == 0
        assert gw.proto.nodes[0].sdo[cia402.RATED_TORQUE].raw == 1000  # motor data survive the reset
    finally:
        gw.close()


def test_heartbeat_every_100_ms_of_simulated_time_with_the_nmt_state():
    gw = gateway("cia402")
    try:
        gw.start()
        gw.run(0.5)
    finally:
        gw.close()
    beats = [(t, data) for t, cid, data, _ in gw.recorder.frames if cid == 0x701]
    assert len(beats) >= 5 and all(d == b"\x05" for _, d in beats[1:])
    gaps = {round(b[0] - a[0], 9) for a, b in zip(beats, beats[1:])}
    assert gaps == {0.1}


def test_target_torque_acts_only_in_operation_enabled_and_cst():
    gw = gateway("cia402")
    try:
        gw.start()
        d = gw.world.drives[0]
        d.target = 250
        assert d.applied_motor_torque() == pytest.approx(0.25)
        d.state = State.SWITCHED_ON
        assert d.applied_motor_torque() == 0.0
        d.state, d.mode = State.OPERATION_ENABLED, 9
        assert d.applied_motor_torque() == 0.0
        d.mode, d.target, d.max_torque = cia402.MODE_CST, 5000, 4000
        assert d.applied_motor_torque() == pytest.approx(4.0)  # 0x6072 limits the target
    finally:
        gw.close()


def send(gw, msg):
    gw.bus.send(msg)


def test_odrive_axis_state_machine_rtr_and_error_latch():
    gw = gateway("odrive")
    try:
        gw.start()
        d = gw.world.drives[1]
        nid = d.axis.node_id
        assert d.state == odrive.AxisState.CLOSED_LOOP_CONTROL
        assert d.control_mode == odrive.ControlMode.TORQUE_CONTROL
        n0 = len(gw.recorder.frames)
        send(gw, odrive.request(nid, odrive.Cmd.GET_ENCODER_ESTIMATES))
        replies = [data for _, cid, data, rx in gw.recorder.frames[n0:] if rx and cid == (nid << 5 | 0x09)]
        assert len(replies) == 1 and len(replies[0]) == 8
        send(gw, odrive.set_input_torque(nid, 0.5))
        assert d.applied_joint_torque() == pytest.approx(0.5)
        send(gw, odrive.estop(nid))
        assert d.state == odrive.AxisState.IDLE and d.error and d.applied_joint_torque() == 0.0
        send(gw, odrive.set_axis_state(nid, odrive.AxisState.CLOSED_LOOP_CONTROL))
        assert d.state == odrive.AxisState.IDLE  # refused while an error is active
        send(gw, odrive.clear_errors(nid))
        send(gw, odrive.set_axis_state(nid, odrive.AxisState.CLOSED_LOOP_CONTROL))
        assert d.state == odrive.AxisState.CLOSED_LOOP_CONTROL and d.error == 0
        send(gw, odrive.set_input_torque(nid + 7, 1.0))  # another node's frame is not for this drive
        assert d.applied_joint_torque() == pytest.approx(0.5)
    finally:
        gw.close()


@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_drives_switch_their_torque_off_when_the_gateway_goes_silent(proto):
    # a hung or killed gateway sends neither SYNC nor commands: the drives' own guards remove the torque
    gw = gateway(proto)
    try:
        gw.start()
        gw.advance(50)
        if proto == "cia402":
            assert all(d.state is State.OPERATION_ENABLED for d in gw.world.drives)
            for d in gw.world.drives:
                d.target = 100  # the last command before the gateway hung: 0.1 N m
        assert all(d.applied_joint_torque() != 0.0 for d in gw.world.drives)
        k = gw.k_abs
        for j in range(30):  # 30 ms of simulated time with a silent master
            gw.world.advance_to((k + j) * gw.cfg.period)
        for d in gw.world.drives:
            assert d.applied_joint_torque() == 0.0
            if proto == "cia402":
                assert d.state is State.FAULT and d.error_code == 0x8130
            else:
                assert d.state == odrive.AxisState.IDLE and d.error & d.ERROR_WATCHDOG
    finally:
        gw.close()


def test_master_supervision_is_configured_and_fed_on_every_drive():
    """The gateway writes the drive's heartbeat consumer (0x1016: its own node id, the heartbeat timeout), the
    abort connection option (0x6007 = quick stop) and the SYNC period (0x1006), and sends its own heartbeat."""
    gw = gateway("cia402")
    try:
        gw.start()
        gw.advance(250)
        for node in gw.proto.nodes:
            assert node.sdo[cia402.CONSUMER_HEARTBEAT][1].raw == (cia402.MASTER_NODE_ID << 16) | 350
            assert node.sdo[cia402.ABORT_CONNECTION].raw == 3
            assert node.sdo[cia402.COMM_CYCLE_PERIOD].raw == 1000
        hb = [ts for ts, cid, data, rx in gw.recorder.frames if cid == 0x700 + cia402.MASTER_NODE_ID]
        assert all(not rx for ts, cid, data, rx in gw.recorder.frames if cid == 0x77F)
        gaps = [round(b - a, 6) for a, b in zip(hb, hb[1:])]
        assert len(hb) >= 3 and set(gaps) == {0.1}  # every heartbeat_period, on the cycle grid
        assert all(d.master_hb is not None for d in gw.world.drives)  # the drives consume it
    finally:
        gw.close()


def test_a_drive_whose_master_heartbeat_stops_quick_stops_with_emcy_8130():
    """With its SYNC watchdog out of the way (drive_watchdog 2 s), only the heartbeat consumer can notice a
    silent master: after the consumer time (0.35 s) the drive reacts by 0x6007 (quick stop) and sends EMCY."""
    cfg = config.load("cia402_sim").with_(controller={"backend": "python"}, plant={"backend": "python"},
                                          channel=f"simdrv-{next(_channel)}",
                                          safety=config.Safety(drive_watchdog=2.0))
    gw = loop.build(cfg, sim=True)
    try:
        gw.start()
        gw.advance(50)
        for d in gw.world.drives:
            d.target = 100
        assert all(d.applied_joint_torque() != 0.0 for d in gw.world.drives)
        k = gw.k_abs
        rows = []  # per tick and drive: (state, motor velocity, motor torque)
        for j in range(1000):  # the master goes silent for 1 s
            gw.world.advance_to((k + j) * cfg.period)
            rows.append([(d.state, d._motor_velocity(), d.applied_motor_torque()) for d in gw.world.drives])
        for i, d in enumerate(gw.world.drives):
            states = [r[i][0] for r in rows]
            j0 = states.index(State.QUICK_STOP_ACTIVE)
            assert 0.25 < j0 * cfg.period <= 0.35 + 0.1 + 2 * cfg.period  # consumer time after the last heartbeat
            j1 = states.index(State.SWITCH_ON_DISABLED)
            assert set(states[j0:j1]) == {State.QUICK_STOP_ACTIVE} and set(states[j1:]) == {State.SWITCH_ON_DISABLED}
            assert j1 - j0 > 5  # quick stop active lasts until standstill, not zero periods
            v0 = rows[j0][i][1]
            assert abs(v0) > 10 * d.QS_STANDSTILL  # it was moving
            braking = [r[i] for r in rows[j0:j1]]
            assert all(tau * v <= 1e-12 for _, v, tau in braking)  # the torque opposes the motion
            assert abs(rows[j1][i][1]) < d.QS_STANDSTILL  # the reaction (0x605A = 2) follows standstill
            assert all(r[i][2] == 0.0 for r in rows[j1:])  # then the power stage is off
            assert d.error_code == 0x8130 and d.error_reg == 0x11
    finally:
        gw.close()


def test_pdo_mapping_checks_abort_what_a_real_drive_refuses():
    """CiA 301: an entry must name an existing, mappable object (RPDO: writable, TPDO: readable) at its length,
    and the entries in use must fit in 8 bytes; else the SDO download is aborted and nothing is stored."""
    gw = gateway("cia402")
    try:
        gw.start()
        node = gw.proto.nodes[0]
        node.nmt.send_command(0x80)
        node.sdo[0x1A01][0].raw = 0
        cases = [(0x1A01, 0x605A0010), (0x1A01, 0x12340010), (0x1A01, 0x60640010), (0x1601, 0x60410010)]
        for index, entry in cases:  # not mappable, absent, wrong length, read-only object in an RPDO
            with pytest.raises(canopen.SdoAbortedError) as e:
                node.sdo[index][1].raw = entry
            assert e.value.code == 0x06040041
            assert node.sdo[index][1].raw != entry
        for s in (1, 2, 3):
            node.sdo[0x1A01][s].raw = 0x60640020  # 3 x 32 bits: each entry is fine ...
        node.sdo[0x1A01][0].raw = 2
        with pytest.raises(canopen.SdoAbortedError) as e:  # ... but 96 bits do not fit in a PDO
            node.sdo[0x1A01][0].raw = 3
        assert e.value.code == 0x06040042 and node.sdo[0x1A01][0].raw == 2
        with pytest.raises(canopen.SdoAbortedError):
            node.sdo[0x1A01][0].raw = 9
        assert gw.world.drives[0]._pdos()["tpdo"][1][2] == [(0x6064, 0, 4), (0x6064, 0, 4)]
    finally:
        gw.close()


def test_tpdo_transmission_types_sync_every_nth_on_change_and_event_timer():
    gw = gateway("cia402")
    try:
        gw.start()
        node, frames = gw.proto.nodes[0], gw.recorder.frames
        k = gw.k_abs

        def ticks(n, sync):
            """n ticks of the drives' clock, a SYNC on each if ``sync``; the TPDO2 (0x281) frames they sent."""
            nonlocal k
            n0 = len(frames)
            for _ in range(n):
                k += 1
                gw.world.advance_to(k * gw.cfg.period)
                if sync:
                    gw.proto.network.sync.transmit()
                for msg in gw.bus.pending():  # the gateway reads what arrived (the recorder logs it)
                    gw.proto.dispatch(msg)
            return [data for _, cid, data, rx in frames[n0:] if cid == 0x281]

        # the gateway's drives stay in Operation Enabled, torque 0: TPDO2 (velocity, error code) does not change
        # unless the plant moves; at rest here (the plant has not started)
        node.sdo[0x1801][2].raw = 3
        assert len(ticks(12, sync=True)) == 4  # every 3rd SYNC
        node.sdo[0x1801][2].raw = 0
        assert len(ticks(10, sync=True)) <= 1  # synchronous acyclic: only when changed (the first may differ)
        assert ticks(10, sync=True) == []
        gw.world.drives[0].error_code = 0x1234  # the data change: one frame at the next SYNC
        assert ticks(1, sync=False) == [] and len(ticks(3, sync=True)) == 1
        node.sdo[0x1801][2].raw = 255
        assert ticks(10, sync=True) == []  # event-driven: never on SYNC, and nothing changed
        gw.world.drives[0].error_code = 0x2345
        assert len(ticks(1, sync=False)) == 1  # a change: sent at once, no SYNC needed
        node.sdo[0x1801][5].raw = 5  # event timer 5 ms
        assert len(ticks(20, sync=False)) == 4
        node.sdo[0x1801][3].raw = 200  # inhibit time 20 ms wins over the 5 ms event timer
        assert len(ticks(40, sync=False)) == 2
    finally:
        gw.close()


def test_reset_communication_resets_only_the_communication_objects():
    gw = gateway("cia402")
    try:
        gw.start()
        node, drive, frames = gw.proto.nodes[0], gw.world.drives[0], gw.recorder.frames
        node.sdo[cia402.QUICK_STOP_OPTION].raw = 6
        n0 = len(frames)
        node.nmt.send_command(0x82)
        assert any(cid == 0x701 and data == b"\x00" for _, cid, data, _ in frames[n0:])  # boot-up
        assert node.sdo[0x1017].raw == 0 and node.sdo[0x1A01][0].raw == 0  # communication: power-on values
        assert node.sdo[cia402.MODES_OF_OPERATION].raw == cia402.MODE_CST  # application: kept
        assert node.sdo[cia402.QUICK_STOP_OPTION].raw == 6 and drive.qso == 6
        assert drive.state is State.OPERATION_ENABLED and drive.mode == cia402.MODE_CST
        node.nmt.send_command(0x81)  # reset node: the application too
        assert node.sdo[cia402.MODES_OF_OPERATION].raw == 0 and drive.state is State.SWITCH_ON_DISABLED
    finally:
        gw.close()


def test_rtr_answers_a_tpdo_by_its_transmission_type_and_sync_follows_0x1005():
    """CiA 301: a remote request for a TPDO whose COB-ID has bit 30 clear is answered (type 252 with the data
    sampled at the last SYNC, others with the present values), never with bit 30 set; SYNC is consumed on the
    COB-ID of 0x1005, which the master writes."""
    import can

    gw = gateway("cia402")
    try:
        gw.start()
        node, frames, drive = gw.proto.nodes[0], gw.recorder.frames, gw.world.drives[0]
        assert node.sdo[0x1005].raw == gw.cfg.sync_id

        def rtr(cob):
            n0 = len(frames)
            gw.bus.send(can.Message(arbitration_id=cob, is_remote_frame=True, dlc=6, is_extended_id=False))
            return [data for _, cid, data, rx in frames[n0:] if cid == cob and rx]

        assert len(rtr(0x281)) == 1  # type 1, RTR allowed (bit 30 clear, the EDS default)
        node.sdo[0x1801][1].raw = 0x281 | 0x40000000  # no RTR allowed
        assert rtr(0x281) == []
        node.sdo[0x1801][1].raw = 0x281
        node.sdo[0x1801][2].raw = 252  # synchronous, RTR only: sampled at SYNC, not sent on it
        drive.error_code = 0x1111
        assert rtr(0x281) == []  # nothing sampled yet
        n0 = len(frames)
        gw.proto.network.sync.transmit()
        assert not any(cid == 0x281 for _, cid, _, _ in frames[n0:])
        drive.error_code = 0x2222  # after the SYNC: the answer still carries the sampled value
        got = rtr(0x281)
        assert len(got) == 1 and got[0][4:6] == (0x1111).to_bytes(2, "little")
        node.sdo[0x1801][2].raw = 1
        node.sdo[0x1005].raw = 0x0FF  # SYNC moves: the old id no longer triggers TPDOs, the new one does
        n0 = len(frames)
        gw.bus.send(can.Message(arbitration_id=0x080, is_extended_id=False))
        assert not any(cid == 0x281 for _, cid, _, _ in frames[n0:])
        gw.bus.send(can.Message(arbitration_id=0x0FF, is_extended_id=False))
        assert any(cid == 0x281 for _, cid, _, _ in frames[n0:])
    finally:
        gw.close()
