"""Trajectories that cross a Type 2 singularity under the dynamic criterion (design section 8): a trajectory
optimiser.

A move from A to B (rest to rest) is transcribed directly: the platform's x, x', x'' at the nodes of a grid,
a constant jerk on each interval between nodes (so x is a C2 piecewise cubic, rest to rest with zero velocity
and acceleration at both ends), and the loop-closure multipliers lambda at each node. The move is split into
phases at its planned crossings; each crossing is a node, the phase durations are decision variables (so the
crossing instants are), and on the node

- x(t*) is on the Type 2 locus (kappa = 0; or x(t*) = S when the user gave the point with --via);
- the criterion holds exactly: ``ts``: t_s^T w_d = 0 (eq. 5); ``wd``: w_d = 0 (Pagis et al. 2015); ``none``:
  nothing (for demonstrations of the degeneracy of eq. 4);
- the crossing is transversal (the velocity crosses the locus from the current assembly mode, with a speed in
  ``speed_bounds`` and |t_s^T x'| >= ``min_ts_cos`` |x'|);
- the jerk is continuous (elsewhere it jumps from interval to interval), so the torque's limit at t* is the
  same from both sides.

On every node the torques tau = w_b - B^T lambda with w_d = A_r^T lambda (eq. 1; on a crossing node the
component of that equation that does not duplicate the criterion, and lambda the limit of A_r^-T w_d at t*)
stay within (1 - ``tau_margin``) tau_max; the path keeps ``type1_margin`` from Type 1 singularities and
``degenerate_margin`` from the degenerate (coincident elbows) case, and stays on its side of the locus between
crossings, out of the controller's singular band: |kappa| >= band tanh(``kappa_rate`` |t - t*| / band) with band
= ``band_margin`` ctrl.eps_sing (t* the nearest crossing), so it leaves the band within tens of ms of each
crossing and never grazes it elsewhere. In the band the paper's law projects the wrench along t_s away (eq. 6):
measured on the sweep's gravity robots, a path lingering there (|kappa| 0.03-0.06 for 50-300 ms) was dropped
back across the locus by the closed loop, while the EKF's estimate stayed within 0.03 mm of the truth.

The objective is ``effort`` (integral of |tau|^2), ``jerk`` (integral of |x'''|^2) or ``time`` (the move's
duration, bounded by ``move_time``).

The dynamics are the project's one model (plant.kinematics, plant.dynamics) evaluated on CasADi symbols; IPOPT
solves the programme with exact derivatives. After the solve the crossing instants are rounded onto the output
grid (so the CSV has a sample at each t*) and the programme solved again with them fixed; then the trajectory
is checked on a grid ten times finer than the nodes (eq. 9 torque by the model mapped over the samples, the
sign of kappa and the margins by the numeric model), and a request that cannot be met ends in PlanningError naming the binding constraint and its
numbers.

Working modes: for ``dextar_like`` the default is (-1, +1), "elbows out" (working mode i = sign(sin(p_i -
q_i1)), design section 3). In that posture the Type 2 locus is a closed curve in front of the robot; inside it
the assembly mode is -1, outside +1; its lower part is the degenerate (folded) case, which the planner avoids.

This module holds the requests and the whole plan (moves joined, crossings, defaults); the parts, one concern
each: plant.pose_measures (where a pose stands w.r.t. the singularities), plant.feedforward (eqs. 9 and 4
numerically, which the checker uses too), controller.plan_types (options, error, trajectory),
controller.plan_model (the model on symbols), controller.plan_nlp (one move's programme and its check),
controller.plan_hints (the error words). Their public names are importable from here as before.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

# the planner's parts, one concern each; their public names are the planner's API too (pl.pose_kappa, ...)
from fivebar.plant.pose_measures import (DEFAULT_WORKING_MODES, crossings_on_segment, locus_normal, path_measures,
                                 pose_kappa, pose_margins, project_to_locus, sign_changes)
from fivebar.controller.plan_model import IPOPT_OPTIONS, NODE_OUTPUTS, feedforward, limit_function, node_function
from fivebar.controller.plan_nlp import Move, plan_move
from fivebar.controller.plan_types import Crossing, PlanningError, PlanOptions, Trajectory
from fivebar.plant import kinematics as kin
from fivebar.plant.feedforward import feedforward_eq4, feedforward_eq9
from fivebar.plant.params import FiveBarParams, ParameterSet, load, resolve

Vec = np.ndarray

CRITERIA = ("ts", "wd", "none")
OBJECTIVES = ("effort", "jerk", "time")

# Default A -> B -> A of the shipped demonstration (dextar_like, working modes (-1, +1)): A outside the
# Type 2 loop (assembly mode +1), B inside it (-1); the straight line A-B meets the locus at x ~ 0.02 m,
# away from the loop's symmetry axis x = 0, so the criterion is not met by symmetry.
DEFAULT_START = (0.05, 0.125)
DEFAULT_GOAL = (-0.01, 0.035)
# Per parameter set: its default request (start, goal); sets not listed use DEFAULT_START/GOAL.
# vertical_like (standing, gravity -y): on this locus t_s is nearly vertical everywhere, so the criterion asks
# for an acceleration of ~g along t_s at t*; the optimiser crosses on the loop's right flank (x ~ 67 mm)
# moving nearly level, with that acceleration turning the path (A right of the loop, B inside it).
DEFAULT_REQUESTS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "dextar_like": (DEFAULT_START, DEFAULT_GOAL),
    "vertical_like": ((0.095, 0.05), (0.03, 0.045)),
}


# ---------------------------------------------------------------------------------------------- requests

def _resolve(pset: ParameterSet | FiveBarParams | str, opts: PlanOptions) -> tuple[FiveBarParams, float, float, str]:
    if isinstance(pset, (str, Path)):
        pset = load(pset)
    if isinstance(pset, ParameterSet):
        p = pset.model
        tau_max = opts.tau_max if opts.tau_max is not None else pset.control.get("ctrl.tau_max", 4.0)
        eps = opts.eps_sing if opts.eps_sing is not None else pset.control.get("ctrl.eps_sing", 0.05)
    else:
        p = pset
        tau_max = opts.tau_max if opts.tau_max is not None else 4.0
        eps = opts.eps_sing if opts.eps_sing is not None else 0.05
    return p, float(tau_max), float(eps), p.name


def _check_pose(p: FiveBarParams, x: Vec, wm: tuple[int, int], what: str, opts: PlanOptions, eps: float) -> int:
    """Assembly mode at a rest pose; PlanningError naming the pose if it is unusable."""
    try:
        k, t1, dg = pose_margins(p, x, wm)
    except kin.UnreachableError as exc:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) is unreachable: {exc}") from None
    if t1 < opts.type1_margin:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) is too close to a Type 1 singularity in working "
                            f"modes {wm} (|sin(p_i - q_i1)| = {t1:.3g} < margin {opts.type1_margin:g})")
    if dg < opts.degenerate_margin:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) is too close to the degenerate case (elbows "
                            f"{dg:.3g} l_d apart < margin {opts.degenerate_margin:g})")
    if abs(k) < opts.band_margin * eps:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) lies on the Type 2 locus or in the law's singular band (|kappa| = "
                            f"{abs(k):.3g} < {opts.band_margin:g} ctrl.eps_sing = {opts.band_margin * eps:.3g}): "
                            "a rest pose must be out of the law's singular band")
    return int(np.sign(k))


def _via_point(p: FiveBarParams, s: Vec, wm: tuple[int, int], opts: PlanOptions, tol: float = 1e-3) -> Vec:
    """A user's crossing point, moved onto the locus to rounding; PlanningError if it is off the locus."""
    s = np.asarray(s, float)
    try:
        k, t1, dg = pose_margins(p, s, wm)
    except kin.UnreachableError as exc:
        raise PlanningError(f"via point ({s[0]:g}, {s[1]:g}) is unreachable: {exc}") from None
    g = locus_normal(p, s, wm)
    dist = abs(k) / float(np.hypot(*g))  # first-order distance to the locus
    if dist > tol:
        raise PlanningError(f"via point ({s[0]:g}, {s[1]:g}) is off the Type 2 locus of working modes {wm}: "
                            f"kappa = {k:.3g}, about {dist * 1e3:.2g} mm from it (tolerance {tol * 1e3:g} mm)")
    sp = project_to_locus(p, s, wm)
    k, t1, dg = pose_margins(p, sp, wm)
    if dg < opts.degenerate_margin:
        raise PlanningError(f"via point ({s[0]:g}, {s[1]:g}) is (near) the degenerate case, not a Type 2 "
                            f"singularity: elbows {dg:.3g} l_d apart < margin {opts.degenerate_margin:g}")
    if t1 < opts.type1_margin:
        raise PlanningError(f"via point ({s[0]:g}, {s[1]:g}) is too close to a Type 1 singularity "
                            f"(|sin(p_i - q_i1)| = {t1:.3g} < margin {opts.type1_margin:g})")
    return sp


