"""The fused pose source (est.method = 1, est.pose_source = 2, controller.estimators.FusedEstimator): the encoder
EKF that also takes the plant's delayed, low-rate external sensor (x_cam, y_cam, cam_valid, cam_age).

The logged run: the default crossing through the C engine with the fused pose source, the controller's lengths
0.1 mm off as a campaign draws them (run 1 of seed 7, with est.model_std) and 2^17 encoders with noise; the
camera at its defaults (200 Hz, 5 ms latency, 0.02 mm). The controller's inputs of every step are the plant's
outputs of that row (Gauss-Seidel), so the run's log replays into the Python reference and the FMU."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller import metrics
from fivebar.controller.python_controller import ControllerError, PythonController, replay
from fivebar.ssp import campaign, system
from fivebar.ssp.cengine import CEngine
from fivebar.ssp.master import CoSimulation, CoSimulationError
from fivebar.ssp.run import judge, run_scenario
from fivebar.ssp.scenario import Scenario

N_REPLAY = 1300  # steps replayed: the start through the first crossing (t* = 0.90 s) and 0.4 s after
PLANT_OF_INPUT = {"q11_meas": "q11", "q21_meas": "q21", "dq11_meas": "dq11", "dq21_meas": "dq21", "x_meas": "x",
                  "y_meas": "y", "x_cam": "x_cam", "y_cam": "y_cam", "cam_valid": "cam_valid", "cam_age": "cam_age"}


def _perturbed(estimator: str = "fused", **plant) -> Scenario:
    base = Scenario(estimator=estimator)
    _, p, c, _ = campaign.draw(7, 1, ("lengths", "encoder"), base)
    return base.with_(plant_overrides={**p, **plant}, controller_overrides=c)


@pytest.fixture(scope="module")
def logged(fmu_build):
    sc = _perturbed()
    with CEngine(parameters=sc.parameters()) as eng:
        run = run_scenario(sc, eng)
    s = run.result.signals
    inputs = {k: s[f"plant.{v}"][:N_REPLAY].copy() for k, v in PLANT_OF_INPUT.items()}
    return sc, run, run.result.time[:N_REPLAY], inputs


def _est_error(out: dict, run) -> np.ndarray:
    s = run.result.signals
    n = len(out["x_est"])
    return np.hypot(out["x_est"] - s["plant.x"][:n], out["y_est"] - s["plant.y"][:n])


def test_fused_crosses_and_removes_the_calibration_bias_the_encoder_ekf_keeps(logged, fmu_build):
    sc, run, _, _ = logged
    assert run.metrics.crossed, run.metrics.reason
    with CEngine(parameters=_perturbed("ekf").parameters()) as eng:
        ekf = run_scenario(_perturbed("ekf"), eng).metrics
    # the same robot and model errors: the encoder EKF ends biased (the paper's section 4.2), fused does not
    assert ekf.final_error > 0.1e-3 and not ekf.crossed
    assert run.metrics.final_error < 0.05e-3 < ekf.final_error / 2
    s = run.result.signals
    assert s["controller.cam_used"][-1] > 0.9 * 200 * run.result.time[-1]  # ~every sample of 200 Hz used
    assert s["controller.cam_rejected"][-1] == 0


@pytest.mark.parametrize("version", [2, 3])
def test_the_fmu_equals_the_python_reference_on_the_replayed_fused_run(logged, controller_fmu, replay_fmu_fn, version):
    sc, run, t, inputs = logged
    params = sc.parameters()[system.CONTROLLER]
    py = replay(params, t, inputs, sc.step)
    c = replay_fmu_fn(controller_fmu(version), params, t, inputs, sc.step)
    diff = {k: float(np.max(np.abs(py[k] - c[k]))) for k in py}
    assert max(diff.values()) <= 1e-9, {k: v for k, v in diff.items() if v > 1e-9}
    # and both are what the controller did in the loop
    s = run.result.signals
    assert max(float(np.max(np.abs(py[k] - s[f"controller.{k}"][:N_REPLAY]))) for k in ("x_est", "tau1", "cam_used")) \
        <= 1e-9
    assert py["cam_used"][-1] > 200 and py["projecting"].max() == 1.0  # samples used, through the singular band


def test_the_fmu_equals_the_python_reference_over_the_whole_fused_run(fmu_build, controller_fmu, replay_fmu_fn):
    """The whole run (4.8 s, both crossings, the rests at B and at A), with the model's Coulomb friction on and
    off: 1e-9 everywhere. At rest the friction fc tanh(qa' / 0.01 rad/s) is stiff (H times its rate ~ -2 to -3
    in x-space at H = 1 ms): an explicit prediction step amplified each step's last-bit differences of the two
    languages (measured 4.5e-7 N m in tau at B, with the fused filter's former re-propagation after every sample); the
    prediction takes that term linearly implicit (EKFEstimator._propagate), so they decay (measured 6e-15)."""
    sc = _perturbed()
    with CEngine(parameters=sc.parameters()) as eng:
        run = run_scenario(sc, eng)
    s = run.result.signals
    inputs = {k: s[f"plant.{v}"] for k, v in PLANT_OF_INPUT.items()}
    t = run.result.time
    params = sc.parameters()[system.CONTROLLER]
    assert params.get("leg1.fc", 0.0) > 0.0 and t[-1] > 4.5  # the friction on, the whole run
    for extra in ({}, {"leg1.fc": 0.0, "leg2.fc": 0.0}):
        pp = {**params, **extra}
        py = replay(pp, t, inputs, sc.step)
        c = replay_fmu_fn(controller_fmu(2), pp, t, inputs, sc.step)
        diff = {k: float(np.max(np.abs(py[k] - c[k]))) for k in py}
        assert max(diff.values()) <= 1e-9, {k: v for k, v in diff.items() if v > 1e-9}
        assert diff["cam_used"] == diff["cam_rejected"] == diff["assembly_mode_est"] == diff["status"] == 0.0
        assert py["cam_used"][-1] > 500


def test_a_late_sample_is_carried_through_the_stored_transitions_the_model_runs_once_per_step(
        fmu_build, controller_fmu, replay_fmu_fn):
    """A 120 ms camera (each sample 120 history entries behind now): its correction reaches now through the
    stored transitions (FusedEstimator, the linearised filter's delayed-measurement update), so the model's
    prediction runs once per step whatever the latency (it ran once per step and entry of the latency window
    before: 0.9 ms CPU per run per ms of latency); the FMU equals the Python reference within 1e-9 over that long
    window too. Measured: RMS estimate error 47 um, 486 um with the latency ignored (cam_age = 0)."""
    from fivebar.controller.estimator_fused import FusedEstimator
    sc = _perturbed(**{"cam.latency": 0.12})
    with CEngine(parameters=sc.parameters()) as eng:
        run = run_scenario(sc, eng)
    s = run.result.signals
    inputs = {k: s[f"plant.{v}"][:N_REPLAY].copy() for k, v in PLANT_OF_INPUT.items()}
    t = run.result.time[:N_REPLAY]
    params = sc.parameters()[system.CONTROLLER]
    calls = []
    real = FusedEstimator.transition
    FusedEstimator.transition = lambda self, *a: calls.append(1) or real(self, *a)
    try:
        py = replay(params, t, inputs, sc.step)
    finally:
        FusedEstimator.transition = real
    assert len(calls) <= len(t)  # one prediction per step, none per history entry
    assert py["cam_used"][-1] > 0.9 * 200 * (t[-1] - 0.12) and py["cam_dropped"][-1] == 0
    c = replay_fmu_fn(controller_fmu(2), params, t, inputs, sc.step)
    diff = {k: float(np.max(np.abs(py[k] - c[k]))) for k in py}
    assert max(diff.values()) <= 1e-9, {k: v for k, v in diff.items() if v > 1e-9}
    assert run.metrics.crossed, run.metrics.reason
    rms = lambda e: float(np.sqrt(np.mean(e[100:] ** 2)))  # noqa: E731
    ignored = rms(_est_error(replay(params, t, {**inputs, "cam_age": np.zeros(len(t))}, sc.step), run))
    handled = rms(_est_error(py, run))
    assert handled < 100e-6 and handled < ignored / 5, (handled, ignored)


def test_the_prediction_is_stable_in_the_stiff_friction_at_rest_and_f_is_its_jacobian():
    """EKFEstimator.transition at rest at B (tau = 0): the friction's rate A_f = d x''/d x' = G D J_inv makes one
    explicit step's factor on a velocity error, 1 + H eig(A_f), beyond -1 at H = 1 ms (a velocity error flips
    sign and grows each step); the sub-stepped prediction lets it decay without a flip, and its F is the
    derivative of its own mean (central differences in x')."""
    from fivebar.plant import dynamics as dyn
    from fivebar.controller.estimators import EKFEstimator, accel_and_torque_gain
    sc = _perturbed("ekf")
    c = PythonController(sc.parameters()[system.CONTROLLER])
    c.initialize(0.0)
    p, wm, H = c.model, (-1, 1), 1e-3  # the default trajectory's working modes
    x = np.array([-0.01, 0.035])  # B
    _, G, Ji = accel_and_torque_gain(p, x, np.zeros(2), np.zeros(2), wm)
    D = np.diag([-(leg.fv + leg.fc / dyn.FRICTION_V_EPS) for leg in p.legs])
    lam = np.linalg.eigvals(H * G @ D @ Ji).real
    assert np.all(1.0 + lam < -1.0)  # one explicit step: unstable here
    e = EKFEstimator(p, wm)
    X = np.array([x[0], x[1], 1e-4, -1e-4])
    v = [X[2:4]]
    for _ in range(3):  # down to 1e-9 of it (below, gravity's and rounding's own part of x'' shows)
        X, _ = e.transition(X, np.zeros(2), H)
        v.append(X[2:4])
    v = np.array(v)
    assert np.all(np.sign(v[1:]) == np.sign(v[:-1]))  # measured: a factor ~1/50 per step
    assert np.all(np.linalg.norm(v[1:], axis=1) < 0.1 * np.linalg.norm(v[:-1], axis=1))
    # F = dX+/dX in the velocity columns, where the friction acts (at rest and at 2.5 V of joint speed)
    for v0 in (np.zeros(2), np.array([0.003, 0.002])):
        X0 = np.array([x[0], x[1], *v0])
        _, F = e.transition(X0, np.zeros(2), H)
        for k in (2, 3):
            dX = np.zeros(4)
            dX[k] = 1e-7
            num = (e.transition(X0 + dX, np.zeros(2), H)[0] - e.transition(X0 - dX, np.zeros(2), H)[0]) / 2e-7
            assert np.allclose(F[:, k], num, rtol=0, atol=2e-3 * np.abs(F[2:, k]).max()), (v0, k, F[:, k], num)
        assert abs(F[2, 2] - 1.0) > 0.3  # the friction is in F (the explicit step's F had 1 here)


def test_the_delay_is_handled_a_latency_ignored_gives_a_much_worse_estimate(logged):
    """The same samples, once at their time t - cam_age (the history), once as if taken now
    (cam_age = 0: what a filter without the history does). Measured: RMS estimate error 15 um against 406 um
    (the pose moves ~0.5 mm in 5 ms at the crossing speed); the encoder-only EKF: 213 um."""
    sc, run, t, inputs = logged
    params = sc.parameters()[system.CONTROLLER]
    handled = _est_error(replay(params, t, inputs, sc.step), run)[100:]
    ignored = _est_error(replay(params, t, {**inputs, "cam_age": np.zeros(len(t))}, sc.step), run)[100:]
    ekf = _est_error(replay({**params, "est.pose_source": 0}, t, inputs, sc.step), run)[100:]
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
    assert rms(handled) < 30e-6
    assert rms(ignored) > 10 * rms(handled)
    assert rms(ekf) > 5 * rms(handled)


def test_a_sample_older_than_est_cam_max_age_or_out_of_order_is_dropped_and_counted(logged, controller_fmu,
                                                                                    replay_fmu_fn):
    sc, run, t, inputs = logged
    params = {**sc.parameters()[system.CONTROLLER], "est.cam_max_age": 0.05}
    late = {k: v.copy() for k, v in inputs.items()}
    late["cam_valid"][400:520] = 0  # no sample for 120 ms, then one 70 ms old: newer than the last used,
    late["cam_age"][520] = 0.07  # older than est.cam_max_age
    late["cam_age"][700] = 0.2  # older than the last sample used: out of order
    c = PythonController(params)
    c.initialize(float(t[0]))
    for k in range(len(t)):
        c.set_inputs(**{n: float(late[n][k]) for n in late})
        c.do_step(float(t[k]), sc.step)
    assert c.get("cam_dropped") == 2 and c.estimator.cam_rejected == 0 and c.get("status") == 0
    assert any("older than est.cam_max_age" in m for m in c.log_messages)
    assert any("out of order" in m for m in c.log_messages)
    inst = controller_fmu(2, logging_on=True)
    py, fmu = replay(params, t, late, sc.step), replay_fmu_fn(inst, params, t, late, sc.step)
    assert max(float(np.max(np.abs(py[k] - fmu[k]))) for k in py) <= 1e-9
    assert fmu["cam_dropped"][-1] == 2
    log = " ".join(m[2] for m in inst.messages)
    assert "older than est.cam_max_age" in log and "out of order" in log
    # at the default est.cam_max_age (0.25 s) the 70 ms old sample reaches the gate (the history reaches back that
    # far); its value is that of a newer sample, so the gate rejects it
    dflt = replay(sc.parameters()[system.CONTROLLER], t, {**late, "cam_age": np.where(np.arange(len(t)) == 700,
                                                                                        inputs["cam_age"], late["cam_age"])},
                  sc.step)
    assert dflt["cam_dropped"][-1] == 0
    assert dflt["cam_used"][-1] + dflt["cam_rejected"][-1] == py["cam_used"][-1] + py["cam_rejected"][-1] + 1


def test_an_injected_jump_is_rejected_counted_and_logged_and_changes_nothing(logged, controller_fmu, replay_fmu_fn):
    sc, run, t, inputs = logged
    # without the noise estimate (est.cam_adapt = 0): with it a rejected sample still feeds that estimate, clipped
    params = {**sc.parameters()[system.CONTROLLER], "est.cam_adapt": 0.0}
    base = replay(params, t, inputs, sc.step)
    ts = t - inputs["cam_age"]
    held = (inputs["cam_valid"] == 1) & (np.abs(ts - ts[700]) < 1e-9)  # every row holding the sample of row 700
    assert 4 <= held.sum() <= 6
    jump = {**inputs, "x_cam": inputs["x_cam"] + np.where(held, 3e-3, 0.0)}  # a 3 mm reflection
    # and a NaN (malformed) in a row that holds a sample already used
    k_nan = next(k for k in range(900, len(t)) if inputs["cam_valid"][k] == 1 and abs(ts[k] - ts[k - 1]) < 1e-9)
    bad = jump | {"y_cam": np.where(np.arange(len(t)) == k_nan, np.nan, inputs["y_cam"])}
    out = replay(params, t, bad, sc.step)
    assert out["cam_rejected"][-1] == 2 and base["cam_rejected"][-1] == 0
    assert out["cam_used"][-1] == base["cam_used"][-1] - 1  # the jump; the NaN row held an already used sample
    assert out["status"].max() == 0  # not a fault: the encoders carry on
    # rejected, the jump is as if the sample had been lost; the NaN row changes nothing at all
    lost = replay(params, t, {**inputs, "cam_valid": np.where(held, 0, inputs["cam_valid"])}, sc.step)
    only_jump = replay(params, t, jump, sc.step)
    for k in ("x_est", "y_est", "tau1", "tau2"):
        assert np.array_equal(only_jump[k], lost[k]) and np.array_equal(out[k], only_jump[k]), k
    # accepted, the jump would have pulled the estimate (a gate as wide as the jump)
    wide = replay({**params, "est.cam_gate": 1e9}, t, jump, sc.step)
    assert float(np.max(np.abs(wide["x_est"] - base["x_est"]))) > 0.2e-3
    # the FMU rejects the same samples (counts and outputs equal) and logs them
    inst = controller_fmu(2, logging_on=True)
    fmu = replay_fmu_fn(inst, params, t, bad, sc.step)
    assert max(float(np.max(np.abs(out[k] - fmu[k]))) for k in out) <= 1e-9
    log = " ".join(m[2] for m in inst.messages)
    assert "rejected: r^T S^-1 r" in log and "rejected: malformed" in log


def test_through_a_lost_sensor_the_encoders_carry_the_pose_through_the_crossing(logged):
    """The sensor stops delivering at 0.6 s (the sample is held and ages, as in a dropout): no sample is used
    after it, the estimate stays within the encoder EKF's accuracy through the crossing (t* = 0.90 s)."""
    sc, run, t, inputs = logged
    params = sc.parameters()[system.CONTROLLER]
    lost = {k: v.copy() for k, v in inputs.items()}
    k0 = int(round(0.6 / sc.step))
    for name in ("x_cam", "y_cam", "cam_valid"):
        lost[name][k0:] = inputs[name][k0]
    lost["cam_age"][k0:] = inputs["cam_age"][k0] + (t[k0:] - t[k0])
    out = replay(params, t, lost, sc.step)
    assert out["cam_used"][-1] == out["cam_used"][k0] and out["status"].max() == 0
    ekf = replay({**params, "est.pose_source": 0}, t, inputs, sc.step)
    e, e_ekf = _est_error(out, run), _est_error(ekf, run)
    assert e[k0:].max() < e_ekf[k0:].max()  # the bias learnt before the loss still helps
    assert np.unique(out["assembly_mode_est"][k0:]).tolist() == [-1.0, 1.0]  # crossed in the estimate


def _closed_loop_losing_the_sensor(sc: Scenario, t_lost: float):
    """Plant and controller FMUs stepped here (Gauss-Seidel, as the master), the controller's sensor inputs
    frozen from t_lost on as a total dropout leaves them (the sample held, its age growing)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from fivebar.controller import tempdirs
    par = sc.parameters()
    comps = {}
    for name in (system.PLANT, system.CONTROLLER):
        path = str(system.fmu_path(name))
        md = read_model_description(path)
        unzip = extract(path, str(tempdirs.new_dir("test")))
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=name)
        tempdirs.own(fmu, unzip)  # the folder goes with the instance
        fmu.instantiate()
        vr = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
        fmu.setupExperiment(startTime=0.0)
        for k, v in par[name].items():
            r, ty = vr[k]
            {"Real": lambda: fmu.setReal([r], [float(v)]), "Integer": lambda: fmu.setInteger([r], [int(v)]),
             "Boolean": lambda: fmu.setBoolean([r], [bool(v)]), "String": lambda: fmu.setString([r], [str(v)])}[ty]()
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        comps[name] = (fmu, vr)
    (P, pv), (C, cv) = comps[system.PLANT], comps[system.CONTROLLER]
    reals = [(a, b) for s, a, d, b in system.CONNECTIONS if s == system.PLANT and b != "cam_valid"]
    seen = ("x", "y", "kappa")
    n = int(round(sc.t_end / sc.step))
    rec = {k: np.zeros(n) for k in ("x", "y", "kappa", "x_des", "y_des", "tau1", "tau2", "status", "x_est", "y_est",
                                    "cam_used")}
    held = None
    for k in range(n):
        t = k * sc.step
        vals = dict(zip([a for a, _ in reals], P.getReal([pv[a][0] for a, _ in reals])))
        true = dict(zip(seen, P.getReal([pv[a][0] for a in seen])))
        valid = P.getInteger([pv["cam_valid"][0]])[0]
        if t >= t_lost:
            if held is None:
                held = (vals["x_cam"], vals["y_cam"], valid, vals["cam_age"] - t)
            vals["x_cam"], vals["y_cam"], valid, vals["cam_age"] = held[0], held[1], held[2], held[3] + t
        C.setReal([cv[b][0] for _, b in reals], [vals[a] for a, _ in reals])
        C.setInteger([cv["cam_valid"][0]], [valid])
        C.doStep(t, sc.step)
        tau = C.getReal([cv["tau1"][0], cv["tau2"][0]])
        P.setReal([pv["tau1"][0], pv["tau2"][0]], tau)
        for name in seen:
            rec[name][k] = true[name]
        for name in ("x_des", "y_des", "x_est", "y_est"):
            rec[name][k] = C.getReal([cv[name][0]])[0]
        rec["tau1"][k], rec["tau2"][k] = tau
        rec["status"][k] = C.getInteger([cv["status"][0]])[0]
        rec["cam_used"][k] = C.getInteger([cv["cam_used"][0]])[0]
        P.doStep(t, sc.step)
    for fmu, _ in comps.values():
        fmu.terminate()
        fmu.freeInstance()
    time = sc.step * np.arange(n)
    m = metrics.evaluate(time, np.column_stack((rec["x"], rec["y"])), np.column_stack((rec["x_des"], rec["y_des"])),
                         np.column_stack((rec["tau1"], rec["tau2"])), rec["kappa"], sc.plan, sc.tau_max,
                         rec["status"], np.column_stack((rec["x_est"], rec["y_est"])))
    return m, rec, time


def test_losing_the_sensor_before_the_crossing_still_crosses_on_the_encoders(fmu_build):
    sc = Scenario(estimator="fused")
    m, rec, time = _closed_loop_losing_the_sensor(sc, t_lost=0.5)
    assert m.crossed, m.reason
    used_then = rec["cam_used"][time <= 0.5].max()  # the sample held from 0.5 s is used once, at 0.5 s
    assert used_then > 90 and rec["cam_used"].max() == used_then  # nothing used after the loss


def test_a_total_dropout_from_the_start_crosses_on_the_encoders(fmu_build):
    sc = Scenario(estimator="fused", plant_overrides={"cam.dropout": 1.0})
    with CEngine(parameters=sc.parameters()) as eng:
        run = run_scenario(sc, eng)
    assert run.metrics.crossed, run.metrics.reason
    assert run.result["plant.cam_valid"].max() == 0 and run.result["controller.cam_used"].max() == 0


def test_fused_crosses_through_both_engines_with_the_same_numbers(fmu_build):
    sc = Scenario(estimator="fused")
    with CEngine(parameters=sc.parameters()) as eng:
        c = run_scenario(sc, eng)
    f = run_scenario(sc)  # the FMPy master
    assert c.metrics.crossed and f.metrics.crossed, (c.metrics.reason, f.metrics.reason)
    for k in ("controller.x_est", "controller.tau1", "controller.cam_used", "plant.x", "plant.cam_valid"):
        assert np.array_equal(c.result[k], f.result[k]), k
    assert c.result["controller.cam_used"][-1] > 900  # the Integer cam_valid reached the controller


@pytest.mark.parametrize("engine", ["c", "fmpy"])
def test_fused_crosses_from_the_ssp(fmu_build, engine):
    from fivebar.ssp.ssp_builder import read_ssp
    import zipfile
    ssd = zipfile.ZipFile(system.SSP_PATH).read("SystemStructure.ssd").decode()
    assert '<ssd:Connector name="cam_valid" kind="output"><ssc:Integer/>' in ssd
    assert '<ssd:Connector name="cam_valid" kind="input"><ssc:Integer/>' in ssd
    assert ("plant", "cam_valid", "controller", "cam_valid") in read_ssp(system.SSP_PATH).connections
    sc = Scenario(estimator="fused")
    cls = CEngine if engine == "c" else CoSimulation
    sim = cls.from_ssp(system.SSP_PATH, overrides={"controller.est.pose_source": 2, "plant.cam.enabled": 1})
    try:
        res = sim.run(sc.t_end, sc.step)
    finally:
        sim.close()
    m = judge(res, sc)
    assert m.crossed, m.reason
    assert res["controller.cam_used"][-1] > 900


def test_only_fused_switches_the_plant_sensor_on():
    from fivebar.controller import pose_sources
    for name in pose_sources.NAMES:
        plant = Scenario(estimator=name).parameters()[system.PLANT]
        assert plant.get("cam.enabled", 0) == (1 if name == "fused" else 0), name


def test_fused_needs_the_ekf_a_clear_error_in_python_and_in_the_fmu(fmu_build):
    c = PythonController({"est.method": 0, "est.pose_source": 2})
    with pytest.raises(ControllerError, match="est.pose_source = 2 .fused. needs est.method = 1"):
        c.initialize()
    sc = Scenario(estimator="fused", controller_overrides={"est.method": 0})
    with CEngine(parameters=sc.parameters()) as eng:
        with pytest.raises(CoSimulationError, match=r"est.pose_source = 2 \(fused\) needs est.method = 1"):
            eng.run(0.01, 1e-3)


def test_a_small_fused_campaign_with_every_perturbation_but_the_camera_crosses():
    """Campaign (b) at small size (the 200 runs: tests/test_campaign_study.py, slow): the camera ideal."""
    ideal = tuple(k for k in campaign.PERTURBATIONS if k != "camera")
    specs = campaign.make_specs(6, 7, ["paper"], ["fused"], ideal, Scenario().trajectory)
    rows, _ = campaign.run_campaign(specs, serial=True)
    summary = campaign.summarize(rows)[0]
    assert summary["errors"] == 0 and summary["crossed"] == 6, [r["reason"] for r in rows]
    assert max(r["final_error_mm"] for r in rows) < 0.05


def test_a_small_calibrated_fused_campaign_with_the_camera_as_mounted_crosses():
    """The slow study of issue 23 (tests/test_campaign_study.py) at small size: every perturbation including
    the camera's, the controller calibrated first (lengths, encoder offsets, the camera's registration)."""
    specs = campaign.make_specs(3, 7, ["paper"], ["fused"], campaign.PERTURBATIONS, Scenario().trajectory,
                                calibrated=True)
    rows, _ = campaign.run_campaign(specs, serial=True)
    assert [r["error"] for r in rows] == [""] * 3
    assert all(r["crossed"] for r in rows), [(r["run"], r["reason"]) for r in rows if not r["crossed"]]
    # the camera was off the base frame (0.28-0.79 mm, 1.3-4.6 mrad on these draws) and the calibration found
    # where: each run's registration error under a quarter of its misregistration
    for r in rows:
        assert r["registration_error_um"] < 0.25e6 * max(abs(r["cam.offset_x"]), abs(r["cam.offset_y"])), r
        assert r["rotation_error_urad"] < 0.25e6 * abs(r["cam.rotation"]), r
