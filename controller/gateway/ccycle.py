"""The real-time cyclic phase in C: ``libfivebar_gwcycle`` (fmu_src/gateway/gw_cycle.c) called through ctypes.

Python keeps what is not periodic: the configuration, the SDO/NMT start-up and the enable sequence (``Gateway.start``),
the safe stop, and the words of every fault. This module computes the frame descriptor table from the configuration
and the PDO mapping the master wrote (COB-IDs, byte offsets and types from the EDS objects, scales and signs of the
axes), hands the C cycle the bus's socket (``udp_loopback`` or a SocketCAN raw socket) and the controller FMU's
instance (its own fmi2 functions, no Python per step; the Python reference controller is called back), runs the
cycles, and turns the C records (one row per cycle, every frame, the faults) into the gateway's rings, recorder rows,
frame log and supervisor faults afterwards: the frame log (BLF compression) and the CSV are written outside the cycle.

Why C: the Python cycle measured 145-170 us of work per cycle (target <= 100 us): ~10 us of python-can / canopen
per frame (7 frames a cycle), 20-40 us for the controller FMU through fmpy, ~25 us of decoding and supervision.
"""

from __future__ import annotations

import ctypes
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import can
import logging
import numpy as np

from build_scripts import locations
from controller.c_abi import layout_mismatches, read_layout
from controller.gateway import cia402, odrive, sim_drives
from controller.gateway.supervisor import FaultEvent, Fault, fault_text, statusword_text

if TYPE_CHECKING:
    from controller.gateway.loop import Gateway

log = logging.getLogger(__name__)
LIB_NAME = "libfivebar_gwcycle.dylib" if sys.platform == "darwin" else "libfivebar_gwcycle.so"
TRANSPORTS = {"udp_loopback": 0, "socketcan": 1}
HOOK = 2  # gw_cycle.h GW_HOOK: frames through two callbacks (the simulated clock's drives in this process)
NEVER = 1e300
CALLBACK_ERROR = -1000
# field types of gw_cycle.h by canopen data type
_I8, _U8, _I16, _U16, _I32, _U32, _F32 = range(7)
_CANOPEN_TYPES = {0x2: _I8, 0x5: _U8, 0x3: _I16, 0x6: _U16, 0x4: _I32, 0x7: _U32, 0x8: _F32}
# the fault codes of gw_cycle.h (its GW_FAULT_TABLE, the one list of codes): FAULTS[code], None for 0; filled from
# gw_fault_name when the library is loaded, which checks that every supervisor.Fault has a code
FAULTS: list[Fault | None] = []
REC_COLS = ("k", "t", "q1", "q2", "dq1", "dq2", "fresh1", "fresh2", "tau_ctrl1", "tau_ctrl2", "tau_cmd1", "tau_cmd2",
            "payload1", "payload2", "state1", "state2", "status", "faulted", "fault", "late", "total", "ctrl",
            "wait", "held")
R = {name: i for i, name in enumerate(REC_COLS)}


class CycleError(RuntimeError):
    """The C cycle cannot run this configuration (transport, library); the message says why."""


class Field(ctypes.Structure):
    _fields_ = [("offset", ctypes.c_int), ("type", ctypes.c_int), ("mul", ctypes.c_double),
                ("div", ctypes.c_double), ("post", ctypes.c_double)]


class Axis(ctypes.Structure):
    _fields_ = [("fb_id", ctypes.c_uint * 2), ("fb_len", ctypes.c_int * 2), ("hb_id", ctypes.c_uint),
                ("emcy_id", ctypes.c_uint), ("cmd_id", ctypes.c_uint), ("state_cmd_id", ctypes.c_uint),
                ("hb_len", ctypes.c_int), ("emcy_len", ctypes.c_int), ("cmd_len", ctypes.c_int),
                ("own_lo", ctypes.c_uint), ("own_hi", ctypes.c_uint), ("own_step", ctypes.c_uint),
                ("extra_id", ctypes.c_uint * 4), ("extra_len", ctypes.c_int * 4),
                ("pos", Field), ("vel", Field), ("status", Field), ("err", Field), ("vel_frame", ctypes.c_int),
                ("sign", ctypes.c_double), ("gear", ctypes.c_double), ("offset", ctypes.c_double),
                ("q_min", ctypes.c_double), ("q_max", ctypes.c_double), ("tau_max", ctypes.c_double),
                ("tau_rate_max", ctypes.c_double), ("rated_torque", ctypes.c_double),
                ("count_rad", ctypes.c_double), ("torque_permille", ctypes.c_int),
                ("missed", ctypes.c_int), ("same", ctypes.c_int),
                ("last_raw", ctypes.c_double), ("last_q", ctypes.c_double), ("q", ctypes.c_double),
                ("dq", ctypes.c_double), ("tau", ctypes.c_double), ("last_heartbeat", ctypes.c_double),
                ("implied", ctypes.c_double), ("last_q_t", ctypes.c_double), ("has_last_raw", ctypes.c_int),
                ("has_last_q", ctypes.c_int),
                ("got", ctypes.c_int * 2), ("fresh_state", ctypes.c_int),
                ("raw_pos", ctypes.c_double), ("raw_vel", ctypes.c_double),
                ("sw", ctypes.c_long), ("errcode", ctypes.c_long), ("hb_state", ctypes.c_long),
                ("hb_error", ctypes.c_long)]


class Frame(ctypes.Structure):
    _fields_ = [("t", ctypes.c_double), ("id", ctypes.c_uint), ("dlc", ctypes.c_ubyte), ("rx", ctypes.c_ubyte),
                ("pad", ctypes.c_ubyte * 2), ("data", ctypes.c_ubyte * 8)]


class FaultRec(ctypes.Structure):
    _fields_ = [("cycle", ctypes.c_long), ("t", ctypes.c_double), ("fault", ctypes.c_int), ("axis", ctypes.c_int),
                ("a", ctypes.c_double), ("b", ctypes.c_double)]


