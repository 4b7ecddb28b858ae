"""Pose estimators of the controller FMU: one small interface, chosen by (``est.method``, ``est.pose_source``).

Every estimator works in three calls per communication step, in this order (design section 7):

    update(meas)        measurements sampled at t_k  -> estimate (x, x') at t_k, kappa, assembly mode
    ... the law computes tau_k from the estimate ...
    predict(tau_k, H)   tau_k held over [t_k, t_k + H) -> prior for t_k + H (model-based estimators)

Implementations
---------------
``DGMEstimator`` (est.method = 0, est.pose_source = 0) -- the paper's section 4.2, with its "precautions" near
    the locus (issue 22, docs/dgm_near_locus.md):
    both DGM branches x+, x- = dgm(q_meas, +-1) (circle intersection; circles that miss by up to the calibration
    tolerance meet at their closest point, beyond it status 3);
    branch: outside the band (|kappa_prev| >= est.eps) the branch nearest the previous estimate x_{k-1};
    inside it the branch nearest the reference pose x_d(t_k) (the current one on a tie), the circles' miss
    learnt there (the least discriminant since entering the band, weighted to 0 at its edge); every change of
    branch logged with its reason;
    velocity: the slope now of the least-squares parabola through the last VEL_WINDOW = 10 poses (before the
    window is full: v_k = v_{k-1} + alpha ((x_k - x_{k-1}) / H - v_{k-1}), alpha = 1 - exp(-2 pi est.fc H));
    the joint rates are not used, because x' = J_inv^-1 qa' is exactly what is singular at kappa = 0. At 2^17
    counts/rev the DGM pose itself errs near kappa = 0: h = sqrt(l_d^2 - a^2) turns a joint error dq into a
    pose error ~ sqrt(l_d l_p dq) along t_s (0.6 mm for one count), which no filter on x repairs.

``EKFEstimator`` (est.method = 1) -- ours: an extended Kalman filter on X = (x, y, vx, vy):
    init:     X = (DGM(q_meas, mode0) [or x_meas], v_ref(t0)), P = diag(1e-4^2, 1e-4^2, 1e-3^2, 1e-3^2)
              (m, m/s), then one update with the first sample;
    predict:  a = x''(X, tau) from the model's forward dynamics in full coordinates (the index-1 DAE of
              design section 4, regular through Type 2) with the torque actually commanded (after saturation);
              the actuated joints' friction f(qa') (stiff at rest: H eig(df/dv) ~ -1.7 to -3.0 at H = 1 ms,
              where one explicit step is unstable) sub-stepped: N explicit velocity sub-steps h = H/N with
              |h A_f| <= 0.5, the rest of a frozen, x by the trapezoid rule, F the sub-steps' product
              (``EKFEstimator._propagate``; without friction X <- (x + H v + H^2/2 a, v + H a),
              F = [[I, H I], [0, I]]);
              P <- F P F^T + Q,  Q = sa^2 [[H^4/4 I, H^3/2 I], [H^3/2 I, H^2 I]]  (white acceleration error,
              sa = est.accel_std: model error, friction, payload);
    update (pose_source 0): z = q_meas, h(X) = IGM(x) (the fixed working modes), Hm = [J_inv(x), 0] (2x4),
              R = (D^2/12 + encoder.noise_std^2 + est.model_std^2) I, D = 2 pi / encoder.counts_per_rev;
              est.model_std is the joint-space uncertainty of the controller's own kinematic model
              (calibration: 0.1 mm on a 90 mm link is 1.1e-3 rad). Near kappa = 0 the IGM of a slightly wrong
              model cannot reproduce the readings, and with quantisation alone in R the filter would follow
              that bias along t_s, amplified like 1/kappa (the paper's section 4.2); with it, the model's
              prediction carries the estimate there;
    update (pose_source 1): z = (x_meas, y_meas), Hm = [I, 0], R = est.pose_std^2 I;
              r = z - h(X) (angles wrapped to (-pi, pi]), S = Hm P Hm^T + R (2x2, closed-form inverse),
              K = P Hm^T S^-1, X <- X + K r, P <- (I - K Hm) P (I - K Hm)^T + K R K^T (Joseph form),
              then P symmetrised; R gets a floor of 1e-18 rad^2 (ideal encoders) / (1e-9 m)^2 (exact pose).
    divergence: r^T S^-1 r (before the correction) > NIS_LIMIT for NIS_COUNT steps in a row -> status 4;
              an estimate outside the legs' reach (IGM fails) -> status 4.
    Why it crosses: at kappa = 0, J_inv t_s = 0, so the encoders say nothing about the motion along t_s
    (q = IGM(x) is the same for both assembly modes to first order). The filter's gain along t_s then
    drops by itself (Hm P Hm^T has no t_s part) and the model's prediction carries the estimate through;
    as soon as the robot leaves the locus the measurement regains authority. No branch is ever chosen
    from the measurement: the branch is where the model put the estimate, which is what a real crossing
    does. The assembly-mode decision is explicit: assembly_mode_est = sign(kappa(x_est)) with hysteresis
    est.hysteresis, and every change is logged with its time.

``FusedEstimator`` (est.method = 1, est.pose_source = 2, "fused"): the EKF above on the encoders, its state
    extended by the joint-space bias b of the controller's kinematic model (q = IGM(x) + b), plus the plant's
    delayed, low-rate external sensor (x_cam, y_cam, cam_valid, cam_age): a sample taken at t - cam_age
    corrects the state of its own time from a fixed history of FUSED_HISTORY steps, then the steps since are
    propagated again (stored torques, stored encoder readings); a Mahalanobis gate rejects outliers (counted,
    logged); between samples, through dropouts and through the crossing the encoders carry the pose (see the
    class).
``DGMEstimator(use_external=True)`` (est.method = 0, est.pose_source = 1, "external-fd"): x = x_meas;
    velocity by the filtered finite difference; assembly mode = sign(kappa(x_meas)) with hysteresis.
``EKFEstimator(use_external=True)`` (est.method = 1, est.pose_source = 1, "external"): the EKF above with
    the pose as its measurement (model-based velocity).

The EKF also checks every encoder sample for consistency (``joints_inconsistency``: the DGM circles must
meet within kinematics.DGM_CLAMP_TOL), so a broken encoder is a fault at once, not after NIS_COUNT steps.

Fault codes returned in ``Estimate.status`` (the controller's status, see python_controller):
    STATUS_OUT_OF_RANGE (2), STATUS_NO_ASSEMBLY (3), STATUS_DIVERGED (4).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray

STATUS_OK, STATUS_NONFINITE, STATUS_OUT_OF_RANGE, STATUS_NO_ASSEMBLY, STATUS_DIVERGED = 0, 1, 2, 3, 4

# EKF divergence: the normalised innovation squared r^T S^-1 r above NIS_LIMIT for NIS_COUNT steps in a row.
# (chi^2 with 2 dof: P(> 100) ~ 2e-22 for a consistent filter.)
NIS_LIMIT = 100.0
NIS_COUNT = 20



@dataclass(frozen=True)
class Measurement:
    """The controller's sensor inputs at one sample: encoders (q, q') and the external pose."""

    q: Vec  # (q11_meas, q21_meas) [rad]
    dq: Vec  # (dq11_meas, dq21_meas) [rad/s] (not used by the estimators here, see module doc)
    x_ext: Vec  # (x_meas, y_meas) [m]
    z_cam: Vec = (0.0, 0.0)  # (x_cam, y_cam) [m]: the delayed external sensor's latest sample (fused)
    cam_valid: int = 0  # 1: z_cam holds a sample, taken cam_age ago
    cam_age: float = 0.0  # s
    x_ref: Vec | None = None  # (x_d, y_d) [m]: the reference pose at the sample (the DGM's branch rule in the band)


@dataclass(frozen=True)
class Estimate:
    x: Vec
    v: Vec
    kappa: float
    assembly_mode: int
    status: int = STATUS_OK
    message: str = ""


def _wrap(a: float) -> float:
    """Angle to (-pi, pi]."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


