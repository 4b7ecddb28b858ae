"""canopen's own CiA 402 client (``canopen.BaseNode402`` on a ``canopen.Network``) drives the simulated drives
with no help from the gateway: boot-up, PDO discovery over SDO, NMT, mode of operation, the state machine to
Operation Enabled, cyclic synchronous torque, a decelerating quick stop, an injected drive fault and its reset
(EMCY, 0x603F, 0x1001 cleared with EMCY 0x0000). The drives run in a thread on the wall clock, as the
out-of-process simulator does; the client talks to them over python-can's in-process virtual bus."""

import itertools
import threading
import time

import can
import canopen
import pytest

from fivebar.controller.gateway import backends, cia402, config
from fivebar.controller.gateway.cia402 import State
from fivebar.controller.gateway.injection import Injection
from fivebar.controller.gateway.sim_drives import SimWorld

_channel = itertools.count()
PERIOD = 0.01  # s: the client's SYNC and RPDO period


class DriveThread:
    """The simulated drives' loop (drive_sim.serve's, in a thread): frames as they land, ticks on time."""

    def __init__(self, world: SimWorld) -> None:
        self.world, self.stop = world, False
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            H, t0, k = self.world.H, time.perf_counter(), 0
            while not self.stop:
                now = time.perf_counter() - t0
                if now >= k * H:
                    self.world.on_time(now)
                    k = max(k + 1, int(now / H))
                    continue
                msg = self.world.bus.recv(k * H - now)
                if msg is not None:
                    self.world.advance_wall(time.perf_counter() - t0)
                    self.world.handle(msg)
        except BaseException as exc:  # reported by the test
            self.error = exc


def wait_for(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.002)
    return True


@pytest.fixture
def client():
    chan = f"canopen-client-{next(_channel)}"
    # the plant FMU (the Python plant is too slow to follow the wall clock on a loaded host); drives tick at 500 Hz
    cfg = config.load("cia402_sim").with_(channel=chan, period=0.002,
                                          safety=config.Safety(drive_watchdog=30.0))  # not under test here
    network = canopen.Network()
    network.connect(interface="virtual", channel=chan, receive_own_messages=False)
    nodes = [network.add_node(canopen.BaseNode402(ax.node_id, str(cfg.eds))) for ax in cfg.axes]
    world = SimWorld(cfg, backends.make_plant(cfg.plant), [],
                     bus=can.Bus(interface="virtual", channel=chan, preserve_timestamps=True), auto_start=True)
    drives = DriveThread(world)
    drives.thread.start()
    try:
        yield network, nodes, world
    finally:
        drives.stop = True
        drives.thread.join(5)
        network.sync.stop()
        for n in nodes:
            n.rpdo[1].stop()
        network.disconnect()
        world.close()
    assert drives.error is None, drives.error


