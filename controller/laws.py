"""Cartesian computed-torque laws of the controller FMU (Six et al. 2016, section 3), chosen by ``ctrl.law``.

All three laws share the outer loop and the model; they differ only in how eq. (1) is solved for tau:

    u   = x_d'' + Kd (x_d' - x') + Kp (x_d - x) + Ki xi                       (CTC outer loop, Fig. 2)
    w_b = Wb u + wb0,   w_u = w_d(u) = Wd u + wd0                              (eq. 10 with eq. 12 substituted,
                                                                                plant.dynamics.wbd_affine)
    0 paper      tau = w_b - B^T lambda,  A_r^T lambda = w_u - s(kappa) (t_s^T w_u) t_s
                 (projection of w_u into Im(A_r^T), eq. 6, blended by s = singular_weight; truncated
                 pseudo-inverse in the inner band = eq. (9)/(14); identical to plant.dynamics.solve_eq9)
    1 classic    tau = w_b - B^T A_r^-T w_u  (eq. 4 everywhere; det(A_r) guarded so tau is huge, never NaN)
    2 multimodel tau as the paper's with w_u replaced by (1 - s) w_u  (Pagis et al. 2015: w_d = 0 imposed
                 near the singularity; plant.dynamics.idm_multimodel)

then the torque limit: each component clipped to [-tau_max, tau_max] (see ``saturate``).

Port notes (C99): every formula here is closed-form 2x2 algebra; the SVD of A_r^T that solve_eq9 takes
with numpy is replaced by the closed-form eigen-decomposition of the symmetric G = A_r^T A_r
(``_sym2_eig``), and lambda is formed without the SVD's sign-ambiguous factors.
The only model call is wbd_affine (the shared five-bar core, fb_wbd_affine). The core's fb_solve_eq9 is
the same mathematics as ``solve_projected`` (agreement ~1e-15 relative), so the C port may call it for the
paper law and, with w_d scaled by (1 - s), for the multimodel law; the classic law needs the det(A_r)
guard below (DET_MIN_REL), which fb_idm_eq4 does not have. No iteration, no tolerance-dependent branch
other than the documented guards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from plant import dynamics as dyn
from plant.dynamics import singular_weight
from plant.params import FiveBarParams

Vec = np.ndarray

LAW_PAPER, LAW_CLASSIC, LAW_MULTIMODEL = 0, 1, 2
LAW_NAMES = {LAW_PAPER: "paper", LAW_CLASSIC: "classic", LAW_MULTIMODEL: "multimodel"}

# Classic law guard: |det(A_r)| is floored at DET_MIN_REL * l1d * l2d (i.e. |kappa| >= 1e-12), keeping its
# sign (+ at exactly 0). The torque is then ~1e12 times the criterion: huge but finite; saturation clips it.
DET_MIN_REL = 1e-12


@dataclass(frozen=True)
class LawResult:
    """The torque of one law before saturation and the paper's by-products."""

    tau: Vec  # [N m], before saturation
    lam: Vec  # Lagrange multipliers of eq. (1)
    criterion: float  # t_s^T w_u before projection [N] (eq. 5)
    weight: float  # projection weight s(kappa) in [0, 1]; > 0 means "projecting"
    t_s: Vec  # unit near-kernel direction of A_r
    kappa: float


# ----------------------------------------------------------------------------------------- 2x2 closed forms

def _sym2_eig(a: float, b: float, c: float) -> tuple[float, float, Vec]:
    """Eigenvalues (lmax, lmin) of [[a, b], [b, c]] and the unit eigenvector of lmin (closed form).

    Of the two candidate vectors (b, lmin - a) and (lmin - c, b) the longer one is taken (both are exact,
    the longer one is the better conditioned). At isotropy (b = 0, a = c) the direction is arbitrary: (0, 1).
    """
    m = 0.5 * (a + c)
    r = math.hypot(0.5 * (a - c), b)
    lmax, lmin = m + r, m - r
    v1x, v1y = b, lmin - a
    v2x, v2y = lmin - c, b
    n1, n2 = math.hypot(v1x, v1y), math.hypot(v2x, v2y)
    if n1 >= n2 and n1 > 0.0:
        v = np.array([v1x / n1, v1y / n1])
    elif n2 > 0.0:
        v = np.array([v2x / n2, v2y / n2])
    else:
        v = np.array([0.0, 1.0])
    return lmax, lmin, v