def pose_kappa(p: FiveBarParams, x: Vec, wm: tuple[int, int]) -> tuple[Vec, float]:
    """(qa, kappa) of pose x in working modes wm (IGM, then kappa = det(A_r)/(l1d l2d))."""
    qa = kin.igm(p, x, wm)
    return qa, kin.kappa(p, qa, x)


def accel_from_torque(p: FiveBarParams, x: Vec, v: Vec, tau: Vec, wm: tuple[int, int]) -> Vec:
    """x'' of the model from (x, x') and tau: full coordinates by IGM + passive map, then the DAE's q''.

    x'' = l1p (n(q11) q11'' - u(q11) q11'^2) + l1d (n(p1) p1'' - u(p1) p1'^2) (leg 1's tip).
    """
    return accel_and_torque_gain(p, x, v, tau, wm)[0]


def accel_and_torque_gain(p: FiveBarParams, x: Vec, v: Vec, tau: Vec,
                          wm: tuple[int, int]) -> tuple[Vec, np.ndarray, np.ndarray]:
    """(x'', G, J_inv): the model's x'' (``accel_from_torque``), G = d x''/d tau and J_inv at x (qa' = J_inv x').

    x'' is affine in the actuated torques (the friction torques enter beside them), so each column of G is the
    difference of x'' for tau + e_i and tau, exact up to rounding.
    """
    x, v = kin.as_vector(x), kin.as_vector(v)
    qa = kin.igm(p, x, wm)
    Ji = kin.J_inv(p, qa, x)
    s = dyn.State(qa, x, Ji @ v, v)  # = dyn.State.from_pose, J_inv kept
    q, dq = s.full(p)
    fd = dyn.ForwardDynamics(p, True)
    qq, dqq = [float(c) for c in q], [float(c) for c in dq]
    l1p, l1d = p.leg1.lp, p.leg1.ld
    n0, u0, n1, u1 = kin.n(q[0]), kin.u(q[0]), kin.n(q[1]), kin.u(q[1])

    def tip(t1: float, t2: float) -> Vec:
        ddq = fd.accel(qq, dqq, t1, t2)
        return l1p * (n0 * ddq[0] - u0 * dq[0] ** 2) + l1d * (n1 * ddq[1] - u1 * dq[1] ** 2)

    t1, t2 = float(tau[0]), float(tau[1])
    a = tip(t1, t2)
    G = np.column_stack((tip(t1 + 1.0, t2) - a, tip(t1, t2 + 1.0) - a))
    return a, G, Ji


# The EKF's prediction sub-steps the model's friction (EKFEstimator._propagate): N = ceil(|H A_max| / this),
# A_max = G D_max J_inv the friction's largest rate (sech^2 = 1, at rest; |.| the row-sum norm), at most
# FRICTION_SUBSTEPS_MAX: each sub-step's explicit factor 1 + h eig(A_f) stays in [0.5, 1] (no sign flip).
FRICTION_SUBSTEP_BOUND = 0.5
FRICTION_SUBSTEPS_MAX = 64


# A miss of the DGM circles up to this is calibration, not a fault: 0.1 mm errors on the five lengths make the
# circles of a slightly wrong model miss by a few tenths of a millimetre near kappa = 0 (where they are tangent).
# An encoder that really slipped puts the elbows millimetres off.
ASSEMBLY_MISS_TOL = 1e-3  # m


def joints_inconsistency(p: FiveBarParams, q: Vec) -> str:
    """Why the joint readings q fit no assembly ('' when they do): the DGM circles miss by more than
    max(DGM_CLAMP_TOL l_d, ASSEMBLY_MISS_TOL), or the elbows coincide."""
    e1, e2 = kin.elbows(p, q)
    l1, l2 = p.leg1.ld, p.leg2.ld
    e = math.hypot(e2[0] - e1[0], e2[1] - e1[1])
    if e < kin.DEGENERATE_TOL * min(l1, l2):
        return f"q = ({q[0]:g}, {q[1]:g}): the elbows coincide"
    miss = max(e - (l1 + l2), abs(l1 - l2) - e)
    if miss > max(kin.DGM_CLAMP_TOL * min(l1, l2), ASSEMBLY_MISS_TOL):
        return (f"q = ({q[0]:g}, {q[1]:g}) puts the elbows {e:g} m apart: the distal links ({l1:g}, {l2:g} m) "
                "cannot meet")
    return ""


