"""ssp.law_comparison: every law of controller.laws.LAW_NAMES on both shipped crossings, same pose source (the
demo's and README's comparison, issue 24 item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller import laws
from fivebar.ssp import law_comparison as lc
from fivebar.ssp.master import RunResult
from fivebar.ssp.run import ScenarioRun, judge
from fivebar.ssp.scenario import Scenario


def test_energy_and_torque_near_the_crossing_of_known_signals():
    """Constant tau = (0.5, -0.2) N m and dq = (2, 3) rad/s over 1 s at 1 ms: the actuators' work is
    (|0.5 * 2| + |-0.2 * 3|) * 1 s = 1.6 J (both signs counted); the torque near t* is the window's peak."""
    sc = Scenario()
    t = np.arange(0.0, 1.0, sc.step)
    tc = sc.plan.crossing_times[0]
    tau1 = np.full_like(t, 0.5)
    tau1[int(np.argmin(np.abs(t - tc)))] = 0.9  # one sample at t*: inside the window, and the run's peak
    sig = {"controller.tau1": tau1, "controller.tau2": np.full_like(t, -0.2), "plant.dq11": np.full_like(t, 2.0),
           "plant.dq21": np.full_like(t, 3.0)}
    for k in ("plant.x", "plant.y", "controller.x_des", "controller.y_des", "controller.x_est",
              "controller.y_est", "plant.kappa", "controller.status"):
        sig[k] = np.zeros_like(t)
    res = RunResult(t, sig, {}, 1.0, "synthetic", sc.step)
    row = lc.law_row(ScenarioRun(sc, res, judge(res, sc)))
    assert row.energy == pytest.approx(1.6 + (0.9 - 0.5) * 2.0 * sc.step, rel=1e-12)
    assert row.tau_near_crossing == 0.9 and row.peak_tau == 0.9
    tau1[int(np.argmin(np.abs(t - tc)))] = 0.5
    tau1[0] = 0.9  # now the peak is far from every crossing: the window's peak is the plateau
    row = lc.law_row(ScenarioRun(sc, res, judge(res, sc)))
    assert row.peak_tau == 0.9 and row.tau_near_crossing == 0.5


def test_the_comparison_runs_every_law_of_the_table_on_both_crossings(fmu_build):
    """One row per law of LAW_NAMES per shipped crossing, each the co-simulation's own verdict; what the table
    shows: the classic law (eq. 4 everywhere) needs several times the paper law's torque near t* on dextar_like,
    the joint law (3) crosses both with the EKF."""
    rows = lc.compare_laws()
    print("\n" + lc.format_comparison(rows))
    got = {(r.law, r.robot) for r in rows}
    assert got == {(name, robot) for name in laws.LAW_NAMES.values() for _, robot in lc.CROSSINGS}
    by = {(r.law, r.robot): r for r in rows}
    assert all(r.estimator == "ekf" for r in rows)
    # eq. 4's det(A_r) in the denominator: the README's "about 6 times"; 3x is far above run-to-run noise
    # (the paired RMS of tests/test_multimodel_penalty.py is a few um)
    assert by["classic", "dextar_like"].tau_near_crossing > 3 * by["paper", "dextar_like"].tau_near_crossing
    for robot in ("dextar_like", "vertical_like"):
        j = by["joint", robot]
        assert j.crossed, j.reason
        assert 0 < j.rms_error <= j.peak_error and j.energy > 0
    table = lc.format_comparison(rows)
    assert all(f"{name} / dextar_like (ekf)" in table for name in laws.LAW_NAMES.values())
