"""The C controller FMU is the Python reference controller: the same logged inputs give the same outputs.

A Python closed loop (controller.closed_loop, plant.simulation at h_max = 0.5 ms, 2^17 encoders) is run once per
law x estimator; the controller's inputs at every step are logged; the same inputs are fed to
controller.python_controller.replay and to the FMU (FMI 2 and 3), and every output must agree within 1e-9
(absolute; Booleans and Integers exactly). Windows: the start (initialization decisions) through the first
crossing (t* = 0.90 s) for every combination; the whole default trajectory (4.3 s + 0.3 s at rest) for the paper law + our EKF."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller import closed_loop as cl
from fivebar.controller import laws
from fivebar.controller import trajectory as trj
from fivebar.ssp.study import LOOP_ESTIMATORS as ESTIMATORS  # the pose sources the Python loop runs (fused, which
# needs the plant's external sensor, is replayed from a co-simulation: tests/test_fused_estimator.py)
from fivebar.controller.python_controller import INPUTS, OUTPUTS, PythonController, replay
from fivebar.controller.reference_player import ReferencePlayer
from fivebar.plant.params import load

TOL = 1e-9
LAWS = {name: code for code, name in laws.LAW_NAMES.items()}  # every law of the one table


class _Recorder(PythonController):
    """The Python controller of the closed loop, logging its inputs at every do_step."""

    log_rows: list

    def do_step(self, t: float, H: float) -> int:
        self.log_rows.append((t, dict(self.inputs)))
        return super().do_step(t, H)


def _logged_run(law: int, method: int, source: int, t_end: float | None, ref_file: str | None = None,
                extra: dict | None = None, parameter_set: str = "dextar_like"):
    rows: list = []

    def factory(params, log=None):
        c = _Recorder(params, log=log)
        c.log_rows = rows
        c.initialize()
        return c

    sc = cl.Scenario(law=law, method=method, pose_source=source, h_max=5e-4, t_end=t_end, settle_time=0.3,
                     controller_params=dict(extra or {}), parameter_set=parameter_set,
                     **({"ref_file": ref_file} if ref_file else {}))
    res = cl.run(sc, controller_factory=factory)
    t = np.array([r[0] for r in rows])
    inputs = {k: np.array([r[1][k] for r in rows]) for k in INPUTS}
    params = {"ctrl.law": law, "est.method": method, "est.pose_source": source, "ref.file": str(sc.ref_file),
              "encoder.counts_per_rev": int(sc.counts_per_rev), **dict(extra or {})}
    if parameter_set != "dextar_like":
        params = {**load(parameter_set).model.to_dict(), **params}
    return t, inputs, params, sc.H, res


def _compare(a: dict, b: dict) -> dict[str, float]:
    return {k: float(np.max(np.abs(np.asarray(a[k]) - np.asarray(b[k])))) for k in OUTPUTS}


_CASES = [(lname, ename) for lname in LAWS for ename in ESTIMATORS]


@pytest.mark.parametrize("lname,ename", _CASES)
def test_fmu_outputs_equal_the_python_reference_from_the_start_through_the_first_crossing(
        controller_fmu, replay_fmu_fn, lname, ename):
    m, ps = ESTIMATORS[ename]
    t, inputs, params, H, run = _logged_run(LAWS[lname], m, ps, t_end=1.0)
    py = replay(params, t, inputs, H)
    for version in (2, 3):
        c = replay_fmu_fn(controller_fmu(version), params, t, inputs, H)
        diff = _compare(py, c)
        assert max(diff.values()) <= TOL, (version, {k: v for k, v in diff.items() if v > TOL})
    # the window is not trivial: the controller ran (ok or a fault, identically) and the robot got to t*
    assert np.abs(py["tau1"]).max() > 0 or py["status"].max() > 0
    if lname in ("paper", "joint") and ename != "dgm":
        assert py["status"].max() == 0 and py["projecting"].max() == 1.0  # it went through the singular band
        assert run.metrics["actual_modes"][:2] == [1, -1]


def test_fmu_equals_the_python_reference_over_the_whole_default_trajectory_paper_law_ekf(controller_fmu,
                                                                                         replay_fmu_fn):
    t, inputs, params, H, run = _logged_run(0, 1, 0, t_end=None)
    assert run.metrics["crossed"]
    py = replay(params, t, inputs, H)
    for version in (2, 3):
        diff = _compare(py, replay_fmu_fn(controller_fmu(version), params, t, inputs, H))
        assert max(diff.values()) <= TOL, (version, diff)
    assert np.unique(py["assembly_mode_est"]).tolist() == [-1.0, 1.0]
    assert len(t) > 4500


@pytest.mark.parametrize("set_name,joint_model,t_end", [("dextar_like", laws.JOINT_MODEL_REFERENCE, 1.0),
                                                        ("dextar_like", laws.JOINT_MODEL_ESTIMATE, None),
                                                        ("vertical_like", laws.JOINT_MODEL_ESTIMATE, None)])
def test_fmu_equals_the_python_reference_joint_law_ekf_with_either_model_state(controller_fmu, replay_fmu_fn,
                                                                                set_name, joint_model, t_end):
    """Law 3 with its model along the reference (through the first crossing) and at the estimate (the default:
    start to rest on both robots): the joint errors, the filtered pseudo-inverse's band and the crossings alike
    in both layers."""
    ref = trj.default_path("ts", set_name)
    t, inputs, params, H, run = _logged_run(laws.LAW_JOINT, 1, 0, t_end=t_end, ref_file=str(ref),
                                            extra={"ctrl.joint_model": joint_model}, parameter_set=set_name)
    if t_end is None:
        assert run.metrics["crossed"], run.metrics["reason"]
    py = replay(params, t, inputs, H)
    for version in (2, 3):
        diff = _compare(py, replay_fmu_fn(controller_fmu(version), params, t, inputs, H))
        assert max(diff.values()) <= TOL, (version, {k: v for k, v in diff.items() if v > TOL})
    assert py["projecting"].max() == 1.0 and np.unique(py["assembly_mode_est"]).tolist() == [-1.0, 1.0]



@pytest.mark.parametrize("lname", ["joint", "paper"])
def test_law_3s_own_singular_band_moves_law_3_only_alike_in_both_layers(controller_fmu, replay_fmu_fn, lname):
    """ctrl.joint_eps_sing (laws.singular_band, ctrl_singular_band): the same logged inputs through the first
    crossing replayed with law 3's band at 0.05 (ctrl.eps_sing's) instead of its default 0.02: law 3's torque
    changes in the band, the paper law's not by a bit; either way the FMU equals the Python reference."""
    t, inputs, params, H, _ = _logged_run(LAWS[lname], 1, 0, t_end=1.0)
    wide = {**params, "ctrl.joint_eps_sing": 0.05}
    py, py_wide = replay(params, t, inputs, H), replay(wide, t, inputs, H)
    for version in (2, 3):
        diff = _compare(py_wide, replay_fmu_fn(controller_fmu(version), wide, t, inputs, H))
        assert max(diff.values()) <= TOL, (version, {k: v for k, v in diff.items() if v > TOL})
    moved = float(np.abs(py_wide["tau1"] - py["tau1"]).max())
    if lname == "joint":
        assert moved > 1e-6 and py["projecting"].max() == 1.0  # far above the 1e-9 replay round-off
    else:
        assert moved == 0.0

