"""controller.python_controller: the FMU interface, initialization, faults, the reference player."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar.controller import laws
from fivebar.controller import python_controller as pc
from fivebar.controller.reference_player import ReferencePlayer, TrajectoryFileError
from fivebar.plant import kinematics as kin
from fivebar.plant.params import dextar_like

P = dextar_like()
WM = (-1, 1)


def _start_inputs(c: pc.PythonController, x=None) -> dict:
    """Encoder readings (2^17 counts) of the reference's first pose, at rest."""
    if x is None:
        x = c.player.first()[0] if c.player is not None else np.array([0.03, 0.125])
    D = 2 * math.pi / 2 ** 17
    qa = kin.igm(P, x, WM)
    q = D * np.round(qa / D)
    return dict(q11_meas=q[0], q21_meas=q[1], dq11_meas=0.0, dq21_meas=0.0, x_meas=x[0], y_meas=x[1])


def _controller(**params) -> pc.PythonController:
    c = pc.PythonController(params)
    c.initialize()
    return c


def test_interface_names_are_the_design_contract():
    assert pc.INPUTS == ("q11_meas", "q21_meas", "dq11_meas", "dq21_meas", "x_meas", "y_meas", "x_ref", "y_ref",
                         "vx_ref", "vy_ref", "ax_ref", "ay_ref",
                         "x_cam", "y_cam", "cam_valid", "cam_age",  # issue 14: the fused pose source's sensor
                         "q11_meas_age", "q21_meas_age")  # issue 23: each joint reading at its own time
    assert pc.OUTPUTS == ("tau1", "tau2", "x_est", "y_est", "vx_est", "vy_est", "x_des", "y_des", "err",
                          "kappa_est", "assembly_mode_est", "criterion", "projecting", "saturated", "status",
                          "cam_used", "cam_rejected", "cam_dropped", "cam_std_est")  # issue 23: the camera as it is
    c = pc.PythonController()
    for name in ("leg1.lp", "base.d", "ee.m", "ctrl.law", "ctrl.Kp", "ctrl.Kd", "ctrl.Ki", "ctrl.tau_max",
                 "ctrl.eps_sing", "est.method", "est.pose_source", "ref.source", "ref.file",
                 "init.working_mode1", "init.working_mode2", "init.assembly_mode", "encoder.counts_per_rev",
                 "est.cam_offset_x", "est.cam_offset_y", "est.cam_rotation", "est.cam_max_age", "est.cam_adapt"):
        c.get(name)
    with pytest.raises(pc.ControllerError, match="unknown variable ctrl.kp"):
        c.set("ctrl.kp", 1.0)


def test_first_step_picks_the_modes_nearest_the_first_reference_pose():
    c = _controller()
    c.set_inputs(**_start_inputs(c))
    assert c.do_step(0.0, 1e-3) == 0
    o = c.outputs()
    x0 = c.player.first()[0]
    assert math.hypot(o["x_est"] - x0[0], o["y_est"] - x0[1]) < 1e-5
    assert o["assembly_mode_est"] == c.player.meta["initial_assembly_mode"]
    assert o["status"] == 0 and abs(o["tau1"]) < 0.1
    assert any("working modes (-1, 1)" in m for m in c.log_messages)
    assert tuple(c.player.meta["working_modes"]) == (-1, 1) and not any("warning" in m for m in c.log_messages)
    assert any("initial assembly mode +1" in m for m in c.log_messages)


def test_explicit_initial_modes_override_the_automatic_choice():
    c = _controller(**{"init.assembly_mode": -1, "init.working_mode1": -1, "init.working_mode2": 1})
    c.set_inputs(**_start_inputs(c))
    c.do_step(0.0, 1e-3)
    assert c.outputs()["assembly_mode_est"] == -1  # the mirror DGM branch, as told
    assert any("from init.assembly_mode" in m for m in c.log_messages)


def test_nan_measurement_gives_zero_torque_and_a_latched_status():
    c = _controller()
    inp = _start_inputs(c)
    c.set_inputs(**inp)
    c.do_step(0.0, 1e-3)
    c.set_inputs(q21_meas=float("nan"))
    assert c.do_step(1e-3, 1e-3) == pc.STATUS_NONFINITE
    o = c.outputs()
    assert o["tau1"] == 0.0 and o["tau2"] == 0.0 and o["status"] == 1
    assert any("q21_meas = nan" in m for m in c.log_messages)
    c.set_inputs(**inp)  # a good sample again: the fault stays latched until reset
    assert c.do_step(2e-3, 1e-3) == pc.STATUS_NONFINITE and c.outputs()["tau1"] == 0.0
    c.reset()
    c.set_inputs(**inp)
    assert c.do_step(0.0, 1e-3) == 0


def test_out_of_range_and_inconsistent_measurements_are_faults_with_zero_torque():
    c = _controller()
    c.set_inputs(**{**_start_inputs(c), "q11_meas": 50.0})
    assert c.do_step(0.0, 1e-3) == pc.STATUS_OUT_OF_RANGE and c.outputs()["tau1"] == 0.0
    c = _controller()
    c.set_inputs(**{**_start_inputs(c), "q11_meas": math.pi, "q21_meas": 0.0})  # circles miss
    assert c.do_step(0.0, 1e-3) == pc.STATUS_NO_ASSEMBLY and c.outputs()["tau2"] == 0.0
    c = _controller(**{"est.pose_source": 1})
    c.set_inputs(**{**_start_inputs(c), "x_meas": 1.0})  # a tracker reading out of reach
    assert c.do_step(0.0, 1e-3) == pc.STATUS_OUT_OF_RANGE


