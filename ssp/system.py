"""The FiveBarCrossing system: its two components, their connections, and how one parameter set feeds both.

This is the one place the wiring is written down; the SSD builder and the co-simulation master both read it.
"""

from __future__ import annotations

from pathlib import Path

from fivebar.controller import locations
from fivebar.plant import params as parameters

ROOT = locations.ROOT
BUILD = locations.artifacts_dir()  # build/ of a checkout, or the FMUs an installed wheel ships
FMU_DIR = BUILD / "fmu"
SSP_PATH = BUILD / "ssp" / "FiveBarCrossing.ssp"

PLANT = "plant"
CONTROLLER = "controller"
COMPONENTS = {PLANT: "FiveBarPlant", CONTROLLER: "FiveBarController"}

# (start component, start connector, end component, end connector). Each connection has its variables' type
# (Real, or Integer: cam_valid), as the FMUs declare it; the SSD, the FMPy master and the C engine carry both.
CONNECTIONS: tuple[tuple[str, str, str, str], ...] = (
    (PLANT, "q11", CONTROLLER, "q11_meas"),
    (PLANT, "q21", CONTROLLER, "q21_meas"),
    (PLANT, "dq11", CONTROLLER, "dq11_meas"),
    (PLANT, "dq21", CONTROLLER, "dq21_meas"),
    (PLANT, "x", CONTROLLER, "x_meas"),
    (PLANT, "y", CONTROLLER, "y_meas"),
    # the plant's delayed external sensor (off unless cam.enabled = 1) -> the fused estimator's inputs
    (PLANT, "x_cam", CONTROLLER, "x_cam"),
    (PLANT, "y_cam", CONTROLLER, "y_cam"),
    (PLANT, "cam_valid", CONTROLLER, "cam_valid"),
    (PLANT, "cam_age", CONTROLLER, "cam_age"),
    (CONTROLLER, "tau1", PLANT, "tau1"),
    (CONTROLLER, "tau2", PLANT, "tau2"),
)
# the controller's inputs the plant feeds, {controller input: plant output} (a logged run replayed into a controller)
PLANT_TO_CONTROLLER = {end: start for comp, start, end_comp, end in CONNECTIONS
                       if comp == PLANT and end_comp == CONTROLLER}


def fmu_path(component: str, fmi_version: int = 2) -> Path:
    """Where `fivebar build` puts a component's FMU."""
    name = COMPONENTS[component] + ".fmu"
    return FMU_DIR / name if fmi_version == 2 else FMU_DIR / "fmi3" / name


def split_overrides(overrides: dict[str, object]) -> dict[str, dict[str, object]]:
    """{'plant.ee.m': 0.08, 'controller.ctrl.Kp': 400} -> per-component dicts; a bare name goes to both."""
    out: dict[str, dict[str, object]] = {PLANT: {}, CONTROLLER: {}}
    for key, value in overrides.items():
        comp, _, name = key.partition(".")
        if comp in out and name:
            out[comp][name] = value
        elif key in parameters.MODEL_KEYS:
            out[PLANT][key] = value
            out[CONTROLLER][key] = value
        else:
            raise KeyError(f"override '{key}': prefix it with 'plant.' or 'controller.' "
                           "(only model parameters may go to both)")
    return out


def shared_parameters(set_name: str = parameters.DEFAULT_SET) -> dict[str, float]:
    """The model parameters both components get from one parameter set (the SSV bound to both)."""
    ps = parameters.load(set_name)
    return dict(ps.model.to_dict())
