"""The plant's error-controlled Dormand-Prince 5(4) (solver.tol > 0, fb_integrate_dp54) and the work-precision
study of `fivebar bench --section plant-accuracy` (ssp/bench/accuracy.py), at small size."""

from __future__ import annotations

import ctypes as C
import math

import numpy as np
import pytest

from fivebar.plant import params
from fivebar.plant.simulation import Plant
from fivebar.ssp.bench import accuracy as ba
from fivebar.ssp.bench import reference
from fivebar.ssp import system
from fivebar.ssp.scenario import Scenario
from test_c_core import c_params  # the core's ctypes structures (tests/ is on sys.path)

D = C.c_double


@pytest.fixture(scope="module")
def scenario_torques(fmu_build):
    ref = reference.reference_run()  # one closed-loop run of the default scenario: the torque of every step
    return ref["tau"], ref["t"]


def _core_replay(lib, tau, method: str, h_max: float, tol: float = 0.0):
    """x, y after each step of the torque sequence through the C core, and the DP steps tried per step."""
    sc = Scenario()
    pp = sc.parameters()[system.PLANT]
    p = params.load().model
    cp = c_params(p)
    q0, dq0 = Plant(p, pp["init.x"], pp["init.y"], (pp["init.working_mode1"], pp["init.working_mode2"])).state
    q, dq = (D * 4)(*q0), (D * 4)(*dq0)
    h_next, n = D(0.0), C.c_long(0)
    out, steps = np.empty((len(tau), 2)), 0
    x = (D * 2)()
    for k in range(len(tau)):
        t2 = (D * 2)(*tau[k])
        if method == "rk4":
            st = lib.fb_integrate(C.byref(cp), q, dq, t2, D(1e-3), D(h_max))
        else:
            st = lib.fb_integrate_dp54(C.byref(cp), q, dq, t2, D(1e-3), D(h_max), D(tol), C.byref(h_next),
                                       C.byref(n))
            steps += n.value
        assert st == 0
        lib.fb_end_effector(C.byref(cp), q, x)
        out[k] = x[:]
    return out, steps / len(tau)


def test_dp54_meets_1e9_m_over_the_whole_scenario_with_few_steps_and_converges(fivebar_core, scenario_torques):
    tau, _ = scenario_torques
    ref, _ = _core_replay(fivebar_core, tau, "rk4", 1e-5)  # 1.8e-12 m from a 1e-6 s reference (the study)
    err, steps = {}, {}
    for tol in (1e-6, 1e-8, 1e-10):
        xy, steps[tol] = _core_replay(fivebar_core, tau, "dp54", 1e-3, tol)
        err[tol] = float(np.max(np.hypot(*(xy - ref).T)))
    assert err[1e-8] <= 1e-9, err
    assert err[1e-10] < err[1e-8] < err[1e-6]  # tighter tolerance, smaller error
    # fewer than 3 steps per 1 ms step on average (RK4 at h_max = 1e-4 s: 10 substeps)
    assert 1.0 <= steps[1e-8] < 3.0 and steps[1e-6] < steps[1e-8] < steps[1e-10]


def test_dp54_bad_arguments_fail_cleanly(fivebar_core):
    cp = c_params(params.load().model)
    sc = Scenario()
    pp = sc.parameters()[system.PLANT]
    q0, dq0 = Plant(params.load().model, pp["init.x"], pp["init.y"],
                    (pp["init.working_mode1"], pp["init.working_mode2"])).state
    q, dq = (D * 4)(*q0), (D * 4)(*dq0)
    bad_tau = (D * 2)(math.nan, 0.0)
    assert fivebar_core.fb_integrate_dp54(C.byref(cp), q, dq, bad_tau, D(1e-3), D(1e-3), D(1e-8), None, None) != 0


def test_plant_fmu_with_solver_tol_follows_the_fine_rk4_reference(fmu_build, scenario_torques):
    tau, t = scenario_torques
    n = 1200  # the first 1.2 s: start from rest (friction sticking) into the motion
    sc = Scenario()
    ref = ba._replay(sc, {"solver.h_max": 1e-5, "solver.tol": 0.0}, tau[:n], t[:n])
    dp = ba._replay(sc, {"solver.h_max": 1e-3, "solver.tol": 1e-8}, tau[:n], t[:n])
    rk = ba._replay(sc, {"solver.h_max": 1e-3, "solver.tol": 0.0}, tau[:n], t[:n])
    e_dp = float(np.max(np.hypot(*(dp - ref).T)))
    e_rk = float(np.max(np.hypot(*(rk - ref).T)))
    assert e_dp <= 1e-9 < e_rk  # the same h_max in RK4 is far off: the tolerance is what acts


@pytest.mark.parametrize("value,fragment", [
    (1e-20, "solver.tol = 1e-20 must be 0 (fixed-step RK4) or >= 1e-13"),
    (-1e-3, "solver.tol = -0.001 must be >= 0"),
])
def test_invalid_solver_tol_is_an_error_naming_it(fmu_build, value, fragment):
    from fivebar.ssp.cengine import CEngine
    from fivebar.ssp.master import CoSimulationError

    sc = Scenario(plant_overrides={"solver.tol": value})
    with CEngine(parameters=sc.parameters()) as e:
        with pytest.raises(CoSimulationError, match="solver.tol") as ex:
            e.run(0.01, 1e-3)
    assert fragment in str(ex.value)


