/* estimators.c - what every pose estimator shares (configuration, the pose's kappa and assembly mode, the
 * interface the controller calls) and the paper's DGM (est.method 0); the EKF is in estimator_ekf.c, the camera
 * fusion in estimator_fused.c. A line-by-line port of controller/estimators.py. Layer: model (FiveBarController). */
#include <stddef.h>

#include "controller/estimators_internal.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#define PI 3.14159265358979323846264338327950288
#define TWO_PI 6.283185307179586476925286766559

double ctrl_wrap(double a) { return a - TWO_PI * floor((a + PI) / TWO_PI); }

int ctrl_readings_now(const double q[2], const double age[2], const double dq[2], double out[2])
{
    out[0] = q[0];
    out[1] = q[1];
    if (age[0] == 0.0 && age[1] == 0.0) return 0;
    out[0] = q[0] + age[0] * dq[0];
    out[1] = q[1] + age[1] * dq[1];
    return 1;
}

void ctrl_est_set(CtrlEstimate *o, const double x[2], const double v[2], double kappa, int mode, int status)
{
    o->x[0] = x[0]; o->x[1] = x[1];
    o->v[0] = v[0]; o->v[1] = v[1];
    o->kappa = kappa;
    o->assembly_mode = mode;
    o->status = status;
    if (status == CTRL_STATUS_OK) o->message[0] = '\0';
}

/* (qa, kappa) of pose x in working modes wm (estimators.pose_kappa): IGM then det(A_r)/(l1d l2d). */
int ctrl_est_pose_kappa(const FbParams *p, const double x[2], const int32_t wm32[2], double *kappa)
{
    const int wm[2] = {wm32[0], wm32[1]};
    double qa[2];
    int leg;
    const int st = fb_igm(p, x, wm, qa, &leg);
    if (st != FB_OK) return st;
    *kappa = fb_kappa(p, qa, x);
    return FB_OK;
}

int ctrl_joints_inconsistent(const FbParams *p, const double q[2], char *msg, size_t size)
{
    double e1[2], e2[2], e, miss, m1, m2;
    const double l1 = p->leg[0].ld, l2 = p->leg[1].ld, lmin = l1 < l2 ? l1 : l2;
    fb_elbows(p, q, e1, e2);
    e = hypot(e2[0] - e1[0], e2[1] - e1[1]);
    if (e < FB_DEGENERATE_TOL * lmin) {
        snprintf(msg, size, "q = (%g, %g): the elbows coincide", q[0], q[1]);
        return 1;
    }
    m1 = e - (l1 + l2);
    m2 = fabs(l1 - l2) - e;
    miss = m1 > m2 ? m1 : m2;
    if (miss > FB_DGM_CLAMP_TOL * lmin && miss > CTRL_ASSEMBLY_MISS_TOL) {
        snprintf(msg, size, "q = (%g, %g) puts the elbows %g m apart: the distal links (%g, %g m) cannot meet", q[0],
                 q[1], e, l1, l2);
        return 1;
    }
    return 0;
}

void ctrl_est_configure(CtrlEstimator *e, int method, int pose_source, const int wm[2], double eps, double fc,
                        double hysteresis, double counts_per_rev, double noise_std, double accel_std,
                        double pose_std, double model_std, double cam_std, double cam_gate)
{
    memset(e, 0, sizeof *e);
    e->method = method;
    e->use_external = pose_source == 1;
    e->fused = method == 1 && pose_source == 2;
    e->n = e->fused ? 6 : 4;
    e->model_std = model_std;
    e->h_newest = -1;
    e->cam_t_last = -HUGE_VAL;
    {
        const double cs = cam_std > 1e-9 ? cam_std : 1e-9;
        e->R_cam = cs * cs;
    }
    e->gate = cam_gate;
    e->R_hat = e->R_cam;
    e->cam_C[0] = e->cam_C[3] = 1.0;
    e->cam_max_age = CTRL_CAM_MAX_AGE_LIMIT;
    e->wm[0] = wm[0];
    e->wm[1] = wm[1];
    e->hysteresis = hysteresis;
    e->eps = eps;
    e->fc = fc;
    e->h2_min = INFINITY;
    e->kin_x[0] = e->kin_x[1] = NAN;
    e->accel_std = accel_std;
    if (e->use_external) {
        const double ps = pose_std > 1e-9 ? pose_std : 1e-9;
        e->R = ps * ps;
    } else {
        const double D = counts_per_rev > 0.0 ? TWO_PI / counts_per_rev : 0.0;
        /* quantisation (uniform, D^2/12) + noise; a floor keeps S invertible when ideal */
        /* + the kinematic model's own uncertainty (calibration), see est.model_std in estimators.py */
        e->R = D * D / 12.0 + noise_std * noise_std + model_std * model_std + 1e-18;
    }
}