class LogEntry(ctypes.Structure):
    _fields_ = [("status", ctypes.c_int), ("category", ctypes.c_char * 28), ("text", ctypes.c_char * 240)]


LOG_FORWARD = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)


class Log(ctypes.Structure):
    _fields_ = [("in_cycle", ctypes.c_int), ("forward", LOG_FORWARD), ("forward_env", ctypes.c_void_p),
                ("entries", ctypes.POINTER(LogEntry)), ("cap", ctypes.c_long), ("count", ctypes.c_long)]


SEND_HOOK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_uint, ctypes.POINTER(ctypes.c_ubyte), ctypes.c_int)
RECV_HOOK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_uint), ctypes.POINTER(ctypes.c_ubyte),
                             ctypes.POINTER(ctypes.c_int))
STEP_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.POINTER(ctypes.c_double),
                                 ctypes.POINTER(ctypes.c_double))
STATE_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int)
_L, _D, _I, _P = ctypes.c_long, ctypes.c_double, ctypes.c_int, ctypes.c_void_p


class Cycle(ctypes.Structure):
    _fields_ = [("transport", _I), ("fd", _I), ("n_peers", _I), ("peer_port", ctypes.c_ushort * 8),
                ("busy_poll", _I), ("send_hook", SEND_HOOK), ("recv_hook", RECV_HOOK), ("protocol", _I),
                ("sync_id", ctypes.c_uint), ("master_hb_id", ctypes.c_uint),
                ("hb_period", _D), ("next_hb", _D), ("axis", Axis * 2),
                ("t0", _D), ("period", _D), ("spin", _D), ("feedback_window", _D), ("slip", _D),
                ("k_abs", _L), ("k0", _L), ("n_cycles", _L), ("sim", _I), ("sim_now", _D), ("max_late", _D),
                ("max_consecutive_late", _I),
                ("feedback_timeout_cycles", _I), ("frozen_cycles", _I), ("heartbeat_timeout", _D),
                ("max_joint_speed", _D), ("component", _P), ("do_step", _P), ("set_real", _P), ("get_real", _P),
                ("get_integer", _P), ("vr_meas", ctypes.c_uint * 4), ("vr_tau", ctypes.c_uint * 2),
                ("vr_status", ctypes.c_uint), ("callback", STEP_CALLBACK), ("state_cb", STATE_CALLBACK),
                ("log", ctypes.POINTER(Log)), ("get_state", _P), ("set_state", _P),
                ("saved", _P), ("ctrl_t", _D), ("ctrl_t_last", _D), ("meas_last", _D * 4), ("t_origin", _D),
                ("redone", _L), ("stretched", _L), ("fb_held", _L), ("gap_max", _D), ("last_status", _I),
                ("last_tau_ctrl", _D * 2),
                ("t_send_fail", _D), ("t_bus_off", _D), ("t_ctrl_fail", _D), ("t_stall", _D), ("stall_s", _D),
                ("rec", ctypes.POINTER(ctypes.c_double)), ("rec_cap", _L), ("rec_count", _L),
                ("frames", ctypes.POINTER(Frame)), ("frame_cap", _L), ("frame_count", _L),
                ("faults", ctypes.POINTER(FaultRec)), ("fault_cap", _L), ("fault_count", _L),
                ("latched", _I), ("was_faulted", _I), ("late_run", _I), ("late_run_max", _I), ("stop_fd", _I),
                ("latched_cycle", _L), ("late_held", _L), ("late_count", _L), ("dropped_feedback", _L),
                ("malformed", _L), ("unknown", _L), ("emcy_frames", _L), ("waiting", _L), ("tx_errors", _L),
                ("cycles", _L), ("late_max", _D), ("last_cmd", _D * 2), ("drain_capped", _L),
                ("error", ctypes.c_char * 192)]

# the ctypes mirror of each structure of gw_cycle.h, compared with the library's gw_layout field by field
MIRRORS = {"GwField": Field, "GwAxis": Axis, "GwFrame": Frame, "GwFaultEvent": FaultRec, "GwLogEntry": LogEntry,
           "GwLog": Log, "GwCycle": Cycle}


def library_path() -> Path:
    return locations.artifacts_dir() / "lib" / LIB_NAME


_LIB = None


def library() -> ctypes.CDLL:
    global _LIB
    if _LIB is None:
        path = library_path()
        if not path.is_file():
            raise CycleError(f"the gateway's C cycle {path} is not built (run `fivebar build`; POSIX only)")
        lib = ctypes.CDLL(str(path))
        lib.gw_run.argtypes = [ctypes.POINTER(Cycle)]
        lib.gw_run.restype = ctypes.c_int
        lib.gw_validate.argtypes = [ctypes.POINTER(Cycle)]
        lib.gw_validate.restype = ctypes.c_int
        lib.gw_late_policy.argtypes = [ctypes.POINTER(Cycle), ctypes.c_double, ctypes.POINTER(ctypes.c_int)]
        lib.gw_late_policy.restype = ctypes.c_int
        lib.gw_probe.argtypes = [ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.POINTER(ctypes.c_double),
                                 ctypes.c_long]
        lib.gw_probe.restype = ctypes.c_long
        lib.gw_fault_name.argtypes = [ctypes.c_int]
        lib.gw_fault_name.restype = ctypes.c_char_p
        cp, lp = ctypes.POINTER(ctypes.c_char_p), ctypes.POINTER(ctypes.c_long)
        lib.gw_layout.argtypes = [ctypes.c_int, cp, cp, lp, lp]
        lib.gw_layout.restype = ctypes.c_int
        bad = layout_mismatches(read_layout(lib.gw_layout), MIRRORS)
        if bad:
            raise CycleError(f"{path} does not match controller/gateway/ccycle.py ({'; '.join(bad[:4])}): rebuild "
                             "(`fivebar build`) or update the mirror")
        FAULTS[:] = [None] + fault_table(lib.gw_fault_name)
        _LIB = lib
    return _LIB


