"""Pure-Python closed loop: the reference plant (plant.simulation.Plant) under the Python controller.

Master: Gauss-Seidel, controller first (design section 7). At each communication point t_k = k H:

    y_k   = plant outputs at t_k (encoders quantised by the plant; x, y true pose = the "external" input)
    tau_k = controller.do_step(t_k, H) with y_k as inputs
    plant.step(tau_k, H)                         delay = 0 (the project's FMPy master)
    plant.step(tau_{k-1}, H)                     delay = 1 (one step of feedback delay, a Jacobi master)

The runner is pluggable: ``run(scenario, controller_factory, plant_factory)``; a factory returns an object
with the small interfaces below, so the same scenarios later run on the FMUs.

    controller: set_inputs(**inputs), do_step(t, H) -> status, outputs() -> dict (design section 6 names)
    plant:      outputs() -> dict (q11, q21, dq11, dq21, x, y, vx, vy, kappa, ...), step((tau1, tau2), H)

Metrics: the verdict is controller.metrics.evaluate (design section 11), the same function every runner calls,
against the trajectory's plan (its JSON sidecar); beside it peak/RMS Cartesian tracking error |x - x_d|, the
error around the crossings, peak |tau|, the estimate's peak error |x_est - x|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping

import numpy as np

from fivebar.controller import metrics
from fivebar.controller.python_controller import CONTROL_DEFAULTS, DEFAULT_REF_FILE, PythonController
from fivebar.controller.reference_player import ReferencePlayer
from fivebar.plant.params import FiveBarParams, load

Vec = np.ndarray


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run: law, estimator, sensors, timing and the plant/controller mismatch."""

    law: int = 0  # ctrl.law
    method: int = 1  # est.method
    pose_source: int = 0  # est.pose_source
    ref_file: str = DEFAULT_REF_FILE
    counts_per_rev: float = 2 ** 17  # plant encoders and the controller's parameter
    delay: int = 0  # 0 Gauss-Seidel (controller first), 1 one step of feedback delay
    mismatch: Mapping[str, float] = field(default_factory=dict)  # controller-side model overrides
    plant_overrides: Mapping[str, float] = field(default_factory=dict)  # plant-side model overrides
    payload: float = 0.0  # kg added to the plant's ee.m (the controller does not know it)
    init_offset: tuple[float, float] = (0.0, 0.0)  # m, plant start minus the reference's start
    h_max: float = 1e-4  # plant internal step
    H: float = 1e-3  # communication step
    settle_time: float = 0.5  # s simulated after the reference ends
    t_end: float | None = None  # override of the run length
    controller_params: Mapping[str, Any] = field(default_factory=dict)
    parameter_set: str = "dextar_like"
    name: str = ""

    def with_(self, **kw: Any) -> "Scenario":
        return replace(self, **kw)


def python_controller_factory(params: Mapping[str, Any], log: Callable[[str], None] | None = None):
    """The Python reference controller, initialized."""
    c = PythonController(params, log=log)
    c.initialize()
    return c


def python_plant_factory(model: FiveBarParams, x0: Vec, working_modes: tuple[int, int], counts_per_rev: float,
                         h_max: float):
    """plant.simulation.Plant started at rest at x0."""
    from fivebar.plant.simulation import Plant
    return Plant(model, float(x0[0]), float(x0[1]), tuple(working_modes), (0.0, 0.0), h_max, counts_per_rev)


@dataclass
class RunResult:
    scenario: Scenario
    series: dict[str, Vec]
    metrics: dict[str, Any]
    log: list[str]