int ctrl_est_kinematics(CtrlEstimator *e, const FbParams *p, const double x[2], double qa[2], double Ji[4], FbTrig *t,
                        int *leg)
{
    if (!(x[0] == e->kin_x[0] && x[1] == e->kin_x[1])) {
        const int wm[2] = {e->wm[0], e->wm[1]};
        int l = 0;
        e->kin_status = fb_igm_trig(p, x, wm, e->kin_qa, &e->kin_trig, &l);
        e->kin_leg = l;
        if (e->kin_status == FB_OK) {
            fb_trig_passive(p, x, &e->kin_trig);
            e->kin_status = fb_J_inv_trig(p, &e->kin_trig, x, e->kin_Ji);
        }
        e->kin_x[0] = x[0];
        e->kin_x[1] = x[1];
    }
    qa[0] = e->kin_qa[0]; qa[1] = e->kin_qa[1];
    memcpy(Ji, e->kin_Ji, sizeof e->kin_Ji);
    if (t) *t = e->kin_trig;
    if (leg) *leg = e->kin_leg;
    return e->kin_status;
}

/* Assembly-mode decision: sign(kappa_est), changed only once |kappa_est| > hysteresis; logged. */
int ctrl_est_decide_mode(CtrlEstimator *e, double t, double kappa, CtrlEstLogFn log, void *ctx)
{
    if (e->mode == 0) {
        e->mode = kappa >= 0.0 ? 1 : -1;
    } else if (kappa * e->mode < -e->hysteresis) {
        const int old = e->mode;
        e->mode = -e->mode;
        if (log) log(ctx, t, "assembly mode", old, e->mode, kappa, NULL);
    }
    return e->mode;
}

/* ------------------------------------------------------------------ the paper's DGM (est.method 0) */

static void dgm_finish(CtrlEstimator *e, const FbParams *p, double t, CtrlEstimate *o, CtrlEstLogFn log, void *ctx)
{
    double k;
    int mode;
    if (ctrl_est_pose_kappa(p, e->x, e->wm, &k) != FB_OK) {
        snprintf(o->message, sizeof o->message, "estimate (%g, %g) out of reach in working modes (%d, %d)", e->x[0],
                 e->x[1], (int)e->wm[0], (int)e->wm[1]);
        ctrl_est_set(o, e->x, e->v, e->kappa, e->mode, CTRL_STATUS_OUT_OF_RANGE);
        return;
    }
    e->kappa = k;
    mode = e->use_external ? ctrl_est_decide_mode(e, t, e->kappa, log, ctx) : e->mode;
    ctrl_est_set(o, e->x, e->v, e->kappa, mode, CTRL_STATUS_OK);
}

double ctrl_quadratic_slope(const double *t, const double *y, int n, int stride)
{
    const double span = t[n - 1] - t[0];
    double S0 = 0.0, S1 = 0.0, S2 = 0.0, S3 = 0.0, S4 = 0.0, T0 = 0.0, T1 = 0.0, T2 = 0.0, det, det1;
    int k;
    if (!(span > 0.0)) return 0.0;
    for (k = 0; k < n; k++) {
        const double u = (t[k] - t[n - 1]) / span, u2 = u * u, yk = y[k * stride];
        S0 += 1.0;
        S1 += u;
        S2 += u2;
        S3 += u2 * u;
        S4 += u2 * u2;
        T0 += yk;
        T1 += yk * u;
        T2 += yk * u2;
    }
    det = S0 * (S2 * S4 - S3 * S3) - S1 * (S1 * S4 - S3 * S2) + S2 * (S1 * S3 - S2 * S2);
    if (det == 0.0) return 0.0;
    det1 = S0 * (T1 * S4 - S3 * T2) - T0 * (S1 * S4 - S3 * S2) + S2 * (S1 * T2 - T1 * S2);
    return det1 / det / span;
}

/* The branch strictly nearer ref, the current one on a tie (estimators._nearest) */
static int nearest(const double xp[2], const double xm[2], const double ref[2], int current)
{
    const double dp = (xp[0] - ref[0]) * (xp[0] - ref[0]) + (xp[1] - ref[1]) * (xp[1] - ref[1]);
    const double dm = (xm[0] - ref[0]) * (xm[0] - ref[0]) + (xm[1] - ref[1]) * (xm[1] - ref[1]);
    return dp < dm ? 1 : dm < dp ? -1 : current;
}