def fault_table(name_of) -> list[Fault]:
    """The faults by code 1, 2, ... of a library's fault table (name_of(code): its name, None beyond); every
    supervisor.Fault must have a code, and every code must be a Fault."""
    names = []
    while (n := name_of(len(names) + 1)) is not None:
        names.append(n.decode())
    unknown = [n for n in names if n not in {f.value for f in Fault}]
    missing = [f.value for f in Fault if f.value not in names]
    if unknown or missing:
        raise CycleError(f"the C cycle's fault table (gw_cycle.h GW_FAULT_TABLE) and supervisor.Fault differ: "
                         f"{', '.join(unknown) or 'none'} only in C, {', '.join(missing) or 'none'} only in Python")
    return [Fault(n) for n in names]


def _fn(cfunc) -> int:
    return ctypes.cast(cfunc, ctypes.c_void_p).value


# --- the descriptor table -----------------------------------------------------------------------------------
def _pdo_fields(pdo) -> dict[int, tuple[int, int]]:
    """{object index: (byte offset, field type)} of a PDO mapping (canopen's map after the master's save())."""
    out = {}
    for var in pdo.map:
        if var.offset % 8 or var.length % 8:
            raise CycleError(f"PDO 0x{pdo.cob_id:03X}: object 0x{var.index:04X} is not byte-aligned")
        out[var.index] = (var.offset // 8, _CANOPEN_TYPES[var.od.data_type])
    return out


def describe_axes(gw: "Gateway", c: Cycle) -> None:
    """Fill both axes' descriptors from the configuration and (CiA 402) the PDO mapping the master wrote."""
    cfg, proto = gw.cfg, gw.proto
    two_pi = 2.0 * math.pi
    for i, ax in enumerate(cfg.axes):
        a = c.axis[i]
        nid = ax.node_id
        a.sign, a.gear, a.offset = float(ax.sign), ax.gear_ratio, ax.offset
        a.q_min, a.q_max, a.tau_max, a.tau_rate_max = ax.q_min, ax.q_max, ax.tau_max, ax.tau_rate_max
        a.rated_torque = ax.rated_torque
        a.count_rad = two_pi / (ax.counts_per_rev * ax.gear_ratio)
        if cfg.protocol == "cia402":
            node = proto.nodes[i]
            t1, t2 = _pdo_fields(node.tpdo[1]), _pdo_fields(node.tpdo[2])
            a.fb_id[0], a.fb_id[1] = 0x180 + nid, 0x280 + nid
            a.fb_len[0], a.fb_len[1] = node.tpdo[1].length // 8, node.tpdo[2].length // 8
            a.pos = Field(*t1[cia402.POSITION_ACTUAL], two_pi, float(ax.counts_per_rev), 1.0)
            a.status = Field(*t1[cia402.STATUSWORD], 1.0, 1.0, 1.0)
            a.vel = Field(*t2[cia402.VELOCITY_ACTUAL], two_pi, float(ax.counts_per_rev), ax.velocity_unit)
            a.err = Field(*t2[cia402.ERROR_CODE], 1.0, 1.0, 1.0)
            a.vel_frame = 1
            a.hb_id, a.hb_len = 0x700 + nid, 1
            a.emcy_id, a.emcy_len = 0x80 + nid, 8
            a.cmd_id, a.cmd_len, a.torque_permille = 0x200 + nid, 4, 1
            a.own_lo, a.own_hi, a.own_step = 0x80 + nid, 0x700 + nid, 0x80
            a.extra_id[0], a.extra_len[0] = 0x580 + nid, 8  # SDO replies: known, not used in the cycle
        else:
            a.fb_id[0], a.fb_len[0] = odrive.arbitration_id(nid, odrive.Cmd.GET_ENCODER_ESTIMATES), 8
            a.fb_len[1] = 0
            a.pos = Field(0, _F32, two_pi, 1.0, 1.0)
            a.vel = Field(4, _F32, two_pi, 1.0, 1.0)
            a.vel_frame = 0
            a.hb_id, a.hb_len = odrive.arbitration_id(nid, odrive.Cmd.HEARTBEAT), 8
            a.emcy_len = 0
            a.cmd_id, a.cmd_len, a.torque_permille = odrive.arbitration_id(nid, odrive.Cmd.SET_INPUT_TORQUE), 4, 0
            a.state_cmd_id = odrive.arbitration_id(nid, odrive.Cmd.SET_AXIS_STATE)
            a.own_lo, a.own_hi, a.own_step = nid << 5, (nid << 5) | 0x1F, 1
            for j, cmd in enumerate((odrive.Cmd.GET_ERROR, odrive.Cmd.GET_IQ, odrive.Cmd.GET_BUS_VOLTAGE_CURRENT,
                                     odrive.Cmd.GET_VERSION)):
                a.extra_id[j], a.extra_len[j] = odrive.arbitration_id(nid, cmd), odrive.PAYLOAD_LEN.get(cmd, 8)
            hb = proto.hb[i]
            a.hb_state, a.hb_error = (hb.axis_state, hb.axis_error) if hb else (-1, 0)
        a.got[0] = a.got[1] = 0
        w = gw.sup.watch[i]
        if w.last_q is None:  # nothing checked yet: the value held while feedback is missing is the enable's last
            w.q, w.dq = _startup_feedback(gw, i)
        a.missed, a.same, a.implied = w.missed, w.same, w.implied
        a.has_last_raw, a.last_raw = int(w.last_raw is not None), float(w.last_raw or 0.0)
        a.has_last_q, a.last_q, a.last_q_t = int(w.last_q is not None), float(w.last_q or 0.0), w.last_q_t
        a.q, a.dq, a.tau = w.q, w.dq, w.tau
        a.last_heartbeat = w.last_heartbeat if w.last_heartbeat is not None else gw.clock.now()


def _startup_feedback(gw: "Gateway", i: int) -> tuple[float, float]:
    """The joint (q, dq) of axis i in the drive's last feedback of the enable sequence."""
    ax, p = gw.cfg.axes[i], gw.proto
    if gw.cfg.protocol == "cia402":
        return (ax.joint_angle(cia402.counts_to_rad(p.pos[i], ax.counts_per_rev)),
                ax.joint_velocity(cia402.counts_to_rad(p.vel[i], ax.counts_per_rev) * ax.velocity_unit))
    return ax.joint_angle(p.pos[i] * 2 * math.pi), ax.joint_velocity(p.vel[i] * 2 * math.pi)


class _SimBus:
    """The simulated clock's bus (transport GW_HOOK): the C cycle's frames to the drives simulated in this process
    (``SimWorld``, which answers at once) and theirs back, the world advanced to the simulated time first. A drive
    simulator stall (``sim_stall@T:S``) is the world held up: from T (plant time) for S it handles nothing and its
    plant waits; then it catches up, handling what queued meanwhile late, as the process held up by its host."""

    def __init__(self, gw: "Gateway", c: Cycle) -> None:
        self.gw, self.c = gw, c
        self.queued: list[can.Message] = []
        self.tick: int | None = None  # the drives' last clock tick
        self.stall = next(((i.t, i.arg if i.arg is not None else sim_drives.STALL_DEFAULT)
                           for i in gw.injections if i.kind == "sim_stall"), None)
        self.send = SEND_HOOK(self._send)
        self.recv = RECV_HOOK(self._recv)

    def _held_up(self) -> bool:
        w = self.gw.world
        if self.stall is None or w.k_start is None:
            return False
        t0 = w.k_start * w.H + self.stall[0]
        if self.c.sim_now < t0 - 1e-12:
            return False
        if self.c.sim_now < t0 + self.stall[1] - 1e-12:
            return True
        self.stall = None  # over: what queued is handled now
        return False

    def _advance(self) -> bool:
        if self._held_up():
            return False
        w = self.gw.world
        # the drives' clock ticks once a period (lock-step's SimWorld: a tick moves the plant one period and lets
        # each drive send what is due then): every tick passed since the last call, one by one
        now = math.floor(self.c.sim_now / w.H + 1e-9)
        if self.tick is None:  # where the start-up's clock left the world (RealTimeClock.advance)
            t_abs = getattr(w, "t_abs", None)
            self.tick = round(t_abs / w.H) if t_abs is not None else now - 1
        while self.tick < now:
            self.tick += 1
            w.advance_to(self.tick * w.H)
        for msg in self.queued:
            self.gw.bus.inner.send(msg)
        self.queued.clear()
        w.pump()
        return True

    def _send(self, cob, data, n):
        try:
            msg = can.Message(arbitration_id=cob, data=bytes(data[:n]), is_extended_id=False, check=False)
            if self._advance():
                self.gw.bus.inner.send(msg)
                self.gw.world.pump()
            else:
                self.queued.append(msg)
            return 0
        except Exception as exc:  # noqa: BLE001 - a refused send, in words in the log
            log.warning("simulated bus: send 0x%X: %s", cob, exc)
            return 1

    def _recv(self, cob, data, n):
        self._advance()
        msg = self.gw.bus.inner.recv(0.0)
        if msg is None:
            return 0
        cob[0] = msg.arbitration_id
        n[0] = min(8, len(msg.data))
        for j in range(n[0]):
            data[j] = msg.data[j]
        return 1


def _transport(gw: "Gateway", c: Cycle) -> None:
    cfg = gw.cfg
    if cfg.clock == "simulated":
        hooks = _SimBus(gw, c)
        gw.c_cycle.keep.append(hooks)
        c.transport, c.fd, c.n_peers = HOOK, -1, 0
        c.send_hook, c.recv_hook = hooks.send, hooks.recv
        return
    if cfg.interface not in TRANSPORTS:
        raise CycleError(f"the real-time cycle speaks {' and '.join(TRANSPORTS)}, not bus.interface = "
                         f"{cfg.interface!r}")
    inner = gw.bus.inner
    c.transport = TRANSPORTS[cfg.interface]
    if cfg.interface == "udp_loopback":
        inner._refresh()
        peers = [port for _, port in inner._peers]
        if len(peers) > len(c.peer_port):
            raise CycleError(f"udp_loopback {inner.dir}: {len(peers)} other endpoints, the real-time cycle sends "
                             f"to at most {len(c.peer_port)}")
        c.fd, c.n_peers = inner.sock.fileno(), len(peers)
        for j, port in enumerate(peers):
            c.peer_port[j] = port
    else:
        c.fd = inner.socket.fileno()


def stateless_refused(ctrl) -> str | None:
    """Why the real-time cycle cannot run this controller, or None: the step before held cycles is redone over the
    time its torque was really held, from the controller's state saved before it (gw_cycle.c controller_step), so
    that the step after them begins at its own time with the measurement taken then; a controller that cannot
    save its state would be stepped from the gap's start with a measurement from its end."""
    from controller.gateway import backends
    from controller.gateway.loop import _FailingController

    inner = ctrl.inner if isinstance(ctrl, _FailingController) else ctrl
    if getattr(inner, "can_save_state", False):
        return None
    if isinstance(inner, backends.FmuController):
        return (f"controller FMU {inner.f.md.modelName} does not declare canGetAndSetFMUstate: the real-time "
                "cycle redoes the step before held cycles from the saved FMU state; run it on the lock-step clock")
    return (f"the {type(inner).__name__} cannot save its state: the real-time cycle redoes the step before held "
            "cycles from the saved state (controller.backend = fmu can; python only on the lock-step clock)")


def _controller(gw: "Gateway", c: Cycle, keep: list) -> None:
    """The controller FMU's own functions and instance, or a callback into the Python controller."""
    from controller.gateway import backends
    from controller.gateway.loop import _FailingController

    ctrl = gw.controller
    c.t_ctrl_fail = NEVER
    if isinstance(ctrl, _FailingController):
        c.t_ctrl_fail = ctrl.t_fail
        ctrl = ctrl.inner
    if isinstance(ctrl, backends.FmuController):
        fmu = ctrl.f.fmu
        c.component = fmu.component
        c.do_step, c.set_real = _fn(fmu.dll.fmi2DoStep), _fn(fmu.dll.fmi2SetReal)
        c.get_real, c.get_integer = _fn(fmu.dll.fmi2GetReal), _fn(fmu.dll.fmi2GetInteger)
        for j, vr in enumerate(ctrl._in):
            c.vr_meas[j] = vr
        c.vr_tau[0], c.vr_tau[1] = ctrl.f.vr("tau1"), ctrl.f.vr("tau2")
        c.vr_status = ctrl.f.vr("status")
        # the step after held cycles is redone over the real gap (gw_cycle.h; stateless controllers: refused)
        c.get_state, c.set_state = _fn(fmu.dll.fmi2GetFMUstate), _fn(fmu.dll.fmi2SetFMUstate)
        state = fmu.getFMUstate()  # allocated here, reused by every step of the cycle, freed after it
        c.saved = state.value
        gw.c_cycle.release = lambda: fmu.freeFMUstate(state)
        return
    errors = keep[0]

    def save_restore(op):
        try:
            ctrl.restore_state() if op else ctrl.save_state()
            return 0
        except Exception as exc:  # noqa: BLE001 - worded as the step's errors are
            errors.append(f"{type(exc).__name__}: {exc}")
            return 1
    scb = STATE_CALLBACK(save_restore)
    keep.append(scb)
    c.state_cb = scb

    def step(t, h, meas, tau):
        try:
            ctrl.set_measurements(meas[0], meas[1], meas[2], meas[3])
            st = ctrl.do_step(t, h)
            tau[0], tau[1] = ctrl.torques()
            return int(st)
        except Exception as exc:  # noqa: BLE001 - an error of the controller is a fault, worded below
            errors.append(f"{type(exc).__name__}: {exc}")
            return CALLBACK_ERROR
    cb = STEP_CALLBACK(step)
    keep.append(cb)
    c.callback = cb


def read_ring(buf: np.ndarray, done: int, count, running: bool = True) -> tuple[np.ndarray, int, int]:
    """The entries of a C ring (one producer: it writes entry j into slot j % cap, then publishes count = j + 1 with
    a release store) that are new since ``done``: (a copy of them, the new ``done``, how many were lost). Lost: the
    entries overwritten before they were read, and those the producer may have been overwriting while they were
    copied (entry j's slot is reused by entry j + cap, written before count passes j + cap: j <= count - cap is
    suspect once the copy is made; ``running`` False: the producer has returned, nothing is suspect). ``count()``
    reads the published count."""
    cap = len(buf)
    n = int(count())
    first = max(done, n - cap)
    copy = buf[np.arange(first, n) % cap].copy() if n > first else buf[:0].copy()
    # read again after the copy: what was (or may be being) reused meanwhile is dropped
    safe = max(first, int(count()) - cap + 1) if running else first
    safe = min(safe, n)
    return copy[safe - first:], n, safe - done


LOG_CAPACITY = 256  # the FMU's messages held in the cycle (a message per fault, not per cycle)


class RingLog:
    """The controller FMU's logger in C (gw_fmu_log, gw_cycle.h GwLog): while the cycle runs its messages go into a
    fixed-size ring that the drainer thread copies into the FMU's FmuLog (no Python in the real-time thread); outside
    the cycle each one is forwarded at once."""

    def __init__(self, sink) -> None:
        self.sink = sink  # () -> the FmuLog of the controller's current instance
        self.entries = (LogEntry * LOG_CAPACITY)()
        self.array = np.ctypeslib.as_array(self.entries)
        self.s = Log()
        self.s.entries, self.s.cap = ctypes.cast(self.entries, ctypes.POINTER(LogEntry)), LOG_CAPACITY
        self.forward = LOG_FORWARD(self._forward)
        self.s.forward = self.forward
        self.done = 0
        self.lost = 0

    def _forward(self, _env, status, category, message) -> None:
        try:
            self.sink().record(int(status), (category or b"").decode(errors="replace"),
                               (message or b"").decode(errors="replace"))
        except Exception:  # noqa: BLE001 - never raise into the FMU
            pass

    def drain(self, running: bool = True) -> None:
        new, self.done, lost = read_ring(self.array, self.done, lambda: self.s.count, running)
        self.lost += lost
        log_ = self.sink()
        for e in new:
            log_.record(int(e["status"]), _c_text(e["category"]), _c_text(e["text"]))


def _c_text(field) -> str:
    """A C string of a copied ring entry (a fixed-size char array): up to its terminating NUL."""
    return bytes(field).split(b"\0", 1)[0].decode(errors="replace")


def use_ring_logger(ctrl) -> "RingLog | None":
    """The controller FMU's messages through the C logger (the FMU instantiated again with it), or None for a
    controller that is not an FMU (the Python reference logs nothing through FMI)."""
    from controller.gateway import backends

    f = getattr(ctrl, "f", None)
    if not isinstance(ctrl, backends.FmuController) or f is None:
        return None
    ring = RingLog(lambda: f.log)
    f.c_logger = (ctypes.cast(library().gw_fmu_log, ctypes.c_void_p).value, ctypes.addressof(ring.s))
    f.instantiate(0.0)
    return ring


FRAME_CAPACITY = 1 << 18  # frames held (~30 s of a CiA 402 session); beyond, the oldest are dropped and counted


class Prepared:
    """The C cycle's structure and its fixed-size records, allocated once before the enable sequence ends (a
    hand-over that allocates would leave the drives without SYNC past their watchdog)."""

    def __init__(self, gw: "Gateway", capacity: int, frame_capacity: int | None = None) -> None:
        from controller.gateway.backends import BackendRefused

        library()
        if (why := stateless_refused(gw.controller)) is not None:
            raise BackendRefused(why)
        frame_capacity = frame_capacity or FRAME_CAPACITY
        self.c = Cycle()
        self.rec = np.zeros((capacity, len(REC_COLS)))
        self.frames = (Frame * frame_capacity)()
        self.faults = (FaultRec * 256)()
        self.keep: list = []
        self.release = None  # frees the FMU state the cycle saves into (allocated by fill)
        self.errors: list[str] = []
        self.absorbed = True
        self.rows_done = self.frames_done = 0
        self.last_row: tuple[int, float] | None = None
        self.frame_array = np.ctypeslib.as_array(self.frames)
        c = self.c
        from controller.gateway.loop import _FailingController

        ctrl = gw.controller.inner if isinstance(gw.controller, _FailingController) else gw.controller
        self.ring_log = use_ring_logger(ctrl)
        c.log = ctypes.pointer(self.ring_log.s) if self.ring_log is not None else None
        c.rec, c.rec_cap = self.rec.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), capacity
        c.frames, c.frame_cap = ctypes.cast(self.frames, ctypes.POINTER(Frame)), frame_capacity
        c.faults, c.fault_cap = ctypes.cast(self.faults, ctypes.POINTER(FaultRec)), len(self.faults)
        c.stop_fd = -1

    def fill(self, gw: "Gateway", n: int) -> Cycle:
        """This run's state: the descriptor table, the clock, the supervisor's state, the controller."""
        cfg, clock, c = gw.cfg, gw.clock, self.c
        self.keep = [self.errors]
        _transport(gw, c)
        c.protocol = 0 if cfg.protocol == "cia402" else 1
        c.sync_id, c.master_hb_id = cfg.sync_id, 0x700 + cia402.MASTER_NODE_ID
        c.hb_period = cfg.safety.heartbeat_period
        nh = getattr(gw.proto, "_next_hb", None)
        c.next_hb = nh if nh is not None else 0.0
        describe_axes(gw, c)
        c.t0, c.period, c.spin, c.feedback_window = clock.t0, cfg.period, cfg.spin, cfg.feedback_window
        c.slip = clock.slip
        c.k_abs, c.k0, c.n_cycles = gw.k_abs, gw.k0, n
        c.max_late, c.max_consecutive_late = gw.max_late, gw.max_consecutive_late
        s = cfg.safety
        c.feedback_timeout_cycles, c.frozen_cycles = s.feedback_timeout(cfg.period), s.frozen_cycles
        c.heartbeat_timeout, c.max_joint_speed = s.heartbeat_timeout, s.max_joint_speed
        c.busy_poll = int(cfg.busy_poll)
        c.get_state = c.set_state = c.saved = None
        _controller(gw, c, self.keep)
        c.ctrl_t = gw.ctrl_t
        c.ctrl_t_last = math.nan  # no step saved yet: a gap before the first step is covered by a longer one
        c.last_status, c.last_tau_ctrl[0], c.last_tau_ctrl[1] = -1, 0.0, 0.0
        c.t_send_fail = c.t_bus_off = c.t_stall = NEVER
        c.stall_s = 0.0
        for inj in gw.injections:
            if inj.kind == "stall" and inj.t < c.t_stall:
                c.t_stall, c.stall_s = inj.t, inj.arg if inj.arg is not None else sim_drives.STALL_DEFAULT
            elif inj.kind == "send_fail":
                c.t_send_fail = min(c.t_send_fail, inj.t)
            elif inj.kind == "bus_off":
                c.t_bus_off = min(c.t_bus_off, inj.t)
        for name in ("rec_count", "frame_count", "fault_count", "latched", "was_faulted", "late_run", "late_run_max",
                     "latched_cycle", "late_held", "late_count", "dropped_feedback", "malformed", "unknown",
                     "emcy_frames", "waiting", "tx_errors", "cycles", "redone", "stretched", "fb_held"):
            setattr(c, name, 0)
        c.late_max = c.gap_max = 0.0
        self.rows_done = self.frames_done = 0
        self.last_row = None
        c.latched = FAULTS.index(gw.sup.latched.fault) if gw.sup.latched else 0
        c.was_faulted = int(gw._was_faulted)
        c.last_cmd[0], c.last_cmd[1] = gw._last_cmd
        return c