def run(scenario: Scenario, controller_factory: Callable[..., Any] = python_controller_factory,
        plant_factory: Callable[..., Any] = python_plant_factory) -> RunResult:
    """Run one scenario closed loop; time series at the communication points and the section-11 metrics."""
    sc = scenario
    pset = load(sc.parameter_set)
    model = pset.model
    plant_model = model.replace(**dict(sc.plant_overrides)) if sc.plant_overrides else model
    if sc.payload:
        plant_model = plant_model.replace(**{"ee.m": plant_model.m_e + sc.payload})
    ctrl_params: dict[str, Any] = dict(model.to_dict())
    ctrl_params.update(sc.mismatch)
    ctrl_params.update({"ctrl.law": sc.law, "est.method": sc.method, "est.pose_source": sc.pose_source,
                        "ref.source": 0, "ref.file": str(sc.ref_file), "encoder.counts_per_rev": sc.counts_per_rev})
    ctrl_params.update(sc.controller_params)
    player = ReferencePlayer(sc.ref_file)
    wm = tuple(player.meta.get("working_modes", (-1, 1)))
    x_start, _, _ = player.first()
    x0 = x_start + np.asarray(sc.init_offset, dtype=float)
    plant = plant_factory(plant_model, x0, wm, sc.counts_per_rev, sc.h_max)
    log: list[str] = []
    ctrl = controller_factory(ctrl_params, log=log.append)
    t_end = sc.t_end if sc.t_end is not None else player.duration + sc.settle_time
    n = int(math.ceil(t_end / sc.H - 1e-9))
    keys = ("t", "x", "y", "x_d", "y_d", "x_est", "y_est", "vx", "vy", "vx_est", "vy_est", "tau1", "tau2",
            "tau1_raw", "tau2_raw", "kappa", "kappa_est", "mode", "mode_est", "criterion", "projecting",
            "saturated", "status", "q11_meas", "q21_meas")
    S = {k: np.zeros(n) for k in keys}
    tau_prev = (0.0, 0.0)
    for k in range(n):
        t = k * sc.H
        y = plant.outputs()
        ctrl.set_inputs(q11_meas=y["q11"], q21_meas=y["q21"], dq11_meas=y["dq11"], dq21_meas=y["dq21"],
                        x_meas=y["x"], y_meas=y["y"])
        ctrl.do_step(t, sc.H)
        o = ctrl.outputs()
        tau = (o["tau1"], o["tau2"])
        raw = getattr(ctrl, "tau_raw", tau) if o["status"] == 0 else (0.0, 0.0)
        applied = tau if sc.delay == 0 else tau_prev
        tau_prev = tau
        row = (t, y["x"], y["y"], o["x_des"], o["y_des"], o["x_est"], o["y_est"], y["vx"], y["vy"], o["vx_est"],
               o["vy_est"], tau[0], tau[1], raw[0], raw[1], y["kappa"], o["kappa_est"], y["assembly_mode"],
               o["assembly_mode_est"], o["criterion"], o["projecting"], o["saturated"], o["status"], y["q11"], y["q21"])
        for key, v in zip(keys, row):
            S[key][k] = v
        plant.step(applied, sc.H)
    plan = metrics.Plan.from_meta(player.meta)
    tau_max = float(ctrl_params.get("ctrl.tau_max", CONTROL_DEFAULTS["ctrl.tau_max"]))
    return RunResult(sc, S, compute_metrics(S, plan, tau_max), log)


def compute_metrics(S: dict[str, Vec], plan: metrics.Plan, tau_max: float) -> dict[str, Any]:
    """The section-11 verdict (controller.metrics.evaluate) in this loop's units, and the numbers beside it."""
    m = metrics.evaluate(S["t"], np.column_stack((S["x"], S["y"])), np.column_stack((S["x_d"], S["y_d"])),
                         np.column_stack((S["tau1"], S["tau2"])), S["kappa"], plan, tau_max, S["status"],
                         np.column_stack((S["x_est"], S["y_est"])))
    near = metrics.crossing_mask(S["t"], plan.crossing_times)
    raw = np.maximum(np.abs(S["tau1_raw"]), np.abs(S["tau2_raw"]))
    return {
        "crossed": m.crossed,
        "reason": m.reason,
        "modes_as_planned": m.modes_ok,
        "controller_ok": m.controller_ok,
        "crossing_ok": m.crossing_ok,
        "planned_modes": list(plan.modes),
        "actual_modes": list(m.mode_sequence),
        "longest_saturation_s": m.longest_saturation,
        "settled": m.settled,
        "final_error_mm": m.final_error * 1e3,
        "peak_error_mm": m.peak_error * 1e3,
        "rms_error_mm": m.rms_error * 1e3,
        "crossing_error_mm": m.crossing_error * 1e3,
        "peak_tau": m.peak_tau,
        "peak_tau_raw_near_crossing": float(raw[near].max()) if near.any() else float(raw.max()),
        "peak_est_error_mm": m.estimate_peak_error * 1e3,
        "final_status": int(S["status"][-1]),
    }


__all__ = ["Scenario", "RunResult", "run", "compute_metrics", "python_controller_factory",
           "python_plant_factory"]
