"""The planner's seeded sweep of random robots (issue 11) and `fivebar bench --section planner`.

A sweep robot is dextar_like with every length (base, proximal, distal) within +-20 %, the links' centres of
mass and inertias following their lengths, a payload of 0-0.3 kg on the end effector, gravity 0 or 9.81 m/s^2
in a random in-plane direction, and a start and goal on either side of the Type 2 locus (working modes
(-1, +1)). tests/test_planner_sweep.py plans, checks and co-simulates them; the bench times the planner on
the default request and on sweep robots, each plan in a fresh interpreter (so the programme's construction is
counted, as for a user's `fivebar plan`).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass, replace

import numpy as np

from fivebar.controller import planner as pl
from fivebar.plant.params import FiveBarParams, load

SWEEP_SEED = 2026
SWEEP_SIZE = 24
# The planner this one replaced (Legendre polynomial per move, bounded Nelder-Mead on a dense Python cost,
# removed in issue 11), timed once on the development machine (2 cores, other jobs running) before removal:
# `fivebar plan` default request (return trip) 21-22 s; `--start 0.02,0.06 --goal 0.035,0.11 --return` 33 s
# (the issue measured 110 s on an idle machine); on gravity requests it failed.
OLD_PLANNER_DEFAULT_S = 21.5
DEFAULT_TARGET_S = 3.0
SWEEP_TARGET_S = 4.0  # issue 27: any robot of the seeded sweep within 4 s (was 10 s, issue 11)


@dataclass
class Robot:
    index: int
    p: FiveBarParams
    start: np.ndarray
    goal: np.ndarray
    gravity: float  # |g| [m/s^2]


def _leg(leg, rng):
    lp = leg.lp * rng.uniform(0.8, 1.2)
    ld = leg.ld * rng.uniform(0.8, 1.2)
    return replace(leg, lp=lp, ld=ld, c_p=lp / 2, c_d=ld / 2, I_p=leg.m_p * lp ** 2 / 12,
                   I_d=leg.m_d * ld ** 2 / 12)


def random_robot(i: int, rng: np.random.Generator, wm: tuple[int, int] = pl.DEFAULT_WORKING_MODES) -> Robot:
    """Robot i of the sweep: geometry, payload, gravity, and a start and goal on either side of the locus
    (|kappa| > 0.2, Type 1 measure > 0.4, elbows > 0.5 l_d apart, at least 30 mm apart)."""
    b = load("dextar_like").model
    g = 0.0 if rng.uniform() < 0.5 else 9.81
    ang = rng.uniform(0.0, 2 * math.pi)
    p = replace(b, d=b.d * rng.uniform(0.8, 1.2), leg1=_leg(b.leg1, rng), leg2=_leg(b.leg2, rng),
                m_e=b.m_e + rng.uniform(0.0, 0.3), gx=g * math.cos(ang), gy=g * math.sin(ang),
                name=f"sweep{i}")
    reach = min(p.leg1.lp + p.leg1.ld, p.leg2.lp + p.leg2.ld)
    found: dict[int, np.ndarray] = {}
    for _ in range(4000):
        x = np.array([rng.uniform(-0.6, 0.6) * reach, rng.uniform(0.0, 1.0) * reach])
        try:
            k, t1, dg = pl.pose_margins(p, x, wm)
        except Exception:  # unreachable
            continue
        mode = int(np.sign(k))
        if t1 > 0.4 and dg > 0.5 and abs(k) > 0.2 and mode not in found:
            if found and np.hypot(*(x - next(iter(found.values())))) < 0.03:
                continue
            found[mode] = x
        if len(found) == 2:
            break
    if len(found) != 2:
        raise RuntimeError(f"sweep robot {i}: no start/goal pair on either side of the locus")
    a, c = found[1], found[-1]
    if rng.uniform() < 0.5:
        a, c = c, a
    return Robot(i, p, a, c, g)


def sweep(n: int = SWEEP_SIZE, seed: int = SWEEP_SEED) -> list[Robot]:
    """The seeded sweep (the same robots on every machine)."""
    rng = np.random.default_rng(seed)
    return [random_robot(i, rng) for i in range(n)]


_CHILD = """
import json, sys, time
from fivebar.controller import planner as pl
from fivebar.plant.params import FiveBarParams
req = json.loads(sys.argv[1])
p = FiveBarParams.from_dict(req["model"], req["name"]) if req.get("model") else req["name"]
t = time.perf_counter()
try:
    pl.plan(p, req["start"], req["goal"], return_trip=req["return_trip"])
    ok = True
