"""Trajectories that cross a Type 2 singularity under the dynamic criterion (design section 8).

A move from A to B (rest to rest) is one polynomial per coordinate, x(t) = sum_k c_k P_k(tau), in the
Legendre basis of the normalised time tau = 2 (t - t0) / T - 1. Every requirement is a linear equation on
the coefficients:

- rest to rest: position, velocity, acceleration and jerk at both ends (so moves and rests join C3);
- at each planned crossing k: x(t_k*) = S_k on the Type 2 locus, x'(t_k*) = v_k* (transversal, non-zero along
  t_s), and the criterion on x''(t_k*), which is linear once x and x' are fixed because w_d = W_d x'' + w_d0:
  ``ts``: t_s^T (W_d x'' + w_d0) = 0 (eq. 5, one equation); ``wd``: W_d x'' + w_d0 = 0 (Pagis et al. 2015,
  two equations); ``none``: no equation (for demonstrations of the degeneracy of eq. 4).

Among the polynomials that satisfy them we take the one of least integrated squared jerk (an equality
constrained quadratic programme, solved exactly by its KKT system), so the criterion holds to rounding.
The free parameters (t_k*, the crossing speed |v_k*| and the direction of v_k* relative to the locus normal)
are then chosen by scipy (bounded Nelder-Mead) for the smallest peak feed-forward torque of eq. (9), with
penalties that keep the path away from Type 1 singularities and the degenerate (coincident elbows) case and
forbid any crossing of the locus other than the planned ones.

Working modes: for ``dextar_like`` the default is (-1, +1), "elbows out" (leg 1's elbow to the left of
A11->A13, leg 2's to the right; working mode i = sign(sin(p_i - q_i1)), design section 3). In that posture
the Type 2 locus is a closed curve in front of the robot (its upper arc at y ~ 0.08 m); inside it the
assembly mode is -1, outside +1; its lower part is the degenerate (folded, coincident-elbow) case, which the
planner keeps away from.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Iterable, Sequence

import numpy as np
from numpy.polynomial import legendre as L
from scipy import optimize

from plant import dynamics as dyn
from plant import kinematics as kin
from plant.params import FiveBarParams, ParameterSet, load

Vec = np.ndarray

DEFAULT_WORKING_MODES: tuple[int, int] = (-1, 1)  # "elbows out" for dextar_like
CRITERIA = ("ts", "wd", "none")

# Default A -> B -> A of the shipped demonstration (dextar_like, working modes (-1, +1)): A outside the
# Type 2 loop (assembly mode +1), B inside it (-1); the straight line A-B meets the locus at x ~ 0.02 m,
# away from the loop's symmetry axis x = 0, so the criterion is not met by symmetry.
DEFAULT_START = (0.05, 0.125)
DEFAULT_GOAL = (-0.01, 0.035)


class PlanningError(ValueError):
    """A request the planner cannot satisfy; the message says which part and why."""


@dataclass(frozen=True)
class PlanOptions:
    """Timing, limits and margins of a plan."""

    criterion: str = "ts"
    move_time: float = 1.5  # s, each move A -> B (and B -> A)
    rest_start: float = 0.2  # s at A before the first move
    rest_mid: float = 0.5  # s at B between the moves of a return trip
    rest_end: float = 0.6  # s at the end, for the controller to settle
    speed_bounds: tuple[float, float] = (0.04, 0.10)  # m/s, crossing speed |x'(t*)| (design section 9: ~0.08)
    speed_guess: float = 0.08  # m/s
    max_angle: float = math.radians(55.0)  # bound on the angle between x'(t*) and the locus normal
    min_ts_cos: float = 0.3  # |cos| of the angle between x'(t*) and t_s must exceed this
    type1_margin: float = 0.2  # min |sin(p_i - q_i1)| along the path
    degenerate_margin: float = 0.3  # min |A12 A22| / l_d along the path
    end_kappa_margin: float = 0.05  # |kappa| at start and goal
    optimise: bool = True
    max_iter: int = 250
    n_samples: int = 160  # samples per move in the optimiser's cost
    eps_sing: float | None = None  # eq. (9) band; None: ctrl.eps_sing of the parameter set
    tau_max: float | None = None  # None: ctrl.tau_max of the parameter set


# ---------------------------------------------------------------------------------------------- geometry

def pose_kappa(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> float:
    """kappa at pose x in the given working modes (raises kinematics.UnreachableError)."""
    x = np.asarray(x, dtype=float)
    return kin.kappa(p, kin.igm(p, x, working_modes), x)


def pose_margins(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> tuple[float, float, float]:
    """(kappa, Type 1 measure min_i |sin(p_i - q_i1)|, degenerate measure |A12 A22| / min l_d) at pose x."""
    x = np.asarray(x, dtype=float)
    qa = kin.igm(p, x, working_modes)
    s1, s2 = kin.leg_type1_measures(p, qa, x)
    e1, e2 = kin.elbows(p, qa)
    return (kin.kappa(p, qa, x), min(abs(s1), abs(s2)),
            float(np.hypot(*(e2 - e1))) / min(p.leg1.ld, p.leg2.ld))


def locus_normal(p: FiveBarParams, x: Vec, working_modes: tuple[int, int], h: float = 1e-7) -> Vec:
    """grad_x kappa (central differences): normal to the Type 2 locus, pointing to assembly mode +1."""
    x = np.asarray(x, dtype=float)
    g = np.empty(2)
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        g[i] = (pose_kappa(p, x + e, working_modes) - pose_kappa(p, x - e, working_modes)) / (2 * h)
    return g


def project_to_locus(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> Vec:
    """The point of the Type 2 locus nearest x (Newton steps along grad kappa), to rounding."""
    x = np.asarray(x, dtype=float).copy()
    for _ in range(30):
        k = pose_kappa(p, x, working_modes)
        g = locus_normal(p, x, working_modes)
        step = k * g / float(g @ g)
        x -= step
        if float(np.hypot(*step)) < 1e-16:
            break
    return x


def crossings_on_segment(p: FiveBarParams, a: Vec, b: Vec, working_modes: tuple[int, int],
                         n: int = 400) -> list[Vec]:
    """Points where the straight segment a-b meets kappa = 0 (Type 2 or degenerate), in order from a."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    def k(s: float) -> float:
        return pose_kappa(p, a + s * (b - a), working_modes)
    ss = np.linspace(0.0, 1.0, n + 1)
    ks = [k(s) for s in ss]  # a and b are checked reachable before; the segment may still leave the workspace
    out = []
    for i in range(n):
        if ks[i] == 0.0:
            out.append(a + ss[i] * (b - a))
        elif ks[i] * ks[i + 1] < 0:
            s = optimize.brentq(k, ss[i], ss[i + 1], xtol=1e-15)
            out.append(a + s * (b - a))
    return out


