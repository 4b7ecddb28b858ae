"""Run a scenario through the FMPy master and judge it (design section 11)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller import metrics as metrics_mod
from ssp.master import CoSimulation, RunResult
from ssp.scenario import Scenario


@dataclass
class ScenarioRun:
    scenario: Scenario
    result: RunResult
    metrics: metrics_mod.Metrics


def judge(result: RunResult, sc: Scenario) -> metrics_mod.Metrics:
    """Section 11 metrics from a co-simulation result."""
    s = result.signals
    x = np.column_stack((s["plant.x"], s["plant.y"]))
    x_des = np.column_stack((s["controller.x_des"], s["controller.y_des"]))
    tau = np.column_stack((s["controller.tau1"], s["controller.tau2"]))
    x_est = np.column_stack((s["controller.x_est"], s["controller.y_est"]))
    return metrics_mod.evaluate(result.time, x, x_des, tau, s["plant.kappa"], sc.plan, sc.tau_max,
                                s["controller.status"], x_est)


def run_scenario(sc: Scenario, sim: CoSimulation | None = None, progress: bool = False) -> ScenarioRun:
    """Co-simulate one scenario; reuses `sim` (reset between runs) when given."""
    own = sim is None
    if own:
        sim = CoSimulation(parameters=sc.parameters(), master=sc.master)
    else:
        sim.reset(sc.parameters())
        sim.master = sc.master
    try:
        res = sim.run(sc.t_end, sc.step, progress=progress)
    finally:
        if own:
            sim.close()
    return ScenarioRun(sc, res, judge(res, sc))