def test_base_node_402_drives_the_simulated_drive_through_its_life(client):
    network, nodes, world = client
    # power-on: the boot-up message puts canopen's NMT master view in PRE-OPERATIONAL
    assert wait_for(lambda: all(n.nmt.state == "PRE-OPERATIONAL" for n in nodes), 2.0)
    for n in nodes:
        # canopen's timeouts are per node; the drives' thread shares two cores with the whole test run
        n.sdo.RESPONSE_TIMEOUT = 1.0
        n.TIMEOUT_CHECK_TPDO, n.TIMEOUT_SWITCH_OP_MODE = 1.0, 2.0
        n.TIMEOUT_SWITCH_STATE_SINGLE, n.TIMEOUT_SWITCH_STATE_FINAL = 2.0, 5.0
        n.setup_402_state_machine()  # reads every PDO configuration over SDO (asserts PRE-OPERATIONAL)
        assert 0x6041 in n.tpdo_values and 0x6040 in n.rpdo_pointers
        with pytest.raises(TypeError):  # 0x6502 advertises cyclic synchronous torque only
            n.op_mode = "PROFILED TORQUE"
        with pytest.raises(canopen.SdoAbortedError) as e:  # an unsupported mode written anyway
            n.sdo[cia402.MODES_OF_OPERATION].raw = 85
        assert e.value.code == 0x06090030
        n.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        assert n.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
        assert n.sdo[cia402.ERROR_REGISTER].raw == 0 and n.sdo[cia402.ERROR_CODE].raw == 0
    # STOPPED: the drive answers no SDO; PRE-OPERATIONAL again: it does
    nodes[1].nmt.state = "STOPPED"
    with pytest.raises(canopen.SdoCommunicationError):
        nodes[1].sdo[0x1017].raw
    nodes[1].nmt.state = "PRE-OPERATIONAL"
    assert nodes[1].sdo[0x1017].raw == 0
    for n in nodes:
        n.nmt.state = "OPERATIONAL"
        n.rpdo[1]["Target torque"].raw = 0
        n.rpdo[1].start(PERIOD)  # a synchronous RPDO: the client sends it every period
    network.sync.start(PERIOD)

    for n in nodes:
        n.state = "OPERATION ENABLED"
        assert n.state == "OPERATION ENABLED"
        assert n.check_statusword() & cia402.SW_FOLLOWING  # CST: the drive follows the target torque
    # cyclic synchronous torque: both drives follow the target, the plant (started when both power stages
    # came on) moves
    p0 = [n.tpdo[1]["Position actual value"].raw for n in nodes]
    for n, pm in zip(nodes, (300, -300)):
        n.rpdo[1]["Target torque"].raw = pm
    assert wait_for(lambda: all(d.target != 0 for d in world.drives), 1.0)
    assert [d.target for d in world.drives] == [300, -300]
    assert wait_for(lambda: all(n.tpdo[1]["Torque actual value"].raw == pm for n, pm in zip(nodes, (300, -300))))
    assert wait_for(lambda: all(abs(n.tpdo[1]["Position actual value"].raw - a) > 1000 for n, a in zip(nodes, p0)))
    # it moves: the quick stop has something to stop
    assert wait_for(lambda: abs(world.drives[0]._motor_velocity()) > 4 * world.drives[0].QS_STANDSTILL)

    # quick stop of both drives: Quick Stop Active while they brake, Switch On Disabled at standstill (0x605A = 2)
    for n in nodes:
        n.state = "QUICK STOP ACTIVE"  # canopen waits until the statusword says so
    for n, d in zip(nodes, world.drives):
        assert wait_for(lambda: n.state == "SWITCH ON DISABLED")
        t_end, v_end = d.quick_stop_finished
        assert abs(v_end) < d.QS_STANDSTILL  # the reaction followed standstill
        assert t_end - d.quick_stop_started >= world.H  # it lasted (canopen saw it in a TPDO, too)
        assert d.applied_motor_torque() == 0.0
    n = nodes[0]
    for m in nodes:
        m.rpdo[1]["Target torque"].raw = 0  # the robot rests from here on

    # one 0x0F from Ready to Switch On enables operation
    n.state = "READY TO SWITCH ON"
    n.controlword = 0x0F
    assert wait_for(lambda: n.state == "OPERATION ENABLED", 1.0)

    # an over-current injected now (the drives run on: an injection from plant time t on)
    world.drives[0].faults.inj.append(Injection("drive_fault", world.plant_time + 0.05, 0))
    # Fault, EMCY 0x2310 whose register equals 0x1001, 0x603F set
    assert wait_for(lambda: n.state == "FAULT", 3.0)
    assert [e.code for e in n.emcy.active] == [0x2310]
    assert n.sdo[cia402.ERROR_CODE].raw == 0x2310
    assert n.sdo[cia402.ERROR_REGISTER].raw == n.emcy.active[0].register == 0x03
    # fault reset by canopen's own procedure: errors cleared, EMCY 0x0000 empties the client's active list
    n.reset_from_fault()
    assert n.state == "OPERATION ENABLED"
    assert wait_for(lambda: not n.emcy.active, 1.0)
    assert n.emcy.log[-1].code == 0x0000
    assert n.sdo[cia402.ERROR_CODE].raw == 0 and n.sdo[cia402.ERROR_REGISTER].raw == 0
