"""The gateway: configuration, start-up, the cyclic phase in C, the safe stop.

Python keeps what is not periodic: the bus, the protocol master's SDO/NMT configuration and enable sequence
(``Gateway.start``), the safe stop, the words of every fault and the summary. The cyclic phase is one cycle on
every clock, the C cycle (fmu_src/gateway/gw_cycle.c through ``ccycle``); one cycle k at t_k = k H:
  1. wait for the deadline (real time: sleep then spin; simulated clocks: the time is set to it, and the drives
     simulated in this process move the plant over [t_k-1, t_k) with the torque they apply, inside the C cycle's
     bus hooks);
  2. dispatch what arrived; CiA 402 sends SYNC, the drives answer with their TPDOs (ODrive: its estimates are
     already on the bus);
  3. the supervisor's checks (missing, NaN, range, jump, frozen, heartbeat, drive state);
  4. the controller's step at t_k with the measurements at t_k (a non-zero status other than 6 "waiting" is a
     fault); cycles without fresh feedback of both axes hold the last torque, the step after them covers the gap;
  5. torque clamp + slew limit, zero on any fault; the torques or, while faulted, the quick stop;
  6. one record row; every frame in the frame log.
The controller's tau_k is on the bus before t_k+1, so it drives the plant over [t_k, t_k+1): the timing of the
project's Gauss-Seidel co-simulation (design section 7). Clocks: "lockstep" and "simulated" are the simulated
clock (lock-step: no injected delay, bit-reproducible; "simulated" takes injected stalls), "realtime" the wall
clock with the drives elsewhere (real ones, or ``drive_sim``'s process).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import can
import numpy as np

from fivebar.controller.gateway import backends, ccycle, ccycle_records
from fivebar.controller.gateway.bus import GatewayBus, open_bus
from fivebar.controller.gateway.clock import RealTimeClock, SimulatedClock
from fivebar.controller.gateway.config import GatewayConfig
from fivebar.controller.gateway.drives import DriveProtocol, StartupError, make_protocol
from fivebar.controller.gateway import rt
from fivebar.controller.gateway.recorder import Recorder
from fivebar.controller.gateway.ring import Ring
from fivebar.controller.gateway.injection import SIM_FAULTS, Injection, stall_refused
from fivebar.controller.gateway.sim_drives import SimWorld
from fivebar.controller.gateway.failing_controller import FailingController
from fivebar.controller.gateway.summary import RunSummary, summarize
from fivebar.controller.gateway.supervisor import Supervisor

log = logging.getLogger(__name__)


def pose_source_refused(cfg: GatewayConfig) -> str | None:
    """Why the gateway cannot run the controller's est.pose_source, or None: it feeds the controller the encoders
    (q11_meas, q21_meas, dq11_meas, dq21_meas) and wires no external pose and no camera, so a controller told to
    estimate from them (1 external, 2 fused) would run on inputs nobody sets."""
    from fivebar.controller.pose_sources import FROM_ENCODERS, POSE_SOURCE_CODES

    v = cfg.controller.get("params", {}).get("est.pose_source", FROM_ENCODERS)
    try:
        code = int(v)
    except (TypeError, ValueError):
        return None  # not a number: the controller refuses it in its own words
    if code == FROM_ENCODERS or code not in POSE_SOURCE_CODES:
        return None
    return (f"controller.params: est.pose_source = {code} estimates from {POSE_SOURCE_CODES[code]}, which the "
            f"gateway does not wire (it feeds the encoders only): use est.pose_source = {FROM_ENCODERS}")


class Gateway:
    """One gateway: a configured bus, a protocol master, a controller, a supervisor, a clock and a recorder."""

    def __init__(self, cfg: GatewayConfig, controller: backends.ControllerAdapter, *, world: SimWorld | None = None,
                 injections: Sequence[Injection] = (), out_dir: Path | None = None,
                 inner_bus: can.BusABC | None = None, keep_in_memory: bool = True,
                 stats_capacity: int = 1 << 16, late_log: int = 256) -> None:
        self.cfg = cfg
        self.world = world
        self.injections = list(injections)
        H = cfg.period
        advance = world.advance_to if world is not None else None
        if cfg.clock in ("lockstep", "simulated"):
            # the C cycle on simulated time, the drives in this process; lock-step: nothing injected moves the
            # time on (every wait arrives at its deadline: a run is bit-reproducible)
            if world is None:
                raise ValueError(f"the {cfg.clock} clock needs simulated drives (--sim)")
            self.clock: RealTimeClock = SimulatedClock(H, cfg.spin, advance, capacity=stats_capacity,
                                                       name=cfg.clock)
        elif world is not None:
            raise ValueError("on the real-time clock the simulated drives run out of process (loop.run)")
        else:
            self.clock = RealTimeClock(H, cfg.spin, advance, capacity=stats_capacity)
        inner = inner_bus or open_bus(cfg.interface, cfg.channel, cfg.bitrate)
        self.bus = GatewayBus(inner, self.clock.now if world is not None else None)
        if world is not None:  # simulated drives answer inside each send (one thread, in order)
            self.bus.after_send = self._pump
        self.recorder = Recorder(out_dir / cfg.cycle_log if out_dir else None,
                                 out_dir / cfg.frame_log if out_dir else None, keep_in_memory)
        self.bus.on_tx.append(self.recorder.on_frame)
        self.bus.on_rx.append(self.recorder.on_frame)
        self.sup = Supervisor(cfg.axes, cfg.safety, H)
        self.proto: DriveProtocol = make_protocol(cfg, self.bus, self.sup)
        self.proto.now = self.clock.now
        self.sup.now = self.clock.now
        if (why := stall_refused(self.injections, cfg.clock)) is not None:
            raise ValueError(why)
        for inj in self.injections:
            if inj.kind == "controller_error":
                controller = FailingController(controller, inj.t)
        self.controller = controller
        self.k_abs = 0  # clock cycles since start (startup included)
        self.k0: int | None = None  # clock cycle of cyclic time 0
        self.cycles = 0
        self._was_faulted = False
        self._pumping = False  # the start-up's and the safe stop's sends (Python) pump the simulated drives
        self._stopped = False
        # per cycle: wall total, controller, plant, simulated drives, waiting for feedback [s]; a fixed-size ring
        self.cost = Ring(stats_capacity, 5)
        # the lateness policy (real time, cyclic phase): held late cycles, the current and longest run of them
        self.max_late, self.max_consecutive_late = cfg.safety.late_budget(H)
        self.late_held = 0
        self.late_run = 0
        self.late_run_max = 0
        self.late_log: collections.deque = collections.deque(maxlen=late_log)  # (cycle, lateness s), the last ones
        self._last_cmd = (0.0, 0.0)
        # the controller's time: where its next step begins (it starts at cyclic time 0); cycles without fresh
        # feedback of both axes hold the last torque and do not step it, and the step after them covers the gap
        # (gw_cycle.c controller_step)
        self.ctrl_t = 0.0
        self.fb_held = 0  # cycles held for want of feedback
        self.gaps = {"redone": 0, "stretched": 0, "longest_s": 0.0}  # steps that covered such a gap
        self.slip_origin: float | None = None  # real time: the clock's slip when the cyclic phase began
        self.frames_lost = 0  # real time: frames the C cycle's frame log overwrote before they were read
        self.rows_lost = 0  # real time: cycle rows its record overwrote before they were read
        self.tx_errors = 0  # real time: frames the transport dropped (a full socket buffer)
        self.granted: dict[str, str] = {}
        self.truth: np.ndarray | None = None  # the plant's record (simulated drives), set by run()
        self.truth_dropped = 0  # steps the plant's record dropped (a run longer than it holds: no verdict)
        # the plant's time minus the cyclic time at one instant: out of process the plant starts when both power
        # stages are on, the cyclic phase when the gateway has seen it and handed over (ODrive: up to a
        # heartbeat period later); the verdict compares pose and reference at the same instant
        self.truth_shift = 0.0
        self.judged = Ring(stats_capacity, 4)  # (t, tau_ctrl1, tau_ctrl2, status) per cycle: what the verdict needs
        # (t, age1, age2) per cycle: the age [s] of each joint reading at the cycle's time (the C cycle's
        # GW_R_AGE1/2: its deadline minus when the drive sampled it; NaN before the first reading)
        self.meas_age = Ring(stats_capacity, 3)
        # the C cycle and its records, allocated now (not between the enable sequence and cycle 0); on the
        # simulated clocks its bus is the drives in this process (ccycle's hooks)
        try:
            if (why := pose_source_refused(cfg)) is not None:
                raise backends.BackendRefused(why)
            self.c_cycle = ccycle.Prepared(self, stats_capacity)
        except BaseException:
            self.close()  # the bus, the recorder, the controller and the world made so far
            raise

    # -- lock-step plumbing ---------------------------------------------------------------------------------
    def _pump(self) -> None:
        """After each send in lock-step: the simulated drives answer, the gateway dispatches what arrived."""
        if self._pumping:
            return
        self._pumping = True
        try:
            self.world.pump()
            self._drain()
        finally:
            self._pumping = False

    def _drain(self) -> None:
        for msg in self.bus.pending():
            self.proto.dispatch(msg)

    def _collect(self, t_cycle: float) -> None:
        """Dispatch what has arrived; with the drives elsewhere, wait for the rest of this cycle's feedback until
        the window closes (simulated drives in this process have already answered). Start-up and safe stop only:
        the cyclic phase is the C cycle's."""
        self._drain()
        if self.world is not None:
            return
        deadline = self.clock.deadline(t_cycle) + self.cfg.feedback_window
        # block (select, microseconds), do not spin: a loop that spins most of its period gets throttled by
        # the kernel (sched_rt_runtime_us: SCHED_FIFO may take 95 % of a CPU), a stall of tens of ms
        while not self.proto.feedback_complete():
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                return
            msg = self.bus.recv(remaining)
            if msg is not None:
                self.proto.dispatch(msg)

    def _tick(self) -> float:
        t = self.k_abs * self.cfg.period
        self.clock.wait_until(t)
        self._drain()
        return t

    # -- phases ---------------------------------------------------------------------------------------------
    def start(self) -> int:
        """Configure the drives and run the enable sequence cycle by cycle; returns the cycles it took. Start-up
        cycles are outside the lateness policy (the clock counts them apart). One thread owns the bus: SDO
        replies are read by the waiting SDO client itself (``DriveProtocol`` pumps the bus), no notifier."""
        if self.clock.realtime:
            self.clock.cyclic = False
        self._tick()
        self.proto.configure()
        if self.clock.realtime:  # the SDO exchange took wall time: re-phase, never burst to catch up
            self.k_abs = max(self.k_abs, math.ceil((self.clock.now() - self.clock.slip) / self.cfg.period))
        n_max = max(1, round(self.cfg.safety.startup_timeout / self.cfg.period))
        for n in range(n_max):
            self.k_abs += 1
            t = self._tick()
            self.proto.begin_cycle()
            self._collect(t)
            if self.proto.enable_step():
                self.k_abs += 1  # the next tick is cyclic time 0
                self.k0 = self.k_abs
                if self.world is not None:
                    self.world.start_plant(self.k_abs * self.cfg.period)
                for i in range(2):
                    self.sup.heartbeat(i, self.clock.now())
                if self.clock.realtime:
                    self.clock.cyclic = True
                return n + 1
        state = self.proto.startup_state()
        raise StartupError(f"{self.cfg.protocol}: drives not in torque mode after "
                           f"{self.cfg.safety.startup_timeout:g} s" + (f" ({state})" if state else ""))

    def advance(self, n: int) -> None:
        """``n`` cyclic cycles of the C cycle, no safe stop after them (the session goes on: more cycles, a
        reset): a part of a session, its records read into the rings, the recorder and the supervisor at once."""
        ccycle.run(self, n)
        ccycle_records.absorb(self)

    def late_stats(self) -> dict[str, Any]:
        return {"held": self.late_held, "longest_run": self.late_run_max, "max_late_s": self.max_late,
                "max_consecutive_late": self.max_consecutive_late,
                "last": [(int(c), float(v)) for c, v in list(self.late_log)[-10:]]}

    def reset_faults(self) -> int:
        """Explicit reset: clear the latch, reset the drives, run the enable sequence again, and restart the
        controller at the next cycle's time (a fresh instance: its estimator starts from the measurements, its
        latches are clear, and its communication points are contiguous again; its reference time goes on)."""
        self._stopped = False
        self.sup.reset()
        self._was_faulted = False
        self.proto.fault_reset()
        n_max = max(1, round(self.cfg.safety.startup_timeout / self.cfg.period))
        for n in range(n_max):
            self.k_abs += 1
            t = self._tick()
            self.proto.begin_cycle()
            self._collect(t)
            if self.proto.enable_step():
                self.k_abs += 1
                for i in range(2):
                    self.sup.heartbeat(i, self.clock.now())
                self.controller.restart((self.k_abs - self.k0) * self.cfg.period)
                self.ctrl_t = (self.k_abs - self.k0) * self.cfg.period
                return n + 1
        raise StartupError("drives did not re-enable after the fault reset")

    def run(self, duration: float) -> None:
        """Cycles until ``duration`` of cyclic time; a safe stop on the way out, whatever happens."""
        n = int(round(duration / self.cfg.period))
        try:
            # the cyclic phase in C on every clock: deadlines, SYNC, feedback, supervision, the controller,
            # torques, the lateness budget (a late cycle within it holds the last torque, beyond it the overrun
            # latches)
            ccycle.run(self, n)
        finally:
            self.recorder.hold()  # the safe stop's frames go to the log after the cycle's last ones
            self.safe_stop()
            held = self.recorder.release()
            ccycle_records.absorb(self)  # the rest of the C records into rings, recorder and faults: after the stop
            for msg in held:
                self.recorder.on_frame(msg)

    def safe_stop(self) -> None:
        """Best effort, from the cycle after the last one: zero torque and the protocol's quick stop; then, cycle
        by cycle (SYNC, feedback), wait for the drives' stop reaction to finish (their quick-stop ramp runs) for
        at most ``safety.stop_timeout``, and disable them. Never raises."""
        if self._stopped:
            return
        self._stopped = True
        if self.clock.realtime:
            self.clock.cyclic = False  # the stop's ticks are outside the lateness policy and statistics
        try:
            self.clock.wait_until(self.k_abs * self.cfg.period)
            self.k_abs += 1
            self.proto.safe_stop()
            for _ in range(max(1, round(self.cfg.safety.stop_timeout / self.cfg.period))):
                if self.proto.stop_done():
                    break
                t = self._tick()
                self.k_abs += 1
                self.proto.begin_cycle()
                self._collect(t)
            self.proto.disable()
        except Exception as exc:
            log.warning("safe stop: %s", exc)

    def close(self) -> None:
        self.recorder.close()
        try:
            self.controller.close()
        finally:
            self.bus.shutdown()
            if self.world is not None:
                self.world.close()

    def summary(self, wall: float = 0.0) -> RunSummary:
        """The run's summary: counts, faults, lateness and, with simulated drives, its verdict (``summary``)."""
        return summarize(self, wall)


