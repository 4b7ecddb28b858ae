"""Encoder offsets: the plant FMU's constant offset per actuated joint (encoder.offset1/2, reading minus true
angle), the controller's same-named pair subtracted from q11_meas/q21_meas before estimation (Python reference
and C port), `fivebar calibrate` identifying them, the calibrated controller removing their bias, and the
campaign's encoder_offset perturbation."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller import calibration
from fivebar.ssp import calibration_run
from fivebar.controller.python_controller import ControllerError, PythonController, replay
from fivebar.ssp import campaign, system
from fivebar.ssp.cengine import CEngine, CoSimulationError
from fivebar.ssp.run import run_scenario
from fivebar.ssp.scenario import Scenario

OFFSETS = {"encoder.offset1": 1.2e-3, "encoder.offset2": -0.8e-3}  # rad


def _run(sc: Scenario):
    with CEngine(parameters=sc.parameters()) as eng:
        return run_scenario(sc, eng)


def test_the_plant_adds_the_offset_and_a_controller_that_knows_it_sees_the_same_robot(fmu_build):
    ideal = Scenario(counts_per_rev=0)
    a = _run(ideal)
    b = _run(ideal.with_(plant_overrides=OFFSETS, controller_overrides=OFFSETS))
    for k, name in ((1, "q11"), (2, "q21")):
        assert np.allclose(b.result[f"plant.{name}"] - a.result[f"plant.{name}"], OFFSETS[f"encoder.offset{k}"],
                           rtol=0, atol=1e-9)
    assert np.max(np.abs(b.result["plant.x"] - a.result["plant.x"])) < 1e-9
    assert b.metrics.crossed


def test_an_offset_the_controller_does_not_know_biases_it(fmu_build):
    m = _run(Scenario(plant_overrides=OFFSETS)).metrics
    assert not m.crossed and m.estimate_peak_error > 1e-3


def test_the_fmu_equals_the_python_reference_with_offsets(fmu_build, controller_fmu, replay_fmu_fn):
    sc = Scenario(plant_overrides=OFFSETS, controller_overrides=OFFSETS)
    run = _run(sc)
    n = 1200
    s = run.result.signals
    inputs = {"q11_meas": s["plant.q11"][:n], "q21_meas": s["plant.q21"][:n], "dq11_meas": s["plant.dq11"][:n],
              "dq21_meas": s["plant.dq21"][:n]}
    params = sc.parameters()[system.CONTROLLER]
    t = run.result.time[:n]
    py = replay(params, t, inputs, sc.step)
    for version in (2, 3):
        c = replay_fmu_fn(controller_fmu(version), params, t, inputs, sc.step)
        assert max(float(np.max(np.abs(py[k] - c[k]))) for k in py) <= 1e-9
    assert np.max(np.abs(py["x_est"] - s["plant.x"][:n])) < 0.2e-3  # the offsets came off the readings
    zero = replay({**params, "encoder.offset1": 0.0, "encoder.offset2": 0.0}, t, inputs, sc.step)
    assert np.max(np.abs(zero["x_est"] - s["plant.x"][:n])) > 1e-3  # and they matter


def test_calibration_identifies_the_offsets_and_the_calibrated_controller_removes_their_bias(fmu_build, tmp_path):
    lengths = {"leg1.lp": 0.09 + 6e-5, "leg2.ld": 0.09 - 4e-5}
    plant = {**OFFSETS, **lengths}
    with CEngine(parameters=Scenario().parameters()) as eng:  # the excitation run on the C engine
        c = calibration_run.calibrate(plant, {}, sim=eng)
    for k, v in OFFSETS.items():
        assert abs(c.values[k] - v) < max(3 * c.std_errors[k], 1e-6) + 60e-6, (k, c.values[k], c.std_errors[k])
        # the camera's rotation, identified with them, shares their information (measured 34-40 urad)
        assert c.std_errors[k] < 60e-6
    for k, v in lengths.items():
        assert abs(c.values[k] - v) < 10e-6  # the 0.01 mm, with the offsets in the unknowns
    path = calibration.write(c, tmp_path / "cal.json")
    ctrl = calibration.load_overrides(path)
    assert set(ctrl) == set(calibration.UNKNOWNS)
    raw = _run(Scenario(plant_overrides=plant))
    cal = _run(Scenario(plant_overrides=plant, controller_overrides=ctrl))
    assert not raw.metrics.crossed and cal.metrics.crossed, cal.metrics.reason
    assert cal.metrics.final_error < 0.02e-3


def test_a_calibrated_file_of_lengths_alone_is_still_read_and_a_bad_offset_refused(tmp_path):
    import json
    p = tmp_path / "old.json"
    p.write_text(json.dumps({"controller": {k: 0.09 for k in calibration.LENGTHS}}))
    assert set(calibration.load_overrides(p)) == set(calibration.LENGTHS)
    p.write_text(json.dumps({"controller": {**{k: 0.09 for k in calibration.LENGTHS}, "encoder.offset1": 2.0}}))
    with pytest.raises(ValueError, match="encoder.offset1"):
        calibration.load_overrides(p)


def test_an_offset_out_of_range_is_refused_by_both_controllers(fmu_build):
    with pytest.raises(ControllerError, match="encoder.offset2 = 0.5 must be within"):
        PythonController({"encoder.offset2": 0.5}).initialize()
    sc = Scenario(controller_overrides={"encoder.offset2": 0.5})
    with pytest.raises(CoSimulationError, match="encoder.offset2 = 0.5 must be <= 0.1"):
        _run(sc)


def test_the_encoder_offset_perturbation_is_in_all_and_keeps_the_initial_pose_offset_its_name():
    assert "encoder_offset" in campaign.PERTURBATIONS and "offset" in campaign.PERTURBATIONS
    assert campaign.parse_perturb("all") == campaign.PERTURBATIONS
    base = Scenario()
    p0 = base.parameters()[system.PLANT]
    seen = []
    for i in range(30):
        draws, plant, ctrl, _ = campaign.draw(7, i, ("encoder_offset",), base)
        for k in campaign.OFFSET_KEYS:
            assert abs(plant[k]) <= campaign.ENCODER_OFFSET_TOL and draws[k] == plant[k]
            seen.append(plant[k])
        assert ctrl["est.model_std"] == pytest.approx(campaign.ENCODER_OFFSET_TOL)
        assert plant.get("init.x", p0["init.x"]) == p0["init.x"]  # not the initial pose offset
        _, plant_o, _, _ = campaign.draw(7, i, ("offset",), base)
        assert "encoder.offset1" not in plant_o and plant_o["init.x"] != p0["init.x"]
    assert max(seen) > 0.5 * campaign.ENCODER_OFFSET_TOL and min(seen) < -0.5 * campaign.ENCODER_OFFSET_TOL
