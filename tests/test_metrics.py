"""controller.metrics: the section 11 verdict on synthetic runs whose answer is known."""

import numpy as np
import pytest

from fivebar.controller import metrics

T = np.arange(0.0, 2.0 + 1e-9, 1e-3)
GOAL = np.array([0.01, 0.1])
PLAN = metrics.Plan((1, -1, 1), (0.67, 1.33), tuple(GOAL))


def _run(modes, tau_peak=0.5, sat_ms=0, end_err=0.0, status_at=None, status=4, cross_err=0.0, plan=PLAN):
    x = np.tile(GOAL, (len(T), 1)) + np.array([end_err, 0.0])
    x_des = x.copy()
    x_des[: len(T) // 2, 0] += 2e-4  # 0.2 mm tracking error in the first half
    x_des[1330, 1] += cross_err  # one sample, at the second planned crossing
    tau = np.zeros((len(T), 2))
    tau[100, 0] = tau_peak
    if sat_ms:
        tau[500:500 + sat_ms, 1] = 4.0
    mode = np.ones(len(T))
    for i, m in enumerate(modes):
        mode[i * len(T) // len(modes):] = m
    st = np.zeros(len(T))
    st[:50] = 6  # waiting for a consistent start: not a fault
    if status_at is not None:
        st[status_at:] = status
    return metrics.evaluate(T, x, x_des, tau, mode, plan, 4.0, st, x_est=x + 1e-5)


def test_planned_double_crossing_that_settles_is_crossed():
    m = _run((1, -1, 1))
    assert m.crossed and m.reason == ""
    assert m.mode_sequence == (1, -1, 1) and len(m.flip_times) == 2
    assert abs(m.peak_error - 2e-4) < 1e-12
    assert abs(m.rms_error - 2e-4 / np.sqrt(2)) < 2e-6
    assert abs(m.crossing_error - 2e-4) < 1e-12  # the window of the first crossing is in the 0.2 mm half
    assert m.peak_tau == 0.5
    assert abs(m.estimate_peak_error - np.sqrt(2) * 1e-5) < 1e-12
    assert m.first_fault == 0 and np.isnan(m.first_fault_time)


def test_wrong_assembly_mode_sequence_is_not_crossed():
    m = _run((1, -1))
    assert not m.crossed and not m.modes_ok and "assembly modes" in m.reason


def test_torque_at_the_limit_longer_than_5ms_is_not_crossed():
    assert _run((1, -1, 1), sat_ms=5).crossed
    m = _run((1, -1, 1), sat_ms=7)
    assert not m.crossed and not m.torque_ok and abs(m.longest_saturation - 7e-3) < 1e-12


def test_ending_off_goal_by_more_than_a_tenth_of_a_mm_is_not_crossed():
    assert _run((1, -1, 1), end_err=0.09e-3).crossed
    m = _run((1, -1, 1), end_err=0.11e-3)
    assert not m.crossed and not m.settled and "from the goal" in m.reason


@pytest.mark.parametrize("status", [1, 2, 3, 4, 5])
def test_a_controller_fault_at_any_time_is_not_crossed_even_when_the_robot_ends_well(status):
    m = _run((1, -1, 1), status_at=1990, status=status)  # 10 ms before the end: the pose is still fine
    assert not m.crossed and not m.controller_ok and m.modes_ok and m.settled
    assert m.first_fault == status and abs(m.first_fault_time - 1.99) < 1e-9
    assert f"status {status}" in m.reason


def test_the_waiting_status_is_not_a_fault():
    assert _run((1, -1, 1), status_at=0, status=6).crossed


def test_tracking_error_beyond_the_bound_near_a_crossing_is_not_crossed():
    assert _run((1, -1, 1), cross_err=0.9 * metrics.CROSSING_ERROR_MAX).crossed
    m = _run((1, -1, 1), cross_err=1.5 * metrics.CROSSING_ERROR_MAX)
    assert not m.crossed and not m.crossing_ok and "of a crossing" in m.reason
    assert abs(m.crossing_error - 1.5 * metrics.CROSSING_ERROR_MAX) < 1e-12


def test_the_same_error_away_from_the_crossings_does_not_fail_the_crossing_rule():
    far = metrics.Plan((1, -1, 1), (0.2, 0.4), tuple(GOAL))  # sample 1330 is 0.93 s from both
    m = _run((1, -1, 1), cross_err=5 * metrics.CROSSING_ERROR_MAX, plan=far)
    assert m.crossed and m.crossing_ok and m.peak_error > 4.9 * metrics.CROSSING_ERROR_MAX


def test_the_plan_comes_from_the_trajectory_sidecar():
    from fivebar.ssp.scenario import DEFAULT_TRAJECTORY
    p = metrics.Plan.from_trajectory(DEFAULT_TRAJECTORY)
    assert p.modes == (1, -1, 1) and len(p.crossing_times) == 2 and 0 < p.crossing_times[0] < p.crossing_times[1]
    assert p.goal == (0.05, 0.125)  # a return trip ends at its start
    with pytest.raises(FileNotFoundError, match="sidecar"):
        metrics.Plan.from_trajectory("/nonexistent/traj.csv")


def test_series_of_different_lengths_are_an_error_not_a_verdict():
    with pytest.raises(ValueError, match="one length"):
        metrics.evaluate(T, np.zeros((len(T), 2)), np.zeros((len(T), 2)), np.zeros((len(T), 2)), np.ones(len(T)),
                         PLAN, 4.0, np.zeros(len(T) - 1))
