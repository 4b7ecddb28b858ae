"""The calibration run: the excitation (controller.calibration.excitation) co-simulated with the plant's pose sensor
on, then identified (controller.calibration.identify). It co-simulates, so it sits at the system level; the
identification itself is the controller's."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

from fivebar.controller.calibration import CAM_SETTINGS, LENGTHS, Calibration, excitation, identify, samples_from_result
from fivebar.plant.params import load


def record(plant_overrides: Mapping[str, object] | None = None, controller_overrides: Mapping[str, object] | None = None,
           workdir: str | Path | None = None, sim=None, master: str = "gauss-seidel"):
    """Co-simulate the excitation with the plant's sensor on: the run ``identify`` needs (an ssp RunResult).

    `sim`: an ssp.master.CoSimulation to reuse (reset between runs), as the campaign workers do.
    """
    import tempfile

    from fivebar.ssp.scenario import Scenario
    from fivebar.ssp.master import CoSimulation
    with tempfile.TemporaryDirectory(prefix="fivebar-calibrate-") as tmp:
        csv, _ = excitation(Path(workdir or tmp) / "excitation.csv")  # read once, at initialization
        # the robot is placed at the excitation's start (the sidecar's, through the Scenario): a campaign's drawn
        # initial pose belongs to its crossing trajectory, and from there the controller would wait for ever
        plant = {k: v for k, v in (plant_overrides or {}).items() if k not in ("init.x", "init.y")}
        sc = Scenario(trajectory=csv, plant_overrides={**plant, **CAM_SETTINGS},
                      controller_overrides=dict(controller_overrides or {}), settle=0.1, master=master)
        own = sim is None
        if own:
            sim = CoSimulation(parameters=sc.parameters(), master=master)
        else:
            sim.reset(sc.parameters())
            sim.master = master
        try:
            return sim.run(sc.t_end, sc.step)
        finally:
            if own:
                sim.close()


def calibrate(plant_overrides: Mapping[str, object] | None = None,
              controller_overrides: Mapping[str, object] | None = None, sim=None, master: str = "gauss-seidel",
              set_name: str = "dextar_like") -> Calibration:
    """Record the excitation and identify, starting from the controller's own model."""
    res = record(plant_overrides, controller_overrides, sim=sim, master=master)
    s = samples_from_result(res)
    model = load(set_name).model
    ctrl_lengths = {k: float(v) for k, v in (controller_overrides or {}).items() if k in LENGTHS}
    if ctrl_lengths:
        model = model.replace(**ctrl_lengths)
    return identify(s.q, s.z, model, dq=s.dq, ddq=s.ddq)


__all__ = ["record", "calibrate"]
