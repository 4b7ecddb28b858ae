"""The slow study of issue 14 (`pytest -m slow`): 200 runs with every perturbation at once, the paper law with
the encoder EKF, the controller first calibrated from its own excitation run (`fivebar campaign --runs 200
--seed 7 --laws paper --estimators ekf --perturb all --calibrate`), against the same 200 draws uncalibrated.
The default run covers the same code at small size (tests/test_campaign.py, tests/test_calibration.py)."""

from __future__ import annotations

import pytest

from fivebar.ssp import campaign


@pytest.mark.slow
def test_two_hundred_calibrated_runs_cross_at_least_995_per_mille(fmu_build):
    traj = campaign.Scenario().trajectory
    cal_rows, wall = campaign.run_campaign(campaign.make_specs(200, 7, ["paper"], ["ekf"], campaign.PERTURBATIONS,
                                                               traj, calibrated=True), workers=2)
    raw_rows, _ = campaign.run_campaign(campaign.make_specs(200, 7, ["paper"], ["ekf"], campaign.PERTURBATIONS,
                                                            traj), workers=2)
    cal_s, raw_s = campaign.summarize(cal_rows)[0], campaign.summarize(raw_rows)[0]
    print(campaign.format_summary([raw_s, cal_s], wall, 400))
    assert cal_s["errors"] == 0 and cal_s["judged"] == 200
    assert cal_s["rate"] >= 0.995, [r["reason"] for r in cal_rows if not r["crossed"]]
    assert all(r["calibration_error_um"] < 4 * r["calibration_se_um"] for r in cal_rows)
    assert raw_s["rate"] < cal_s["rate"]  # the calibration, not luck, removes the failures


@pytest.mark.slow
def test_two_hundred_fused_runs_cross_at_least_995_per_mille(fmu_build):
    """Campaign (b) of issue 14: `fivebar campaign --runs 200 --seed 7 --laws paper --estimators fused --perturb
    inertia,...,encoder_offset` (every perturbation but the camera's: the plant's camera at its defaults); measured 200/200 (95 % interval 98.1-100 %), final error
    <= 0.026 mm."""
    specs = campaign.make_specs(200, 7, ["paper"], ["fused"], campaign.IDEAL_CAMERA, campaign.Scenario().trajectory)
    rows, wall = campaign.run_campaign(specs, serial=True)
    s = campaign.summarize(rows)[0]
    print(campaign.format_summary([s], wall, 200))
    assert s["errors"] == 0 and s["judged"] == 200
    assert s["rate"] >= 0.995, [r["reason"] for r in rows if not r["crossed"]]


def _fused(perturb, calibrated=False, sets=None, workers=1):
    specs = campaign.make_specs(200, 7, ["paper"], ["fused"], perturb, campaign.Scenario().trajectory,
                                overrides=sets, calibrated=calibrated)
    rows, wall = campaign.run_campaign(specs, serial=workers == 1, workers=workers)
    s = campaign.summarize(rows)[0]
    print(campaign.format_summary([s], wall, 200))
    assert s["errors"] == 0 and s["judged"] == 200
    return s, rows


@pytest.mark.slow
def test_two_hundred_fused_runs_calibrated_first_with_the_camera_as_mounted_cross_995_per_mille(fmu_build):
    """Issue 23: every perturbation including `camera` (registration up to 1 mm and 5 mrad, latency 5-150 ms,
    noise up to 5x the filter's, age bias +-2 ms and jitter up to 1 ms), the controller first calibrated (its
    lengths, encoder offsets and the camera's registration): `fivebar campaign --runs 200 --seed 7 --laws paper
    --estimators fused --perturb all --calibrate`. Uncalibrated, the same draws settle where the camera's frame
    says."""
    cal, cal_rows = _fused(campaign.PERTURBATIONS, calibrated=True, workers=2)
    assert cal["rate"] >= 0.995, [(r["run"], r["reason"]) for r in cal_rows if not r["crossed"]]
    raw, _ = _fused(campaign.PERTURBATIONS)
    assert raw["rate"] < cal["rate"]  # the registration, not luck, removes the failures


@pytest.mark.slow
def test_two_hundred_fused_runs_with_a_150_ms_camera_cross_995_per_mille(fmu_build):
    """Issue 23: the longest latency of the camera perturbation on every run (`--set plant.cam.latency=0.15`,
    the other perturbations as before): the history holds it (64 steps before: 56/100 at 120 ms)."""
    s, rows = _fused(campaign.IDEAL_CAMERA, sets={"plant": {"cam.latency": 0.15}})
    assert s["rate"] >= 0.995, [(r["run"], r["reason"]) for r in rows if not r["crossed"]]


@pytest.mark.slow
def test_two_hundred_fused_runs_with_five_times_the_noise_the_filter_is_told_cross_995_per_mille(fmu_build):
    """Issue 23: the camera's noise 0.1 mm, the filter told 0.02 mm (`--set plant.cam.noise_std=1e-4`); the
    innovation-based noise estimate (est.cam_adapt) on, as shipped."""
    s, rows = _fused(campaign.IDEAL_CAMERA, sets={"plant": {"cam.noise_std": 1e-4}})
    assert s["rate"] >= 0.995, [(r["run"], r["reason"]) for r in rows if not r["crossed"]]