def probe_host(seconds: float, period: float = 0.001, spin: float = 0.0003) -> np.ndarray:
    """The host alone (``gw_probe``): the lateness [s] of every cycle of the cycle's clock with no bus and no work,
    in the calling thread with its scheduling (``rt.acquire`` first for the real-time baseline)."""
    cap = int(seconds / period) + 16
    late = np.zeros(cap)
    n = library().gw_probe(seconds, period, spin, late.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), cap)
    return late[:min(n, cap)]


def late_policy(c: Cycle, late: float) -> tuple[int, int]:
    """The C lateness policy on one lateness (0 on time, 1 held, 2 overrun; why 1 max_late, 2 in a row)."""
    why = ctypes.c_int(0)
    return library().gw_late_policy(ctypes.byref(c), late, ctypes.byref(why)), why.value


def run(gw: "Gateway", n: int) -> None:
    """``n`` cyclic cycles in C. On the way out the clock and the cycle count are handed back at once (the safe
    stop follows from the next tick); the records are read by ``absorb`` after the safe stop."""
    lib = library()
    p = gw.c_cycle
    c = p.fill(gw, n)
    p.absorbed = False
    rfd = wfd = -1
    old_fd = None
    if threading.current_thread() is threading.main_thread():  # Ctrl-C ends the C loop after its cycle
        rfd, wfd = os.pipe()
        os.set_blocking(rfd, False)
        os.set_blocking(wfd, False)
        old_fd = signal.set_wakeup_fd(wfd, warn_on_full_buffer=False)
        c.stop_fd = rfd
    simulated = gw.cfg.clock == "simulated"
    c.sim = int(simulated)
    if simulated:  # the clock's time is the C cycle's while it runs
        c.sim_now = gw.clock.sim
        gw.clock.cycle = c
    # the records are read while the cycle runs, unless the controller is called back (it needs the GIL that the
    # drainer would hold): then after the run, the rings sized for 65536 cycles and 2^18 frames
    drainer = Drainer(gw) if not c.callback and not simulated else None
    if drainer is not None:
        drainer.start()
    # cycle 0's deadline was set when the enable sequence ended; if the hand-over (the drainer's start included)
    # took longer, skip whole periods (start-up time, counted apart as the clock counts start-up ticks): the first
    # cyclic cycle is never "late"
    late = gw.clock.now() - (c.k_abs * c.period + c.slip)
    if late > -0.5 * c.period:
        skip = math.floor(late / c.period) + 1
        c.k_abs += skip
        c.k0 += skip
        gw.k0 = c.k0
        gw.clock.startup_cycles += skip
        gw.clock.startup_max = max(gw.clock.startup_max, late)
    if gw.slip_origin is None:  # cyclic time 0: the first cyclic cycle's deadline
        gw.slip_origin = c.slip
    c.t_origin = gw.slip_origin
    try:
        if lib.gw_run(ctypes.byref(c)) != 0:
            raise CycleError(c.error.decode() or "gw_run refused its arguments")
    finally:
        if drainer is not None:
            drainer.done.set()
            drainer.join()
            if drainer.error is not None:
                log.warning("the records' drainer failed: %s", drainer.error)
        if rfd >= 0:
            signal.set_wakeup_fd(old_fd)
            os.close(rfd)
            os.close(wfd)
        c.stop_fd = -1
        if simulated:
            gw.clock.cycle = None
            gw.clock.sim = c.sim_now
        if p.release is not None:
            p.release()
            p.release = None
        c.saved = None
        # the safe stop's faults (Python, before absorb) belong to the cycle after the cyclic phase's last one
        gw.sup.begin(int(c.k_abs - c.k0), (c.k_abs - c.k0) * c.period + c.slip - c.t_origin)
        gw.ctrl_t = c.ctrl_t
        gw.k_abs = c.k_abs
        gw.clock.slip = c.slip
        gw.sup.latched = gw.sup.latched or (FaultEvent(int(c.latched_cycle), c.latched_cycle * c.period,
                                                       FAULTS[c.latched], None, "") if c.latched else None)
        if hasattr(gw.proto, "_next_hb"):
            gw.proto._next_hb = c.next_hb


