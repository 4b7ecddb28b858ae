"""The master side of the drive protocols, behind one interface (``DriveProtocol``), chosen by name.

``cia402``: cyclic synchronous torque through ``canopen``: NMT, SDO configuration of the mode, heartbeat and
PDOs (RPDO1 = controlword + target torque, TPDO1 = statusword + position + torque actual, TPDO2 = velocity +
error code, all on SYNC), the 402 state machine stepped one transition per cycle up to Operation Enabled, SYNC
from the gateway every cycle, heartbeat and EMCY consumers, quick stop and fault reset.

``odrive``: the ODrive CAN Simple protocol: Clear_Errors, Set_Controller_Mode(torque, passthrough),
Set_Axis_State(closed loop); Set_Input_Torque every cycle; cyclic encoder estimates and heartbeats from the drive.

Frames of the start-up and the safe stop are handled by ``dispatch`` as they arrive (the gateway drains the bus,
never waits on one reply); those of the cyclic phase by the C cycle, with the same checks.
Malformed frames (wrong length on a known id) and unknown ids in a drive's id range are counted and ignored;
a drive that keeps sending them trips the feedback watchdog, so persistent garbage ends in a fault.
"""

from __future__ import annotations

import logging
import struct
import time
from abc import ABC, abstractmethod

import can
import canopen

from fivebar.controller.gateway import cia402, odrive
from fivebar.controller.gateway.bus import GatewayBus
from fivebar.controller.gateway.cia402 import State
from fivebar.controller.gateway.config import GatewayConfig
from fivebar.controller.gateway.faults import Fault, fault_text
from fivebar.controller.gateway.supervisor import Supervisor

log = logging.getLogger(__name__)


class StartupError(RuntimeError):
    """The drives did not reach torque mode; the message names the axis and its state."""


class DriveProtocol(ABC):
    """One protocol's master: configure the two drives and bring them to torque mode, reset them after a fault,
    stop them safely. The cyclic exchange (feedback, torques, quick stop while faulted) is the C cycle's
    (fmu_src/gateway/gw_bus.c, gw_supervise.c; ``ccycle`` hands it this master's state)."""

    name = ""

    def __init__(self, cfg: GatewayConfig, bus: GatewayBus, sup: Supervisor) -> None:
        self.cfg = cfg
        self.bus = bus
        self.sup = sup
        self.axes = cfg.axes
        self.now = lambda: 0.0  # set by the loop: the clock's time, for heartbeat supervision
        self.cyclic = False  # True once both drives are enabled: state checks apply from then on

    @abstractmethod
    def dispatch(self, msg: can.Message) -> None:
        """Handle one received frame."""

    @abstractmethod
    def configure(self) -> None:
        """One-off configuration before the enable sequence (may exchange frames: SDO)."""

    @abstractmethod
    def enable_step(self) -> bool:
        """Send one cycle of the enable sequence; True when both drives are in torque mode."""

    def startup_state(self) -> str:
        """What the drives last reported, for a start-up that timed out (default: nothing known)."""
        return ""

    def begin_cycle(self) -> None:
        """Start a cycle (CiA 402: SYNC). Default: nothing (the drive sends its feedback by itself)."""

    @abstractmethod
    def feedback_complete(self) -> bool:
        """Every axis's feedback of this cycle has arrived (start-up and safe stop with the drives elsewhere wait
        for it, up to a window)."""

    @abstractmethod
    def fault_reset(self) -> None:
        """Clear drive faults and restart the enable sequence (after ``Supervisor.reset``)."""

    @abstractmethod
    def safe_stop(self) -> None:
        """Best-effort stop on exit, first tick: zero torque / quick stop; never raises."""

    def stop_done(self) -> bool:
        """The drives finished their stop reaction (the loop then sends ``disable``). Default: at once."""
        return True

    def disable(self) -> None:
        """After the stop reaction (or its timeout): power stages off. Default: nothing more to send."""

    def _count_malformed(self, what: str, msg: can.Message) -> None:
        self.sup.counters.malformed_frames += 1
        log.debug("malformed %s: id 0x%03X, %d bytes", what, msg.arbitration_id, len(msg.data))


# --- CiA 402 -----------------------------------------------------------------------------------------------
_TPDO1 = struct.Struct("<HiH")  # statusword, position actual, torque actual (raw int16 via signed below)
_TPDO1S = struct.Struct("<Hih")
_TPDO2 = struct.Struct("<iH")  # velocity actual, error code
_RPDO1 = struct.Struct("<Hh")  # controlword, target torque


