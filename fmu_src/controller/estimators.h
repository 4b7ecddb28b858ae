/* estimators.h - the pose estimators of FiveBarController (controller/estimators.py), chosen by
 * (est.method, est.pose_source). Layer: model (FiveBarController), on the five-bar core.
 *
 * Three calls per communication step, in this order (design section 7):
 *   ctrl_est_update(meas at t_k)  -> estimate (x, x') at t_k, kappa, assembly mode
 *   ... the law computes tau_k from the estimate ...
 *   ctrl_est_predict(tau_k, H)    -> prior for t_k + H (EKF: the model's forward dynamics)
 * est.method 0: the paper's DGM of the encoders (both branches, continuity; in |kappa| < est.eps the branch
 * nearest the reference pose x_d(t_k); circles missing by up to max(FB_DGM_CLAMP_TOL l_d, CTRL_ASSEMBLY_MISS_TOL)
 * meet at their closest point, beyond it status 3; in the band the discriminant is corrected by the least one
 * seen since entering it when negative, weighted by 1 - |kappa|/est.eps (DGMEstimator._h2_shift); velocity: the slope now of the least-squares parabola through
 * the last CTRL_DGM_VEL_WINDOW poses, a first-order low-pass of the finite difference (alpha = 1 - exp(-2 pi fc H))
 * before the window is full and for the external pose; a change of branch restarts the window and keeps v).
 * est.method 1: EKF on X = (x, y, vx, vy); prediction with the model's friction sub-stepped (stable where it
 * is stiff, at rest), F of that discretisation; measurement q = IGM(x) (pose_source 0) or x (pose_source 1),
 * Joseph-form update, divergence after NIS_COUNT innovations r^T S^-1 r > NIS_LIMIT in a row.
 * Aged joint readings (q11_meas_age, q21_meas_age, CtrlMeasurement.q_age; issue 23): the EKF compares reading i
 * with its state brought back to the reading's time with its own velocity, h_i = IGM_i(x) - a_i (J_inv v)_i,
 * Hm_i = [J_inv_i, -a_i J_inv_i]; the DGM takes q + a dq_meas (ctrl_readings_now: the rates sampled with the
 * readings). Both ages 0: exactly the estimators without them.
 * est.method 1, est.pose_source 2 (fused, estimators.FusedEstimator): the encoder EKF plus the delayed external
 * sensor: a ring of the last CTRL_FUSED_HISTORY steps (posterior X, P, the step's transition A = (I - K Hm) F); a
 * new sample taken at t_m = t - cam_age corrects the entry with the latest t_j <= t_m (h = x_j + (t_m - t_j) v_j),
 * then that correction is carried to now through the stored transitions (G_i = A_i G_(i-1), X_i += G_i S^-1 r,
 * P_i -= G_i S^-1 G_i^T, G_j = P_j Hm^T: the delayed-measurement update of the linearised filter); a Mahalanobis gate
 * (est.cam_gate) rejects outliers (counted, logged). The sample is the pose in the sensor's frame (est.cam_offset_x/y,
 * est.cam_rotation: h = R(-rotation) (x - offset)); one older than est.cam_max_age or the history is dropped
 * (cam_dropped); est.cam_adapt > 0: the noise variance used is max(est.cam_std^2, the innovation-based estimate).
 * The struct is plain values (part of the FMU state); the history lives in it: nothing is allocated. */
#ifndef CTRL_ESTIMATORS_H
#define CTRL_ESTIMATORS_H

#include <stdint.h>

#include "core/fivebar.h"

#include <stddef.h>

