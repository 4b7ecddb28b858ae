"""Check any trajectory against the crossing requirements: where it crosses the Type 2 locus, the criterion
residual there (eq. 5, and w_d = 0 of Pagis et al. 2015), the margins to Type 1 and to the degenerate case,
and the feed-forward torque by eq. (9) and by eq. (4); a verdict in plain words.

The trajectory is either a planned one (anything with ``sample(t)``, as controller.plan_types.Trajectory;
evaluated exactly) or a trajectory table read from a CSV
(between samples, x is the quintic Hermite interpolant of the samples' x, x', x'').
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Callable, Protocol

import numpy as np
from scipy import optimize

from fivebar.controller.trajectory import TrajectoryTable
from fivebar.plant import dynamics as dyn
from fivebar.plant import feedforward as ff
from fivebar.plant import kinematics as kin
from fivebar.plant import pose_measures as pm
from fivebar.plant.params import FiveBarParams, ParameterSet, load

Vec = np.ndarray

CRITERION_TOL = 1e-6  # |residual| / scale below this: the criterion holds (CSV interpolation ~1e-10)
TYPE1_MARGIN = 0.05  # min |sin(p_i - q_i1)| for the verdict
DEGENERATE_MARGIN = 0.05  # min |A12 A22| / l_d for the verdict
MATCH_TOL = 2e-3  # s, planned vs found crossing time


class Sampled(Protocol):
    """A planned trajectory, evaluated exactly at any time (controller.plan_types.Trajectory): what the checker
    reads of it, so it shares nothing with the planner but the plant's model."""

    params_name: str
    working_modes: tuple[int, int]
    crossings: tuple

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def grid(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass
class CrossingReport:
    """One crossing of kappa = 0 found along the trajectory."""

    t: float
    x: list[float]
    v: list[float]
    speed: float
    speed_along_ts: float
    mode_before: int
    mode_after: int
    degenerate: bool  # kappa changed sign through coincident elbows, not a Type 2 singularity
    residual_ts: float  # t_s^T w_d [N]
    w_d_norm: float  # |w_d| [N]
    scale: float  # |W_d x''| + |w_d0| [N], the size of the terms that must cancel
    criterion: str  # "wd" (w_d = 0), "ts" (t_s^T w_d = 0 only) or "none" (violated)
    planned: bool | None = None  # matches a crossing of the sidecar (None: no sidecar)
    tau_eq4_near: float = float("nan")  # peak |eq. (4)| on samples within 10 ms of the crossing [N m]

    @property
    def residual_rel_wd(self) -> float:
        """|t_s^T w_d| / |w_d|."""
        return abs(self.residual_ts) / self.w_d_norm if self.w_d_norm > 0 else 0.0


@dataclass
class Report:
    """The checker's findings and verdict."""

    ok: bool
    verdict: str
    criterion: str  # what the trajectory satisfies at all its crossings: "wd", "ts", "none" or "-" (no crossing)
    crossings: list[CrossingReport]
    n_samples: int
    duration: float
    dt: float
    working_modes: tuple[int, int]
    params: str
    type1_margin: float
    degenerate_margin: float
    unreachable: int
    peak_tau_eq9: float
    peak_tau_eq4: float
    tau_max: float
    over_limit_time: float  # s of samples with |tau eq. 9| > tau_max
    problems: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        for c, cr in zip(d["crossings"], self.crossings):
            c["residual_rel_wd"] = cr.residual_rel_wd
        return d


# ---------------------------------------------------------------------------------------------- evaluation

def _hermite5(h: float, p0, v0, a0, p1, v1, a1, s: float) -> tuple[Vec, Vec, Vec]:
    """Quintic Hermite interpolant on [0, h] at s in [0, 1]: position, velocity, acceleration."""
    # basis in s with derivatives; standard quintic Hermite
    s2, s3, s4, s5 = s * s, s ** 3, s ** 4, s ** 5
    H = [1 - 10 * s3 + 15 * s4 - 6 * s5, s - 6 * s3 + 8 * s4 - 3 * s5, 0.5 * (s2 - 3 * s3 + 3 * s4 - s5),
         10 * s3 - 15 * s4 + 6 * s5, -4 * s3 + 7 * s4 - 3 * s5, 0.5 * (s3 - 2 * s4 + s5)]
    dH = [-30 * s2 + 60 * s3 - 30 * s4, 1 - 18 * s2 + 32 * s3 - 15 * s4, 0.5 * (2 * s - 9 * s2 + 12 * s3 - 5 * s4),
          30 * s2 - 60 * s3 + 30 * s4, -12 * s2 + 28 * s3 - 15 * s4, 0.5 * (3 * s2 - 8 * s3 + 5 * s4)]
    ddH = [-60 * s + 180 * s2 - 120 * s3, -36 * s + 96 * s2 - 60 * s3, 0.5 * (2 - 18 * s + 36 * s2 - 20 * s3),
           60 * s - 180 * s2 + 120 * s3, -24 * s + 84 * s2 - 60 * s3, 0.5 * (6 * s - 24 * s2 + 20 * s3)]
    coeffs = [p0, h * v0, h * h * a0, p1, h * v1, h * h * a1]
    x = sum(c * b for c, b in zip(coeffs, H))
    v = sum(c * b for c, b in zip(coeffs, dH)) / h
    a = sum(c * b for c, b in zip(coeffs, ddH)) / (h * h)
    return x, v, a


def table_evaluator(tab: TrajectoryTable) -> Callable[[float], tuple[Vec, Vec, Vec]]:
    """x, x', x'' at any t from the samples (quintic Hermite between rows)."""
    t = tab.t

    def f(tq: float):
        i = int(np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2))
        h = t[i + 1] - t[i]
        s = (tq - t[i]) / h
        return _hermite5(h, tab.x[i], tab.v[i], tab.a[i], tab.x[i + 1], tab.v[i + 1], tab.a[i + 1], s)
    return f


