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

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import can
import numpy as np

from controller import metrics
from controller.gateway import backends
from controller.gateway.bus import GatewayBus, open_bus
from controller.gateway.clock import LockStepClock, RealTimeClock
from controller.gateway.config import GatewayConfig
from controller.gateway.drives import DriveProtocol, StartupError, make_protocol
from controller.gateway.recorder import Recorder
from controller.gateway.sim_drives import Injection, SimWorld
from controller.gateway.supervisor import Fault, Supervisor

log = logging.getLogger(__name__)

# The controller's status 6: "waiting for a measurement consistent with the reference start" (zero torque, not
# latched, retried each step; controller.python_controller.STATUS_WAITING). Every other non-zero status is a fault.
CONTROLLER_WAITING = 6


@dataclass
class RunSummary:
    protocol: str
    clock: dict[str, Any]
    cycles: int
    startup_cycles: int
    faults: list[dict]
    latched: dict | None
    counters: dict[str, int]
    crossed: bool | None = None  # only with simulated drives (the plant's truth is known)
    modes: list[int] | None = None
    planned_modes: list[int] | None = None
    final_error_mm: float | None = None
    wall_time_s: float = 0.0
    cycle_cost_us: float | None = None  # median wall time of a cycle: gateway + controller + simulated world
    frame_log: str | None = None
    cycle_log: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class _FailingController(backends.ControllerAdapter):
    """Injected: the wrapped controller raises from time t on, as an FMU returning fmi2Error does."""

    def __init__(self, inner: backends.ControllerAdapter, t_fail: float) -> None:
        self.inner, self.t_fail = inner, t_fail

    def set_measurements(self, *a: float) -> None:
        self.inner.set_measurements(*a)

    def do_step(self, t: float, H: float) -> int:
        if t >= self.t_fail - 1e-12:
            raise RuntimeError(f"fmi2DoStep returned fmi2Error at t = {t:g} (injected)")
        return self.inner.do_step(t, H)

    def torques(self) -> tuple[float, float]:
        return self.inner.torques()

    def restart(self, t: float) -> None:
        self.inner.restart(t)

    def close(self) -> None:
        self.inner.close()


