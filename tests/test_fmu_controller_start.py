"""Start check (status 6), identical in the Python reference and the FMU: a master that steps the controller
before any plant output reached it (fmpy.ssp.simulate_ssp starts every connector at 0.0) gives q_meas = (0, 0),
a valid-looking but wrong measurement. At the initialization step an initial pose farther than est.init_tol from
the reference pose gives zero torque and status 6, logged once, not latched; the initialization is retried every
step until the measurement is consistent."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller.python_controller import OUTPUTS, PythonController, replay
from fivebar.plant import kinematics as kin
from fivebar.plant import params

P = params.dextar_like()
START = np.array([0.05, 0.125])
Q0 = kin.igm(P, START, (-1, 1))


def _series(n_zero: int, n_good: int, source: int = 0):
    n = n_zero + n_good
    t = np.arange(n) * 1e-3
    zeros = np.zeros(n)
    inputs = {"q11_meas": zeros.copy(), "q21_meas": zeros.copy(), "x_meas": zeros.copy(), "y_meas": zeros.copy()}
    inputs["q11_meas"][n_zero:] = Q0[0]
    inputs["q21_meas"][n_zero:] = Q0[1]
    inputs["x_meas"][n_zero:] = START[0]
    inputs["y_meas"][n_zero:] = START[1]
    return t, inputs


@pytest.mark.parametrize("source", [0, 1])
@pytest.mark.parametrize("version", [2, 3])
def test_zero_measurement_before_the_first_exchange_waits_then_starts_identically(controller_fmu, replay_fmu_fn,
                                                                                 version, source):
    t, inputs = _series(3, 40)
    prm = {"est.pose_source": source}
    py = replay(prm, t, inputs, 1e-3)
    inst = controller_fmu(version, logging_on=True)
    c = replay_fmu_fn(inst, prm, t, inputs, 1e-3)
    for k in OUTPUTS:
        assert np.max(np.abs(py[k] - c[k])) <= 1e-12, k
    assert py["status"][:3].tolist() == [6.0] * 3 and (py["status"][3:] == 0).all()
    assert (py["tau1"][:3] == 0).all() and (py["tau2"][:3] == 0).all()
    # after the wait the estimator starts from the consistent measurement, on the reference
    assert np.hypot(py["x_est"][3] - START[0], py["y_est"][3] - START[1]) < 1e-4
    waits = [m for _, _, m in inst.messages if "status 6" in m]
    assert len(waits) == 1 and "est.init_tol" in waits[0]
    assert any("initial assembly mode +1" in m and "t = 0.0030 s" in m for _, _, m in inst.messages)


def test_python_reference_logs_the_wait_once_and_a_fault_after_it_still_latches():
    c = PythonController()
    c.initialize()
    for k in range(4):
        c.set_inputs(q11_meas=0.0, q21_meas=0.0)
        assert c.do_step(k * 1e-3, 1e-3) == 6
    assert sum("status 6" in m for m in c.log_messages) == 1
    c.set_inputs(q11_meas=float("nan"))
    assert c.do_step(4e-3, 1e-3) == 1  # a fault while waiting is a fault (latched)
    c.set_inputs(q11_meas=Q0[0], q21_meas=Q0[1])
    assert c.do_step(5e-3, 1e-3) == 1


@pytest.mark.parametrize("tol,expect", [(5e-3, 0), (1e-4, 6)])
def test_init_tol_is_the_threshold(tol, expect, controller_fmu, replay_fmu_fn):
    """A 1 mm start offset passes the default 5 mm tolerance, not a 0.1 mm one (Python and FMU alike)."""
    t = np.arange(5) * 1e-3
    q = kin.igm(P, START + np.array([1e-3, 0.0]), (-1, 1))
    inputs = {"q11_meas": np.full(5, q[0]), "q21_meas": np.full(5, q[1])}
    prm = {"est.init_tol": tol}
    py = replay(prm, t, inputs, 1e-3)
    c = replay_fmu_fn(controller_fmu(2), prm, t, inputs, 1e-3)
    assert (py["status"] == expect).all() and (c["status"] == expect).all()


@pytest.mark.parametrize("version", [2, 3])
def test_without_the_check_a_zero_first_sample_gives_a_wrong_torque_then_a_latched_divergence(
        controller_fmu, replay_fmu_fn, version):
    """The ablation: est.init_tol = 1 m lets q = (0, 0) initialize the EKF 70 mm off; the first torque is wrong
    (0.29 N m for a robot at rest) and the next, consistent, samples are a divergence (status 4, latched)."""
    n = 50
    t = np.arange(n) * 1e-3
    inputs = {"q11_meas": np.full(n, Q0[0]), "q21_meas": np.full(n, Q0[1])}
    inputs["q11_meas"][0] = inputs["q21_meas"][0] = 0.0
    for tol, first, rest in ((5e-3, 6.0, 0.0), (1.0, 0.0, 4.0)):
        py = replay({"est.init_tol": tol}, t, inputs, 1e-3)
        c = replay_fmu_fn(controller_fmu(version, name=f"c{tol}"), {"est.init_tol": tol}, t, inputs, 1e-3)
        for k in OUTPUTS:
            assert np.max(np.abs(py[k] - c[k])) <= 1e-12, (tol, k)
        assert c["status"][0] == first and (c["status"][1:] == rest).all()
        if tol == 1.0:
            assert abs(c["tau1"][0]) > 0.1  # the wrong torque the check prevents


def test_fmpy_simulate_ssp_zero_connectors_first_step_waits_and_the_robot_then_tracks(fmu_build, tmp_path):
    """fmpy.ssp.simulate_ssp (Jacobi, connectors start at 0.0, nothing exchanged before the first step): the
    controller's first doStep sees q = (0, 0); with the start check it outputs zero torque once, then tracks."""
    from fmpy.ssp.simulation import simulate_ssp

    from fivebar.controller import trajectory as trj
    from fivebar.controller.reference_player import ReferencePlayer
    from fivebar.ssp.fmus import build_system_ssp

    ssp_path = build_system_ssp(tmp_path / "FiveBarCrossing.ssp")  # from this session's FMUs
    res = simulate_ssp(str(ssp_path), stop_time=0.6, step_size=1e-3)
    # row 0 holds the values after the first step and exchange: the first torque was zero (status 6) ...
    assert res["controller.tau1"][0] == 0.0 and res["controller.tau2"][0] == 0.0
    assert res["controller.tau1"][1] != 0.0
    # ... and the robot then follows the reference (one step of Jacobi delay, one step of waiting)
    x_d = ReferencePlayer(trj.default_path("ts")).sample(float(res["time"][-1]))[0]
    assert np.hypot(res["plant.x"][-1] - x_d[0], res["plant.y"][-1] - x_d[1]) < 5e-4
    assert np.hypot(res["plant.x"][-1] - START[0], res["plant.y"][-1] - START[1]) > 1e-3  # it did move