def innovation_nis(P: np.ndarray, r: Vec, Hm: np.ndarray, R: float) -> tuple[float, np.ndarray, np.ndarray]:
    """(r^T S^-1 r, S^-1, P Hm^T) with S = Hm P Hm^T + R I (2x2, inverse in closed form)."""
    PHt = P @ Hm.T  # 4x2
    S = Hm @ PHt
    S[0, 0] += R
    S[1, 1] += R
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    Sinv = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det
    return float(r @ Sinv @ r), Sinv, PHt


def correct(X: Vec, P: np.ndarray, r: Vec, Hm: np.ndarray, R: float) -> tuple[Vec, np.ndarray, float]:
    """The EKF correction (Joseph form, symmetrised) of (X, P) by the innovation r = z - h(X), Hm = dh/dX,
    measurement noise R I; returns (X+, P+, r^T S^-1 r before the correction)."""
    nis, Sinv, PHt = innovation_nis(P, r, Hm, R)
    K = PHt @ Sinv  # 4x2
    Xn = X + K @ r
    IKH = np.eye(len(X)) - K @ Hm
    Pn = IKH @ P @ IKH.T + R * (K @ K.T)
    return Xn, 0.5 * (Pn + Pn.T), nis


class PoseEstimator(ABC):
    """Interface: ``initialize`` at the first sample, then ``update`` / ``predict`` each step."""

    name = "base"

    def __init__(self, p: FiveBarParams, working_modes: tuple[int, int], hysteresis: float = 0.01,
                 log: Callable[[str], None] | None = None):
        self.p = p
        self.wm = (int(working_modes[0]), int(working_modes[1]))
        self.hysteresis = hysteresis
        self.log = log or (lambda msg: None)
        self.mode = 0
        self.t = 0.0

    @abstractmethod
    def initialize(self, t: float, meas: Measurement, v0: Vec, assembly_mode: int) -> Estimate:
        """The first estimate, from the first sample."""

    @abstractmethod
    def update(self, t: float, meas: Measurement) -> Estimate:
        """Correct with the sample at t."""

    @abstractmethod
    def predict(self, tau: Vec, H: float) -> None:
        """The prior for t + H from the torque actually applied."""

    def _decide_mode(self, t: float, kappa: float) -> int:
        """Assembly-mode decision: sign(kappa_est), changed only once |kappa_est| > hysteresis; logged."""
        if self.mode == 0:
            self.mode = 1 if kappa >= 0.0 else -1
        elif kappa * self.mode < -self.hysteresis:
            old, self.mode = self.mode, -self.mode
            self.log(f"t = {t:.4f} s: {self.name}: assembly mode {old:+d} -> {self.mode:+d} "
                     f"(kappa_est = {kappa:+.4f})")
        return self.mode


def _initial_pose(p: FiveBarParams, meas: Measurement, assembly_mode: int, use_ext: bool) -> tuple[Vec, int, str]:
    if use_ext:
        return np.array(meas.x_ext, dtype=float), STATUS_OK, ""
    try:
        return kin.dgm(p, meas.q, assembly_mode).x, STATUS_OK, ""
    except kin.KinematicsError as exc:
        return np.zeros(2), STATUS_NO_ASSEMBLY, str(exc)


# The DGM estimate's velocity: the slope now of the least-squares parabola through the last VEL_WINDOW poses
# (10 ms at 1 kHz). The 50 Hz low-pass of the finite difference it replaces lags by ~3 ms, which on the slow
# crossings was enough to lose the crossing (docs/dgm_near_locus.md).
VEL_WINDOW = 10


def quadratic_slope(t: list[float], y: list[float]) -> float:
    """dy/dt at t[-1] of the least-squares parabola y = c0 + c1 u + c2 u^2, u = (t - t[-1]) / (t[-1] - t[0]):
    the 3x3 normal equations by Cramer's rule, sums from the oldest sample (the C port's order). 0 if singular."""
    span = t[-1] - t[0]
    if not span > 0.0:
        return 0.0
    S0 = S1 = S2 = S3 = S4 = T0 = T1 = T2 = 0.0
    for tk, yk in zip(t, y):
        u = (tk - t[-1]) / span
        u2 = u * u
        S0 += 1.0
        S1 += u
        S2 += u2
        S3 += u2 * u
        S4 += u2 * u2
        T0 += yk
        T1 += yk * u
        T2 += yk * u2
    det = S0 * (S2 * S4 - S3 * S3) - S1 * (S1 * S4 - S3 * S2) + S2 * (S1 * S3 - S2 * S2)
    if det == 0.0:
        return 0.0
    det1 = S0 * (T1 * S4 - S3 * T2) - T0 * (S1 * S4 - S3 * S2) + S2 * (S1 * T2 - T1 * S2)
    return det1 / det / span


def dgm_miss_tol(p: FiveBarParams) -> float:
    """How far the DGM circles may miss and still give a pose (the clamped closest point): the calibration
    tolerance of joints_inconsistency; beyond it the reading fits no branch (status 3)."""
    return max(kin.DGM_CLAMP_TOL * min(p.leg1.ld, p.leg2.ld), ASSEMBLY_MISS_TOL)


