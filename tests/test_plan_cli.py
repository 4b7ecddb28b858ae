"""`fivebar plan` (ssp.cli.plan): --objective reaches the optimiser. Each objective's output, read back
from its CSV alone (not from the planner), passes `fivebar check` and wins on what it minimises under the
same duration bound (--move-time)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fivebar.controller import planner as pl
from fivebar.controller import trajectory as tf
from fivebar.plant.params import load

PSET = load("dextar_like")
WM = pl.DEFAULT_WORKING_MODES
EPS = PSET.control["ctrl.eps_sing"]
START, GOAL = (-0.04, 0.13), (0.03, 0.03)  # one way, across the locus


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    from fivebar.ssp.cli import main as fivebar
    d = tmp_path_factory.mktemp("objectives")
    out = {}
    for obj in pl.OBJECTIVES:
        csv = d / f"{obj}.csv"
        assert fivebar(["plan", "--objective", obj, "--move-time", "1.5", f"--start={START[0]},{START[1]}",
                        f"--goal={GOAL[0]},{GOAL[1]}", "--no-plot", "--out", str(csv)]) == 0
        assert fivebar(["check", str(csv)]) == 0, obj  # the checker's verdict: OK
        out[obj] = tf.load(csv)
    return out


def _move(table):
    """The rows of the move (between the rests): where the velocity is not zero, with one row either side."""
    moving = np.flatnonzero(np.hypot(*table.v.T) > 0)
    return slice(max(moving[0] - 1, 0), moving[-1] + 2)


def _jerk2(table) -> float:
    """Integral of |x'''|^2 from the CSV's accelerations (x is piecewise cubic: x''' constant per row)."""
    j = np.diff(table.a, axis=0) / table.dt
    return float(np.sum(j ** 2) * table.dt)


def _effort(table) -> float:
    """Integral of |tau|^2 of eq. (9) on the CSV's rows (without the Coulomb term, as the objective)."""
    p = PSET.model
    p0 = replace(p, leg1=replace(p.leg1, fc=0.0), leg2=replace(p.leg2, fc=0.0))
    tau = pl.feedforward_eq9(p0, table.x, table.v, table.a, WM, EPS)
    return float(np.trapezoid(np.sum(tau ** 2, axis=1), table.t))


def test_cli_objective_time_gives_the_shortest_move(outputs):
    d = {k: t.t[_move(t)][-1] - t.t[_move(t)][0] for k, t in outputs.items()}
    assert d["time"] < d["effort"] - 0.2 and d["time"] < d["jerk"] - 0.2, d


def test_cli_objective_jerk_gives_less_jerk_than_effort(outputs):
    assert _jerk2(outputs["jerk"]) < _jerk2(outputs["effort"])


def test_cli_objective_effort_gives_less_effort_than_jerk(outputs):
    assert _effort(outputs["effort"]) < _effort(outputs["jerk"])


def test_cli_objective_is_written_in_the_sidecar(outputs):
    assert {k: t.meta["objective"] for k, t in outputs.items()} == {k: k for k in pl.OBJECTIVES}


def test_fivebar_plan_imports_only_what_it_uses(tmp_path):
    """Issue 27: `fivebar plan` imports no scipy (the planner's spline and root and the LQR's Riccati equation are
    numpy), and matplotlib only when it writes the PNG; a fresh interpreter, so what the suite imported does not
    count (modules, not time: the time is the bench's `commands` row)."""
    import subprocess
    import sys
    code = ("import sys; from fivebar.ssp.cli import main; rc = main(sys.argv[1:]); "
            "print(rc, [m for m in ('scipy', 'matplotlib') if m in sys.modules])")
    for extra, want in ((["--no-plot"], "0 []"), ([], "0 ['matplotlib']")):
        p = subprocess.run([sys.executable, "-c", code, "plan", "--out", str(tmp_path / "p.csv"), *extra],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-2000:]
        assert p.stdout.strip().splitlines()[-1] == want, p.stdout[-2000:]
    assert (tmp_path / "p.png").is_file()