def t_s_closed_form(Ar: Vec) -> tuple[Vec, float]:
    """t_s (unit right singular vector of A_r of least singular value, sign as kinematics.t_s) and sigma_1^2.

    G = A_r^T A_r; t_s = eigenvector of G's least eigenvalue, oriented along +n(p1) = (-Ar[0,1], Ar[0,0]).
    """
    a = Ar[0, 0] * Ar[0, 0] + Ar[1, 0] * Ar[1, 0]
    b = Ar[0, 0] * Ar[0, 1] + Ar[1, 0] * Ar[1, 1]
    c = Ar[0, 1] * Ar[0, 1] + Ar[1, 1] * Ar[1, 1]
    lmax, _, ts = _sym2_eig(a, b, c)
    if ts[0] * (-Ar[0, 1]) + ts[1] * Ar[0, 0] < 0.0:
        ts = -ts
    return ts, lmax


def _solve_ArT(Ar: Vec, w: Vec, det_min: float) -> Vec:
    """lambda with A_r^T lambda = w by Cramer's rule, |det| floored at det_min (sign kept, + at 0)."""
    det = Ar[0, 0] * Ar[1, 1] - Ar[0, 1] * Ar[1, 0]
    if abs(det) < det_min:
        det = det_min if det >= 0.0 else -det_min
    # A_r^T = [[a00, a10], [a01, a11]]; inverse = [[a11, -a10], [-a01, a00]] / det
    return np.array([(Ar[1, 1] * w[0] - Ar[1, 0] * w[1]) / det,
                     (-Ar[0, 1] * w[0] + Ar[0, 0] * w[1]) / det])


# ----------------------------------------------------------------------------------------- the laws

def solve_projected(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float,
                    criterion_of: Vec | None = None) -> LawResult:
    """Eq. (9) with w_d projected into Im(A_r^T) over the band (closed form of plant.dynamics.solve_eq9).

    s = singular_weight(kappa, eps)                    (1 on |kappa| <= eps/2, C1 smoothstep to 0 at eps)
    crit = t_s^T w_d                                   (eq. 5; reported as ``criterion``)
    w_p  = w_d - s crit t_s                            (eq. 6: the part of w_d in Im(A_r^T) when s = 1)
    s < 1:  lambda = A_r^-T w_p                        (|kappa| > eps/2: A_r regular; eq. 4 when s = 0)
    s = 1:  lambda = (u1^T w_p / sigma1^2) A_r u1      (truncated pseudo-inverse: A_r^T = U S V^T,
                                                        u1 = t_s rotated +90 deg, sigma1^2 = lmax(A_r^T A_r))
    tau  = w_b - B^T lambda                            (eq. 1; B diagonal)
    """
    ts, sig1sq = t_s_closed_form(Ar)
    cw = w_d if criterion_of is None else criterion_of
    crit = float(ts[0] * cw[0] + ts[1] * cw[1])
    s = singular_weight(kappa, eps_sing)
    c_p = float(ts[0] * w_d[0] + ts[1] * w_d[1])
    wp = np.array([w_d[0] - s * c_p * ts[0], w_d[1] - s * c_p * ts[1]])
    if s < 1.0:
        lam = _solve_ArT(Ar, wp, DET_MIN_REL * _ld_product(Ar))  # guard inert: |kappa| > eps/2 here
    else:
        u1 = np.array([-ts[1], ts[0]])
        k = (u1[0] * wp[0] + u1[1] * wp[1]) / sig1sq
        lam = np.array([k * (Ar[0, 0] * u1[0] + Ar[0, 1] * u1[1]), k * (Ar[1, 0] * u1[0] + Ar[1, 1] * u1[1])])
    tau = np.array([w_b[0] - Bm[0, 0] * lam[0], w_b[1] - Bm[1, 1] * lam[1]])
    return LawResult(tau, lam, crit, s, ts, kappa)


def _ld_product(Ar: Vec) -> float:
    # |row_i of A_r| = l_id: the product normalises det(A_r) into kappa.
    return math.hypot(Ar[0, 0], Ar[0, 1]) * math.hypot(Ar[1, 0], Ar[1, 1])


def law_paper(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float) -> LawResult:
    """ctrl.law = 0: Six et al. 2016, eq. (9)/(14) with the projection of w_u into Im(A_r^T)."""
    return solve_projected(Ar, Bm, w_b, w_d, kappa, eps_sing)


def law_classic(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float) -> LawResult:
    """ctrl.law = 1: eq. (4) everywhere, tau = w_b - B^T A_r^-T w_d, with the det(A_r) guard."""
    ts, _ = t_s_closed_form(Ar)
    lam = _solve_ArT(Ar, w_d, DET_MIN_REL * _ld_product(Ar))
    tau = np.array([w_b[0] - Bm[0, 0] * lam[0], w_b[1] - Bm[1, 1] * lam[1]])
    return LawResult(tau, lam, float(ts @ w_d), 0.0, ts, kappa)


