"""controller.metrics: the section 11 verdict on synthetic runs whose answer is known."""

import numpy as np

from controller import metrics

T = np.arange(0.0, 2.0 + 1e-9, 1e-3)
GOAL = np.array([0.01, 0.1])


def _run(modes, tau_peak=0.5, sat_ms=0, end_err=0.0):
    x = np.tile(GOAL, (len(T), 1)) + np.array([end_err, 0.0])
    x_des = x.copy()
    x_des[: len(T) // 2, 0] += 2e-4  # 0.2 mm tracking error in the first half
    tau = np.zeros((len(T), 2))
    tau[100, 0] = tau_peak
    if sat_ms:
        tau[500:500 + sat_ms, 1] = 4.0
    mode = np.ones(len(T))
    for i, m in enumerate(modes):
        mode[i * len(T) // len(modes):] = m
    return metrics.evaluate(T, x, x_des, tau, mode, (1, -1, 1), GOAL, 4.0, x_est=x + 1e-5)


def test_planned_double_crossing_that_settles_is_crossed():
    m = _run((1, -1, 1))
    assert m.crossed and m.reason == ""
    assert m.mode_sequence == (1, -1, 1) and len(m.flip_times) == 2
    assert abs(m.peak_error - 2e-4) < 1e-12
    assert abs(m.rms_error - 2e-4 / np.sqrt(2)) < 2e-6
    assert m.peak_tau == 0.5
    assert abs(m.estimate_peak_error - np.sqrt(2) * 1e-5) < 1e-12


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