class Gateway:
    """One gateway: a configured bus, a protocol master, a controller, a supervisor, a clock and a recorder."""

    def __init__(self, cfg: GatewayConfig, controller: backends.ControllerAdapter, *, world: SimWorld | None = None,
                 injections: Sequence[Injection] = (), out_dir: Path | None = None,
                 inner_bus: can.BusABC | None = None, keep_in_memory: bool = True) -> None:
        self.cfg = cfg
        self.world = world
        self.injections = list(injections)
        H = cfg.period
        advance = world.advance_to if world is not None else None
        if cfg.clock == "lockstep":
            if world is None:
                raise ValueError("a lock-step clock needs simulated drives (--sim)")
            self.clock: LockStepClock | RealTimeClock = LockStepClock(H, advance)
        else:
            self.clock = RealTimeClock(H, cfg.spin, advance)
        inner = inner_bus or open_bus(cfg.interface, cfg.channel, cfg.bitrate)
        self.bus = GatewayBus(inner, self.clock.now if cfg.clock == "lockstep" else None)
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
        for inj in self.injections:
            if inj.kind == "controller_error":
                controller = _FailingController(controller, inj.t)
        self.controller = controller
        self.k_abs = 0  # clock cycles since start (startup included)
        self.k0: int | None = None  # clock cycle of cyclic time 0
        self.cycles = 0
        self._was_faulted = False
        self._pumping = False
        self._stopped = False
        self.cost: list[float] = []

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
        """Configure the drives and run the enable sequence cycle by cycle; returns the cycles it took."""
        notifier = None
        if self.cfg.clock == "realtime" and self.world is None:
            # real drives answer SDO requests asynchronously: let a notifier thread feed canopen meanwhile
            notifier = can.Notifier(self.bus, [_Dispatch(self.proto)], timeout=0.01)
        try:
            self._tick()
            self.proto.configure()
        finally:
            if notifier is not None:
                notifier.stop()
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
                return n + 1
        raise StartupError(f"{self.cfg.protocol}: drives not in torque mode after "
                           f"{self.cfg.safety.startup_timeout:g} s")

    def cycle(self) -> None:
        """One control cycle at cyclic time t = (k_abs - k0) H."""
        cfg, sup = self.cfg, self.sup
        k = self.k_abs - self.k0
        t = k * cfg.period
        c0 = time.perf_counter()
        p0 = self.world.step_time if self.world is not None else 0.0
        d0 = self.world.sim_time if self.world is not None else 0.0
        sup.begin(k, t)  # before the clock tick: frames drained in it belong to this cycle
        self._tick()
        for inj in self.injections:
            if t >= inj.t - 1e-12:
                if inj.kind == "send_fail":
                    self.bus.fail_sends = True
                elif inj.kind == "bus_off":
                    self.bus.bus_off = True
        if self.bus.state == can.BusState.ERROR:
            sup.trip(Fault.BUS_OFF, None, "CAN controller is bus-off")
        if self.clock.realtime and self.clock.lateness and self.clock.lateness[-1] > cfg.period:
            sup.trip(Fault.OVERRUN, None, f"cycle {k} started {self.clock.lateness[-1] * 1e3:.2f} ms late")
        try:
            self.proto.begin_cycle()
            self._collect(self.k_abs * cfg.period)
        except can.CanError as exc:
            sup.trip(Fault.SEND_FAILED, None, f"SYNC: {exc}")
        fb = self.proto.take_feedback()
        meas = sup.check_feedback(fb)
        tau_ctrl, status = (0.0, 0.0), -1
        ctrl_time = 0.0
        if not sup.faulted:
            try:
                self.controller.set_measurements(meas[0][0], meas[1][0], meas[0][1], meas[1][1])
                s0 = time.perf_counter()
                status = self.controller.do_step(t, cfg.period)
                ctrl_time = time.perf_counter() - s0
                tau_ctrl = self.controller.torques()
                if status == CONTROLLER_WAITING:
                    sup.counters.controller_waiting += 1  # not started yet: zero torque, not a fault
                elif status != 0:
                    sup.trip(Fault.CONTROLLER_ERROR, None, f"controller status {status}")
            except Exception as exc:  # an FMU error must not end the loop: it is a fault like any other
                sup.trip(Fault.CONTROLLER_ERROR, None, f"{type(exc).__name__}: {exc}")
        tau_cmd = sup.limit(tau_ctrl)
        payload: tuple = ("", "")
        try:
            if sup.faulted:
                self.proto.quick_stop(first=not self._was_faulted)
                payload = (0, 0)
            else:
                payload = self.proto.send_torques(tau_cmd)
        except can.CanError as exc:
            sup.trip(Fault.SEND_FAILED, None, f"torque command: {exc}")
            tau_cmd = sup.limit(tau_cmd)
        self._was_faulted = sup.faulted
        lf = sup.latched
        self.recorder.cycle((k, t, meas[0][0], meas[1][0], meas[0][1], meas[1][1], int(fb[0].fresh),
                             int(fb[1].fresh), float(tau_ctrl[0]), float(tau_ctrl[1]), tau_cmd[0], tau_cmd[1],
                             payload[0], payload[1], fb[0].state, fb[1].state, status, int(sup.faulted),
                             lf.fault.value if lf else ""))
        total = time.perf_counter() - c0
        plant_time = (self.world.step_time - p0) if self.world is not None else 0.0
        sim_time = (self.world.sim_time - d0) if self.world is not None else 0.0
        self.cost.append((total, ctrl_time, plant_time, sim_time))
        self.cycles += 1
        self.k_abs += 1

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
                return n + 1
        raise StartupError("drives did not re-enable after the fault reset")

    def run(self, duration: float) -> None:
        """Cycles until ``duration`` of cyclic time; a safe stop on the way out, whatever happens."""
        n = int(round(duration / self.cfg.period))
        try:
            for _ in range(n):
                self.cycle()
        finally:
            self.safe_stop()

    def safe_stop(self) -> None:
        """Best effort, in the cycle after the last one: zero torque and disable the drives; never raises."""
        if self._stopped:
            return
        self._stopped = True
        try:
            self.clock.wait_until(self.k_abs * self.cfg.period)
            self.k_abs += 1
            self.proto.safe_stop()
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
        import numpy as np

        s = self.sup.summary()
        out = RunSummary(protocol=self.cfg.protocol, clock=self.clock.stats(), cycles=self.cycles,
                         startup_cycles=self.k0 or 0, faults=s["faults"], latched=s["latched"],
                         counters={k: s[k] for k in ("dropped_feedback", "malformed_frames", "unknown_frames",
                                                      "emcy_frames", "controller_waiting")},
                         wall_time_s=wall, cycle_cost_us=float(np.median([c[0] for c in self.cost]) * 1e6) if self.cost else None,
                         frame_log=str(self.recorder.frame_log) if self.recorder.frame_log else None,
                         cycle_log=str(self.recorder.cycle_log) if self.recorder.cycle_log else None)
        if self.world is not None:
            out.modes = assembly_modes([row[3] for row in self.world.truth])
            tr = self.world.truth[-1]
            ref = self.cfg.controller.get("params", {}).get("ref.file")
            try:
                from controller.reference_player import ReferencePlayer
                from controller.python_controller import DEFAULT_REF_FILE

                player = ReferencePlayer(ref or DEFAULT_REF_FILE)
                goal, _, _ = player.last()
                out.final_error_mm = float(np.hypot(tr[1] - goal[0], tr[2] - goal[1]) * 1e3)
                planned = [int(player.meta["initial_assembly_mode"])] + [
                    int(c["assembly_mode_after"]) for c in player.meta.get("crossings", [])]
                out.planned_modes = planned
                out.crossed = (out.modes == planned and out.final_error_mm < 0.1 and not self.sup.faults)
            except (KeyError, FileNotFoundError) as exc:
                out.extra["crossed_unknown"] = str(exc)
        return out