# ---------------------------------------------------------------------------------------------- trajectory

@dataclass(frozen=True)
class Segment:
    """x(t) on [t0, t0 + T]: a polynomial per coordinate in the Legendre basis of tau = 2 (t - t0)/T - 1."""

    t0: float
    T: float
    coef: Vec  # (2, n): Legendre coefficients of x and y

    def eval(self, t: Vec, order: int = 0) -> Vec:
        """d^order x / dt^order at times t (array), shape (len(t), 2)."""
        tau = 2.0 * (np.asarray(t, float) - self.t0) / self.T - 1.0
        out = np.empty((tau.size, 2))
        for i in range(2):
            c = L.legder(self.coef[i], order) if order else self.coef[i]
            out[:, i] = L.legval(tau, c) * (2.0 / self.T) ** order if len(c) else 0.0
        return out


@dataclass(frozen=True)
class Crossing:
    """A planned Type 2 crossing: time, point S, velocity, and the assembly modes before and after."""

    t: float
    x: Vec
    v: Vec
    t_s: Vec
    normal: Vec  # unit normal of the locus at S (grad kappa, towards assembly mode +1)
    mode_before: int
    mode_after: int

    @property
    def speed(self) -> float:
        return float(np.hypot(*self.v))

    @property
    def speed_along_ts(self) -> float:
        return float(self.v @ self.t_s)


