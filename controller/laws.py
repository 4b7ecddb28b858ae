"""Computed-torque laws of the controller FMU (Six et al. 2016, section 3), chosen by ``ctrl.law``.

All laws share the outer loop and the model; 0-2 differ only in how eq. (1) is solved for tau, 3 in where its
feedback comes from:

    u   = x_d'' + Kd (x_d' - x') + Kp (x_d - x) + Ki xi                       (CTC outer loop, Fig. 2)
    w_b = Wb u + wb0,   w_u = w_d(u) = Wd u + wd0                              (eq. 10 with eq. 12 substituted,
                                                                                plant.dynamics.wbd_affine)
    0 paper      tau = w_b - B^T lambda,  A_r^T lambda = w_u - s(kappa) (t_s^T w_u) t_s
                 (projection of w_u into Im(A_r^T), eq. 6, blended by s = singular_weight; truncated
                 pseudo-inverse in the inner band = eq. (9)/(14): plant.dynamics.solve_eq9, the one Python
                 implementation; the C controller's is ctrl_solve_projected in fmu_src/controller/laws.c)
    1 classic    tau = w_b - B^T A_r^-T w_u  (eq. 4 everywhere; det(A_r) guarded so tau is huge, never NaN)
    2 multimodel tau as the paper's with w_u replaced by (1 - s) w_u  (Pagis et al. 2015: w_d = 0 imposed
                 near the singularity; plant.dynamics.idm_multimodel)
    3 joint      the paper's torque (0) for u = x_d'' + J_inv^+ (Kd e_q' + Kp e_q) + Ki xi: feedback on the
                 actuated-joint errors e_q = q_d - q (encoders, no forward kinematics), e_q' = J_inv (x_d' - x'),
                 mapped into Cartesian
                 space through the filtered pseudo-inverse of J_inv (``joint_errors``; docs/joint_space_ctc.md),
                 the model evaluated along the reference (ctrl.joint_model = 0) or at the estimate (1)
    4 lqr        tau = tau_ff - K(t) (x - x_d, x' - x_d'): tau_ff the paper's eq. (9) at the reference state with
                 u = x_d'' (no outer loop), K(t) the time-varying LQR gain schedule played beside the trajectory
                 (controller.lqr, docs/lqr_through_type2.md); Kp, Kd, Ki are not used

then the torque limit: each component clipped to [-tau_max, tau_max] (see ``saturate``).

Port notes (C99): every formula is closed-form 2x2 algebra (plant.dynamics.solve_eq9: the eigen-decomposition
of the symmetric G = A_r^T A_r in closed form, no SVD), ported in fmu_src/controller/laws.c. The only model
call is wbd_affine (the shared five-bar core, fb_wbd_affine). The classic law needs the det(A_r) guard below
(DET_MIN_REL), which fb_idm_eq4 does not have. No iteration, no tolerance-dependent branch other than the
documented guards.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from fivebar.controller.estimator_base import wrap_angle  # the estimators' angle wrap: encoders count turns, the IGM does not
from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.dynamics import singular_weight
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray

LAW_PAPER, LAW_CLASSIC, LAW_MULTIMODEL, LAW_JOINT, LAW_LQR = 0, 1, 2, 3, 4
# The one table of law names: every command, table and parameter check reads it.
LAW_NAMES = {LAW_PAPER: "paper", LAW_CLASSIC: "classic", LAW_MULTIMODEL: "multimodel", LAW_JOINT: "joint",
             LAW_LQR: "lqr"}
# ctrl.joint_model: where law 3 evaluates the model (docs/joint_space_ctc.md: both measured; the estimate is the
# default, it halved vertical_like's peak error)
JOINT_MODEL_REFERENCE, JOINT_MODEL_ESTIMATE = 0, 1

# Classic law guard: |det(A_r)| is floored at DET_MIN_REL * l1d * l2d (i.e. |kappa| >= 1e-12), keeping its
# sign (+ at exactly 0). The torque is then ~1e12 times the criterion: huge but finite; saturation clips it.
DET_MIN_REL = dyn.DET_MIN_REL


# The torque of one law before saturation and the paper's by-products (tau, lam, criterion = t_s^T w_u before
# projection, weight = s(kappa), t_s, kappa): plant.dynamics' result of eq. (9).
LawResult = dyn.IDMResult


# ----------------------------------------------------------------------------------------- the laws

def law_paper(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float) -> LawResult:
    """ctrl.law = 0: Six et al. 2016, eq. (9)/(14) with the projection of w_u into Im(A_r^T)."""
    return dyn.solve_eq9(Ar, Bm, w_b, w_d, kappa, eps_sing)


def law_classic(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float) -> LawResult:
    """ctrl.law = 1: eq. (4) everywhere, tau = w_b - B^T A_r^-T w_d, with the det(A_r) guard."""
    ts, _ = dyn.t_s_closed_form(Ar)
    lam = dyn.solve_ArT(Ar, w_d, DET_MIN_REL * dyn.ld_product(Ar))
    tau = np.array([w_b[0] - Bm[0, 0] * lam[0], w_b[1] - Bm[1, 1] * lam[1]])
    return LawResult(tau, lam, float(ts @ w_d), 0.0, ts, kappa)


def law_multimodel(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float) -> LawResult:
    """ctrl.law = 2: Pagis et al. 2015, w_d -> (1 - s) w_d, i.e. w_d = 0 imposed in the inner band."""
    s = singular_weight(kappa, eps_sing)
    wd = np.array([(1.0 - s) * w_d[0], (1.0 - s) * w_d[1]])
    r = dyn.solve_eq9(Ar, Bm, w_b, wd, kappa, eps_sing, criterion_of=w_d)
    return LawResult(r.tau, r.lam, r.criterion, s, r.t_s, kappa)


# laws 3 and 4 solve eq. (9) with the projection exactly as law 0: they differ in their feedback (joint_errors;
# lqr_torque, which solves it for the feed-forward), not here
LAWS: dict[int, Callable[..., LawResult]] = {LAW_PAPER: law_paper, LAW_CLASSIC: law_classic,
                                             LAW_MULTIMODEL: law_multimodel, LAW_JOINT: law_paper, LAW_LQR: law_paper}


def singular_band(law: int, eps_sing: float, joint_eps_sing: float) -> float:
    """The |kappa| band of law ``law``'s projection (and of law 3's filtered pseudo-inverse): ctrl.joint_eps_sing
    for law 3, ctrl.eps_sing for the others (the paper law keeps its band). Law 3 has its own because under
    gravity it must push along t_s nearer the locus: vertical_like's peak error 0.80 mm at 0.05, 0.37 mm at 0.02
    (docs/joint_space_ctc.md); the C port is ctrl_singular_band."""
    return joint_eps_sing if law == LAW_JOINT else eps_sing


def law_by_name(name: str | int) -> int:
    """The ctrl.law code of a law name (LAW_NAMES: 'paper', 'classic', ...) or code."""
    if isinstance(name, (int, np.integer)) and int(name) in LAW_NAMES:
        return int(name)
    for code, nm in LAW_NAMES.items():
        if nm == name:
            return code
    raise ValueError(f"ctrl.law = {name!r}: must be one of {', '.join(f'{k} ({v})' for k, v in LAW_NAMES.items())}")


def describe() -> str:
    """'0 (paper), 1 (classic), ...': the allowed values of ctrl.law, for error messages."""
    return ", ".join(f"{k} ({v})" for k, v in LAW_NAMES.items())


# ----------------------------------------------------------------------------------------- law 3: joint feedback

def pinv_filtered(J: Vec, kappa: float, eps_sing: float, w: Vec) -> Vec:
    """dx with J dx = w, the component along J's weakest right singular vector v2 (-> t_s at the locus)
    removed with the projection's weight s(kappa): J^-1 w outside the band, the truncated pseudo-inverse
    v1 (u1^T w) / sigma1 inside it (|kappa| <= eps/2), a C1 blend between (continuous at both edges)."""
    a = J[0, 0] * J[0, 0] + J[1, 0] * J[1, 0]
    b = J[0, 0] * J[0, 1] + J[1, 0] * J[1, 1]
    c = J[0, 1] * J[0, 1] + J[1, 1] * J[1, 1]
    lmax, _, v2 = dyn._sym2_eig(a, b, c)  # eigen-pairs of J^T J: sigma_i^2 and the right singular vectors
    s = singular_weight(kappa, eps_sing)
    det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
    if s < 1.0 and det != 0.0:
        y = np.array([(J[1, 1] * w[0] - J[0, 1] * w[1]) / det, (-J[1, 0] * w[0] + J[0, 0] * w[1]) / det])
        k = s * (v2[0] * y[0] + v2[1] * y[1])
        return np.array([y[0] - k * v2[0], y[1] - k * v2[1]])
    # J^+ truncated = v1 sigma1^-1 u1^T with u1 = J v1 / sigma1: v1 (v1^T J^T w) / sigma1^2
    v1 = np.array([-v2[1], v2[0]])
    g = np.array([J[0, 0] * w[0] + J[1, 0] * w[1], J[0, 1] * w[0] + J[1, 1] * w[1]])
    k = (v1[0] * g[0] + v1[1] * g[1]) / lmax
    return np.array([k * v1[0], k * v1[1]])


def joint_errors(p: FiveBarParams, ref: dyn.State, q: Vec, v: Vec, model: dyn.State,
                 eps_sing: float) -> tuple[Vec, Vec]:
    """Law 3's feedback: the joint errors e_q = q_d - q and e_q' = J_inv (x_d' - x') mapped into Cartesian
    space through J_inv's filtered pseudo-inverse, J_inv at the model state; returns (J^+ e_q, J^+ e_q').

    ref: the reference as a state (q_d = IGM(x_d) in the planned working modes); q: the encoder angles
    (offsets removed): the position feedback needs no forward kinematics; v: the estimate's velocity (the
    encoders give none). Both rates go through the one J_inv: the difference of two Jacobians'
    products, q_d' - J_inv(x) x', carries a term ~ (dJ_inv/dx e) x' / kappa near the locus that doubled the
    peak error on vertical_like (docs/joint_space_ctc.md)."""
    e_q = np.array([wrap_angle(ref.qa[0] - q[0]), wrap_angle(ref.qa[1] - q[1])])
    J = kin.J_inv(p, model.qa, model.x)
    dv = np.array([ref.dx[0] - v[0], ref.dx[1] - v[1]])
    de_q = np.array([J[0, 0] * dv[0] + J[0, 1] * dv[1], J[1, 0] * dv[0] + J[1, 1] * dv[1]])
    Ar = kin.A_r(p, model.qa, model.x)
    kappa = (Ar[0, 0] * Ar[1, 1] - Ar[0, 1] * Ar[1, 0]) / (p.leg1.ld * p.leg2.ld)
    return pinv_filtered(J, kappa, eps_sing, e_q), pinv_filtered(J, kappa, eps_sing, de_q)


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


def lqr_torque(p: FiveBarParams, s_ref: dyn.State, a_d: Vec, x: Vec, v: Vec, K: Vec, kappa: float,
               eps_sing: float) -> LawResult:
    """ctrl.law = 4: tau = tau_ff - K (x - x_d, x' - x_d'), tau_ff = eq. (9) at the reference state s_ref with
    u = x_d''; K (8,) row-major 2x4 from the schedule; kappa that of the estimate (reported, not used)."""
    ff = computed_torque(p, LAW_PAPER, s_ref, a_d, eps_sing)
    d = (x[0] - s_ref.x[0], x[1] - s_ref.x[1], v[0] - s_ref.dx[0], v[1] - s_ref.dx[1])
    fb0 = ((K[0] * d[0] + K[1] * d[1]) + K[2] * d[2]) + K[3] * d[3]
    fb1 = ((K[4] * d[0] + K[5] * d[1]) + K[6] * d[2]) + K[7] * d[3]
    return LawResult(np.array([ff.tau[0] - fb0, ff.tau[1] - fb1]), ff.lam, ff.criterion, ff.weight, ff.t_s, kappa)


def computed_torque(p: FiveBarParams, law: int, s: dyn.State, u: Vec, eps_sing: float) -> LawResult:
    """tau of law ``law`` for the auxiliary acceleration u at the (estimated) state s, before saturation."""
    a = dyn.wbd_affine(p, s)
    w_b = a.Wb @ u + a.wb0
    w_u = a.Wd @ u + a.wd0
    kappa = (a.Ar[0, 0] * a.Ar[1, 1] - a.Ar[0, 1] * a.Ar[1, 0]) / (p.leg1.ld * p.leg2.ld)
    return LAWS[law](a.Ar, a.B, w_b, w_u, kappa, eps_sing)


__all__ = ["LawResult", "LAW_PAPER", "LAW_CLASSIC", "LAW_MULTIMODEL", "LAW_JOINT", "LAW_LQR", "LAW_NAMES", "LAWS",
           "JOINT_MODEL_REFERENCE", "JOINT_MODEL_ESTIMATE", "law_by_name", "describe", "singular_band",
           "law_paper", "law_classic", "law_multimodel", "pinv_filtered", "joint_errors", "lqr_torque",
           "auxiliary_control", "integrate_error", "saturate", "computed_torque"]
