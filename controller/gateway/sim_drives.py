"""The simulated world: one plant (``backends.PlantBackend``) and its two simulated drives (``sim_cia402``,
``sim_odrive``) on python-can's virtual bus, with the injected faults (``injection``).

``SimWorld`` owns the plant and the drives. In lock-step nothing runs in a thread: ``pump()`` lets every drive
handle the frames waiting on its bus (the gateway bus calls it after each send), ``advance_to(t)`` moves the
plant to t with the torques the drives apply and lets them send what is due (heartbeats, ODrive estimates).
The plant starts moving when the gateway starts its cyclic phase (``start_plant``); before that, during NMT,
SDO configuration and the enable sequence, it rests where it was put.
"""


from __future__ import annotations

import time
from typing import Sequence

import can

from fivebar.controller.gateway.backends import PlantBackend
from fivebar.controller.gateway.config import GatewayConfig
from fivebar.controller.gateway.injection import DriveFaults, Injection
from fivebar.controller.gateway.ring import Ring
from fivebar.controller.gateway.sim_cia402 import SimCia402Drive
from fivebar.controller.gateway.sim_odrive import SimOdrive


class SimWorld:
    """The plant and the simulated drives of both axes, advanced in lock-step."""

    def __init__(self, cfg: GatewayConfig, plant: PlantBackend, injections: Sequence[Injection] = (),
                 seed: int = 0, bus: can.BusABC | None = None, auto_start: bool = False,
                 truth_capacity: int = 1 << 18) -> None:
        self.cfg = cfg
        self.plant = plant
        self.H = cfg.period
        self.t_abs = 0.0
        self.k_start: int | None = None
        self.k_plant = 0
        self.t_start: float | None = None  # wall-clock mode (advance_wall): the wall time of plant time 0
        self.t_plant = 0.0
        self.step_time = 0.0  # wall time spent in the plant backend (benchmarks)
        self.sim_time = 0.0  # wall time spent in the simulated drives (benchmarks)
        self._joints = plant.joints()
        # one bus endpoint for all simulated drives (a drive never needs another drive's frames; one endpoint
        # halves the copies the virtual bus makes). Out of process (drive_sim) the bus is the cross-process one
        # and the plant starts by itself when both power stages are on (``auto_start``): nobody else knows when.
        self.bus = bus if bus is not None else can.Bus(interface="virtual", channel=cfg.channel,
                                                       preserve_timestamps=True)
        self.auto_start = auto_start
        self.record = True  # keep the plant's truth, one row per step (the verdict needs the whole run)
        cls = SimCia402Drive if cfg.protocol == "cia402" else SimOdrive
        self.drives = [cls(ax, i, cfg, self, DriveFaults(injections, i, seed)) for i, ax in enumerate(cfg.axes)]
        # (t, x, y, kappa, assembly mode, tau1, tau2) per plant step, in a fixed-size ring: memory stays flat over
        # a session of any length; a verdict on a run longer than it holds is refused (``truth.dropped``)
        self.truth = Ring(truth_capacity, 7)
        self._record()

    @property
    def plant_started(self) -> bool:
        return self.k_start is not None

    @property
    def plant_time(self) -> float | None:
        if self.k_start is None:
            return None
        return self.t_plant if self.t_start is not None else self.k_plant * self.H

    def tick(self) -> int:
        """The current tick index (t_abs / H): timers count ticks, so they never drift."""
        return round(self.t_abs / self.H)

    def joint(self, i: int) -> tuple[float, float]:
        q11, q21, dq11, dq21 = self._joints
        return (q11, dq11) if i == 0 else (q21, dq21)

    def start_plant(self, t_abs: float) -> None:
        """The gateway starts its cyclic phase: plant time 0 is now."""
        self.k_start = round(t_abs / self.H)

    def _record(self) -> None:
        if not self.record:
            return
        tr = self.plant.truth()
        tau = [d.applied_joint_torque() for d in self.drives] if hasattr(self, "drives") else [0.0, 0.0]
        self.truth.append(self.plant_time or 0.0, tr["x"], tr["y"], tr["kappa"], tr["assembly_mode"], *tau)

    def _hold_torque(self, tau) -> None:
        self.truth.set_last(5, tau[0])
        self.truth.set_last(6, tau[1])

    def pump(self) -> None:
        """Every drive handles every frame waiting on its bus (and what they send in reply, until quiet)."""
        s0 = time.perf_counter()
        self._pump()
        self.sim_time += time.perf_counter() - s0

    def _pump(self) -> None:
        busy = True
        q = getattr(self.bus, "queue", None)  # the virtual bus: skip the costly empty poll
        while busy:
            busy = False
            while (q is None or not q.empty()) and (msg := self.bus.recv(0.0)) is not None:
                busy = True
                self.handle(msg)

    def handle(self, msg: can.Message) -> None:
        """One frame from the bus, to every drive."""
        for d in self.drives:
            d.handle(msg)

    def advance_to(self, t_abs: float) -> None:
        """Move the plant to t_abs with the torques the drives apply, then let the drives send what is due."""
        self.pump()
        self.t_abs = t_abs
        if self.k_start is None and self.auto_start and all(d.power_on() for d in self.drives):
            self.start_plant(t_abs)
        if self.k_start is not None:
            target = round(t_abs / self.H) - self.k_start
            while self.k_plant < target:
                tau = [d.applied_joint_torque() for d in self.drives]
                if self.record:
                    self._hold_torque(tau)  # the torque held over the coming step
                s0 = time.perf_counter()
                self.plant.set_torques(tau[0], tau[1])
                self._step_sampling(self.k_plant * self.H)
                self.step_time += time.perf_counter() - s0
                self.k_plant += 1
                self._joints = self.plant.joints()
                self._record()
        s0 = time.perf_counter()
        for d in self.drives:
            d.on_time(t_abs)
        self.sim_time += time.perf_counter() - s0

    def _step_sampling(self, t: float) -> None:
        """One plant step [t, t + H), split where a drive samples its joint on its own clock (``sample_lead`` s
        before the tick: an ODrive's encoder estimate): the drive keeps the joint as it was then."""
        end = t + self.H
        leads = sorted({d.sample_lead for d in self.drives if 0.0 < getattr(d, "sample_lead", 0.0) < self.H},
                       reverse=True)  # the earliest sampling instant first
        for lead in leads:
            h = end - lead - t
            if h > 0.0:
                self.plant.do_step(t, h)
                t += h
            joints = self.plant.joints()
            for d in self.drives:
                if getattr(d, "sample_lead", 0.0) == lead:
                    d.sample((joints[d.index], joints[2 + d.index]), self.t_abs_of(end - lead))
        self.plant.do_step(t, end - t)

    def t_abs_of(self, t_plant: float) -> float:
        """The drives' clock time of a plant time (lock-step: the plant started at tick k_start)."""
        return self.k_start * self.H + t_plant

    def advance_wall(self, t_abs: float) -> None:
        """Out of process, on the wall clock: the plant follows time exactly, from where it is to t_abs with the
        torques in force now (called before every frame is handled and at every tick of the drives' clock: a
        torque takes effect the moment its frame lands, a position is sampled the moment it is sent)."""
        self.t_abs = t_abs
        if self.k_start is None and self.auto_start and all(d.power_on() for d in self.drives):
            self.start_plant(t_abs)
            self.t_start = t_abs
        if self.t_start is None:
            return
        dt = t_abs - self.t_start - self.t_plant
        while dt > 1e-7:
            # a drive that quick-stops closes its own velocity loop at its own rate, whatever this process's
            # latency: then the plant goes in steps of at most one period, each with the braking torque of its
            # start (else the torques in force hold over the whole interval, as a real drive holds its target)
            h = min(dt, self.H) if any(getattr(d, "qs", None) is not None for d in self.drives) else dt
            tau = [d.applied_joint_torque() for d in self.drives]
            if self.record:
                self._hold_torque(tau)
            s0 = time.perf_counter()
            self.plant.set_torques(tau[0], tau[1])
            self.plant.do_step(self.t_plant, h)
            self.step_time += time.perf_counter() - s0
            self.t_plant += h
            dt -= h
            self._joints = self.plant.joints()
            self._record()

    def on_time(self, t_abs: float) -> None:
        """The drives' clock ticked: heartbeats, estimates, watchdogs (wall-clock mode)."""
        self.advance_wall(t_abs)
        for d in self.drives:
            d.on_time(t_abs)

    def close(self) -> None:
        self.bus.shutdown()
        self.plant.close()
