"""The gateway's one cyclic phase, in C, on every clock: ``libfivebar_gwcycle`` (fmu_src/gateway/gw_cycle.c)
called through ctypes; on the simulated clocks its bus is two hooks to the drives simulated in this process.

Python keeps what is not periodic: the configuration, the SDO/NMT start-up and the enable sequence (``Gateway.start``),
the safe stop, and the words of every fault. This module computes the frame descriptor table from the configuration
and the PDO mapping the master wrote (COB-IDs, byte offsets and types from the EDS objects, scales and signs of the
axes), hands the C cycle the bus's socket (``udp_loopback`` or a SocketCAN raw socket) and the controller FMU's
instance (its own fmi2 functions, no Python per step; the Python reference controller is called back), runs the
cycles, and turns the C records (one row per cycle, every frame, the faults) into the gateway's rings, recorder rows,
frame log and supervisor faults afterwards: the frame log (BLF compression) and the CSV are written outside the cycle.

Why C: the Python cycle it replaced measured 145-170 us of work per cycle (target <= 100 us): ~10 us of python-can /
canopen per frame (7 frames a cycle), 20-40 us for the controller FMU through fmpy, ~25 us of decoding and
supervision.
"""

from __future__ import annotations

import ctypes
import math
import os
import signal
import threading
from typing import Any

import can
import logging
import numpy as np

from fivebar.controller.gateway import backends, cia402, injection, odrive
from fivebar.controller.gateway.ccycle_lib import (CALLBACK_ERROR, FAULTS, HOOK, NEVER, REC_COLS, STATE_CALLBACK,
                                           STEP_CALLBACK, TRANSPORTS, _CANOPEN_TYPES, Cycle, CycleError, FaultRec,
                                           Field, Frame, _F32, _fn, library, RECV_HOOK, SEND_HOOK)
from fivebar.controller.gateway.ccycle_records import Drainer, use_ring_logger
from fivebar.controller.gateway.failing_controller import FailingController
from fivebar.controller.gateway.faults import FaultEvent

log = logging.getLogger(__name__)