class DGMEstimator(PoseEstimator):
    """est.method = 0: the paper's DGM estimate of the encoders, its branch decided near the locus from the plan.

    Outside the band |kappa_{k-1}| >= est.eps the branch is the one nearest the previous estimate (continuity:
    an assembly-mode change is impossible there). Inside it, the branch nearest the reference pose x_d(t_k)
    (Measurement.x_ref): the branches are 2h apart (h the half-distance of the DGM circles' intersections), so
    the choice is right whenever the tracking error is below h, and where it is not (h below the tracking error,
    at the locus) the two branches are within the tracking error of each other. The reference crosses the locus
    at the planned t*, so this is the planned assembly-mode change, taken where the robot is. The band is wide
    (est.eps = 0.2, h ~ 9 mm) because with the controller's lengths 0.1 mm off and the encoders' offsets 1 mrad
    off the model's |kappa| at the true locus reaches 0.115 (200 campaign draws): the model's circles then never
    become tangent, or miss; up to dgm_miss_tol they meet at the clamped point, and in the band the miss is learnt
    (``_h2_shift``) so that the estimate leaves that point when the robot has passed the true locus. Every change
    of branch is logged with its time and reason. The velocity: ``quadratic_slope`` over the last VEL_WINDOW poses (the filtered
    finite difference before the window is full); a change of branch restarts the window and keeps v (the
    branches' velocities agree at the locus)."""

    name = "dgm"  # the pose-source names of controller.pose_sources

    def __init__(self, p: FiveBarParams, working_modes: tuple[int, int], eps: float = 0.2, fc: float = 50.0,
                 hysteresis: float = 0.0, log: Callable[[str], None] | None = None, use_external: bool = False):
        super().__init__(p, working_modes, hysteresis, log)
        self.eps, self.fc, self.use_external = eps, fc, use_external
        self.miss_tol = dgm_miss_tol(p)
        self.h2_min = math.inf  # the least DGM discriminant since the estimate entered the band (_h2_shift)
        self.vel_t: list[float] = []  # the last VEL_WINDOW (t, x) of the estimate
        self.vel_x: list[Vec] = []
        if use_external:
            self.name = "external-fd"
        self.x = np.zeros(2)
        self.v = np.zeros(2)
        self.x_pred = np.zeros(2)
        self.kappa = 0.0
        self.H = 0.0

    def initialize(self, t: float, meas: Measurement, v0: Vec, assembly_mode: int) -> Estimate:
        x, st, msg = _initial_pose(self.p, meas, assembly_mode, self.use_external)
        if st:
            return Estimate(x, np.zeros(2), 0.0, assembly_mode, st, msg)
        self.x, self.v, self.x_pred = x, np.array(v0, dtype=float), x.copy()
        self.mode = assembly_mode
        self.vel_t, self.vel_x = [t], [x.copy()]
        return self._finish(t)

    def _finish(self, t: float) -> Estimate:
        try:
            _, self.kappa = pose_kappa(self.p, self.x, self.wm)
        except kin.KinematicsError as exc:
            return Estimate(self.x, self.v, self.kappa, self.mode, STATUS_OUT_OF_RANGE, str(exc))
        mode = self._decide_mode(t, self.kappa) if self.use_external else self.mode
        return Estimate(self.x.copy(), self.v.copy(), self.kappa, mode)

    def update(self, t: float, meas: Measurement) -> Estimate:
        flipped = False
        if self.use_external:
            x = np.array(meas.x_ext, dtype=float)
        else:
            why = joints_inconsistency(self.p, meas.q)
            if why:
                return Estimate(self.x, self.v, self.kappa, self.mode, STATUS_NO_ASSEMBLY, f"DGM: {why}")
            shift = self._h2_shift(kin.dgm(self.p, meas.q, 1, self.miss_tol).h2)
            xp = kin.dgm(self.p, meas.q, 1, self.miss_tol, shift).x
            xm = kin.dgm(self.p, meas.q, -1, self.miss_tol, shift).x
            new_mode, why = self._branch(t, meas, xp, xm)
            x = xp if new_mode == 1 else xm
            if new_mode != self.mode:
                self.log(f"t = {t:.4f} s: {self.name}: DGM branch {self.mode:+d} -> {new_mode:+d} ({why}, "
                         f"kappa_est = {self.kappa:+.4f})")
                self.mode, flipped = new_mode, True
        self._velocity(t, x, flipped)
        self.x = x
        return self._finish(t)

    def _h2_shift(self, h2: float) -> float:
        """The DGM circles' miss, learnt in the band: h2_min, the least discriminant h^2 of the readings since the
        estimate entered it, when negative (a model whose circles missed), weighted by 1 - |kappa_{k-1}| / est.eps
        (0 at the band's edge: the estimate stays continuous there); 0 outside the band."""
        if abs(self.kappa) >= self.eps:
            self.h2_min = math.inf
            return 0.0
        self.h2_min = min(self.h2_min, h2)
        return self.h2_min * (1.0 - abs(self.kappa) / self.eps) if self.h2_min < 0.0 else 0.0

    def _velocity(self, t: float, x: Vec, flipped: bool) -> None:
        """v_k (see the class); the external pose keeps the first-order low-pass of the finite difference,
        alpha = 1 - exp(-2 pi est.fc H)."""
        if flipped:
            self.vel_t, self.vel_x = [t], [x.copy()]
            return
        if not self.use_external:
            self.vel_t.append(t)
            self.vel_x.append(x.copy())
            del self.vel_t[:-VEL_WINDOW], self.vel_x[:-VEL_WINDOW]
            if len(self.vel_t) == VEL_WINDOW:
                self.v = np.array([quadratic_slope(self.vel_t, [p[i] for p in self.vel_x]) for i in (0, 1)])
                return
        if self.H > 0.0:
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.fc * self.H)
            vraw = (x - self.x) / self.H
            self.v = self.v + alpha * (vraw - self.v)

    def _branch(self, t: float, meas: Measurement, xp: Vec, xm: Vec) -> tuple[int, str]:
        """(DGM branch, reason): outside the band the branch nearest the previous estimate; inside it
        ``_branch_in_band``."""
        if abs(self.kappa) >= self.eps:
            return _nearest(xp, xm, self.x, self.mode), "nearest the previous estimate"
        return self._branch_in_band(t, meas, xp, xm)

    def _branch_in_band(self, t: float, meas: Measurement, xp: Vec, xm: Vec) -> tuple[int, str]:
        """The branch nearest the reference pose x_d(t) (continuity when the sample has none)."""
        if meas.x_ref is None:
            return _nearest(xp, xm, self.x, self.mode), "nearest the previous estimate (no reference pose)"
        return _nearest(xp, xm, np.asarray(meas.x_ref, dtype=float), self.mode), "nearest the reference pose"

    def predict(self, tau: Vec, H: float) -> None:
        self.H = H
        self.x_pred = self.x + H * self.v


def _nearest(xp: Vec, xm: Vec, ref: Vec, current: int) -> int:
    """The branch (+1: x+, -1: x-) strictly nearer ref; the current one on a tie (the circles clamped to one
    point, x+ = x-: no reading tells the branches apart, so none changes it)."""
    dp, dm = float(np.sum((xp - ref) ** 2)), float(np.sum((xm - ref) ** 2))
    return 1 if dp < dm else -1 if dm < dp else current