def _state_text(proto: str, v: float) -> str:
    if v < 0:
        return ""
    return str(int(v)) if proto == "odrive" else statusword_text(v)


def fault_detail(gw: "Gateway", r: FaultRec, errors: list[str]) -> str:
    """The words of a fault the C cycle reported as numbers (supervisor.fault_text's words, the Python cycle's)."""
    f = FAULTS[r.fault]
    ax = gw.cfg.axes[r.axis] if r.axis >= 0 else None
    name = ax.name if ax is not None else ""
    a, b = r.a, r.b
    if f in (Fault.FEEDBACK_LOST, Fault.ENCODER_NAN, Fault.ENCODER_RANGE, Fault.ENCODER_JUMP, Fault.FROZEN_ENCODER,
             Fault.HEARTBEAT_LOST, Fault.DRIVE_FAULT, Fault.DRIVE_STATE, Fault.DRIVE_REBOOT, Fault.EMCY):
        return fault_text(f, ax, a, b, gw.cfg.protocol)
    if f is Fault.SEND_FAILED:
        what = "SYNC" if a == 1 else "torque command"
        why = {1: "send failed (injected)", 2: "bus-off: the CAN controller does not transmit"}.get(
            int(b), "the operating system refused the frame")
        return f"{what}: {why}"
    if f is Fault.BUS_OFF:
        return "CAN controller is bus-off"
    if f is Fault.CONTROLLER_ERROR:
        kind = int(a)
        if kind == 0:
            return f"controller status {int(b)}"
        if kind == 3:
            return errors.pop(0) if errors else "the controller raised"
        if kind == 4:
            return f"RuntimeError: fmi2DoStep returned fmi2Error at t = {b:g} (injected)"
        if kind == 5:
            return fault_text(Fault.CONTROLLER_ERROR, ax, b)
        reason = getattr(getattr(getattr(gw.controller, "f", None), "log", None), "reason", lambda: "")()
        call = {1: "fmi2SetReal", 2: "fmi2DoStep", 6: "fmi2GetReal/fmi2GetInteger",
                7: "fmi2GetFMUstate/fmi2SetFMUstate"}.get(kind, "an FMI call")
        return f"BackendError: controller: {call} at t={r.t:g} failed (status {int(b)}): {reason}"
    if f is Fault.OVERRUN:
        if b > 0:
            return (f"cycle {r.cycle} started {a * 1e3:.2f} ms late (budget safety.max_late = "
                    f"{b * 1e3:.2f} ms)")
        return (f"cycle {r.cycle}: {int(a)} late cycles in a row (budget safety.max_consecutive_late = "
                f"{int(-b)})")
    return f"fault {r.fault}"


