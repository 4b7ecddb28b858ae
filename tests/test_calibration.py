"""controller.calibration and `fivebar calibrate`: base.d, the link lengths and the encoder offsets identified
from an excitation run (encoders beside the plant FMU's external pose sensor) by nonlinear least squares."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fivebar.controller import calibration as cal
from fivebar.ssp import calibration_run
from fivebar.plant import kinematics as kin
from fivebar.plant.params import load
from fivebar.ssp import campaign

P = load().model
NOMINAL = P.to_dict()


def _synthetic(theta: dict, where, n: int = 4000, noise_z: float = 2e-5, noise_q: float = 2.4e-5, seed: int = 0):
    """Poses along the excitation, the joint readings of a robot with `theta` (lengths and offsets)."""
    csv, _ = cal.excitation(where / "excitation.csv")
    from fivebar.controller import trajectory as trj
    x = np.asarray(trj.load_csv(csv).x)[:: max(1, 32001 // n)]
    robot = P.replace(**{k: theta[k] for k in cal.LENGTHS})
    q = np.array([kin.igm(robot, xi, (-1, 1)) for xi in x])
    q = q + np.array([theta["encoder.offset1"], theta["encoder.offset2"]])  # reading = true angle + offset
    rng = np.random.default_rng(seed)
    return q + rng.normal(0, noise_q, q.shape), x + rng.normal(0, noise_z, x.shape)


def test_least_squares_recovers_lengths_and_encoder_offsets_within_their_standard_errors(tmp_path):
    rng = np.random.default_rng(4)
    theta = {k: NOMINAL[k] + rng.uniform(-1e-4, 1e-4) for k in cal.LENGTHS}
    theta.update({"encoder.offset1": 4e-4, "encoder.offset2": -3e-4})
    q, z = _synthetic(theta, tmp_path)
    c = cal.identify(q, z, P)
    theta.update({k: 0.0 for k in cal.CAMERA})  # the sensor in the base frame
    for k in cal.UNKNOWNS:
        assert abs(c.values[k] - theta[k]) < 4 * c.std_errors[k], (k, c.values[k] - theta[k], c.std_errors[k])
    assert c.std_errors[cal.AGE_BIAS] == 0.0 and c.values[cal.AGE_BIAS] == 0.0  # no rates: not identified
    # the sensor's registration, identified with them, shares the information of the joints' arcs: the lengths'
    # standard errors are 0.4-3.4 um here (4000 samples; 10-17 um on the Lissajous loops about (0, 0.125) that the
    # excitation was before it went down both arms of the workspace), the offsets' 21 urad, the registration's
    # 0.8-1.7 um and 13 urad (standard errors depend on the path and the noise, not on the draw: 1.5x margins)
    assert max(c.std_errors[k] for k in cal.LENGTHS) < 5e-6 and max(c.std_errors[k] for k in cal.OFFSETS) < 3.2e-5
    assert c.std_errors["est.cam_rotation"] < 2e-5 and max(c.std_errors[k] for k in cal.CAMERA[:2]) < 2.6e-6
    assert c.residual_rms == pytest.approx(2e-5, rel=0.15)  # the sensor's noise: the model fits
    # without the offsets in the model the lengths would absorb them: the fit is worse
    assert np.sqrt(np.mean(cal.residuals(np.r_[[theta[k] for k in cal.LENGTHS], 0.0, 0.0], q, z) ** 2)) > \
        1.5 * c.residual_rms


def test_the_excitation_stays_away_from_singularities_and_starts_and_ends_at_rest(tmp_path):
    csv, side = cal.excitation(tmp_path / "exc.csv")
    from fivebar.controller import trajectory as trj
    tb = trj.load_csv(csv)
    x, v = np.asarray(tb.x), np.asarray(tb.v)
    assert np.allclose(x[0], cal.WAYPOINTS[0]) and np.allclose(x[-1], x[0], atol=1e-12)
    assert np.abs(v[[0, -1]]).max() < 1e-12
    kap = [kin.kappa(P, kin.igm(P, xi, (-1, 1)), xi) for xi in x[::50]]
    assert min(abs(k) for k in kap) >= cal.KAPPA_MIN
    meta = json.loads(side.read_text())
    assert meta["crossings"] == [] and meta["initial_assembly_mode"] == 1
    with pytest.raises(ValueError, match="kappa"):
        cal.excitation(tmp_path / "bad.csv", waypoints=((0.0, 0.15), (-0.03, 0.08), (0.03, 0.08)))  # reaches the locus


@pytest.fixture(scope="module")
def recorded(fmu_build, tmp_path_factory):
    """One recorded excitation on a robot whose lengths are a campaign's draw (run 0, seed 7), with the
    campaign's encoders (2^17, half a count of noise)."""
    draws, _, ctrl, _ = campaign.draw(7, 0, ("lengths", "encoder"), campaign.Scenario())
    robot = {k: NOMINAL[k] + draws[f"ctrl_dl.{k}"] for k in cal.LENGTHS}
    # the camera mounted by hand (within the campaign's 1 mm and 5 mrad), its reported age 1.5 ms off
    robot.update({"est.cam_offset_x": 0.8e-3, "est.cam_offset_y": -0.5e-3, "est.cam_rotation": 4e-3,
                  cal.AGE_BIAS: 1.5e-3})
    plant = {**{k: v for k, v in robot.items() if k in cal.LENGTHS}, cal.AGE_BIAS: robot[cal.AGE_BIAS],
             **{cal.CAMERA_PLANT[k]: robot[k] for k in cal.CAMERA},
             "encoder.counts_per_rev": campaign.ENCODER_COUNTS, "encoder.noise_std": campaign.ENCODER_NOISE, "seed": 3}
    res = calibration_run.record(plant_overrides=plant)
    npz = res.save_npz(tmp_path_factory.mktemp("cal") / "excitation.npz")
    return robot, res, npz


