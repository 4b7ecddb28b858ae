"""One comparison of every control law (controller.laws.LAW_NAMES) on the shipped crossings, same pose source:
crossed, peak and RMS error, peak torque, torque near t*, energy (issue 24 item 4; the demo and README table).

The laws come from the one table, so a law added there appears here without an edit. The trajectories are
the two shipped t_s-criterion crossings, each on the robot it was planned for: dextar_like (horizontal) and
vertical_like (the same robot standing, gravity -y).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np

from fivebar.controller import laws, metrics
from fivebar.ssp.run import ScenarioRun, run_scenario
from fivebar.ssp.scenario import DEFAULT_TRAJECTORY, VERTICAL_TRAJECTORY, Scenario

# (trajectory, robot) pairs of the comparison: each shipped crossing on the robot it was planned for
CROSSINGS: tuple[tuple[object, str], ...] = ((DEFAULT_TRAJECTORY, "dextar_like"),
                                             (VERTICAL_TRAJECTORY, "vertical_like"))


@dataclass(frozen=True)
class LawRow:
    """One law on one crossing; lengths in m, torques in N m, energy in J."""

    law: str
    robot: str
    estimator: str
    crossed: bool
    reason: str
    peak_error: float
    rms_error: float
    peak_tau: float
    tau_near_crossing: float  # max |tau_i| within metrics.CROSSING_WINDOW of a planned crossing
    energy: float  # sum_i integral |tau_i dq_i| dt: the actuators' mechanical work, both signs counted

    def as_dict(self) -> dict:
        return asdict(self)


def comparison_scenarios(estimator: str = "ekf") -> list[Scenario]:
    """Every law of LAW_NAMES on every crossing of CROSSINGS, with the one pose source."""
    return [Scenario(trajectory=traj, params=robot, law=name, estimator=estimator)
            for traj, robot in CROSSINGS for name in laws.LAW_NAMES.values()]


def law_row(run: ScenarioRun) -> LawRow:
    """The comparison's quantities of one co-simulation (the verdict is controller.metrics')."""
    s, t, m, sc = run.result.signals, run.result.time, run.metrics, run.scenario
    tau = np.column_stack((s["controller.tau1"], s["controller.tau2"]))
    dq = np.column_stack((s["plant.dq11"], s["plant.dq21"]))
    near = metrics.crossing_mask(t, sc.plan.crossing_times)
    # tau_k is held over [t_k, t_k+1): the work of step k is tau_k . dq(t_k) times the step
    dt = np.diff(t, append=t[-1] + sc.step) if len(t) else np.zeros(0)
    energy = float(np.sum(np.abs(tau * dq).sum(axis=1) * dt))
    return LawRow(sc.law, sc.set_name, sc.estimator, bool(m.crossed), m.reason, float(m.peak_error),
                  float(m.rms_error), float(m.peak_tau),
                  float(np.max(np.abs(tau[near]))) if near.any() else float("nan"), energy)


def compare_laws(estimator: str = "ekf", run: Callable[[Scenario], ScenarioRun] = run_scenario) -> list[LawRow]:
    """The comparison table's rows: every law x crossing, co-simulated with `run` (default the FMPy master)."""
    return [law_row(run(sc)) for sc in comparison_scenarios(estimator)]


def format_comparison(rows: Sequence[LawRow]) -> str:
    """The rows as the demo's text table."""
    head = (f"{'law / robot (pose source)':<34}{'crossed':>8}{'peak err':>10}{'RMS err':>9}{'peak|tau|':>10}"
            f"{'|tau| t*':>10}{'energy':>9}")
    units = f"{'':<34}{'':>8}{'[mm]':>10}{'[mm]':>9}{'[N m]':>10}{'[N m]':>10}{'[mJ]':>9}"
    lines = [head, units]
    for r in rows:
        lines.append(f"{f'{r.law} / {r.robot} ({r.estimator})':<34}{'yes' if r.crossed else 'NO':>8}"
                     f"{r.peak_error * 1e3:>10.3f}{r.rms_error * 1e3:>9.3f}{r.peak_tau:>10.3f}"
                     f"{r.tau_near_crossing:>10.3f}{r.energy * 1e3:>9.2f}")
    for r in rows:
        if not r.crossed:
            lines.append(f"  {r.law} / {r.robot}: {r.reason}")
    lines.append(f"|tau| t*: peak |tau_i| within {metrics.CROSSING_WINDOW * 1e3:.0f} ms of a planned crossing; "
                 "energy: sum_i integral |tau_i dq_i| dt")
    return "\n".join(lines)


__all__ = ["CROSSINGS", "LawRow", "comparison_scenarios", "law_row", "compare_laws", "format_comparison"]
