"""ctrl.law = 4 (lqr) through Type 2: the C FMU replays the Python reference, and the law crosses the shipped
trajectories with the EKF at 2^17 counts/rev in both engines and in a foreign master (libcosim) within the
issue's targets (peak error <= 0.5 mm; settled within 0.1 mm is part of controller.metrics' verdict)."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller import closed_loop as cl
from fivebar.controller import metrics
from fivebar.controller import trajectory as trj
from fivebar.controller.laws import LAW_LQR
from fivebar.controller.python_controller import INPUTS, OUTPUTS, PythonController, replay
from fivebar.ssp import system
from fivebar.ssp.cengine import open_engine
from fivebar.ssp.run import judge
from fivebar.ssp.scenario import Scenario, VERTICAL_TRAJECTORY

TOL = 1e-9  # as tests/test_fmu_controller_replay.py: round-off of the closed forms, C against numpy
PEAK_MM = 0.5  # the target
SETS = {"dextar_like": trj.default_path("ts"), "vertical_like": VERTICAL_TRAJECTORY}


class _Recorder(PythonController):
    log_rows: list

    def do_step(self, t: float, H: float) -> int:
        self.log_rows.append((t, dict(self.inputs)))
        return super().do_step(t, H)


@pytest.mark.parametrize("set_name,t_end", [("dextar_like", None), ("vertical_like", 1.7)])
def test_the_fmu_plays_the_gain_schedule_as_the_python_reference(controller_fmu, replay_fmu_fn, set_name, t_end):
    """Logged inputs of a Python closed loop (EKF, 2^17), fed to the reference and to the FMU (FMI 2 and 3): every
    output within 1e-9. dextar_like start to rest; vertical_like through its first crossing (t* = 1.40 s)."""
    rows: list = []
    got: dict = {}

    def factory(params, log=None):
        got.update(params)
        c = _Recorder(params, log=log)
        c.log_rows = rows
        c.initialize()
        return c

    sc = cl.Scenario(law=LAW_LQR, method=1, pose_source=0, h_max=5e-4, settle_time=0.3, t_end=t_end,
                     ref_file=str(SETS[set_name]), parameter_set=set_name)
    run = cl.run(sc, controller_factory=factory)
    if t_end is None:
        assert run.metrics["crossed"], run.metrics["reason"]
    t = np.array([r[0] for r in rows])
    inputs = {k: np.array([r[1][k] for r in rows]) for k in INPUTS}
    py = replay(got, t, inputs, H=sc.H)
    assert py["status"].max() == 0 and py["projecting"].max() == 1.0  # ran, and through the singular band
    assert np.unique(py["assembly_mode_est"]).tolist() == [-1.0, 1.0]
    for version in (2, 3):
        diff = {k: float(np.max(np.abs(py[k] - v))) for k, v in
                replay_fmu_fn(controller_fmu(version), got, t, inputs, sc.H).items() if k in OUTPUTS}
        assert max(diff.values()) <= TOL, (version, {k: v for k, v in diff.items() if v > TOL})


def _run(sc: Scenario, engine: str, master: str = "gauss-seidel"):
    sim = open_engine(engine, parameters=sc.parameters(), master=master)
    try:
        res = sim.run(sc.t_end, sc.step)
    finally:
        sim.close()
    return res, judge(res, sc)


@pytest.mark.parametrize("set_name", list(SETS))
def test_the_lqr_crosses_the_shipped_trajectory_with_the_ekf_in_both_engines_alike(fmu_build, set_name):
    """The C engine and the FMPy master: crossed, peak error <= 0.5 mm, settled within 0.1 mm, the same run to the
    last bit (same binaries, same inputs)."""
    sc = Scenario(trajectory=SETS[set_name], law="lqr", estimator="ekf", counts_per_rev=2 ** 17)
    runs = {engine: _run(sc, engine) for engine in ("c", "fmpy")}
    for engine, (_, m) in runs.items():
        assert m.crossed, (engine, m.reason)
        assert m.peak_error * 1e3 <= PEAK_MM and m.final_error <= 1e-4, (engine, m.peak_error, m.final_error)
    for name in ("plant.x", "plant.y", "controller.tau1", "controller.tau2"):
        assert np.array_equal(runs["c"][0][name], runs["fmpy"][0][name]), name
    if set_name == "vertical_like":  # docs: a fifth of the paper law's peak error on the standing robot
        paper = _run(sc.with_(law="paper"), "c")[1]
        assert runs["c"][1].peak_error < 0.3 * paper.peak_error, (runs["c"][1].peak_error, paper.peak_error)


@pytest.mark.parametrize("set_name", list(SETS))
def test_libcosim_crosses_with_the_lqr_as_our_jacobi_master(fmu_build, tmp_path_factory, set_name):
    """A foreign master: libcosim on the .ssp of the robot and its trajectory (`fivebar ssp`: the trajectory and its
    gain schedule packed in the controller's resources/), ctrl.law = 4 set on the controller. Its run crosses
    within the targets, judged by controller.metrics on libcosim's own signals; the plant's pose equals our Jacobi
    master's within 1e-9 m up to the first planned crossing (after it, on vertical_like, round-off that the locus
    amplifies along t_s reaches 1e-6 m: measured for the paper's law as well)."""
    from libcosim_run import signals
    from fivebar.ssp.ssp_builder import build_robot_ssp
    ssp_file = build_robot_ssp(tmp_path_factory.mktemp("ssp") / f"{set_name}.ssp", set_name, SETS[set_name])
    sc = Scenario(trajectory=SETS[set_name], law="lqr", estimator="ekf", master="jacobi")
    sim = open_engine("c", master="jacobi", ssp=ssp_file)
    sim.parameters.setdefault(system.CONTROLLER, {}).update({"ctrl.law": LAW_LQR})
    try:
        ours = sim.run(sc.t_end, sc.step)
    finally:
        sim.close()
    assert judge(ours, sc).crossed
    s = signals(ssp_file, sc.t_end, controller_integers={"ctrl.law": LAW_LQR})
    col = lambda a, b: np.column_stack((s[a], s[b]))  # noqa: E731
    m = metrics.evaluate(s["time"], col("plant.x", "plant.y"), col("controller.x_des", "controller.y_des"),
                         col("controller.tau1", "controller.tau2"), s["plant.kappa"], sc.plan, sc.tau_max,
                         s["controller.status"], col("controller.x_est", "controller.y_est"))
    assert m.crossed and m.peak_error * 1e3 <= PEAK_MM, (m.reason, m.peak_error)
    k = np.rint(s["time"] / sc.step).astype(int)
    before = (s["time"] < sc.plan.crossing_times[0]) & (k < len(ours.time))
    for name in ("x", "y"):
        assert np.abs(s[f"plant.{name}"][before] - ours[f"plant.{name}"][k[before]]).max() < 1e-9, name


# Every perturbation at once (masses, lengths, payload, encoder noise, initial offset, delay, encoder offsets), the
# controller calibrated first from its own excitation run (fivebar campaign --calibrate): the target is
# >= 99.5 % of 200 runs (the slow test); the default run draws a few of the same kind.
SMALL = 3


def _calibrated_campaign(n: int, seed: int):
    from fivebar.ssp import campaign
    specs = campaign.make_specs(n, seed, ["lqr"], ["ekf"], campaign.PERTURBATIONS, str(Scenario().trajectory),
                                calibrated=True)
    rows, wall = campaign.run_campaign(specs, serial=True)
    s = campaign.summarize(rows)[0]
    print(campaign.format_summary([s], wall, n))
    return rows, s


def test_a_small_calibrated_campaign_with_every_perturbation_crosses_with_the_lqr(fmu_build):
    rows, s = _calibrated_campaign(SMALL, 2404)
    assert s["errors"] == 0 and s["judged"] == SMALL
    assert s["crossed"] == SMALL, [r["reason"] for r in rows if not r["crossed"]]


@pytest.mark.slow
def test_two_hundred_calibrated_runs_with_every_perturbation_cross_with_the_lqr_at_least_995_per_mille(fmu_build):
    """`fivebar campaign --runs 200 --seed 7 --laws lqr --estimators ekf --perturb all --calibrate`."""
    rows, s = _calibrated_campaign(200, 7)
    assert s["errors"] == 0 and s["judged"] == 200
    assert s["rate"] >= 0.995, [r["reason"] for r in rows if not r["crossed"]]


@pytest.mark.parametrize("set_name", list(SETS))
def test_the_dgm_cannot_carry_the_lqr_and_it_fails_far_from_the_locus(fmu_build, set_name):
    """What docs/lqr_through_type2.md says of the DGM: the nominal run with the paper's DGM stays at the torque limit
    (the paper's law crosses it: tests/test_dgm_crossing.py), and it first reaches the limit before the first
    crossing, far from the locus (|kappa| > 0.5): the fast LQR loop with the DGM's lagging velocity, not the
    singularity."""
    sc = Scenario(trajectory=SETS[set_name], law="lqr", estimator="dgm", counts_per_rev=2 ** 17)
    res, m = _run(sc, "c")
    assert not m.crossed and m.longest_saturation > metrics.SATURATION_WINDOW, (m.reason, m.longest_saturation)
    tau = np.maximum(np.abs(res["controller.tau1"]), np.abs(res["controller.tau2"]))
    k = int(np.argmax(tau >= sc.tau_max * (1 - 1e-9)))
    assert res.time[k] < sc.plan.crossing_times[0] and abs(res["plant.kappa"][k]) > 0.5, (res.time[k],
                                                                                         res["plant.kappa"][k])
    # by then the DGM's velocity is off by more than 20 times the EKF's (measured 36 against 0.33 mm/s)
    ekf, _ = _run(sc.with_(estimator="ekf"), "c")
    win = (res.time > 0.2) & (res.time < res.time[k])
    dv = {n: np.hypot(r["controller.vx_est"] - r["plant.vx"], r["controller.vy_est"] - r["plant.vy"])[win].max()
          for n, r in (("dgm", res), ("ekf", ekf))}
    assert dv["dgm"] > 20 * dv["ekf"], dv


def test_the_gateway_crosses_with_the_lqr_through_simulated_cia402_drives(fmu_build):
    """ctrl.law = 4 by number in the gateway's [controller.params] (lock-step, the virtual bus, the controller FMU):
    crossed as planned, no fault, and its peak torque is the LQR's of the C engine on the same scenario (within the
    CAN payload's and the drives' differences, 10 %), not the paper law's (the LQR's is 40 % higher here)."""
    from fivebar.controller.gateway import config, loop
    base = config.load("cia402_sim")
    ctrl = {**base.controller, "backend": "fmu", "params": {**base.controller.get("params", {}), "ctrl.law": LAW_LQR}}
    cfg = base.with_(controller=ctrl, plant={**base.plant, "backend": "python"}, channel="lqr-gateway")
    summary, _ = loop.run(cfg, sim=True)
    assert summary.faults == [] and summary.crossed, summary.to_dict()
    assert summary.modes == summary.planned_modes == [1, -1, 1]
    peak = {law: _run(Scenario(law=law, estimator="ekf"), "c")[1].peak_tau for law in ("lqr", "paper")}
    assert abs(summary.metrics["peak_tau"] - peak["lqr"]) < 0.1 * peak["lqr"], (summary.metrics["peak_tau"], peak)
    assert peak["lqr"] > 1.2 * peak["paper"], peak
