"""Bad input to the controller FMU: invalid parameters are FMI errors naming variable and value (as the Python
reference's ControllerError names them); a missing or malformed trajectory names the file and the line; wrong
call order is refused; at run time a non-finite or out-of-range measurement gives zero torque and a status code
(logged once, latched until reset), never an FMI error that would leave the last torque applied."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from fivebar.controller import trajectory as trj
from fivebar.controller.laws import LAW_NAMES
from fivebar.controller.python_controller import ControllerError, PythonController
from fivebar.controller.trajectory import TrajectoryFileError
from fivebar.plant import kinematics as kin
from fivebar.plant import params

P = params.dextar_like()
WM = (-1, 1)
START = np.array([0.05, 0.125])  # the default trajectory's first pose
Q0 = kin.igm(P, START, WM)


def _enter_init(inst):
    if inst.version == 2:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
    else:
        inst.fmu.enterInitializationMode(startTime=0.0)


def _logged(inst, *fragments):
    errs = [m for _, _, m in inst.messages]
    assert any(all(f in m for f in fragments) for m in errs), (fragments, errs)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name,value,fragment", [
    ("ctrl.Kp", -900.0, "ctrl.Kp = -900 must be >= 0"),
    ("ctrl.Kd", math.nan, "ctrl.Kd = nan is not finite"),
    ("ctrl.Ki", math.inf, "ctrl.Ki = inf is not finite"),
    ("ctrl.tau_max", 0.0, "ctrl.tau_max = 0 must be > 0"),
    # one past the last law of the one table (controller.laws.LAW_NAMES)
    ("ctrl.law", max(LAW_NAMES) + 1, f"ctrl.law = {max(LAW_NAMES) + 1} must be <= {max(LAW_NAMES)}"),
    ("ctrl.joint_model", 2, "ctrl.joint_model = 2 must be <= 1"),
    ("ctrl.joint_eps_sing", -0.01, "ctrl.joint_eps_sing = -0.01 must be >= 0"),  # law 3's own band (issue 24)
    ("ctrl.law", -1, "ctrl.law = -1 must be >= 0"),
    ("est.method", 2, "est.method = 2 must be <= 1"),
    ("est.pose_source", 5, "est.pose_source = 5 must be <= 2"),  # 2: fused (issue 14)
    ("est.init_tol", 0.0, "est.init_tol = 0 must be > 0"),
    ("est.accel_std", -0.1, "est.accel_std = -0.1 must be >= 0"),
    ("init.assembly_mode", 2, "init.assembly_mode = 2 must be <= 1"),
    ("leg1.lp", -0.09, "leg1.lp = -0.09 must be > 0"),
    ("encoder.counts_per_rev", -1, "encoder.counts_per_rev = -1 must be >= 0"),
    ("est.cam_rotation", -4.0, "est.cam_rotation = -4 must be >= -3.14159"),  # the camera as mounted (issue 23)
    ("est.cam_max_age", 1.0, "est.cam_max_age = 1 must be <= 0.5"),  # beyond what the history holds at 1 kHz
    ("est.cam_adapt", -1.0, "est.cam_adapt = -1 must be >= 0"),
    ("ctrl.actuation_delay", -1e-3, "ctrl.actuation_delay = -0.001 must be >= 0"),  # the master's timing (issue 24)
    ("ctrl.actuation_delay", 0.06, "ctrl.actuation_delay = 0.06 must be <= 0.05"),  # what the ages may be
    ("ctrl.actuation_delay", math.nan, "ctrl.actuation_delay = nan is not finite"),
])
def test_invalid_parameter_is_an_fmi_error_naming_it_and_the_python_reference_refuses_it_too(
        controller_fmu, version, name, value, fragment):
    inst = controller_fmu(version)
    _enter_init(inst)
    with pytest.raises(FMICallException):
        inst.set_values({name: value})
    _logged(inst, "Set", fragment)
    assert inst.get([name])[0] != value  # not stored, not clamped
    py = PythonController({name: value})
    with pytest.raises(ControllerError, match=name.replace(".", r"\.")):
        py.initialize()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("values,fragment", [
    ({"ctrl.eps_sing": 1.5}, "ctrl.eps_sing = 1.5 must be < 1"),
    ({"ctrl.joint_eps_sing": 1.0}, "ctrl.joint_eps_sing = 1 must be < 1"),
    ({"leg1.prox.c": 0.2}, "leg1.prox.c = 0.2 must lie on the link"),
    ({"base.d": 0.5}, "base.d = 0.5 is too wide"),
    ({"est.cam_adapt": 0.5}, "est.cam_adapt = 0.5 must be 0 (off) or >= 1"),
    ({"ctrl.actuation_delay": 1e-3, "est.pose_source": 1}, "ctrl.actuation_delay > 0 needs the encoders"),
])
def test_inconsistent_parameters_are_refused_at_exit_initialization(controller_fmu, version, values, fragment):
    inst = controller_fmu(version)
    _enter_init(inst)
    inst.set_values(values)
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    _logged(inst, "ExitInitializationMode", fragment)
    with pytest.raises(ControllerError):
        PythonController(values).initialize()


def _bad_csv(tmp_path, name, lines):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


GOOD = ["t,x,y,vx,vy,ax,ay", "0,0.05,0.125,0,0,0,0", "0.0005,0.05,0.125,0,0,0,0", "0.001,0.05,0.125,0,0,0,0"]


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("case,lines,where", [
    ("header", ["t,x,y,vx,vy,ax"] + GOOD[1:], ":1: header"),
    ("number", GOOD[:3] + ["0.001,0.05,zero,0,0,0,0"], ":4: not a number"),
    ("count", GOOD[:2] + ["0.0005,0.05,0.125,0,0,0"] + GOOD[3:], ":3: 6 values"),
    ("blank", GOOD[:2] + [""] + GOOD[3:], ":3: blank line"),
    ("nan", GOOD[:3] + ["0.001,0.05,nan,0,0,0,0"], ":4: y not finite"),
    ("grid", GOOD[:3] + ["0.0011,0.05,0.125,0,0,0,0"], ":4: t = 0.0011 is off the uniform grid"),
    ("start", ["t,x,y,vx,vy,ax,ay", "0.1,0.05,0.125,0,0,0,0", "0.2,0.05,0.125,0,0,0,0"], ":2: t = 0.1"),
    ("coarse", ["t,x,y,vx,vy,ax,ay", "0,0.05,0.125,0,0,0,0", "0.01,0.05,0.125,0,0,0,0"], "coarser than"),
    ("short", GOOD[:2], "1 data row(s)"),
])
def test_malformed_trajectory_names_file_and_line_like_the_python_reference(controller_fmu, tmp_path, version,
                                                                            case, lines, where):
    path = _bad_csv(tmp_path, f"bad_{case}.csv", lines)
    inst = controller_fmu(version)
    _enter_init(inst)
    inst.set_values({"ref.file": str(path)})
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    _logged(inst, "ExitInitializationMode", f"{path}", where)
    with pytest.raises(TrajectoryFileError) as e:
        trj.load_csv(path)
    assert str(path) in str(e.value)
    if where.startswith(":"):
        assert where.split(" ")[0] in str(e.value)  # the same line number


@pytest.mark.parametrize("version", [2, 3])
def test_missing_trajectory_file_is_named(controller_fmu, tmp_path, version):
    inst = controller_fmu(version)
    _enter_init(inst)
    missing = tmp_path / "nowhere" / "traj.csv"
    inst.set_values({"ref.file": str(missing)})
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    _logged(inst, str(missing), "no such file")


@pytest.mark.parametrize("version", [2, 3])
def test_wrong_call_order_is_refused(controller_fmu, version):
    inst = controller_fmu(version)
    with pytest.raises(FMICallException):
        inst.fmu.doStep(0.0, 1e-3)  # before initialization
    _logged(inst, "DoStep", "not allowed in state Instantiated")
    inst2 = controller_fmu(version, name="c2")
    inst2.initialize({})
    with pytest.raises(FMICallException):
        inst2.set_values({"ctrl.Kp": 400.0})  # a fixed parameter after initialization
    _logged(inst2, "ctrl.Kp is a fixed parameter")
    inst3 = controller_fmu(version, name="c3")
    inst3.initialize({})
    with pytest.raises(FMICallException):
        inst3.set_values({"tau1": 0.1})  # an output
    _logged(inst3, "tau1", "cannot be set")


def _good_inputs():
    return {"q11_meas": Q0[0], "q21_meas": Q0[1], "dq11_meas": 0.0, "dq21_meas": 0.0, "x_meas": START[0],
            "y_meas": START[1]}


OUT = ("tau1", "tau2", "status", "saturated")


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name,value,code,params_", [
    ("q11_meas", math.nan, 1, {}),
    ("dq21_meas", -math.inf, 1, {}),
    ("x_meas", math.nan, 1, {"est.pose_source": 1}),
    ("q21_meas", 20.0, 2, {}),
    ("dq11_meas", 2e3, 2, {}),
    ("x_meas", 0.5, 2, {"est.pose_source": 1}),
    # a joint reading's age (issue 23 item 4): not finite, negative, older than the estimators take
    ("q11_meas_age", math.nan, 1, {}),
    ("q21_meas_age", -1e-3, 2, {}),
    ("q11_meas_age", 0.06, 2, {"est.method": 0}),
])
def test_bad_measurement_at_run_time_gives_zero_torque_and_a_latched_status_logged_once(
        controller_fmu, version, name, value, code, params_):
    inst = controller_fmu(version, logging_on=True)
    inst.initialize({"ctrl.Kp": 900.0, **params_})
    py = PythonController(params_)
    py.initialize()
    for k in range(5):  # a few good steps: a torque is commanded (the reference moves off rest later)
        inst.set_values(_good_inputs())
        inst.step(1e-3)
        py.set_inputs(**_good_inputs())
        py.do_step(k * 1e-3, 1e-3)
    assert inst.get(["status"])[0] == 0
    bad = {**_good_inputs(), name: value}
    for k in range(5, 10):
        inst.set_values(bad if k == 5 else _good_inputs())  # one bad sample, then good ones again
        inst.step(1e-3)  # Warning at most: fmpy raises on Error
        tau1, tau2, status, sat = inst.get(OUT)
        assert (tau1, tau2, status, sat) == (0.0, 0.0, float(code), 0.0)
        py.set_inputs(**(bad if k == 5 else _good_inputs()))
        assert py.do_step(k * 1e-3, 1e-3) == code
    faults = [m for s, _, m in inst.messages if f"status {code} (" in m]
    assert len(faults) == 1 and name in faults[0], faults
    assert sum(f"status {code} (" in m for m in py.log_messages) == 1
    inst.fmu.reset()  # latched until reset
    inst.initialize({**params_})
    inst.set_values(_good_inputs())
    inst.step(1e-3)
    assert inst.get(["status"])[0] == 0


@pytest.mark.parametrize("version", [2, 3])
def test_table_with_crlf_and_blanks_around_numbers_is_read_like_the_python_player(controller_fmu, replay_fmu_fn,
                                                                                    tmp_path, version):
    """What load_csv accepts, the FMU accepts, with the same values: CRLF line ends, spaces around cells."""
    from fivebar.controller.python_controller import replay

    rows = ["t, x, y, vx, vy, ax, ay"] + [f"{k * 5e-4:g}, {0.05 + 1e-4 * k:.6f} ,0.125,0.2,0,0,0" for k in range(40)]
    path = tmp_path / "crlf.csv"
    path.write_bytes(("\r\n".join(rows) + "\r\n").encode())
    table = trj.load_csv(path)
    assert len(table.t) == 40
    t = np.arange(25) * 1e-3
    q = kin.igm(P, START, WM)
    inputs = {"q11_meas": np.full(25, q[0]), "q21_meas": np.full(25, q[1])}
    prm = {"ref.file": str(path)}
    py = replay(prm, t, inputs, 1e-3)
    c = replay_fmu_fn(controller_fmu(version), prm, t, inputs, 1e-3)
    assert np.array_equal(py["x_des"], c["x_des"]) and py["x_des"][10] == pytest.approx(0.05 + 1e-4 * 20)
    assert np.abs(py["tau1"] - c["tau1"]).max() <= 1e-12


@pytest.mark.parametrize("version", [2, 3])
def test_a_dgm_reading_that_fits_no_branch_is_status_3_in_both_layers(controller_fmu, version):
    """est.method 0 (the DGM): readings whose circles miss by more than the calibration tolerance (1 mm) fit no
    branch: status 3, zero torque, logged once, never a silent jump (issue 22)."""
    params_ = {"est.method": 0}
    inst = controller_fmu(version, logging_on=True)
    inst.initialize(params_)
    py = PythonController(params_)
    py.initialize()
    for k in range(3):
        inst.set_values(_good_inputs())
        inst.step(1e-3)
        py.set_inputs(**_good_inputs())
        py.do_step(k * 1e-3, 1e-3)
    assert inst.get(["status"])[0] == 0
    bad = {**_good_inputs(), "q11_meas": math.pi, "q21_meas": 0.0}  # elbows 0.298 m apart, links 0.18 m
    inst.set_values(bad)
    inst.step(1e-3)
    py.set_inputs(**bad)
    assert py.do_step(3e-3, 1e-3) == 3
    tau1, tau2, status, _ = inst.get(OUT)
    assert (tau1, tau2, status) == (0.0, 0.0, 3.0)
    faults = [m for s, _, m in inst.messages if "status 3 (" in m]
    assert len(faults) == 1 and "DGM: " in faults[0] and "cannot meet" in faults[0], faults
    assert sum("status 3 (" in m and "cannot meet" in m for m in py.log_messages) == 1