@pytest.mark.parametrize("gain", ["ctrl.Kp", "ctrl.Kd", "ctrl.Ki"])
def test_negative_gain_is_an_error_naming_the_gain(gain):
    c = pc.PythonController({gain: -1.0})
    with pytest.raises(pc.ControllerError, match=rf"{gain} = -1 must be >= 0"):
        c.initialize()


def test_bad_law_and_bad_model_parameter_are_errors_naming_them():
    bad = max(laws.LAW_NAMES) + 1  # one past the last law of the one table
    with pytest.raises(pc.ControllerError, match=rf"ctrl.law = {bad} must be one of 0 \(paper\)"):
        pc.PythonController({"ctrl.law": bad}).initialize()
    with pytest.raises(pc.ControllerError, match="ctrl.joint_model = 2"):
        pc.PythonController({"ctrl.joint_model": 2}).initialize()
    with pytest.raises(pc.ControllerError, match="leg1.lp"):
        pc.PythonController({"leg1.lp": -0.09}).initialize()
    with pytest.raises(pc.ControllerError, match="ctrl.tau_max = 0"):
        pc.PythonController({"ctrl.tau_max": 0.0}).initialize()


def test_malformed_trajectory_file_is_an_error_naming_file_and_line(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("t,x,y,vx,vy,ax,ay\n0,0,0.1,0,0,0,0\n0.001,0,0.1,0,0,0,0\n0.002,0,zero,0,0,0,0\n")
    with pytest.raises(TrajectoryFileError, match=r"bad\.csv:4: not a number"):
        pc.PythonController({"ref.file": str(f)}).initialize()
    with pytest.raises(TrajectoryFileError, match=r"missing\.csv: no such file"):
        ReferencePlayer(tmp_path / "missing.csv")


def test_reference_player_interpolates_linearly_and_holds_the_last_row(tmp_path):
    f = tmp_path / "r.csv"
    f.write_text("t,x,y,vx,vy,ax,ay\n0,0,0.1,1,0,0,0\n0.001,0.001,0.1,1,0,0,0\n0.002,0.002,0.1,0,0,0,0\n")
    pl = ReferencePlayer(f)
    x, v, _ = pl.sample(0.0015)
    assert np.allclose(x, [0.0015, 0.1]) and np.allclose(v, [0.5, 0.0])
    x, v, _ = pl.sample(5.0)
    assert np.allclose(x, [0.002, 0.1]) and np.allclose(v, [0.0, 0.0])
    assert np.allclose(pl.sample(-1.0)[0], [0.0, 0.1])


def test_reference_inputs_are_used_when_ref_source_is_one():
    c = _controller(**{"ref.source": 1})
    x = np.array([0.0, 0.11])
    c.set_inputs(**_start_inputs(c, x), x_ref=0.0, y_ref=0.1102, vx_ref=0.0, vy_ref=0.0, ax_ref=0.0, ay_ref=0.0)
    c.do_step(0.0, 1e-3)
    o = c.outputs()
    assert o["x_des"] == 0.0 and o["y_des"] == 0.1102 and o["err"] > 1e-4


def test_same_inputs_give_bitwise_identical_outputs():
    outs = []
    for _ in range(2):
        c = _controller()
        inp = _start_inputs(c)
        seq = []
        for k in range(50):
            c.set_inputs(**{**inp, "q11_meas": inp["q11_meas"] + 1e-5 * k})
            c.do_step(k * 1e-3, 1e-3)
            seq.append(c.outputs())
        outs.append(seq)
    assert outs[0] == outs[1]


def test_replay_of_a_logged_closed_loop_reproduces_its_torques_exactly():
    from fivebar.controller import closed_loop as cl
    r = cl.run(cl.Scenario(t_end=0.3, h_max=5e-4))
    S = r.series
    inp = {"q11_meas": S["q11_meas"], "q21_meas": S["q21_meas"], "x_meas": S["x"], "y_meas": S["y"]}
    out = pc.replay({"ctrl.law": 0, "est.method": 1}, S["t"], inp, 1e-3)
    assert np.array_equal(out["tau1"], S["tau1"]) and np.array_equal(out["tau2"], S["tau2"])
    assert np.array_equal(out["x_est"], S["x_est"])


def test_a_first_sample_far_from_the_reference_start_waits_without_latching():
    c = _controller()
    good = _start_inputs(c)
    c.set_inputs(**{**good, "q11_meas": 0.0, "q21_meas": 0.0})  # a master that exchanged nothing yet
    assert c.do_step(0.0, 1e-3) == pc.STATUS_WAITING
    assert c.outputs()["tau1"] == 0.0 and c.outputs()["tau2"] == 0.0
    c.set_inputs(**good)
    assert c.do_step(1e-3, 1e-3) == pc.STATUS_OK
    assert c.outputs()["assembly_mode_est"] == 1