def test_the_campaigns_length_perturbations_are_identified_within_four_standard_errors(recorded):
    robot, res, _ = recorded
    assert res["controller.status"].max() == 0  # the excitation ran unfaulted
    smp = cal.samples_from_result(res)
    c = cal.identify(smp.q, smp.z, P, dq=smp.dq, ddq=smp.ddq)
    # each within four of its standard errors (the fit's own noise floor: measured 0.1-1.0 of one), and the
    # lengths' standard errors well under a hundredth of a mm (1.1-1.7 um here: 1.5x margin)
    for k in cal.UNKNOWNS:
        err = c.values[k] - robot.get(k, 0.0)
        assert abs(err) < 4 * c.std_errors[k], (k, err * 1e6, c.std_errors[k] * 1e6)
    assert max(c.std_errors[k] for k in cal.LENGTHS) < 2.6e-6
    # the draw is a real perturbation (uniform in +-0.1 mm): the nominal model would be off by more than 0.01 mm
    assert max(abs(robot[k] - NOMINAL[k]) for k in cal.LENGTHS) > 4e-5


def test_the_camera_registration_is_identified_within_the_issues_bounds_from_the_default_excitation(recorded):
    """Issue 23: the camera's offset within 0.05 mm and its rotation within 0.5 mrad of the plant's, identified
    together with the lengths and encoder offsets, the lengths within 0.01 mm; every unknown within four of its
    standard errors."""
    robot, res, _ = recorded
    smp = cal.samples_from_result(res)
    c = cal.identify(smp.q, smp.z, P, dq=smp.dq, ddq=smp.ddq)
    assert max(abs(c.values[k] - robot[k]) for k in cal.CAMERA[:2]) < 0.05e-3
    assert abs(c.values["est.cam_rotation"] - robot["est.cam_rotation"]) < 0.5e-3
    assert max(abs(c.values[k] - robot[k]) for k in cal.LENGTHS) < 0.01e-3
    for k in cal.FITTED:
        assert abs(c.values[k] - robot.get(k, 0.0)) < 4 * c.std_errors[k], (k, c.values[k] - robot.get(k, 0.0))
    assert max(c.std_errors[k] for k in cal.LENGTHS) < 2.6e-6
    # the registration matters: the same fit with the sensor taken as the base frame misses by far more
    naive = cal.residuals(np.r_[[c.values[k] for k in cal.LENGTHS + cal.OFFSETS], 0, 0, 0, c.values[cal.AGE_BIAS]],
                          smp.q, smp.z, smp.dq, smp.ddq)
    assert np.sqrt(np.mean(naive ** 2)) > 5 * c.residual_rms
    # and so does the age's second order: at the excitation's accelerations a first-order age correction biases
    # base.d by several of its standard errors (measured 9.1 um, 5.3 of them)
    c1 = cal.identify(smp.q, smp.z, P, dq=smp.dq)
    assert abs(c1.values["base.d"] - robot["base.d"]) > 3 * c1.std_errors["base.d"]


