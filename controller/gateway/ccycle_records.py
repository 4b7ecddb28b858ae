"""The C cycle's records read back: its rings (one row per cycle, every frame, the FMU's messages) copied while it
runs (``Drainer``) and after it (``absorb``) into the gateway's rings, recorder rows, frame log and FMU log, never
read half-written (``read_ring``), and its numeric fault records worded (``fault_detail``: ``faults``' words).

``gw`` is the gateway (``loop.Gateway``; not imported here: the loop imports the C cycle)."""

from __future__ import annotations

import ctypes
import math
import os
import threading
from typing import Any

import can
import numpy as np

from fivebar.controller.gateway import backends, faults
from fivebar.controller.gateway.ccycle_lib import FAULTS, LOG_FORWARD, R, FaultRec, Log, LogEntry, library
from fivebar.controller.gateway.faults import Fault, FaultEvent, fault_text, statusword_text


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
    f = getattr(ctrl, "f", None)
    if not isinstance(ctrl, backends.FmuController) or f is None:
        return None
    ring = RingLog(lambda: f.log)
    f.c_logger = (ctypes.cast(library().gw_fmu_log, ctypes.c_void_p).value, ctypes.addressof(ring.s))
    f.instantiate(0.0)
    return ring


def _state_text(proto: str, v: float) -> str:
    if v < 0:
        return ""
    return str(int(v)) if proto == "odrive" else statusword_text(v)


def fault_detail(gw: Any, r: FaultRec, errors: list[str]) -> str:
    """The words of a fault the C cycle reported as numbers (``faults``' words, the start-up's and the safe stop's)."""
    f = FAULTS[r.fault]
    ax = gw.cfg.axes[r.axis] if r.axis >= 0 else None
    a, b = r.a, r.b
    if f in (Fault.FEEDBACK_LOST, Fault.ENCODER_NAN, Fault.ENCODER_RANGE, Fault.ENCODER_JUMP, Fault.FROZEN_ENCODER,
             Fault.HEARTBEAT_LOST, Fault.DRIVE_FAULT, Fault.DRIVE_STATE, Fault.DRIVE_REBOOT, Fault.EMCY):
        return fault_text(f, ax, a, b, gw.cfg.protocol)
    if f is Fault.SEND_FAILED:
        why = {1: faults.SEND_INJECTED, 2: faults.SEND_BUS_OFF}.get(int(b), faults.SEND_OS)
        return faults.send_failed_text("SYNC" if a == 1 else "torque command", why)
    if f is Fault.BUS_OFF:
        return faults.BUS_OFF_TEXT
    if f is Fault.CONTROLLER_ERROR:
        kind = int(a)
        if kind == 0:
            return faults.controller_status_text(int(b))
        if kind == 3:
            return errors.pop(0) if errors else faults.CONTROLLER_RAISED
        if kind == 4:
            return faults.injected_step_error(b)
        if kind == 5:
            return fault_text(Fault.CONTROLLER_ERROR, ax, b)
        reason = getattr(getattr(getattr(gw.controller, "f", None), "log", None), "reason", lambda: "")()
        call = {1: "fmi2SetReal", 2: "fmi2DoStep", 6: "fmi2GetReal/fmi2GetInteger",
                7: "fmi2GetFMUstate/fmi2SetFMUstate"}.get(kind, "an FMI call")
        return faults.fmi_call_failed_text(call, r.t, int(b), reason)
    if f is Fault.OVERRUN:
        return faults.overrun_text(r.cycle, a, b)
    return faults.unknown_fault_text(r.fault)


def drain(gw: Any, running: bool = True) -> None:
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
        plant, drives = p.world_cost[(p.rows_done - 1) % len(p.world_cost)]  # 0 unless drives in process
        gw.cost.append(float(r[R["total"]]), float(r[R["ctrl"]]), float(plant), float(drives), float(r[R["wait"]]))
        gw.judged.append(float(r[R["t"]]), float(r[R["tau_ctrl1"]]), float(r[R["tau_ctrl2"]]), float(r[R["status"]]))
        gw.meas_age.append(float(r[R["t"]]), float(r[R["age1"]]), float(r[R["age2"]]))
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

    def __init__(self, gw: Any, every: float = 0.05) -> None:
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


def absorb(gw: Any) -> None:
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
        w.t_sample = a.t_sample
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
