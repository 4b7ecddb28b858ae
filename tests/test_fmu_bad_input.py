"""Bad input gets the error status and a logged sentence naming the variable and the value; nothing crashes,
nothing is silently clamped."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from fivebar.plant import kinematics as kin
from fivebar.plant import params

P = params.dextar_like()
ERROR = 3


def _set_err(inst, name, value):
    with pytest.raises(FMICallException) as e:
        inst.set_values({name: value})
    return e.value.status


def _enter_init(inst):
    if inst.version == 2:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
    else:
        inst.fmu.enterInitializationMode(startTime=0.0)


def _logged(inst, *fragments):
    errs = inst.errors()
    assert any(all(f in m for f in fragments) for m in errs), (fragments, errs)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name,value,fragment", [
    ("leg1.lp", -0.09, "leg1.lp = -0.09 must be > 0"),
    ("leg2.dist.m", -0.06, "leg2.dist.m = -0.06 must be > 0"),
    ("ee.m", -0.05, "ee.m = -0.05 must be >= 0"),
    ("leg1.ld", math.inf, "leg1.ld = inf is not finite"),
    ("base.d", math.nan, "base.d = nan is not finite"),
    ("solver.h_max", 0.0, "solver.h_max = 0 must be > 0"),
    ("encoder.noise_std", -1e-3, "encoder.noise_std = -0.001 must be >= 0"),
    ("encoder.counts_per_rev", -1, "encoder.counts_per_rev = -1 must be >= 0"),
    ("init.working_mode1", 0, "init.working_mode1 = 0 must be +1 or -1"),
    ("cam.rate", -200.0, "cam.rate = -200 must be > 0"),  # the camera as mounted (issue 23)
    ("cam.rotation", 4.0, "cam.rotation = 4 must be <= 3.14159"),
    ("cam.age_jitter", -1e-3, "cam.age_jitter = -0.001 must be >= 0"),
    ("cam.offset_x", math.nan, "cam.offset_x = nan is not finite"),
])
def test_invalid_parameter_is_an_error_naming_variable_and_value(plant_fmu, version, name, value, fragment):
    inst = plant_fmu(version)
    before = None
    assert _set_err(inst, name, value) == ERROR
    _logged(inst, "Set", fragment)
    # the value was not stored (not clamped either): a reset instance still has the start value
    inst.fmu.reset()
    _enter_init(inst)
    before = inst.get([name])[0]
    assert before != value and math.isfinite(before)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_an_error(plant_fmu, version, value):
    inst = plant_fmu(version)
    inst.initialize({})
    inst.step(1e-3)
    assert _set_err(inst, "tau1", value) == ERROR
    _logged(inst, "tau1 = ", "is not finite")
    # error state: stepping is refused until reset
    with pytest.raises(FMICallException):
        inst.step(1e-3)


def _type2_pose(wm=(-1, 1)):
    """A point on the Type 2 locus on x = 0 (bisection on kappa)."""
    def k(y):
        x = np.array([0.0, y])
        return kin.kappa(P, kin.igm(P, x, wm), x)
    lo, hi = 0.08, 0.10
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if k(lo) * k(mid) > 0 else (lo, mid)
    return 0.0, 0.5 * (lo + hi)


def _degenerate_pose():
    """Elbows coincide (equal lengths): A12 = A22 on the y axis; the pose is l_d away from them."""
    h = math.sqrt(P.leg1.lp ** 2 - (P.d / 2) ** 2)
    x = np.array([P.leg1.ld * math.cos(0.5), h + P.leg1.ld * math.sin(0.5)])
    for wm in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        qa = kin.igm(P, x, wm)
        if kin.classify(P, qa, x) == kin.Configuration.DEGENERATE:
            return (float(x[0]), float(x[1])), wm
    raise AssertionError("no working modes put the elbows together")


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("case", ["unreachable", "type2", "type1", "degenerate", "com_off_link"])
def test_bad_initial_pose_or_geometry_is_an_error_at_exit_initialization(plant_fmu, version, case):
    start = {"init.working_mode1": -1, "init.working_mode2": 1}
    if case == "unreachable":
        start.update({"init.x": 0.0, "init.y": 0.3})
        frag = ("init.x = 0, init.y = 0.3", "out of reach of leg 1")
    elif case == "type2":
        x, y = _type2_pose()
        start.update({"init.x": x, "init.y": y})
        frag = ("Type 2 singularity", "kappa = ")
    elif case == "type1":
        r = (P.leg1.lp + P.leg1.ld) * (1 - 1e-9)
        start.update({"init.x": -P.d / 2 + r * math.cos(math.radians(60)), "init.y": r * math.sin(math.radians(60)),
                      "init.working_mode1": 1})
        frag = ("Type 1 singularity",)
    elif case == "degenerate":
        (x, y), wm = _degenerate_pose()
        start.update({"init.x": x, "init.y": y, "init.working_mode1": wm[0], "init.working_mode2": wm[1]})
        frag = ("elbows on top of each other",)
    else:
        start.update({"leg2.dist.c": 0.2})
        frag = ("leg2.dist.c = 0.2 must lie on the link",)
    inst = plant_fmu(version)
    _enter_init(inst)
    inst.set_values(start)
    with pytest.raises(FMICallException) as e:
        inst.fmu.exitInitializationMode()
    assert e.value.status == ERROR
    _logged(inst, "ExitInitializationMode", *frag)


@pytest.mark.parametrize("version", [2, 3])
def test_wrong_call_order_is_an_error(plant_fmu, version):
    inst = plant_fmu(version)
    with pytest.raises(FMICallException) as e:
        inst.fmu.doStep(0.0, 1e-3)
    assert e.value.status == ERROR
    _logged(inst, "DoStep", "not allowed in state Instantiated")
    inst.fmu.reset()
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    _logged(inst, "ExitInitializationMode", "not allowed in state Instantiated")


@pytest.mark.parametrize("version", [2, 3])
def test_mismatching_communication_point_and_negative_step_are_errors(plant_fmu, version):
    inst = plant_fmu(version)
    inst.initialize({})
    inst.step(1e-3)
    with pytest.raises(FMICallException) as e:
        inst.fmu.doStep(0.5, 1e-3)
    assert e.value.status == ERROR
    _logged(inst, "currentCommunicationPoint = 0.5", "does not match", "0.001")
    inst.fmu.reset()
    inst.initialize({})
    with pytest.raises(FMICallException) as e:
        inst.fmu.doStep(0.0, -1e-3)
    assert e.value.status == ERROR
    _logged(inst, "communicationStepSize = -0.001 must be finite and > 0")


@pytest.mark.parametrize("version", [2, 3])
def test_setting_outputs_fixed_parameters_after_init_or_unknown_references_is_an_error(plant_fmu, version):
    inst = plant_fmu(version)
    inst.initialize({})
    assert _set_err(inst, "x", 0.1) == ERROR
    _logged(inst, "x (value reference", "cannot be set")
    inst.fmu.reset()
    inst.initialize({})
    assert _set_err(inst, "leg1.lp", 0.1) == ERROR
    _logged(inst, "leg1.lp is a fixed parameter")
    inst.fmu.reset()
    inst.initialize({})
    with pytest.raises(FMICallException):
        (inst.fmu.getReal if version == 2 else inst.fmu.getFloat64)([9999])
    _logged(inst, "unknown value reference 9999")


@pytest.mark.parametrize("version", [2, 3])
def test_wrong_instantiation_token_is_refused_with_a_message(plant_unzipdirs, fmi2_callbacks_fn, version):
    from fmpy import read_model_description

    md = read_model_description(plant_unzipdirs[version])
    msgs = []
    if version == 2:
        from fmpy.fmi2 import FMU2Slave

        fmu = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=str(plant_unzipdirs[2]),
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bad")
        cb = fmi2_callbacks_fn(lambda status, category, message: msgs.append(message))
        with pytest.raises(Exception, match="instantiate"):
            fmu.instantiate(callbacks=cb)
    else:
        from fmpy.fmi3 import FMU3Slave

        fmu = FMU3Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=str(plant_unzipdirs[3]),
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bad")
        with pytest.raises(Exception, match="instantiate"):
            fmu.instantiate(logMessage=lambda env, s, c, m: msgs.append(m.decode()))
    fmu.freeLibrary()
    assert any("{00000000-0000-0000-0000-000000000000} does not match" in m for m in msgs), msgs


@pytest.mark.parametrize("version", [2, 3])
def test_step_that_cannot_be_integrated_is_discarded_and_the_state_kept(plant_fmu, version):
    """A finite but absurd torque overflows the integration: Discard (FMI: the step could not be completed),
    the state stays at the step's start, and the instance stays usable (the retry itself: test_fmu_conformance)."""
    inst = plant_fmu(version)
    inst.initialize({})
    inst.step(1e-3)
    before = inst.get(["x", "y", "kappa"])
    inst.set(tau1=1e300, tau2=-1e300)
    with pytest.raises(FMICallException) as e:
        inst.fmu.doStep(inst.t, 1e-3)
    assert e.value.status == 2  # Discard
    assert any("integration from t = 0.001" in m and "state kept at t" in m for s, _, m in inst.messages if s == 2)
    assert inst.get(["x", "y", "kappa"]) == before
    if version == 2:
        from fmpy.fmi2 import fmi2Terminated, fmi2LastSuccessfulTime

        assert inst.fmu.getBooleanStatus(fmi2Terminated) == 0  # the FMU does not ask to stop
        assert inst.fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(1e-3)
    inst.set(tau1=0.0, tau2=0.0)
    inst.fmu.doStep(inst.t, 1e-3)  # still at t = 1 ms: a sane step goes on from there
    assert inst.get(["x", "y"]) == pytest.approx(before[:2], abs=1e-6)