def _choose_crossing(p: FiveBarParams, a: Vec, b: Vec, wm: tuple[int, int], opts: PlanOptions) -> Vec:
    """The initial crossing point (the optimiser moves it along the locus): among the points of the Type 2
    locus with twice the margins, those from which the segments to a and b stay in the workspace, each on
    its side of the locus, the one of least detour (|a S| + |S b|) / |a b| + |t_s . g| / 9.81 m/s^2 (with
    gravity the criterion asks for an acceleration ~ t_s . g along t_s: where t_s is level it asks little)."""
    from fivebar.plant import workspace
    curves = workspace.type2_locus(p, wm, n=400)
    pts = np.vstack(curves) if curves else np.zeros((0, 2))
    if len(pts) > 400:
        pts = pts[:: len(pts) // 400 + 1]
    mode_a = int(np.sign(pose_kappa(p, a, wm)))
    s = np.linspace(0.0, 1.0, 41)[1:-1, None]
    g = np.array([p.gx, p.gy])
    best, best_cost = None, np.inf
    for S in pts:
        try:
            _, t1, dg = pose_margins(p, S, wm)
        except kin.KinematicsError:
            continue
        if t1 < 2 * opts.type1_margin or dg < 2 * opts.degenerate_margin:
            continue
        seg1, seg2 = a + s * (S - a), S + s * (b - S)
        k1 = workspace.kappa_grid(p, seg1[:, 0], seg1[:, 1], wm)
        k2 = workspace.kappa_grid(p, seg2[:, 0], seg2[:, 1], wm)
        if not (np.all(np.sign(k1) == mode_a) and np.all(np.sign(k2) == -mode_a)):
            continue
        ts = kin.t_s(kin.A_r(p, kin.igm(p, S, wm), S))
        cost = (np.hypot(*(S - a)) + np.hypot(*(b - S))) / np.hypot(*(b - a)) + abs(float(ts @ g)) / 9.81
        if cost < best_cost:
            best, best_cost = S, cost
    if best is None:
        raise PlanningError(f"no crossing possible between ({a[0]:g}, {a[1]:g}) and ({b[0]:g}, {b[1]:g}) in "
                            f"working modes {wm}: no point of the Type 2 locus {2 * opts.type1_margin:g} from "
                            f"Type 1 and {2 * opts.degenerate_margin:g} l_d from the degenerate case is joined "
                            "to both by straight lines in the workspace; give a --via point on the locus")
    return project_to_locus(p, best, wm)


# ---------------------------------------------------------------------------------------------- planning

def plan(pset: ParameterSet | FiveBarParams | str, start: Sequence[float], goal: Sequence[float],
         working_modes: tuple[int, int] = DEFAULT_WORKING_MODES, via: Iterable[Sequence[float]] | None = None,
         return_trip: bool = False, options: PlanOptions | None = None,
         via_back: Iterable[Sequence[float]] | None = None, **overrides) -> Trajectory:
    """Plan start -> goal (-> start) crossing the Type 2 locus (at the via points if given; else where the
    optimiser chooses, starting from where the line meets the locus).

    The way back crosses at ``via_back`` if given, else at the same points in reverse order (or, without via
    points, wherever the optimiser chooses). The criterion of ``options.criterion`` holds exactly at every
    crossing. PlanningError says which request cannot be met and why.
    """
    opts = replace(options or PlanOptions(), **overrides)
    if opts.criterion not in CRITERIA:
        raise PlanningError(f"criterion '{opts.criterion}' unknown (choose one of {', '.join(CRITERIA)})")
    if opts.objective not in OBJECTIVES:
        raise PlanningError(f"objective '{opts.objective}' unknown (choose one of {', '.join(OBJECTIVES)})")
    for name in ("move_time", "rest_start", "rest_mid", "rest_end"):
        val = getattr(opts, name)
        if not (math.isfinite(val) and val >= 0) or abs(val / opts.grid_dt - round(val / opts.grid_dt)) > 1e-6:
            raise PlanningError(f"{name} = {val:g} s must be a non-negative multiple of the grid step "
                                f"{opts.grid_dt:g} s")
    if opts.move_time <= 0:
        raise PlanningError(f"move_time = {opts.move_time:g} s must be positive")
    p, tau_max, eps, name = _resolve(pset, opts)
    robot = resolve(pset)  # what the sidecar records (a bare model gets the shipped set's other settings)
    wm = tuple(int(w) for w in working_modes)
    if any(w not in (1, -1) for w in wm):
        raise PlanningError(f"working modes {wm} must be +1 or -1 each")
    a = np.asarray(start, float)
    b = np.asarray(goal, float)
    mode_a = _check_pose(p, a, wm, "start", opts, eps)
    mode_b = _check_pose(p, b, wm, "goal", opts, eps)
    via = [tuple(s) for s in via] if via else []
    if via:
        points = [_via_point(p, s, wm, opts) for s in via]
    else:
        if mode_a == mode_b:
            raise PlanningError(
                f"no crossing possible between start ({a[0]:g}, {a[1]:g}) and goal ({b[0]:g}, {b[1]:g}) in "
                f"working modes {wm}: both are in assembly mode {mode_a:+d}, so a path between them crosses "
                "the Type 2 locus an even number of times; give the crossing points with --via")
        points = [_choose_crossing(p, a, b, wm, opts)]
    if mode_a * (-1) ** len(points) != mode_b:
        raise PlanningError(
            f"{len(points)} crossing(s) cannot lead from assembly mode {mode_a:+d} at the start to {mode_b:+d} "
            f"at the goal: each crossing changes the assembly mode, so the number must be "
            f"{'odd' if mode_a != mode_b else 'even'}")
    modes = [mode_a * (-1) ** k for k in range(len(points))]
    back_points, back_fixed = points[::-1], bool(via)
    if via_back:
        if not return_trip:
            raise PlanningError("via_back (crossing points of the way back) needs a return trip")
        back_points, back_fixed = [_via_point(p, s, wm, opts) for s in via_back], True
        if mode_b * (-1) ** len(back_points) != mode_a:
            raise PlanningError(
                f"{len(back_points)} crossing(s) on the way back cannot lead from assembly mode {mode_b:+d} at "
                f"the goal to {mode_a:+d} at the start: the number must be {'odd' if mode_a != mode_b else 'even'}")

    moves = [(a, b, points, modes, bool(via))]
    if return_trip:
        moves.append((b, a, back_points, [mode_b * (-1) ** k for k in range(len(back_points))], back_fixed))
    knots = [np.array([0.0])]
    X, V, A, Jk = [a[None, :]], [np.zeros((1, 2))], [np.zeros((1, 2))], []
    crossings: list[Crossing] = []
    nodes = []
    t = 0.0

    def rest(x, T):
        nonlocal t
        if T <= 0:
            return
        t += T
        knots.append(np.array([t]))
        X.append(np.asarray(x)[None, :])
        V.append(np.zeros((1, 2)))
        A.append(np.zeros((1, 2)))
        Jk.append(np.zeros((1, 2)))

    rest(a, opts.rest_start)
    for j, (ma, mb, pts, mds, fixed) in enumerate(moves):
        mv = Move(ma, mb, t, list(pts), fixed, list(mds))
        res = plan_move(p, mv, wm, opts, tau_max, eps)
        knots.append(res.t[1:])
        X.append(res.x[1:])
        V.append(res.v[1:])
        A.append(res.a[1:])
        Jk.append(res.jerk)
        nodes.append(res.t)
        F = node_function(p, wm)
        for ci, md in zip(res.cross_idx, mds):
            xs, vs = res.x[ci], res.v[ci]
            ar = kin.A_r(p, kin.igm(p, xs, wm), xs)
            nrm = np.array(F(xs, vs, res.a[ci], res.lam[ci])[NODE_OUTPUTS.index("grad_kappa")]).ravel()
            crossings.append(Crossing(float(res.t[ci]), xs.copy(), vs.copy(), kin.t_s(ar),
                                      nrm / float(np.hypot(*nrm)), md, -md))
        t = float(res.t[-1])
        rest(mb, opts.rest_mid if (return_trip and j == 0) else opts.rest_end)
    kn = np.concatenate(knots)
    # durations are multiples of grid_dt: remove the rounding noise of the sums
    kn = np.where(np.abs(kn / opts.grid_dt - np.round(kn / opts.grid_dt)) < 1e-6,
                  np.round(kn / opts.grid_dt) * opts.grid_dt, kn)
    return Trajectory(kn, np.vstack(X), np.vstack(V), np.vstack(A), np.vstack(Jk), tuple(crossings), name, wm,
                      opts.criterion, a, b, mode_a, return_trip, opts.objective, np.concatenate(nodes), robot)


def default_request(set_name: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """(start, goal) of a parameter set's default crossing."""
    return DEFAULT_REQUESTS.get(set_name, (DEFAULT_START, DEFAULT_GOAL))


@functools.lru_cache(maxsize=8)
def default_trajectory(criterion: str = "ts", set_name: str = "dextar_like") -> Trajectory:
    """The shipped demonstration of a parameter set: elbows out, A -> B -> A crossing the locus twice (cached)."""
    start, goal = default_request(set_name)
    return plan(set_name, start, goal, DEFAULT_WORKING_MODES, return_trip=True, criterion=criterion)


__all__ = ["PlanningError", "PlanOptions", "Crossing", "Trajectory", "plan", "default_trajectory",
           "default_request", "node_function", "feedforward_eq9", "feedforward_eq4", "feedforward", "path_measures",
           "pose_kappa", "pose_margins", "locus_normal", "project_to_locus", "crossings_on_segment",
           "sign_changes", "DEFAULT_WORKING_MODES", "DEFAULT_START", "DEFAULT_GOAL", "CRITERIA", "OBJECTIVES",
           "IPOPT_OPTIONS", "limit_function"]
