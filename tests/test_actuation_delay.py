"""The master's timing told to the controller (ctrl.actuation_delay, issue 24): a Jacobi master applies the torque
of doStep(t) from t + H on (design section 7), so a controller told delay = H computes that torque for t + H
(reference, gains, the estimate brought forward by its model, each reading H older) and keeps its outputs of t.

Measured on vertical_like (the C engine, EKF, 2^17 counts/rev), peak error Gauss-Seidel / Jacobi not told / Jacobi
told: paper 0.78 / 3.29 / 0.72 mm, classic 0.37 / not crossed (2.4 mm, at the torque limit) / 0.44, multimodel
1.37 / 3.69 / 1.33, joint 0.37 / 0.86 / 0.43, lqr 0.17 / 0.25 / 0.21. The Python reference and the FMU take the
delay alike (replayed logs, 1e-9)."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller.python_controller import OUTPUTS, replay
from fivebar.controller.reference_player import ReferencePlayer
from fivebar.controller import laws
from fivebar.ssp import system
from fivebar.ssp.cengine import CEngine
from fivebar.ssp.run import judge
from fivebar.ssp.scenario import VERTICAL_TRAJECTORY, Scenario

TOL = 1e-9  # the replay tests' tolerance (round-off of two implementations of one algorithm)


def _jacobi_log(sc: Scenario, delay: float, t_end: float = 1.2):
    """The plant's outputs of a Jacobi run told the delay, as the controller's inputs (consistent with what the
    replayed controller computes), with their times."""
    pr = sc.parameters()
    pr[system.CONTROLLER]["ctrl.actuation_delay"] = delay
    with CEngine(parameters=pr, master="jacobi") as c:
        r = c.run(t_end, sc.step)
    inputs = {k: r[f"plant.{v}"].copy() for k, v in system.PLANT_TO_CONTROLLER.items()}
    return r.time, inputs, pr[system.CONTROLLER]


def _run(sc: Scenario, delay: float):
    pr = sc.parameters()
    pr[system.CONTROLLER]["ctrl.actuation_delay"] = delay
    with CEngine(parameters=pr, master=sc.master) as c:
        r = c.run(sc.t_end, sc.step)
    return r, judge(r, sc)


@pytest.mark.parametrize("law", list(laws.LAW_NAMES.values()))
def test_a_jacobi_master_told_its_step_tracks_as_gauss_seidel_does(fmu_build, law):
    """Every law on vertical_like: told the one step, the Jacobi run crosses and its plant path stays nearer the
    Gauss-Seidel run's than the untold Jacobi run's: by 3x at least for the computed-torque laws (measured 6-38x),
    nearer for the LQR (its feedback is the least delay-sensitive: 0.13 -> 0.09 mm); its x_des is the reference of
    t."""
    gs = Scenario(law=law, trajectory=VERTICAL_TRAJECTORY, params="vertical_like")
    jc = gs.with_(master="jacobi")
    r_gs, m_gs = _run(gs, 0.0)
    r_blind, m_blind = _run(jc, 0.0)
    r_told, m_told = _run(jc, jc.step)

    def apart(r):
        return float(np.max(np.hypot(r["plant.x"] - r_gs["plant.x"], r["plant.y"] - r_gs["plant.y"])))

    print(f"{law}: peak GS {m_gs.peak_error * 1e3:.3f} mm, Jacobi {m_blind.peak_error * 1e3:.3f} mm "
          f"({'crossed' if m_blind.crossed else 'not crossed'}), told {m_told.peak_error * 1e3:.3f} mm; "
          f"path from GS's: not told {apart(r_blind) * 1e3:.3f} mm, told {apart(r_told) * 1e3:.3f} mm")
    assert m_gs.crossed and m_told.crossed, m_told.reason
    if law == "classic":  # the README's "the classic law crosses only told": untold, it ends at the torque limit
        assert not m_blind.crossed
    assert apart(r_told) < (1.0 if law == "lqr" else 1 / 3) * apart(r_blind)
    assert np.array_equal(r_told["controller.x_des"], r_gs["controller.x_des"])


def test_law_3_told_the_jacobi_step_meets_the_peak_target_where_it_did_not(fmu_build):
    """Issue 24's 0.5 mm for law 3 on vertical_like in a Jacobi master: 0.86 mm not told, 0.43 mm told."""
    sc = Scenario(law="joint", trajectory=VERTICAL_TRAJECTORY, params="vertical_like", master="jacobi")
    _, blind = _run(sc, 0.0)
    _, told = _run(sc, sc.step)
    assert blind.peak_error > 5e-4 and told.peak_error <= 5e-4 and told.final_error <= 1e-4


