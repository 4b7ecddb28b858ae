"""A simulated CiA 402 drive on python-can's virtual bus, backed by the world's plant, answering as the standard
says where the gateway's safety depends on it.

``SimCia402Drive``: a ``canopen.LocalNode`` with the shipped EDS (``data/fivebar_cst_drive.eds``): SDO server,
NMT slave, heartbeat producer, EMCY producer, the 402 state machine run on every controlword write, PDOs
decoded and encoded from the mapping objects the master wrote (0x1400/0x1600/0x1800/0x1A00) after the CiA 301
mapping checks, TPDOs sent by this code (LocalNode does not) by their transmission type (0 on a SYNC when
changed, 1-240 every n-th SYNC, 254/255 on change and on the event timer, within the inhibit time),
synchronous RPDOs applied at the next SYNC, event RPDOs at once. The 402 side: boot-up at power-on, CST the
only mode (others aborted), a quick stop that brakes along 0x6085 until standstill, then the 0x605A reaction,
0x603F / 0x1001 / EMCY in agreement, cleared on fault reset with EMCY 0x0000.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import can
import canopen
from canopen.nmt import NmtSlave

from fivebar.controller.gateway import cia402
from fivebar.controller.gateway.cia402 import State
from fivebar.controller.gateway.config import Axis, GatewayConfig
from fivebar.controller.gateway.injection import DriveFaults


class _LockStepNmtSlave(NmtSlave):
    """LocalNode's NMT slave without its heartbeat thread: the drive sends heartbeats on simulated time."""

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms

    def stop_heartbeat(self) -> None:
        pass

    def update_heartbeat(self) -> None:
        pass


