"""Workspace and singularity loci of the five-bar (design section 3), as curves the planner and plots use.

- Reachable workspace: the intersection of the two legs' annuli |x - A_i1| in [|l_ip - l_id|, l_ip + l_id].
  It is the same for the four working modes (inside an annulus each leg has both elbow solutions).
- Type 1 boundary: the annuli's circles (a leg stretched or folded, sin(p_i - q_i1) = 0).
- Type 2 locus for a pair of working modes: distal links aligned with the end effector between the elbows,
  p2 = p1 + pi, i.e. |A22 - A12| = l1d + l2d; and, when l1d != l2d, the folded alignment p2 = p1 with
  |A22 - A12| = |l1d - l2d|. Both are curves in qa-space; we parametrise them by q11, solve q21 from the
  circle (A21, l2p) meeting the circle (A12, L), map to x on the distal line, and keep the points whose
  working modes are the requested ones. Every traced point has kappa = 0 to rounding.
- Degenerate configurations (only when l1d = l2d): the elbows coincide, A12 = A22 = E, at the (at most two)
  intersections of the circles (A11, l1p), (A21, l2p); kappa = 0 there too (p1 = p2) and the end effector
  can be anywhere on the circle (E, l1d): those arcs (restricted to the working modes) are kept apart from
  the Type 2 locus, which the planner must cross only away from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray

WORKING_MODES: tuple[tuple[int, int], ...] = ((1, 1), (1, -1), (-1, 1), (-1, -1))
EDGE_TOL = 1e-6  # m: how close the traced Type 2 curves end to the Type 1 points where they stop


# ---------------------------------------------------------------------------------------------- reach and Type 1

def annuli(p: FiveBarParams) -> list[tuple[Vec, float, float]]:
    """(centre A_i1, inner radius |l_ip - l_id|, outer radius l_ip + l_id) per leg: the Type 1 boundary."""
    a11, a21 = kin.base_points(p)
    return [(a, abs(leg.lp - leg.ld), leg.lp + leg.ld) for a, leg in ((a11, p.leg1), (a21, p.leg2))]


def type1_margin(p: FiveBarParams, x: Vec, working_modes: tuple[int, int] | None = None) -> float:
    """Signed distance [m] from x to the nearest Type 1 circle: > 0 inside the reachable workspace.

    The Type 1 boundary does not depend on the working modes (the argument is accepted for symmetry with
    the other per-mode functions). Works on arrays of points (..., 2) too.
    """
    x = np.asarray(x, dtype=float)
    m = None
    for a, rin, rout in annuli(p):
        r = np.hypot(x[..., 0] - a[0], x[..., 1] - a[1])
        mi = np.minimum(r - rin, rout - r)
        m = mi if m is None else np.minimum(m, mi)
    return float(m) if np.ndim(m) == 0 else m


def is_reachable(p: FiveBarParams, x: Vec) -> bool | Vec:
    """x lies in both legs' annuli (boundary included). Works on arrays of points (..., 2)."""
    m = type1_margin(p, x)
    return bool(m >= 0.0) if np.ndim(m) == 0 else m >= 0.0