def trajectory_evaluator(traj: Sampled) -> Callable[[float], tuple[Vec, Vec, Vec]]:
    def f(tq: float):
        x, v, a = traj.sample(np.array([tq]))
        return x[0], v[0], a[0]
    return f


def criterion_at(p: FiveBarParams, x: Vec, v: Vec, a: Vec, wm: tuple[int, int]) -> tuple[float, float, float, Vec]:
    """(t_s^T w_d, |w_d|, |W_d x''| + |w_d0|, t_s) at a state."""
    s = dyn.State.from_pose(p, x, v, wm)
    aff = dyn.wbd_affine(p, s)
    wd = aff.w_d(a)
    ts = kin.t_s(aff.Ar)
    scale = float(np.linalg.norm(aff.Wd @ a) + np.linalg.norm(aff.wd0))
    return float(ts @ wd), float(np.linalg.norm(wd)), scale, ts


def classify_criterion(residual_ts: float, wd_norm: float, scale: float, tol: float = CRITERION_TOL) -> str:
    """"wd" if w_d = 0, "ts" if only t_s^T w_d = 0, "none" if neither (relative to the cancelling terms)."""
    if scale == 0.0 or wd_norm <= tol * scale:
        return "wd"
    if abs(residual_ts) <= tol * scale:
        return "ts"
    return "none"


# ---------------------------------------------------------------------------------------------- the check

