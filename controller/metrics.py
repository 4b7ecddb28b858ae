"""What "crossed" means (design section 11), defined once for every runner: the FMPy master (ssp.run), the
Python closed loop (controller.closed_loop), the HIL gateway (controller.gateway.loop), campaigns
(ssp.campaign) and the benchmark. A runner records its series and calls ``evaluate``; it never judges itself.

A run crosses when, all at once:

1. the plant's true assembly mode changes exactly as planned (``Plan.modes``);
2. the controller never faults: its status is never 1-5 (6, "waiting for a consistent start", is not a fault);
3. the commanded torque is not at or beyond ``tau_max`` for more than SATURATION_WINDOW (5 ms) in a row;
4. the Cartesian tracking error |x - x_d| stays below CROSSING_ERROR_MAX (5 mm) within CROSSING_WINDOW
   (50 ms) of every planned crossing time. The bound is the path the planned crossing covers in the window
   (0.1 m/s x 50 ms): an error below it means the robot crosses the locus where and when planned, within the
   window; beyond it the crossing is no longer the planned one. What the campaigns measure against it is in
   the README's campaign section (`fivebar campaign` prints it per run: crossing_error_mm);
5. the end effector settles within SETTLE_TOL (0.1 mm) of the goal over the last SETTLE_WINDOW of the run.

A run that raises (an FMU error, a crashed worker) is not judged: it is an error, counted apart by the
campaign, never a failed crossing.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

SATURATION_WINDOW = 5e-3  # s: longest tolerated run at the torque limit
SETTLE_TOL = 1e-4  # m
SETTLE_WINDOW = 0.1  # s: the error must stay below SETTLE_TOL over the last SETTLE_WINDOW of the run
MODE_DEADBAND = 1e-3  # |kappa| below which a sample does not count in the assembly-mode sequence
CROSSING_WINDOW = 0.05  # s either side of a planned crossing time
CROSSING_ERROR_MAX = 5e-3  # m: bound on |x - x_d| inside the crossing windows (planned speed x window)
FAULT_STATUSES = (1, 2, 3, 4, 5)  # controller status codes that are faults (python_controller, status output)


@dataclass(frozen=True)
class Plan:
    """What a trajectory promises: the assembly modes in order, the crossing times, the goal."""

    modes: tuple[int, ...]
    crossing_times: tuple[float, ...]  # s
    goal: tuple[float, float]  # m: where the robot must settle (the trajectory's last point)

    @classmethod
    def from_meta(cls, meta: Mapping) -> "Plan":
        """From a trajectory's JSON sidecar (controller.trajectory.save)."""
        crossings = meta.get("crossings") or []
        modes = (int(meta["initial_assembly_mode"]),) + tuple(int(c["assembly_mode_after"]) for c in crossings)
        end = meta["start"] if meta.get("return_trip") else meta["goal"]
        return cls(modes, tuple(float(c["t"]) for c in crossings), (float(end[0]), float(end[1])))

    @classmethod
    def from_trajectory(cls, csv: str | Path) -> "Plan":
        """From the sidecar next to a trajectory CSV."""
        side = Path(csv).with_suffix(".json")
        if not side.is_file():
            raise FileNotFoundError(f"trajectory sidecar {side} not found: the plan (modes, crossings, goal) "
                                    "is needed to judge a run")
        return cls.from_meta(json.loads(side.read_text()))


@dataclass(frozen=True)
class Metrics:
    crossed: bool
    modes_ok: bool
    controller_ok: bool
    torque_ok: bool
    crossing_ok: bool
    settled: bool
    mode_sequence: tuple[int, ...]  # the plant's assembly modes in the order visited
    flip_times: tuple[float, ...]  # s
    first_fault: int  # the first fault status (0: none)
    first_fault_time: float  # s (nan: none)
    peak_error: float  # m, |x - x_des| over the run
    rms_error: float  # m
    crossing_error: float  # m, peak |x - x_des| within CROSSING_WINDOW of the planned crossings (nan: none planned)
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


def crossing_mask(time: np.ndarray, crossing_times: Sequence[float]) -> np.ndarray:
    """Samples within CROSSING_WINDOW of a planned crossing."""
    time = np.asarray(time, dtype=float)
    near = np.zeros(len(time), dtype=bool)
    for tc in crossing_times:
        near |= np.abs(time - float(tc)) <= CROSSING_WINDOW
    return near


