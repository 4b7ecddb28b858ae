"""controller.checker: crossings found, criterion kind and residual, margins, torques, verdict."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fivebar.controller import checker as ck
from fivebar.controller import planner as pl
from fivebar.controller import trajectory as tf

WM = pl.DEFAULT_WORKING_MODES


def _straight_csv(path, a, b, T=1.5, rest=0.3, dt=5e-4):
    """A user's trajectory: straight line a -> b, quintic rest-to-rest time law, no criterion."""
    t = np.arange(int(round((T + 2 * rest) / dt)) + 1) * dt
    u = np.clip((t - rest) / T, 0.0, 1.0)
    s, ds, dds = 10 * u**3 - 15 * u**4 + 6 * u**5, (30 * u**2 - 60 * u**3 + 30 * u**4) / T, \
        (60 * u - 180 * u**2 + 120 * u**3) / T**2
    d = np.asarray(b, float) - np.asarray(a, float)
    tf.write_csv(path, t, np.asarray(a) + np.outer(s, d), np.outer(ds, d), np.outer(dds, d))
    return path


@pytest.fixture(scope="module")
def three_plans():
    return {c: pl.plan("dextar_like", pl.DEFAULT_START, pl.DEFAULT_GOAL, return_trip=True, criterion=c,
                       optimise=False) for c in pl.CRITERIA}


def test_checker_tells_ts_wd_and_none_apart(three_plans):
    reps = {c: ck.check(tr) for c, tr in three_plans.items()}
    assert {c: r.criterion for c, r in reps.items()} == {"ts": "ts", "wd": "wd", "none": "none"}
    assert reps["ts"].ok and reps["wd"].ok and not reps["none"].ok
    assert "t_s^T w_d = 0 (eq. 5) but not w_d = 0" in reps["ts"].verdict
    assert "not by the multimodel baseline" in reps["ts"].verdict
    assert "w_d = 0 (Pagis et al. 2015" in reps["wd"].verdict
    assert "violates the criterion" in reps["none"].verdict and "eq. (4) is unbounded" in reps["none"].verdict
    for c in ("ts", "wd"):
        assert all(cr.planned for cr in reps[c].crossings) and len(reps[c].crossings) == 2
    # exact evaluation of a planned trajectory: residual at rounding
    assert max(cr.residual_rel_wd for cr in reps["ts"].crossings) < 1e-9
    # eq. (4) near the crossing: bounded with the criterion, far larger without it on the same grid
    assert max(cr.tau_eq4_near for cr in reps["ts"].crossings) < 0.1
    # (the CSV rows sit where they sit: the new planner puts t* on a row, so eq. 4's 1/|t - t*| growth is
    # judged 10 us from the crossings the checker found, on the exact trajectory)
    def eq4_at(c, tr, h=1e-5):
        x, v, a = tr.sample(np.array([c.t - h, c.t + h]))
        return float(np.nanmax(np.abs(pl.feedforward_eq4(ck.load("dextar_like").model, x, v, a,
                                                         tr.working_modes))))
    assert min(eq4_at(c, three_plans["none"]) for c in reps["none"].crossings) > 5 * reps["ts"].peak_tau_eq9
    assert max(eq4_at(c, three_plans["ts"]) for c in reps["ts"].crossings) < 0.1


def test_checker_on_the_shipped_csvs_finds_both_planned_crossings():
    for c in ("ts", "wd"):
        rep = ck.check(tf.load(tf.default_path(c)))
        assert rep.ok and rep.criterion == c, rep.verdict
        assert [cr.mode_after for cr in rep.crossings] == [-1, 1]
        for cr, q in zip(rep.crossings, rep_meta(c)["crossings"]):
            assert cr.t == pytest.approx(q["t"], abs=1e-9)  # found from the samples by root-finding kappa
            assert abs(cr.residual_ts) / cr.scale < ck.CRITERION_TOL