def test_reference_inputs_mode_equals_the_python_reference(controller_fmu, replay_fmu_fn):
    """ref.source = 1: the reference comes through x_ref ... ay_ref (here: the table, sampled by the player)."""
    t, inputs, params, H, _ = _logged_run(0, 1, 0, t_end=1.0)
    player = ReferencePlayer(trj.default_path("ts"))
    for k, tk in enumerate(t):
        x, v, a = player.sample(float(tk))
        for name, val in zip(("x_ref", "y_ref", "vx_ref", "vy_ref", "ax_ref", "ay_ref"), (*x, *v, *a)):
            inputs[name][k] = val
    params = {**params, "ref.source": 1}
    py = replay(params, t, inputs, H)
    table = replay(params | {"ref.source": 0}, t, inputs, H)
    assert max(_compare(py, table).values()) < 1e-12  # same reference, same result
    diff = _compare(py, replay_fmu_fn(controller_fmu(2), params, t, inputs, H))
    assert max(diff.values()) <= TOL, diff


def test_the_wd_trajectory_shipped_in_resources_is_found_by_name(controller_fmu, replay_fmu_fn):
    """ref.file = a bare file name plays the copy in the FMU's resources/ (same result as the repository's)."""
    wd = str(trj.default_path("wd"))
    t, inputs, params, H, _ = _logged_run(2, 1, 0, t_end=0.3, ref_file=wd)
    py = replay(params, t, inputs, H)
    c = replay_fmu_fn(controller_fmu(2), params | {"ref.file": "default_crossing_wd.csv"}, t, inputs, H)
    assert max(_compare(py, c).values()) <= TOL