def drain(gw: "Gateway", running: bool = True) -> None:
    """The rows, frames and FMU messages the C cycle has published so far into the gateway's rings, recorder rows,
    frame log and the FMU's log (from the drainer thread while the cycle runs, and once more after the safe stop).
    Each ring is copied, then checked (``read_ring``): what the C rings overwrote before it was read, or while it
    was copied, is counted in gw.rows_lost / gw.frames_lost (the run then has no verdict), never read half-written.
    A row or frame is marked done before it is handed on: an error while handing it on never appends it twice.
    ``running`` False: after gw_run returned (nothing is being written)."""
    p = gw.c_cycle
    c = p.c
    clock, proto = gw.clock, gw.cfg.protocol
    if p.ring_log is not None:
        p.ring_log.drain(running)
    new, end, lost = read_ring(p.frame_array, p.frames_done, lambda: c.frame_count, running)
    gw.frames_lost += lost
    p.frames_done = end - len(new)
    for fr in new:
        p.frames_done += 1
        fid = int(fr["id"])
        ext, rtr, dlc = bool(fid & 0x80000000), bool(fid & 0x40000000), int(fr["dlc"])
        msg = can.Message(timestamp=float(fr["t"]), arbitration_id=fid & 0x1FFFFFFF, is_extended_id=ext,
                          is_remote_frame=rtr, dlc=dlc, data=None if rtr else bytes(fr["data"][:min(8, dlc)]),
                          is_rx=bool(fr["rx"]), check=False)
        gw.recorder.on_frame(msg)
    new, end, lost = read_ring(p.rec, p.rows_done, lambda: c.rec_count, running)
    if lost:  # counted: the lateness ring's count, the lost rows
        clock.lateness.count += lost
        gw.rows_lost += lost
    p.rows_done = end - len(new)
    for r in new:
        p.rows_done += 1
        late = float(r[R["late"]])
        k = int(r[R["k"]])
        clock.lateness.append(late)
        clock.last_late = late
        if late > gw.cfg.period:
            gw.late_log.append((k, late))
        gw.cost.append(float(r[R["total"]]), float(r[R["ctrl"]]), 0.0, 0.0, float(r[R["wait"]]))
        gw.judged.append(float(r[R["t"]]), float(r[R["tau_ctrl1"]]), float(r[R["tau_ctrl2"]]), float(r[R["status"]]))
        pay = [("" if math.isnan(v) else (int(v) if proto == "cia402" else float(v)))
               for v in (r[R["payload1"]], r[R["payload2"]])]
        fault = FAULTS[int(r[R["fault"]])]
        gw.recorder.cycle((k, float(r[R["t"]]), float(r[R["q1"]]), float(r[R["q2"]]), float(r[R["dq1"]]),
                           float(r[R["dq2"]]), int(r[R["fresh1"]]), int(r[R["fresh2"]]), float(r[R["tau_ctrl1"]]),
                           float(r[R["tau_ctrl2"]]), float(r[R["tau_cmd1"]]), float(r[R["tau_cmd2"]]), pay[0], pay[1],
                           _state_text(proto, r[R["state1"]]), _state_text(proto, r[R["state2"]]),
                           int(r[R["status"]]), int(r[R["faulted"]]), fault.value if fault else ""))
        p.last_row = (k, float(r[R["t"]]))