class SimCia402Drive:
    """A CiA 402 servo drive in cyclic synchronous torque, as a canopen.LocalNode on the virtual bus."""

    def __init__(self, axis: Axis, index: int, cfg: GatewayConfig, world: Any, faults: DriveFaults) -> None:
        # world: the sim_drives.SimWorld that owns this drive (not imported: it imports this module)
        self.axis, self.index, self.cfg, self.world, self.faults = axis, index, cfg, world, faults
        # the drive's SYNC watchdog (safety.drive_watchdog): no SYNC for this many periods in Operation Enabled:
        # fault reaction, torque off
        self.sync_watchdog_cycles = max(1, round(cfg.safety.drive_watchdog / cfg.period))
        self.watchdog_delay: float | None = None  # s the SYNC watchdog fired after it was due (None: never fired)
        self.bus = world.bus
        self.network = canopen.Network(self.bus)
        self.od = canopen.import_od(str(cfg.eds), axis.node_id)
        self.rated_mnm = int(round(axis.rated_torque * 1000))
        self._boot()  # power-on: boot-up message, then PRE-OPERATIONAL (CiA 301)

    # -- life cycle ---------------------------------------------------------------------------------------
    def _boot(self, send: bool = True) -> None:
        """Power-on / reset node: object dictionary back to the EDS defaults, 402 state Switch On Disabled."""
        if getattr(self, "node", None) is not None:
            self.node.remove_network()
            self.network.nodes.pop(self.axis.node_id, None)
            self.network.subscribers.clear()
        node = canopen.LocalNode(self.axis.node_id, self.od)
        node._write_callbacks.remove(node.nmt.on_write)
        node.nmt = _LockStepNmtSlave(self.axis.node_id, node)
        self.network.add_node(node)
        node.nmt.network = self.network
        self.network.subscribe(0, self._on_nmt)
        # SYNC is consumed on the COB-ID of 0x1005 (CiA 301; the master writes it), the EDS default until then
        self.sync_cob = self.od[0x1005].default & 0x7FF
        self.network.subscribe(self.sync_cob, self._on_sync)
        self.rtr_sample: dict[int, bytes] = {}  # transmission type 252: the data sampled at the last SYNC
        node.add_write_callback(self._on_write)
        node.add_read_callback(self._on_read)
        self.node = node
        node.data_store.setdefault(cia402.RATED_TORQUE, {})[0] = struct.pack("<I", self.rated_mnm)
        self.state = State.SWITCH_ON_DISABLED  # transitions 0 and 1 are automatic after power-on
        self.cw = 0
        self.mode = 0
        self.qso = self.od[cia402.QUICK_STOP_OPTION].default
        self.target = 0
        self.max_torque = self.od[cia402.MAX_TORQUE].default
        self.error_code = 0
        self.hb_ms = 0
        self.next_hb: float | None = None
        self.sync_rpdo: list[tuple[int, bytes]] = []
        self.last_sync: int | None = None
        self.sampled_at: float | None = None  # t_abs of the last SYNC's sample (the TPDOs' data)
        self.sync_count = 0  # SYNCs received in OPERATIONAL (transmission types 1-240: every n-th)
        self.tpdo_sent: dict[int, tuple[bytes, float]] = {}  # TPDO COB-ID -> (last payload, t_abs sent)
        self._pdo_cache: dict | None = None
        self.frozen: tuple[int, int] | None = None
        self.silent_hb = False
        self.consumer: tuple[int, int] | None = None  # 0x1016 sub 1: (producer id, time ms)
        self.master_hb: int | None = None  # tick of the master's last heartbeat
        self.abort_option = self.od[cia402.ABORT_CONNECTION].default
        self.error_reg = 0  # 0x1001, the register every EMCY of this drive carries
        self.qs_dec = self.od[cia402.QUICK_STOP_DECELERATION].default
        self.qs: tuple[float, float] | None = None  # the running quick stop: (start time, start motor velocity)
        self.quick_stop_started: float | None = None  # t_abs of the last quick stop's start
        self.quick_stop_finished: tuple[float, float] | None = None  # its end: (t_abs, motor velocity [rad/s])
        node.nmt._state = 127  # boot-up, then PRE-OPERATIONAL
        if send:
            self.network.send_message(0x700 + self.axis.node_id, b"\x00")

    # what reset communication keeps (CiA 301: only the communication objects 0x1000-0x1FFF return to their
    # power-on values; the application, its objects and the 402 state machine run on)
    _APPLICATION = ("state", "cw", "mode", "qso", "target", "max_torque", "error_code", "error_reg", "qs_dec",
                    "qs", "quick_stop_started", "quick_stop_finished", "abort_option", "frozen")

    def _on_nmt(self, can_id: int, data: bytearray, ts: float) -> None:
        if len(data) == 2 and data[1] in (0, self.axis.node_id):
            if data[0] == 0x81:  # reset node: everything back to power-on
                self._boot()
            elif data[0] == 0x82:  # reset communication
                app = {k: getattr(self, k) for k in self._APPLICATION}
                objects = {i: v for i, v in self.node.data_store.items() if i >= 0x2000}
                self._boot()
                self.node.data_store.update(objects)
                for k, v in app.items():
                    setattr(self, k, v)

    # -- object dictionary hooks --------------------------------------------------------------------------
    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        # raising SdoAbortedError here aborts the SDO download before the value is stored (LocalNode)
        if 0x1400 <= index < 0x1C00:
            self._pdo_cache = None
            if 0x1600 <= index < 0x1800 or 0x1A00 <= index < 0x1C00:
                self._check_mapping(index, subindex, bytes(data))
        if index == cia402.CONTROLWORD:
            cw = struct.unpack("<H", bytes(data))[0]
            before = self.state
            self.state, _ = cia402.transition(self.state, cw, self.cw, self.qso)
            self.cw = cw
            if before is State.FAULT and self.state is not State.FAULT:
                self._clear_errors()
            elif before is State.OPERATION_ENABLED and self.state is State.QUICK_STOP_ACTIVE:
                self._start_quick_stop()
        elif index == cia402.TARGET_TORQUE:
            self.target = struct.unpack("<h", bytes(data))[0]
        elif index == cia402.MAX_TORQUE:
            self.max_torque = struct.unpack("<H", bytes(data))[0]
        elif index == cia402.QUICK_STOP_OPTION:
            self.qso = struct.unpack("<h", bytes(data))[0]
        elif index == cia402.MODES_OF_OPERATION:
            mode = struct.unpack("<b", bytes(data))[0]
            if mode not in (0, cia402.MODE_CST):  # 0: no mode; cyclic synchronous torque is the only one
                raise canopen.SdoAbortedError(0x06090030)  # value range of parameter exceeded
            self.mode = mode
        elif index == cia402.QUICK_STOP_DECELERATION:
            dec = struct.unpack("<I", bytes(data))[0]
            if dec == 0:
                raise canopen.SdoAbortedError(0x06090032)  # value of parameter written too low
            self.qs_dec = dec
        elif index == cia402.CONSUMER_HEARTBEAT and subindex == 1:
            v = struct.unpack("<I", bytes(data))[0]
            self.consumer = ((v >> 16) & 0x7F, v & 0xFFFF)  # (producer node id, consumer time ms)
            self.master_hb = None  # monitoring starts at the first heartbeat received (CiA 301)
            self.network.subscribe(0x700 + self.consumer[0], self._on_master_heartbeat)
        elif index == 0x1005:  # COB-ID SYNC: consume SYNC on the new id from now on
            cob = struct.unpack("<I", bytes(data))[0] & 0x7FF
            self.network.unsubscribe(self.sync_cob, self._on_sync)
            self.sync_cob = cob
            self.network.subscribe(cob, self._on_sync)
        elif index == cia402.ABORT_CONNECTION:
            self.abort_option = struct.unpack("<h", bytes(data))[0]
        elif index == 0x1017:
            self.hb_ms = struct.unpack("<H", bytes(data))[0]
            self.next_hb = self.world.tick() if self.hb_ms else None

    def _on_master_heartbeat(self, can_id: int, data: bytearray, ts: float) -> None:
        self.master_hb = self.world.tick()

    def _on_read(self, index: int, subindex: int, od):
        if index == cia402.STATUSWORD:
            return cia402.encode_statusword(self.state, following=self.power_on())
        if index == cia402.MODES_DISPLAY:
            return self.mode
        if index == cia402.POSITION_ACTUAL:
            return self._encoder()[0]
        if index == cia402.VELOCITY_ACTUAL:
            return self._encoder()[1]
        if index == cia402.TORQUE_ACTUAL:
            return cia402.torque_to_permille(self.applied_motor_torque(), self.axis.rated_torque)
        if index == cia402.ERROR_CODE:
            return self.error_code
        if index == cia402.ERROR_REGISTER:
            return self.error_reg
        return None

    _FAST = {cia402.STATUSWORD: struct.Struct("<H"), cia402.POSITION_ACTUAL: struct.Struct("<i"),
             cia402.VELOCITY_ACTUAL: struct.Struct("<i"), cia402.TORQUE_ACTUAL: struct.Struct("<h"),
             cia402.ERROR_CODE: struct.Struct("<H")}

    def _object_bytes(self, index: int, sub: int, n: int) -> bytes:
        """A mapped object's bytes for a TPDO (the drive's live values packed directly; the rest via the OD)."""
        st = self._FAST.get(index)
        if st is not None and sub == 0 and st.size == n:
            if index == cia402.POSITION_ACTUAL:
                return st.pack(self._encoder()[0])
            if index == cia402.VELOCITY_ACTUAL:
                return st.pack(self._encoder()[1])
            return st.pack(self._on_read(index, sub, None))
        return self.node.get_data(index, sub)[:n]

    def _encoder(self) -> tuple[int, int]:
        """0x6064 counts and 0x606C velocity units from the plant, with the injected sensor faults."""
        ax, t = self.axis, self.world.plant_time
        q, dq = self.world.joint(self.index)
        counts = cia402.rad_to_counts(ax.motor_angle(q), ax.counts_per_rev)
        vel = ax.motor_velocity(dq) * ax.counts_per_rev / (2 * math.pi) / ax.velocity_unit
        vel = max(cia402.INT32_MIN, min(cia402.INT32_MAX, round(vel)))
        if self.faults.active("frozen", t):
            if self.frozen is None:
                self.frozen = (counts, vel)
            counts, vel = self.frozen
        if self.faults.active("nan", t):
            counts = cia402.INT32_MIN  # an integer encoder cannot say NaN; drives send a sentinel
        if self.faults.active("range", t):
            counts = cia402.rad_to_counts(ax.motor_angle(ax.q_max + 0.1), ax.counts_per_rev)
        return counts, vel

    def applied_motor_torque(self) -> float:
        """The torque the power stage produces: target torque in Operation Enabled and CST, the quick-stop
        braking torque in Quick Stop Active, else zero."""
        if self.state is State.QUICK_STOP_ACTIVE and self.qs is not None:
            return self._quick_stop_torque()
        if self.state is not State.OPERATION_ENABLED or self.mode != cia402.MODE_CST:
            return 0.0
        target = max(-self.max_torque, min(self.max_torque, self.target))
        return cia402.permille_to_torque(target, self.axis.rated_torque)

    def applied_joint_torque(self) -> float:
        return self.axis.joint_torque(self.applied_motor_torque())

    # -- quick stop and errors -----------------------------------------------------------------------------
    # The quick stop of a torque-mode drive: its velocity loop brakes the motor along a velocity ramp that falls
    # at 0x6085 (option codes 1, 2, 5, 6; 3 and 7 brake at the torque limit 0x6072 at once); Quick Stop Active
    # lasts until standstill, then 0x605A decides: 1-3 Switch On Disabled, 5-7 stay in Quick Stop Active
    # (holding zero velocity); the loop only brakes, it never drives the motor on; 0 disables the drive function at once (coasting).
    QS_GAIN = 0.5  # N m per rad/s of motor velocity error: the drive's velocity loop while it quick-stops
    QS_STANDSTILL = 0.05  # rad/s at the motor: standstill window

    def _motor_velocity(self) -> float:
        return self.axis.motor_velocity(self.world.joint(self.index)[1])

    def _start_quick_stop(self) -> None:
        if self.qso == 0:
            self.state, self.qs = State.SWITCH_ON_DISABLED, None
            return
        self.qs = (self.world.t_abs, self._motor_velocity())
        self.quick_stop_started = self.world.t_abs

    def _quick_stop_velocity(self) -> float:
        """The velocity the quick-stop ramp demands now [rad/s, motor]."""
        t0, v0 = self.qs
        if self.qso in (3, 7):
            return 0.0
        dec = self.qs_dec * self.axis.velocity_unit * 2 * math.pi / self.axis.counts_per_rev  # rad/s^2
        left = max(0.0, abs(v0) - dec * max(0.0, self.world.t_abs - t0))
        return math.copysign(left, v0)

    def _quick_stop_torque(self) -> float:
        limit = cia402.permille_to_torque(self.max_torque, self.axis.rated_torque)
        v = self._motor_velocity()
        tau = -self.QS_GAIN * (v - self._quick_stop_velocity())
        if tau * v > 0.0:
            return 0.0  # slower than the ramp already: a quick stop brakes, it never drives the motor on
        return max(-limit, min(limit, tau))

    def _quick_stop_progress(self) -> None:
        """At standstill the quick stop is over: the 0x605A reaction."""
        if self.state is not State.QUICK_STOP_ACTIVE or self.qs is None or self.qso >= 5:
            return
        v = self._motor_velocity()
        if self._quick_stop_velocity() == 0.0 and abs(v) < self.QS_STANDSTILL:
            self.state, self.qs = State.SWITCH_ON_DISABLED, None
            self.quick_stop_finished = (self.world.t_abs, v)

    def _emcy(self, code: int, register: int) -> None:
        """An error: 0x603F, 0x1001 and the EMCY frame (canopen's producer, COB-ID 0x80 + node) agree."""
        self.error_code = code
        self.error_reg = register
        self.node.emcy.send(code, register)

    def _clear_errors(self) -> None:
        """Fault reset: 0x603F and 0x1001 cleared, EMCY 0x0000 (error reset) so a consumer's active list clears."""
        self.error_code = 0
        self.error_reg = 0
        self.node.emcy.send(0x0000, 0x00)

    def power_on(self) -> bool:
        """The power stage follows the torque target (Operation Enabled in CST)."""
        return self.state is State.OPERATION_ENABLED and self.mode == cia402.MODE_CST

    # -- PDOs ---------------------------------------------------------------------------------------------
    def _u32(self, index: int, sub: int) -> int:
        return struct.unpack("<I", self.node.get_data(index, sub))[0]

    def _u8(self, index: int, sub: int) -> int:
        return self.node.get_data(index, sub)[0]

    def _pdos(self) -> dict:
        """{'rpdo': {cob: (trans_type, [(index, sub, bytes)])}, 'tpdo': [(cob, trans_type, [...], inhibit time [s],
        event timer [s])]} from the OD."""
        if self._pdo_cache is None:
            def mapping(base: int) -> list[tuple[int, int, int]]:
                out = []
                for s in range(1, self._u8(base, 0) + 1):
                    v = self._u32(base, s)
                    out.append((v >> 16, (v >> 8) & 0xFF, (v & 0xFF) // 8))
                return out
            rpdo, tpdo, rtr = {}, [], {}
            for n in range(2):
                cob = self._u32(0x1400 + n, 1)
                if not cob & 0x80000000:
                    rpdo[cob & 0x7FF] = (self._u8(0x1400 + n, 2), mapping(0x1600 + n))
                cob = self._u32(0x1800 + n, 1)
                if not cob & 0x80000000:
                    inhibit = struct.unpack("<H", self.node.get_data(0x1800 + n, 3))[0] * 100e-6  # 100 us
                    event = struct.unpack("<H", self.node.get_data(0x1800 + n, 5))[0] * 1e-3  # ms
                    tpdo.append((cob & 0x7FF, self._u8(0x1800 + n, 2), mapping(0x1A00 + n), inhibit, event))
                    if not cob & 0x40000000:  # bit 30 clear: a remote request (RTR) for this TPDO is answered
                        rtr[cob & 0x7FF] = (self._u8(0x1800 + n, 2), mapping(0x1A00 + n))
            self._pdo_cache = {"rpdo": rpdo, "tpdo": tpdo, "rtr": rtr, "event": any(p[1] >= 254 for p in tpdo)}
        return self._pdo_cache

    def _check_mapping(self, index: int, sub: int, data: bytes) -> None:
        """CiA 301 mapping checks, before a mapping entry or the number of entries is stored: an entry names an
        existing object that may be mapped (RPDO: writable, TPDO: readable) at its own length; the entries in
        use fit in 8 bytes."""
        v = struct.unpack("<I", data)[0] if len(data) == 4 else data[0]
        if sub == 0:
            if v > 8:
                raise canopen.SdoAbortedError(0x06090031)  # value of parameter written too high
            bits = sum(self._u32(index, s) & 0xFF for s in range(1, v + 1))
            if bits > 64:
                raise canopen.SdoAbortedError(0x06040042)  # the mapping would exceed the PDO length
            return
        if v == 0:
            return  # an unused entry
        var = self.od.get_variable(v >> 16, (v >> 8) & 0xFF)
        receive = index < 0x1800
        if (var is None or not var.pdo_mappable or len(var) != v & 0xFF
                or not (var.writable if receive else var.readable)):
            raise canopen.SdoAbortedError(0x06040041)  # object cannot be mapped to the PDO

    def _apply_rpdo(self, mapping, data: bytes) -> None:
        off = 0
        for index, sub, n in mapping:
            self.node.set_data(index, sub, data[off:off + n])
            off += n

    def _on_rtr(self, cob: int) -> None:
        """A remote request for one of this drive's TPDOs (CiA 301, operational only, COB-ID bit 30 clear):
        type 252 answers with the data sampled at the last SYNC, every other type with the present values."""
        r = self._pdos()["rtr"].get(cob)
        if r is None or self.node.nmt._state != 5:
            return
        tt, mapping = r
        if tt == 252:
            payload = self.rtr_sample.get(cob)
            if payload is None:
                return  # no SYNC since: nothing sampled yet
        else:
            payload = b"".join(self._object_bytes(i, s, n) for i, s, n in mapping)
        self.network.send_message(cob, payload)

    def handle(self, msg: can.Message) -> None:
        """One frame from the bus."""
        if msg.is_error_frame:
            return
        if msg.is_remote_frame:
            return self._on_rtr(msg.arbitration_id)
        if self.node.nmt._state == 4 and msg.arbitration_id == 0x600 + self.axis.node_id:
            return  # STOPPED: no SDO (CiA 301), only NMT and heartbeat
        if self.node.nmt._state == 5:
            r = self._pdos()["rpdo"].get(msg.arbitration_id)
            if r is not None:
                tt, mapping = r
                if len(msg.data) != sum(n for _, _, n in mapping):
                    return  # a real drive ignores an RPDO of the wrong length (and may send EMCY 0x8210)
                if tt <= 240:
                    self.sync_rpdo.append((msg.arbitration_id, bytes(msg.data)))
                else:
                    self._apply_rpdo(mapping, bytes(msg.data))
                return
        self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def _on_sync(self, can_id: int, data: bytearray, ts: float) -> None:
        self.last_sync = self.world.tick()
        self.sampled_at = self.world.t_abs  # what the TPDOs of this SYNC carry is the plant now
        if self.node.nmt._state != 5:
            return
        pdos = self._pdos()
        for cob, data_ in self.sync_rpdo:  # synchronous RPDOs take effect at the SYNC after reception
            self._apply_rpdo(pdos["rpdo"][cob][1], data_)
        self.sync_rpdo = []
        t = self.world.plant_time
        self.sync_count += 1
        if self.faults.drop(t):
            return
        nid = self.axis.node_id
        for cob, tt, mapping, _, _ in pdos["tpdo"]:
            # 0: synchronous acyclic (at a SYNC, when the data changed); 1-240: every tt-th SYNC; 252: sampled at
            # the SYNC, sent on RTR only; 253-255: not on SYNC (253 on RTR only)
            if tt == 252:
                self.rtr_sample[cob] = b"".join(self._object_bytes(i, s, n) for i, s, n in mapping)
                continue
            if tt > 240 or (tt and self.sync_count % tt):
                continue
            payload = b"".join(self._object_bytes(i, s, n) for i, s, n in mapping)
            if tt == 0 and self.tpdo_sent.get(cob, (None,))[0] == payload:
                continue
            self.tpdo_sent[cob] = (payload, self.world.t_abs)
            if cob == 0x180 + nid and self.faults.budget("malformed", t, 3):
                payload = payload[:5]
            self.network.send_message(cob, payload)
        if self.faults.budget("unknown_id", t, 3):
            self.network.send_message(0x380 + nid, b"\x01\x02\x03")  # a TPDO3 nobody configured

    def _event_tpdos(self) -> None:
        """Event-driven TPDOs (254/255): sent when their data change, at least every event timer (0x180n sub 5)
        if set, never sooner than the inhibit time (sub 3) after the last one."""
        now = self.world.t_abs
        for cob, tt, mapping, inhibit, event in self._pdos()["tpdo"]:
            if tt < 254:
                continue
            payload = b"".join(self._object_bytes(i, s, n) for i, s, n in mapping)
            last, t_last = self.tpdo_sent.get(cob, (None, -math.inf))
            due = payload != last or (event > 0 and now - t_last >= event - 1e-9)
            if due and now - t_last >= inhibit - 1e-9:
                self.tpdo_sent[cob] = (payload, now)
                self.network.send_message(cob, payload)

    # -- time ---------------------------------------------------------------------------------------------
    def on_time(self, t_abs: float) -> None:
        t = self.world.plant_time
        f = self.faults
        nid = self.axis.node_id
        if self.node.nmt._state == 5 and self._pdos()["event"]:
            self._event_tpdos()
        if self.state is State.FAULT_REACTION_ACTIVE:  # transition 14: the fault reaction has finished
            self.state = State.FAULT
        if f.once("drive_fault", t):
            self.state = State.FAULT_REACTION_ACTIVE
            self._emcy(0x2310, 0x03)  # continuous over-current: generic + current
        if f.once("emcy", t):
            self._emcy(0x4210, 0x09)  # excess temperature (device): generic + temperature
        if f.once("reboot", t):
            self._boot()
            return
        # the drive's own guard: SYNC lost while it produces torque (a hung or dead master) -> fault reaction
        if (self.state is State.OPERATION_ENABLED and self.last_sync is not None
                and self.world.tick() - self.last_sync > self.sync_watchdog_cycles):
            self.state = State.FAULT_REACTION_ACTIVE
            self._emcy(0x8130, 0x11)  # life guard / heartbeat error (communication lost): generic + communication
            # how much later than due it fired: out of process, the simulator's own stall (a drive's watchdog
            # is hardware; this process is not): the kill test accounts for it
            self.watchdog_delay = (self.world.tick() - self.last_sync - self.sync_watchdog_cycles - 1) * self.world.H
        # heartbeat consumer: the master's heartbeat stopped for longer than the consumer time -> EMCY 0x8130 and
        # the 0x6007 reaction (1 fault, 2 disable voltage, 3 quick stop)
        if (self.consumer is not None and self.consumer[1] and self.master_hb is not None
                and (self.world.tick() - self.master_hb) * self.world.H * 1000 > self.consumer[1]):
            self.master_hb = None  # one event per loss; monitoring resumes with the next heartbeat
            self._emcy(0x8130, 0x11)
            if self.state in (State.OPERATION_ENABLED, State.SWITCHED_ON, State.READY_TO_SWITCH_ON):
                if self.abort_option == 1:
                    self.state = State.FAULT_REACTION_ACTIVE
                elif self.abort_option == 2:
                    self.state = State.SWITCH_ON_DISABLED
                elif self.abort_option == 3:
                    if self.state is State.OPERATION_ENABLED:
                        self.state = State.QUICK_STOP_ACTIVE
                        self._start_quick_stop()
                    else:
                        self.state = State.SWITCH_ON_DISABLED
        self._quick_stop_progress()
        if f.active("heartbeat_loss", t):
            self.silent_hb = True
        if self.next_hb is not None and self.world.tick() >= self.next_hb:
            if not self.silent_hb:
                self.network.send_message(0x700 + nid, bytes([self.node.nmt._state]))
            self.next_hb = self.world.tick() + max(1, round(self.hb_ms / 1000.0 / self.world.H))  # tick grid
