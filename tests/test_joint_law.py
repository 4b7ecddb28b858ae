"""Law 3 (joint, docs/joint_space_ctc.md) on the shipped crossings (issue 24's targets): both engines, a foreign
master (OMSimulator on the .ssp), and the campaign of every perturbation with the calibrated EKF.

The law's replay-equality with the Python reference is tests/test_fmu_controller_replay.py; its algebra
(the filtered pseudo-inverse) tests/test_laws.py.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from fivebar.controller import metrics
from fivebar.ssp import campaign
from fivebar.ssp.cengine import CEngine
from fivebar.ssp.master import CoSimulation
from fivebar.ssp.run import judge
from fivebar.ssp.scenario import DEFAULT_TRAJECTORY, VERTICAL_TRAJECTORY, Scenario
from test_foreign_tools import _oms_prefix, _oms_result, _read_csv  # OMSimulator's CSV, as the foreign-tool tests read it

CROSSINGS = {"dextar_like": Scenario(law="joint"),
             "vertical_like": Scenario(law="joint", trajectory=VERTICAL_TRAJECTORY, params="vertical_like")}
PEAK_TARGET = 5e-4  # m, issue 24: peak tracking error of a new law on the shipped crossings
SETTLE_TARGET = metrics.SETTLE_TOL  # m, issue 24's 0.1 mm: the verdict's own settling tolerance


@pytest.mark.parametrize("robot", list(CROSSINGS))
def test_joint_law_crosses_each_shipped_trajectory_in_both_engines_alike(fmu_build, robot):
    """EKF at 2^17 counts/rev (the sets' encoder): the C engine and the FMPy master call the same binaries with the
    same inputs in the same order, so every signal is equal to the last bit; the run crosses and settles.
    Peak error within the target on both: 0.018 mm and 0.373 mm (vertical_like, with law 3's own band
    ctrl.joint_eps_sing = 0.02; 0.80 mm at the paper law's 0.05, where gravity along t_s goes unanswered in the
    band: docs/joint_space_ctc.md), and on vertical_like better than the paper law at its band (0.78 mm)."""
    sc = CROSSINGS[robot]
    assert sc.parameters()["plant"]["encoder.counts_per_rev"] == 2 ** 17
    with CoSimulation(parameters=sc.parameters(), master=sc.master) as f, \
            CEngine(parameters=sc.parameters(), master=sc.master) as c:
        rf, rc = f.run(sc.t_end, sc.step), c.run(sc.t_end, sc.step)
    assert max(float(np.max(np.abs(rf.signals[k] - rc.signals[k]))) for k in rf.signals) == 0.0
    m = judge(rc, sc)
    print(f"{robot}: peak {m.peak_error * 1e3:.3f} mm, RMS {m.rms_error * 1e3:.3f} mm, final "
          f"{m.final_error * 1e3:.4f} mm, peak |tau| {m.peak_tau:.3f} N m")
    assert m.crossed, m.reason
    assert m.final_error <= SETTLE_TARGET
    assert m.peak_error <= PEAK_TARGET
    if robot == "vertical_like":
        with CoSimulation(parameters=sc.with_(law="paper").parameters()) as f:
            paper = judge(f.run(sc.t_end, sc.step), sc.with_(law="paper"))
        assert m.peak_error < 0.6 * paper.peak_error  # 0.373 against 0.782 mm: the narrower band's doing


@pytest.mark.parametrize("robot", list(CROSSINGS))
def test_joint_law_crosses_in_omsimulator_from_the_ssp(fmu_build, foreign_tool_fn, tmp_path, robot):
    """A master we did not write (OMSimulator's Jacobi FixedStepMaster: one step of feedback delay) runs the
    robot's .ssp with ctrl.law = 3 and ctrl.actuation_delay = the step (the master's timing told: the torque of
    doStep(t) acts from t + H) in its controller's parameter set; the project's verdict judges its CSV.
    It crosses, settles and peaks within the targets on both. Not told the step, vertical_like peaked at 0.80 mm
    (the delay, not the band: our Jacobi master gives 0.86 mm at any ctrl.joint_eps_sing <= 0.02; told, 0.43 mm;
    tests/test_actuation_delay.py)."""
    from fivebar.ssp.ssp_builder import build_robot_ssp, read_ssp
    exe = foreign_tool_fn("OMSimulator")
    sc = CROSSINGS[robot].with_(master="jacobi")
    ssp = build_robot_ssp(tmp_path / "joint.ssp", robot, sc.trajectory,
                          overrides={"ctrl.law": 3, "ctrl.actuation_delay": sc.step})
    r = subprocess.run([str(exe), f"--stopTime={sc.t_end!r}", f"--resultFile={tmp_path / 'run.csv'}", str(ssp)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    got = _read_csv(tmp_path / "run.csv", _oms_prefix())
    res = _oms_result(got, sc.step)
    n = len(res.time)
    m = judge(res, sc)
    print(f"{robot} in OMSimulator: peak {m.peak_error * 1e3:.3f} mm, final {m.final_error * 1e3:.4f} mm")
    assert m.crossed, m.reason
    assert m.final_error <= SETTLE_TARGET
    assert m.peak_error <= PEAK_TARGET
    # the law that ran is law 3: the .ssp's controller set holds it, and through the first crossing (where the laws
    # differ most) OMSimulator's torque is our Jacobi master's on the same .ssp, 1e-6 of the paper law's distance
    # (later a round-off-sized difference grows until the masters' plants read an encoder count apart, ~1.7 s,
    # and then the paths part by ~1e-6 m)
    spec = read_ssp(ssp)
    try:
        assert int(spec.parameters["controller"]["ctrl.law"]) == 3
        assert float(spec.parameters["controller"]["ctrl.actuation_delay"]) == sc.step
    finally:
        shutil.rmtree(spec.tmpdir, ignore_errors=True)
    with CoSimulation.from_ssp(ssp, master="jacobi") as ours:
        o = ours.run(sc.t_end, sc.step)
    paper_set = sc.with_(law="paper").parameters()
    paper_set["controller"]["ctrl.actuation_delay"] = sc.step
    with CoSimulation(parameters=paper_set, master="jacobi") as f:
        paper = f.run(sc.t_end, sc.step)
    assert len(o.time) == n and np.allclose(res.time, o.time, rtol=0, atol=1e-9)
    upto = res.time <= sc.plan.crossing_times[0] + 0.1
    masters = np.abs(res["controller.tau1"][upto] - o["controller.tau1"][upto]).max()
    laws_apart = np.abs(paper["controller.tau1"][upto] - o["controller.tau1"][upto]).max()
    print(f"through the first crossing: torque OMSimulator vs ours {masters:.2e} N m, joint vs paper law "
          f"{laws_apart:.2e} N m")
    assert masters < 1e-6 * laws_apart


def _calibrated_campaign(n: int, seed: int) -> tuple[dict, list[dict]]:
    specs = campaign.make_specs(n, seed, ["joint"], ["ekf"], campaign.PERTURBATIONS, DEFAULT_TRAJECTORY,
                                calibrated=True)
    rows, wall = campaign.run_campaign(specs, serial=True)
    s = campaign.summarize(rows)[0]
    print(campaign.format_summary([s], wall, n))
    return s, rows


def test_joint_law_with_the_calibrated_ekf_crosses_under_every_perturbation(fmu_build):
    """The small version of the slow campaign below: every perturbation at once, the controller calibrated first.
    At the slow campaign's >= 99.5 % a failure among 6 runs has probability < 3 %."""
    s, rows = _calibrated_campaign(6, 11)
    assert s["errors"] == 0 and s["judged"] == 6
    assert s["crossed"] == 6, [r["reason"] for r in rows if not r["crossed"]]


@pytest.mark.slow
def test_two_hundred_calibrated_joint_law_runs_cross_at_least_995_per_mille(fmu_build):
    """`fivebar campaign --runs 200 --seed 7 --laws joint --estimators ekf --perturb all --calibrate`."""
    s, rows = _calibrated_campaign(200, 7)
    assert s["errors"] == 0 and s["judged"] == 200
    assert s["rate"] >= 0.995, [r["reason"] for r in rows if not r["crossed"]]


def test_model_at_the_estimate_is_the_default_because_along_the_reference_a_delayed_loop_loses_vertical_like():
    """Why ctrl.joint_model defaults to 1 (`fivebar study joint`, docs/joint_space_ctc.md): with a step of feedback
    delay (a Jacobi master's) on vertical_like, the model along the reference leaves the robot in the other
    assembly mode (its model, t_s and projection band are the plan's, not the robot's), the model at the
    estimate crosses."""
    from fivebar.controller import laws
    from fivebar.ssp import study
    from fivebar.controller.python_controller import CONTROL_DEFAULTS
    assert CONTROL_DEFAULTS["ctrl.joint_model"] == laws.JOINT_MODEL_ESTIMATE
    rows = [r for r in study.joint_rows(quick=True, robots=("vertical_like",), estimators=("ekf",), delays=(1,))
            if r.label["law"].startswith("joint")]
    res = {r["law"]: r for r in study.run_rows(rows, *study.BACKENDS["python"], jobs=1)}
    ref, est = res["joint, model along the reference"], res["joint, model at the estimate"]
    assert not ref["crossed"] and ref["modes"] != ref["planned"]
    assert est["crossed"], est["reason"]