def type1_measure(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> float:
    """min_i |sin(p_i - q_i1)| at pose x in the working modes (0 at Type 1; TYPE1_TOL in kinematics)."""
    qa = kin.igm(p, x, working_modes)
    return min(abs(s) for s in kin.leg_type1_measures(p, qa, x))


# ---------------------------------------------------------------------------------------------- vectorised IGM / kappa

def igm_grid(p: FiveBarParams, X: Vec, Y: Vec, working_modes: tuple[int, int]) -> tuple[Vec, Vec, Vec]:
    """Vectorised IGM: (q11, q21, reachable mask) on arrays of poses; NaN where unreachable."""
    out = []
    ok = np.ones(np.shape(X), dtype=bool)
    for a, leg, mode in zip(kin.base_points(p), p.legs, working_modes):
        rx, ry = X - a[0], Y - a[1]
        rho = np.hypot(rx, ry)
        with np.errstate(divide="ignore", invalid="ignore"):
            cb = (rho * rho + leg.lp ** 2 - leg.ld ** 2) / (2.0 * leg.lp * rho)
        good = np.isfinite(cb) & (np.abs(cb) <= 1.0)
        ok &= good
        q = np.arctan2(ry, rx) - mode * np.arccos(np.clip(cb, -1.0, 1.0))
        out.append(np.where(good, q, np.nan))
    return out[0], out[1], ok


def kappa_grid(p: FiveBarParams, X: Vec, Y: Vec, working_modes: tuple[int, int]) -> Vec:
    """kappa = sin(p2 - p1) on arrays of poses for the working modes; NaN outside the workspace."""
    q11, q21, ok = igm_grid(p, X, Y, working_modes)
    (a11, a21) = kin.base_points(p)
    p1 = np.arctan2(Y - (a11[1] + p.leg1.lp * np.sin(q11)), X - (a11[0] + p.leg1.lp * np.cos(q11)))
    p2 = np.arctan2(Y - (a21[1] + p.leg2.lp * np.sin(q21)), X - (a21[0] + p.leg2.lp * np.cos(q21)))
    return np.where(ok, np.sin(p2 - p1), np.nan)


def kappa_at(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> float:
    """kappa at pose x in the working modes (through the IGM)."""
    qa = kin.igm(p, x, working_modes)
    return kin.kappa(p, qa, np.asarray(x, dtype=float))


# ---------------------------------------------------------------------------------------------- Type 2 locus

def _aligned_points(p: FiveBarParams, q11: Vec, L: float, folded: bool, branch: int) -> tuple[Vec, Vec, Vec]:
    """Poses x (N,2), q21 (N,) and validity for configurations with |A22 - A12| = L on one q21 branch.

    folded=False: x between the elbows (p2 = p1 + pi); folded=True: both distal links point the same way
    (p2 = p1), x beyond the elbows.
    """
    a11, a21 = kin.base_points(p)
    l1p, l2p, l1d = p.leg1.lp, p.leg2.lp, p.leg1.ld
    e1 = np.column_stack((a11[0] + l1p * np.cos(q11), a11[1] + l1p * np.sin(q11)))
    dv = a21 - e1  # A21 - A12
    dist = np.hypot(dv[:, 0], dv[:, 1])
    # A22 on circle (A21, l2p) and on circle (A12, L): circle-circle intersection from A12
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (L * L - l2p * l2p + dist * dist) / (2.0 * dist)
        h2 = L * L - a * a
        valid = (dist > 0) & (h2 >= 0.0)
        h = np.sqrt(np.where(valid, h2, 0.0))
        eh = dv / dist[:, None]
    perp = np.column_stack((-eh[:, 1], eh[:, 0]))
    e2 = e1 + a[:, None] * eh + branch * h[:, None] * perp
    q21 = np.arctan2(e2[:, 1] - a21[1], e2[:, 0] - a21[0])
    w = (e2 - e1) / L  # unit vector A12 -> A22
    if folded:
        # x - A12 = l1d s w, x - A22 = l2d s w with l1d - l2d = L s... s = sign(l1d - l2d) * ... :
        # A22 - A12 = (l1d - l2d) u(p1)  =>  u(p1) = w sign(l1d - l2d)
        s = 1.0 if p.leg1.ld > p.leg2.ld else -1.0
        x = e1 + l1d * s * w
    else:
        x = e1 + l1d * w
    return x, q21, valid


def _leg_modes(p: FiveBarParams, q11: Vec, q21: Vec, x: Vec) -> tuple[Vec, Vec]:
    a11, a21 = kin.base_points(p)
    m = []
    for a, leg, q in ((a11, p.leg1, q11), (a21, p.leg2, q21)):
        ex, ey = a[0] + leg.lp * np.cos(q), a[1] + leg.lp * np.sin(q)
        # sign(sin(p_i - q_i1)) = sign(cross(u(q_i1), x - A_i2))
        m.append(np.sign(np.cos(q) * (x[:, 1] - ey) - np.sin(q) * (x[:, 0] - ex)))
    return m[0], m[1]


def _segments(valid: Vec) -> list[tuple[int, int]]:
    """Runs [i0, i1) of True in a circular boolean array (a run may wrap: i1 > len)."""
    n = len(valid)
    if valid.all():
        return [(0, n + 1)]  # closed curve: repeat the first point
    out = []
    start = int(np.argmin(valid))  # a False index: start scanning after it
    i = 0
    while i < n:
        j = (start + 1 + i) % n
        if valid[j]:
            k = i
            while k < n and valid[(start + 1 + k) % n]:
                k += 1
            out.append((start + 1 + i, start + 1 + k))
            i = k
        else:
            i += 1
    return out


def _keep(p: FiveBarParams, th: Vec, L: float, folded: bool, branch: int,
          working_modes: tuple[int, int]) -> Vec:
    x, q21, valid = _aligned_points(p, th, L, folded, branch)
    m1, m2 = _leg_modes(p, th, q21, x)
    return valid & (m1 == working_modes[0]) & (m2 == working_modes[1])


def _bisect_edge(p: FiveBarParams, th_in: float, th_out: float, L: float, folded: bool, branch: int,
                 working_modes: tuple[int, int], tol: float = EDGE_TOL) -> float:
    """A q11 still on the curve within tol [m] of where it stops (between kept th_in and dropped th_out).

    The curve ends where a leg becomes Type 1 too; exactly there the IGM is ill-conditioned (or undefined,
    when x reaches a base joint), so the end point stays tol inside.
    """
    def pose(t: float) -> Vec:
        return _aligned_points(p, np.array([t]), L, folded, branch)[0][0]

    for _ in range(80):
        if np.hypot(*(pose(th_in) - pose(th_out))) < tol:
            break
        mid = 0.5 * (th_in + th_out)
        if _keep(p, np.array([mid]), L, folded, branch, working_modes)[0]:
            th_in = mid
        else:
            th_out = mid
    return th_in


def _trace(p: FiveBarParams, L: float, folded: bool, working_modes: tuple[int, int], n: int,
           max_step: float) -> list[Vec]:
    q11 = np.linspace(-math.pi, math.pi, n, endpoint=False)
    dth = 2.0 * math.pi / n
    curves = []
    for branch in (1, -1):
        keep = _keep(p, q11, L, folded, branch, working_modes)
        for i0, i1 in _segments(keep):
            th = q11[np.arange(i0, i1) % n] + 2.0 * math.pi * (np.arange(i0, i1) // n)
            if i1 - i0 <= n:  # an open curve: pull both ends onto the edge where it stops
                lo = _bisect_edge(p, th[0], th[0] - dth, L, folded, branch, working_modes)
                hi = _bisect_edge(p, th[-1], th[-1] + dth, L, folded, branch, working_modes)
                th = np.concatenate(([lo], th, [hi]))
            curves.append(_refine(p, th, L, folded, branch, working_modes, max_step))
    return [c for c in curves if len(c) >= 2]


def _refine(p: FiveBarParams, th: Vec, L: float, folded: bool, branch: int, working_modes: tuple[int, int],
            max_step: float) -> Vec:
    """Insert points (bisecting q11) wherever consecutive poses are farther apart than max_step."""
    for _ in range(40):
        x, _, _ = _aligned_points(p, th, L, folded, branch)
        step = np.hypot(*np.diff(x, axis=0).T)
        bad = np.nonzero(step > max_step)[0]
        if len(bad) == 0:
            break
        mids = 0.5 * (th[bad] + th[bad + 1])
        ok = _keep(p, mids, L, folded, branch, working_modes)
        if not ok.any():
            break
        th = np.sort(np.concatenate((th, mids[ok])))
    x, _, _ = _aligned_points(p, th, L, folded, branch)
    return x


def type2_locus(p: FiveBarParams, working_modes: tuple[int, int] = (1, 1), n: int = 2000,
                max_step: float = 5e-4) -> list[Vec]:
    """The Type 2 locus (kappa = 0, excluding the degenerate arcs) for the working modes, as ordered curves.

    Each curve is an (N, 2) array of poses, consecutive points at most max_step [m] apart (after refinement).
    """
    curves = _trace(p, p.leg1.ld + p.leg2.ld, False, working_modes, n, max_step)
    if abs(p.leg1.ld - p.leg2.ld) > kin.DEGENERATE_TOL * min(p.leg1.ld, p.leg2.ld):
        curves += _trace(p, abs(p.leg1.ld - p.leg2.ld), True, working_modes, n, max_step)
    return curves


@dataclass(frozen=True)
class DegenerateSet:
    """Coincident-elbow configurations: elbow point E, q = (q11, q21), and the arcs of x on circle (E, ld)."""

    elbow: Vec
    qa: Vec
    arcs: list[Vec]


def degenerate_configurations(p: FiveBarParams, working_modes: tuple[int, int] | None = None,
                              n: int = 720) -> list[DegenerateSet]:
    """The coincident-elbow points (only when l1d = l2d) and, for given working modes, the poses there."""
    l1, l2 = p.leg1.ld, p.leg2.ld
    if abs(l1 - l2) > kin.DEGENERATE_TOL * min(l1, l2):
        return []
    a11, a21 = kin.base_points(p)
    l1p, l2p = p.leg1.lp, p.leg2.lp
    d = p.d
    a = (l1p * l1p - l2p * l2p + d * d) / (2.0 * d)
    h2 = l1p * l1p - a * a
    if h2 < 0:
        return []
    out = []
    for s in ((1.0, -1.0) if h2 > 0 else (1.0,)):
        E = np.array([a11[0] + a, s * math.sqrt(h2)])
        qa = np.array([math.atan2(E[1] - a11[1], E[0] - a11[0]), math.atan2(E[1] - a21[1], E[0] - a21[0])])
        arcs: list[Vec] = []
        if working_modes is not None:
            ph = np.linspace(-math.pi, math.pi, n, endpoint=False)
            x = E + l1 * np.column_stack((np.cos(ph), np.sin(ph)))
            m1 = np.sign(np.sin(ph - qa[0]))
            m2 = np.sign(np.sin(ph - qa[1]))
            keep = (m1 == working_modes[0]) & (m2 == working_modes[1])
            for i0, i1 in _segments(keep):
                arcs.append(x[np.arange(i0, i1) % n])
        out.append(DegenerateSet(E, qa, arcs))
    return out


# ---------------------------------------------------------------------------------------------- measures

def reachable_area(p: FiveBarParams, n: int = 801) -> float:
    """Area [m^2] of the reachable workspace (both annuli), by a midpoint grid on its bounding box."""
    (xmin, xmax), (ymin, ymax) = bounding_box(p)
    xs = np.linspace(xmin, xmax, n)
    ys = np.linspace(ymin, ymax, n)
    dx, dy = xs[1] - xs[0], ys[1] - ys[0]
    xs, ys = xs + 0.5 * dx, ys + 0.5 * dy  # cell centres
    X, Y = np.meshgrid(xs[:-1], ys[:-1])
    m = type1_margin(p, np.stack((X, Y), axis=-1))
    return float(np.count_nonzero(m >= 0.0) * dx * dy)


def bounding_box(p: FiveBarParams) -> tuple[tuple[float, float], tuple[float, float]]:
    """Axis-aligned box containing the reachable workspace."""
    (a1, _, r1), (a2, _, r2) = annuli(p)
    xmin = max(a1[0] - r1, a2[0] - r2)
    xmax = min(a1[0] + r1, a2[0] + r2)
    r = min(r1, r2)
    return (xmin, xmax), (-r, r)


def curves_extent(curves: list[Vec]) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """((xmin, xmax), (ymin, ymax)) of a set of curves, None if empty."""
    if not curves:
        return None
    allp = np.vstack(curves)
    return (float(allp[:, 0].min()), float(allp[:, 0].max())), (float(allp[:, 1].min()), float(allp[:, 1].max()))


def curves_length(curves: list[Vec]) -> float:
    """Total arc length [m] of a set of curves."""
    return float(sum(np.hypot(*np.diff(c, axis=0).T).sum() for c in curves))


def distance_to_curves(x: Vec, curves: list[Vec]) -> float:
    """Distance [m] from x to the nearest point of polyline curves (e.g. the Type 2 locus)."""
    x = np.asarray(x, dtype=float)
    best = math.inf
    for c in curves:
        a, b = c[:-1], c[1:]
        ab = b - a
        L2 = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.einsum("ij,ij->i", x - a, ab) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
        proj = a + t[:, None] * ab
        best = min(best, float(np.min(np.hypot(*(proj - x).T))))
    return best


__all__ = ["WORKING_MODES", "annuli", "type1_margin", "is_reachable", "type1_measure", "igm_grid", "kappa_grid",
           "kappa_at", "type2_locus", "DegenerateSet", "degenerate_configurations", "reachable_area",
           "bounding_box", "curves_extent", "curves_length", "distance_to_curves"]
