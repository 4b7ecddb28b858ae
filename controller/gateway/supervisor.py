"""Safety supervisor: plausibility and range checks on the feedback, torque clamp and slew limit, feedback and
heartbeat watchdogs, and a fault latch that only an explicit ``reset()`` clears.

Every fault, from any source, latches; while latched the commanded torque is zero and the protocol sends its
quick stop (CiA 402 controlword 0x0002, ODrive zero torque + IDLE) in the same cycle it is detected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fivebar.controller.gateway.config import Axis, Safety
from fivebar.controller.gateway.faults import Fault, FaultEvent, fault_text


@dataclass
class AxisFeedback:
    """What one drive reported in one cycle, in joint units."""

    fresh: bool = False
    q: float = 0.0
    dq: float = 0.0
    raw_position: int | float = 0  # the payload value (counts or turns), for the log
    state: str = ""


@dataclass
class _AxisWatch:
    missed: int = 0
    same: int = 0
    implied: float = 0.0  # motion [rad] the reported velocity implies while the raw position stayed the same
    last_raw: int | float | None = None
    last_q: float | None = None
    last_q_t: float = 0.0  # the cyclic time of last_q
    q: float = 0.0
    dq: float = 0.0
    tau: float = 0.0
    last_heartbeat: float | None = None


@dataclass
class Counters:
    dropped_feedback: int = 0
    malformed_frames: int = 0
    unknown_frames: int = 0
    emcy_frames: int = 0
    controller_waiting: int = 0  # cycles the controller reported status 6 (not started: zero torque)


class Supervisor:
    """Checks every cycle's feedback, limits every torque, latches faults."""

    def __init__(self, axes: tuple[Axis, Axis], safety: Safety, period: float) -> None:
        self.axes = axes
        self.safety = safety
        self.period = period
        self.watch = [_AxisWatch(), _AxisWatch()]
        self.counters = Counters()
        self.faults: list[FaultEvent] = []  # every fault ever detected (the record)
        self.latched: FaultEvent | None = None  # the first fault since the last reset
        self.cycle = 0
        self.t = 0.0
        self.now = lambda: self.t  # the clock heartbeats are stamped with (the gateway sets its clock's now)

    @property
    def faulted(self) -> bool:
        return self.latched is not None

    def trip(self, fault: Fault, axis: int | None, detail: str) -> None:
        """Record a fault and latch it (the first one since the last reset stays the latched one)."""
        ev = FaultEvent(self.cycle, self.t, fault, axis, detail)
        if not any(f.fault is fault and f.axis == axis for f in self._since_reset()):
            self.faults.append(ev)
        if self.latched is None:
            self.latched = ev

    def _since_reset(self) -> list[FaultEvent]:
        return [f for f in self.faults if self.latched is not None and f.cycle >= self.latched.cycle]

    def reset(self) -> None:
        """Explicit reset: clear the latch and the watchdogs' counts (the fault record is kept)."""
        self.latched = None
        for w in self.watch:
            w.missed = 0
            w.same = 0
            w.implied = 0.0
            w.last_raw = None
            w.last_q = None

    def heartbeat(self, axis: int, t: float) -> None:
        self.watch[axis].last_heartbeat = t

    def begin(self, cycle: int, t: float) -> None:
        self.cycle, self.t = cycle, t

    def check_feedback(self, fb: list[AxisFeedback]) -> list[tuple[float, float]]:
        """Check one cycle's feedback; return the (q, dq) per joint that the controller gets (the last good
        value where this cycle's is missing: the controller holds its input)."""
        s = self.safety
        out = []
        for i, (f, ax, w) in enumerate(zip(fb, self.axes, self.watch)):
            if not f.fresh:
                w.missed += 1
                self.counters.dropped_feedback += 1
                if w.missed >= s.feedback_timeout(self.period):
                    self.trip(Fault.FEEDBACK_LOST, i, fault_text(Fault.FEEDBACK_LOST, ax, w.missed))
                out.append((w.q, w.dq))
                continue
            w.missed = 0
            if not (math.isfinite(f.q) and math.isfinite(f.dq)):
                self.trip(Fault.ENCODER_NAN, i, fault_text(Fault.ENCODER_NAN, ax, f.q, f.dq))
                out.append((w.q, w.dq))
                continue
            if not ax.q_min <= f.q <= ax.q_max:
                self.trip(Fault.ENCODER_RANGE, i, fault_text(Fault.ENCODER_RANGE, ax, f.q, f.dq))
                out.append((w.q, w.dq))
                continue
            # the time since the last good reading: the cycles without feedback, and the periods a late cycle skipped
            elapsed = max(self.t - w.last_q_t, self.period * (1 + w.missed))
            if w.last_q is not None and abs(f.q - w.last_q) > s.max_joint_speed * elapsed:
                self.trip(Fault.ENCODER_JUMP, i, fault_text(Fault.ENCODER_JUMP, ax, f.q - w.last_q))
                out.append((w.q, w.dq))
                continue
            # Frozen: the same raw position for frozen_cycles cycles while the reported velocity, integrated over
            # those cycles, says the joint should have moved by more than two encoder counts (the integral, not
            # the last velocity times the window: at a velocity reversal a joint rightly stays within a count).
            if f.raw_position == w.last_raw:
                w.same += 1
                w.implied += f.dq * self.period
            else:
                w.same, w.implied = 0, 0.0
            count = 2 * math.pi / (ax.counts_per_rev * ax.gear_ratio)
            if w.same >= s.frozen_cycles and abs(w.implied) > 2 * count:
                self.trip(Fault.FROZEN_ENCODER, i, fault_text(Fault.FROZEN_ENCODER, ax, w.same, f.dq))
            w.last_raw, w.last_q, w.q, w.dq = f.raw_position, f.q, f.q, f.dq
            w.last_q_t = self.t
            out.append((f.q, f.dq))
        for i, (ax, w) in enumerate(zip(self.axes, self.watch)):
            silence = self.now() - w.last_heartbeat if w.last_heartbeat is not None else 0.0
            if silence > s.heartbeat_timeout:
                self.trip(Fault.HEARTBEAT_LOST, i, fault_text(Fault.HEARTBEAT_LOST, ax, silence))
        return out

    def limit(self, tau: tuple[float, float]) -> tuple[float, float]:
        """The torque to command: zero when faulted; else clamped to tau_max and slew-limited to tau_rate_max."""
        out = []
        for i, (ax, w) in enumerate(zip(self.axes, self.watch)):
            if self.faulted:
                v = 0.0  # zero at once: a fault does not wait for the slew limit
            else:
                v = float(tau[i])
                if not math.isfinite(v):
                    self.trip(Fault.CONTROLLER_ERROR, i, fault_text(Fault.CONTROLLER_ERROR, ax, v))
                    v = 0.0
                else:
                    v = max(-ax.tau_max, min(ax.tau_max, v))
                    step = ax.tau_rate_max * self.period
                    v = max(w.tau - step, min(w.tau + step, v))
            w.tau = v
            out.append(v)
        return out[0], out[1]

    def summary(self) -> dict:
        c = self.counters
        return {"faults": [f.to_dict() for f in self.faults], "latched": self.latched.to_dict() if self.latched
                else None, "dropped_feedback": c.dropped_feedback, "malformed_frames": c.malformed_frames,
                "unknown_frames": c.unknown_frames, "emcy_frames": c.emcy_frames,
                "controller_waiting": c.controller_waiting}