#define CTRL_NIS_LIMIT 100.0 /* = estimators.NIS_LIMIT */
#define CTRL_NIS_COUNT 20    /* = estimators.NIS_COUNT */
#define CTRL_EKF_P0_POS 1e-4 /* m, initial position std */
#define CTRL_EKF_P0_VEL 1e-3 /* m/s, initial velocity std */
#define CTRL_EKF_NMAX 6         /* state size: 4 (x, y, vx, vy), 6 fused (+ the joint-space model bias b1, b2) */
#define CTRL_FUSED_BIAS_TIME 1.0 /* = estimators.FUSED_BIAS_TIME (s) */
#define CTRL_FUSED_HISTORY 512 /* = estimators.FUSED_HISTORY (steps): fixed, part of the FMU state */
#define CTRL_CAM_MAX_AGE_LIMIT 0.5 /* = estimators.CAM_MAX_AGE_LIMIT (s): est.cam_max_age at most */
#define CTRL_CAM_ADAPT_CLIP 9.0    /* = estimators.CAM_ADAPT_CLIP */
#define CTRL_CAM_LOG_MAX 20   /* = estimators.CAM_LOG_MAX */
#define CTRL_CAM_TIME_EPS 1e-9 /* = estimators.CAM_TIME_EPS (s) */
#define CTRL_FRICTION_SUBSTEP_BOUND 0.5 /* = estimators.FRICTION_SUBSTEP_BOUND */
#define CTRL_FRICTION_SUBSTEPS_MAX 64   /* = estimators.FRICTION_SUBSTEPS_MAX */
#define CTRL_DGM_VEL_WINDOW 10 /* = estimators.VEL_WINDOW (poses) */
#define CTRL_MEAS_AGE_MAX 0.05 /* = estimators.MEAS_AGE_MAX (s): the oldest joint reading the estimators take */

/* status codes of the controller (python_controller) the estimators return */
#define CTRL_STATUS_OK 0
#define CTRL_STATUS_NONFINITE 1
#define CTRL_STATUS_OUT_OF_RANGE 2
#define CTRL_STATUS_NO_ASSEMBLY 3
#define CTRL_STATUS_DIVERGED 4
#define CTRL_STATUS_BAD_TORQUE 5
#define CTRL_STATUS_WAITING 6

/* An event to log (assembly mode / DGM branch change, why: its reason or NULL), reported to the caller instead of
 * logged here. */
typedef void (*CtrlEstLogFn)(void *ctx, double t, const char *what, int old_mode, int new_mode, double kappa,
                             const char *why);

/* One step of the fused estimator's history: the posterior at t and the step's transition A = (I - K Hm) F from
 * the entry before (row-major, stride CTRL_EKF_NMAX): a change of that posterior times A is the change of this one. */
typedef struct {
    double t, X[CTRL_EKF_NMAX], P[CTRL_EKF_NMAX * CTRL_EKF_NMAX], A[CTRL_EKF_NMAX * CTRL_EKF_NMAX];
} CtrlHistEntry;

typedef struct {
    int32_t method;       /* 0 paper DGM, 1 EKF */
    int32_t use_external; /* est.pose_source = 1 */
    int32_t wm[2];        /* working modes */
    int32_t mode;         /* assembly mode (0 = undecided) */
    int32_t nis_run;
    double hysteresis, t;
    double kappa;
    /* DGM */
    double eps, fc, H;
    double x[2], v[2], x_pred[2];
    double h2_min;        /* the least DGM discriminant since the estimate entered the band (INFINITY: none) */
    int32_t vel_n;        /* poses in the velocity window (oldest first) */
    double vel_t[CTRL_DGM_VEL_WINDOW], vel_x[CTRL_DGM_VEL_WINDOW][2];
    /* EKF */
    double R, accel_std;
    int32_t n;            /* EKF state size: 4, or 6 (fused) */
    double model_std;
    double X[CTRL_EKF_NMAX], P[CTRL_EKF_NMAX * CTRL_EKF_NMAX]; /* P row-major with stride n */
    double nis;
    double F_sx[4], F_phi[4]; /* the last prediction's F = [[I, F_sx, 0], [0, F_phi, 0], [0, 0, I]] (2x2 blocks) */
    /* IGM, its pose's sines and cosines and J_inv of the last pose asked (ctrl_est_kinematics): the posterior's,
     * wanted by kappa, the law's state and the prediction alike; kin_x NaN: none */
    double kin_x[2], kin_qa[2], kin_Ji[4];
    FbTrig kin_trig;
    int32_t kin_status, kin_leg;
    /* fused (est.pose_source 2) */
    int32_t fused;
    int32_t h_newest, h_count;
    int32_t cam_used, cam_rejected, cam_dropped, cam_logged;
    double R_cam, gate, cam_t_last, cam_nis;
    double cam_offset[2], cam_C[4]; /* the sensor frame: origin, R(-est.cam_rotation) row-major */
    double cam_max_age, cam_adapt, R_hat;
    double A_step[CTRL_EKF_NMAX * CTRL_EKF_NMAX]; /* the transition of the step being corrected (ctrl_fused_transition) */
    CtrlHistEntry hist[CTRL_FUSED_HISTORY];
} CtrlEstimator;