def rep_meta(c):
    return json.loads(tf.sidecar_path(tf.default_path(c)).read_text())


def test_users_straight_line_without_criterion_is_refused(tmp_path):
    f = _straight_csv(tmp_path / "line.csv", pl.DEFAULT_START, pl.DEFAULT_GOAL)
    rep = ck.check(tf.load(f), "dextar_like", WM)
    assert not rep.ok and rep.criterion == "none" and len(rep.crossings) == 1
    assert rep.crossings[0].planned is None  # no sidecar: nothing to compare with
    assert rep.verdict.startswith("NOT OK") and "violates the criterion" in rep.verdict


def test_passage_through_coincident_elbows_is_reported_degenerate(tmp_path):
    # along x = 0 in elbows-out, kappa changes sign at y ~ -0.022 where the elbows coincide at (0, 0.068)
    f = _straight_csv(tmp_path / "degen.csv", (0.0, -0.045), (0.0, 0.0))
    rep = ck.check(tf.load(f), "dextar_like", WM)
    assert len(rep.crossings) == 1 and rep.crossings[0].degenerate
    assert not rep.ok and "degenerate" in rep.verdict


def test_type1_margin_violation_is_reported(tmp_path):
    a11 = np.array([-0.059, 0.0])
    near_stretched = a11 + 0.17998 * np.array([np.cos(np.pi / 3), np.sin(np.pi / 3)])  # leg 1 almost straight
    f = _straight_csv(tmp_path / "t1.csv", (0.0, 0.13), near_stretched)
    rep = ck.check(tf.load(f), "dextar_like", WM)
    assert rep.type1_margin < ck.TYPE1_MARGIN
    assert not rep.ok and "Type 1 singularity" in rep.verdict


def test_unplanned_and_missing_crossings_are_reported(tmp_path):
    src = tf.default_path("ts")
    dst = tmp_path / "edited.csv"
    dst.write_text(src.read_text())
    meta = rep_meta("ts")
    real = meta["crossings"]
    meta["crossings"] = [real[0], {**real[1], "t": 2.0}]  # second crossing announced at the wrong time
    tf.sidecar_path(dst).write_text(json.dumps(meta))
    rep = ck.check(tf.load(dst))
    assert not rep.ok
    assert any("unplanned change of assembly mode -1 -> +1" in p for p in rep.problems)
    assert any("planned crossing at t = 2.0000 s does not happen" in p for p in rep.problems)
    assert [cr.planned for cr in rep.crossings] == [True, False]


def test_torque_over_the_limit_is_reported(three_plans):
    rep = ck.check(three_plans["ts"], tau_max=0.01)
    assert not rep.ok and rep.over_limit_time > 0 and "exceeds tau_max = 0.01 N m" in rep.verdict


def test_unreachable_samples_are_reported(tmp_path):
    f = _straight_csv(tmp_path / "far.csv", (0.0, 0.1), (0.0, 0.25))
    rep = ck.check(tf.load(f), "dextar_like", WM)
    assert rep.unreachable > 0 and not rep.ok and "unreachable" in rep.verdict


def test_report_text_lists_every_crossing(three_plans):
    text = ck.format_report(ck.check(three_plans["ts"]))
    assert "crossing 1: t = " in text and "crossing 2: t = " in text and "criterion ts" in text


def test_cli_check_exits_nonzero_on_a_trajectory_without_the_criterion(tmp_path, capsys):
    from fivebar.ssp.cli import main as fivebar
    out = tmp_path / "none.csv"
    assert fivebar(["plan", "--criterion", "none", "--no-optimise", "--no-plot", "--out", str(out)]) == 0
    capsys.readouterr()
    from fivebar.plant import exit_codes
    assert fivebar(["check", str(out)]) == exit_codes.CHECK_FAILED
    text = capsys.readouterr().out
    assert text.startswith("NOT OK") and "criterion none" in text
