"""`fivebar bench --section plant_step`: one 1 ms plant step (h_max = 1e-4 s) for the plant FMU through FMPy
and for ``plant.pinocchio_sim.PinocchioPlant`` (pinocchio's forward dynamics), replaying the reference run's
torques."""

from __future__ import annotations

from typing import Any

from fivebar.ssp import system
from fivebar.ssp.bench.reference import PLANT_INPUTS, reference_run
from fivebar.ssp.bench.steppers import _Fmi2Stepper, _PinocchioStepper, _alternate
from fivebar.ssp.bench.table import _fmt, paired_ratio, row, stats


def section_plant_step(quick: bool, build, scenario=None) -> dict:
    """One 1 ms plant step (h_max = 1e-4 s): the plant FMU through FMPy and the pinocchio plant in Python."""
    ref = reference_run(scenario)
    params = dict(ref["scenario"].parameters()[system.PLANT])
    h_max = float(params["solver.h_max"])
    n, warmup = (250, 20) if quick else (1500, 20)
    steppers: dict[str, Any] = {}
    try:
        steppers["c_fmu"] = _Fmi2Stepper("plant", build.fmus["FiveBarPlant"], params, PLANT_INPUTS, ref["t_end"])
        steppers["pinocchio"] = _PinocchioStepper(params)
        dts = _alternate(steppers, ref["tau"][:n], ref["t"][:n], ref["step"], warmup)
    finally:
        for s in steppers.values():
            s.close()
    out = {"n_steps": n, "warmup_steps": warmup, "h_max": h_max, "step": ref["step"],
           "what": "set tau + doStep + read every output, demo scenario's torques",
           "c_fmu_us": stats(dts["c_fmu"], 1e6), "pinocchio_us": stats(dts["pinocchio"], 1e6),
           "pinocchio_vs_c": paired_ratio(dts["pinocchio"], dts["c_fmu"])}
    out["rows"] = [row(f"plant step 1 ms, h_max {h_max:g} s, pinocchio Python [us]", _fmt(out["c_fmu_us"], " us"),
                       _fmt(out["pinocchio_us"], " us"), _fmt(out["pinocchio_vs_c"], "x"))]
    return out