class Drainer(threading.Thread):
    """Reads the C cycle's records while it runs (long sessions: the CSV and the frame log are written as they go,
    the C rings never overflow). The normal scheduler on every CPU: the real-time thread preempts it at once."""

    def __init__(self, gw: "Gateway", every: float = 0.05) -> None:
        super().__init__(name="gateway-records", daemon=True)
        self.gw, self.every = gw, every
        self.done = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:  # this thread inherited the loop's SCHED_FIFO and CPU: give both back (Linux: per thread)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            os.sched_setaffinity(0, range(os.cpu_count() or 1))
        except (OSError, AttributeError):
            pass
        try:
            while not self.done.wait(self.every):
                drain(self.gw)
        except BaseException as exc:  # noqa: BLE001 - reported by the loop after the run
            self.error = exc


def absorb(gw: "Gateway") -> None:
    """The rest of the C run's records (``drain``), then its totals: clock, late cycles, counters, faults."""
    p = gw.c_cycle
    if p is None or p.absorbed:
        return
    p.absorbed = True
    c = p.c
    arrays = {"faults": p.faults, "errors": p.errors}
    provisional = gw.sup.latched if gw.sup.latched is not None and gw.sup.latched.detail == "" else None
    if provisional is not None:
        gw.sup.latched = None  # the worded event below replaces the one handed over for the safe stop
    clock, sup = gw.clock, gw.sup
    drain(gw, running=False)
    n_rows = c.rec_count
    if n_rows:
        clock.lateness.max[0] = max(clock.lateness.max[0], c.late_max)
    clock.late += c.late_count
    gw.cycles += c.cycles
    gw.late_held += c.late_held
    gw.fb_held += c.fb_held
    gw.gaps = {"redone": gw.gaps["redone"] + c.redone, "stretched": gw.gaps["stretched"] + c.stretched,
               "longest_s": max(gw.gaps["longest_s"], c.gap_max)}
    gw.late_run, gw.late_run_max = c.late_run, max(gw.late_run_max, c.late_run_max)
    gw._last_cmd = (c.last_cmd[0], c.last_cmd[1])
    gw._was_faulted = bool(c.latched)
    cnt = sup.counters
    cnt.dropped_feedback += c.dropped_feedback
    cnt.malformed_frames += c.malformed
    cnt.unknown_frames += c.unknown
    cnt.emcy_frames += c.emcy_frames
    cnt.controller_waiting += c.waiting
    gw.tx_errors += c.tx_errors
    for i in range(2):
        a, w = c.axis[i], sup.watch[i]
        w.missed, w.same, w.q, w.dq, w.tau, w.last_heartbeat = a.missed, a.same, a.q, a.dq, a.tau, a.last_heartbeat
        w.implied = a.implied
        w.last_raw = a.last_raw if a.has_last_raw else None
        w.last_q = a.last_q if a.has_last_q else None
        w.last_q_t = a.last_q_t
    errors = arrays["errors"]
    fr = arrays["faults"]
    for j in range(max(0, c.fault_count - len(fr)), c.fault_count):
        r = fr[j % len(fr)]
        ev = FaultEvent(int(r.cycle), float(r.t), FAULTS[r.fault], r.axis if r.axis >= 0 else None,
                        fault_detail(gw, r, errors))
        sup.faults.append(ev)
        if sup.latched is None:
            sup.latched = ev
    sup.faults.sort(key=lambda ev: ev.cycle)  # a fault of the safe stop (Python) after the cycle's (C)
    if p.last_row is not None:
        sup.cycle, sup.t = p.last_row