class Cia402Master(DriveProtocol):
    name = "cia402"

    # The transmission type of RPDO1: 255 (event-driven) applies the torque on reception, which reproduces the
    # project's Gauss-Seidel master (design section 7); 1 (synchronous) applies it at the next SYNC: one period
    # of delay, i.e. Jacobi.
    rpdo_trans_type = 255
    # 0x6007 when the gateway's heartbeat stops: 3 = quick stop (the drive ramps its torque down and disables)
    ABORT_CONNECTION_OPTION = 3

    def __init__(self, cfg: GatewayConfig, bus: GatewayBus, sup: Supervisor) -> None:
        super().__init__(cfg, bus, sup)
        self.network = canopen.Network(bus)
        self.network.sync.cob_id = cfg.sync_id
        self.nodes = []
        for i, ax in enumerate(self.axes):
            node = canopen.RemoteNode(ax.node_id, canopen.import_od(str(cfg.eds), ax.node_id))
            self.network.add_node(node)
            self.nodes.append(node)
            node.sdo.read_response = self._pumped_read_response(node.sdo)
            nid = ax.node_id
            self.network.subscribe(0x180 + nid, self._on_tpdo1(i))
            self.network.subscribe(0x280 + nid, self._on_tpdo2(i))
            self.network.subscribe(0x700 + nid, self._on_heartbeat(i))
            self.network.subscribe(0x80 + nid, self._on_emcy(i))
        self._known = {}
        for i, ax in enumerate(self.axes):
            for base in (0x80, 0x180, 0x280, 0x580, 0x700):
                self._known[base + ax.node_id] = i
        self._own_range = {base + ax.node_id for ax in self.axes for base in range(0x80, 0x780, 0x80)}
        self._length = {}
        for ax in self.axes:
            self._length.update({0x80 + ax.node_id: 8, 0x700 + ax.node_id: 1, 0x580 + ax.node_id: 8,
                                 0x180 + ax.node_id: _TPDO1.size, 0x280 + ax.node_id: _TPDO2.size})
        self.sw = [0, 0]
        self.cw = [0, 0]
        self.pos = [0, 0]
        self.vel = [0, 0]
        self.err = [0, 0]
        self.got1 = [False, False]
        self.got2 = [False, False]
        self.tq_actual = [0, 0]
        self._stopped_sent = False
        self._next_hb: float | None = None

    def _pumped_read_response(self, sdo):
        """canopen's SDO client waits on a queue that a notifier thread would fill; here the waiting thread
        reads the bus itself and dispatches every frame until the reply is there: one thread owns the bus."""
        inner = sdo.read_response

        def read_response():
            end = time.perf_counter() + sdo.RESPONSE_TIMEOUT
            while sdo.responses.empty():
                remaining = end - time.perf_counter()
                if remaining <= 0:
                    raise canopen.SdoCommunicationError("No SDO response received")
                msg = self.bus.recv(remaining)
                if msg is not None:
                    self.dispatch(msg)
            return inner()
        return read_response

    # -- receive ------------------------------------------------------------------------------------------
    def dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        cid = msg.arbitration_id
        if cid not in self._known and cid in self._own_range:
            self.sup.counters.unknown_frames += 1  # e.g. a TPDO3 we never configured: ignored
            return
        need = self._length.get(cid)
        if need is not None and len(msg.data) != need:
            # canopen's own EMCY/heartbeat consumers would raise on a short frame: never let them see it
            return self._count_malformed(f"0x{cid:03X}", msg)
        try:
            self.network.notify(cid, msg.data, msg.timestamp)
        except Exception as exc:  # a library callback failing on a strange frame must not end the loop
            log.debug("frame 0x%03X: %s", cid, exc)
            self.sup.counters.malformed_frames += 1

    def _on_tpdo1(self, i: int):
        def cb(can_id: int, data: bytearray, ts: float) -> None:
            if len(data) != _TPDO1.size:
                return self._count_malformed("TPDO1", can.Message(arbitration_id=can_id, data=data))
            self.sw[i], self.pos[i], self.tq_actual[i] = _TPDO1S.unpack(bytes(data))
            self.got1[i] = True
        return cb

    def _on_tpdo2(self, i: int):
        def cb(can_id: int, data: bytearray, ts: float) -> None:
            if len(data) != _TPDO2.size:
                return self._count_malformed("TPDO2", can.Message(arbitration_id=can_id, data=data))
            self.vel[i], self.err[i] = _TPDO2.unpack(bytes(data))
            self.got2[i] = True
        return cb

    def _on_heartbeat(self, i: int):
        def cb(can_id: int, data: bytearray, ts: float) -> None:
            if len(data) != 1:
                return self._count_malformed("heartbeat", can.Message(arbitration_id=can_id, data=data))
            state = data[0] & 0x7F
            if state == 0:  # boot-up: the drive restarted and lost its configuration
                if self.cyclic or self.sup.faulted:
                    self.sup.trip(Fault.DRIVE_REBOOT, i, fault_text(Fault.DRIVE_REBOOT, self.axes[i]))
                return
            self.sup.heartbeat(i, self.now())
            if self.cyclic and state != 5:
                self.sup.trip(Fault.DRIVE_STATE, i, fault_text(Fault.DRIVE_STATE, self.axes[i], state, 1))
        return cb

    def _on_emcy(self, i: int):
        def cb(can_id: int, data: bytearray, ts: float) -> None:
            if len(data) != 8:
                return self._count_malformed("EMCY", can.Message(arbitration_id=can_id, data=data))
            code, reg = struct.unpack_from("<HB", bytes(data))
            self.sup.counters.emcy_frames += 1
            if code != 0:  # 0x0000 = "error reset or no error"
                self.sup.trip(Fault.EMCY, i, fault_text(Fault.EMCY, self.axes[i], code, reg))
        return cb

    # -- configure and enable ----------------------------------------------------------------------------
    def configure(self) -> None:
        hb_ms = int(round(self.cfg.safety.heartbeat_period * 1000))
        consumer_ms = int(round(self.cfg.safety.heartbeat_timeout * 1000))
        for node, ax in zip(self.nodes, self.axes):
            node.nmt.send_command(0x80)  # enter PRE-OPERATIONAL
            node.sdo[cia402.MODES_OF_OPERATION].raw = cia402.MODE_CST
            node.sdo[cia402.TARGET_TORQUE].raw = 0
            rated = node.sdo[cia402.RATED_TORQUE].raw / 1000.0
            if abs(rated - ax.rated_torque) > 5e-4:
                raise StartupError(f"{ax.name}: drive {ax.node_id} reports rated torque 0x6076 = {rated:g} N m, "
                                   f"the configuration says {ax.rated_torque:g} N m")
            max_pm = cia402.torque_to_permille(ax.tau_max / ax.gear_ratio, ax.rated_torque)
            node.sdo[cia402.MAX_TORQUE].raw = min(0xFFFF, abs(max_pm))
            node.sdo[0x1017].raw = hb_ms
            node.sdo[0x1005].raw = self.cfg.sync_id  # the drive consumes SYNC on the gateway's COB-ID
            # master supervision: the drive consumes the gateway's heartbeat (0x1016) and, when it stops,
            # reacts by 0x6007 (the gateway's death must switch a real drive off); 0x1006 = the SYNC period
            node.sdo[cia402.COMM_CYCLE_PERIOD].raw = int(round(self.cfg.period * 1e6))
            node.sdo[cia402.CONSUMER_HEARTBEAT][1].raw = (cia402.MASTER_NODE_ID << 16) | consumer_ms
            node.sdo[cia402.ABORT_CONNECTION].raw = self.ABORT_CONNECTION_OPTION
            nid = ax.node_id
            self._map(node.rpdo[1], 0x200 + nid, self.rpdo_trans_type, [cia402.CONTROLWORD, cia402.TARGET_TORQUE])
            self._map(node.tpdo[1], 0x180 + nid, 1, [cia402.STATUSWORD, cia402.POSITION_ACTUAL,
                                                     cia402.TORQUE_ACTUAL])
            self._map(node.tpdo[2], 0x280 + nid, 1, [cia402.VELOCITY_ACTUAL, cia402.ERROR_CODE])
            for n in (3, 4):  # a real drive may ship more TPDOs enabled: silence them
                if 0x1800 + n - 1 in node.object_dictionary:
                    node.tpdo[n].read()
                    node.tpdo[n].enabled = False
                    node.tpdo[n].save()
            node.nmt.send_command(0x01)  # start: OPERATIONAL
            if (mode := node.sdo[cia402.MODES_DISPLAY].raw) != cia402.MODE_CST:
                raise StartupError(f"{ax.name}: drive {nid} shows mode 0x6061 = {mode}, not CST (10)")

    def _map(self, pdo, cob_id: int, trans_type: int, objects: list[int]) -> None:
        pdo.clear()
        for index in objects:
            pdo.add_variable(index)
        pdo.cob_id = cob_id
        pdo.trans_type = trans_type
        pdo.enabled = True
        pdo.save()
        # we decode the frames ourselves (length-checked, fast); canopen's own decoder is not needed
        self.network.unsubscribe(cob_id, pdo.on_message)

    def begin_cycle(self) -> None:
        self.got1 = [False, False]
        self.got2 = [False, False]
        self.network.sync.transmit()
        self._heartbeat()

    def _heartbeat(self) -> None:
        """The gateway's own heartbeat (NMT state operational), every safety.heartbeat_period, from the loop."""
        now = self.now()
        if self._next_hb is None or now >= self._next_hb:
            self.network.send_message(0x700 + cia402.MASTER_NODE_ID, b"\x05")
            self._next_hb = now + self.cfg.safety.heartbeat_period - 1e-9

    def enable_step(self) -> bool:
        """One transition per cycle, decided on this cycle's statusword. Without a fresh TPDO1 (a late drive) the
        last controlword is repeated, never a guess: a "shutdown" sent to a drive whose state was not seen could take
        it out of Operation Enabled after the gateway had counted it enabled. Enabled when both drives report
        Operation Enabled in this cycle and the last command to each was enable operation (none still in flight)."""
        enable = cia402.CONTROLWORD_OF[cia402.Command.ENABLE_OPERATION]
        states = [self._state(i) for i in range(2)]
        if (all(s is State.OPERATION_ENABLED for s in states) and all(self.got1)
                and all(cw == enable for cw in self.cw)):
            self.cyclic = True
            return True
        for i, s in enumerate(states):
            cw = cia402.command_towards_operation_enabled(s, self.cw[i]) if self.got1[i] else self.cw[i]
            self._send_rpdo(i, cw, 0)
        return False

    def _state(self, i: int) -> State | None:
        if not self.got1[i]:
            return State.NOT_READY_TO_SWITCH_ON
        try:
            return cia402.decode_statusword(self.sw[i])
        except ValueError:
            return None

    def _send_rpdo(self, i: int, cw: int, torque_pm: int) -> None:
        self.cw[i] = cw
        self.network.send_message(0x200 + self.axes[i].node_id, _RPDO1.pack(cw, torque_pm))

    def feedback_complete(self) -> bool:
        return all(self.got1) and all(self.got2)

    def fault_reset(self) -> None:
        self.cyclic = False
        for i in range(2):
            self._send_rpdo(i, 0x0000, 0)

    def safe_stop(self) -> None:
        """Quick stop (controlword 0x0002, zero torque) and nothing else yet: the drive's quick-stop reaction
        (0x605A, its ramp) must run; ``disable`` follows once ``stop_done`` or after a timeout."""
        self._send_all(cia402.CONTROLWORD_OF[cia402.Command.QUICK_STOP])

    def stop_done(self) -> bool:
        """Both drives left Operation Enabled / Quick Stop Active (the quick-stop reaction has finished)."""
        done = []
        for i in range(2):
            s = self._state(i) if self.got1[i] else None
            done.append(s is not None and s not in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE))
        return all(done)

    def disable(self) -> None:
        self._send_all(cia402.CONTROLWORD_OF[cia402.Command.DISABLE_VOLTAGE])

    def _send_all(self, cw: int) -> None:
        for i in range(2):
            try:
                self._send_rpdo(i, cw, 0)
            except Exception as exc:  # best effort: the bus may be gone
                log.warning("safe stop of %s: %s", self.axes[i].name, exc)


