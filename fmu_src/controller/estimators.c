/* estimators.c - the paper's DGM estimator and our EKF, a line-by-line port of controller/estimators.py.
 * Layer: model (FiveBarController). */
#include <stddef.h>

#include "controller/estimators.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#define PI 3.14159265358979323846264338327950288
#define TWO_PI 6.283185307179586476925286766559

double ctrl_wrap(double a) { return a - TWO_PI * floor((a + PI) / TWO_PI); }

static void set_est(CtrlEstimate *o, const double x[2], const double v[2], double kappa, int mode, int status)
{
    o->x[0] = x[0]; o->x[1] = x[1];
    o->v[0] = v[0]; o->v[1] = v[1];
    o->kappa = kappa;
    o->assembly_mode = mode;
    o->status = status;
    if (status == CTRL_STATUS_OK) o->message[0] = '\0';
}

/* (qa, kappa) of pose x in working modes wm (estimators.pose_kappa): IGM then det(A_r)/(l1d l2d). */
static int pose_kappa(const FbParams *p, const double x[2], const int32_t wm32[2], double *kappa)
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

/* Assembly-mode decision: sign(kappa_est), changed only once |kappa_est| > hysteresis; logged. */
static int decide_mode(CtrlEstimator *e, double t, double kappa, CtrlEstLogFn log, void *ctx)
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
    if (pose_kappa(p, e->x, e->wm, &k) != FB_OK) {
        snprintf(o->message, sizeof o->message, "estimate (%g, %g) out of reach in working modes (%d, %d)", e->x[0],
                 e->x[1], (int)e->wm[0], (int)e->wm[1]);
        set_est(o, e->x, e->v, e->kappa, e->mode, CTRL_STATUS_OUT_OF_RANGE);
        return;
    }
    e->kappa = k;
    mode = e->use_external ? decide_mode(e, t, e->kappa, log, ctx) : e->mode;
    set_est(o, e->x, e->v, e->kappa, mode, CTRL_STATUS_OK);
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
    double x[2];
    int flipped = 0;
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
        if (ctrl_joints_inconsistent(p, m->q, msg, sizeof msg)) {
            snprintf(o->message, sizeof o->message, "DGM: %s", msg);
            set_est(o, e->x, e->v, e->kappa, e->mode, CTRL_STATUS_NO_ASSEMBLY);
            return;
        }
        if (fb_dgm_tol(p, m->q, 1, miss_tol, 0.0, xp, NULL, &h2) != FB_OK) {
            snprintf(o->message, sizeof o->message, "DGM: q = (%g, %g) fits no assembly", m->q[0], m->q[1]);
            set_est(o, e->x, e->v, e->kappa, e->mode, CTRL_STATUS_NO_ASSEMBLY);
            return;
        }
        /* DGMEstimator._h2_shift */
        if (fabs(e->kappa) >= e->eps) {
            e->h2_min = INFINITY;
        } else {
            if (h2 < e->h2_min) e->h2_min = h2;
            if (e->h2_min < 0.0) shift = e->h2_min * (1.0 - fabs(e->kappa) / e->eps);
        }
        if (fb_dgm_tol(p, m->q, 1, miss_tol, shift, xp, NULL, NULL) != FB_OK ||
            fb_dgm_tol(p, m->q, -1, miss_tol, shift, xm, NULL, NULL) != FB_OK) {
            snprintf(o->message, sizeof o->message, "DGM: q = (%g, %g) fits no assembly", m->q[0], m->q[1]);
            set_est(o, e->x, e->v, e->kappa, e->mode, CTRL_STATUS_NO_ASSEMBLY);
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

/* ------------------------------------------------------------------ our EKF (est.method 1) */

static void ekf_est(CtrlEstimator *e, const FbParams *p, int status, CtrlEstimate *o, CtrlEstLogFn log, void *ctx)
{
    const double x[2] = {e->X[0], e->X[1]};
    const double v[2] = {e->X[2], e->X[3]};
    int mode;
    if (status == CTRL_STATUS_OK) {
        double k;
        if (pose_kappa(p, x, e->wm, &k) != FB_OK) {
            status = CTRL_STATUS_DIVERGED;
            snprintf(o->message, sizeof o->message, "estimate left the workspace: (%g, %g) out of reach", x[0], x[1]);
        } else {
            e->kappa = k;
        }
    }
    mode = status == CTRL_STATUS_OK ? decide_mode(e, e->t, e->kappa, log, ctx) : e->mode;
    set_est(o, x, v, e->kappa, mode, status);
}

/* (r^T S^-1 r, S^-1, P Hm^T) with S = Hm P Hm^T + R I (estimators.innovation_nis). */
/* n: the state size; P n x n, Hm 2 x n, PHt n x 2, all row-major. */
static double ekf_nis(int n, const double *P, const double r[2], const double *Hm, double R, double Sinv[4],
                      double *PHt)
{
    double S[4], det;
    int i, j, k;
    /* PHt = P Hm^T (n x 2); S = Hm PHt + R I (2x2) */
    for (i = 0; i < n; i++)
        for (j = 0; j < 2; j++) {
            double acc = 0.0;
            for (k = 0; k < n; k++) acc += P[i * n + k] * Hm[j * n + k];
            PHt[i * 2 + j] = acc;
        }
    for (i = 0; i < 2; i++)
        for (j = 0; j < 2; j++) {
            double acc = 0.0;
            for (k = 0; k < n; k++) acc += Hm[i * n + k] * PHt[k * 2 + j];
            S[i * 2 + j] = acc;
        }
    S[0] += R;
    S[3] += R;
    det = S[0] * S[3] - S[1] * S[2];
    Sinv[0] = S[3] / det; Sinv[1] = -S[1] / det;
    Sinv[2] = -S[2] / det; Sinv[3] = S[0] / det;
    return (r[0] * Sinv[0] + r[1] * Sinv[2]) * r[0] + (r[0] * Sinv[1] + r[1] * Sinv[3]) * r[1];
}

/* The EKF correction of (X, P) by r = z - h(X), Hm = dh/dX, noise R I, Joseph form, symmetrised
 * (estimators.correct); returns r^T S^-1 r before the correction. */
static double ekf_correct(int n, double *X, double *P, const double r[2], const double *Hm, double R)
{
    enum { N = CTRL_EKF_NMAX };
    double PHt[2 * N], Sinv[4], K[2 * N], IKH[N * N], T1[N * N], Pn[N * N];
    const double nis = ekf_nis(n, P, r, Hm, R, Sinv, PHt);
    int i, j, k;
    /* K = PHt Sinv (n x 2); X += K r */
    for (i = 0; i < n; i++) {
        K[i * 2 + 0] = PHt[i * 2 + 0] * Sinv[0] + PHt[i * 2 + 1] * Sinv[2];
        K[i * 2 + 1] = PHt[i * 2 + 0] * Sinv[1] + PHt[i * 2 + 1] * Sinv[3];
    }
    for (i = 0; i < n; i++) X[i] = X[i] + (K[i * 2 + 0] * r[0] + K[i * 2 + 1] * r[1]);
    /* Joseph form: P = (I - K Hm) P (I - K Hm)^T + R K K^T, then symmetrised */
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++)
            IKH[i * n + j] = (i == j ? 1.0 : 0.0) - (K[i * 2 + 0] * Hm[j] + K[i * 2 + 1] * Hm[n + j]);
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (k = 0; k < n; k++) acc += IKH[i * n + k] * P[k * n + j];
            T1[i * n + j] = acc;
        }
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (k = 0; k < n; k++) acc += T1[i * n + k] * IKH[j * n + k];
            Pn[i * n + j] = acc + R * (K[i * 2 + 0] * K[j * 2 + 0] + K[i * 2 + 1] * K[j * 2 + 1]);
        }
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) P[i * n + j] = 0.5 * (Pn[i * n + j] + Pn[j * n + i]);
    return nis;
}

