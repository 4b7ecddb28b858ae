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
    corrects the state of its own time from a fixed history of FUSED_HISTORY steps, and the correction is carried
    to now through each step's stored transition (I - K Hm) F; a Mahalanobis gate rejects outliers (counted,
    logged); between samples, through dropouts and through the crossing the encoders carry the pose (see the
    class).
``DGMEstimator(use_external=True)`` (est.method = 0, est.pose_source = 1, "external-fd"): x = x_meas;
    velocity by the filtered finite difference; assembly mode = sign(kappa(x_meas)) with hysteresis.
``EKFEstimator(use_external=True)`` (est.method = 1, est.pose_source = 1, "external"): the EKF above with
    the pose as its measurement (model-based velocity).

Joint readings at their own time (issue 23): the inputs q11_meas_age, q21_meas_age (Measurement.q_age, default 0)
say how long before t_k each reading was sampled (a drive that samples its encoder on its own clock). Every
estimator uses each reading as of that time, to first order in the age: the EKF (and fused) compares it with its state brought back with its own velocity, h_i(X) = IGM_i(x) -
a_i (J_inv v)_i, Hm_i = [J_inv_i, -a_i J_inv_i] (``EKFEstimator._innovation``); the DGM brings the readings
forward before its geometry with the joint rates sampled with them, q + a dq_meas (``readings_now``; its own
velocity is a slope of its poses, and extrapolating with it is unstable, see DGMEstimator). An age that is not finite (status 1), negative or above MEAS_AGE_MAX (status 2) is a fault,
like any measurement input. With both ages 0 every estimator is exactly as before.

The EKF also checks every encoder sample for consistency (``joints_inconsistency``: the DGM circles must
meet within kinematics.DGM_CLAMP_TOL), so a broken encoder is a fault at once, not after NIS_COUNT steps.

Fault codes returned in ``Estimate.status`` (the controller's status, see python_controller):
    STATUS_OUT_OF_RANGE (2), STATUS_NO_ASSEMBLY (3), STATUS_DIVERGED (4).
"""

from __future__ import annotations

from typing import Callable

from fivebar.plant.params import FiveBarParams
from fivebar.controller.estimator_base import (  # noqa: F401 (the module's names, as before the split)
    ASSEMBLY_MISS_TOL,
    wrap_angle,
    Estimate,
    FRICTION_SUBSTEPS_MAX,
    FRICTION_SUBSTEP_BOUND,
    MEAS_AGE_MAX,
    Measurement,
    NIS_COUNT,
    NIS_LIMIT,
    PoseEstimator,
    STATUS_DIVERGED,
    STATUS_NONFINITE,
    STATUS_NO_ASSEMBLY,
    STATUS_OK,
    STATUS_OUT_OF_RANGE,
    Vec,
    accel_and_torque_gain,
    accel_from_torque,
    correct,
    innovation_nis,
    joints_inconsistency,
    pose_kappa,
    readings_now)
from fivebar.controller.estimator_dgm import (  # noqa: F401 (the module's names, as before the split)
    DGMEstimator,
    VEL_WINDOW,
    dgm_miss_tol,
    quadratic_slope)
from fivebar.controller.estimator_ekf import (  # noqa: F401 (the module's names, as before the split)
    EKFEstimator, FUSED_BIAS_TIME)
from fivebar.controller.estimator_fused import (  # noqa: F401 (the module's names, as before the split)
    CAM_ADAPT_CLIP,
    CAM_LOG_MAX,
    CAM_MAX_AGE_LIMIT,
    CAM_TIME_EPS,
    FUSED_HISTORY,
    FusedEstimator)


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
           "correct", "innovation_nis", "FUSED_HISTORY", "CAM_MAX_AGE_LIMIT", "MEAS_AGE_MAX", "readings_now",
           "accel_from_torque", "accel_and_torque_gain", "pose_kappa", "joints_inconsistency", "STATUS_OK", "STATUS_NONFINITE", "STATUS_OUT_OF_RANGE",
           "STATUS_NO_ASSEMBLY", "STATUS_DIVERGED"]