/* DGMEstimator._velocity */
static void dgm_velocity(CtrlEstimator *e, double t, const double x[2], int flipped)
{
    int k;
    if (flipped) {
        e->vel_n = 1;
        e->vel_t[0] = t;
        e->vel_x[0][0] = x[0];
        e->vel_x[0][1] = x[1];
        return;
    }
    if (!e->use_external) {
        if (e->vel_n == CTRL_DGM_VEL_WINDOW) {
            memmove(e->vel_t, e->vel_t + 1, (CTRL_DGM_VEL_WINDOW - 1) * sizeof e->vel_t[0]);
            memmove(e->vel_x, e->vel_x + 1, (CTRL_DGM_VEL_WINDOW - 1) * sizeof e->vel_x[0]);
            e->vel_n--;
        }
        e->vel_t[e->vel_n] = t;
        e->vel_x[e->vel_n][0] = x[0];
        e->vel_x[e->vel_n][1] = x[1];
        e->vel_n++;
        if (e->vel_n == CTRL_DGM_VEL_WINDOW) {
            for (k = 0; k < 2; k++) e->v[k] = ctrl_quadratic_slope(e->vel_t, &e->vel_x[0][k], e->vel_n, 2);
            return;
        }
    }
    if (e->H > 0.0) {
        const double alpha = 1.0 - exp(-2.0 * PI * e->fc * e->H);
        for (k = 0; k < 2; k++) {
            const double vraw = (x[k] - e->x[k]) / e->H;
            e->v[k] = e->v[k] + alpha * (vraw - e->v[k]);
        }
    }
}

static void dgm_update(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *o,
                       CtrlEstLogFn log, void *ctx)
{
    double x[2], q[2];
    int flipped = 0;
    ctrl_readings_now(m->q, m->q_age, m->dq, q); /* each reading brought to t (DGMEstimator) */
    if (e->use_external) {
        x[0] = m->x_ext[0];
        x[1] = m->x_ext[1];
    } else {
        double xp[2], xm[2];
        const char *why;
        char msg[200];
        int new_mode;
        double h2 = 0.0, shift = 0.0;
        const double lmin = p->leg[0].ld < p->leg[1].ld ? p->leg[0].ld : p->leg[1].ld;
        const double miss_tol = FB_DGM_CLAMP_TOL * lmin > CTRL_ASSEMBLY_MISS_TOL ? FB_DGM_CLAMP_TOL * lmin
                                                                                 : CTRL_ASSEMBLY_MISS_TOL;
        if (ctrl_joints_inconsistent(p, q, msg, sizeof msg)) {
            snprintf(o->message, sizeof o->message, "DGM: %s", msg);
            ctrl_est_set(o, e->x, e->v, e->kappa, e->mode, CTRL_STATUS_NO_ASSEMBLY);
            return;
        }
        if (fb_dgm_tol(p, q, 1, miss_tol, 0.0, xp, NULL, &h2) != FB_OK) {
            snprintf(o->message, sizeof o->message, "DGM: q = (%g, %g) fits no assembly", q[0], q[1]);
            ctrl_est_set(o, e->x, e->v, e->kappa, e->mode, CTRL_STATUS_NO_ASSEMBLY);
            return;
        }
        /* DGMEstimator._h2_shift */
        if (fabs(e->kappa) >= e->eps) {
            e->h2_min = INFINITY;
        } else {
            if (h2 < e->h2_min) e->h2_min = h2;
            if (e->h2_min < 0.0) shift = e->h2_min * (1.0 - fabs(e->kappa) / e->eps);
        }
        if (fb_dgm_tol(p, q, 1, miss_tol, shift, xp, NULL, NULL) != FB_OK ||
            fb_dgm_tol(p, q, -1, miss_tol, shift, xm, NULL, NULL) != FB_OK) {
            snprintf(o->message, sizeof o->message, "DGM: q = (%g, %g) fits no assembly", q[0], q[1]);
            ctrl_est_set(o, e->x, e->v, e->kappa, e->mode, CTRL_STATUS_NO_ASSEMBLY);
            return;
        }
        /* DGMEstimator._branch: continuity outside the band; in it the branch nearest the reference pose */
        if (fabs(e->kappa) >= e->eps) {
            new_mode = nearest(xp, xm, e->x, e->mode);
            why = "nearest the previous estimate";
        } else if (!m->has_ref) {
            new_mode = nearest(xp, xm, e->x, e->mode);
            why = "nearest the previous estimate (no reference pose)";
        } else {
            new_mode = nearest(xp, xm, m->x_ref, e->mode);
            why = "nearest the reference pose";
        }
        x[0] = new_mode == 1 ? xp[0] : xm[0];
        x[1] = new_mode == 1 ? xp[1] : xm[1];
        if (new_mode != e->mode) {
            if (log) log(ctx, t, "DGM branch", e->mode, new_mode, e->kappa, why);
            e->mode = new_mode;
            flipped = 1;
        }
    }
    dgm_velocity(e, t, x, flipped);
    e->x[0] = x[0];
    e->x[1] = x[1];
    dgm_finish(e, p, t, o, log, ctx);
}

