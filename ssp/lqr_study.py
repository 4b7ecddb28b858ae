"""The time-varying LQR where the crossing criterion is not imposed (issue 24): each robot's default A -> B planned
with ``--criterion none`` (t_s^T w_d(t*) != 0: no law can follow the reference exactly at t*), then the paper's CTC,
the classic CTC and the LQR (ctrl.law = 4) on it, EKF at 2^17 counts/rev, C engine; which crosses (controller.metrics)
and at what torque. ``python -m fivebar.ssp.lqr_study [--out DIR] [--json]`` prints the table (docs/lqr_through_type2.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from fivebar.controller import metrics
from fivebar.controller import planner as pl
from fivebar.controller.plan_files import write as write_plan
from fivebar.plant.params import load
from fivebar.ssp.cengine import open_engine
from fivebar.ssp.run import judge
from fivebar.ssp.scenario import Scenario

ROBOTS = ("dextar_like", "vertical_like")
LAWS = ("paper", "classic", "lqr")


def plan_without_criterion(robot: str, out: Path) -> Path:
    """The robot's default A -> B, return trip, planned with criterion none; CSV, sidecar and gain schedule."""
    pset = load(robot)
    start, goal = pl.default_request(robot)
    traj = pl.plan(pset, start, goal, criterion="none")
    csv = out / f"{robot}_none.csv"
    write_plan(traj, pset, csv, plot=False)
    return csv


def run_laws(csv: Path, laws=LAWS) -> list[dict]:
    """Each law on the trajectory with the EKF: verdict, errors, peak |tau| and |tau| within 50 ms of t*."""
    rows = []
    for law in laws:
        sc = Scenario(trajectory=csv, law=law, estimator="ekf", counts_per_rev=2 ** 17)
        sim = open_engine("c", parameters=sc.parameters())
        try:
            res = sim.run(sc.t_end, sc.step)
        finally:
            sim.close()
        m = judge(res, sc)
        tau = np.maximum(np.abs(res["controller.tau1"]), np.abs(res["controller.tau2"]))
        near = metrics.crossing_mask(res.time, sc.plan.crossing_times)
        rows.append({"robot": sc.set_name, "law": law, "crossed": m.crossed, "reason": m.reason,
                     "peak_error_mm": m.peak_error * 1e3, "crossing_error_mm": m.crossing_error * 1e3,
                     "final_error_mm": m.final_error * 1e3, "peak_tau": m.peak_tau,
                     "tau_near_crossing": float(tau[near].max()), "longest_saturation_ms": m.longest_saturation * 1e3,
                     "tau_max": sc.tau_max})
    return rows


def study(out: Path) -> list[dict]:
    rows = []
    for robot in ROBOTS:
        rows += run_laws(plan_without_criterion(robot, out))
    return rows


def format_rows(rows: list[dict]) -> str:
    head = (f"{'robot':14s} {'law':8s} {'crossed':8s} {'peak err':>9s} {'err @t*':>8s} {'peak|tau|':>9s} "
            f"{'|tau|@t*':>9s} {'at limit':>9s}\n{'':14s} {'':8s} {'':8s} {'[mm]':>9s} {'[mm]':>8s} {'[N m]':>9s} "
            f"{'[N m]':>9s} {'[ms]':>9s}")
    lines = [head]
    for r in rows:
        lines.append(f"{r['robot']:14s} {r['law']:8s} {'yes' if r['crossed'] else 'NO':8s} {r['peak_error_mm']:9.3f} "
                     f"{r['crossing_error_mm']:8.3f} {r['peak_tau']:9.3f} {r['tau_near_crossing']:9.3f} "
                     f"{r['longest_saturation_ms']:9.1f}" + ("" if r["crossed"] else f"  ({r['reason']})"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fivebar.ssp.lqr_study", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="folder for the planned trajectories (default: a temporary one)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        rows = study(a.out)
    else:
        with tempfile.TemporaryDirectory() as d:
            rows = study(Path(d))
    print(json.dumps(rows, indent=2) if a.json else format_rows(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