class EKFEstimator(PoseEstimator):
    """est.method = 1: EKF on (x, x') with the model's forward dynamics from the commanded torque."""

    name = "ekf"

    def __init__(self, p: FiveBarParams, working_modes: tuple[int, int], counts_per_rev: float = 2 ** 17,
                 noise_std: float = 0.0, accel_std: float = 0.2, pose_std: float = 1e-6, model_std: float = 0.0,
                 hysteresis: float = 0.01, log: Callable[[str], None] | None = None, use_external: bool = False,
                 p0_pos: float = 1e-4, p0_vel: float = 1e-3):
        super().__init__(p, working_modes, hysteresis, log)
        self.use_external = use_external
        if use_external:
            self.name = "external"
            r = max(pose_std, 1e-9) ** 2
        else:
            D = 2.0 * math.pi / counts_per_rev if counts_per_rev > 0 else 0.0
            # quantisation (uniform, D^2/12) + noise; a floor of 1e-9 rad keeps S invertible when ideal
            r = D * D / 12.0 + noise_std ** 2 + model_std ** 2 + 1e-18
        self.R = r
        self.accel_std = accel_std
        self.p0_pos, self.p0_vel = p0_pos, p0_vel
        # the state's size: (x, y, vx, vy), plus the fused estimator's joint-space model bias (b1, b2)
        self.n = 4
        self.model_std = model_std
        self.X = np.zeros(4)
        self.P = np.zeros((4, 4))
        self.kappa = 0.0
        self.nis = 0.0
        self.nis_run = 0

    def initialize(self, t: float, meas: Measurement, v0: Vec, assembly_mode: int) -> Estimate:
        x, st, msg = _initial_pose(self.p, meas, assembly_mode, self.use_external)
        if st:
            return Estimate(x, np.zeros(2), 0.0, assembly_mode, st, msg)
        self.X = np.zeros(self.n)
        self.X[:4] = (x[0], x[1], v0[0], v0[1])
        self.P = np.zeros((self.n, self.n))
        self.P[:4, :4] = np.diag([self.p0_pos ** 2, self.p0_pos ** 2, self.p0_vel ** 2, self.p0_vel ** 2])
        if self.n == 6:  # the bias starts at 0 with the model's uncertainty est.model_std
            self.P[4, 4] = self.P[5, 5] = self.model_std ** 2
        self.mode = assembly_mode
        return self.update(t, meas)

    def update(self, t: float, meas: Measurement) -> Estimate:
        return self._est(*self._encoder_step(t, meas))

    def _innovation(self, X: Vec, meas: Measurement) -> tuple[Vec, np.ndarray]:
        """(r, Hm) of the sample: z - h(X) and dh/dX (raises kin.KinematicsError when x is out of reach)."""
        x = X[:2]
        Hm = np.zeros((2, self.n))
        if self.use_external:
            r = np.asarray(meas.x_ext, dtype=float) - x
            Hm[0, 0] = Hm[1, 1] = 1.0
        elif self.n == 6:  # fused: q = IGM(x) + b
            qa = kin.igm(self.p, x, self.wm)
            r = np.array([_wrap(meas.q[0] - qa[0] - X[4]), _wrap(meas.q[1] - qa[1] - X[5])])
            Hm[:, :2] = kin.J_inv(self.p, qa, x)
            Hm[0, 4] = Hm[1, 5] = 1.0
        else:
            qa = kin.igm(self.p, x, self.wm)
            r = np.array([_wrap(meas.q[0] - qa[0]), _wrap(meas.q[1] - qa[1])])
            Hm[:, :2] = kin.J_inv(self.p, qa, x)
        return r, Hm

    def _encoder_step(self, t: float, meas: Measurement) -> tuple[int, str]:
        """The correction with the sample at t (encoders, or the external pose); (status, message)."""
        if not self.use_external:
            why = joints_inconsistency(self.p, meas.q)
            if why:
                return STATUS_NO_ASSEMBLY, why
        try:
            r, Hm = self._innovation(self.X, meas)
        except kin.KinematicsError as exc:
            return STATUS_DIVERGED, f"estimate left the workspace: {exc}"
        self.X, self.P, self.nis = correct(self.X, self.P, r, Hm, self.R)
        self.nis_run = self.nis_run + 1 if self.nis > NIS_LIMIT else 0
        self.t = t
        if self.nis_run >= NIS_COUNT:
            return STATUS_DIVERGED, f"innovation r^T S^-1 r = {self.nis:.3g} > {NIS_LIMIT:g} for {NIS_COUNT} steps"
        return STATUS_OK, ""

    def _est(self, status: int, msg: str) -> Estimate:
        x = self.X[:2].copy()
        if status == STATUS_OK:
            try:
                _, self.kappa = pose_kappa(self.p, x, self.wm)
            except kin.KinematicsError as exc:
                status, msg = STATUS_DIVERGED, f"estimate left the workspace: {exc}"
        mode = self._decide_mode(self.t, self.kappa) if status == STATUS_OK else self.mode
        return Estimate(x, self.X[2:4].copy(), self.kappa, mode, status, msg)

    def predict(self, tau: Vec, H: float) -> None:
        self.X, self.P = self._propagate(self.X, self.P, tau, H)

    def _propagate(self, X: Vec, P: np.ndarray, tau: Vec, H: float) -> tuple[Vec, np.ndarray]:
        """The prior for t + H from (X, P) at t and the torque tau held over the step: X+ and F P F^T + Q."""
        n = self.n
        Xn, F = self.transition(X, tau, H)
        q = self.accel_std ** 2
        Q = np.zeros((n, n))
        for i in (0, 1):
            Q[i, i] = q * H ** 4 / 4.0
            Q[i, i + 2] = Q[i + 2, i] = q * H ** 3 / 2.0
            Q[i + 2, i + 2] = q * H * H
        if n == 6:  # the bias drifts: a random walk of est.model_std per sqrt(FUSED_BIAS_TIME)
            Q[4, 4] = Q[5, 5] = self.model_std ** 2 / FUSED_BIAS_TIME * H
        return Xn, F @ P @ F.T + Q

    def transition(self, X: Vec, tau: Vec, H: float) -> tuple[Vec, np.ndarray]:
        """(X+, F): the model's prediction of X over the step and its Jacobian F = dX+/dX.

        x'' = b + G f(J_inv x'): the model's actuated-joint friction f(qa') = -fv qa' - fc tanh(qa' / V) apart,
        b = x''(x, v, tau) - G f(J_inv v) and G, J_inv frozen over the step. f is stiff at rest (H eig(A_f) ~
        -1.7 to -3.0 for H = 1 ms, A_f = G D J_inv, D = f'(qa')): one explicit step is unstable there (a
        velocity error flips and grows each step). So the step is N explicit sub-steps h = H / N of the
        velocity (``FRICTION_SUBSTEP_BOUND``; N = 1 without friction), the position by the trapezoid rule:
            v_(j+1) = v_j + h (b + G f(J_inv v_j)),  x_(j+1) = x_j + h/2 (v_j + v_(j+1)),
        and F is that discretisation's: Phi_(j+1) = (I + h A_f(v_j)) Phi_j, dv+/dv = Phi_N,
        dx+/dv = sum_j h/2 (Phi_j + Phi_(j+1)) (b, G, J_inv frozen; without friction F = [[I, H I], [0, I]])."""
        n = self.n
        p = self.p
        x, v = X[:2], X[2:4]
        try:
            a, Gm, Jm = accel_and_torque_gain(p, x, v, tau, self.wm)
        except kin.KinematicsError:  # the next update reports the divergence
            a, Gm, Jm = np.zeros(2), np.zeros((2, 2)), np.zeros((2, 2))
        G, Ji = Gm.tolist(), Jm.tolist()  # Python floats: the sub-steps are scalar arithmetic
        V = dyn.FRICTION_V_EPS
        fv, fc = (p.leg1.fv, p.leg2.fv), (p.leg1.fc, p.leg2.fc)

        def rate(d0: float, d1: float, i: int, k: int) -> float:  # (G diag(d) J_inv)[i, k]
            return G[i][0] * d0 * Ji[0][k] + G[i][1] * d1 * Ji[1][k]

        dmax = (-(fv[0] + fc[0] / V), -(fv[1] + fc[1] / V))
        bound = max(abs(H * rate(*dmax, i, 0)) + abs(H * rate(*dmax, i, 1)) for i in (0, 1))
        N = min(FRICTION_SUBSTEPS_MAX, max(1, math.ceil(bound / FRICTION_SUBSTEP_BOUND)))
        h = H / N

        def fric(vx: float, vy: float) -> tuple[float, float, float, float]:  # f(J_inv v) and f' there
            out = []
            for k in (0, 1):
                w = Ji[k][0] * vx + Ji[k][1] * vy
                th = math.tanh(w / V)
                out.append((-fv[k] * w - fc[k] * th, -(fv[k] + fc[k] / V * (1.0 - th * th))))
            return out[0][0], out[1][0], out[0][1], out[1][1]

        f0, f1, _, _ = fric(float(v[0]), float(v[1]))
        b = (float(a[0]) - (G[0][0] * f0 + G[0][1] * f1), float(a[1]) - (G[1][0] * f0 + G[1][1] * f1))
        vj = [float(v[0]), float(v[1])]
        xj = [float(x[0]), float(x[1])]
        Phi = [[1.0, 0.0], [0.0, 1.0]]
        Sx = [[0.0, 0.0], [0.0, 0.0]]  # dx+/dv
        for _ in range(N):
            f0, f1, d0, d1 = fric(vj[0], vj[1])
            vn = [vj[i] + h * (b[i] + (G[i][0] * f0 + G[i][1] * f1)) for i in (0, 1)]
            B = [[h * rate(d0, d1, i, k) for k in (0, 1)] for i in (0, 1)]
            Pn = [[Phi[i][j] + (B[i][0] * Phi[0][j] + B[i][1] * Phi[1][j]) for j in (0, 1)] for i in (0, 1)]
            for i in (0, 1):
                xj[i] = xj[i] + 0.5 * h * (vj[i] + vn[i])
                for j in (0, 1):
                    Sx[i][j] = Sx[i][j] + 0.5 * h * (Phi[i][j] + Pn[i][j])
            vj, Phi = vn, Pn
        Xn = np.concatenate((xj, vj, X[4:]))
        F = np.eye(n)
        F[0:2, 2:4] = Sx
        F[2:4, 2:4] = Phi
        return Xn, F


