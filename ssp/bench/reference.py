"""The reference run the side-by-side sections replay: one FMPy run of the demo scenario (or the bench's
``--params``/``--trajectory`` robot), the controller's inputs and the plant's torques at each step."""

from __future__ import annotations

from typing import Any

import numpy as np

from fivebar.ssp import system


# the Real inputs (the steppers move Float64 values; the Integer cam_valid stays at its start, 0: sensor off)
CONTROLLER_LINKS = tuple((a, b) for _, a, d, b in system.CONNECTIONS if d == system.CONTROLLER and b != "cam_valid")
CONTROLLER_INPUTS = tuple(b for _, b in CONTROLLER_LINKS)
PLANT_INPUTS = tuple(b for s, _, d, b in system.CONNECTIONS if d == system.PLANT)


def _final_pose(sim, res) -> tuple[float, float, float]:
    """The plant's (x, y, kappa) after the last step."""
    fin = getattr(sim, "final_plant_outputs", None)
    if fin is None:  # a master that records the state after each step
        return (float(res["plant.x"][-1]), float(res["plant.y"][-1]), float(res["plant.kappa"][-1]))
    return (float(fin["x"]), float(fin["y"]), float(fin["kappa"]))


def reference_run(scenario=None) -> dict[str, Any]:
    """One FMPy run of the demo scenario (or `scenario`: `fivebar bench --params/--trajectory`): the controller's
    inputs and the plant's torques at each step."""
    from fivebar.ssp.scenario import Scenario
    sc = scenario or Scenario()
    key = repr(sc)  # a Scenario holds dicts (not hashable): its repr names every field
    if not _REFERENCE or _REFERENCE[0][0] != key:
        _REFERENCE[:] = [(key, _reference_run(sc))]
    return _REFERENCE[0][1]


_REFERENCE: list = []  # [(key, reference run)]: the last one, as lru_cache(maxsize=1) kept it


def _reference_run(sc) -> dict[str, Any]:
    from fivebar.ssp.master import CoSimulation

    with CoSimulation(parameters=sc.parameters(), master=sc.master) as sim:
        res = sim.run(sc.t_end, sc.step)
        final = _final_pose(sim, res)
    s = res.signals
    # row k: the plant's outputs at t_k (what the controller sees at step k) and the controller's tau_k (what
    # drives the plant over [t_k, t_k+1), Gauss-Seidel)
    ctrl_in = np.column_stack([s[f"{system.PLANT}.{a}"] for a, _ in CONTROLLER_LINKS])
    tau = np.column_stack([s[f"{system.CONTROLLER}.{a}"] for _, a, d, _ in system.CONNECTIONS
                           if d == system.PLANT])
    return {"scenario": sc, "t": res.time.copy(), "controller_inputs": ctrl_in, "tau": tau, "final": final,
            "step": sc.step, "t_end": sc.t_end}