/* (r, Hm) of the sample at X (EKFEstimator._innovation): the external pose, or q = IGM(x), Hm = [J_inv, 0];
 * CTRL_STATUS_DIVERGED with the reason in msg when x is out of reach or on a Type 1 singularity. */
static int ekf_innovation(const CtrlEstimator *e, const FbParams *p, const double *X, const double q[2],
                          const double x_ext[2], double r[2], double *Hm, char *msg, size_t size)
{
    const double x[2] = {X[0], X[1]};
    const int n = e->n;
    int i;
    for (i = 0; i < 2 * n; i++) Hm[i] = 0.0;
    if (e->use_external) {
        r[0] = x_ext[0] - x[0];
        r[1] = x_ext[1] - x[1];
        Hm[0] = 1.0;
        Hm[n + 1] = 1.0;
    } else {
        double qa[2], Ji[4];
        int leg;
        const int wm[2] = {e->wm[0], e->wm[1]};
        if (fb_igm(p, x, wm, qa, &leg) != FB_OK) {
            if (msg) snprintf(msg, size, "estimate left the workspace: (%g, %g) out of reach of leg %d", x[0], x[1], leg);
            return CTRL_STATUS_DIVERGED;
        }
        if (n == 6) { /* fused: q = IGM(x) + b */
            r[0] = ctrl_wrap(q[0] - qa[0] - X[4]);
            r[1] = ctrl_wrap(q[1] - qa[1] - X[5]);
            Hm[4] = 1.0;
            Hm[n + 5] = 1.0;
        } else {
            r[0] = ctrl_wrap(q[0] - qa[0]);
            r[1] = ctrl_wrap(q[1] - qa[1]);
        }
        if (fb_J_inv(p, qa, x, Ji) != FB_OK) { /* B singular: the estimate sits on a Type 1 singularity */
            if (msg) snprintf(msg, size, "estimate (%g, %g) at a Type 1 singularity (B singular)", x[0], x[1]);
            return CTRL_STATUS_DIVERGED;
        }
        Hm[0] = Ji[0]; Hm[1] = Ji[1];
        Hm[n] = Ji[2]; Hm[n + 1] = Ji[3];
    }
    return CTRL_STATUS_OK;
}