@dataclass(frozen=True)
class Trajectory:
    """A piecewise-polynomial x(t) with its planned crossings and the data of the plan."""

    segments: tuple[Segment, ...]
    crossings: tuple[Crossing, ...]
    params_name: str
    working_modes: tuple[int, int]
    criterion: str
    start: Vec
    goal: Vec
    initial_mode: int
    return_trip: bool = False

    @property
    def duration(self) -> float:
        s = self.segments[-1]
        return s.t0 + s.T

    def sample(self, t: Vec) -> tuple[Vec, Vec, Vec]:
        """x, x', x'' at times t (array; clipped to [0, duration]), each of shape (len(t), 2)."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        x, v, a = (np.empty((t.size, 2)) for _ in range(3))
        starts = np.array([s.t0 for s in self.segments])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.segments) - 1)
        for j, seg in enumerate(self.segments):
            m = idx == j
            if m.any():
                x[m], v[m], a[m] = seg.eval(t[m], 0), seg.eval(t[m], 1), seg.eval(t[m], 2)
        return x, v, a

    def grid(self, dt: float) -> tuple[Vec, Vec, Vec, Vec]:
        """t, x, x', x'' on the uniform grid 0, dt, ..., duration."""
        n = int(round(self.duration / dt))
        t = np.arange(n + 1) * dt
        return (t, *self.sample(t))


# ---------------------------------------------------------------------------------------------- one move

def _basis_rows(seg_t0: float, T: float, n: int, t: float, order: int) -> Vec:
    """Row r with d^order/dt^order sum_k c_k P_k(tau(t)) = r @ c."""
    tau = 2.0 * (t - seg_t0) / T - 1.0
    r = np.empty(n)
    for k in range(n):
        e = np.zeros(n)
        e[k] = 1.0
        c = L.legder(e, order) if order else e
        r[k] = L.legval(tau, c) if len(c) else 0.0
    return r * (2.0 / T) ** order


def _jerk_gram(T: float, n: int) -> Vec:
    """H with c^T H c = int_0^T (x''')^2 dt for one coordinate."""
    tau, w = L.leggauss(n + 2)
    V = np.empty((tau.size, n))
    for k in range(n):
        e = np.zeros(n)
        e[k] = 1.0
        V[:, k] = L.legval(tau, L.legder(e, 3)) if n > 3 else 0.0
    s = (2.0 / T) ** 3
    return (V.T * w) @ V * s * s * (T / 2.0)


@dataclass(frozen=True)
class CrossingSpec:
    """Where and how a move crosses: time t (absolute), point S, velocity v."""

    t: float
    x: Vec
    v: Vec


def solve_move(p: FiveBarParams, a: Vec, b: Vec, t0: float, T: float, specs: Sequence[CrossingSpec],
               criterion: str, working_modes: tuple[int, int], degree: int | None = None) -> Segment:
    """The least-jerk polynomial move a -> b (rest to rest, C3 ends) through the crossings, criterion exact."""
    if criterion not in CRITERIA:
        raise PlanningError(f"criterion '{criterion}' unknown (choose one of {', '.join(CRITERIA)})")
    m = len(specs)
    n = (degree if degree is not None else 11 + 3 * m) + 1
    rows: list[Vec] = []
    rhs: list[float] = []
    z = np.zeros(n)

    def add(rx: Vec, ry: Vec, value: float) -> None:
        rows.append(np.concatenate((rx, ry)))
        rhs.append(value)

    for t, pos in ((t0, a), (t0 + T, b)):
        for order in range(4):
            r = _basis_rows(t0, T, n, t, order)
            add(r, z, pos[0] if order == 0 else 0.0)
            add(z, r, pos[1] if order == 0 else 0.0)
    for sp in specs:
        r0, r1, r2 = (_basis_rows(t0, T, n, sp.t, k) for k in range(3))
        add(r0, z, sp.x[0]); add(z, r0, sp.x[1])
        add(r1, z, sp.v[0]); add(z, r1, sp.v[1])
        if criterion == "none":
            continue
        aff = dyn.wbd_affine(p, dyn.State.from_pose(p, sp.x, sp.v, working_modes))
        ts = kin.t_s(aff.Ar)
        # w_d = W_d x'' + w_d0 with x'' = (r2 @ cx, r2 @ cy)
        eqs = [ts] if criterion == "ts" else [np.array([1.0, 0.0]), np.array([0.0, 1.0])]
        for e in eqs:
            g = e @ aff.Wd
            scale = float(np.hypot(*g))
            if scale < 1e-12:
                raise PlanningError("criterion: t_s^T W_d vanishes at the crossing; the acceleration "
                                    "cannot enforce it")
            add(g[0] * r2 / scale, g[1] * r2 / scale, -float(e @ aff.wd0) / scale)
    C = np.array(rows)
    d = np.array(rhs)
    H1 = _jerk_gram(T, n)
    H = np.zeros((2 * n, 2 * n))
    H[:n, :n] = H[n:, n:] = H1
    # KKT of min c^T H c subject to C c = d
    k = C.shape[0]
    K = np.zeros((2 * n + k, 2 * n + k))
    K[:2 * n, :2 * n] = 2 * H
    K[:2 * n, 2 * n:] = C.T
    K[2 * n:, :2 * n] = C
    sol = np.linalg.solve(K, np.concatenate((np.zeros(2 * n), d)))
    c = sol[:2 * n]
    # one refinement step on the constraints, so they hold to rounding
    c = c + np.linalg.lstsq(C, d - C @ c, rcond=None)[0]
    return Segment(t0, T, np.vstack((c[:n], c[n:])))


