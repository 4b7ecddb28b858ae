"""`fivebar bench --section commands`: what a user waits for at the command line, each command whole in a fresh
process (interpreter start, imports, work, output): `fivebar --help` and the default `fivebar plan` (issue 27's
targets: 0.3 s and 2 s)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HELP_TARGET_S = 0.3
PLAN_TARGET_S = 2.0


def _fivebar() -> list[str]:
    """The command as a user runs it: the console script beside this interpreter, else the module."""
    script = Path(sys.executable).with_name("fivebar")
    return [str(script)] if script.is_file() else [sys.executable, "-c", "from ssp.cli import main; main()"]


def time_command(args: list[str], cwd: Path | None = None) -> float:
    """Wall time of one `fivebar ARGS` in a fresh process; RuntimeError with its last line if it fails."""
    t0 = time.perf_counter()
    res = subprocess.run(_fivebar() + args, capture_output=True, text=True, cwd=cwd, timeout=600)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise RuntimeError(f"fivebar {' '.join(args)} exited {res.returncode}: {last}")
    return wall


def section_commands(quick: bool, build=None) -> dict:
    """`fivebar --help` and `fivebar plan` (the default request, its CSV, sidecar and PNG), alternated."""
    from ssp.bench_compare import _fmt, row, stats
    reps = 2 if quick else 5
    load0 = os.getloadavg()
    walls: dict[str, list[float]] = {"help": [], "plan": []}
    d = Path(tempfile.mkdtemp(prefix="fivebar-bench-plan-"))
    try:
        time_command(["--help"])  # warm-up: the page cache
        for _ in range(reps):
            walls["help"].append(time_command(["--help"]))
            walls["plan"].append(time_command(["plan", "--out", str(d / "plan.csv")], cwd=d))
    finally:
        shutil.rmtree(d, ignore_errors=True)
    out = {k: stats(v) for k, v in walls.items()}
    out["loadavg_before"], out["loadavg_after"] = load0, os.getloadavg()
    out["rows"] = [row("fivebar --help, whole process [s]", _fmt(out["help"], " s"), "-", "-",
                       f"<= {HELP_TARGET_S:g} s", out["help"]["median"] <= HELP_TARGET_S),
                   row("fivebar plan (default request, CSV + sidecar + PNG), whole process [s]",
                       _fmt(out["plan"], " s"), "-", "-", f"<= {PLAN_TARGET_S:g} s",
                       out["plan"]["median"] <= PLAN_TARGET_S)]
    print(f"commands: fivebar --help {out['help']['median']:.3f} s, fivebar plan {out['plan']['median']:.2f} s "
          f"(medians of {reps}); load average {load0[0]:.2f} before, {out['loadavg_after'][0]:.2f} after "
          f"({os.cpu_count()} cores)")
    return out


__all__ = ["section_commands", "time_command", "HELP_TARGET_S", "PLAN_TARGET_S"]