def check(trajectory: Sampled | TrajectoryTable, pset: ParameterSet | FiveBarParams | str | None = None,
          working_modes: tuple[int, int] | None = None, tau_max: float | None = None,
          eps_sing: float | None = None, dt: float = 5e-4) -> Report:
    """Check a trajectory; parameters and working modes default to the sidecar's (or the plan's)."""
    if not isinstance(trajectory, TrajectoryTable):  # a planned trajectory (controller.plan_types)
        t, x, v, a = trajectory.grid(dt)
        meta = {"params": trajectory.params_name, "working_modes": list(trajectory.working_modes),
                "crossings": [{"t": c.t, "assembly_mode_before": c.mode_before,
                               "assembly_mode_after": c.mode_after} for c in trajectory.crossings]}
        f = trajectory_evaluator(trajectory)
    else:
        t, x, v, a, meta = trajectory.t, trajectory.x, trajectory.v, trajectory.a, trajectory.meta
        f = table_evaluator(trajectory)
    if pset is None:
        pset = meta.get("params", "dextar_like")
    if isinstance(pset, str):
        pset = load(pset)
    if isinstance(pset, ParameterSet):
        p, control = pset.model, pset.control
    else:
        p, control = pset, {}
    tau_max = float(tau_max if tau_max is not None else control.get("ctrl.tau_max", 4.0))
    eps = float(eps_sing if eps_sing is not None else control.get("ctrl.eps_sing", 0.05))
    wm = tuple(working_modes or meta.get("working_modes") or pm.DEFAULT_WORKING_MODES)
    problems: list[str] = []

    k, t1, dg = pm.path_measures(p, x, wm)
    reach = np.isfinite(k)
    unreachable = int(np.count_nonzero(~reach))
    if unreachable:
        i = int(np.argmax(~reach))
        problems.append(f"{unreachable} samples are unreachable in working modes {wm}, the first at "
                        f"t = {t[i]:.4g} s, ({x[i, 0]:.4g}, {x[i, 1]:.4g})")
    t1m = float(np.nanmin(t1)) if reach.any() else float("nan")
    dgm = float(np.nanmin(dg)) if reach.any() else float("nan")
    if t1m < TYPE1_MARGIN:
        problems.append(f"comes within |sin(p_i - q_i1)| = {t1m:.3g} of a Type 1 singularity "
                        f"(margin {TYPE1_MARGIN:g})")

    tau9 = np.full((len(t), 2), np.nan)
    tau4 = np.full((len(t), 2), np.nan)
    idx = np.flatnonzero(reach)
    tau9[idx] = ff.feedforward_eq9(p, x[idx], v[idx], a[idx], wm, eps)
    tau4[idx] = ff.feedforward_eq4(p, x[idx], v[idx], a[idx], wm)
    peak9 = float(np.nanmax(np.abs(tau9))) if idx.size else float("nan")
    peak4 = float(np.nanmax(np.abs(tau4))) if idx.size else float("nan")
    step = float(t[1] - t[0])
    over = float(np.count_nonzero(np.max(np.abs(tau9[idx]), axis=1) > tau_max) * step) if idx.size else 0.0
    if over > 0:
        problems.append(f"feed-forward torque by eq. (9) exceeds tau_max = {tau_max:g} N m for {over * 1e3:.3g} ms "
                        f"(peak {peak9:.3g} N m)")

    crossings = _find_crossings(p, t, k, dg, f, wm, tau4)
    for c in crossings:
        if c.degenerate:
            problems.append(f"passes through the degenerate case (coincident elbows) at t = {c.t:.4f} s")
        elif c.criterion == "none":
            problems.append(f"violates the criterion at the crossing at t = {c.t:.4f} s: t_s^T w_d = "
                            f"{c.residual_ts:.3g} N ({abs(c.residual_ts) / c.scale:.2g} of the cancelling terms); "
                            "eq. (4) is unbounded there")
        if abs(c.speed_along_ts) < 1e-6:
            problems.append(f"crosses at t = {c.t:.4f} s with no speed along t_s")
    planned = meta.get("crossings")
    if planned is not None:
        _match(crossings, planned, problems)

    real = [c for c in crossings if not c.degenerate]
    if not real:
        crit = "-"
    elif all(c.criterion == "wd" for c in real):
        crit = "wd"
    elif all(c.criterion in ("wd", "ts") for c in real):
        crit = "ts"
    else:
        crit = "none"
    ok = not problems
    verdict = _verdict(ok, crit, real, problems, peak9, peak4, tau_max, t1m, planned is not None)
    return Report(ok, verdict, crit, crossings, len(t), float(t[-1]), step, wm, p.name, t1m, dgm, unreachable,
                  peak9, peak4, tau_max, over, problems)


def _find_crossings(p, t, k, dg, f, wm, tau4) -> list[CrossingReport]:
    out = []
    good = np.flatnonzero(np.isfinite(k) & (k != 0))
    for j0, j1 in zip(good[:-1], good[1:]):
        if np.sign(k[j0]) == np.sign(k[j1]):
            continue

        def kap(tq: float) -> float:
            xq = f(tq)[0]
            return pm.pose_kappa(p, xq, wm)
        try:
            tc = optimize.brentq(kap, t[j0], t[j1], xtol=1e-14, rtol=1e-15)
        except (ValueError, kin.KinematicsError):
            tc = 0.5 * (t[j0] + t[j1])
        xc, vc, ac = f(tc)
        degenerate = bool(min(dg[j0], dg[j1]) < DEGENERATE_MARGIN)
        try:
            res, wdn, scale, ts = criterion_at(p, xc, vc, ac, wm)
        except kin.KinematicsError:
            res, wdn, scale, ts = float("nan"), float("nan"), float("nan"), np.full(2, np.nan)
        crit = "n/a" if degenerate else classify_criterion(res, wdn, scale)
        near = np.abs(t - tc) <= 0.01
        out.append(CrossingReport(
            float(tc), [float(e) for e in xc], [float(e) for e in vc], float(np.hypot(*vc)),
            float(ts @ vc), int(np.sign(k[j0])), int(np.sign(k[j1])), degenerate, res, wdn, scale, crit,
            tau_eq4_near=float(np.nanmax(np.abs(tau4[near]))) if near.any() else float("nan")))
    return out


