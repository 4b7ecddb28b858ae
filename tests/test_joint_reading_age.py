"""Drive feedback at its own time (issue 23 item 4): the controller's inputs q11_meas_age, q21_meas_age say how
long before the step's time each joint reading was sampled, and every estimator takes the reading as of then
(controller/estimators.py: the EKF's measurement h_i = IGM_i(x) - a_i (J_inv v)_i, the DGM's q + a dq_meas).

The runs: the Python closed loop (plant.simulation at h_max = 0.5 ms, 2^17 encoders) through the first crossing
(t* = 0.90 s), the plant's encoders (and rates) reaching the controller DELAY steps late, as a drive sampling on
its own clock; the controller told the age (DELAY H) or not (0). The estimate is compared with the plant's true
pose; the same logged inputs replayed into the FMU give the same outputs (1e-9), so the C estimators take the
age as the Python ones."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from fivebar.controller import closed_loop as cl
from fivebar.controller import estimators as est
from fivebar.controller.python_controller import INPUTS, OUTPUTS, PythonController, replay

DELAY = 3  # steps (3 ms at 1 kHz): a drive's sample plus a bus and gateway cycle
T_END = 1.2  # s: through the first crossing
TOL = 1e-9
ROOT = Path(__file__).resolve().parent.parent


class _DelayedEncoders:
    """plant.simulation.Plant whose encoder readings and rates come out DELAY steps late (the true pose on time)."""

    def __init__(self, plant):
        self.plant, self.hist = plant, []

    def outputs(self) -> dict:
        y = dict(self.plant.outputs())
        self.hist = (self.hist or [(y["q11"], y["q21"], y["dq11"], y["dq21"])] * DELAY)[-DELAY:]
        self.hist.append((y["q11"], y["q21"], y["dq11"], y["dq21"]))
        y["q11"], y["q21"], y["dq11"], y["dq21"] = self.hist[0]
        return y

    def step(self, tau, H):
        self.plant.step(tau, H)


def _run(method: int, told: bool):
    """The delayed loop, its controller told the age or not: (true pose, logged inputs, times, params, H)."""
    rows: list = []

    class Recorder(PythonController):
        def do_step(self, t, H):
            rows.append((t, dict(self.inputs)))
            return super().do_step(t, H)

    def controller(params, log=None):
        c = Recorder(params, log=log)
        c.initialize()
        age = DELAY * 1e-3 if told else 0.0
        c.set_inputs(q11_meas_age=age, q21_meas_age=age)
        return c

    sc = cl.Scenario(method=method, h_max=5e-4, t_end=T_END)
    res = cl.run(sc, controller_factory=controller,
                 plant_factory=lambda *a: _DelayedEncoders(cl.python_plant_factory(*a)))
    S = res.series
    inputs = {k: np.array([r[1][k] for r in rows]) for k in INPUTS}
    params = {"est.method": method, "ref.file": str(sc.ref_file), "encoder.counts_per_rev": int(sc.counts_per_rev)}
    return np.column_stack((S["x"], S["y"])), inputs, np.array([r[0] for r in rows]), params, sc.H, S


def _rms_error(out: dict, truth: np.ndarray) -> float:
    e = np.hypot(out["x_est"] - truth[:, 0], out["y_est"] - truth[:, 1])
    return float(np.sqrt(np.mean(e ** 2)))


@pytest.mark.parametrize("method", [1, 0], ids=["ekf", "dgm"])
def test_the_estimate_that_knows_the_readings_age_is_nearer_the_truth_in_python_and_in_the_fmu(
        method, controller_fmu, replay_fmu_fn):
    truth, inputs, t, params, H, S = _run(method, told=True)
    assert np.all(inputs["q11_meas_age"] == DELAY * 1e-3)
    # the logged inputs replayed: Python as in the loop, and the FMU the same
    py = replay(params, t, inputs, H)
    assert np.max(np.abs(py["x_est"] - S["x_est"])) <= TOL
    c = replay_fmu_fn(controller_fmu(2), params, t, inputs, H)
    diff = {k: float(np.max(np.abs(py[k] - c[k]))) for k in OUTPUTS}
    assert max(diff.values()) <= TOL, {k: v for k, v in diff.items() if v > TOL}
    # the same readings, the age not told: Python and the FMU
    blind = {**inputs, "q11_meas_age": np.zeros(len(t)), "q21_meas_age": np.zeros(len(t))}
    py_blind = replay(params, t, blind, H)
    c_blind = replay_fmu_fn(controller_fmu(2), params, t, blind, H)
    told, not_told = _rms_error(py, truth), _rms_error(py_blind, truth)
    assert abs(_rms_error(c, truth) - told) <= TOL and abs(_rms_error(c_blind, truth) - not_told) <= TOL
    # the readings 3 ms late at up to ~0.1 m/s are ~0.24 mm behind; knowing their age takes most of it back
    # (measured: EKF 0.24 -> 0.009 mm RMS, DGM 0.24 -> 0.028 mm; without delay 0.005 and 0.034 mm)
    assert not_told > 0.15e-3 and told < not_told / 5, (told, not_told)


def test_fused_takes_the_age_also_when_it_replays_its_history(fmu_build, controller_fmu, replay_fmu_fn):
    """The fused estimator carries each camera sample's correction through its history's stored transitions, whose
    encoder corrections took each reading at its age. A co-simulation's log (C engine, the camera at its defaults), its encoder readings and
    rates shifted DELAY steps late, replayed told the age and not."""
    from fivebar.ssp import system
    from fivebar.ssp.cengine import CEngine
    from fivebar.ssp.run import run_scenario
    from fivebar.ssp.scenario import Scenario
    sc = Scenario(estimator="fused")
    with CEngine(parameters=sc.parameters()) as eng:
        run = run_scenario(sc, eng)
    s, n = run.result.signals, int(round(T_END / sc.step))
    inputs = {k: s[f"plant.{v}"][:n].copy() for k, v in system.PLANT_TO_CONTROLLER.items()}
    for k in ("q11_meas", "q21_meas", "dq11_meas", "dq21_meas"):
        inputs[k] = np.concatenate((np.full(DELAY, inputs[k][0]), inputs[k][:-DELAY]))
    t, truth = run.result.time[:n], np.column_stack((s["plant.x"][:n], s["plant.y"][:n]))
    params = sc.parameters()[system.CONTROLLER]
    aged = {**inputs, "q11_meas_age": np.full(n, DELAY * 1e-3), "q21_meas_age": np.full(n, DELAY * 1e-3)}
    py = replay(params, t, aged, sc.step)
    c = replay_fmu_fn(controller_fmu(2), params, t, aged, sc.step)
    diff = {k: float(np.max(np.abs(py[k] - c[k]))) for k in OUTPUTS}
    assert max(diff.values()) <= TOL, {k: v for k, v in diff.items() if v > TOL}
    assert py["cam_used"][-1] > 200 and py["status"].max() == 0
    told, not_told = _rms_error(py, truth), _rms_error(replay(params, t, inputs, sc.step), truth)
    # between camera samples the late encoders drag the blind filter behind (measured: 0.235 mm RMS blind, 0.012 mm
    # told, 0.005 mm without delay)
    assert not_told > 0.15e-3 and told < not_told / 5, (told, not_told)


def test_the_age_enters_nothing_when_it_is_zero():
    """Both ages 0: the readings are used as before (readings_now returns them unchanged)."""
    q = np.array([0.3, 2.1])
    assert est.readings_now(q, (0.0, 0.0), (5.0, -5.0)) is q
    assert np.allclose(est.readings_now(q, (1e-3, 2e-3), (5.0, -5.0)), (0.305, 2.09), rtol=0, atol=1e-15)


def test_the_c_limit_is_the_python_one():
    h = (ROOT / "fmu_src" / "controller" / "estimators.h").read_text()
    m = re.search(r"#define CTRL_MEAS_AGE_MAX ([0-9.eE+-]+)", h)
    assert m and float(m.group(1)) == est.MEAS_AGE_MAX