def rest(x: Vec, t0: float, T: float) -> Segment:
    """Standing still at x for T seconds."""
    return Segment(t0, T, np.array([[x[0]], [x[1]]], dtype=float))


# ---------------------------------------------------------------------------------------------- evaluation

def feedforward_eq9(p: FiveBarParams, x: Vec, v: Vec, a: Vec, working_modes: tuple[int, int],
                    eps_sing: float) -> Vec:
    """Feed-forward torque of eq. (9) (with the projection band) along sampled x, x', x''; shape (N, 2)."""
    out = np.empty((len(x), 2))
    for i in range(len(x)):
        s = dyn.State.from_pose(p, x[i], v[i], working_modes)
        out[i] = dyn.idm_eq9(p, s, a[i], eps_sing).tau
    return out


def feedforward_eq4(p: FiveBarParams, x: Vec, v: Vec, a: Vec, working_modes: tuple[int, int]) -> Vec:
    """Feed-forward torque of eq. (4), tau = w_b - B^T A_r^-T w_d (nan where A_r is exactly singular)."""
    out = np.empty((len(x), 2))
    for i in range(len(x)):
        s = dyn.State.from_pose(p, x[i], v[i], working_modes)
        try:
            out[i] = dyn.idm_eq4(p, s, a[i])
        except np.linalg.LinAlgError:
            out[i] = np.nan
    return out


def path_measures(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> tuple[Vec, Vec, Vec]:
    """kappa, Type 1 measure and degenerate measure at each sampled pose (nan where unreachable)."""
    k, t1, dg = (np.full(len(x), np.nan) for _ in range(3))
    for i in range(len(x)):
        try:
            k[i], t1[i], dg[i] = pose_margins(p, x[i], working_modes)
        except kin.KinematicsError:
            pass
    return k, t1, dg


def sign_changes(k: Vec) -> int:
    """Number of sign changes of kappa along samples (exact zeros skipped)."""
    s = np.sign(k[np.isfinite(k) & (k != 0)])
    return int(np.count_nonzero(s[1:] != s[:-1]))


# ---------------------------------------------------------------------------------------------- planning

def _resolve(pset: ParameterSet | FiveBarParams | str, opts: PlanOptions) -> tuple[FiveBarParams, float, float, str]:
    if isinstance(pset, str):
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


def _check_pose(p: FiveBarParams, x: Vec, wm: tuple[int, int], what: str, opts: PlanOptions) -> int:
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
    if abs(k) < opts.end_kappa_margin:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) lies on the Type 2 locus (kappa = {k:.3g}); "
                            "a rest pose must be away from it")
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
    """The crossing point of the straight line a-b with the Type 2 locus."""
    try:
        pts = crossings_on_segment(p, a, b, wm)
    except kin.UnreachableError:
        raise PlanningError(f"no crossing possible between ({a[0]:g}, {a[1]:g}) and ({b[0]:g}, {b[1]:g}) in "
                            f"working modes {wm}: the straight line between them leaves the workspace; "
                            "give a --via point on the Type 2 locus") from None
    good = []
    for s in pts:
        _, t1, dg = pose_margins(p, s, wm)
        if dg >= opts.degenerate_margin and t1 >= opts.type1_margin:
            good.append(s)
    if len(pts) != 1 or len(good) != 1:
        raise PlanningError(f"no crossing possible between ({a[0]:g}, {a[1]:g}) and ({b[0]:g}, {b[1]:g}) in "
                            f"working modes {wm}: the straight line meets kappa = 0 {len(pts)} times, "
                            f"{len(good)} of them a usable Type 2 point (away from the degenerate case and "
                            "Type 1); give a --via point on the Type 2 locus")
    return good[0]


