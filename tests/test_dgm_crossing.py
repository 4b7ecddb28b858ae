"""Issue 22: the paper's experiment, the Cartesian CTC fed by the DGM of the encoders (est.method 0), crosses.

The paper law + DGM at 2^17 counts/rev on both engines (the C engine and the FMPy master) and in libcosim from
the .ssp: the shipped dextar_like and vertical_like trajectories cross, peak tracking error <= 0.2 mm and
<= 1 mm (the issue's targets; measured 0.072 and 0.361 mm); the branch decisions are logged with time and
reason; the estimated tracking error |x_est - x_d| (what the paper's Fig. 4 plots) rises at each crossing.
A small campaign with every perturbation runs the campaign path (the 200-run studies are slow-marked below).
"""

from __future__ import annotations


import numpy as np
import pytest

from fivebar.ssp import campaign
from fivebar.ssp.cengine import open_engine
from fivebar.ssp.run import run_scenario
from fivebar.ssp.scenario import VERTICAL_TRAJECTORY, Scenario

PEAK_MM = {"dextar_like": 0.2, "vertical_like": 1.0}  # the targets


def _scenario(set_name: str, **kw) -> Scenario:
    traj = {"trajectory": VERTICAL_TRAJECTORY} if set_name == "vertical_like" else {}
    robot = {} if set_name == "dextar_like" else {"params": set_name}
    return Scenario(law="paper", estimator="dgm", **robot, **traj, **kw)


@pytest.fixture(scope="module")
def runs(fmu_build):
    out = {}
    for set_name in PEAK_MM:
        sc = _scenario(set_name)
        for engine in ("c", "fmpy"):
            sim = open_engine(engine, parameters=sc.parameters(), master=sc.master)
            try:
                out[set_name, engine] = run_scenario(sc, sim)
            finally:
                sim.close()
    return out


@pytest.mark.parametrize("set_name", list(PEAK_MM))
@pytest.mark.parametrize("engine", ["c", "fmpy"])
def test_paper_law_with_the_dgm_crosses_the_shipped_trajectory(runs, set_name, engine):
    r = runs[set_name, engine]
    m = r.metrics
    assert r.scenario.parameters()["plant"]["encoder.counts_per_rev"] == 2 ** 17  # the plant quantises
    assert m.crossed, m.reason
    assert m.modes_ok and len(r.scenario.meta["crossings"]) == 2
    assert m.peak_error * 1e3 <= PEAK_MM[set_name], m.peak_error
    est_mode = r.result.signals["controller.assembly_mode_est"]
    assert np.count_nonzero(np.diff(est_mode)) == 2  # one branch change per planned crossing, no chatter


@pytest.mark.parametrize("set_name", list(PEAK_MM))
def test_both_engines_give_the_same_dgm_run(runs, set_name):
    c, f = runs[set_name, "c"].result, runs[set_name, "fmpy"].result
    for name in ("plant.x", "plant.y", "controller.x_est", "controller.y_est"):
        assert np.abs(c[name] - f[name]).max() <= 1e-12, name


def test_estimated_tracking_error_rises_at_each_crossing_like_the_papers_fig4(runs):
    """The paper's Fig. 4: the estimated tracking error rises at the crossings. Ours: its peak lies within
    20 ms of each planned t* and is over 3x the largest estimated error 0.1 s or more away from every t*
    (measured 0.33 mm at t* +- 5.5 ms vs 0.07 mm; the true error peaks 0.04-0.07 mm, 21 ms after t*)."""
    r = runs["dextar_like", "c"]
    s, t = r.result.signals, r.result.time
    err_est = np.hypot(s["controller.x_est"] - s["controller.x_des"], s["controller.y_est"] - s["controller.y_des"])
    tc = [c["t"] for c in r.scenario.meta["crossings"]]
    away = np.all([np.abs(t - c) > 0.1 for c in tc], axis=0)
    for c in tc:
        near = np.abs(t - c) < 0.1
        k = np.argmax(np.where(near, err_est, 0.0))
        assert abs(t[k] - c) < 0.02, (c, t[k])
        assert err_est[k] > 3 * err_est[away].max(), (err_est[k], err_est[away].max())


def test_the_fmu_logs_each_branch_decision_with_time_and_reason(fmu_build):
    from fivebar.controller import fmu_log
    sc = _scenario("dextar_like")
    echoed: list[str] = []
    fmu_log.set_debug(True, echo=echoed.append)  # every message of every category, to echoed
    try:
        sim = open_engine("c", parameters=sc.parameters(), master=sc.master)
        try:
            run_scenario(sc, sim)
        finally:
            sim.close()
    finally:
        fmu_log.set_debug(False)
    lines = [ln for ln in echoed if "DGM branch " in ln and " -> " in ln]
    assert len(lines) == 2, lines
    for ln, (old, new), c in zip(lines, ((+1, -1), (-1, +1)), sc.meta["crossings"]):
        assert f"DGM branch {old:+d} -> {new:+d} (nearest the reference pose" in ln, ln
        t = float(ln.split("t = ")[1].split(" s")[0])
        assert abs(t - c["t"]) < 0.02, ln


