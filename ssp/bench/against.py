"""The planner and `fivebar plan` of this tree against another commit's, alternated run by run on the same
interpreter: `python -m fivebar.ssp.bench.against REF [--robots=-1,12,...] [--command-runs N]` (REF: a commit, a
branch; the repository of this tree). The other tree is `git archive REF` in a temporary folder, put first on
PYTHONPATH through a ``fivebar/`` folder of links to its plant, controller, ssp and build_scripts.

Prints, per robot of the seeded sweep (ssp.bench.planner.sweep; -1 the default one-way request): pl.plan's wall
and CPU in a fresh interpreter for both trees and the largest difference of their nodes (x, v, a, the knots);
then the default `fivebar plan` whole process (CSV, sidecar, schedule, PNG), wall and CPU (the child's rusage),
with the medians. What issue 27's before/after rows in docs/performance.md were measured with."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fivebar.controller import tempdirs

ROOT = Path(__file__).resolve().parents[2]

_CHILD = r"""
import json, sys, time
import numpy as np
from fivebar.controller import planner as pl
from fivebar.ssp.bench.planner import sweep
i = int(sys.argv[1])
r = sweep()[i] if i >= 0 else None
t, c = time.perf_counter(), time.process_time()
try:
    if r is None:
        traj = pl.plan("dextar_like", *pl.default_request("dextar_like"))
    else:
        traj = pl.plan(r.p, r.start, r.goal, pl.DEFAULT_WORKING_MODES)
    np.save(sys.argv[2], np.column_stack((traj.knots, traj.x, traj.v, traj.a)))
    ok = True
except pl.PlanningError:
    ok = False
print(json.dumps({"s": time.perf_counter() - t, "cpu": time.process_time() - c, "ok": ok}))
"""


def other_tree(ref: str, into: Path) -> Path:
    """`git archive REF` under `into`, and the PYTHONPATH entry that imports it as ``fivebar``."""
    src, pkg = into / "src", into / "pkg" / "fivebar"
    src.mkdir(parents=True)
    pkg.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    for d in ("plant", "controller", "ssp", "build_scripts"):
        (pkg / d).symlink_to(src / d)
    return pkg.parent


def _env(path: Path | None) -> dict:
    env = dict(os.environ)
    if path is not None:
        env["PYTHONPATH"] = str(path) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _timed(cmd: list[str], env: dict, cwd: Path) -> tuple[float, float, str]:
    """(wall, user + system CPU of the child from the children's rusage, its stdout); RuntimeError if it fails."""
    import resource
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:3])} ... exited {p.returncode}: {p.stderr.strip()[-300:]}")
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), p.stdout


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fivebar.ssp.bench.against", description=__doc__.split("\n\n")[0])
    ap.add_argument("ref", help="the other commit or branch (e.g. main)")
    ap.add_argument("--robots", default="-1," + ",".join(str(i) for i in range(24)),
                    help="sweep robots, comma separated (-1: the default request); default all and -1")
    ap.add_argument("--command-runs", type=int, default=5, help="alternated runs of the default fivebar plan")
    a = ap.parse_args(argv)
    work = tempdirs.new_dir("against")
    try:
        trees = {"other": other_tree(a.ref, work / "other"), "this": None}
        rows: dict[str, list] = {"other": [], "this": []}
        for i in (int(v) for v in a.robots.split(",") if v.strip()):
            res = {}
            for name, path in trees.items():
                f = work / f"{name}_{i}.npy"
                _, _, out = _timed([sys.executable, "-c", _CHILD, str(i), str(f)], _env(path), work)
                res[name] = json.loads(out.strip().splitlines()[-1])
                rows[name].append(res[name])
            diff = "-"
            if res["other"]["ok"] and res["this"]["ok"]:
                b, n = np.load(work / f"other_{i}.npy"), np.load(work / f"this_{i}.npy")
                diff = f"{np.abs(b - n).max():.2g}" if b.shape == n.shape else "different node count"
            print(f"robot {i:2d}: {a.ref} {res['other']['s']:.2f} s ({res['other']['cpu']:.2f} CPU), this "
                  f"{res['this']['s']:.2f} s ({res['this']['cpu']:.2f} CPU), max |nodes - nodes| {diff}, load "
                  f"{os.getloadavg()[0]:.2f}", flush=True)
        label = {"other": a.ref, "this": "this tree"}
        for name in trees:
            ok = [r for r in rows[name] if r["ok"]]
            if ok:
                s, c = [r["s"] for r in ok], [r["cpu"] for r in ok]
                print(f"pl.plan, {label[name]}: wall median {statistics.median(s):.2f} s, max {max(s):.2f} s; CPU "
                      f"median {statistics.median(c):.2f} s, max {max(c):.2f} s ({len(ok)}/{len(rows[name])} planned)")
        cmd = [sys.executable, "-c", "import sys; from fivebar.ssp.cli import main; sys.exit(main())", "plan",
               "--out", str(work / "plan.csv")]
        runs: dict[str, list] = {"other": [], "this": []}
        for _ in range(a.command_runs):
            for name, path in trees.items():
                wall, cpu, _ = _timed(cmd, _env(path), work)
                runs[name].append((wall, cpu))
                print(f"fivebar plan, {label[name]}: {wall:.2f} s wall, {cpu:.2f} s CPU, load "
                      f"{os.getloadavg()[0]:.2f}", flush=True)
        for name, v in runs.items():
            if v:
                print(f"fivebar plan, {label[name]}: median {statistics.median(w for w, _ in v):.2f} s wall, "
                      f"{statistics.median(c for _, c in v):.2f} s CPU over {len(v)}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


__all__ = ["other_tree", "main"]


if __name__ == "__main__":
    sys.exit(main())
