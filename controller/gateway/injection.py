"""The fault-injection vocabulary: ``KIND[@T][:ARG][/AXIS]`` (``--inject``), which kinds the simulated drives
play (``SIM_FAULTS``) and which the gateway plays on itself (``GATEWAY_FAULTS``), and the per-drive evaluation of
the injections against the plant's time (``DriveFaults``). No I/O: the simulated drives, the world, the drive
simulator's process, the C cycle's driver and the command line all read it."""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Sequence

SIM_FAULTS = ("drop", "drop_burst", "frozen", "nan", "range", "drive_fault", "emcy", "heartbeat_loss", "reboot",
              "malformed", "unknown_id", "sim_stall")
GATEWAY_FAULTS = ("send_fail", "bus_off", "controller_error", "stall")
# a process held up ARG s (default 0.02) at T, as a host that deschedules it: the gateway's cycle (stall) or the
# drive simulator's process (sim_stall); real time only (the lock-step clock has no wall time to lose)
STALLS = ("stall", "sim_stall")
STALL_DEFAULT = 0.02  # s


def stall_refused(injections: Sequence["Injection"], clock: str) -> str | None:
    """Why these injections cannot run on this clock (a stall on the lock-step clock), or None."""
    kinds = sorted({i.kind for i in injections if i.kind in STALLS})
    if kinds and clock == "lockstep":
        return (f"--inject {'/'.join(kinds)}: a real-time injection (the lock-step clock has no wall time to lose); "
                "add --realtime")
    return None
FAULTS = SIM_FAULTS + GATEWAY_FAULTS


@dataclass(frozen=True)
class Injection:
    """One injected fault: ``kind`` from FAULTS, from cyclic time ``t`` [s], on ``axis`` (0 or 1), with ``arg``
    (drop: probability; drop_burst, malformed, unknown_id: number of frames; stall, sim_stall: seconds)."""

    kind: str
    t: float = 0.0
    axis: int = 0
    arg: float | None = None

    @staticmethod
    def parse(text: str) -> "Injection":
        """``KIND[@T][:ARG][/AXIS]``, e.g. ``drop:0.1``, ``drop_burst@0.5:5``, ``reboot@1.0/2``."""
        s, axis = text, 0
        if "/" in s:
            s, a = s.rsplit("/", 1)
            axis = int(a) - 1
        arg = None
        if ":" in s:
            s, a = s.split(":", 1)
            arg = float(a)
        t = 0.0
        if "@" in s:
            s, a = s.split("@", 1)
            t = float(a)
        if s not in FAULTS:
            raise ValueError(f"--inject {text}: unknown fault {s!r} (known: {', '.join(FAULTS)})")
        if axis not in (0, 1):
            raise ValueError(f"--inject {text}: axis must be 1 or 2")
        return Injection(s, t, axis, arg)


class DriveFaults:
    """The injections that apply to one simulated drive, evaluated against the plant time."""

    def __init__(self, injections: Sequence[Injection], axis: int, seed: int) -> None:
        self.inj = [i for i in injections if i.axis == axis and i.kind in SIM_FAULTS]
        self.rng = random.Random(seed * 1000 + axis)
        self.counts: dict[str, int] = {}
        self.fired: set[str] = set()

    def active(self, kind: str, t: float | None) -> Injection | None:
        if t is None:
            return None
        for i in self.inj:
            if i.kind == kind and t >= i.t - 1e-12:
                return i
        return None

    def once(self, kind: str, t: float | None) -> bool:
        """True the first time ``kind`` is active."""
        if kind not in self.fired and self.active(kind, t):
            self.fired.add(kind)
            return True
        return False

    def budget(self, kind: str, t: float | None, default: int) -> bool:
        """True for the first ``arg`` (or ``default``) calls while ``kind`` is active."""
        i = self.active(kind, t)
        if i is None:
            return False
        n = self.counts.get(kind, 0)
        if n >= int(i.arg if i.arg is not None else default):
            return False
        self.counts[kind] = n + 1
        return True

    def drop(self, t: float | None) -> bool:
        i = self.active("drop", t)
        dropped = i is not None and self.rng.random() < (i.arg if i.arg is not None else 0.1)
        return dropped or self.budget("drop_burst", t, 5)
