"""The supervisor's state between the C cycle's runs: the fault latch that only an explicit ``reset()`` clears,
the record of every fault, the watchdogs' counts and the heartbeat stamps of the start-up, the counters.

The checks themselves (plausibility and range of the feedback, feedback and heartbeat watchdogs, torque clamp
and slew limit) are the C cycle's, its one supervisor (fmu_src/gateway/gw_supervise.c; ``ccycle`` hands this
state to it and takes it back, ``ccycle_records`` words its faults). Every fault, from any source, latches; while
latched the commanded torque is zero and the protocol sends its quick stop (CiA 402 controlword 0x0002, ODrive
zero torque + IDLE) in the same cycle it is detected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fivebar.controller.gateway.config import Axis, Safety
from fivebar.controller.gateway.faults import Fault, FaultEvent


@dataclass
class _AxisWatch:
    missed: int = 0
    same: int = 0
    implied: float = 0.0  # motion [rad] the reported velocity implies while the raw position stayed the same
    last_raw: int | float | None = None
    last_q: float | None = None
    last_q_t: float = 0.0  # the cyclic time of last_q
    t_sample: float = math.nan  # when the reading held in q was sampled, on the clock (the C cycle's t_sample)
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
    """Latches faults (start-up, safe stop, and the C cycle's, absorbed after each run), keeps the watchdogs'
    state between runs."""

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

    def summary(self) -> dict:
        c = self.counters
        return {"faults": [f.to_dict() for f in self.faults], "latched": self.latched.to_dict() if self.latched
                else None, "dropped_feedback": c.dropped_feedback, "malformed_frames": c.malformed_frames,
                "unknown_frames": c.unknown_frames, "emcy_frames": c.emcy_frames,
                "controller_waiting": c.controller_waiting}