def test_work_precision_study_prints_error_and_cost_rows(fmu_build, monkeypatch):
    monkeypatch.setattr(ba, "RK4_STEPS", (1e-4, 5e-4))
    monkeypatch.setattr(ba, "DP54_TOLS", (1e-8,))
    res = ba.study(quick=True)
    assert res["crossings"] == 2 and 0 < res["stick_fraction"] < 1
    table = {(e["method"], e["solver.h_max"]): e for e in res["table"]}
    assert set(table) == {("rk4", 1e-4), ("rk4", 5e-4), ("dp54", 1e-3)}
    assert table[("rk4", 1e-4)]["replay_error_m"] < table[("rk4", 5e-4)]["replay_error_m"]
    assert table[("dp54", 1e-3)]["replay_error_m"] <= ba.ERROR_TARGET_M
    assert all(e["plant_us_mean"] > 0 for e in res["table"])
    text = ba.format_study(res)
    assert "replay err" in text and "dp54" in text and len(text.splitlines()) == 2 + 3 + 1


def _do_step(inst, t: float, h: float) -> int:
    """fmi2DoStep's status (FMPy raises above Warning)."""
    from fmpy.fmi1 import FMICallException
    f = inst.fmu
    try:
        return f.fmi2DoStep(f.component, t, h, 1)
    except FMICallException as exc:
        return exc.status


def _state_bytes(inst) -> bytes:
    f = inst.fmu
    s = f.getFMUstate()
    try:
        return bytes(f.serializeFMUstate(s))
    finally:
        f.freeFMUstate(s)


def test_a_discarded_dp54_step_leaves_the_whole_state_as_it_was_carried_step_and_sensor_included(plant_fmu):
    """With the external sensor at 10 kHz a 1 ms step integrates in ten pieces, each carrying DP54's step to the
    next; at solver.tol = 1e-13 (the least the plant takes) 1e9 N m drives the step below its minimum in a later
    piece: a Discard naming it. The serialized state (q, dq, the carried step, the sensor's queue and draws)
    then equals the state before the step, byte for byte, and the run goes on with sane torques."""
    inst = plant_fmu(2, logging_on=True)
    inst.initialize({"solver.tol": 1e-13, "cam.enabled": 1, "cam.rate": 1e4})
    for _ in range(20):  # 200 samples taken: the queue of 64 has wrapped (a free slot held an older sample)
        inst.step(1e-3)
    inst.set(tau1=1e9, tau2=-1e9)
    before = _state_bytes(inst)
    assert _do_step(inst, inst.t, 1e-3) == 2  # Discard
    discards = [m for s, _, m in inst.messages if s == 2]
    assert len(discards) == 1 and "Dormand-Prince step below 1e-12 s: solver.tol cannot be met" in discards[0]
    assert _state_bytes(inst) == before
    inst.set(tau1=0.01, tau2=-0.01)
    assert _do_step(inst, inst.t, 1e-3) == 0


def test_the_minimum_step_bounds_the_cores_rejections_and_leaves_its_arguments(fivebar_core):
    """fb_integrate_dp54 at tol 1e-13 under 1e9 N m (the FMU case above): FB_ERR_MIN_STEP (7), with q, dq and
    the carried step untouched."""
    p = params.load().model
    cp = c_params(p)
    sc = Scenario()
    pp = sc.parameters()[system.PLANT]
    q0, dq0 = Plant(p, pp["init.x"], pp["init.y"], (pp["init.working_mode1"], pp["init.working_mode2"])).state
    q, dq = (D * 4)(*q0), (D * 4)(*dq0)
    h_next, n = D(2.5e-4), C.c_long(0)
    st = fivebar_core.fb_integrate_dp54(C.byref(cp), q, dq, (D * 2)(1e9, -1e9), D(1e-3), D(1e-4), D(1e-13),
                                        C.byref(h_next), C.byref(n))
    assert st == 7
    assert list(q) == list(q0) and list(dq) == list(dq0) and h_next.value == 2.5e-4
def test_a_sample_lost_to_a_full_sensor_queue_is_counted_and_warned_at_1_10_100(plant_fmu):
    """A communication step longer than the queue holds at the sensor's rate: CAM_QUEUE + 6 samples taken in one
    step before any is delivered (the plant delivers at the step's end), so every step loses samples and says so
    at the 1st, 10th and 100th lost one, with a Warning, never worse. (A latency alone cannot overflow it: the
    initialization bounds latency x rate below the queue.)"""
    from fivebar.build_scripts.variables import CAM_QUEUE
    rate = 200.0
    cam = {"cam.enabled": 1, "cam.rate": rate, "cam.latency": 0.1}
    h = (CAM_QUEUE + 6) / rate
    inst = plant_fmu(2, logging_on=True)
    inst.initialize(cam)
    status = [_do_step(inst, k * h, h) for k in range(20)]
    assert set(status) == {1}  # a Warning at every step, never worse
    warned = [m for s, _, m in inst.messages if s == 1 and "external-sensor queue full" in m]
    import re
    counts = [int(re.search(r"\): (\d+) samples? lost so far", m).group(1)) for m in warned]
    assert counts == [1, 10, 100], warned
    ok = plant_fmu(2, logging_on=True)  # the same sensor at the 1 ms step loses nothing
    ok.initialize(cam)
    assert max(_do_step(ok, k * 1e-3, 1e-3) for k in range(600)) == 0
    assert not [m for s, _, m in ok.messages if "queue full" in m]