def _match(found: list[CrossingReport], planned: list[dict], problems: list[str]) -> None:
    for c in found:
        c.planned = any(abs(c.t - q["t"]) <= MATCH_TOL and c.mode_before == q["assembly_mode_before"]
                        and c.mode_after == q["assembly_mode_after"] for q in planned)
        if not c.planned:
            problems.append(f"unplanned change of assembly mode {c.mode_before:+d} -> {c.mode_after:+d} "
                            f"at t = {c.t:.4f} s")
    for q in planned:
        if not any(abs(c.t - q["t"]) <= MATCH_TOL for c in found):
            problems.append(f"the planned crossing at t = {q['t']:.4f} s does not happen")


def _verdict(ok, crit, real, problems, peak9, peak4, tau_max, t1m, have_plan) -> str:
    n = len(real)
    what = {"wd": "w_d = 0 (Pagis et al. 2015; so also t_s^T w_d = 0)",
            "ts": "t_s^T w_d = 0 (eq. 5) but not w_d = 0",
            "none": "neither t_s^T w_d = 0 nor w_d = 0",
            "-": "-"}[crit]
    if n == 0:
        head = "does not cross the Type 2 locus"
    else:
        worst = max((abs(c.residual_ts) / c.scale for c in real), default=0.0)
        head = (f"crosses the Type 2 locus {n} time(s){' as planned' if have_plan and ok else ''}; "
                f"at the crossings it satisfies {what} (worst |t_s^T w_d| = {worst:.2g} of the cancelling terms)")
    body = (f"peak feed-forward torque {peak9:.3g} N m by eq. (9), {peak4:.3g} N m by eq. (4) on the samples "
            f"(limit {tau_max:g} N m); Type 1 margin {t1m:.3g}")
    if ok:
        use = {"wd": "playable by the paper's controller and the multimodel baseline",
               "ts": "playable by the paper's controller (eq. 9); not by the multimodel baseline (needs w_d = 0)",
               "-": "playable; no crossing", "none": ""}[crit]
        return f"OK: {head}; {body}. {use[0].upper() + use[1:]}."
    return f"NOT OK: {head}; {body}. Problems: " + "; ".join(problems) + "."


def format_report(r: Report) -> str:
    """The report as text for the command line."""
    lines = [r.verdict, "",
             f"params {r.params}, working modes {r.working_modes}, {r.n_samples} samples, dt = {r.dt * 1e3:g} ms, "
             f"duration {r.duration:g} s",
             f"margins: Type 1 min |sin(p_i - q_i1)| = {r.type1_margin:.3g}, degenerate min |A12A22|/l_d = "
             f"{r.degenerate_margin:.3g}, unreachable samples {r.unreachable}",
             f"feed-forward: peak |tau| eq. (9) {r.peak_tau_eq9:.4g} N m, eq. (4) {r.peak_tau_eq4:.4g} N m "
             f"(tau_max {r.tau_max:g}); time over the limit {r.over_limit_time * 1e3:g} ms"]
    for i, c in enumerate(r.crossings):
        kind = "DEGENERATE" if c.degenerate else f"criterion {c.criterion}"
        plan = "" if c.planned is None else (", planned" if c.planned else ", NOT PLANNED")
        lines.append(
            f"crossing {i + 1}: t = {c.t:.6f} s at ({c.x[0] * 1e3:.3f}, {c.x[1] * 1e3:.3f}) mm, mode "
            f"{c.mode_before:+d} -> {c.mode_after:+d}, speed {c.speed:.4g} m/s ({c.speed_along_ts:+.4g} along t_s); "
            f"t_s^T w_d = {c.residual_ts:.3g} N, |w_d| = {c.w_d_norm:.3g} N, rel. {c.residual_rel_wd:.2g}; "
            f"{kind}; eq. (4) within 10 ms: {c.tau_eq4_near:.4g} N m{plan}")
    return "\n".join(lines)


__all__ = ["check", "Report", "CrossingReport", "format_report", "criterion_at", "classify_criterion",
           "table_evaluator", "trajectory_evaluator", "CRITERION_TOL"]
