"""The planner on random robots (issue 11): lengths within +-20 %, payload 0-0.3 kg, gravity 0 or 9.81 m/s^2
in a random in-plane direction, start and goal on either side of the Type 2 locus.

Each returned trajectory is judged by what does not reuse the planner: its CSV + sidecar read back, the
checker (controller.checker: quintic Hermite between the CSV rows, the numeric model) for the criterion
residual at each crossing (< 1e-6 of the wrench scale) and the eq. (9) torque on the CSV's 0.5 ms rows (at
least ten times finer than the planner's nodes), and the co-simulation of the plant and controller FMUs given
that robot's parameters (paper law, EKF), which must cross as planned, and the same with the DGM estimate of the
encoders (issue 22: >= 95 % of the robots). A few robots run by default; the whole sweep
(ssp.bench.planner.SWEEP_SIZE robots) is marked slow and prints the fractions planned and crossed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fivebar.controller import checker
from fivebar.controller import planner as pl
from fivebar.ssp.bench.planner import Robot, sweep
from fivebar.controller import trajectory as tf
from fivebar.plant.params import load

BASE = load("dextar_like")
WM = pl.DEFAULT_WORKING_MODES
DEFAULT_RUN = 3  # robots of the sweep in the default test run


@dataclass
class Outcome:
    robot: Robot
    planned: bool
    crossed: bool | None = None
    why: str = ""
    dgm_crossed: bool | None = None  # the paper law with the DGM estimate (est.method 0)
    dgm_why: str = ""


def evaluate(robot: Robot, tmp: Path) -> Outcome:
    """Plan, check independently, co-simulate; PlanningError counts as 'not planned' (with its reason)."""
    try:
        traj = pl.plan(robot.p, robot.start, robot.goal, WM)
    except pl.PlanningError as exc:
        return Outcome(robot, False, None, str(exc))
    csv, _ = tf.save(traj, tmp / f"robot{robot.index}.csv")
    table = tf.load(csv)
    tau_max = BASE.control["ctrl.tau_max"]
    rep = checker.check(table, robot.p, tau_max=tau_max)
    assert rep.ok, rep.verdict
    assert len(rep.crossings) == len(traj.crossings) >= 1
    for c in rep.crossings:
        assert c.planned
        assert abs(c.residual_ts) < 1e-6 * c.scale, (robot.index, c.residual_ts, c.scale)
    assert table.dt * 10 <= np.min(np.diff(traj.nodes)) + 1e-12  # the check's grid: >= 10x finer
    assert rep.peak_tau_eq9 <= tau_max
    from fivebar.ssp.run import run_scenario
    from fivebar.ssp.scenario import Scenario
    model = robot.p.to_dict()
    sc = Scenario(trajectory=csv, plant_overrides=model, controller_overrides=model)
    m = run_scenario(sc).metrics
    d = run_scenario(sc.with_(estimator="dgm")).metrics
    return Outcome(robot, True, bool(m.crossed), m.reason, bool(d.crossed), d.reason)


@pytest.fixture(scope="module")
def fmus():
    from fivebar.ssp.fmus import ensure_built
    ensure_built()


def test_sweep_robots_are_what_the_issue_asks():
    rs = sweep()
    b = BASE.model
    assert len(rs) >= 20
    for r in rs:
        for new, old in ((r.p.d, b.d), (r.p.leg1.lp, b.leg1.lp), (r.p.leg1.ld, b.leg1.ld),
                         (r.p.leg2.lp, b.leg2.lp), (r.p.leg2.ld, b.leg2.ld)):
            assert 0.8 * old <= new <= 1.2 * old
        assert 0.0 <= r.p.m_e - b.m_e <= 0.3
        assert math.isclose(math.hypot(r.p.gx, r.p.gy), r.gravity) and r.gravity in (0.0, 9.81)
        assert np.sign(pl.pose_kappa(r.p, r.start, WM)) == -np.sign(pl.pose_kappa(r.p, r.goal, WM))
    assert {r.gravity for r in rs} == {0.0, 9.81}


# Robot 1 (gravity along t_s) is in the default run: before the planner kept its paths out of the law's
# singular band (PlanOptions.band_margin, kappa_rate) the closed loop carried it back across the locus.
@pytest.mark.parametrize("i", range(DEFAULT_RUN))
def test_a_few_sweep_robots_plan_check_and_cross_with_both_fmus(i, fmus, tmp_path):
    out = evaluate(sweep()[i], tmp_path)
    assert out.planned, out.why
    assert out.crossed, out.why
    assert out.dgm_crossed, out.dgm_why


@pytest.mark.slow
def test_whole_sweep_planned_and_crossed(fmus, tmp_path, capsys):
    outs = [evaluate(r, tmp_path) for r in sweep()]
    planned = [o for o in outs if o.planned]
    crossed = [o for o in planned if o.crossed]
    dgm = [o for o in planned if o.dgm_crossed]
    with capsys.disabled():
        print(f"\nplanner sweep: {len(planned)}/{len(outs)} planned, {len(crossed)}/{len(planned)} of them "
              f"crossed in the FMU co-simulation (EKF), {len(dgm)}/{len(planned)} with the DGM estimate")
        for o in outs:
            if not o.planned or not o.crossed:
                print(f"  robot {o.robot.index} (g = {o.robot.gravity:g}): "
                      f"{'not planned' if not o.planned else 'did not cross'}: {o.why}")
            elif not o.dgm_crossed:
                print(f"  robot {o.robot.index} (g = {o.robot.gravity:g}): DGM did not cross: {o.dgm_why}")
    assert len(planned) >= 0.95 * len(outs)
    assert len(crossed) == len(planned)
    assert len(dgm) >= 0.95 * len(planned)


def test_vertical_like_default_crossing_crosses_in_the_demo_with_both_fmus(fmus):
    from fivebar.ssp import demo
    from fivebar.ssp.run import run_scenario
    sc = demo.demo_scenarios()[-1]
    assert sc.set_name == "vertical_like" and sc.law == "paper" and sc.estimator == "ekf"
    meta = sc.meta
    assert meta["params"] == "vertical_like" and len(meta["crossings"]) == 2
    assert load("vertical_like").model.gy == -9.81
    m = run_scenario(sc).metrics
    assert m.crossed, m.reason
    assert "(vertical_like)" in demo.row_label(sc)