# The fused estimator (est.pose_source = 2): history of the last FUSED_HISTORY steps for re-propagation.
FUSED_BIAS_TIME = 1.0  # s: the joint-space model bias b drifts by est.model_std in this time (a random walk)
# Steps kept: a vision pipeline's 150 ms and more at 1 kHz (the plant accepts latencies up to 0.31 s at 200 Hz).
# The capacity is fixed (a plain array of the FMU state, nothing allocated in doStep); est.cam_max_age chooses the
# window, at most CAM_MAX_AGE_LIMIT, what the capacity holds at the 1 kHz control period (design section 5).
FUSED_HISTORY = 512
CAM_MAX_AGE_LIMIT = 0.5  # s
# est.cam_adapt: each sample's noise-variance sample, (|r|^2 - tr(Hm P Hm^T)) / 2, is clipped at CAM_ADAPT_CLIP
# times the current estimate, so one outlier raises it by at most (CAM_ADAPT_CLIP - 1) / est.cam_adapt; with
# the noise as told a sample exceeds it with probability exp(-9) = 1.2e-4 (|r|^2 / (2 R) ~ Exp(1)).
CAM_ADAPT_CLIP = 9.0
CAM_LOG_MAX = 20  # rejected or stale samples logged one by one; further ones are only counted
CAM_TIME_EPS = 1e-9  # s: sample times closer than this are the same sample (the sensor holds it between samples)


