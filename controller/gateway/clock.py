"""Clocks of the gateway loop: lock-step for simulation (simulated time, no sleeping, bit-reproducible) and real
time for hardware (sleep until close to the deadline, then spin; lateness and overrun statistics)."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np


class LockStepClock:
    """Simulated time: ``wait_until(t)`` sets the time and lets the simulated world advance to it."""

    realtime = False

    def __init__(self, period: float, advance: Callable[[float], None] | None = None) -> None:
        self.period = period
        self.advance = advance
        self.t = 0.0
        self.overruns = 0

    def now(self) -> float:
        return self.t

    def deadline(self, t: float) -> float:
        return t

    def wait_until(self, t: float) -> None:
        self.t = t
        if self.advance is not None:
            self.advance(t)

    def stats(self) -> dict[str, float]:
        return {"clock": "lockstep", "overruns": 0}


class RealTimeClock:
    """Wall time from ``time.perf_counter``: sleep until ``spin`` seconds before a deadline, then busy-wait.

    A cycle that starts more than one period after its deadline is an overrun; the schedule then slips by the
    lateness (the missed deadlines are skipped, never caught up with a burst of back-to-back cycles, which
    would put a burst of SYNCs on the bus). Cycle times stay k H: the cycle count, not the wall clock.
    """

    realtime = True

    def __init__(self, period: float, spin: float = 0.0003, advance: Callable[[float], None] | None = None) -> None:
        self.period = period
        self.spin = spin
        self.advance = advance
        self.t0 = time.perf_counter()
        self.t = 0.0
        self.slip = 0.0  # s the schedule has slipped through overruns
        self.lateness: list[float] = []
        self.overruns = 0

    def now(self) -> float:
        return time.perf_counter() - self.t0

    def deadline(self, t: float) -> float:
        """The wall time (on ``now``'s scale) at which cycle time t is due."""
        return t + self.slip

    def wait_until(self, t: float) -> None:
        target = t + self.slip
        remaining = target - self.now()
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while self.now() < target:
            pass
        late = self.now() - target
        self.lateness.append(late)
        if late > self.period:
            self.overruns += 1
            self.slip += late
        self.t = t
        if self.advance is not None:
            self.advance(t)

    def stats(self) -> dict[str, float]:
        lat = np.asarray(self.lateness) if self.lateness else np.zeros(1)
        return {"clock": "realtime", "overruns": self.overruns, "cycles": len(self.lateness),
                "overrun_rate": self.overruns / max(1, len(self.lateness)),
                "lateness_p50_us": float(np.percentile(lat, 50) * 1e6),
                "lateness_p99_us": float(np.percentile(lat, 99) * 1e6),
                "lateness_max_us": float(lat.max() * 1e6)}
