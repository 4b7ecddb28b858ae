"""``libfivebar_gwcycle`` (fmu_src/gateway/gw_cycle.c): its ctypes mirror of gw_cycle.h, checked field by field
against the library's own layout (``controller.c_abi``, ``gw_layout``) when it is loaded, its fault table checked
against ``faults.Fault``, the columns of its cycle record, the signatures of its entry points and callbacks."""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path

from fivebar.controller import locations
from fivebar.controller.c_abi import layout_mismatches, read_layout
from fivebar.controller.gateway.faults import Fault

LIB_NAME = "libfivebar_gwcycle.dylib" if sys.platform == "darwin" else "libfivebar_gwcycle.so"
TRANSPORTS = {"udp_loopback": 0, "socketcan": 1}
HOOK = 2  # gw_cycle.h GW_HOOK: frames through two callbacks (the simulated clock's drives in this process)
NEVER = 1e300
CALLBACK_ERROR = -1000
# field types of gw_cycle.h by canopen data type
_I8, _U8, _I16, _U16, _I32, _U32, _F32 = range(7)
_CANOPEN_TYPES = {0x2: _I8, 0x5: _U8, 0x3: _I16, 0x6: _U16, 0x4: _I32, 0x7: _U32, 0x8: _F32}
# the fault codes of gw_cycle.h (its GW_FAULT_TABLE, the one list of codes): FAULTS[code], None for 0; filled from
# gw_fault_name when the library is loaded, which checks that every faults.Fault has a code
FAULTS: list[Fault | None] = []
REC_COLS = ("k", "t", "q1", "q2", "dq1", "dq2", "fresh1", "fresh2", "tau_ctrl1", "tau_ctrl2", "tau_cmd1", "tau_cmd2",
            "payload1", "payload2", "state1", "state2", "status", "faulted", "fault", "late", "total", "ctrl",
            "wait", "held", "age1", "age2")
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
                ("hb_error", ctypes.c_long), ("t_rx", ctypes.c_double), ("t_sample", ctypes.c_double)]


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
                             ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double))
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
                ("get_integer", _P), ("vr_meas", ctypes.c_uint * 6), ("vr_tau", ctypes.c_uint * 2),
                ("vr_status", ctypes.c_uint), ("n_meas", _I), ("callback", STEP_CALLBACK), ("state_cb", STATE_CALLBACK),
                ("log", ctypes.POINTER(Log)), ("get_state", _P), ("set_state", _P),
                ("saved", _P), ("ctrl_t", _D), ("ctrl_t_last", _D), ("meas_last", _D * 6), ("t_origin", _D),
                ("redone", _L), ("stretched", _L), ("fb_held", _L), ("gap_max", _D), ("last_status", _I),
                ("last_tau_ctrl", _D * 2),
                ("t_send_fail", _D), ("t_bus_off", _D), ("t_ctrl_fail", _D), ("t_stall", _D), ("stall_s", _D),
                ("rec", ctypes.POINTER(ctypes.c_double)), ("rec_cap", _L), ("rec_count", _L),
                ("frames", ctypes.POINTER(Frame)), ("frame_cap", _L), ("frame_count", _L),
                ("faults", ctypes.POINTER(FaultRec)), ("fault_cap", _L), ("fault_count", _L),
                ("latched", _I), ("was_faulted", _I), ("late_run", _I), ("late_run_max", _I), ("stop_fd", _I),
                ("latched_cycle", _L), ("late_held", _L), ("late_count", _L), ("dropped_feedback", _L),
                ("malformed", _L), ("unknown", _L), ("emcy_frames", _L), ("waiting", _L), ("tx_errors", _L),
                ("cycles", _L), ("late_max", _D), ("last_cmd", _D * 2), ("drain_capped", _L), ("t_sync", _D),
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
        cyc, ints, dbl = ctypes.POINTER(Cycle), ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double)
        lib.gw_check_feedback.argtypes, lib.gw_check_feedback.restype = [cyc, ints, dbl], None
        lib.gw_limit.argtypes, lib.gw_limit.restype = [cyc, dbl, dbl], None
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
            raise CycleError(f"{path} does not match controller/gateway/ccycle_lib.py ({'; '.join(bad[:4])}): rebuild "
                             "(`fivebar build`) or update the mirror")
        FAULTS[:] = [None] + fault_table(lib.gw_fault_name)
        _LIB = lib
    return _LIB


def fault_table(name_of) -> list[Fault]:
    """The faults by code 1, 2, ... of a library's fault table (name_of(code): its name, None beyond); every
    faults.Fault must have a code, and every code must be a Fault."""
    names = []
    while (n := name_of(len(names) + 1)) is not None:
        names.append(n.decode())
    unknown = [n for n in names if n not in {f.value for f in Fault}]
    missing = [f.value for f in Fault if f.value not in names]
    if unknown or missing:
        raise CycleError(f"the C cycle's fault table (gw_cycle.h GW_FAULT_TABLE) and faults.Fault differ: "
                         f"{', '.join(unknown) or 'none'} only in C, {', '.join(missing) or 'none'} only in Python")
    return [Fault(n) for n in names]


def _fn(cfunc) -> int:
    return ctypes.cast(cfunc, ctypes.c_void_p).value