@dataclass
class _MovePlan:
    a: Vec
    b: Vec
    t0: float
    T: float
    points: list[Vec]
    modes: list[int]  # assembly mode before each crossing (and after the last: modes[-1] * -1)


def _move_from_params(p, mp: _MovePlan, theta: Vec, criterion: str, wm, opts: PlanOptions,
                      ) -> tuple[Segment, list[CrossingSpec]]:
    m = len(mp.points)
    th = theta.reshape(m, 3)
    specs = []
    for k, (S, mode) in enumerate(zip(mp.points, mp.modes)):
        frac, speed, ang = th[k]
        nrm = locus_normal(p, S, wm)
        nrm = nrm / float(np.hypot(*nrm))
        d_in = -mode * nrm  # from mode `mode` towards the other: kappa goes from sign(mode) to -sign(mode)
        perp = np.array([-d_in[1], d_in[0]])
        v = speed * (math.cos(ang) * d_in + math.sin(ang) * perp)
        specs.append(CrossingSpec(mp.t0 + frac * mp.T, S, v))
    return solve_move(p, mp.a, mp.b, mp.t0, mp.T, specs, criterion, wm), specs


def _move_cost(p, mp: _MovePlan, seg: Segment, specs, wm, opts: PlanOptions, tau_max: float, eps: float,
               n_samples: int) -> tuple[float, dict]:
    """Peak eq. (9) torque / tau_max plus penalties; and the measures behind it."""
    t = np.linspace(mp.t0, mp.t0 + mp.T, n_samples)
    x, v, a = seg.eval(t, 0), seg.eval(t, 1), seg.eval(t, 2)
    k, t1, dg = path_measures(p, x, wm)
    info = {"unreachable": int(np.count_nonzero(~np.isfinite(k)))}
    if info["unreachable"]:
        return 1e3 + info["unreachable"], info
    info["sign_changes"] = sign_changes(k)
    info["type1"] = float(np.min(t1))
    info["degenerate"] = float(np.min(dg))
    # the crossings' own transversality along t_s
    cos_ts = []
    for sp in specs:
        ts = kin.t_s(kin.A_r(p, kin.igm(p, sp.x, wm), sp.x))
        cos_ts.append(abs(float(ts @ sp.v)) / float(np.hypot(*sp.v)))
    info["cos_ts"] = min(cos_ts) if cos_ts else 1.0
    tau = feedforward_eq9(p, x, v, a, wm, eps)
    info["peak_tau"] = float(np.max(np.abs(tau)))
    cost = info["peak_tau"] / tau_max
    pen = 0.0
    if info["sign_changes"] != len(mp.points):
        pen += 10.0 + abs(info["sign_changes"] - len(mp.points))
    pen += 10.0 * max(0.0, opts.type1_margin - info["type1"]) / opts.type1_margin
    pen += 10.0 * max(0.0, opts.degenerate_margin - info["degenerate"]) / opts.degenerate_margin
    pen += 10.0 * max(0.0, opts.min_ts_cos - info["cos_ts"])
    info["penalty"] = pen
    return cost + pen, info


