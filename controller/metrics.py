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


def _mode_changes(kappa: np.ndarray, deadband: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of kappa (runs x samples): sign(kappa) (1 / -1), the first sample that counts, and the samples
    where the mode differs from the last sample that counted; |kappa| < deadband (or NaN) does not count."""
    valid = np.abs(kappa) >= deadband
    sign = np.where(kappa > 0, 1, -1)
    n = kappa.shape[1]
    last = np.maximum.accumulate(np.where(valid, np.arange(n), -1), axis=1)  # last sample that counted, up to here
    prev = np.concatenate((np.full((len(kappa), 1), -1), last[:, :-1]), axis=1)
    prev_sign = np.take_along_axis(sign, np.maximum(prev, 0), axis=1)
    return sign, valid & (prev < 0), valid & (prev >= 0) & (sign != prev_sign)


def mode_sequence(kappa: np.ndarray, time: np.ndarray | None = None, deadband: float = MODE_DEADBAND
                  ) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """The assembly modes sign(kappa) visited, in order, and the times the mode changed; samples with
    |kappa| < deadband (the singularity itself, where noise flips the sign) do not count."""
    kappa = np.asarray(kappa, dtype=float)
    time = np.arange(len(kappa), dtype=float) if time is None else np.asarray(time, dtype=float)
    sign, first, change = _mode_changes(kappa[None, :], deadband)
    return _modes_of(sign[0], first[0], change[0], time)


def _modes_of(sign: np.ndarray, first: np.ndarray, change: np.ndarray, time: np.ndarray
              ) -> tuple[tuple[int, ...], tuple[float, ...]]:
    at = np.flatnonzero(first | change)
    return tuple(int(m) for m in sign[at]), tuple(float(t) for t in time[change])


def _longest_runs(mask: np.ndarray) -> np.ndarray:
    """Per row: the length (samples) of the longest run of True."""
    c = np.cumsum(mask, axis=1)
    since = c - np.maximum.accumulate(np.where(mask, 0, c), axis=1)  # True samples since the last False
    return since.max(axis=1) if mask.shape[1] else np.zeros(len(mask), dtype=int)


def longest_run(mask: np.ndarray, dt: float) -> float:
    """Duration of the longest run of True samples."""
    return float(_longest_runs(np.asarray(mask, dtype=bool)[None, :])[0]) * dt


def settled(time: np.ndarray, x: np.ndarray, goal: np.ndarray) -> bool:
    """Within SETTLE_TOL of the goal over the last SETTLE_WINDOW of the run."""
    return bool(_settled(np.asarray(time, dtype=float), np.asarray(x, dtype=float)[None], goal)[0])


def _settled(time: np.ndarray, x: np.ndarray, goal: np.ndarray) -> np.ndarray:
    goal_err = np.hypot(*np.moveaxis(x - np.asarray(goal, dtype=float), -1, 0))
    return np.all(goal_err[:, time >= time[-1] - SETTLE_WINDOW] < SETTLE_TOL, axis=1)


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
    one = lambda a: None if a is None else np.asarray(a, dtype=float)[None]  # noqa: E731
    if not (len(time) == len(x) == len(x_des) == len(tau) == len(kappa) == len(status)) or len(time) == 0:
        raise ValueError("evaluate: time, x, x_des, tau, kappa and status must be non-empty and of one length")
    return evaluate_batch(time, one(x), one(x_des), one(tau), one(kappa), plan, tau_max, one(status), one(x_est))[0]


def evaluate_batch(time: np.ndarray, x: np.ndarray, x_des: np.ndarray, tau: np.ndarray, kappa: np.ndarray,
                   plan: Plan, tau_max: float | np.ndarray, status: np.ndarray, x_est: np.ndarray | None = None
                   ) -> list[Metrics]:
    """``evaluate`` for R runs on one time grid at once (a campaign's chunk): x, x_des, tau, x_est (R, N, 2),
    kappa and status (R, N), tau_max a number or one per run. The verdict's one definition: ``evaluate`` is
    this with R = 1."""
    time = np.asarray(time, dtype=float)
    x, x_des, tau, kappa, status = (np.asarray(a, dtype=float) for a in (x, x_des, tau, kappa, status))
    runs, n = kappa.shape if kappa.ndim == 2 else (0, 0)
    if (n == 0 or len(time) != n or x.shape != (runs, n, 2) or x_des.shape != x.shape or tau.shape != x.shape
            or status.shape != kappa.shape or (x_est is not None and np.shape(x_est) != x.shape)):
        raise ValueError("evaluate: time, x, x_des, tau, kappa and status must be non-empty and of one length "
                         "(x, x_des, tau, x_est: runs x N x 2; kappa, status: runs x N)")
    dt = float(np.median(np.diff(time))) if len(time) > 1 else 0.0
    hyp = lambda d: np.hypot(d[..., 0], d[..., 1])  # noqa: E731
    err = hyp(x - x_des)
    sign, first, change = _mode_changes(kappa, MODE_DEADBAND)
    code = np.rint(np.nan_to_num(status, nan=1.0)).astype(int)
    faulted = np.isin(code, FAULT_STATUSES)
    fault_at = np.argmax(faulted, axis=1)
    limit = np.broadcast_to(np.asarray(tau_max, dtype=float), (runs,))[:, None]
    at_limit = ~(np.abs(tau).max(axis=2) < limit * (1.0 - 1e-9))  # NaN torque counts as at the limit
    sat = _longest_runs(at_limit) * dt
    near = crossing_mask(time, plan.crossing_times)
    if near.any():
        cross_err = np.max(np.where(np.isfinite(err[:, near]), err[:, near], np.inf), axis=1)
    else:
        cross_err = np.full(runs, np.nan)
    goal = np.asarray(plan.goal, dtype=float)
    goal_err = hyp(x - goal)
    is_settled = _settled(time, x, goal)
    est = hyp(np.asarray(x_est, dtype=float) - x).max(axis=1) if x_est is not None else np.full(runs, np.nan)
    finite = np.all(np.isfinite(x), axis=(1, 2))
    peak_err = np.nanmax(err, axis=1)
    rms = np.sqrt(np.nanmean(err ** 2, axis=1))
    peak_tau = np.nanmax(np.abs(tau), axis=(1, 2))
    planned = tuple(int(m) for m in plan.modes)
    out = []
    for r in range(runs):
        seq, flips = _modes_of(sign[r], first[r], change[r], time)
        modes_ok = seq == planned
        controller_ok = not bool(faulted[r, fault_at[r]])
        first_fault = 0 if controller_ok else int(code[r, fault_at[r]])
        first_fault_time = float("nan") if controller_ok else float(time[fault_at[r]])
        torque_ok = bool(sat[r] <= SATURATION_WINDOW + 1e-12)
        crossing_ok = bool(not near.any() or cross_err[r] < CROSSING_ERROR_MAX)
        ok = modes_ok and controller_ok and torque_ok and crossing_ok and bool(is_settled[r]) and bool(finite[r])
        reason = ""
        if not modes_ok:
            reason = f"assembly modes {list(seq)} instead of the planned {list(plan.modes)}"
        elif not controller_ok:
            reason = f"controller fault: status {first_fault} at t = {first_fault_time:.3f} s"
        elif not torque_ok:
            reason = f"torque at the limit for {sat[r] * 1e3:.1f} ms in a row (> {SATURATION_WINDOW * 1e3:.0f} ms)"
        elif not crossing_ok:
            reason = (f"tracking error {cross_err[r] * 1e3:.3f} mm within {CROSSING_WINDOW * 1e3:.0f} ms of a "
                      f"crossing (> {CROSSING_ERROR_MAX * 1e3:.1f} mm)")
        elif not is_settled[r]:
            reason = f"ends {goal_err[r, -1] * 1e3:.3f} mm from the goal (> {SETTLE_TOL * 1e3:.1f} mm)"
        elif not finite[r]:
            reason = "non-finite end-effector position"
        out.append(Metrics(ok, modes_ok, controller_ok, torque_ok, crossing_ok, bool(is_settled[r]), seq, flips,
                           first_fault, first_fault_time, float(peak_err[r]), float(rms[r]), float(cross_err[r]),
                           float(goal_err[r, -1]), float(peak_tau[r]), float(sat[r]), float(est[r]), reason))
    return out


__all__ = ["Plan", "Metrics", "evaluate", "evaluate_batch", "mode_sequence", "longest_run", "settled", "crossing_mask",
           "SATURATION_WINDOW", "SETTLE_TOL", "SETTLE_WINDOW", "MODE_DEADBAND", "CROSSING_WINDOW",
           "CROSSING_ERROR_MAX", "FAULT_STATUSES"]
