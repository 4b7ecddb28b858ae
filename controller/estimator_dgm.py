"""The paper's DGM estimator (est.method 0): the pose from the encoders through the direct geometric model,
the branch nearest the reference near the locus, the velocity from a quadratic fit (docs/dgm_near_locus.md)."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

from fivebar.controller.estimator_base import (
    Vec,
    STATUS_OUT_OF_RANGE,
    STATUS_NO_ASSEMBLY,
    Measurement,
    Estimate,
    pose_kappa,
    ASSEMBLY_MISS_TOL,
    joints_inconsistency,
    PoseEstimator,
    readings_now,
    _initial_pose)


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
    of branch is logged with its time and reason. Aged readings (Measurement.q_age, the inputs q11_meas_age,
    q21_meas_age): each is brought to t_k before the DGM with the joint rate sampled with it, q + a dq_meas
    (``readings_now``: the drive's own velocity). Not with the estimate's own velocity, as the EKF does: that is
    the quadratic fit's slope of these very poses, and extrapolating with it closes a loop whose gain is about
    the age times the fit's weight on its newest pose over H (measured: 3 ms of age lost the pose at t = 0.19 s). The velocity: ``quadratic_slope`` over the last VEL_WINDOW poses (the filtered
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
        if not self.use_external:  # the readings brought to t (readings_now), when they are aged
            q = readings_now(meas.q, meas.q_age, meas.dq)
            if q is not meas.q:
                try:
                    x = kin.dgm(self.p, q, assembly_mode).x
                except kin.KinematicsError as exc:
                    return Estimate(x, np.zeros(2), 0.0, assembly_mode, STATUS_NO_ASSEMBLY, str(exc))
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
            q = readings_now(meas.q, meas.q_age, meas.dq)  # each reading brought to t
            why = joints_inconsistency(self.p, q)
            if why:
                return Estimate(self.x, self.v, self.kappa, self.mode, STATUS_NO_ASSEMBLY, f"DGM: {why}")
            shift = self._h2_shift(kin.dgm(self.p, q, 1, self.miss_tol).h2)
            xp = kin.dgm(self.p, q, 1, self.miss_tol, shift).x
            xm = kin.dgm(self.p, q, -1, self.miss_tol, shift).x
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
