"""The gateway's faults: their names (``Fault``, the C cycle's GW_FAULT_TABLE checks against it), the record of
one (``FaultEvent``) and their words, the one wording of the start-up, the safe stop and the C cycle's
numeric fault records (``ccycle_records.fault_detail``)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from fivebar.controller.gateway import cia402
from fivebar.controller.gateway.config import Axis


class Fault(str, Enum):
    FEEDBACK_LOST = "feedback_lost"  # safety.feedback_timeout(period) consecutive cycles without fresh feedback
    FROZEN_ENCODER = "frozen_encoder"  # position bit-identical while the velocity says the joint moves
    ENCODER_NAN = "encoder_nan"  # not a finite number (ODrive float32)
    ENCODER_RANGE = "encoder_range"  # outside [q_min, q_max]
    ENCODER_JUMP = "encoder_jump"  # a step implying more than max_joint_speed
    DRIVE_FAULT = "drive_fault"  # CiA 402 Fault / Fault Reaction Active, ODrive axis error
    EMCY = "emcy"  # an EMCY frame with a non-zero error code
    DRIVE_STATE = "drive_state"  # the drive left Operation Enabled / closed-loop control by itself
    HEARTBEAT_LOST = "heartbeat_lost"
    DRIVE_REBOOT = "drive_reboot"  # boot-up message (CiA 301) or a rebooted ODrive
    SEND_FAILED = "send_failed"
    BUS_OFF = "bus_off"
    CONTROLLER_ERROR = "controller_error"  # the controller FMU returned an error or a non-finite torque
    OVERRUN = "overrun"  # real-time clock: a cycle later than one period


def fault_text(fault: Fault, ax: Axis | None, a: float = 0.0, b: float = 0.0, protocol: str = "cia402") -> str:
    """The words of a per-axis fault from its numbers (a, b): the one wording of the Python supervisor and drive
    masters (lock-step) and of the C cycle's numeric fault records (real time).

    a, b by fault: FEEDBACK_LOST cycles missed; ENCODER_NAN / ENCODER_RANGE q, dq; ENCODER_JUMP the jump;
    FROZEN_ENCODER cycles, dq; HEARTBEAT_LOST the silence [s]; CONTROLLER_ERROR the torque; EMCY code, register;
    DRIVE_FAULT the statusword, error code (ODrive: the axis error); DRIVE_STATE the statusword (b = 1: the NMT
    state; ODrive: the axis state)."""
    n = ax.name if ax is not None else ""
    odrv = protocol == "odrive"
    if fault is Fault.FEEDBACK_LOST:
        return f"{n}: no feedback for {int(a)} cycles"
    if fault is Fault.ENCODER_NAN:
        return f"{n}: q = {a}, dq = {b}"
    if fault is Fault.ENCODER_RANGE:
        return f"{n}: q = {a:.6g} rad outside [{ax.q_min:.6g}, {ax.q_max:.6g}]"
    if fault is Fault.ENCODER_JUMP:
        return f"{n}: q jumped {a:.6g} rad since the last reading"
    if fault is Fault.FROZEN_ENCODER:
        return f"{n}: position frozen for {int(a)} cycles at dq = {b:.4g} rad/s"
    if fault is Fault.HEARTBEAT_LOST:
        return f"{n}: no heartbeat for {a:.3f} s"
    if fault is Fault.CONTROLLER_ERROR:
        return f"{n}: controller torque {a}"
    if fault is Fault.DRIVE_REBOOT:
        return f"{n}: boot-up message (node restarted)"
    if fault is Fault.EMCY:
        return f"{n}: EMCY 0x{int(a):04X}, error register 0x{int(b):02X}"
    if fault is Fault.DRIVE_FAULT:
        if odrv:
            return f"{n}: ODrive axis error 0x{int(a):08X}"
        return f"{n}: drive in {statusword_text(a)}, error code 0x{int(b):04X}"
    if fault is Fault.DRIVE_STATE:
        if odrv:
            return f"{n}: ODrive left closed-loop control (state {int(a)}: rebooted or disarmed)"
        if b == 1:
            import canopen

            return f"{n}: NMT state {canopen.nmt.NMT_STATES.get(int(a), int(a))}"
        return f"{n}: drive left operation enabled (statusword 0x{int(a):04X})"
    return f"{n}: {fault.value}"


def statusword_text(sw: float) -> str:
    """A CiA 402 statusword as its state's name (the hex value when it decodes to no state)."""
    try:
        return cia402.decode_statusword(int(sw)).value
    except ValueError:
        return f"0x{int(sw):04X}"


@dataclass(frozen=True)
class FaultEvent:
    cycle: int
    t: float
    fault: Fault
    axis: int | None  # 0, 1 or None for the whole gateway
    detail: str

    def to_dict(self) -> dict:
        return {"cycle": self.cycle, "t": self.t, "fault": self.fault.value, "axis": self.axis,
                "detail": self.detail}


# The gateway's own faults (no axis): the words the Python side and the C cycle's numeric records share.
BUS_OFF_TEXT = "CAN controller is bus-off"
SEND_INJECTED = "send failed (injected)"  # bus.GatewayBus, the C cycle's why = 1
SEND_BUS_OFF = "bus-off: the CAN controller does not transmit"  # why = 2
SEND_OS = "the operating system refused the frame"  # why = 3


CONTROLLER_RAISED = "the controller raised"  # a callback's exception whose words were lost


def unknown_fault_text(code: int) -> str:
    """A fault code the C cycle reported that has no name (a library newer than this module)."""
    return f"fault {code}"


def send_failed_text(what: str, why: str) -> str:
    """SEND_FAILED: what could not be sent ("SYNC", "torque command") and why."""
    return f"{what}: {why}"


def controller_status_text(status: int) -> str:
    """CONTROLLER_ERROR: the controller returned a status that is neither 0 nor waiting."""
    return f"controller status {status}"


def injected_step_error(t: float) -> str:
    """CONTROLLER_ERROR injected (``controller_error@T``): the words of the exception the failing controller
    raises, as a fault reads them (exception type first)."""
    return f"RuntimeError: {injected_step_message(t)}"


def injected_step_message(t: float) -> str:
    return f"fmi2DoStep returned fmi2Error at t = {t:g} (injected)"


def fmi_call_failed_text(call: str, t: float, status: int, reason: str) -> str:
    """CONTROLLER_ERROR of the C cycle: an FMI call of the controller FMU failed."""
    return f"BackendError: controller: {call} at t={t:g} failed (status {status}): {reason}"


def overrun_text(cycle: int, a: float, b: float) -> str:
    """OVERRUN from the C cycle's numbers: b > 0: cycle started a s late, budget b s (safety.max_late);
    else a late cycles in a row, budget -b (safety.max_consecutive_late)."""
    if b > 0:
        return f"cycle {cycle} started {a * 1e3:.2f} ms late (budget safety.max_late = {b * 1e3:.2f} ms)"
    return f"cycle {cycle}: {int(a)} late cycles in a row (budget safety.max_consecutive_late = {int(-b)})"
