"""The slow study of issue 14 (`pytest -m slow`): 200 runs with every perturbation at once, the paper law with
the encoder EKF, the controller first calibrated from its own excitation run (`fivebar campaign --runs 200
--seed 7 --laws paper --estimators ekf --perturb all --calibrate`), against the same 200 draws uncalibrated.
The default run covers the same code at small size (tests/test_campaign.py, tests/test_calibration.py)."""

from __future__ import annotations

import pytest

from ssp import campaign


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
    all` (the plant's camera on at its defaults); measured 200/200 (95 % interval 98.1-100 %), final error
    <= 0.026 mm."""
    specs = campaign.make_specs(200, 7, ["paper"], ["fused"], campaign.PERTURBATIONS, campaign.Scenario().trajectory)
    rows, wall = campaign.run_campaign(specs, serial=True)
    s = campaign.summarize(rows)[0]
    print(campaign.format_summary([s], wall, 200))
    assert s["errors"] == 0 and s["judged"] == 200
    assert s["rate"] >= 0.995, [r["reason"] for r in rows if not r["crossed"]]