/* The correction with the sample at t (EKFEstimator._encoder_step); the status, the reason in o->message. */
static int ekf_encoder_step(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *o)
{
    double Hm[2 * CTRL_EKF_NMAX], r[2];
    int st;
    if (!e->use_external && ctrl_joints_inconsistent(p, m->q, o->message, sizeof o->message))
        return CTRL_STATUS_NO_ASSEMBLY;
    st = ekf_innovation(e, p, e->X, m->q, m->x_ext, r, Hm, o->message, sizeof o->message);
    if (st != CTRL_STATUS_OK) return st;
    e->nis = ekf_correct(e->n, e->X, e->P, r, Hm, e->R);
    e->nis_run = e->nis > CTRL_NIS_LIMIT ? e->nis_run + 1 : 0;
    e->t = t;
    if (e->nis_run >= CTRL_NIS_COUNT) {
        snprintf(o->message, sizeof o->message, "innovation r^T S^-1 r = %.3g > %g for %d steps", e->nis,
                 CTRL_NIS_LIMIT, CTRL_NIS_COUNT);
        return CTRL_STATUS_DIVERGED;
    }
    return CTRL_STATUS_OK;
}

static void fused_push(CtrlEstimator *e, double t, const double q[2]);
static void fused_camera(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *o);

static void ekf_update(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *o,
                       CtrlEstLogFn log, void *ctx)
{
    const int st = ekf_encoder_step(e, p, t, m, o);
    o->note[0] = '\0';
    if (st == CTRL_STATUS_OK && e->fused) {
        fused_push(e, t, m->q);
        fused_camera(e, p, t, m, o);
    }
    ekf_est(e, p, st, o, log, ctx);
}

/* x'' of the model from (x, x') and tau, G = d x''/d tau and J_inv at x (estimators.accel_and_torque_gain):
 * full coordinates by IGM and the passive map, q'' from the index-1 DAE,
 * x'' = l1p (n(q11) q11'' - u(q11) q11'^2) + l1d (n(p1) p1'' - ...); x'' is affine in tau, so each column of G
 * is x''(tau + e_i) - x''(tau). G, Ji row-major 2x2. */