# --- the descriptor table -----------------------------------------------------------------------------------
def _pdo_fields(pdo) -> dict[int, tuple[int, int]]:
    """{object index: (byte offset, field type)} of a PDO mapping (canopen's map after the master's save())."""
    out = {}
    for var in pdo.map:
        if var.offset % 8 or var.length % 8:
            raise CycleError(f"PDO 0x{pdo.cob_id:03X}: object 0x{var.index:04X} is not byte-aligned")
        out[var.index] = (var.offset // 8, _CANOPEN_TYPES[var.od.data_type])
    return out


def describe_axes(gw: Any, c: Cycle) -> None:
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
        a.t_rx = a.t_sample = w.t_sample
        a.last_heartbeat = w.last_heartbeat if w.last_heartbeat is not None else gw.clock.now()


def _startup_feedback(gw: Any, i: int) -> tuple[float, float]:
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

    def __init__(self, gw: Any, c: Cycle) -> None:
        self.gw, self.c = gw, c
        self.queued: list[can.Message] = []
        self.tick: int | None = None  # the drives' last clock tick
        self.stall = next(((i.t, i.arg if i.arg is not None else injection.STALL_DEFAULT)
                           for i in gw.injections if i.kind == "sim_stall"), None)
        self.cost = gw.c_cycle.world_cost  # per record row: the plant's and the drives' wall time in the hooks
        self.row = -1
        self.send = SEND_HOOK(self._send_timed)
        self.recv = RECV_HOOK(self._recv_timed)

    def _timed(self, fn, *args):
        """``fn(*args)``, the world's work in it (plant steps, drives: ``SimWorld.step_time``, ``sim_time``) added
        to the cost of the cycle row being made (the C cycle's ``rec_count``): the cost ring's plant and drives
        columns, per cycle."""
        w = self.gw.world
        p0, d0 = w.step_time, w.sim_time
        try:
            return fn(*args)
        finally:
            j = self.c.rec_count
            slot = self.cost[j % len(self.cost)]
            if j != self.row:  # the first call of a new row: its slot is reused from cap rows ago
                self.row = j
                slot[:] = 0.0
            slot[0] += w.step_time - p0
            slot[1] += w.sim_time - d0

    def _send_timed(self, cob, data, n):
        return self._timed(self._send, cob, data, n)

    def _recv_timed(self, cob, data, n, t):
        return self._timed(self._recv, cob, data, n, t)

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

    def _recv(self, cob, data, n, t):
        self._advance()
        msg = self.gw.bus.inner.recv(0.0)
        if msg is None:
            return 0
        t[0] = msg.timestamp  # when the drive sent it, on the simulated clock (the world's bus keeps the stamps)
        cob[0] = msg.arbitration_id
        n[0] = min(8, len(msg.data))
        for j in range(n[0]):
            data[j] = msg.data[j]
        return 1


def _transport(gw: Any, c: Cycle) -> None:
    cfg = gw.cfg
    if gw.world is not None:  # the simulated clocks: the drives in this process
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


def stateless_refused(ctrl, clock: str) -> str | None:
    """Why the cycle cannot run this controller on this clock, or None: the step before held cycles is redone over
    the time its torque was really held, from the controller's state saved before it (gw_cycle.c controller_step),
    so that the step after them begins at its own time with the measurement taken then; a controller that cannot
    save its state would be stepped from the gap's start with a measurement from its end. Lock-step runs it (no
    stall there: a gap is feedback lost for a cycle, the step after it longer by the gap, ``stretched``)."""
    inner = ctrl.inner if isinstance(ctrl, FailingController) else ctrl
    if getattr(inner, "can_save_state", False) or clock == "lockstep":
        return None
    if isinstance(inner, backends.FmuController):
        return (f"controller FMU {inner.f.md.modelName} does not declare canGetAndSetFMUstate: the real-time "
                "cycle redoes the step before held cycles from the saved FMU state; run it on the lock-step clock")
    return (f"the {type(inner).__name__} cannot save its state: the real-time cycle redoes the step before held "
            "cycles from the saved state (controller.backend = fmu can; python only on the lock-step clock)")


def _controller(gw: Any, c: Cycle, keep: list) -> None:
    """The controller FMU's own functions and instance, or a callback into the Python controller."""
    ctrl = gw.controller
    c.t_ctrl_fail = NEVER
    if isinstance(ctrl, FailingController):
        c.t_ctrl_fail = ctrl.t_fail
        ctrl = ctrl.inner
    if isinstance(ctrl, backends.FmuController):
        fmu = ctrl.f.fmu
        c.component = fmu.component
        c.do_step, c.set_real = _fn(fmu.dll.fmi2DoStep), _fn(fmu.dll.fmi2SetReal)
        c.get_real, c.get_integer = _fn(fmu.dll.fmi2GetReal), _fn(fmu.dll.fmi2GetInteger)
        for j, vr in enumerate(ctrl._in):  # the joints and, when the FMU has them, their ages
            c.vr_meas[j] = vr
        c.n_meas = len(ctrl._in)
        c.vr_tau[0], c.vr_tau[1] = ctrl.f.vr("tau1"), ctrl.f.vr("tau2")
        c.vr_status = ctrl.f.vr("status")
        # the step after held cycles is redone over the real gap (gw_cycle.h; stateless controllers: refused)
        if ctrl.can_save_state:  # lock-step only without (stateless_refused): a gap then stretches the step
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
    scb = STATE_CALLBACK(save_restore) if ctrl.can_save_state else STATE_CALLBACK()  # NULL: no state, stretched
    keep.append(scb)
    c.state_cb = scb

    def step(t, h, meas, tau):
        try:
            ctrl.set_measurements(meas[0], meas[1], meas[2], meas[3], meas[4], meas[5])
            st = ctrl.do_step(t, h)
            tau[0], tau[1] = ctrl.torques()
            return int(st)
        except Exception as exc:  # noqa: BLE001 - an error of the controller is a fault, worded below
            errors.append(f"{type(exc).__name__}: {exc}")
            return CALLBACK_ERROR
    cb = STEP_CALLBACK(step)
    keep.append(cb)
    c.callback = cb


FRAME_CAPACITY = 1 << 18  # frames held (~30 s of a CiA 402 session); beyond, the oldest are dropped and counted


class Prepared:
    """The C cycle's structure and its fixed-size records, allocated once before the enable sequence ends (a
    hand-over that allocates would leave the drives without SYNC past their watchdog)."""

    def __init__(self, gw: Any, capacity: int, frame_capacity: int | None = None) -> None:
        library()
        if (why := stateless_refused(gw.controller, gw.cfg.clock)) is not None:
            raise backends.BackendRefused(why)
        frame_capacity = frame_capacity or FRAME_CAPACITY
        self.c = Cycle()
        self.rec = np.zeros((capacity, len(REC_COLS)))
        self.world_cost = np.zeros((capacity, 2))  # simulated clocks: plant, drives [s] per row (_SimBus)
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
    
        ctrl = gw.controller.inner if isinstance(gw.controller, FailingController) else gw.controller
        self.ring_log = use_ring_logger(ctrl)
        c.log = ctypes.pointer(self.ring_log.s) if self.ring_log is not None else None
        c.rec, c.rec_cap = self.rec.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), capacity
        c.frames, c.frame_cap = ctypes.cast(self.frames, ctypes.POINTER(Frame)), frame_capacity
        c.faults, c.fault_cap = ctypes.cast(self.faults, ctypes.POINTER(FaultRec)), len(self.faults)
        c.stop_fd = -1

    def fill(self, gw: Any, n: int) -> Cycle:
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
                c.t_stall, c.stall_s = inj.t, inj.arg if inj.arg is not None else injection.STALL_DEFAULT
            elif inj.kind == "send_fail":
                c.t_send_fail = min(c.t_send_fail, inj.t)
            elif inj.kind == "bus_off":
                c.t_bus_off = min(c.t_bus_off, inj.t)
        for name in ("rec_count", "frame_count", "fault_count", "latched", "was_faulted", "late_run", "late_run_max",
                     "latched_cycle", "late_held", "late_count", "dropped_feedback", "malformed", "unknown",
                     "emcy_frames", "waiting", "tx_errors", "cycles", "redone", "stretched", "fb_held"):
            setattr(c, name, 0)
        c.late_max = c.gap_max = 0.0
        c.t_sync = math.nan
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


def run(gw: Any, n: int) -> None:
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
    simulated = gw.world is not None  # the simulated clock (lockstep, simulated): the drives in this process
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