@pytest.mark.parametrize("version", [2, 3])
def test_outputs_after_do_step_t_are_those_of_time_t(controller_fmu, version):
    """Design section 7: doStep(t, H) samples the inputs set before it; x_des after it is x_d(t), not x_d(t + H);
    a step size that does not divide the table's grid changes nothing (interpolation at t)."""
    player = ReferencePlayer(trj.default_path("ts"))
    inst = controller_fmu(version)
    inst.initialize({"est.pose_source": 1})
    t = 0.0
    for k, H in enumerate([1e-3] * 400 + [7.3e-4] * 50):
        x, _, _ = player.sample(t)
        inst.set_values({"x_meas": x[0], "y_meas": x[1]})
        inst.fmu.doStep(t, H)
        xd, yd, st = inst.get(["x_des", "y_des", "status"])
        assert (xd, yd) == (x[0], x[1]) and st == 0, k
        t += H


@pytest.mark.parametrize("set_name", ["dextar_like", "vertical_like"])
def test_fmu_equals_the_python_reference_over_the_whole_trajectory_paper_law_dgm(controller_fmu, replay_fmu_fn,
                                                                                 set_name):
    """The DGM estimate (issue 22: the branch nearest the reference pose in the band, the 10-pose parabola
    velocity) on each shipped t_s trajectory, start to rest: both DGM branch changes happen in both layers alike."""
    rows: list = []
    got: dict = {}

    def factory(params, log=None):
        got.update(params)
        c = _Recorder(params, log=log)
        c.log_rows = rows
        c.initialize()
        return c

    ref = trj.default_path("ts") if set_name == "dextar_like" else trj.default_path("ts").with_name(
        "vertical_like_crossing.csv")
    sc = cl.Scenario(law=0, method=0, pose_source=0, h_max=5e-4, settle_time=0.3, ref_file=str(ref),
                     parameter_set=set_name)
    run = cl.run(sc, controller_factory=factory)
    assert run.metrics["crossed"], run.metrics["reason"]
    t = np.array([r[0] for r in rows])
    inputs = {k: np.array([r[1][k] for r in rows]) for k in INPUTS}
    py = replay(got, t, inputs, H=sc.H)
    for version in (2, 3):
        diff = _compare(py, replay_fmu_fn(controller_fmu(version), got, t, inputs, sc.H))
        assert max(diff.values()) <= TOL, (version, {k: v for k, v in diff.items() if v > TOL})
    flips = np.flatnonzero(np.diff(py["assembly_mode_est"]))
    assert len(flips) == 2, t[flips + 1]  # the two planned crossings, A -> B -> A
