/* estimator_fused.c - the camera fused into the EKF (est.pose_source 2): the registration, the history the late
 * samples are replayed from, the innovation-based noise estimate. A port of controller/estimators.py. Layer: model. */
#include "controller/estimators_internal.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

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

/* FusedEstimator._after_correction: the step's transition A = F - K (Hm F) into e->A_step, K (N x 2) the gain of
 * the encoder correction just made (from the prior), F the prediction's (e->F_sx, e->F_phi). */
void ctrl_fused_transition(CtrlEstimator *e, const double *K, const double *Hm)
{
    enum { N = CTRL_EKF_NMAX };
    double F[N * N] = {0.0}, HF[2 * N];
    int i, j, k;
    for (i = 0; i < N; i++) F[i * N + i] = 1.0;
    for (i = 0; i < 2; i++)
        for (j = 0; j < 2; j++) {
            F[i * N + 2 + j] = e->F_sx[i * 2 + j];
            F[(i + 2) * N + 2 + j] = e->F_phi[i * 2 + j];
        }
    for (i = 0; i < 2; i++)
        for (j = 0; j < N; j++) {
            double acc = 0.0;
            for (k = 0; k < N; k++) acc += Hm[i * N + k] * F[k * N + j];
            HF[i * N + j] = acc;
        }
    for (i = 0; i < N; i++)
        for (j = 0; j < N; j++) e->A_step[i * N + j] = F[i * N + j] - (K[i * 2 + 0] * HF[j] + K[i * 2 + 1] * HF[N + j]);
}

void ctrl_fused_push(CtrlEstimator *e, double t)
{
    CtrlHistEntry *h;
    e->h_newest = (e->h_newest + 1) % CTRL_FUSED_HISTORY;
    e->h_count = e->h_count + 1 < CTRL_FUSED_HISTORY ? e->h_count + 1 : CTRL_FUSED_HISTORY;
    h = &e->hist[e->h_newest];
    h->t = t;
    memcpy(h->X, e->X, sizeof h->X);
    memcpy(h->P, e->P, sizeof h->P);
    memcpy(h->A, e->A_step, sizeof h->A);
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

/* FusedEstimator._camera: a new sample corrects the history entry of its time, the correction carried to now through
 * the stored transitions. */
void ctrl_fused_camera(CtrlEstimator *e, double t, const CtrlMeasurement *m, CtrlEstimate *o)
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
    nis = ctrl_ekf_nis(N, P, r, Hm, R, Sinv, PHt);
    e->cam_nis = nis;
    if (nis > e->gate) {
        e->cam_rejected++;
        fused_note(e, t, o, "external sample of t = %.4f s rejected: r^T S^-1 r = %.3g > est.cam_gate = %g "
                   "(|r| = %.3f mm)", t_m, nis, e->gate, hypot(r[0], r[1]) * 1e3);
        return;
    }
    ctrl_ekf_correct(N, X, P, r, Hm, R, NULL);
    memcpy(e->hist[j].X, X, sizeof X);
    memcpy(e->hist[j].P, P, sizeof P);
    e->cam_used++;
    /* the correction carried j -> now through the stored transitions: G_i = A_i G_(i-1) (G_j = P_j Hm^T = PHt),
     * X_i += G_i S^-1 r, P_i -= G_i S^-1 G_i^T (each entry computed once for a <= b and mirrored); the ring walked
     * forward from j */
    w[0] = Sinv[0] * r[0] + Sinv[1] * r[1];
    w[1] = Sinv[2] * r[0] + Sinv[3] * r[1];
    for (mm = back; mm > 0; mm--) {
        CtrlHistEntry *h;
        double G[2 * N], B[2 * N];
        int a, b, k;
        j = j + 1 == CTRL_FUSED_HISTORY ? 0 : j + 1;
        h = &e->hist[j];
        for (a = 0; a < N; a++) {
            double g0 = 0.0, g1 = 0.0;
            for (k = 0; k < N; k++) {
                g0 += h->A[a * N + k] * PHt[k * 2 + 0];
                g1 += h->A[a * N + k] * PHt[k * 2 + 1];
            }
            G[a * 2 + 0] = g0;
            G[a * 2 + 1] = g1;
            B[a * 2 + 0] = g0 * Sinv[0] + g1 * Sinv[2];
            B[a * 2 + 1] = g0 * Sinv[1] + g1 * Sinv[3];
        }
        for (a = 0; a < N; a++) {
            h->X[a] += G[a * 2 + 0] * w[0] + G[a * 2 + 1] * w[1];
            for (b = a; b < N; b++)
                h->P[a * N + b] = h->P[b * N + a] =
                    h->P[a * N + b] - (B[a * 2 + 0] * G[b * 2 + 0] + B[a * 2 + 1] * G[b * 2 + 1]);
        }
        memcpy(PHt, G, sizeof G);
    }
    memcpy(e->X, e->hist[e->h_newest].X, sizeof X);
    memcpy(e->P, e->hist[e->h_newest].P, sizeof P);
}