def build(cfg: GatewayConfig, sim: bool, injections: Sequence[Injection] = (), out_dir: Path | None = None,
          seed: int = 0, keep_in_memory: bool = True, **kw: Any) -> Gateway:
    """A gateway from a configuration: controller by name; with ``sim`` on the lock-step clock, simulated drives
    in this process on the virtual bus (without ``sim``, or on the real-time clock, the drives are elsewhere:
    real ones, or ``drive_sim.DriveSimProcess``)."""
    controller = backends.make_controller(cfg.controller)
    world = None
    if sim and cfg.clock in ("lockstep", "simulated"):
        if cfg.interface != "virtual":
            cfg = cfg.with_(interface="virtual")
        plant = backends.make_plant({**cfg.plant, "ref_file": cfg.controller.get("params", {}).get("ref.file")})
        world = SimWorld(cfg, plant, injections, seed)
    return Gateway(cfg, controller, world=world, injections=injections, out_dir=out_dir,
                   keep_in_memory=keep_in_memory, **kw)


def run(cfg: GatewayConfig, *, sim: bool, duration: float | None = None, injections: Sequence[Injection] = (),
        out_dir: Path | None = None, seed: int = 0, keep_in_memory: bool = True,
        announce: Callable[[str], None] | None = None, **kw: Any) -> tuple[RunSummary, Gateway]:
    """Build, start, run for ``duration`` (default: the configuration's), close; the summary and the gateway
    (its recorder keeps the rows and frames in memory unless ``keep_in_memory`` is False).

    Real time with ``sim``: the simulated drives run in their own process (``drive_sim``) behind a bus that
    crosses processes; the gateway asks for SCHED_FIFO, its CPU and mlockall (``loop.rt_priority``, ``loop.cpu``,
    ``loop.lock_memory``; what was granted goes to ``announce`` and into the summary) and gives them back after."""
    from fivebar.controller.gateway import drive_sim

    sim_proc = None
    chan_dir = None
    drives = "real drives" if not sim else "simulated, in process (lock-step, virtual bus)"
    if sim and cfg.clock == "realtime":
        import tempfile

        chan_dir = tempfile.TemporaryDirectory(prefix="fivebar-bus-")
        cfg = drive_sim.cross_process_bus(cfg, chan_dir.name)
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
        sim_proc = drive_sim.DriveSimProcess(cfg, [i for i in injections if i.kind in SIM_FAULTS], seed,
                                             cpu=cpus[0] if cfg.cpu is not None and len(cpus) > 1 else None)
        sim_proc.start()
        drives = f"simulated, out of process (pid {sim_proc.pid}) over {cfg.interface} {cfg.channel}"
        if announce:
            announce(f"drives: {drives}; {sim_proc.ready_line}")
    granted: dict[str, str] = {}
    try:
        gw = build(cfg, sim, [i for i in injections if sim_proc is None or i.kind not in SIM_FAULTS], out_dir,
                   seed, keep_in_memory, **kw)
        if cfg.clock == "realtime":
            granted = rt.acquire(cfg.rt_priority, cfg.cpu, cfg.lock_memory)
            gw.granted = granted
            if announce:
                announce(rt.describe(granted))
        t0 = time.perf_counter()
        try:
            # the collector off from before the start: a collection of this process's heap takes tens of ms
            with rt.no_gc() if cfg.clock == "realtime" else contextlib.nullcontext():
                gw.start()
                gw.run(duration if duration is not None else cfg.duration)
        finally:
            gw.safe_stop()  # also when the start failed half-way (no-op if run() already stopped)
            wall = time.perf_counter() - t0
            rt.release(granted)
            gw.close()
    finally:
        if sim_proc is not None:
            truth = sim_proc.stop()
            log.info("drive simulator: %s", sim_proc.stderr.strip()[-2000:])
            sim_proc.tmp.cleanup()
            if truth is not None and "gw" in locals():
                gw.truth = truth
                gw.truth_dropped = int(sim_proc.stats.get("truth_dropped", 0))
                origin = sim_proc.stats.get("plant_origin")
                if origin is not None and gw.k0 is not None and gw.slip_origin is not None:
                    gw.truth_shift = gw.clock.t0 + gw.k0 * cfg.period + gw.slip_origin - origin
        if chan_dir is not None:
            chan_dir.cleanup()
    summary = gw.summary(wall)
    summary.drives = drives
    if sim_proc is not None:
        summary.extra["drive_sim"] = sim_proc.stats  # the simulator's own view: SYNC gaps, its handling times
    return summary, gw