# --- ODrive ------------------------------------------------------------------------------------------------
class OdriveMaster(DriveProtocol):
    name = "odrive"

    def __init__(self, cfg: GatewayConfig, bus: GatewayBus, sup: Supervisor) -> None:
        super().__init__(cfg, bus, sup)
        self.index = {ax.node_id: i for i, ax in enumerate(self.axes)}
        self.pos = [0.0, 0.0]
        self.vel = [0.0, 0.0]
        self.got = [False, False]
        self.hb: list[odrive.Heartbeat | None] = [None, None]
        self._enable_sent = False
        self.rearms = 0
        self._drive_sends = {odrive.Cmd.HEARTBEAT, odrive.Cmd.GET_ENCODER_ESTIMATES, odrive.Cmd.GET_ERROR,
                             odrive.Cmd.GET_IQ, odrive.Cmd.GET_BUS_VOLTAGE_CURRENT, odrive.Cmd.GET_VERSION}

    def dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        node, cmd = odrive.split_id(msg.arbitration_id)
        i = self.index.get(node)
        if i is None:
            return  # another device's frame
        if cmd not in self._drive_sends:
            self.sup.counters.unknown_frames += 1
            return
        n = odrive.PAYLOAD_LEN.get(cmd, 8)
        if len(msg.data) != n:
            return self._count_malformed(odrive.Cmd(cmd).name, msg)
        if cmd == odrive.Cmd.GET_ENCODER_ESTIMATES:
            self.pos[i], self.vel[i] = odrive.decode_encoder_estimates(msg.data)
            self.got[i] = True
        elif cmd == odrive.Cmd.HEARTBEAT:
            hb = odrive.decode_heartbeat(msg.data)
            self.hb[i] = hb
            self.sup.heartbeat(i, self.now())
            ax = self.axes[i]
            if self.cyclic and hb.axis_error:
                self.sup.trip(Fault.DRIVE_FAULT, i, fault_text(Fault.DRIVE_FAULT, ax, hb.axis_error, protocol="odrive"))
            elif self.cyclic and hb.axis_state != odrive.AxisState.CLOSED_LOOP_CONTROL and not self.sup.faulted:
                self.sup.trip(Fault.DRIVE_STATE, i, fault_text(Fault.DRIVE_STATE, ax, hb.axis_state, protocol="odrive"))

    def configure(self) -> None:
        self._enable_sent = False
        self.rearms = 0  # start-up re-arms after a watchdog expiry (logged)

    def startup_state(self) -> str:
        return "; ".join(f"{ax.name}: " + (f"axis state {int(hb.axis_state)}, axis error 0x{hb.axis_error:08X}"
                                           if hb is not None else "no heartbeat since the last request")
                         for ax, hb in zip(self.axes, self.hb))

    def _arm(self, axes: list[int]) -> None:
        for i in axes:
            nid = self.axes[i].node_id
            for m in (odrive.clear_errors(nid),
                      odrive.set_controller_mode(nid, odrive.ControlMode.TORQUE_CONTROL,
                                                 odrive.InputMode.PASSTHROUGH),
                      odrive.set_input_torque(nid, 0.0),
                      odrive.set_axis_state(nid, odrive.AxisState.CLOSED_LOOP_CONTROL)):
                self.bus.send(m)
            self.hb[i] = None  # judge the axis by a heartbeat sent after this request

    def _watchdog_expired(self) -> list[int]:
        """Axes that disarmed during start-up on their watchdog alone: the gateway was held up longer than
        safety.drive_watchdog between two zero-torque commands (a host stall). Arming them again is what the
        start-up would do from scratch; any other axis error is not cleared here and fails the start-up."""
        return [i for i, hb in enumerate(self.hb)
                if hb is not None and hb.axis_error == odrive.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED]

    def enable_step(self) -> bool:
        if not self._enable_sent:
            self._arm([0, 1])
            self._enable_sent = True
            return False
        again = self._watchdog_expired()
        if again:
            self.rearms += 1
            log.warning("odrive start-up: %s disarmed on its watchdog (no command within safety.drive_watchdog "
                        "= %g s): armed again", ", ".join(self.axes[i].name for i in again),
                        self.cfg.safety.drive_watchdog)
            self._arm(again)
            return False
        ok = all(hb is not None and hb.axis_state == odrive.AxisState.CLOSED_LOOP_CONTROL and not hb.axis_error
                 for hb in self.hb) and all(self.got)
        for ax in self.axes:
            self.bus.send(odrive.set_input_torque(ax.node_id, 0.0))
        if ok:
            self.cyclic = True
        self.got = [False, False]
        return ok

    def feedback_complete(self) -> bool:
        return all(self.got)

    def fault_reset(self) -> None:
        self.cyclic = False
        self._enable_sent = False
        self.hb = [None, None]

    def safe_stop(self) -> None:
        for ax in self.axes:
            for m in (odrive.set_input_torque(ax.node_id, 0.0), odrive.set_axis_state(ax.node_id,
                                                                                      odrive.AxisState.IDLE)):
                try:
                    self.bus.send(m)
                except Exception as exc:
                    log.warning("safe stop of %s: %s", ax.name, exc)


PROTOCOLS: dict[str, type[DriveProtocol]] = {"cia402": Cia402Master, "odrive": OdriveMaster}


def make_protocol(cfg: GatewayConfig, bus: GatewayBus, sup: Supervisor) -> DriveProtocol:
    """The master of ``cfg.protocol``."""
    return PROTOCOLS[cfg.protocol](cfg, bus, sup)