static int accel_and_torque_gain(const FbParams *p, const double x[2], const double v[2], const double tau[2],
                                 const int32_t wm32[2], double a[2], double G[4], double Ji[4])
{
    const int wm[2] = {wm32[0], wm32[1]};
    FbZState s;
    double q[4], dq[4], Jz[16], vp[4], dz[4], ddq[4], mu[2], tip[3][2];
    int leg, i, k;
    if (fb_igm(p, x, wm, s.qa, &leg) != FB_OK) return FB_ERR_UNREACHABLE;
    if (fb_J_inv(p, s.qa, x, Ji) != FB_OK) return FB_ERR_SINGULAR;
    s.x[0] = x[0]; s.x[1] = x[1];
    s.dx[0] = v[0]; s.dx[1] = v[1];
    s.dqa[0] = Ji[0] * v[0] + Ji[1] * v[1];
    s.dqa[1] = Ji[2] * v[0] + Ji[3] * v[1];
    fb_full_coordinates(p, s.qa, s.x, q);
    fb_passive_map(p, &s, Jz, vp);
    dz[0] = s.dqa[0]; dz[1] = s.dqa[1]; dz[2] = s.dx[0]; dz[3] = s.dx[1];
    for (i = 0; i < 4; i++) {
        double acc = 0.0;
        for (k = 0; k < 4; k++) acc += Jz[i * 4 + k] * dz[k];
        dq[i] = acc;
    }
    for (k = 0; k < 3; k++) { /* tau, tau + e_1, tau + e_2 */
        const double tk[2] = {tau[0] + (k == 1 ? 1.0 : 0.0), tau[1] + (k == 2 ? 1.0 : 0.0)};
        const double l1p = p->leg[0].lp, l1d = p->leg[0].ld, qa = q[0], pb = q[1];
        const double da2 = dq[0] * dq[0], db2 = dq[1] * dq[1];
        if (fb_forward_dynamics(p, q, dq, k == 0 ? tau : tk, 1, ddq, mu) != FB_OK) return FB_ERR_SINGULAR;
        tip[k][0] = l1p * (-sin(qa) * ddq[0] - cos(qa) * da2) + l1d * (-sin(pb) * ddq[1] - cos(pb) * db2);
        tip[k][1] = l1p * (cos(qa) * ddq[0] - sin(qa) * da2) + l1d * (cos(pb) * ddq[1] - sin(pb) * db2);
    }
    a[0] = tip[0][0];
    a[1] = tip[0][1];
    G[0] = tip[1][0] - a[0]; G[1] = tip[2][0] - a[0];
    G[2] = tip[1][1] - a[1]; G[3] = tip[2][1] - a[1];
    return FB_OK;
}

/* (G diag(d0, d1) J_inv)[i][k] */
static double fric_rate(const double G[4], const double Ji[4], double d0, double d1, int i, int k)
{
    return G[i * 2 + 0] * d0 * Ji[0 * 2 + k] + G[i * 2 + 1] * d1 * Ji[1 * 2 + k];
}

/* f(J_inv v) = -fv w - fc tanh(w / V) at w = J_inv v, and its slope f'(w), per actuated joint. */
static void fric_at(const FbParams *p, const double Ji[4], const double v[2], double f[2], double d[2])
{
    int k;
    for (k = 0; k < 2; k++) {
        const double w = Ji[k * 2 + 0] * v[0] + Ji[k * 2 + 1] * v[1];
        const double th = tanh(w / FB_FRICTION_V_EPS);
        f[k] = -p->leg[k].fv * w - p->leg[k].fc * th;
        d[k] = -(p->leg[k].fv + p->leg[k].fc / FB_FRICTION_V_EPS * (1.0 - th * th));
    }
}

/* The prior for t + H from (X, P) at t and the torque tau held over the step, in place
 * (EKFEstimator._propagate): x'' = b + G f(J_inv x'), b = x''(x, v, tau) - G f(J_inv v), b, G, J_inv frozen;
 * the friction f is stiff at rest, so N explicit velocity sub-steps h = H / N, N = ceil(|H A_max| /
 * CTRL_FRICTION_SUBSTEP_BOUND) (at most CTRL_FRICTION_SUBSTEPS_MAX), the position by the trapezoid rule, and F
 * the sub-steps' product: Phi_(j+1) = (I + h A_f(v_j)) Phi_j, dx+/dv = sum h/2 (Phi_j + Phi_(j+1)). */
