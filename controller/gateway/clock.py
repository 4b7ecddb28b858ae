"""Clocks of the gateway: real time for hardware (sleep until close to the deadline, then spin; lateness and
overrun statistics) and the same policy on simulated time (no sleeping: lock-step, bit-reproducible; injected
delays move it on). The cyclic phase runs in C on either (``ccycle``); these serve its start-up and safe stop and
keep its statistics."""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from fivebar.controller.gateway.ring import Ring


class RealTimeClock:
    """Wall time from ``time.perf_counter``: absolute deadlines t0 + t + slip; sleep until ``spin`` seconds before
    one, then busy-wait the rest (the sleep's wake-up jitter is absorbed by the spin).

    A cycle that starts more than one period after its deadline is late; the schedule then slips by the whole
    periods it missed (they are skipped, never caught up with a burst of back-to-back cycles, which would put a
    burst of SYNCs on the bus; the grid keeps its phase). Cycle times stay k H: the cycle count, not the wall clock.
    Lateness is kept in a fixed-size ring (``capacity`` cycles) for the statistics of the cyclic phase only;
    start-up cycles (``cyclic`` False: SDO configuration, enable sequence) are counted apart.
    """

    realtime = True

    def __init__(self, period: float, spin: float = 0.0003, advance: Callable[[float], None] | None = None,
                 capacity: int = 1 << 16) -> None:
        self.period = period
        self.spin = spin
        self.advance = advance
        self.t0 = time.perf_counter()
        self.t = 0.0
        self.slip = 0.0  # s the schedule has slipped through late cycles
        self.lateness = Ring(capacity)  # cyclic phase
        self.last_late = 0.0
        self.late = 0  # cyclic cycles that started more than one period late
        self.cyclic = True  # the gateway clears it for its start-up phase
        self.startup_cycles = 0
        self.startup_late = 0
        self.startup_max = 0.0

    def now(self) -> float:
        return time.perf_counter() - self.t0

    def deadline(self, t: float) -> float:
        """The wall time (on ``now``'s scale) at which cycle time t is due."""
        return t + self.slip

    def _arrive(self, target: float) -> float:
        """Sleep, then spin, to ``target``; the time it arrived."""
        remaining = target - self.now()
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        now = self.now()
        while now < target:
            now = self.now()
        return now

    def wait_until(self, t: float) -> None:
        target = t + self.slip
        late = self._arrive(target) - target
        self.last_late = late
        if self.cyclic:
            self.lateness.append(late)
        else:
            self.startup_cycles += 1
            self.startup_max = max(self.startup_max, late)
        if late > self.period:
            if self.cyclic:
                self.late += 1
            else:
                self.startup_late += 1
            # skip the missed deadlines, whole periods only: the grid keeps its phase (the SYNC stays regular,
            # drives that send on their own clock keep landing at the same point of the cycle)
            self.slip += math.floor(late / self.period + 1e-9) * self.period  # as gw_cycle.c
        self.t = t
        if self.advance is not None:
            self.advance(self._world_time(t))

    def _world_time(self, t: float) -> float:
        return t

    @property
    def overruns(self) -> int:
        return self.late

    def stats(self) -> dict[str, float]:
        lat = self.lateness.column() if len(self.lateness) else np.zeros(1)
        n = self.lateness.count
        return {"clock": "realtime", "overruns": self.late, "cycles": n,
                "overrun_rate": self.late / max(1, n),
                "lateness_p50_us": float(np.percentile(lat, 50) * 1e6),
                "lateness_p99_us": float(np.percentile(lat, 99) * 1e6),
                "lateness_max_us": float(max(self.lateness.max[0], 0.0) * 1e6) if n else 0.0,
                "startup_cycles": self.startup_cycles, "startup_late": self.startup_late,
                "startup_lateness_max_us": self.startup_max * 1e6}


class SimulatedClock(RealTimeClock):
    """The real-time clock's policy (deadlines, lateness, slip by whole periods) on simulated time: lock-step
    simulation, and the tests of the real-time cycle's logic, which the host's timing cannot change. A wait sets
    the time to its deadline (never back): with nothing injected every wait arrives at its deadline (lock-step);
    ``delay`` moves it on (the cost of a slow step, a stall: injected); while the C cycle runs, the time is its
    ``sim_now`` (``cycle``). The simulated world advances to the time itself (slip included: the plant does not
    wait for a late gateway). ``name``: the configured clock its statistics report (lockstep, simulated)."""

    def __init__(self, period: float, spin: float = 0.0003, advance: Callable[[float], None] | None = None,
                 capacity: int = 1 << 16, name: str = "simulated") -> None:
        super().__init__(period, spin, advance, capacity)
        self.name = name
        self.t0 = 0.0
        self.sim = 0.0
        self.cycle = None  # the C cycle's structure while it runs on this clock (ccycle.run)

    def now(self) -> float:
        return self.cycle.sim_now if self.cycle is not None else self.sim

    def delay(self, seconds: float) -> None:
        """The time moves on by ``seconds`` (whoever runs now took that long)."""
        if self.cycle is not None:
            self.cycle.sim_now += seconds
        else:
            self.sim += seconds

    def _arrive(self, target: float) -> float:
        self.sim = max(self.sim, target)
        return self.sim

    def _world_time(self, t: float) -> float:
        return self.sim

    def stats(self) -> dict[str, float]:
        return {**super().stats(), "clock": self.name}
