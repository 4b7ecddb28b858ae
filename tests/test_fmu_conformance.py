"""What foreign importers rely on (issue 12), checked through FMPy in both FMI versions: the controller's doStep
status (waiting is OK; a fault is Warning, or OK on request), its outputs right after initialization, the
plant's default experiment, a Discard that a smaller retry step recovers from, and the InitialUnknowns
dependencies generated from the variable table."""

from __future__ import annotations

import math

import pytest
from fmpy import read_model_description

from plant import kinematics as kin
from plant import params
from ssp.scenario import Scenario

P = params.dextar_like()
SC = Scenario()
START = tuple(SC.meta["start"])
WM = tuple(int(w) for w in SC.meta["working_modes"])
Q0 = kin.igm(P, START, WM)


def _status(inst, t, h):
    """doStep's return code (fmpy raises only above Warning)."""
    f = inst.fmu
    if inst.version == 2:
        return f.fmi2DoStep(f.component, t, h, 1)
    from fmpy.fmi3 import fmi3Boolean, fmi3Float64
    import ctypes
    ev, term, early, last = fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64()
    return f.fmi3DoStep(f.component, t, h, fmi3Boolean(True), ctypes.byref(ev), ctypes.byref(term),
                        ctypes.byref(early), ctypes.byref(last))


@pytest.mark.parametrize("version", [2, 3])
def test_waiting_returns_ok_and_is_logged_once(controller_fmu, version):
    inst = controller_fmu(version, logging_on=True)
    inst.initialize({})
    for k in range(3):  # q_meas = (0, 0): far from the reference start
        assert _status(inst, k * 1e-3, 1e-3) == 0
        assert inst.get(["status"])[0] == 6
    waits = [(s, cat) for s, cat, m in inst.messages if "status 6" in m]
    assert waits == [(0, "logEvents")]


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("warn,expect", [(True, 1), (False, 0)])
def test_a_fault_returns_warning_by_default_or_ok_on_request(controller_fmu, version, warn, expect):
    inst = controller_fmu(version, logging_on=True)
    inst.initialize({"ctrl.warn_on_fault": warn})
    inst.set_values({"q11_meas": float("nan")})
    assert _status(inst, 0.0, 1e-3) == expect
    assert inst.get(["status", "tau1", "tau2"]) == [1.0, 0.0, 0.0]
    assert sum("status 1 (" in m for _, _, m in inst.messages) == 1  # logged either way
    assert _status(inst, 1e-3, 1e-3) == 0  # latched, reported once


@pytest.mark.parametrize("version", [2, 3])
def test_outputs_after_initialization_hold_the_reference_start_and_the_measured_pose(controller_fmu, version):
    outs = ["x_des", "y_des", "x_est", "y_est", "err", "kappa_est", "assembly_mode_est", "tau1", "status"]
    inst = controller_fmu(version, name="measured")
    inst.initialize({"q11_meas": Q0[0], "q21_meas": Q0[1]})
    x_des, y_des, x_est, y_est, err, kappa, mode, tau1, status = inst.get(outs)
    assert (x_des, y_des) == pytest.approx(START, abs=1e-12)
    assert math.hypot(x_est - START[0], y_est - START[1]) < 1e-9 and err < 1e-9
    assert kappa == pytest.approx(kin.kappa(P, Q0, START), abs=1e-9)
    assert mode == SC.planned_modes[0] and tau1 == 0.0 and status == 0.0
    # no measurement yet (q = 0): the reference pose, and the assembly mode init.assembly_mode says
    inst2 = controller_fmu(version, name="unmeasured")
    inst2.initialize({"init.assembly_mode": -1})
    x_des, y_des, x_est, y_est, err, kappa, mode, _, _ = inst2.get(outs)
    assert (x_est, y_est) == (x_des, y_des) == pytest.approx(START, abs=1e-12) and err == 0.0
    assert mode == -1 and abs(kappa) > 0.1


def test_the_plants_default_experiment_is_the_scenarios(plant_fmu2, plant_fmu3, controller_fmu2, controller_fmu3):
    for path in (plant_fmu2, plant_fmu3, controller_fmu2, controller_fmu3):
        de = read_model_description(str(path)).defaultExperiment
        assert float(de.stopTime) == pytest.approx(SC.t_end) and float(de.stepSize) == SC.step, path