class FusedEstimator(EKFEstimator):
    """est.method = 1, est.pose_source = 2: the encoder EKF that also takes the delayed, low-rate external sensor.

    State X = (x, y, vx, vy, b1, b2): the EKF's, plus the joint-space bias b of the controller's kinematic model
    (the encoder measurement is q = IGM(x) + b, Hm = [J_inv, 0, I]). A model with 0.1 mm length errors reads
    the encoders ~1e-3 rad off, smoothly over the workspace: no encoder-only filter can tell that from a pose
    error, the external sensor can. b starts at 0 with std est.model_std and drifts as a random walk of
    est.model_std per sqrt(FUSED_BIAS_TIME); with est.model_std = 0 (an exact model) b stays 0. While the
    sensor delivers, b is learnt; through dropouts the encoders carry the pose with the bias last learnt.

    Every step: the encoder correction at t_k (as ``EKFEstimator``), then the posterior (X_k, P_k), the reading
    q_k and, at ``predict``, the torque tau_k and step H_k are stored in a ring of FUSED_HISTORY entries. A new
    sensor sample z = (x_cam, y_cam) (cam_valid = 1 and a sample time t_m = t_k - cam_age not used before) was
    taken at t_m, before now: it corrects the entry j with the latest t_j <= t_m, with the measurement
    h(X_j) = C (x_j + (t_m - t_j) v_j - o) (the pose in the sensor's frame: origin o = (est.cam_offset_x,
    est.cam_offset_y), C = R(-est.cam_rotation); Hm = C [I, (t_m - t_j) I], R = est.cam_std^2 I), and the steps
    j -> k are then
    propagated again (the model's prediction with the stored tau_i, H_i, and the encoder correction with the
    stored q_(i+1)), each entry overwritten; the result is the estimate at t_k. So a sample 5 ms old moves the
    pose of 5 ms ago, and the encoders of the 5 ms since carry that correction to now.

    Mahalanobis gate: a sample with r^T S^-1 r > est.cam_gate (chi^2, 2 dof) is rejected (an outlier: a
    reflection, a wrong marker), counted in ``cam_rejected`` and logged (the first CAM_LOG_MAX). A malformed
    sample (cam_valid neither 0 nor 1, a non-finite value, a negative age) is rejected the same way; one older
    than est.cam_max_age, than the history, or than the last sample used (out of order), is dropped and counted
    in ``cam_dropped`` (logged). Between samples, through dropouts (the held sample ages, its
    sample time does not change: it is not used again) and through the crossing, the encoders and the model
    carry the pose, as in ``EKFEstimator``.

    Noise the filter was not told (est.cam_adapt = N > 0): covariance matching on the innovations. Each new
    well-formed sample gives d = (|r|^2 - tr(Hm P Hm^T)) / 2, an unbiased sample of the per-coordinate noise
    variance when the filter is consistent; d, clipped to [0, CAM_ADAPT_CLIP R_hat], enters the running mean
    R_hat += (d - R_hat) / N (before the gate, so samples the gate would reject still teach it that the noise is
    larger), and the filter's R is max(est.cam_std^2, R_hat): never below what it was told. Gate and correction
    use that R; its root is the output ``cam_std_est``.
    """

    name = "fused"

    def __init__(self, p: FiveBarParams, working_modes: tuple[int, int], counts_per_rev: float = 2 ** 17,
                 noise_std: float = 0.0, accel_std: float = 0.2, model_std: float = 0.0, cam_std: float = 2e-5,
                 cam_gate: float = 25.0, hysteresis: float = 0.01, log: Callable[[str], None] | None = None,
                 cam_offset: tuple[float, float] = (0.0, 0.0), cam_rotation: float = 0.0,
                 cam_max_age: float = 0.25, cam_adapt: float = 0.0):
        super().__init__(p, working_modes, counts_per_rev=counts_per_rev, noise_std=noise_std, accel_std=accel_std,
                         model_std=model_std, hysteresis=hysteresis, log=log, use_external=False)
        self.n = 6
        self.X = np.zeros(6)
        self.P = np.zeros((6, 6))
        self.R_cam = max(cam_std, 1e-9) ** 2
        self.R_hat = self.R_cam  # the innovation-based estimate of the sensor's noise variance (est.cam_adapt)
        self.gate = cam_gate
        self.cam_offset = np.array(cam_offset, dtype=float)
        c, sn = math.cos(cam_rotation), math.sin(cam_rotation)
        self.C = np.array([[c, sn], [-sn, c]])  # R(-est.cam_rotation): base frame -> the sensor's
        self.cam_max_age = cam_max_age
        self.cam_adapt = cam_adapt
        N = FUSED_HISTORY
        self.h_t = np.zeros(N)
        self.h_X = np.zeros((N, 6))
        self.h_P = np.zeros((N, 6, 6))
        self.h_q = np.zeros((N, 2))
        self.h_tau = np.zeros((N, 2))
        self.h_H = np.zeros(N)
        self.h_newest, self.h_count = -1, 0
        self.cam_t_last = -math.inf
        self.cam_used = self.cam_rejected = self.cam_dropped = 0
        self.cam_logged = 0
        self.cam_nis = 0.0

    def update(self, t: float, meas: Measurement) -> Estimate:
        status, msg = self._encoder_step(t, meas)
        if status == STATUS_OK:
            self._push(t, meas.q)
            self._camera(t, meas)
        return self._est(status, msg)

    def predict(self, tau: Vec, H: float) -> None:
        if self.h_count:
            self.h_tau[self.h_newest] = tau
            self.h_H[self.h_newest] = H
        super().predict(tau, H)

    def _push(self, t: float, q: Vec) -> None:
        self.h_newest = (self.h_newest + 1) % FUSED_HISTORY
        self.h_count = min(self.h_count + 1, FUSED_HISTORY)
        i = self.h_newest
        self.h_t[i] = t
        self.h_X[i] = self.X
        self.h_P[i] = self.P
        self.h_q[i] = q

    def cam_variance(self) -> float:
        """The sensor noise variance the filter uses: est.cam_std^2, or the larger innovation-based estimate."""
        return max(self.R_cam, self.R_hat) if self.cam_adapt > 0.0 else self.R_cam

    def _log_sample(self, t: float, what: str) -> None:
        self.cam_logged += 1
        if self.cam_logged <= CAM_LOG_MAX:
            self.log(f"t = {t:.4f} s: fused: {what}"
                     + ("; further rejected samples are counted, not logged" if self.cam_logged == CAM_LOG_MAX else ""))

    def _camera(self, t: float, meas: Measurement) -> None:
        valid, z, age = int(meas.cam_valid), np.asarray(meas.z_cam, dtype=float), float(meas.cam_age)
        if valid == 0:
            return
        if valid != 1 or not (math.isfinite(z[0]) and math.isfinite(z[1]) and math.isfinite(age)) or age < 0.0:
            self.cam_rejected += 1
            self._log_sample(t, f"external sample rejected: malformed (cam_valid = {valid}, x_cam = {z[0]:g}, "
                                f"y_cam = {z[1]:g}, cam_age = {age:g})")
            return
        t_m = t - age
        if abs(t_m - self.cam_t_last) <= CAM_TIME_EPS:
            return  # the sample already used, held by the sensor (between samples, or through a dropout)
        if t_m < self.cam_t_last:
            self.cam_dropped += 1
            self._log_sample(t, f"external sample of t = {t_m:.4f} s is older than the last one used "
                                f"(t = {self.cam_t_last:.4f} s): out of order, dropped")
            return
        self.cam_t_last = t_m
        if age > self.cam_max_age:
            self.cam_dropped += 1
            self._log_sample(t, f"external sample of t = {t_m:.4f} s is {age * 1e3:.1f} ms old, older than "
                                f"est.cam_max_age = {self.cam_max_age * 1e3:g} ms: dropped")
            return
        N = FUSED_HISTORY
        m = 0  # entries back from the newest
        while m < self.h_count and self.h_t[(self.h_newest - m) % N] > t_m + CAM_TIME_EPS:
            m += 1
        if m == self.h_count:
            self.cam_dropped += 1
            self._log_sample(t, f"external sample of t = {t_m:.4f} s is older than the history "
                                f"({self.h_count} steps): dropped")
            return
        j = (self.h_newest - m) % N
        dt = max(t_m - self.h_t[j], 0.0)
        X, P = self.h_X[j], self.h_P[j]
        # h(X_j) = C (x_j + dt v_j - offset): the pose at t_m seen in the sensor's frame
        Hm = np.zeros((2, 6))
        Hm[:, 0:2] = self.C
        Hm[:, 2:4] = dt * self.C
        r = z - self.C @ (X[:2] + dt * X[2:4] - self.cam_offset)
        if self.cam_adapt > 0.0:
            # innovation-based noise estimate (covariance matching): E|r|^2 = tr(Hm P Hm^T) + 2 R
            d = 0.5 * (float(r @ r) - float(np.trace(Hm @ P @ Hm.T)))
            d = min(max(d, 0.0), CAM_ADAPT_CLIP * self.R_hat)
            self.R_hat += (d - self.R_hat) / self.cam_adapt
        R = self.cam_variance()
        nis, _, _ = innovation_nis(P, r, Hm, R)
        self.cam_nis = nis
        if nis > self.gate:
            self.cam_rejected += 1
            self._log_sample(t, f"external sample of t = {t_m:.4f} s rejected: r^T S^-1 r = {nis:.3g} > est.cam_gate "
                                f"= {self.gate:g} (|r| = {float(np.hypot(*r)) * 1e3:.3f} mm)")
            return
        X, P, _ = correct(X, P, r, Hm, R)
        self.h_X[j], self.h_P[j] = X, P
        self.cam_used += 1
        # re-propagation j -> now: the stored torques and steps, the stored encoder readings
        for mm in range(m, 0, -1):
            i, nxt = (self.h_newest - mm) % N, (self.h_newest - mm + 1) % N
            X, P = self._propagate(X, P, self.h_tau[i], self.h_H[i])
            try:
                r, Hm = self._innovation(X, Measurement(self.h_q[nxt], np.zeros(2), np.zeros(2)))
                X, P, _ = correct(X, P, r, Hm, self.R)
            except kin.KinematicsError:
                pass  # out of reach: the prior stands; the next regular update reports it
            self.h_X[nxt], self.h_P[nxt] = X, P
        self.X, self.P = X.copy(), P.copy()