def _plan_move(p, mp: _MovePlan, criterion: str, wm, opts: PlanOptions, tau_max: float, eps: float
               ) -> tuple[Segment, list[CrossingSpec], dict]:
    m = len(mp.points)
    # initial crossing times: proportional to the distance along the polyline a -> S_1 -> ... -> b
    pts = [mp.a, *mp.points, mp.b]
    dist = np.cumsum([0.0] + [float(np.hypot(*(pts[i + 1] - pts[i]))) for i in range(len(pts) - 1)])
    fr = dist[1:-1] / dist[-1]
    # a rest-to-rest min-jerk profile covers distance fraction s in time fraction tau with
    # s = 10 tau^3 - 15 tau^4 + 6 tau^5; invert for the initial guess
    fr = np.array([optimize.brentq(lambda u, f=f: 10 * u**3 - 15 * u**4 + 6 * u**5 - f, 0, 1) for f in fr])
    x0 = np.column_stack((fr, np.full(m, opts.speed_guess), np.zeros(m))).ravel()
    lo = np.tile([0.1, opts.speed_bounds[0], -opts.max_angle], m)
    hi = np.tile([0.9, opts.speed_bounds[1], opts.max_angle], m)

    def cost(theta: Vec) -> float:
        th = np.clip(theta, lo, hi)
        fr_ = th.reshape(m, 3)[:, 0]
        if m > 1 and np.any(np.diff(fr_) < 0.05):
            return 1e3
        try:
            seg, specs = _move_from_params(p, mp, th, criterion, wm, opts)
            return _move_cost(p, mp, seg, specs, wm, opts, tau_max, eps, opts.n_samples)[0]
        except (kin.KinematicsError, np.linalg.LinAlgError, PlanningError):
            return 1e3

    theta = x0
    if opts.optimise:
        res = optimize.minimize(cost, x0, method="Nelder-Mead", bounds=list(zip(lo, hi)),
                                options={"maxiter": opts.max_iter, "xatol": 1e-4, "fatol": 1e-5,
                                         "initial_simplex": _simplex(x0, lo, hi)})
        if res.fun <= cost(x0):
            theta = np.clip(res.x, lo, hi)
    seg, specs = _move_from_params(p, mp, theta, criterion, wm, opts)
    _, info = _move_cost(p, mp, seg, specs, wm, opts, tau_max, eps, 4 * opts.n_samples)
    return seg, specs, info


def _simplex(x0: Vec, lo: Vec, hi: Vec) -> Vec:
    """A Nelder-Mead start simplex with steps of a fifth of each bound's width."""
    n = x0.size
    S = np.tile(x0, (n + 1, 1))
    for i in range(n):
        step = 0.2 * (hi[i] - lo[i])
        S[i + 1, i] = x0[i] + step if x0[i] + step <= hi[i] else x0[i] - step
    return S


