"""What every pose estimator shares: the measurement and estimate records, the status codes, the pose's kappa
and assembly mode, the model's acceleration and its torque gain, the innovation and the correction, the
PoseEstimator interface (controller/estimators.py: the estimators and their factory)."""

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
    dq: Vec  # (dq11_meas, dq21_meas) [rad/s]: only to bring aged readings to t (the DGM's readings_now)
    x_ext: Vec  # (x_meas, y_meas) [m]
    z_cam: Vec = (0.0, 0.0)  # (x_cam, y_cam) [m]: the delayed external sensor's latest sample (fused)
    cam_valid: int = 0  # 1: z_cam holds a sample, taken cam_age ago
    cam_age: float = 0.0  # s
    x_ref: Vec | None = None  # (x_d, y_d) [m]: the reference pose at the sample (the DGM's branch rule in the band)
    q_age: Vec = (0.0, 0.0)  # (q11_meas_age, q21_meas_age) [s]: each joint reading was sampled this long before t


@dataclass(frozen=True)
class Estimate:
    x: Vec
    v: Vec
    kappa: float
    assembly_mode: int
    status: int = STATUS_OK
    message: str = ""


# The oldest joint reading the estimators take (q11_meas_age, q21_meas_age; older: status 2). They bring a reading
# to the step's time to first order, q(t) ~ q_meas + age qa' (the EKF's measurement model, the DGM's
# ``readings_now``); the term left out grows as age^2 / 2 |qa''| (1e-3 rad at 14 ms for 10 rad/s^2). A gateway
# holds a drive's last feedback for at most drive_watchdog / 2 before its feedback-timeout fault (25 ms in the
# shipped simulated-drive configs, 5 ms by default): twice that, so the controller never refuses what the gateway
# still passes on.
MEAS_AGE_MAX = 0.05  # s


def wrap_angle(a: float) -> float:
    """Angle to (-pi, pi]."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


def pose_kappa(p: FiveBarParams, x: Vec, wm: tuple[int, int]) -> tuple[Vec, float]:
    """(qa, kappa) of pose x in working modes wm (IGM, then kappa = det(A_r)/(l1d l2d))."""
    qa = kin.igm(p, x, wm)
    return qa, kin.kappa(p, qa, x)


def readings_now(q: Vec, age: Vec, dq: Vec) -> Vec:
    """The joint readings q, sampled age = (a1, a2) before now, brought to now with the joint rates dq sampled
    with them (the drive's own velocity, dq11_meas, dq21_meas): q + a dq, to first order; q itself when both
    ages are 0."""
    a0, a1 = float(age[0]), float(age[1])
    if a0 == 0.0 and a1 == 0.0:
        return q
    return np.array([q[0] + a0 * dq[0], q[1] + a1 * dq[1]])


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


def correct(X: Vec, P: np.ndarray, r: Vec, Hm: np.ndarray, R: float) -> tuple[Vec, np.ndarray, float, np.ndarray]:
    """The EKF correction (Joseph form, symmetrised) of (X, P) by the innovation r = z - h(X), Hm = dh/dX,
    measurement noise R I; returns (X+, P+, r^T S^-1 r before the correction, the gain K = P Hm^T S^-1)."""
    nis, Sinv, PHt = innovation_nis(P, r, Hm, R)
    K = PHt @ Sinv  # 4x2
    Xn = X + K @ r
    IKH = np.eye(len(X)) - K @ Hm
    Pn = IKH @ P @ IKH.T + R * (K @ K.T)
    return Xn, 0.5 * (Pn + Pn.T), nis, K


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
