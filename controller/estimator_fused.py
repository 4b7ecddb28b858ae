"""The camera fused into the EKF (est.pose_source 2): the camera's registration, the history late samples
are replayed from, the innovation-based noise estimate."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from fivebar.plant.params import FiveBarParams

from fivebar.controller.estimator_base import Vec, STATUS_OK, Measurement, Estimate, innovation_nis, correct
from fivebar.controller.estimator_ekf import EKFEstimator


# The fused estimator (est.pose_source = 2): history of the last FUSED_HISTORY steps, late samples' corrections
# carried to now through it.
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

    Every step: the encoder correction at t_k (as ``EKFEstimator``, each reading at its own time t_k - its age),
    then the posterior (X_k, P_k) and the step's transition A_k = (I - K_k Hm_k) F_(k-1) are stored in a ring of
    FUSED_HISTORY entries: how a change of the posterior at t_(k-1) reaches the posterior at t_k, to first order
    (F_(k-1) the prediction's Jacobian ``transition``, K_k = P_k^- Hm_k^T S_k^-1 the encoder correction's gain). A new
    sensor sample z = (x_cam, y_cam) (cam_valid = 1 and a sample time t_m = t_k - cam_age not used before) was
    taken at t_m, before now: it corrects the entry j with the latest t_j <= t_m, with the measurement
    h(X_j) = C (x_j + (t_m - t_j) v_j - o) (the pose in the sensor's frame: origin o = (est.cam_offset_x,
    est.cam_offset_y), C = R(-est.cam_rotation); Hm = C [I, (t_m - t_j) I], R = est.cam_std^2 I), and that
    correction is carried to now through the stored transitions (the delayed-measurement update of the linearised
    filter, its gains kept: Larsen et al. 1998): with G_j = P_j Hm^T and S = Hm P_j Hm^T + R I, each entry i = j+1 ..
    k gets G_i = A_i G_(i-1), X_i += G_i S^-1 r, P_i -= G_i S^-1 G_i^T (exact for the filter with those gains;
    against the full re-propagation through the model it replaced, on the same inputs (docs/performance.md): within
    1.3 um of it after 0.2 s at 5 ms latency, up to 34-84 um apart at 50-150 ms with an error against the plant
    8-14 % smaller (rms), the camera's cost per run 5-20x less). So a
    sample 5 ms old moves the pose of 5 ms ago, and the encoders of the 5 ms since carry that correction to now;
    each entry is overwritten, so the next sample starts from the corrected history.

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
        self.h_A = np.zeros((N, 6, 6))  # the transition from the entry before (see the class's text)
        self._F = np.zeros((6, 6))  # the last prediction's Jacobian (transition)
        self._A = np.zeros((6, 6))  # the transition of the step just corrected (_after_correction)
        self.h_newest, self.h_count = -1, 0
        self.cam_t_last = -math.inf
        self.cam_used = self.cam_rejected = self.cam_dropped = 0
        self.cam_logged = 0
        self.cam_nis = 0.0

    def update(self, t: float, meas: Measurement) -> Estimate:
        status, msg = self._encoder_step(t, meas)
        if status == STATUS_OK:
            self._push(t)
            self._camera(t, meas)
        return self._est(status, msg)

    def transition(self, X: Vec, tau: Vec, H: float) -> tuple[Vec, np.ndarray]:
        Xn, F = super().transition(X, tau, H)
        self._F = F
        return Xn, F

    def _after_correction(self, K: np.ndarray, Hm: np.ndarray) -> None:
        """The step's transition A = (I - K Hm) F = F - K (Hm F), K = P^- Hm^T S^-1 the encoder correction's
        gain (from the prior P^-), F the prediction's Jacobian."""
        self._A = self._F - K @ (Hm @ self._F)

    def _push(self, t: float) -> None:
        self.h_newest = (self.h_newest + 1) % FUSED_HISTORY
        self.h_count = min(self.h_count + 1, FUSED_HISTORY)
        i = self.h_newest
        self.h_t[i] = t
        self.h_X[i] = self.X
        self.h_P[i] = self.P
        self.h_A[i] = self._A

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
        nis, Sinv, G = innovation_nis(P, r, Hm, R)
        self.cam_nis = nis
        if nis > self.gate:
            self.cam_rejected += 1
            self._log_sample(t, f"external sample of t = {t_m:.4f} s rejected: r^T S^-1 r = {nis:.3g} > est.cam_gate "
                                f"= {self.gate:g} (|r| = {float(np.hypot(*r)) * 1e3:.3f} mm)")
            return
        X, P, _, _ = correct(X, P, r, Hm, R)
        self.h_X[j], self.h_P[j] = X, P
        self.cam_used += 1
        # the correction carried j -> now through the stored transitions: G_i = A_i G_(i-1), X_i += G_i S^-1 r,
        # P_i -= G_i S^-1 G_i^T
        w = Sinv @ r
        for mm in range(m - 1, -1, -1):
            i = (self.h_newest - mm) % N
            G = self.h_A[i] @ G
            Pn = self.h_P[i] - (G @ Sinv) @ G.T
            self.h_X[i] = self.h_X[i] + G @ w
            self.h_P[i] = 0.5 * (Pn + Pn.T)
        self.X, self.P = self.h_X[self.h_newest].copy(), self.h_P[self.h_newest].copy()