static void ekf_propagate(const CtrlEstimator *e, const FbParams *p, const double tau[2], double H, double *X,
                          double *P)
{
    enum { N = CTRL_EKF_NMAX };
    const double x[2] = {X[0], X[1]}, v[2] = {X[2], X[3]};
    const int n = e->n;
    double a[2], G[4], Ji[4], F[N * N] = {0.0}, T1[N * N], q, Q[N * N] = {0.0};
    double f[2], d[2], b[2], vj[2], xj[2], Phi[4] = {1.0, 0.0, 0.0, 1.0}, Sx[4] = {0.0, 0.0, 0.0, 0.0};
    double bound = 0.0, h;
    int i, j, k, ns, sub;
    if (accel_and_torque_gain(p, x, v, tau, e->wm, a, G, Ji) != FB_OK) { /* the next update reports it */
        for (i = 0; i < 4; i++) G[i] = Ji[i] = 0.0;
        a[0] = a[1] = 0.0;
    }
    {
        const double dm0 = -(p->leg[0].fv + p->leg[0].fc / FB_FRICTION_V_EPS);
        const double dm1 = -(p->leg[1].fv + p->leg[1].fc / FB_FRICTION_V_EPS);
        for (i = 0; i < 2; i++) {
            const double r = fabs(H * fric_rate(G, Ji, dm0, dm1, i, 0)) + fabs(H * fric_rate(G, Ji, dm0, dm1, i, 1));
            if (r > bound) bound = r;
        }
        {
            const double c = ceil(bound / CTRL_FRICTION_SUBSTEP_BOUND);
            ns = c < 1.0 ? 1 : (c > CTRL_FRICTION_SUBSTEPS_MAX ? CTRL_FRICTION_SUBSTEPS_MAX : (int)c);
        }
    }
    h = H / ns;
    fric_at(p, Ji, v, f, d);
    b[0] = a[0] - (G[0] * f[0] + G[1] * f[1]);
    b[1] = a[1] - (G[2] * f[0] + G[3] * f[1]);
    vj[0] = v[0]; vj[1] = v[1];
    xj[0] = x[0]; xj[1] = x[1];
    for (sub = 0; sub < ns; sub++) {
        double vn[2], B[4], Pn[4];
        fric_at(p, Ji, vj, f, d);
        for (i = 0; i < 2; i++) vn[i] = vj[i] + h * (b[i] + (G[i * 2 + 0] * f[0] + G[i * 2 + 1] * f[1]));
        for (i = 0; i < 2; i++)
            for (k = 0; k < 2; k++) B[i * 2 + k] = h * fric_rate(G, Ji, d[0], d[1], i, k);
        for (i = 0; i < 2; i++)
            for (j = 0; j < 2; j++) Pn[i * 2 + j] = Phi[i * 2 + j] + (B[i * 2 + 0] * Phi[j] + B[i * 2 + 1] * Phi[2 + j]);
        for (i = 0; i < 2; i++) {
            xj[i] = xj[i] + 0.5 * h * (vj[i] + vn[i]);
            for (j = 0; j < 2; j++) Sx[i * 2 + j] = Sx[i * 2 + j] + 0.5 * h * (Phi[i * 2 + j] + Pn[i * 2 + j]);
        }
        vj[0] = vn[0]; vj[1] = vn[1];
        memcpy(Phi, Pn, sizeof Phi);
    }
    for (i = 0; i < 2; i++) {
        X[i] = xj[i];
        X[i + 2] = vj[i];
    }
    for (i = 0; i < n; i++) F[i * n + i] = 1.0;
    for (i = 0; i < 2; i++)
        for (j = 0; j < 2; j++) {
            F[i * n + j + 2] = Sx[i * 2 + j];
            F[(i + 2) * n + j + 2] = Phi[i * 2 + j];
        }
    q = e->accel_std * e->accel_std;
    for (i = 0; i < 2; i++) {
        Q[i * n + i] = q * pow(H, 4) / 4.0;
        Q[i * n + i + 2] = Q[(i + 2) * n + i] = q * pow(H, 3) / 2.0;
        Q[(i + 2) * n + i + 2] = q * H * H;
    }
    if (n == 6) /* the bias drifts: a random walk of est.model_std per sqrt(CTRL_FUSED_BIAS_TIME) */
        Q[4 * n + 4] = Q[5 * n + 5] = e->model_std * e->model_std / CTRL_FUSED_BIAS_TIME * H;
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (k = 0; k < n; k++) acc += F[i * n + k] * P[k * n + j];
            T1[i * n + j] = acc;
        }
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (k = 0; k < n; k++) acc += T1[i * n + k] * F[j * n + k];
            P[i * n + j] = acc + Q[i * n + j];
        }
}

/* ------------------------------------------------------------------ fused (est.pose_source 2) */

void ctrl_est_configure_camera(CtrlEstimator *e, const double offset[2], double rotation, double max_age,
                               double adapt)
{
    const double c = cos(rotation), sn = sin(rotation);
    e->cam_offset[0] = offset[0];
    e->cam_offset[1] = offset[1];
    e->cam_C[0] = c; e->cam_C[1] = sn; /* R(-rotation): base frame -> the sensor's */
    e->cam_C[2] = -sn; e->cam_C[3] = c;
    e->cam_max_age = max_age;
    e->cam_adapt = adapt;
}