/* ------------------------------------------------------------------ the interface */

void ctrl_est_initialize(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, const double v0[2],
                         int assembly_mode, CtrlEstimate *out, CtrlEstLogFn log, void *ctx)
{
    double x[2];
    static const double zero[2] = {0.0, 0.0};
    out->note[0] = '\0';
    if (e->use_external) {
        x[0] = m->x_ext[0];
        x[1] = m->x_ext[1];
    } else if (fb_dgm(p, m->q, assembly_mode, x, NULL) != FB_OK) {
        snprintf(out->message, sizeof out->message, "DGM: q = (%g, %g) fits no assembly in mode %+d", m->q[0], m->q[1],
                 assembly_mode);
        ctrl_est_set(out, zero, zero, 0.0, assembly_mode, CTRL_STATUS_NO_ASSEMBLY);
        return;
    }
    if (!e->use_external && e->method == 0) { /* the readings brought to t, when they are aged (DGMEstimator) */
        double q[2], xq[2];
        if (ctrl_readings_now(m->q, m->q_age, m->dq, q)) {
            if (fb_dgm(p, q, assembly_mode, xq, NULL) != FB_OK) {
                snprintf(out->message, sizeof out->message, "DGM: q = (%g, %g) fits no assembly in mode %+d", q[0],
                         q[1], assembly_mode);
                ctrl_est_set(out, x, zero, 0.0, assembly_mode, CTRL_STATUS_NO_ASSEMBLY);
                return;
            }
            x[0] = xq[0];
            x[1] = xq[1];
        }
    }
    e->mode = assembly_mode;
    if (e->method == 0) {
        e->x[0] = x[0]; e->x[1] = x[1];
        e->v[0] = v0[0]; e->v[1] = v0[1];
        e->x_pred[0] = x[0]; e->x_pred[1] = x[1];
        e->vel_n = 1;
        e->vel_t[0] = t;
        e->vel_x[0][0] = x[0]; e->vel_x[0][1] = x[1];
        dgm_finish(e, p, t, out, log, ctx);
    } else {
        int i;
        const int n = e->n;
        for (i = 0; i < n; i++) e->X[i] = 0.0;
        e->X[0] = x[0]; e->X[1] = x[1]; e->X[2] = v0[0]; e->X[3] = v0[1];
        for (i = 0; i < n * n; i++) e->P[i] = 0.0;
        e->P[0] = e->P[n + 1] = CTRL_EKF_P0_POS * CTRL_EKF_P0_POS;
        e->P[2 * n + 2] = e->P[3 * n + 3] = CTRL_EKF_P0_VEL * CTRL_EKF_P0_VEL;
        if (n == 6) e->P[4 * n + 4] = e->P[5 * n + 5] = e->model_std * e->model_std; /* the bias: 0 +- est.model_std */
        ctrl_ekf_update(e, p, t, m, out, log, ctx);
    }
}

void ctrl_est_update(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *out,
                     CtrlEstLogFn log, void *ctx)
{
    out->note[0] = '\0';
    if (e->method == 0) dgm_update(e, p, t, m, out, log, ctx);
    else ctrl_ekf_update(e, p, t, m, out, log, ctx);
}

void ctrl_est_predict(CtrlEstimator *e, const FbParams *p, const double tau[2], double H)
{
    if (e->method == 0) {
        e->H = H;
        e->x_pred[0] = e->x[0] + H * e->v[0];
        e->x_pred[1] = e->x[1] + H * e->v[1];
    } else {
        ctrl_ekf_predict(e, p, tau, H);
    }
}
