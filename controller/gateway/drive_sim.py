"""The simulated drives in their own process, as real drives are: ``SimWorld`` (plant + two drives of one
protocol) on its own wall clock, reached only over a CAN bus that crosses processes (SocketCAN vcan where the
kernel has it, else ``udp_loopback``, this package's python-can interface over 127.0.0.1).

The process answers frames as they arrive (SDO, NMT, SYNC -> TPDOs, RPDOs, ODrive commands) and, every
period of its own clock, sends what is due (heartbeats, ODrive estimates). The plant follows the wall clock
exactly (``SimWorld.advance_wall``): it is stepped up to the present before every frame is handled and at every
tick, so a torque acts from the moment its frame lands and a position is the plant's at the moment it is sent. Its plant starts when both power stages are on; the drives' own watchdogs
(``safety.drive_watchdog``) switch the torque off when the gateway goes silent. On SIGTERM it writes the
plant's truth (time, x, y, kappa, mode, applied joint torques) to ``--truth`` and exits.

``DriveSimProcess`` starts one from the gateway side:

    with DriveSimProcess(cfg, injections) as sim:       # cfg.interface / channel: the shared bus
        ... run a gateway on cfg ...
    truth = sim.truth                                   # after the context: the plant's record
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from fivebar.controller.gateway import rt
from fivebar.controller.gateway.config import GatewayConfig
from fivebar.controller.gateway.injection import STALL_DEFAULT, Injection
from fivebar.controller.gateway.sim_drives import SimWorld

READY = "drive_sim ready"
STATS = "drive_sim stats "


def vcan_available(channel: str = "vcan0") -> bool:
    """A SocketCAN vcan interface of that name exists (then it is the cross-process bus)."""
    return Path(f"/sys/class/net/{channel}").exists() and sys.platform.startswith("linux")


def cross_process_bus(cfg: GatewayConfig, channel_dir: str | Path) -> GatewayConfig:
    """The configuration with a bus that both processes reach: socketcan vcan0 if present, else udp_loopback."""
    if vcan_available():
        return cfg.with_(interface="socketcan", channel="vcan0")
    return cfg.with_(interface="udp_loopback", channel=str(channel_dir))


def serve(cfg: GatewayConfig, injections: Sequence[Injection], seed: int, truth_path: Path | None,
          cpu: int | None, priority: int, poll: float = 0.0) -> int:
    """The simulator's loop, until SIGTERM (or its parent dies)."""
    import can

    from fivebar.controller.gateway import backends

    stop = False

    def on_term(signum, frame):  # noqa: ARG001
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    granted = rt.acquire(priority, cpu, lock_memory=False)
    plant = backends.make_plant({**cfg.plant, "ref_file": cfg.controller.get("params", {}).get("ref.file")})
    kw = {"bitrate": cfg.bitrate} if cfg.interface == "socketcan" else {}
    bus = can.Bus(interface=cfg.interface, channel=cfg.channel, **kw)
    world = SimWorld(cfg, plant, injections, seed, bus=bus, auto_start=True)
    parent = os.getppid()
    print(f"{READY} ({rt.describe(granted)})", flush=True)
    H = cfg.period
    t0 = time.perf_counter()
    k = 0
    next_check = 0
    poll_until = 0.0
    stats = {"handle_max": 0.0, "syncs": 0, "last_sync": 0.0, "sync_gaps": 0, "sync_gap_max": 0.0,
             "tick_pairs": 0, "last_tick": 0.0}
    # injected: this process held up once (a host that deschedules it), on the plant's time
    stall = next((i for i in injections if i.kind == "sim_stall"), None)
    gc.collect()
    gc.freeze()
    gc.disable()  # a collection of this heap stalls the drives for tens of ms: reference counting only
    try:
        while not stop:
            now = time.perf_counter() - t0
            due = k * H
            if now >= due:
                if stall is not None and world.plant_time is not None and world.plant_time >= stall.t - 1e-12:
                    until = time.perf_counter() + (stall.arg if stall.arg is not None else STALL_DEFAULT)
                    stall = None
                    while time.perf_counter() < until:  # deaf and silent meanwhile; the plant catches up after
                        pass
                    continue
                world.on_time(now)  # the plant follows the wall clock; heartbeats, estimates, watchdogs
                if now - stats["last_tick"] < 0.5 * H:
                    stats["tick_pairs"] += 1  # a tick right after another: this process was held up
                stats["last_tick"] = now
                k = max(k + 1, int(now / H))
                if k >= next_check:
                    next_check = k + int(round(1.0 / H))
                    if os.getppid() != parent:  # orphaned: the gateway is gone (its drives stay watchdogged)
                        break
                continue
            # after a frame, poll (do not sleep) for ``poll`` s: the gateway's next frames of this cycle (the
            # RPDOs after a SYNC) then find this process awake (waking a sleeping receiver costs its sender
            # ~30-40 us in the kernel on this host). Off by default: a SCHED_FIFO process that spins most of
            # its period is throttled by the kernel (sched_rt_runtime_us), a stall of up to 50 ms.
            msg = bus.recv(0.0 if now < poll_until else due - now)
            if msg is not None:
                r0 = time.perf_counter()
                world.advance_wall(r0 - t0)  # the torques so far act until this frame lands
                world.handle(msg)
                r1 = time.perf_counter()
                poll_until = r1 - t0 + poll
                if r1 - r0 > stats["handle_max"]:
                    stats["handle_max"] = r1 - r0
                if msg.arbitration_id == cfg.sync_id:
                    gap = r0 - t0 - stats["last_sync"]
                    stats["last_sync"] = r0 - t0
                    if gap > 2 * H and stats["syncs"]:
                        stats["sync_gaps"] += 1
                        stats["sync_gap_max"] = max(stats["sync_gap_max"], gap)
                    stats["syncs"] += 1
    finally:
        if truth_path is not None:
            tmp = truth_path.with_suffix(".tmp.npy")
            np.save(tmp, world.truth.values())
            os.replace(tmp, truth_path)
        stats["truth_dropped"] = world.truth.dropped
        stats["plant_start_t"] = world.k_start * H if world.k_start is not None else None
        # plant time 0 on CLOCK_MONOTONIC (time.perf_counter: one clock for every process of this machine), for
        # the verdict to put the plant's record on the gateway's cyclic time
        stats["plant_origin"] = t0 + world.t_start if world.t_start is not None else None
        stats["last_sync_tick"] = max((getattr(d, "last_sync", None) or 0) for d in world.drives)
        stats["faults"] = [f"0x{code:04X}" for d in world.drives
                           if (code := getattr(d, "error_code", None) or getattr(d, "error", 0))]
        stats["watchdog_delay"] = [getattr(d, "watchdog_delay", None) for d in world.drives]
        stats["quick_stop_started"] = [getattr(d, "quick_stop_started", None) for d in world.drives]
        stats["states"] = [str(getattr(d.state, "value", d.state)) for d in world.drives]
        print(STATS + json.dumps(stats), file=sys.stderr, flush=True)
        world.close()
    return 0


