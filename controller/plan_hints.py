"""The planner's error words: the constraint the optimiser could not meet, with its numbers and what to change."""

from __future__ import annotations

import numpy as np

from fivebar.controller.plan_types import PlanOptions

Vec = np.ndarray


def violations(g: Vec, lo: Vec, hi: Vec, names: list[str]) -> dict[str, float]:
    """Largest violation per constraint group."""
    v = np.maximum(lo - g, 0.0) + np.maximum(g - hi, 0.0)
    out: dict[str, float] = {}
    for n_, e in zip(names, v):
        out[n_] = max(out.get(n_, 0.0), float(e))
    return out


def binding(info: dict, res, opts: PlanOptions, tau_max: float) -> str:
    """The constraint the solver could not meet, with its numbers."""
    viol = {k: v for k, v in info["violations"].items() if v > 1e-6}
    status = info["status"]
    if not viol:
        return f"the optimiser stopped without converging ({status}, {info['iterations']} iterations)"
    # the torque first: when the actuators cannot do it, the other constraints give way in the solver's
    # best point and would be blamed instead
    name = "torque limit" if "torque limit" in viol else max(viol, key=lambda k: viol[k] / scale_of(k, tau_max))
    if name == "torque limit":
        tau = np.abs(info["tau"])
        k = int(np.argmax(tau.max(axis=1)))
        where = " at the crossing" if k in res.cross_idx else f" at t = {res.t[k]:.3f} s"
        return (f"torque limit{where}: needs {tau[k].max():.3g} N m, tau_max {tau_max:g} N m "
                f"(with margin {opts.tau_margin:g}); lengthen move_time or lighten the payload ({status})")
    return (f"constraint '{name}' cannot be met: violated by {viol[name]:.3g} at the optimiser's best point "
            f"({status}); {hint(name, opts)}")


def scale_of(name: str, tau_max: float) -> float:
    return {"torque limit": tau_max, "crossing speed": 1e-2, "criterion": 1.0}.get(name, 1.0)


def hint(name: str, opts: PlanOptions) -> str:
    return {"Type 1 margin": f"margin |sin(p_i - q_i1)| >= {opts.type1_margin:g}; move the points away from "
                             "the workspace boundary",
            "degenerate margin": f"elbows must stay {opts.degenerate_margin:g} l_d apart",
            "side of the locus": "the path would cross the Type 2 locus elsewhere; choose other crossing points",
            "crossing speed": f"crossing speed must be in {opts.speed_bounds} m/s",
            "duration": f"move duration bounds [{opts.min_move_time:g}, {opts.move_time:g}] s",
            }.get(name, "choose other points or a longer move_time")


__all__ = ["violations", "binding", "scale_of", "hint"]