def plan(pset: ParameterSet | FiveBarParams | str, start: Sequence[float], goal: Sequence[float],
         working_modes: tuple[int, int] = DEFAULT_WORKING_MODES, via: Iterable[Sequence[float]] | None = None,
         return_trip: bool = False, options: PlanOptions | None = None,
         via_back: Iterable[Sequence[float]] | None = None, **overrides) -> Trajectory:
    """Plan start -> goal (-> start) crossing the Type 2 locus at the via points (or where the line meets it).

    The way back crosses at ``via_back`` if given, else at the same points in reverse order.

    The criterion of ``options.criterion`` holds exactly at every crossing; the crossing times, speeds and
    directions minimise the peak eq. (9) torque. PlanningError says which request cannot be met and why.
    """
    opts = replace(options or PlanOptions(), **overrides)
    if opts.criterion not in CRITERIA:
        raise PlanningError(f"criterion '{opts.criterion}' unknown (choose one of {', '.join(CRITERIA)})")
    p, tau_max, eps, name = _resolve(pset, opts)
    wm = tuple(int(w) for w in working_modes)
    if any(w not in (1, -1) for w in wm):
        raise PlanningError(f"working modes {wm} must be +1 or -1 each")
    a = np.asarray(start, float)
    b = np.asarray(goal, float)
    mode_a = _check_pose(p, a, wm, "start", opts)
    mode_b = _check_pose(p, b, wm, "goal", opts)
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
    back_points = points[::-1]
    if via_back:
        if not return_trip:
            raise PlanningError("via_back (crossing points of the way back) needs a return trip")
        back_points = [_via_point(p, s, wm, opts) for s in via_back]
        if mode_b * (-1) ** len(back_points) != mode_a:
            raise PlanningError(
                f"{len(back_points)} crossing(s) on the way back cannot lead from assembly mode {mode_b:+d} at "
                f"the goal to {mode_a:+d} at the start: the number must be {'odd' if mode_a != mode_b else 'even'}")

    segments: list[Segment] = []
    crossings: list[Crossing] = []
    t = 0.0
    if opts.rest_start > 0:
        segments.append(rest(a, t, opts.rest_start))
        t += opts.rest_start
    moves = [(a, b, points, modes)]
    if return_trip:
        back_modes = [mode_b * (-1) ** k for k in range(len(back_points))]
        moves.append((b, a, back_points, back_modes))
    for j, (ma, mb, pts, mds) in enumerate(moves):
        mp = _MovePlan(ma, mb, t, opts.move_time, list(pts), list(mds))
        seg, specs, info = _plan_move(p, mp, opts.criterion, wm, opts, tau_max, eps)
        _raise_if_bad(info, mp, wm, opts, tau_max)
        segments.append(seg)
        for sp, md in zip(specs, mds):
            ar = kin.A_r(p, kin.igm(p, sp.x, wm), sp.x)
            nrm = locus_normal(p, sp.x, wm)
            crossings.append(Crossing(sp.t, sp.x, sp.v, kin.t_s(ar), nrm / float(np.hypot(*nrm)), md, -md))
        t += opts.move_time
        rest_T = opts.rest_mid if (return_trip and j == 0) else opts.rest_end
        if rest_T > 0:
            segments.append(rest(mb, t, rest_T))
            t += rest_T
    return Trajectory(tuple(segments), tuple(crossings), name, wm, opts.criterion, a, b, mode_a, return_trip)


def _raise_if_bad(info: dict, mp: _MovePlan, wm, opts: PlanOptions, tau_max: float) -> None:
    where = f"move ({mp.a[0]:g}, {mp.a[1]:g}) -> ({mp.b[0]:g}, {mp.b[1]:g})"
    if info.get("unreachable"):
        raise PlanningError(f"{where}: no path through the crossing point(s) stays in the workspace of "
                            f"working modes {wm}")
    if info["sign_changes"] != len(mp.points):
        raise PlanningError(f"{where}: the best path found crosses the Type 2 locus {info['sign_changes']} "
                            f"times instead of {len(mp.points)}; choose other crossing points")
    if info["type1"] < opts.type1_margin:
        raise PlanningError(f"{where}: the path comes within |sin(p_i - q_i1)| = {info['type1']:.3g} of a "
                            f"Type 1 singularity (margin {opts.type1_margin:g})")
    if info["degenerate"] < opts.degenerate_margin:
        raise PlanningError(f"{where}: the path comes within {info['degenerate']:.3g} l_d of the degenerate "
                            f"case (margin {opts.degenerate_margin:g})")
    if info["cos_ts"] < opts.min_ts_cos:
        raise PlanningError(f"{where}: the crossing velocity is nearly orthogonal to t_s")
    if info["peak_tau"] > tau_max:
        raise PlanningError(f"{where}: peak feed-forward torque {info['peak_tau']:.3g} N m exceeds tau_max = "
                            f"{tau_max:g} N m; lengthen move_time")


@functools.lru_cache(maxsize=4)
def default_trajectory(criterion: str = "ts") -> Trajectory:
    """The shipped demonstration: dextar_like, elbows out, A -> B -> A crossing the locus twice (cached)."""
    return plan("dextar_like", DEFAULT_START, DEFAULT_GOAL, DEFAULT_WORKING_MODES, return_trip=True,
                criterion=criterion)


__all__ = ["PlanningError", "PlanOptions", "Segment", "Crossing", "Trajectory", "CrossingSpec", "plan",
           "solve_move", "default_trajectory", "feedforward_eq9", "feedforward_eq4", "path_measures",
           "pose_kappa", "pose_margins", "locus_normal", "project_to_locus", "crossings_on_segment",
           "sign_changes", "DEFAULT_WORKING_MODES", "DEFAULT_START", "DEFAULT_GOAL", "CRITERIA"]
