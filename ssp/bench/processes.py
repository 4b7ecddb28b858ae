"""`fivebar bench --section commands` and `--section campaign-memory`: what a user waits for at the command line,
each command whole in a fresh process (interpreter start, imports, work, output): `fivebar --help` and the
default `fivebar plan` (issue 27's targets: 0.3 s and 2 s), and a campaign's peak memory at n and 10 n runs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from fivebar.controller import tempdirs

HELP_TARGET_S = 0.3
PLAN_TARGET_S = 2.0


def _fivebar() -> list[str]:
    """The command as a user runs it: the console script beside this interpreter, else the module."""
    script = Path(sys.executable).with_name("fivebar")
    return [str(script)] if script.is_file() else [sys.executable, "-c", "from ssp.cli import main; main()"]


def time_command(args: list[str], cwd: Path | None = None) -> float:
    """Wall time of one `fivebar ARGS` in a fresh process; RuntimeError with its last line if it fails."""
    return time_command_cpu(args, cwd)[0]


def time_command_cpu(args: list[str], cwd: Path | None = None) -> tuple[float, float]:
    """(wall, CPU user + system) [s] of one `fivebar ARGS` in a fresh process (the CPU tells on a shared machine
    what the wall does not); RuntimeError with its last line if it fails."""
    import resource
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(_fivebar() + args, capture_output=True, text=True, cwd=cwd, timeout=600)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise RuntimeError(f"fivebar {' '.join(args)} exited {res.returncode}: {last}")
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def section_commands(quick: bool, build=None) -> dict:
    """`fivebar --help` and `fivebar plan` (the default request, its CSV, sidecar and PNG), alternated."""
    from fivebar.ssp.bench.table import _fmt, row, stats
    reps = 2 if quick else 5
    load0 = os.getloadavg()
    walls: dict[str, list[float]] = {"help": [], "plan": []}
    cpus: dict[str, list[float]] = {"help": [], "plan": []}
    d = tempdirs.new_dir("bench-plan")
    try:
        time_command(["--help"])  # warm-up: the page cache
        for _ in range(reps):
            for k, args in (("help", ["--help"]), ("plan", ["plan", "--out", str(d / "plan.csv")])):
                w, c = time_command_cpu(args, cwd=d)
                walls[k].append(w)
                cpus[k].append(c)
    finally:
        shutil.rmtree(d, ignore_errors=True)
    out = {k: stats(v) for k, v in walls.items()}
    out["cpu"] = {k: stats(v) for k, v in cpus.items()}
    out["loadavg_before"], out["loadavg_after"] = load0, os.getloadavg()
    out["rows"] = [row("fivebar --help, whole process [s]", _fmt(out["help"], " s"), "-", "-",
                       f"<= {HELP_TARGET_S:g} s", out["help"]["median"] <= HELP_TARGET_S),
                   row("fivebar plan (default request, CSV + sidecar + PNG), whole process [s]",
                       f"{_fmt(out['plan'], ' s')} (CPU {out['cpu']['plan']['median']:.2f} s)", "-", "-",
                       f"<= {PLAN_TARGET_S:g} s",
                       out["plan"]["median"] <= PLAN_TARGET_S)]
    print(f"commands: fivebar --help {out['help']['median']:.3f} s, fivebar plan {out['plan']['median']:.2f} s "
          f"(CPU {out['cpu']['plan']['median']:.2f} s; medians of {reps}); load average {load0[0]:.2f} before, "
          f"{out['loadavg_after'][0]:.2f} after "
          f"({os.cpu_count()} cores)")
    return out


# Linux keeps a process's peak RSS across execve: forked from a large process (the bench, pytest) the command
# would report its parent's size. A small interpreter forks it instead and reports its own child's rusage.
_LAUNCH = ("import os, subprocess, sys\n"
           "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)\n"
           "_, status, usage = os.wait4(p.pid, 0)\n"
           "print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)")


def peak_rss_mb(args: list[str], cwd: Path | None = None) -> tuple[float, float]:
    """(peak resident memory [MB], wall [s]) of one `fivebar ARGS` process (its own rusage)."""
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", _LAUNCH, *_fivebar(), *args], capture_output=True, text=True,
                         cwd=cwd, timeout=3600)
    wall = time.perf_counter() - t0
    try:
        rc, kb = (int(v) for v in res.stdout.strip().splitlines()[-1].split())
    except (IndexError, ValueError):
        raise RuntimeError(f"fivebar {' '.join(args)}: no rusage ({res.stderr.strip()[-300:]})") from None
    if rc != 0:
        raise RuntimeError(f"fivebar {' '.join(args)} exited {rc}: {res.stderr.strip()[-300:]}")
    return kb / 1024.0, wall  # ru_maxrss: KB on Linux


MEMORY_FLAT = 1.1  # peak RSS of 10x the runs within 10 % (a held row is ~1 KB: 10^4 runs would add ~10 MB)


def section_campaign_memory(quick: bool, build=None) -> dict:
    """`fivebar campaign --serial` (ekf, every perturbation, the plant's DP54 setting) at n and 10 n runs: the peak
    resident memory of the process, which streams its rows to runs.csv and holds one chunk's series at a time."""
    from fivebar.ssp.bench.table import row
    n = 20 if quick else 200
    d = tempdirs.new_dir("bench-memory")
    out: dict = {}
    try:
        for runs in (n, 10 * n):
            mb, wall = peak_rss_mb(["campaign", "--serial", "--runs", str(runs), "--estimators", "ekf", "--json",
                                    "--set", "plant.solver.tol=1e-8", "--set", "plant.solver.h_max=1e-3",
                                    "--out", str(d / f"c{runs}")], cwd=d)
            out[runs] = {"peak_rss_mb": mb, "wall_s": wall}
    finally:
        shutil.rmtree(d, ignore_errors=True)
    ratio = out[10 * n]["peak_rss_mb"] / out[n]["peak_rss_mb"]
    res = {"runs": [n, 10 * n], "peak_rss_mb": [out[n]["peak_rss_mb"], out[10 * n]["peak_rss_mb"]], "ratio": ratio}
    res["rows"] = [row(f"campaign memory: peak RSS of {10 * n} runs (alt: {n}), one process [MB]",
                       f"{out[10 * n]['peak_rss_mb']:.0f} MB", f"{out[n]['peak_rss_mb']:.0f} MB", f"{ratio:.3g}x",
                       f"flat (<= {MEMORY_FLAT:g}x)", ratio <= MEMORY_FLAT)]
    print(f"campaign-memory: {n} runs {out[n]['peak_rss_mb']:.0f} MB, {10 * n} runs "
          f"{out[10 * n]['peak_rss_mb']:.0f} MB ({ratio:.3g}x)")
    return res


__all__ = ["section_commands", "section_campaign_memory", "time_command", "time_command_cpu", "peak_rss_mb",
           "HELP_TARGET_S", "PLAN_TARGET_S", "MEMORY_FLAT"]
