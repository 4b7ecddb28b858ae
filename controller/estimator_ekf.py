"""Our EKF on the encoders (est.method 1): the state (x, x') propagated through the model, corrected by the
joint readings through the IGM."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

from fivebar.controller.estimator_base import (
    Vec,
    STATUS_OK,
    STATUS_NO_ASSEMBLY,
    STATUS_DIVERGED,
    NIS_LIMIT,
    NIS_COUNT,
    Measurement,
    Estimate,
    wrap_angle,
    pose_kappa,
    accel_and_torque_gain,
    FRICTION_SUBSTEP_BOUND,
    FRICTION_SUBSTEPS_MAX,
    joints_inconsistency,
    correct,
    PoseEstimator,
    _initial_pose)


FUSED_BIAS_TIME = 1.0  # s: the joint-space model bias b drifts by est.model_std in this time (a random walk)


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
        """(r, Hm) of the sample: z - h(X) and dh/dX (raises kin.KinematicsError when x is out of reach).

        The encoders: reading i was sampled a_i = meas.q_age[i] before the state's time, so it is compared with
        the state brought back to its own time with the filter's velocity, to first order: h_i(X) = IGM_i(x) -
        a_i (J_inv v)_i (+ b_i, fused), dh_i/dv = -a_i (J_inv)_i (a_i d(J_inv v)/dx left out, second order);
        with both ages 0 this is q = IGM(x), Hm = [J_inv, 0]."""
        x = X[:2]
        Hm = np.zeros((2, self.n))
        if self.use_external:
            r = np.asarray(meas.x_ext, dtype=float) - x
            Hm[0, 0] = Hm[1, 1] = 1.0
            return r, Hm
        qa = kin.igm(self.p, x, self.wm)
        Ji = kin.J_inv(self.p, qa, x)
        Hm[:, :2] = Ji
        a0, a1 = float(meas.q_age[0]), float(meas.q_age[1])
        if a0 != 0.0 or a1 != 0.0:  # h(X) = IGM(x) - a J_inv v: the reading of t - a
            qa = np.array([qa[0] - a0 * (Ji[0, 0] * X[2] + Ji[0, 1] * X[3]),
                           qa[1] - a1 * (Ji[1, 0] * X[2] + Ji[1, 1] * X[3])])
            Hm[0, 2:4] = -a0 * Ji[0]
            Hm[1, 2:4] = -a1 * Ji[1]
        if self.n == 6:  # fused: q = IGM(x) + b
            r = np.array([wrap_angle(meas.q[0] - qa[0] - X[4]), wrap_angle(meas.q[1] - qa[1] - X[5])])
            Hm[0, 4] = Hm[1, 5] = 1.0
        else:
            r = np.array([wrap_angle(meas.q[0] - qa[0]), wrap_angle(meas.q[1] - qa[1])])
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
        self.X, self.P, self.nis, K = correct(self.X, self.P, r, Hm, self.R)
        self._after_correction(K, Hm)
        self.nis_run = self.nis_run + 1 if self.nis > NIS_LIMIT else 0
        self.t = t
        if self.nis_run >= NIS_COUNT:
            return STATUS_DIVERGED, f"innovation r^T S^-1 r = {self.nis:.3g} > {NIS_LIMIT:g} for {NIS_COUNT} steps"
        return STATUS_OK, ""

    def _after_correction(self, K: np.ndarray, Hm: np.ndarray) -> None:
        """Called with the encoder correction's gain K and Hm once it is made: nothing here; the fused estimator
        keeps the step's transition for its history (FusedEstimator._after_correction)."""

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