double ctrl_est_cam_variance(const CtrlEstimator *e)
{
    if (e->cam_adapt > 0.0) return e->R_hat > e->R_cam ? e->R_hat : e->R_cam;
    return e->R_cam;
}

static void fused_push(CtrlEstimator *e, double t, const double q[2])
{
    CtrlHistEntry *h;
    e->h_newest = (e->h_newest + 1) % CTRL_FUSED_HISTORY;
    e->h_count = e->h_count + 1 < CTRL_FUSED_HISTORY ? e->h_count + 1 : CTRL_FUSED_HISTORY;
    h = &e->hist[e->h_newest];
    h->t = t;
    memcpy(h->X, e->X, sizeof h->X);
    memcpy(h->P, e->P, sizeof h->P);
    h->q[0] = q[0];
    h->q[1] = q[1];
}

static int hist_index(const CtrlEstimator *e, int back)
{
    return ((e->h_newest - back) % CTRL_FUSED_HISTORY + CTRL_FUSED_HISTORY) % CTRL_FUSED_HISTORY;
}

/* A rejected or dropped sample: counted by the caller, its sentence ("t = ... s: fused: " + fmt) in o->note for
 * the first CTRL_CAM_LOG_MAX. */
static void fused_note(CtrlEstimator *e, double t, CtrlEstimate *o, const char *fmt, ...)
{
    static const char more[] = "; further rejected samples are counted, not logged";
    va_list ap;
    size_t n;
    e->cam_logged++;
    if (e->cam_logged > CTRL_CAM_LOG_MAX) return;
    snprintf(o->note, sizeof o->note, "t = %.4f s: fused: ", t);
    n = strlen(o->note);
    va_start(ap, fmt);
    vsnprintf(o->note + n, sizeof o->note - n, fmt, ap);
    va_end(ap);
    n = strlen(o->note);
    if (e->cam_logged == CTRL_CAM_LOG_MAX && n + sizeof more <= sizeof o->note) memcpy(o->note + n, more, sizeof more);
}