def test_libcosim_runs_the_ssp_with_the_dgm_like_our_jacobi_master(fmu_build, tmp_path_factory):
    from libcosim_run import assert_pose_agrees
    from fivebar.ssp.fmus import build_system_ssp
    from fivebar.ssp.master import CoSimulation
    from fivebar.ssp.run import judge
    ssp_file = build_system_ssp(tmp_path_factory.mktemp("ssp") / "FiveBarCrossing.ssp")
    sc = Scenario(law="paper", estimator="dgm", master="jacobi")
    ours_sim = CoSimulation.from_ssp(ssp_file, master="jacobi", overrides={"controller.est.method": 0})
    try:
        ours = ours_sim.run(sc.t_end, 1e-3)
    finally:
        ours_sim.close()
    m = judge(ours, sc)
    assert m.crossed and m.peak_error * 1e3 <= PEAK_MM["dextar_like"], (m.reason, m.peak_error)
    assert_pose_agrees(ssp_file, sc.t_end, ours, controller_integers={"est.method": 0})


# The campaign with every perturbation (lengths +-0.1 mm, masses +-10 %, payload, encoder noise and offsets,
# initial offset, one step of delay): measured (docs/dgm_near_locus.md) modes as planned 194/200 (seed 7) and
# 198/200 (seed 2202); calibrated first, crossed 200/200 (seed 7).
SMALL = 10


def test_a_small_dgm_campaign_with_every_perturbation_keeps_the_planned_modes(fmu_build):
    specs = campaign.make_specs(SMALL, 2203, ["paper"], ["dgm"], campaign.PERTURBATIONS, str(Scenario().trajectory))
    rows, _ = campaign.run_campaign(specs, serial=True)
    s = campaign.summarize(rows)[0]
    assert s["errors"] == 0 and s["judged"] == SMALL
    assert all(r["modes_ok"] for r in rows), [(r["run"], r["reason"]) for r in rows if not r["modes_ok"]]


def test_a_run_whose_model_circles_miss_for_long_keeps_the_planned_modes(fmu_build):
    """Campaign seed 7, run 7: the controller's lengths and encoder zeros put the model's circles apart while the
    true |kappa| < 0.11 around the first crossing; the plain clamped DGM sat at one point for 2.5 s and the robot
    crossed back and forth ([1, -1, 1, -1, 1]). With the miss learnt in the band it keeps the planned modes."""
    spec = campaign.RunSpec(index=7, seed=7, law="paper", estimator="dgm", perturb=campaign.PERTURBATIONS,
                            trajectory=str(Scenario().trajectory))
    rows, _ = campaign.run_campaign([spec], serial=True)
    assert rows[0]["modes_ok"] is True, rows[0]["reason"]


@pytest.mark.slow
def test_two_hundred_dgm_runs_keep_the_planned_modes_995_per_mille(fmu_build):
    specs = campaign.make_specs(200, 7, ["paper"], ["dgm"], campaign.PERTURBATIONS, str(Scenario().trajectory))
    rows, wall = campaign.run_campaign(specs, serial=True)
    s = campaign.summarize(rows)[0]
    print(campaign.format_summary([s], wall, 200))
    assert s["errors"] == 0 and s["judged"] == 200
    ok = sum(bool(r["modes_ok"]) for r in rows)
    assert ok >= 0.995 * 200, [(r["run"], r["reason"]) for r in rows if not r["modes_ok"]]


@pytest.mark.slow
def test_two_hundred_calibrated_dgm_runs_cross_995_per_mille(fmu_build):
    specs = campaign.make_specs(200, 7, ["paper"], ["dgm"], campaign.PERTURBATIONS, str(Scenario().trajectory),
                                calibrated=True)
    rows, wall = campaign.run_campaign(specs, workers=2)
    s = campaign.summarize(rows)[0]
    print(campaign.format_summary([s], wall, 200))
    assert s["errors"] == 0 and s["judged"] == 200
    assert s["rate"] >= 0.995, [(r["run"], r["reason"]) for r in rows if not r["crossed"]]


def test_a_few_calibrated_dgm_runs_with_every_perturbation_cross(fmu_build):
    """The --calibrate path of the slow study above, at small size."""
    specs = campaign.make_specs(3, 2204, ["paper"], ["dgm"], campaign.PERTURBATIONS, str(Scenario().trajectory),
                                calibrated=True)
    rows, _ = campaign.run_campaign(specs, serial=True)
    assert [r["error"] for r in rows] == [""] * 3
    assert all(r["crossed"] for r in rows), [(r["run"], r["reason"]) for r in rows if not r["crossed"]]