def law_multimodel(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float) -> LawResult:
    """ctrl.law = 2: Pagis et al. 2015, w_d -> (1 - s) w_d, i.e. w_d = 0 imposed in the inner band."""
    s = singular_weight(kappa, eps_sing)
    wd = np.array([(1.0 - s) * w_d[0], (1.0 - s) * w_d[1]])
    r = solve_projected(Ar, Bm, w_b, wd, kappa, eps_sing, criterion_of=w_d)
    return LawResult(r.tau, r.lam, r.criterion, s, r.t_s, kappa)


LAWS: dict[int, Callable[..., LawResult]] = {LAW_PAPER: law_paper, LAW_CLASSIC: law_classic,
                                             LAW_MULTIMODEL: law_multimodel}


def law_by_name(name: str | int) -> int:
    """The ctrl.law code of a law name ('paper', 'classic', 'multimodel') or code."""
    if isinstance(name, (int, np.integer)) and int(name) in LAW_NAMES:
        return int(name)
    for code, nm in LAW_NAMES.items():
        if nm == name:
            return code
    raise ValueError(f"ctrl.law = {name!r}: must be one of {', '.join(f'{k} ({v})' for k, v in LAW_NAMES.items())}")


# ----------------------------------------------------------------------------------------- outer loop, limits

def auxiliary_control(x_d: Vec, v_d: Vec, a_d: Vec, x: Vec, v: Vec, xi: Vec,
                      Kp: float, Kd: float, Ki: float) -> tuple[Vec, Vec, Vec]:
    """u = x_d'' + Kd e' + Kp e + Ki xi (Fig. 2), with e = x_d - x; returns (u, e, e')."""
    e = np.array([x_d[0] - x[0], x_d[1] - x[1]])
    de = np.array([v_d[0] - v[0], v_d[1] - v[1]])
    u = np.array([a_d[0] + Kd * de[0] + Kp * e[0] + Ki * xi[0],
                  a_d[1] + Kd * de[1] + Kp * e[1] + Ki * xi[1]])
    return u, e, de


def integrate_error(xi: Vec, e: Vec, res: LawResult, H: float, saturated: bool) -> Vec:
    """Anti-windup integral: xi += H (e - s (t_s^T e) t_s) unless the torque saturated.

    Two windup sources are cut: saturation (conditional integration, the step is skipped) and the
    singular band, where the projection removes the law's authority along t_s (the t_s part of e is not
    integrated, with the same weight s that blends the projection).
    """
    if saturated:
        return xi.copy()
    ce = res.weight * (res.t_s[0] * e[0] + res.t_s[1] * e[1])
    return np.array([xi[0] + H * (e[0] - ce * res.t_s[0]), xi[1] + H * (e[1] - ce * res.t_s[1])])


def saturate(tau: Vec, tau_max: float) -> tuple[Vec, bool]:
    """Clip each component to [-tau_max, tau_max]; True when any component was clipped.

    Per-component clipping (not vector scaling): each drive has its own limit, and when the classic law
    explodes in one component, scaling the vector would also kill the other, healthy, component.
    A non-finite component is not clipped here: the caller treats it as a fault (zero torque).
    """
    t0 = min(max(tau[0], -tau_max), tau_max)
    t1 = min(max(tau[1], -tau_max), tau_max)
    return np.array([t0, t1]), bool(t0 != tau[0] or t1 != tau[1])


def computed_torque(p: FiveBarParams, law: int, s: dyn.State, u: Vec, eps_sing: float) -> LawResult:
    """tau of law ``law`` for the auxiliary acceleration u at the (estimated) state s, before saturation."""
    a = dyn.wbd_affine(p, s)
    w_b = a.Wb @ u + a.wb0
    w_u = a.Wd @ u + a.wd0
    kappa = (a.Ar[0, 0] * a.Ar[1, 1] - a.Ar[0, 1] * a.Ar[1, 0]) / (p.leg1.ld * p.leg2.ld)
    return LAWS[law](a.Ar, a.B, w_b, w_u, kappa, eps_sing)


__all__ = ["LawResult", "LAW_PAPER", "LAW_CLASSIC", "LAW_MULTIMODEL", "LAW_NAMES", "LAWS", "law_by_name",
           "law_paper", "law_classic", "law_multimodel", "solve_projected", "t_s_closed_form",
           "auxiliary_control", "integrate_error", "saturate", "computed_torque"]
