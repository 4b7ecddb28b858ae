"""Closed loop with both FMUs through the project's FMPy master (ssp.master.CoSimulation, ssp.scenario.Scenario,
ssp.run.run_scenario/judge = design section 11): plant dextar_like, 2^17 encoders, 1 kHz, the default
A -> B -> A crossing trajectory (t* = 0.90 s and 3.02 s).

The claims below are measured on the optimiser's shipped trajectory (issue 11); the numbers are in each test.
The previous planner's trajectory gave: classic law 15x the paper law's torque near t*, multimodel +0.004 mm
peak error."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.controller import closed_loop as cl
from fivebar.ssp.run import run_scenario
from fivebar.ssp.scenario import WD_TRAJECTORY, Scenario

TAU_MAX = 4.0


@pytest.fixture(scope="module")
def runs(fmu_build):
    cases = {"paper/ekf": Scenario(), "paper/external": Scenario(estimator="external"),
             "classic/ekf": Scenario(law="classic"), "multimodel/ekf": Scenario(law="multimodel"),
             "multimodel/ekf/wd": Scenario(law="multimodel", trajectory=WD_TRAJECTORY),
             "paper/dgm": Scenario(estimator="dgm"), "paper/ekf/jacobi": Scenario(master="jacobi")}
    return {k: run_scenario(sc) for k, sc in cases.items()}


def _peak_tau_near_crossings(run, window=0.05) -> float:
    s, t = run.result.signals, run.result.time
    near = np.zeros_like(t, dtype=bool)
    for c in run.scenario.meta["crossings"]:
        near |= np.abs(t - c["t"]) < window
    return float(np.max(np.maximum(np.abs(s["controller.tau1"]), np.abs(s["controller.tau2"]))[near]))


def test_paper_law_with_our_estimator_crosses_twice_within_1mm_and_settles(runs):
    m = runs["paper/ekf"].metrics
    assert m.crossed, m.reason
    assert m.mode_sequence == (1, -1, 1) and len(m.flip_times) == 2
    assert m.peak_error <= 1e-3 and m.settled and m.final_error < 1e-4
    assert m.peak_tau < TAU_MAX and m.torque_ok
    # the flips happen at the planned times
    planned = [c["t"] for c in runs["paper/ekf"].scenario.meta["crossings"]]
    assert np.allclose(m.flip_times, planned, atol=0.02)


def test_one_step_of_delay_jacobi_master_still_crosses(runs):
    m = runs["paper/ekf/jacobi"].metrics
    assert m.crossed, m.reason
    assert m.peak_error <= 1e-3


def test_paper_law_with_the_exact_pose_crosses(runs):
    m = runs["paper/external"].metrics
    assert m.crossed, m.reason
    assert m.estimate_peak_error < 1e-6


def test_classic_law_needs_at_least_five_times_the_paper_torque_near_the_crossings(runs):
    """It crosses (the planned trajectory satisfies the criterion, so eq. 4 stays bounded), but the torque near
    t* is the price: which of the two outcomes of the brief happens is asserted here."""
    m = runs["classic/ekf"].metrics
    paper = _peak_tau_near_crossings(runs["paper/ekf"])
    classic = _peak_tau_near_crossings(runs["classic/ekf"])
    assert m.crossed, m.reason
    # measured 6.3x on the optimiser's trajectory (jerk continuous through t*); 15x on the previous planner's
    assert classic >= 5 * paper, (classic, paper)


def test_multimodel_tracking_penalty_on_the_ts_trajectory_and_crossing_on_the_wd_one(runs):
    ts, wd, paper = runs["multimodel/ekf"].metrics, runs["multimodel/ekf/wd"].metrics, runs["paper/ekf"].metrics
    penalty = ts.rms_error - paper.rms_error
    print(f"multimodel on the t_s trajectory: RMS error {ts.rms_error * 1e3:.4f} mm vs the paper law's "
          f"{paper.rms_error * 1e3:.4f} mm (penalty {penalty * 1e3:+.4f} mm); crossed={ts.crossed}")
    # imposing w_d = 0 where the plan only zeroed t_s^T w_d costs tracking: measured on the optimiser's t_s
    # trajectory in RMS (0.0036 vs 0.0034 mm); its peak error is not larger there
    assert penalty >= 0.03 * paper.rms_error
    assert wd.crossed, wd.reason
    assert wd.mode_sequence == (1, -1, 1)


def test_papers_dgm_estimator_at_2e17_gives_the_python_loops_verdict(runs):
    """Report what happens, and that the FMUs and the pure-Python loop agree on it."""
    m = runs["paper/dgm"].metrics
    py = cl.run(cl.Scenario(law=0, method=0, pose_source=0, h_max=1e-4)).metrics
    print(f"paper's DGM at 2^17: crossed={m.crossed} modes={m.mode_sequence} peak {m.peak_error * 1e3:.3f} mm, "
          f"estimate {m.estimate_peak_error * 1e3:.3f} mm; Python loop: crossed={py['crossed']} "
          f"peak {py['peak_error_mm']:.3f} mm")
    assert m.crossed == py["crossed"]
    assert tuple(py["actual_modes"]) == m.mode_sequence
    assert m.estimate_peak_error > 5 * runs["paper/ekf"].metrics.estimate_peak_error  # the DGM is the noisy one
    assert abs(m.peak_error * 1e3 - py["peak_error_mm"]) < 0.05
