"""The gateway cycle: read the joint encoders from the drives, step the controller, send the torques back.

One cycle k at t_k = k H (``Gateway.cycle``):
  1. clock.wait_until(t_k): lock-step: the simulated world moves the plant over [t_k-1, t_k) with the torque
     the drives apply; real time: sleep then spin to the deadline.
  2. protocol.begin_cycle(): CiA 402 sends SYNC; the drives answer with their TPDOs (ODrive: its estimates
     are already on the bus). Every frame that has arrived is dispatched (callbacks, never a blocking wait).
  3. supervisor checks the feedback (missing, NaN, range, jump, frozen, heartbeat, drive state).
  4. controller.do_step(t_k, H) with the measurements at t_k (an exception or a non-zero status is a fault).
  5. torque clamp + slew limit; zero on any fault; protocol.send_torques() or, while faulted, quick_stop().
  6. the recorder writes the cycle row; every frame was recorded as it crossed the bus.
The controller's tau_k is on the bus before t_k+1, so it drives the plant over [t_k, t_k+1): the timing of the
project's Gauss-Seidel co-simulation (design section 7).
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
from fivebar.controller.gateway.clock import LockStepClock, RealTimeClock, SimulatedClock
from fivebar.controller.gateway.config import GatewayConfig
from fivebar.controller.gateway.drives import DriveProtocol, StartupError, make_protocol
from fivebar.controller.gateway import rt
from fivebar.controller.gateway.recorder import Recorder
from fivebar.controller.gateway.ring import Ring
from fivebar.controller.gateway.injection import SIM_FAULTS, Injection, stall_refused
from fivebar.controller.gateway.sim_drives import SimWorld
from fivebar.controller.gateway import faults
from fivebar.controller.gateway.failing_controller import FailingController
from fivebar.controller.gateway.faults import Fault
from fivebar.controller.gateway.summary import RunSummary, summarize
from fivebar.controller.gateway.supervisor import Supervisor

log = logging.getLogger(__name__)

# The controller's status 6: "waiting for a measurement consistent with the reference start" (zero torque, not
# latched, retried each step; controller.python_controller.STATUS_WAITING). Every other non-zero status is a fault.
CONTROLLER_WAITING = 6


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
        if cfg.clock == "lockstep":
            if world is None:
                raise ValueError("a lock-step clock needs simulated drives (--sim)")
            self.clock: LockStepClock | RealTimeClock = LockStepClock(H, advance)
        elif cfg.clock == "simulated":
            if world is None:
                raise ValueError("the simulated clock needs simulated drives (--sim)")
            self.clock = SimulatedClock(H, cfg.spin, advance, capacity=stats_capacity)
        else:
            self.clock = RealTimeClock(H, cfg.spin, advance, capacity=stats_capacity)
        inner = inner_bus or open_bus(cfg.interface, cfg.channel, cfg.bitrate)
        self.bus = GatewayBus(inner, self.clock.now if cfg.clock != "realtime" else None)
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
        self._pumping = False
        self._stopped = False
        # per cycle: wall total, controller, plant, simulated drives, waiting for feedback [s]; a fixed-size ring
        self.cost = Ring(stats_capacity, 5)
        self._wait = 0.0
        # the lateness policy (real time, cyclic phase): held late cycles, the current and longest run of them
        self.max_late, self.max_consecutive_late = cfg.safety.late_budget(H)
        self.late_held = 0
        self.late_run = 0
        self.late_run_max = 0
        self.late_log: collections.deque = collections.deque(maxlen=late_log)  # (cycle, lateness s), the last ones
        self._last_cmd = (0.0, 0.0)
        # the controller's time: where its next step begins (it starts at cyclic time 0); cycles without fresh
        # feedback of both axes hold the last torque and do not step it, and the step after them covers the gap
        self.ctrl_t = 0.0
        self._saved: tuple[float, tuple[float, ...]] | None = None  # lock-step: (t, inputs) of the saved state's step
        self._last_ctrl: tuple[tuple[float, float], int] = ((0.0, 0.0), -1)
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
        # real time: the C cycle and its records, allocated now (not between the enable sequence and cycle 0)
        # (the simulated clock: the same C cycle on simulated time, its bus the drives in this process)
        try:
            if (why := pose_source_refused(cfg)) is not None:
                raise backends.BackendRefused(why)
            self.c_cycle = (ccycle.Prepared(self, stats_capacity)
                            if (cfg.clock == "realtime" and world is None) or cfg.clock == "simulated" else None)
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
        """Dispatch what has arrived; in real time, wait for the rest of this cycle's feedback until the window
        closes (lock-step: the simulated drives have already answered)."""
        self._drain()
        if not self.clock.realtime or self.world is not None:
            return
        deadline = self.clock.deadline(t_cycle) + self.cfg.feedback_window
        w0 = time.perf_counter()
        try:
            # block (select, microseconds), do not spin: a loop that spins most of its period gets throttled by
            # the kernel (sched_rt_runtime_us: SCHED_FIFO may take 95 % of a CPU), a stall of tens of ms
            while not self.proto.feedback_complete():
                remaining = deadline - self.clock.now()
                if remaining <= 0:
                    return
                msg = self.bus.recv(remaining)
                if msg is not None:
                    self.proto.dispatch(msg)
        finally:
            self._wait += time.perf_counter() - w0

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

    def cycle(self) -> None:
        """One lock-step control cycle at cyclic time t = (k_abs - k0) H (the real-time cyclic phase is the C
        cycle's: ``ccycle``, same steps, same checks)."""
        cfg, sup = self.cfg, self.sup
        if self.clock.realtime:
            raise RuntimeError("Gateway.cycle is the lock-step cycle; the real-time one runs in C (Gateway.run)")
        k = self.k_abs - self.k0
        t = k * cfg.period
        sup.begin(k, t)  # before the clock tick: frames drained in it belong to this cycle
        c0 = time.perf_counter()
        self._wait = 0.0
        p0 = self.world.step_time if self.world is not None else 0.0
        d0 = self.world.sim_time if self.world is not None else 0.0
        self._tick()  # the tick moves the simulated world, which is part of the cycle's cost
        for inj in self.injections:
            if t >= inj.t - 1e-12:
                if inj.kind == "send_fail":
                    self.bus.fail_sends = True
                elif inj.kind == "bus_off":
                    self.bus.bus_off = True
        if self.bus.state == can.BusState.ERROR:
            sup.trip(Fault.BUS_OFF, None, faults.BUS_OFF_TEXT)
        try:
            self.proto.begin_cycle()
            self._collect(self.k_abs * cfg.period)
        except can.CanError as exc:
            sup.trip(Fault.SEND_FAILED, None, faults.send_failed_text("SYNC", str(exc)))
        fb = self.proto.take_feedback()
        meas = sup.check_feedback(fb)
        tau_ctrl, status = (0.0, 0.0), -1
        ctrl_time = 0.0
        hold = not sup.faulted and not (fb[0].fresh and fb[1].fresh)
        if hold:  # the C cycle's rule (gw_cycle.c, step 5): never a step on a held reading
            self.fb_held += 1
            tau_ctrl, status = self._last_ctrl
        elif not sup.faulted:
            # contiguous communication points; after held cycles the gap is covered as gw_cycle.c's
            # controller_step covers it: the last step redone over the time its torque was held, from the state
            # saved before it, so that this step begins at t with the measurement taken at t; without a saved
            # state (before the first step, a controller that cannot save it: lock-step only) a longer step
            t_step, h, gap = self.ctrl_t, cfg.period, t - self.ctrl_t
            m = (meas[0][0], meas[1][0], meas[0][1], meas[1][1])
            try:
                s0 = time.perf_counter()
                status = 0
                if gap > 0.5 * cfg.period:
                    self.gaps["longest_s"] = max(self.gaps["longest_s"], gap)
                    if self._saved is not None:
                        self.controller.restore_state()
                        self.controller.set_measurements(*self._saved[1])
                        status = self.controller.do_step(self._saved[0], t - self._saved[0])
                        self.gaps["redone"] += 1
                        t_step = t
                    else:
                        h += gap
                        self.gaps["stretched"] += 1
                if status in (0, CONTROLLER_WAITING):
                    if self.controller.can_save_state:
                        self.controller.save_state()
                        self._saved = (t_step, m)
                    self.ctrl_t = t_step + h
                    self.controller.set_measurements(*m)
                    status = self.controller.do_step(t_step, h)
                ctrl_time = time.perf_counter() - s0
                tau_ctrl = self.controller.torques()
                if status == CONTROLLER_WAITING:
                    sup.counters.controller_waiting += 1  # not started yet: zero torque, not a fault
                elif status != 0:
                    sup.trip(Fault.CONTROLLER_ERROR, None, faults.controller_status_text(status))
            except Exception as exc:  # an FMU error must not end the loop: it is a fault like any other
                sup.trip(Fault.CONTROLLER_ERROR, None, f"{type(exc).__name__}: {exc}")
            self._last_ctrl = (tau_ctrl, status)
        tau_cmd = sup.limit(self._last_cmd if hold else tau_ctrl)
        payload: tuple = ("", "")
        try:
            if sup.faulted:
                self.proto.quick_stop(first=not self._was_faulted)
                payload = (0, 0)
            else:
                payload = self.proto.send_torques(tau_cmd)
        except can.CanError as exc:
            sup.trip(Fault.SEND_FAILED, None, faults.send_failed_text("torque command", str(exc)))
            tau_cmd = sup.limit(tau_cmd)
        self._was_faulted = sup.faulted
        self._last_cmd = tau_cmd
        lf = sup.latched
        self.recorder.cycle((k, t, meas[0][0], meas[1][0], meas[0][1], meas[1][1], int(fb[0].fresh),
                             int(fb[1].fresh), float(tau_ctrl[0]), float(tau_ctrl[1]), tau_cmd[0], tau_cmd[1],
                             payload[0], payload[1], fb[0].state, fb[1].state, status, int(sup.faulted),
                             lf.fault.value if lf else ""))
        self.judged.append(t, float(tau_ctrl[0]), float(tau_ctrl[1]), float(status))
        total = time.perf_counter() - c0
        plant_time = (self.world.step_time - p0) if self.world is not None else 0.0
        sim_time = (self.world.sim_time - d0) if self.world is not None else 0.0
        self.cost.append(total, ctrl_time, plant_time, sim_time, self._wait)
        self.cycles += 1
        self.k_abs += 1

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
                self._saved = None
                return n + 1
        raise StartupError("drives did not re-enable after the fault reset")

    def run(self, duration: float) -> None:
        """Cycles until ``duration`` of cyclic time; a safe stop on the way out, whatever happens."""
        n = int(round(duration / self.cfg.period))
        try:
            if self.c_cycle is not None:
                # the cyclic phase in C: deadlines, SYNC, feedback, supervision, the controller FMU, torques, the
                # lateness budget (a late cycle within it holds the last torque, beyond it the overrun latches)
                ccycle.run(self, n)
            else:
                for _ in range(n):
                    self.cycle()
        finally:
            if self.c_cycle is not None:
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