/* FusedEstimator._camera: a new sample corrects the history entry of its time, then re-propagation to now. */
static void fused_camera(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *o)
{
    const int valid = m->cam_valid;
    const double *z = m->z_cam, age = m->cam_age;
    enum { N = CTRL_EKF_NMAX };
    const double *C = e->cam_C;
    double t_m, dt, X[N], P[N * N], Hm[2 * N] = {0.0}, r[2], Sinv[4], PHt[2 * N], nis, R, w[2];
    int back = 0, j, mm;
    if (valid == 0) return;
    if (valid != 1 || !(isfinite(z[0]) && isfinite(z[1]) && isfinite(age)) || age < 0.0) {
        e->cam_rejected++;
        fused_note(e, t, o, "external sample rejected: malformed (cam_valid = %d, x_cam = %g, y_cam = %g, "
                   "cam_age = %g)", valid, z[0], z[1], age);
        return;
    }
    t_m = t - age;
    if (fabs(t_m - e->cam_t_last) <= CTRL_CAM_TIME_EPS) return; /* the sample already used, held by the sensor */
    if (t_m < e->cam_t_last) {
        e->cam_dropped++;
        fused_note(e, t, o, "external sample of t = %.4f s is older than the last one used (t = %.4f s): out of "
                   "order, dropped", t_m, e->cam_t_last);
        return;
    }
    e->cam_t_last = t_m;
    if (age > e->cam_max_age) {
        e->cam_dropped++;
        fused_note(e, t, o, "external sample of t = %.4f s is %.1f ms old, older than est.cam_max_age = %g ms: dropped",
                   t_m, age * 1e3, e->cam_max_age * 1e3);
        return;
    }
    while (back < e->h_count && e->hist[hist_index(e, back)].t > t_m + CTRL_CAM_TIME_EPS) back++;
    if (back == e->h_count) {
        e->cam_dropped++;
        fused_note(e, t, o, "external sample of t = %.4f s is older than the history (%d steps): dropped", t_m,
                   (int)e->h_count);
        return;
    }
    j = hist_index(e, back);
    dt = t_m - e->hist[j].t;
    if (dt < 0.0) dt = 0.0;
    memcpy(X, e->hist[j].X, sizeof X);
    memcpy(P, e->hist[j].P, sizeof P);
    /* h = C (x + dt v - offset), the pose at t_m in the sensor's frame; Hm = C [I, dt I, 0] (stride 6) */
    Hm[0] = C[0]; Hm[1] = C[1]; Hm[2] = dt * C[0]; Hm[3] = dt * C[1];
    Hm[N + 0] = C[2]; Hm[N + 1] = C[3]; Hm[N + 2] = dt * C[2]; Hm[N + 3] = dt * C[3];
    w[0] = X[0] + dt * X[2] - e->cam_offset[0];
    w[1] = X[1] + dt * X[3] - e->cam_offset[1];
    r[0] = z[0] - (C[0] * w[0] + C[1] * w[1]);
    r[1] = z[1] - (C[2] * w[0] + C[3] * w[1]);
    if (e->cam_adapt > 0.0) {
        /* innovation-based noise estimate (covariance matching): E|r|^2 = tr(Hm P Hm^T) + 2 R */
        double tr = 0.0, d;
        int a, b, k;
        for (a = 0; a < 2; a++)
            for (b = 0; b < N; b++) {
                double acc = 0.0;
                for (k = 0; k < N; k++) acc += P[b * N + k] * Hm[a * N + k];
                tr += Hm[a * N + b] * acc;
            }
        d = 0.5 * ((r[0] * r[0] + r[1] * r[1]) - tr);
        if (d < 0.0) d = 0.0;
        if (d > CTRL_CAM_ADAPT_CLIP * e->R_hat) d = CTRL_CAM_ADAPT_CLIP * e->R_hat;
        e->R_hat += (d - e->R_hat) / e->cam_adapt;
    }
    R = ctrl_est_cam_variance(e);
    nis = ekf_nis(N, P, r, Hm, R, Sinv, PHt);
    e->cam_nis = nis;
    if (nis > e->gate) {
        e->cam_rejected++;
        fused_note(e, t, o, "external sample of t = %.4f s rejected: r^T S^-1 r = %.3g > est.cam_gate = %g "
                   "(|r| = %.3f mm)", t_m, nis, e->gate, hypot(r[0], r[1]) * 1e3);
        return;
    }
    ekf_correct(N, X, P, r, Hm, R);
    memcpy(e->hist[j].X, X, sizeof X);
    memcpy(e->hist[j].P, P, sizeof P);
    e->cam_used++;
    /* re-propagation j -> now: the stored torques and steps, the stored encoder readings */
    for (mm = back; mm > 0; mm--) {
        const int i = hist_index(e, mm), nxt = hist_index(e, mm - 1);
        static const double none[2] = {0.0, 0.0};
        double Hq[2 * N], rq[2];
        ekf_propagate(e, p, e->hist[i].tau, e->hist[i].H, X, P);
        if (ekf_innovation(e, p, X, e->hist[nxt].q, none, rq, Hq, NULL, 0) == CTRL_STATUS_OK)
            ekf_correct(N, X, P, rq, Hq, e->R); /* else the prior stands; the next regular update reports it */
        memcpy(e->hist[nxt].X, X, sizeof X);
        memcpy(e->hist[nxt].P, P, sizeof P);
    }
    memcpy(e->X, X, sizeof X);
    memcpy(e->P, P, sizeof P);
}

static void ekf_predict(CtrlEstimator *e, const FbParams *p, const double tau[2], double H)
{
    if (e->fused && e->h_count) {
        CtrlHistEntry *h = &e->hist[e->h_newest];
        h->tau[0] = tau[0];
        h->tau[1] = tau[1];
        h->H = H;
    }
    ekf_propagate(e, p, tau, H, e->X, e->P);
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
        set_est(out, zero, zero, 0.0, assembly_mode, CTRL_STATUS_NO_ASSEMBLY);
        return;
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
        ekf_update(e, p, t, m, out, log, ctx);
    }
}

void ctrl_est_update(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *out,
                     CtrlEstLogFn log, void *ctx)
{
    out->note[0] = '\0';
    if (e->method == 0) dgm_update(e, p, t, m, out, log, ctx);
    else ekf_update(e, p, t, m, out, log, ctx);
}

void ctrl_est_predict(CtrlEstimator *e, const FbParams *p, const double tau[2], double H)
{
    if (e->method == 0) {
        e->H = H;
        e->x_pred[0] = e->x[0] + H * e->v[0];
        e->x_pred[1] = e->x[1] + H * e->v[1];
    } else {
        ekf_predict(e, p, tau, H);
    }
}