typedef struct {
    double q[2];     /* q11_meas, q21_meas */
    double dq[2];    /* dq11_meas, dq21_meas (sampled with q: the DGM brings an aged q to t with them) */
    double q_age[2]; /* q11_meas_age, q21_meas_age: q[i] was sampled at t - q_age[i] (s) */
    double x_ext[2]; /* x_meas, y_meas */
    double z_cam[2]; /* x_cam, y_cam: the delayed external sensor's latest sample (fused) */
    int32_t cam_valid;
    double cam_age;
    double x_ref[2]; /* the reference pose x_d at the sample (the DGM's branch rule in the band) */
    int32_t has_ref; /* 0: x_ref unset (the band keeps continuity) */
} CtrlMeasurement;

typedef struct {
    double x[2], v[2], kappa;
    int32_t assembly_mode;
    int32_t status;
    char message[256];
    char note[256]; /* a sensor sample rejected or dropped, to log ("" none; fused) */
} CtrlEstimate;

/* Configure (make_estimator); settings as the controller's parameters. */
void ctrl_est_configure(CtrlEstimator *e, int method, int pose_source, const int wm[2], double eps, double fc,
                        double hysteresis, double counts_per_rev, double noise_std, double accel_std,
                        double pose_std, double model_std, double cam_std, double cam_gate);
/* The fused estimator's sensor (after ctrl_est_configure): its frame, the oldest sample taken, the window of the
 * innovation-based noise estimate (0: off). */
void ctrl_est_configure_camera(CtrlEstimator *e, const double offset[2], double rotation, double max_age,
                               double adapt);
/* The sensor noise variance the fused filter uses (FusedEstimator.cam_variance). */
double ctrl_est_cam_variance(const CtrlEstimator *e);
void ctrl_est_initialize(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, const double v0[2],
                         int assembly_mode, CtrlEstimate *out, CtrlEstLogFn log, void *ctx);
void ctrl_est_update(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *out,
                     CtrlEstLogFn log, void *ctx);
void ctrl_est_predict(CtrlEstimator *e, const FbParams *p, const double tau[2], double H);
/* qa = IGM(x) in the estimator's working modes, the pose's FbTrig (fb_igm_trig, fb_trig_passive; t may be NULL)
 * and J_inv there, remembered for the same x (the posterior's are asked three times a step): FB_OK;
 * FB_ERR_SINGULAR: qa and t valid, J_inv not (B singular, Type 1); else fb_igm's status, leg the leg out of reach. */
int ctrl_est_kinematics(CtrlEstimator *e, const FbParams *p, const double x[2], double qa[2], double Ji[4], FbTrig *t,
                        int *leg);

/* dy/dt at t[n-1] of the least-squares parabola through (t, y) (estimators.quadratic_slope). */
double ctrl_quadratic_slope(const double *t, const double *y, int n, int stride);
/* The joint readings q, sampled age = (a1, a2) before now, brought to now with the rates dq sampled with them,
 * q + a dq, into out (estimators.readings_now); 0 (out = q) when both ages are 0, else 1. */
int ctrl_readings_now(const double q[2], const double age[2], const double dq[2], double out[2]);
/* Angle to (-pi, pi] (estimators._wrap). */
double ctrl_wrap(double a);
/* Why the joint readings fit no assembly (estimators.joints_inconsistency); 0 and msg untouched when they do. */
/* A DGM-circle miss up to this is calibration, not a fault (controller/estimators.py ASSEMBLY_MISS_TOL). */
#define CTRL_ASSEMBLY_MISS_TOL 1e-3
int ctrl_joints_inconsistent(const FbParams *p, const double q[2], char *msg, size_t size);

#endif /* CTRL_ESTIMATORS_H */
