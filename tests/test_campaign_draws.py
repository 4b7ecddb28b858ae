"""ssp.campaign: per-run draws are deterministic, independent of which perturbations are on, and in range;
the Wilson interval is right."""

import math

import pytest

from fivebar.ssp import campaign
from fivebar.ssp.scenario import Scenario


def test_draws_depend_only_on_seed_and_run_index():
    base = Scenario()
    a = campaign.draw(7, 3, campaign.PERTURBATIONS, base)
    b = campaign.draw(7, 3, campaign.PERTURBATIONS, base)
    c = campaign.draw(7, 4, campaign.PERTURBATIONS, base)
    assert a == b
    assert a[0] != c[0]


def test_turning_one_perturbation_off_keeps_the_others_draws():
    base = Scenario()
    full = campaign.draw(11, 0, campaign.PERTURBATIONS, base)[0]
    partial = campaign.draw(11, 0, ("payload", "offset"), base)[0]
    for k, v in partial.items():
        if k != "delay_steps":
            assert full[k] == v


def test_draws_stay_in_the_documented_ranges():
    base = Scenario()
    p0 = base.parameters()
    for i in range(50):
        draws, plant, ctrl, master = campaign.draw(1, i, campaign.PERTURBATIONS, base)
        assert master == "jacobi"
        for k in campaign.INERTIA_KEYS:
            assert 0.9 <= ctrl[k] / p0["controller"][k] <= 1.1
        for k in campaign.LENGTH_KEYS:
            assert abs(ctrl[k] - p0["controller"][k]) <= 1e-4
        assert 0.0 <= plant["ee.m"] - p0["plant"]["ee.m"] <= 0.05
        off = math.hypot(plant["init.x"] - p0["plant"]["init.x"], plant["init.y"] - p0["plant"]["init.y"])
        assert off <= 1e-3
        assert plant["encoder.counts_per_rev"] == 2 ** 17


def test_wilson_interval_matches_the_textbook_values():
    lo, hi = campaign.wilson(198, 200)
    assert lo == pytest.approx(0.9642, abs=2e-4) and hi == pytest.approx(0.9973, abs=2e-4)
    assert campaign.wilson(0, 10)[0] == 0.0


def test_unknown_perturbation_is_refused_by_name():
    with pytest.raises(ValueError, match="wobble"):
        campaign.parse_perturb("payload,wobble")
