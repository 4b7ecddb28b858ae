"""What the operating system grants a real-time loop: SCHED_FIFO, CPU affinity, locked memory; the garbage
collector kept out of the cycle.

``acquire(priority, cpu, lock_memory)`` asks for each and reports what was granted (the start-up line of
``fivebar hil --realtime``); nothing here is required: a process that is refused keeps running with the normal
scheduler, and the line says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from contextlib import contextmanager
from typing import Iterator

MCL_CURRENT, MCL_FUTURE = 1, 2


def _mlockall() -> str | None:
    """None on success, else the reason."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError as exc:
        return str(exc)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        return os.strerror(ctypes.get_errno())
    return None


def munlockall() -> None:
    try:
        ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").munlockall()
    except OSError:
        pass


def acquire(priority: int = 0, cpu: int | None = None, lock_memory: bool = False) -> dict[str, str]:
    """Ask for SCHED_FIFO at ``priority`` (0: do not ask), pinning to ``cpu`` (None: do not pin; -1: the last
    CPU this process may use), and mlockall. Returns {what: "granted" | "refused (reason)" | "not requested"}."""
    out: dict[str, str] = {}
    if priority > 0 and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            out["SCHED_FIFO"] = f"granted (priority {priority})"
        except OSError as exc:
            out["SCHED_FIFO"] = f"refused ({exc.strerror})"
    else:
        out["SCHED_FIFO"] = "not requested"
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        allowed = sorted(os.sched_getaffinity(0))
        c = allowed[-1] if cpu < 0 else cpu
        try:
            os.sched_setaffinity(0, {c})
            out["affinity"] = f"granted (CPU {c} of {allowed})"
        except OSError as exc:
            out["affinity"] = f"refused (CPU {c}: {exc.strerror})"
    else:
        out["affinity"] = "not requested"
    if lock_memory:
        err = _mlockall()
        out["mlockall"] = "granted" if err is None else f"refused ({err})"
    else:
        out["mlockall"] = "not requested"
    return out


def release(granted: dict[str, str]) -> None:
    """Back to the normal scheduler, all CPUs, unlocked memory (after a run, in a process that goes on)."""
    if granted.get("SCHED_FIFO", "").startswith("granted"):
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
    if granted.get("affinity", "").startswith("granted"):
        try:
            os.sched_setaffinity(0, range(os.cpu_count() or 1))
        except OSError:
            pass
    if granted.get("mlockall", "").startswith("granted"):
        munlockall()


def describe(granted: dict[str, str]) -> str:
    return "real-time: " + ", ".join(f"{k} {v}" for k, v in granted.items())


@contextmanager
def no_gc() -> Iterator[None]:
    """The cycle without the garbage collector: what exists is frozen (never scanned again), collection is off;
    on the way out both are undone. The cycle allocates only short-lived objects freed by reference counting."""
    was = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was:
            gc.enable()
