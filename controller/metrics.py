"""What "crossed" means (design section 11), defined once for every runner: the FMPy master, the Python
closed loop, campaigns, the HIL gateway and the benchmark.

A run crosses when the plant's true assembly mode changes exactly as planned, the commanded torque is not at
or beyond ``tau_max`` for more than 5 ms in a row, and the end effector settles within 0.1 mm of the goal.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

SATURATION_WINDOW = 5e-3  # s: longest tolerated run at the torque limit
SETTLE_TOL = 1e-4  # m
SETTLE_WINDOW = 0.1  # s: the error must stay below SETTLE_TOL over the last SETTLE_WINDOW of the run
MODE_DEADBAND = 1e-3  # |kappa| below which a sample does not count in the assembly-mode sequence


@dataclass(frozen=True)
class Metrics:
    crossed: bool
    modes_ok: bool
    torque_ok: bool
    settled: bool
    mode_sequence: tuple[int, ...]  # the plant's assembly modes in the order visited
    flip_times: tuple[float, ...]  # s
    peak_error: float  # m, |x - x_des| over the run
    rms_error: float  # m
    final_error: float  # m, |x - goal| at the end
    peak_tau: float  # N m, max |tau_i|
    longest_saturation: float  # s
    estimate_peak_error: float  # m, |x_est - x| (nan when the run has no estimate)
    reason: str  # empty when crossed, else the first failed condition in words

    def as_dict(self) -> dict:
        return asdict(self)


def mode_sequence(kappa: np.ndarray, time: np.ndarray | None = None, deadband: float = MODE_DEADBAND
                  ) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """The assembly modes sign(kappa) visited, in order, and the times the mode changed; samples with
    |kappa| < deadband (the singularity itself, where noise flips the sign) do not count."""
    kappa = np.asarray(kappa, dtype=float)
    time = np.arange(len(kappa), dtype=float) if time is None else np.asarray(time, dtype=float)
    seq: list[int] = []
    flips: list[float] = []
    for t, k in zip(time, kappa):
        if not abs(k) >= deadband:
            continue
        m = 1 if k > 0 else -1
        if not seq:
            seq.append(int(m))
        elif m != seq[-1]:
            seq.append(int(m))
            flips.append(float(t))
    return tuple(seq), tuple(flips)


def longest_run(mask: np.ndarray, dt: float) -> float:
    """Duration of the longest run of True samples."""
    best = cur = 0
    for v in mask:
        cur = cur + 1 if v else 0
        best = max(best, cur)
    return best * dt


def settled(time: np.ndarray, x: np.ndarray, goal: np.ndarray) -> bool:
    """Within SETTLE_TOL of the goal over the last SETTLE_WINDOW of the run."""
    time = np.asarray(time, dtype=float)
    goal_err = np.hypot(*(np.asarray(x, dtype=float) - np.asarray(goal, dtype=float)).T)
    return bool(np.all(goal_err[time >= time[-1] - SETTLE_WINDOW] < SETTLE_TOL))


def evaluate(time: np.ndarray, x: np.ndarray, x_des: np.ndarray, tau: np.ndarray, kappa: np.ndarray,
             planned_modes: Sequence[int], goal: np.ndarray, tau_max: float,
             x_est: np.ndarray | None = None) -> Metrics:
    """Metrics of one run. x, x_des, x_est: (N, 2) [m]; tau: (N, 2) [N m]; kappa: the plant's true kappa;
    planned_modes e.g. (+1, -1, +1)."""
    time = np.asarray(time, dtype=float)
    x, x_des, tau = (np.asarray(a, dtype=float) for a in (x, x_des, tau))
    dt = float(np.median(np.diff(time))) if len(time) > 1 else 0.0
    err = np.hypot(*(x - x_des).T)
    seq, flips = mode_sequence(kappa, time)
    modes_ok = seq == tuple(int(m) for m in planned_modes)
    at_limit = np.abs(tau).max(axis=1) >= tau_max * (1.0 - 1e-9)
    sat = longest_run(at_limit, dt)
    torque_ok = sat <= SATURATION_WINDOW + 1e-12
    goal_err = np.hypot(*(x - np.asarray(goal, dtype=float)).T)
    is_settled = settled(time, x, goal)
    est = float("nan")
    if x_est is not None:
        est = float(np.hypot(*(np.asarray(x_est, dtype=float) - x).T).max())
    ok = modes_ok and torque_ok and is_settled and bool(np.all(np.isfinite(x)))
    reason = ""
    if not modes_ok:
        reason = f"assembly modes {list(seq)} instead of the planned {list(planned_modes)}"
    elif not torque_ok:
        reason = f"torque at the limit for {sat * 1e3:.1f} ms in a row (> {SATURATION_WINDOW * 1e3:.0f} ms)"
    elif not is_settled:
        reason = f"ends {goal_err[-1] * 1e3:.3f} mm from the goal (> {SETTLE_TOL * 1e3:.1f} mm)"
    return Metrics(ok, modes_ok, torque_ok, is_settled, seq, flips, float(err.max()), float(np.sqrt(np.mean(err ** 2))),
                   float(goal_err[-1]), float(np.abs(tau).max()), sat, est, reason)