class DriveSimProcess:
    """A drive-simulator process for ``cfg`` (its bus must cross processes: ``cross_process_bus``)."""

    def __init__(self, cfg: GatewayConfig, injections: Sequence[Injection] = (), seed: int = 0,
                 cpu: int | None = 0, priority: int | None = None, start_timeout: float = 30.0) -> None:
        self.cfg, self.injections, self.seed = cfg, list(injections), seed
        self.cpu = cpu
        self.priority = cfg.rt_priority if priority is None else priority
        self.start_timeout = start_timeout
        self.tmp = tempfile.TemporaryDirectory(prefix="fivebar-drive-sim-")
        self.truth_path = Path(self.tmp.name) / "truth.npy"
        self.proc: subprocess.Popen | None = None
        self.truth: np.ndarray | None = None
        self.ready_line = ""
        self.stderr = ""
        self._stopped = False
        self.stats: dict = {}  # what the simulator reported on exit (SYNC gaps, last SYNC, drive error codes)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def start(self) -> "DriveSimProcess":
        spec = Path(self.tmp.name) / "spec.pickle"
        spec.write_bytes(pickle.dumps({"cfg": self.cfg, "injections": self.injections, "seed": self.seed}))
        cmd = [sys.executable, "-m", "fivebar.controller.gateway.drive_sim", "--spec", str(spec), "--truth",
               str(self.truth_path), "--priority", str(self.priority)]
        if self.cpu is not None:
            cmd += ["--cpu", str(self.cpu)]
        # stderr to a file, never a pipe: a chatty simulator must not block on a full pipe mid-run
        self._err_path = Path(self.tmp.name) / "stderr.txt"
        self._err = open(self._err_path, "w")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._err, text=True)
        # the first line says the bus is bound; anything else (a traceback) is an error
        t_end = time.monotonic() + self.start_timeout
        line = ""
        while time.monotonic() < t_end:
            line = self.proc.stdout.readline()
            if line or self.proc.poll() is not None:
                break
        if not line.startswith(READY):
            self.stop()
            err = self.stderr
            raise RuntimeError(f"drive simulator did not start: {line.strip()} {err.strip()[-2000:]}")
        self.ready_line = line.strip()
        return self

    def stop(self, timeout: float = 10.0) -> np.ndarray | None:
        """SIGTERM, wait, read the truth (None if the process left none)."""
        if self.proc is None or self._stopped:
            return self.truth
        self._stopped = True
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._err.close()
        self.stderr = self._err_path.read_text()
        for line in self.stderr.splitlines():
            if line.startswith(STATS):
                self.stats = json.loads(line[len(STATS):])
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        if self.truth is None and self.truth_path.is_file():
            self.truth = np.load(self.truth_path)
        return self.truth

    def __enter__(self) -> "DriveSimProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.tmp.cleanup()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fivebar.controller.gateway.drive_sim", description=__doc__.split("\n")[0])
    ap.add_argument("--spec", required=True, help="pickle of {cfg, injections, seed} (written by DriveSimProcess)")
    ap.add_argument("--truth", help="where to write the plant's truth (.npy) on exit")
    ap.add_argument("--cpu", type=int, help="pin to this CPU")
    ap.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority (0: normal scheduler)")
    a = ap.parse_args(argv)
    spec = pickle.loads(Path(a.spec).read_bytes())
    return serve(spec["cfg"], spec["injections"], spec["seed"], Path(a.truth) if a.truth else None, a.cpu,
                 a.priority)


if __name__ == "__main__":
    sys.exit(main())