class _Dispatch(can.Listener):
    def __init__(self, proto: DriveProtocol) -> None:
        self.proto = proto

    def on_message_received(self, msg: can.Message) -> None:
        self.proto.dispatch(msg)


def assembly_modes(kappa: Sequence[float]) -> list[int]:
    """The sequence of assembly modes sign(kappa) visited (controller.metrics.mode_sequence)."""
    return list(metrics.mode_sequence(np.asarray(kappa, dtype=float))[0])


def build(cfg: GatewayConfig, sim: bool, injections: Sequence[Injection] = (), out_dir: Path | None = None,
          seed: int = 0, keep_in_memory: bool = True) -> Gateway:
    """A gateway from a configuration: controller by name, simulated drives on the virtual bus if ``sim``."""
    controller = backends.make_controller(cfg.controller)
    world = None
    if sim:
        if cfg.interface != "virtual":
            cfg = cfg.with_(interface="virtual")
        plant = backends.make_plant({**cfg.plant, "ref_file": cfg.controller.get("params", {}).get("ref.file")})
        world = SimWorld(cfg, plant, injections, seed)
    return Gateway(cfg, controller, world=world, injections=injections, out_dir=out_dir,
                   keep_in_memory=keep_in_memory)


def run(cfg: GatewayConfig, *, sim: bool, duration: float | None = None, injections: Sequence[Injection] = (),
        out_dir: Path | None = None, seed: int = 0, keep_in_memory: bool = True) -> tuple[RunSummary, Gateway]:
    """Build, start, run for ``duration`` (default: the configuration's), close; the summary and the gateway
    (its recorder keeps the rows and frames in memory unless ``keep_in_memory`` is False)."""
    gw = build(cfg, sim, injections, out_dir, seed, keep_in_memory)
    t0 = time.perf_counter()
    try:
        gw.start()
        gw.run(duration if duration is not None else cfg.duration)
    finally:
        gw.safe_stop()  # also when the start failed half-way (no-op if run() already stopped)
        gw.close()
    return gw.summary(time.perf_counter() - t0), gw