def make_estimator(method: int, pose_source: int, p: FiveBarParams, working_modes: tuple[int, int],
                   settings: dict[str, float], log: Callable[[str], None] | None = None) -> PoseEstimator:
    """The estimator of (est.method, est.pose_source), configured from the controller's parameters."""
    ext = pose_source == 1
    if method == 0:
        return DGMEstimator(p, working_modes, eps=settings["est.eps"], fc=settings["est.fc"],
                            hysteresis=settings["est.hysteresis"], log=log, use_external=ext)
    if method == 1 and pose_source == 2:
        return FusedEstimator(p, working_modes, counts_per_rev=settings["encoder.counts_per_rev"],
                              noise_std=settings["encoder.noise_std"], accel_std=settings["est.accel_std"],
                              model_std=settings.get("est.model_std", 0.0), cam_std=settings.get("est.cam_std", 2e-5),
                              cam_gate=settings.get("est.cam_gate", 25.0), hysteresis=settings["est.hysteresis"], log=log,
                              cam_offset=(settings.get("est.cam_offset_x", 0.0), settings.get("est.cam_offset_y", 0.0)),
                              cam_rotation=settings.get("est.cam_rotation", 0.0),
                              cam_max_age=settings.get("est.cam_max_age", 0.25),
                              cam_adapt=settings.get("est.cam_adapt", 0.0))
    if method == 0 and pose_source == 2:
        raise ValueError("est.pose_source = 2 (fused) needs est.method = 1 (the EKF)")
    if method == 1:
        return EKFEstimator(p, working_modes, counts_per_rev=settings["encoder.counts_per_rev"],
                            noise_std=settings["encoder.noise_std"], accel_std=settings["est.accel_std"],
                            pose_std=settings["est.pose_std"], model_std=settings.get("est.model_std", 0.0),
                            hysteresis=settings["est.hysteresis"], log=log, use_external=ext)
    raise ValueError(f"est.method = {method}: must be 0 (dgm) or 1 (ekf)")


__all__ = ["Measurement", "Estimate", "PoseEstimator", "DGMEstimator", "EKFEstimator", "FusedEstimator", "make_estimator",
           "correct", "innovation_nis", "FUSED_HISTORY", "CAM_MAX_AGE_LIMIT",
           "accel_from_torque", "accel_and_torque_gain", "pose_kappa", "joints_inconsistency", "STATUS_OK", "STATUS_NONFINITE", "STATUS_OUT_OF_RANGE",
           "STATUS_NO_ASSEMBLY", "STATUS_DIVERGED"]