@pytest.mark.parametrize("law,estimator", [("paper", "ekf"), ("joint", "fused"), ("lqr", "dgm"), ("joint", "dgm")])
def test_the_fmu_takes_the_delay_as_the_python_reference(fmu_build, controller_fmu, replay_fmu_fn, law, estimator):
    """A Jacobi run's logged plant outputs (the camera's samples included) replayed into both with
    ctrl.actuation_delay = 1 ms: every output equal within 1e-9, and the delay is not a no-op."""
    sc = Scenario(law=law, estimator=estimator)
    t, inputs, params = _jacobi_log(sc, 1e-3)
    py = replay(params, t, inputs, sc.step)
    c = replay_fmu_fn(controller_fmu(2), params, t, inputs, sc.step)
    diff = {k: float(np.max(np.abs(py[k] - c[k]))) for k in OUTPUTS}
    assert max(diff.values()) <= TOL, {k: v for k, v in diff.items() if v > TOL}
    assert py["status"].max() == 0 and (estimator != "fused" or py["cam_used"][-1] > 200)
    assert np.max(np.abs(replay({**params, "ctrl.actuation_delay": 0.0}, t, inputs, sc.step)["tau1"] - py["tau1"])) > 0


def test_reference_inputs_are_brought_forward_by_the_delay(fmu_build, controller_fmu, replay_fmu_fn):
    """ref.source = 1: the reference inputs are of t; told the delay, the controller takes x + d v + d^2/2 a,
    v + d a (to second order; the acceleration is held: there is no jerk input), the FMU as the Python reference,
    and outputs x_des of t (the inputs); its torque is near the one from the table at t + d."""
    sc = Scenario()
    t, inputs, params = _jacobi_log(sc, 1e-3)
    ref = ReferencePlayer(str(params["ref.file"]))
    xs = np.array([np.concatenate(ref.sample(float(tk))) for tk in t])
    inputs.update({k: xs[:, j] for j, k in enumerate(("x_ref", "y_ref", "vx_ref", "vy_ref", "ax_ref", "ay_ref"))})
    table = replay(params, t, inputs, sc.step)
    params = {**params, "ref.source": 1}
    py = replay(params, t, inputs, sc.step)
    c = replay_fmu_fn(controller_fmu(2), params, t, inputs, sc.step)
    diff = {k: float(np.max(np.abs(py[k] - c[k]))) for k in OUTPUTS}
    assert max(diff.values()) <= TOL, {k: v for k, v in diff.items() if v > TOL}
    assert np.array_equal(py["x_des"], inputs["x_ref"]) and py["status"].max() == 0
    # brought forward, the inputs give nearly the table's torque of t + d; held, they would give that of t
    held = replay({**params, "ctrl.actuation_delay": 0.0}, t, inputs, sc.step)
    off, unshifted = (float(np.max(np.abs(o["tau1"] - table["tau1"]))) for o in (py, held))
    print(f"torque from the inputs vs from the table: {off:.2e} N m brought forward, {unshifted:.2e} N m held")
    assert off < 0.2 * unshifted


@pytest.mark.parametrize("master,delay", [("jacobi", 1e-3), ("gauss-seidel", 0.0)])
def test_fivebar_ssp_for_a_jacobi_master_tells_the_controller_its_step(fmu_build, tmp_path, master, delay):
    """`fivebar ssp --master jacobi` writes ctrl.actuation_delay = the step into the controller's set (the plant's
    has no such parameter); the default, this project's Gauss-Seidel timing, 0."""
    from test_your_robot import run_cli
    from fivebar.ssp.ssp_builder import read_ssp
    import shutil
    out = tmp_path / "r.ssp"
    args = ["ssp", "--out", out] + (["--master", master] if master == "jacobi" else [])
    rc, so, se = run_cli(*args)
    assert rc == 0, se
    assert f"for a {master} master (ctrl.actuation_delay = {delay:g} s)" in so
    spec = read_ssp(out)
    try:
        assert float(spec.parameters["controller"]["ctrl.actuation_delay"]) == delay
        assert "ctrl.actuation_delay" not in spec.parameters["plant"]
    finally:
        shutil.rmtree(spec.tmpdir, ignore_errors=True)