def test_calibrate_command_writes_a_file_the_controller_takes(recorded, tmp_path, capsys, monkeypatch):
    from fivebar.ssp import cli
    robot, _, npz = recorded
    out = tmp_path / "calibrated.json"
    assert cli.main(["calibrate", "--run", str(npz), "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    ctrl = cal.load_overrides(out)
    assert set(ctrl) == set(cal.UNKNOWNS) and ctrl == printed["controller"]  # lengths and encoder offsets
    assert all(abs(ctrl[k] - robot.get(k, 0.0)) < 4 * printed["identified"][k]["std_error"] for k in cal.UNKNOWNS)
    assert all(printed["identified"][k]["std_error"] > 0 for k in cal.FITTED)  # the age error reported too
    # `fivebar simulate --calibration` gives the controller these lengths (and offsets): what the engine received
    from fivebar.plant import exit_codes
    from fivebar.ssp import cengine
    received = []
    real_open = cengine.open_engine

    def recording_open(*a, **kw):
        sim = real_open(*a, **kw)
        received.append(sim.parameters)
        return sim

    monkeypatch.setattr(cengine, "open_engine", recording_open)
    argv = ["simulate", "--calibration", str(out), "--t-end", "0.01", "--out", str(tmp_path / "sim"), "--json"]
    assert cli.main(argv) == exit_codes.NOT_CROSSED  # 10 ms: run, judged, not crossed (not bad input)
    capsys.readouterr()
    assert len(received) == 1
    assert {k: received[0]["controller"][k] for k in cal.UNKNOWNS} == ctrl
    assert all(received[0]["plant"].get(k, NOMINAL.get(k)) != ctrl[k] for k in cal.LENGTHS)  # the plant's own


def test_a_malformed_calibration_file_or_a_run_without_the_sensor_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"controller": {"base.d": 0.118}}))
    with pytest.raises(ValueError, match="not a calibrated parameter file"):
        cal.load_overrides(bad)
    bad.write_text(json.dumps({"controller": {k: (math.nan if k == "leg1.lp" else 0.09) for k in cal.LENGTHS}}))
    with pytest.raises(ValueError, match="leg1.lp"):
        cal.load_overrides(bad)
    with pytest.raises(KeyError, match="cam.enabled"):
        cal.samples_from_result({"time": np.zeros(3), "plant.q11": np.zeros(3), "plant.q21": np.zeros(3)})
    with pytest.raises(ValueError, match="at least 20"):
        cal.identify(np.zeros((5, 2)), np.zeros((5, 2)), P)


def test_the_closed_form_jacobian_is_the_residuals_derivative():
    """identify's Jacobian in closed form against central differences of residuals, at a registration, age error
    and rates away from zero (so every column's every term is exercised); the differences' own error at h = 1e-7
    on residuals of ~1e-2 m is ~1e-9, the agreement measured 4e-10."""
    rng = np.random.default_rng(3)
    m = 64
    q = np.column_stack((rng.uniform(1.2, 2.2, m), rng.uniform(0.9, 1.9, m)))
    z = np.column_stack((rng.uniform(-0.05, 0.05, m), rng.uniform(0.08, 0.15, m)))
    dq, ddq = rng.normal(size=(m, 2)), 5 * rng.normal(size=(m, 2))
    th = np.array([0.118, 0.09, 0.091, 0.089, 0.09, 1e-3, -2e-3, 5e-4, -3e-4, 4e-3, 1.5e-3])
    J = cal.jacobian(th, q, z, dq, ddq)
    assert J.shape == (2 * m, len(cal.FITTED))
    h = 1e-7
    for k in range(len(th)):
        e = np.zeros_like(th)
        e[k] = h
        fd = (cal.residuals(th + e, q, z, dq, ddq) - cal.residuals(th - e, q, z, dq, ddq)) / (2 * h)
        assert np.abs(J[:, k] - fd).max() < 5e-9, (cal.FITTED[k], np.abs(J[:, k] - fd).max())


def test_an_excitation_that_was_not_run_as_planned_is_refused_with_its_reason():
    """A controller that faulted, or waited for a consistent start for longer than MAX_START_WAIT (the robot not
    placed at the excitation's start), leaves samples of a robot that did not follow the path: refused before the
    fit, with the status and time, instead of a fit that fails to converge or finds wrong lengths."""
    t = np.arange(0.0, 2.0, 1e-3)
    ok = np.zeros_like(t)
    cal.check_tracked(t, ok)
    waited = ok.copy()
    waited[:100] = 6  # 0.1 s at the start: within the allowance
    cal.check_tracked(t, waited)
    waited[:int(0.6 / 1e-3)] = 6
    with pytest.raises(ValueError, match="waited 0.599 s"):
        cal.check_tracked(t, waited)
    diverged = ok.copy()
    diverged[1200:] = 4
    with pytest.raises(ValueError, match=r"status 4 from t = 1.200 s \(800 of 2000 steps\)"):
        cal.check_tracked(t, diverged)
