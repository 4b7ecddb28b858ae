"""Where a pose stands with respect to the singularities, numerically (plant.kinematics): kappa, the Type 1 and
degenerate margins, the Type 2 locus' normal and nearest point, a segment's crossings, and the same along
sampled paths. The planner chooses its crossing points with these and the trajectory checker judges with them:
both sit above, so the checker shares only the plant's model with the planner."""

from __future__ import annotations

import numpy as np

from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray

DEFAULT_WORKING_MODES: tuple[int, int] = (-1, 1)  # "elbows out" for dextar_like (design section 3)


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
            from scipy import optimize  # here: importing the planner stays free of scipy.optimize
            s = optimize.brentq(k, ss[i], ss[i + 1], xtol=1e-15)
            out.append(a + s * (b - a))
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


__all__ = ["DEFAULT_WORKING_MODES", "pose_kappa", "pose_margins", "locus_normal", "project_to_locus",
           "crossings_on_segment", "path_measures", "sign_changes"]