except pl.PlanningError:
    ok = False
print(json.dumps({"s": time.perf_counter() - t, "ok": ok}))
"""


def time_plan(request: dict) -> dict:
    """One plan in a fresh interpreter: {"s": seconds of pl.plan, "ok": planned}."""
    res = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(request)], capture_output=True, text=True,
                         check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def section_planner(quick: bool, build=None) -> dict:
    """Median planning time of the default request and each sweep robot's time, with the load average (the
    machine may be shared: the numbers are only comparable at a similar load)."""
    from fivebar.ssp.bench.table import row, stats
    load0 = os.getloadavg()
    start, goal = pl.default_request("dextar_like")
    default = [time_plan({"name": "dextar_like", "start": list(start), "goal": list(goal), "return_trip": True})
               for _ in range(1 if quick else 3)]
    robots = sweep()[: 3 if quick else SWEEP_SIZE]
    per_robot = []
    for r in robots:
        res = time_plan({"name": r.p.name, "model": r.p.to_dict(), "start": r.start.tolist(),
                         "goal": r.goal.tolist(), "return_trip": False})
        per_robot.append(res)
        print(f"planner: sweep robot {r.index:2d} (g = {r.gravity:g} m/s^2): {res['s']:.2f} s"
              f"{'' if res['ok'] else ' (not planned)'}")
    load1 = os.getloadavg()
    d = stats([x["s"] for x in default])
    s = stats([x["s"] for x in per_robot])
    worst = max(x["s"] for x in per_robot)
    out = {"default_s": d, "sweep_s": s, "sweep_max_s": worst, "sweep_each_s": [x["s"] for x in per_robot],
           "sweep_planned": sum(x["ok"] for x in per_robot), "sweep_n": len(per_robot),
           "old_default_s": OLD_PLANNER_DEFAULT_S, "loadavg_before": load0, "loadavg_after": load1}
    out["rows"] = [
        row("planner, default request (return trip) [s]", f"{d['median']:.3g} s",
            f"old planner {OLD_PLANNER_DEFAULT_S:g} s (measured once, removed)",
            f"{OLD_PLANNER_DEFAULT_S / d['median']:.3g}x", f"<= {DEFAULT_TARGET_S:g} s",
            d["median"] <= DEFAULT_TARGET_S),
        row(f"planner, sweep robot (one way; {out['sweep_planned']}/{len(per_robot)} planned) [s]",
            f"median {s['median']:.3g} s, max {worst:.3g} s", "old planner: fails with gravity", "-",
            f"each <= {SWEEP_TARGET_S:g} s", worst <= SWEEP_TARGET_S),
    ]
    print(f"planner: default request median {d['median']:.2f} s over {len(default)} (old planner "
          f"{OLD_PLANNER_DEFAULT_S:g} s), sweep robots median {s['median']:.2f} s, max {worst:.2f} s over "
          f"{len(per_robot)} ({out['sweep_planned']} planned); load average {load0[0]:.2f} before, "
          f"{load1[0]:.2f} after ({os.cpu_count()} cores)")
    return out


__all__ = ["Robot", "random_robot", "sweep", "time_plan", "section_planner", "SWEEP_SEED", "SWEEP_SIZE"]
