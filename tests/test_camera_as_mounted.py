"""Issue 23, the controller's side: the fused estimator with a camera as it is mounted and timed. Its frame off
the base frame (est.cam_offset_x/_y, est.cam_rotation), a vision pipeline's latency (the history holds
est.cam_max_age), a noise it was not told (est.cam_adapt: an innovation-based noise estimate); each in the
Python reference and the C FMU, replay-equal. The plant's side: tests/test_plant_external_sensor.py."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller.python_controller import replay
from fivebar.ssp import campaign, system
from fivebar.ssp.cengine import CEngine
from fivebar.ssp.run import run_scenario
from fivebar.ssp.scenario import Scenario

N_REPLAY = 1300  # steps: the start through the first crossing (t* = 0.90 s) and 0.4 s after
PLANT_OF_INPUT = {"q11_meas": "q11", "q21_meas": "q21", "dq11_meas": "dq11", "dq21_meas": "dq21", "x_meas": "x",
                  "y_meas": "y", "x_cam": "x_cam", "y_cam": "y_cam", "cam_valid": "cam_valid", "cam_age": "cam_age"}
MOUNT = {"cam.offset_x": 0.8e-3, "cam.offset_y": -0.5e-3, "cam.rotation": 4e-3}  # the campaign's 1 mm, 5 mrad
TOLD = {"est.cam_offset_x": 0.8e-3, "est.cam_offset_y": -0.5e-3, "est.cam_rotation": 4e-3}
WEBCAM = {**MOUNT, "cam.rate": 30.0, "cam.latency": 0.12, "cam.noise_std": 1e-4}  # 30 Hz, 120 ms, 5x the noise


def _scenario(plant: dict, ctrl: dict) -> Scenario:
    """A campaign's model errors (run 1 of seed 7: lengths, encoders) with this camera."""
    base = Scenario(estimator="fused")
    _, p, c, _ = campaign.draw(7, 1, ("lengths", "encoder"), base)
    return base.with_(plant_overrides={**p, **plant}, controller_overrides={**c, **ctrl})


def _logged(plant: dict, ctrl: dict):
    sc = _scenario(plant, ctrl)
    with CEngine(parameters=sc.parameters()) as eng:
        run = run_scenario(sc, eng)
    s = run.result.signals
    inputs = {k: s[f"plant.{v}"][:N_REPLAY].copy() for k, v in PLANT_OF_INPUT.items()}
    return sc, run, run.result.time[:N_REPLAY], inputs


def _est_error(out: dict, run) -> np.ndarray:
    s = run.result.signals
    n = len(out["x_est"])
    return np.hypot(out["x_est"] - s["plant.x"][:n], out["y_est"] - s["plant.y"][:n])


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e ** 2)))


@pytest.fixture(scope="module")
def webcam(fmu_build):
    """The closed loop with a webcam-like camera, mounted off the base frame, its registration told."""
    return _logged(WEBCAM, TOLD)


def test_a_mounted_late_noisy_camera_whose_frame_is_told_crosses_and_settles(webcam):
    sc, run, _, _ = webcam
    assert run.metrics.crossed, run.metrics.reason
    s = run.result.signals
    # every sample reached the filter: 120 ms is inside est.cam_max_age and the history (64 steps before)
    assert s["controller.cam_dropped"][-1] == 0
    assert s["controller.cam_used"][-1] + s["controller.cam_rejected"][-1] > 0.9 * 30 * run.result.time[-1]


def test_the_fmu_equals_the_python_reference_with_the_registration_a_long_latency_and_the_noise_estimate(
        webcam, controller_fmu, replay_fmu_fn):
    sc, _, t, inputs = webcam
    params = sc.parameters()[system.CONTROLLER]
    py = replay(params, t, inputs, sc.step)
    for version in (2, 3):
        c = replay_fmu_fn(controller_fmu(version), params, t, inputs, sc.step)
        assert max(float(np.max(np.abs(py[k] - c[k]))) for k in py) <= 1e-9
    assert py["cam_used"][-1] > 20 and py["cam_std_est"][-1] > 2e-5  # the paths ran: samples, the estimate


def test_the_registration_matters_untold_the_robot_settles_where_the_cameras_frame_says(webcam, fmu_build):
    """The same robot and camera with est.cam_* = 0 (the camera taken as the base frame): the filter follows
    the camera's frame and the robot settles off the goal (measured 0.48 mm: 0.8, -0.5 mm and 4 mrad at
    0.13 m, less what the encoders' model keeps); told, it settles within the 0.1 mm of the verdict."""
    sc, run, _, _ = webcam
    untold = _scenario(WEBCAM, {})
    with CEngine(parameters=untold.parameters()) as eng:
        m = run_scenario(untold, eng).metrics
    assert not m.crossed and m.modes_ok and m.final_error > 0.3e-3
    assert run.metrics.final_error < 0.1e-3


def test_a_history_shorter_than_the_latency_drops_every_sample_and_counts_them(webcam, controller_fmu,
                                                                              replay_fmu_fn):
    """est.cam_max_age = 64 ms (what the 64-step history of before held): each 120 ms old sample is dropped,
    counted in cam_dropped, logged, and the filter runs on the encoders alone."""
    sc, run, t, inputs = webcam
    params = {**sc.parameters()[system.CONTROLLER], "est.cam_max_age": 0.064}
    short = replay(params, t, inputs, sc.step)
    fmu = replay_fmu_fn(controller_fmu(2), params, t, inputs, sc.step)
    samples = len(np.unique(np.round((t - inputs["cam_age"])[inputs["cam_valid"] == 1], 9)))
    assert short["cam_used"][-1] == 0 and short["cam_dropped"][-1] == samples == fmu["cam_dropped"][-1]
    assert max(float(np.max(np.abs(short[k] - fmu[k]))) for k in short) <= 1e-9


def test_a_noise_five_times_what_the_filter_was_told_is_estimated_from_the_innovations(fmu_build):
    """Camera noise 0.1 mm, the filter told 0.02 mm (200 Hz, 5 ms). With the innovation-based estimate
    (est.cam_adapt = 50 samples) cam_std_est ends within 30 % of 0.1 mm (a 50-sample mean of Exp(1) draws has a
    relative std of 0.14: 30 % is 2 of them) and the gate lets the samples in; told 0.02 mm and not estimating,
    the gate (r^T S^-1 r > 25) rejects most of them and the samples it lets in pull the estimate harder."""
    sc, run, t, inputs = _logged({"cam.noise_std": 1e-4}, {})
    assert run.metrics.crossed, run.metrics.reason
    params = sc.parameters()[system.CONTROLLER]
    adapt = replay(params, t, inputs, sc.step)
    fixed = replay({**params, "est.cam_adapt": 0.0}, t, inputs, sc.step)
    assert abs(adapt["cam_std_est"][-1] / 1e-4 - 1.0) < 0.3 and fixed["cam_std_est"][-1] == pytest.approx(2e-5)
    n_adapt = adapt["cam_used"][-1] + adapt["cam_rejected"][-1]
    assert adapt["cam_rejected"][-1] < 0.05 * n_adapt  # chi^2(2) > 25 after the estimate settled: 4e-6 each
    assert fixed["cam_rejected"][-1] > 0.3 * n_adapt
    assert _rms(_est_error(adapt, run)[300:]) < _rms(_est_error(fixed, run)[300:])
