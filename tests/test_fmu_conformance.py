"""What foreign importers rely on (issue 12), checked through FMPy in both FMI versions: the controller's doStep
status (waiting is OK; a fault is Warning, or OK on request), its outputs right after initialization, the
plant's default experiment, a Discard that a smaller retry step recovers from, and the InitialUnknowns
dependencies generated from the variable table."""

from __future__ import annotations

import math

import pytest
from fmpy import read_model_description

from fivebar.plant import kinematics as kin
from fivebar.plant import params
from fivebar.ssp.scenario import Scenario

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


@pytest.mark.parametrize("version", [2, 3])
def test_a_discarded_step_is_retried_with_a_smaller_step(plant_fmu, version):
    """1e5 N m over 1 ms drives the plant into a singular KKT matrix (Discard); over 0.1 ms it integrates. After
    the Discard the instance stays at t in step mode (FMI 3: terminateSimulation = false, lastSuccessfulTime = t),
    so a master halving its step goes on without restoring a state."""
    import ctypes
    inst = plant_fmu(version, logging_on=True)
    inst.initialize({})
    inst.step(1e-3)
    before = inst.get(["x", "y", "kappa"])
    inst.set(tau1=1e5, tau2=-1e5)
    f = inst.fmu
    from fmpy.fmi1 import FMICallException
    with pytest.raises(FMICallException) as e:
        if version == 2:
            f.fmi2DoStep(f.component, 1e-3, 1e-3, 1)
        else:
            from fmpy.fmi3 import fmi3Boolean, fmi3Float64
            ev, term, early, last = fmi3Boolean(), fmi3Boolean(True), fmi3Boolean(), fmi3Float64()
            f.fmi3DoStep(f.component, 1e-3, 1e-3, fmi3Boolean(True), ctypes.byref(ev), ctypes.byref(term),
                         ctypes.byref(early), ctypes.byref(last))
    assert e.value.status == 2  # Discard
    if version == 3:
        assert not term.value and last.value == pytest.approx(1e-3)
    assert inst.get(["x", "y", "kappa"]) == before
    assert _status(inst, 1e-3, 1e-4) == 0  # the retry, from the same t
    after = inst.get(["x", "y"])
    assert after != before[:2] and all(math.isfinite(v) for v in after)
    inst.set(tau1=0.0, tau2=0.0)
    assert _status(inst, 1.1e-3, 1e-3) == 0  # and the run goes on
    assert not inst.errors()


@pytest.mark.parametrize("which", ["plant_fmu2", "plant_fmu3", "controller_fmu2", "controller_fmu3"])
def test_initial_unknowns_declare_the_dependencies_of_the_variable_table(request, which):
    from fivebar.build_scripts.generate import initial_dependencies
    from fivebar.build_scripts.variables import FMUS
    md = read_model_description(str(request.getfixturevalue(which)))
    table = FMUS[md.coSimulation.modelIdentifier].variables()
    by_name = {v.name: v for v in table}
    unknowns = {u.variable.name: u for u in md.initialUnknowns}
    assert set(unknowns) == {v.name for v in table if v.causality == "output"}
    for name, u in unknowns.items():
        assert u.dependencies is not None, name  # declared, so no importer assumes full dependency
        assert {d.name for d in u.dependencies} == {k.name for k in initial_dependencies(by_name[name], table)}, name
        assert all(d.causality in ("input", "parameter") for d in u.dependencies)
    ins = lambda n: {d.name for d in unknowns[n].dependencies if d.causality == "input"}  # noqa: E731
    if "tau1" in unknowns:  # controller: torque depends on nothing at initialization (this breaks the loop)
        assert ins("tau1") == ins("tau2") == set() and ins("x_des") == {"x_ref", "y_ref"}
        assert {"q11_meas", "q21_meas", "x_meas", "y_meas"} <= ins("kappa_est")
    else:  # plant: no output depends on the torque inputs at initialization
        assert all(ins(n) == set() for n in unknowns)


@pytest.mark.parametrize("version", [2, 3])
def test_controller_initial_outputs_depend_on_no_input_the_table_leaves_out(controller_fmu, version):
    """Perturb each input before exitInitializationMode: only outputs that declare it may move."""
    from fivebar.build_scripts.variables import FMUS
    table = {v.name: v for v in FMUS["FiveBarController"].variables()}
    outputs = [n for n, v in table.items() if v.causality == "output"]
    base_inputs = {"q11_meas": Q0[0], "q21_meas": Q0[1], "x_meas": START[0], "y_meas": START[1]}
    inst = controller_fmu(version, name="base")
    inst.initialize(base_inputs)
    base = dict(zip(outputs, inst.get(outputs)))
    moved_any = set()
    for k, name in enumerate(v.name for v in table.values() if v.causality == "input"):
        other = controller_fmu(version, name=f"p{k}")
        other.initialize({**base_inputs, name: base_inputs.get(name, 0.0) + 1e-4})
        moved = {o for o, val in zip(outputs, other.get(outputs)) if val != base[o]}
        assert all(name in table[o].init_inputs for o in moved), (name, moved)
        moved_any |= moved
        other.free()
    assert {"x_est", "y_est", "kappa_est"} <= moved_any  # the declared dependencies are real


@pytest.mark.parametrize("version", [2, 3])
def test_initial_unknowns_are_computed_in_initialization_mode_from_what_is_set(controller_fmu, version):
    """An importer reads the initial unknowns in initialization mode, sets the other FMU's inputs, and reads
    again: the controller's outputs follow the inputs set so far, and equal the values after exit."""
    outs = ["x_des", "y_des", "x_est", "y_est", "kappa_est", "assembly_mode_est", "tau1", "status"]
    inst = controller_fmu(version, logging_on=True)
    f = inst.fmu
    if version == 2:
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
    else:
        f.enterInitializationMode(startTime=0.0)
    unmeasured = inst.get(outs)
    assert unmeasured[:4] == pytest.approx([*START, *START], abs=1e-12)  # no measurement: the reference pose
    inst.set_values({"q11_meas": Q0[0] + 1e-3, "q21_meas": Q0[1]})  # a consistent, slightly offset measurement
    measured = inst.get(outs)
    assert measured[:2] == unmeasured[:2] and measured[2:4] != unmeasured[2:4]
    f.exitInitializationMode()
    assert inst.get(outs) == measured
    assert sum("ref.file:" in m for _, _, m in inst.messages) == 1  # the table is read once
