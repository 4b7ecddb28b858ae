"""controller.trajectory: the CSV + JSON sidecar the controller FMU plays back, and the shipped defaults."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fivebar.controller import planner as pl
from fivebar.controller import trajectory as tf
from fivebar.ssp.cli import main as fivebar


@pytest.fixture(scope="module", params=[("ts", "dextar_like"), ("wd", "dextar_like"), ("ts", "vertical_like")],
                ids=["ts", "wd", "vertical_like"])
def shipped_and_fresh(request):
    crit, name = request.param
    return crit, tf.load(tf.default_path(crit, name)), pl.default_trajectory(crit, name)


# Two solves of the same NLP on different CPUs (another libm, FMA or not, MUMPS' own ordering) differ in
# round-off, and IPOPT then stops at a slightly different iterate: the two agree to its convergence tolerance
# (planner.IPOPT_OPTIONS["ipopt.tol"] = 1e-9), not to the last bit. 3e-13 m/s^2 was seen between an Intel and an
# AMD host; 1e-9 (in m, m/s, and relative to the peak acceleration) is what the solver promises.
PLAN_TOL = 1e-9


def test_shipped_default_equals_a_fresh_plan_to_the_solvers_tolerance(shipped_and_fresh):
    crit, table, fresh = shipped_and_fresh
    assert PLAN_TOL == pl.IPOPT_OPTIONS["ipopt.tol"]
    t, x, v, a = fresh.grid(table.dt)
    assert len(t) == len(table.t)
    assert np.allclose(table.t, t, rtol=0, atol=1e-12)
    stale = "shipped trajectory is stale: regenerate it with `fivebar plan --write-defaults`"
    assert np.abs(table.x - x).max() <= PLAN_TOL, stale
    assert np.abs(table.v - v).max() <= PLAN_TOL, stale
    assert np.abs(table.a - a).max() <= PLAN_TOL * np.abs(a).max(), stale
    meta = table.meta
    assert meta["criterion"] == crit
    assert len(meta["crossings"]) == len(fresh.crossings) == 2
    for q, c in zip(meta["crossings"], fresh.crossings):
        assert q["t"] == pytest.approx(c.t, abs=PLAN_TOL)
        assert [q["x"], q["y"]] == pytest.approx(list(c.x), abs=PLAN_TOL)
        assert (q["assembly_mode_before"], q["assembly_mode_after"]) == (c.mode_before, c.mode_after)


def test_shipped_default_meets_its_criterion_and_its_recorded_torque(shipped_and_fresh):
    """What matters of a shipped table, judged by the independent checker on the table itself: it crosses where
    the sidecar says, the criterion holds there to the solver's tolerance (relative to the terms that cancel),
    and the peak feed-forward torque is the one the sidecar recorded."""
    from fivebar.controller import checker

    crit, table, _ = shipped_and_fresh
    rep = checker.check(table, table.meta["params"])
    assert [c.planned for c in rep.crossings] == [True, True]
    for c in rep.crossings:
        assert abs(c.residual_ts) <= PLAN_TOL * c.scale, (c.residual_ts, c.scale)
        if crit == "wd":
            assert c.w_d_norm <= PLAN_TOL * c.scale, (c.w_d_norm, c.scale)
    ff = table.meta["feedforward"]
    assert rep.peak_tau_eq9 == pytest.approx(ff["peak_tau_eq9"], rel=PLAN_TOL)


def test_shipped_default_is_a_return_trip_crossing_twice_for_its_set(shipped_and_fresh):
    _, table, fresh = shipped_and_fresh
    m = table.meta
    assert m["params"] == fresh.params_name and m["working_modes"] == list(pl.DEFAULT_WORKING_MODES)
    assert tf.default_path(m["criterion"], m["params"]) == table.path
    assert m["return_trip"] and m["initial_assembly_mode"] == m["final_assembly_mode"] == 1
    assert [c["assembly_mode_after"] for c in m["crossings"]] == [-1, 1]
    assert np.allclose(table.x[0], m["start"]) and np.allclose(table.x[-1], m["start"])
    assert m["feedforward"]["peak_tau_eq9"] < m["feedforward"]["tau_max"]


def test_file_is_fine_enough_and_simple_enough_for_1khz_playback_in_c():
    path = tf.default_path("ts")
    lines = path.read_text().splitlines()
    assert lines[0] == "t,x,y,vx,vy,ax,ay"
    dt = float(lines[2].split(",")[0])
    assert dt <= 1e-3 and abs(1e-3 / dt - round(1e-3 / dt)) < 1e-9  # whole rows per control period
    for line in lines[1:]:
        cells = line.split(",")
        assert len(cells) == 7
        [float(c) for c in cells]  # numbers only: no comments, no blank lines
    # the rest at the end lasts long enough for a controller to settle
    table = tf.load(path)
    moving = np.flatnonzero(np.hypot(*table.v.T) > 0)
    assert table.duration - table.t[moving[-1]] >= 0.5


def test_save_then_load_round_trips(tmp_path):
    traj = pl.plan("dextar_like", pl.DEFAULT_START, pl.DEFAULT_GOAL, optimise=False)
    csv, side = tf.save(traj, tmp_path / "one_way.csv", dt=1e-3)
    table = tf.load(csv)
    t, x, v, a = traj.grid(1e-3)
    assert np.allclose(table.x, x, atol=1e-15) and np.allclose(table.a, a, atol=1e-13)
    assert table.meta["rows"] == len(t) and table.meta["criterion"] == "ts"
    assert table.meta["crossings"][0]["t"] == pytest.approx(traj.crossings[0].t)


def _write(tmp_path, text: str):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    return f


@pytest.mark.parametrize("text, where, what", [
    ("t,x,y,vx,vy,ax\n0,0,0,0,0,0\n", ":1:", "header"),
    ("t,x,y,vx,vy,ax,ay\n0,0,0,0,0,0,0\n0.0005,0,0,0,zero,0,0\n", ":3:", "not a number"),
    ("t,x,y,vx,vy,ax,ay\n0,0,0,0,0,0,0\n0.0005,0,0,0,0,0\n", ":3:", "6 values"),
    ("t,x,y,vx,vy,ax,ay\n0,0,0,0,0,0,0\n0.0005,0,0,0,0,0,0\n0.0011,0,0,0,0,0,0\n", ":4:", "off the uniform grid"),
    ("t,x,y,vx,vy,ax,ay\n0,0,0,0,0,0,0\n0.0005,0,0,nan,0,0,0\n", ":3:", "vx not finite"),
    ("t,x,y,vx,vy,ax,ay\n0,0,0,0,0,0,0\n\n", ":3:", "blank line"),
    ("t,x,y,vx,vy,ax,ay\n0,0,0,0,0,0,0\n0.002,0,0,0,0,0,0\n", "", "coarser than the 1 ms"),
    ("t,x,y,vx,vy,ax,ay\n0.1,0,0,0,0,0,0\n0.2,0,0,0,0,0,0\n", ":2:", "must start at 0"),
])
def test_loader_errors_name_the_file_and_line(tmp_path, text, where, what):
    f = _write(tmp_path, text)
    with pytest.raises(tf.TrajectoryFileError) as exc:
        tf.load(f)
    msg = str(exc.value)
    assert msg.startswith(f"{f}{where}") and what in msg


def test_sidecar_errors_name_the_key(tmp_path):
    traj = pl.plan("dextar_like", pl.DEFAULT_START, pl.DEFAULT_GOAL, optimise=False)
    csv, side = tf.save(traj, tmp_path / "x.csv", dt=1e-3)
    meta = json.loads(side.read_text())
    del meta["working_modes"]
    side.write_text(json.dumps(meta))
    with pytest.raises(tf.TrajectoryFileError, match="missing key 'working_modes'"):
        tf.load(csv)
    side.write_text("{ not json")
    with pytest.raises(tf.TrajectoryFileError, match=r"x\.json:1: not valid JSON"):
        tf.load(csv)


def test_cli_plan_writes_csv_sidecar_png_and_check_passes(tmp_path, capsys):
    out = tmp_path / "demo.csv"
    assert fivebar(["plan", "--no-optimise", "--return", "--out", str(out)]) == 0
    assert out.is_file() and out.with_suffix(".json").is_file() and out.with_suffix(".png").is_file()
    assert "crossing 2" in capsys.readouterr().out
    assert fivebar(["check", str(out)]) == 0
    assert capsys.readouterr().out.startswith("OK: crosses the Type 2 locus 2 time(s) as planned")
    assert fivebar(["check", "--json", str(out)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["criterion"] == "ts" and len(rep["crossings"]) == 2


def test_cli_plan_bad_request_fails_with_one_line(tmp_path, capsys):
    # a request the robot cannot fly is bad input (issue 21: one line naming the robot's file, status 2)
    assert fivebar(["plan", "--start", "0.3,0.3", "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "start (0.3, 0.3) is unreachable" in err[0]
    assert fivebar(["check", str(tmp_path / "missing.csv")]) == 2  # a bad argument: status 2 (issue 16)
    assert "no such file" in capsys.readouterr().err