def evaluate(time: np.ndarray, x: np.ndarray, x_des: np.ndarray, tau: np.ndarray, kappa: np.ndarray,
             plan: Plan, tau_max: float, status: np.ndarray, x_est: np.ndarray | None = None) -> Metrics:
    """The section-11 verdict of one run and the numbers beside it.

    time: (N,) [s]; x, x_des, x_est: (N, 2) [m]; tau: (N, 2) commanded torque [N m]; kappa: the plant's true
    kappa; status: the controller's status output per sample.
    """
    time = np.asarray(time, dtype=float)
    x, x_des, tau = (np.asarray(a, dtype=float) for a in (x, x_des, tau))
    status = np.asarray(status, dtype=float)
    if not (len(time) == len(x) == len(x_des) == len(tau) == len(kappa) == len(status)) or len(time) == 0:
        raise ValueError("evaluate: time, x, x_des, tau, kappa and status must be non-empty and of one length")
    dt = float(np.median(np.diff(time))) if len(time) > 1 else 0.0
    err = np.hypot(*(x - x_des).T)
    seq, flips = mode_sequence(kappa, time)
    modes_ok = seq == tuple(int(m) for m in plan.modes)
    faulted = np.isin(np.rint(np.nan_to_num(status, nan=1.0)).astype(int), FAULT_STATUSES)
    controller_ok = not bool(faulted.any())
    first_fault = int(np.rint(np.nan_to_num(status[faulted][0], nan=1.0))) if not controller_ok else 0
    first_fault_time = float(time[faulted][0]) if not controller_ok else float("nan")
    at_limit = ~(np.abs(tau).max(axis=1) < tau_max * (1.0 - 1e-9))  # NaN torque counts as at the limit
    sat = longest_run(at_limit, dt)
    torque_ok = sat <= SATURATION_WINDOW + 1e-12
    near = crossing_mask(time, plan.crossing_times)
    cross_err = float(np.max(np.where(np.isfinite(err[near]), err[near], np.inf))) if near.any() else float("nan")
    crossing_ok = not near.any() or cross_err < CROSSING_ERROR_MAX
    goal_err = np.hypot(*(x - np.asarray(plan.goal, dtype=float)).T)
    is_settled = settled(time, x, np.asarray(plan.goal, dtype=float))
    est = float("nan")
    if x_est is not None:
        est = float(np.hypot(*(np.asarray(x_est, dtype=float) - x).T).max())
    finite = bool(np.all(np.isfinite(x)))
    ok = modes_ok and controller_ok and torque_ok and crossing_ok and is_settled and finite
    reason = ""
    if not modes_ok:
        reason = f"assembly modes {list(seq)} instead of the planned {list(plan.modes)}"
    elif not controller_ok:
        reason = f"controller fault: status {first_fault} at t = {first_fault_time:.3f} s"
    elif not torque_ok:
        reason = f"torque at the limit for {sat * 1e3:.1f} ms in a row (> {SATURATION_WINDOW * 1e3:.0f} ms)"
    elif not crossing_ok:
        reason = (f"tracking error {cross_err * 1e3:.3f} mm within {CROSSING_WINDOW * 1e3:.0f} ms of a crossing "
                  f"(> {CROSSING_ERROR_MAX * 1e3:.1f} mm)")
    elif not is_settled:
        reason = f"ends {goal_err[-1] * 1e3:.3f} mm from the goal (> {SETTLE_TOL * 1e3:.1f} mm)"
    elif not finite:
        reason = "non-finite end-effector position"
    return Metrics(ok, modes_ok, controller_ok, torque_ok, crossing_ok, is_settled, seq, flips, first_fault,
                   first_fault_time, float(np.nanmax(err)), float(np.sqrt(np.nanmean(err ** 2))), cross_err,
                   float(goal_err[-1]), float(np.nanmax(np.abs(tau))), sat, est, reason)


__all__ = ["Plan", "Metrics", "evaluate", "mode_sequence", "longest_run", "settled", "crossing_mask",
           "SATURATION_WINDOW", "SETTLE_TOL", "SETTLE_WINDOW", "MODE_DEADBAND", "CROSSING_WINDOW",
           "CROSSING_ERROR_MAX", "FAULT_STATUSES"]
