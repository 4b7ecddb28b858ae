"""Run a scenario through the FMPy master and judge it (design section 11)."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from fivebar.controller import metrics as metrics_mod
from fivebar.ssp.master import CoSimulation, RunResult
from fivebar.ssp.scenario import Scenario


@dataclass
class ScenarioRun:
    scenario: Scenario
    result: RunResult
    metrics: metrics_mod.Metrics


# the outputs controller.metrics judges a run by (all a batched campaign run records)
RECORDED = ("plant.x", "plant.y", "plant.kappa", "controller.x_des", "controller.y_des", "controller.tau1",
            "controller.tau2", "controller.x_est", "controller.y_est", "controller.status")


def judge(result: RunResult, sc: Scenario) -> metrics_mod.Metrics:
    """Section 11 metrics from a co-simulation result."""
    one = SimpleNamespace(time=result.time, signals={k: np.asarray(result.signals[k])[None] for k in RECORDED})
    return judge_batch(one, sc.plan, sc.tau_max)[0]


def judge_batch(batch, plan: metrics_mod.Plan, tau_max: float | np.ndarray) -> list[metrics_mod.Metrics]:
    """Section 11 metrics of runs on one time grid (ssp.cengine.BatchResult: each of RECORDED runs x steps)."""
    s = batch.signals
    pair = lambda a, b: np.stack((s[a], s[b]), axis=-1)  # noqa: E731
    return metrics_mod.evaluate_batch(batch.time, pair("plant.x", "plant.y"),
                                      pair("controller.x_des", "controller.y_des"),
                                      pair("controller.tau1", "controller.tau2"), s["plant.kappa"], plan, tau_max,
                                      s["controller.status"], pair("controller.x_est", "controller.y_est"))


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
