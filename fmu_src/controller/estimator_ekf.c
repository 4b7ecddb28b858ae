/* estimator_ekf.c - our EKF on the encoders (est.method 1): the innovation, the correction, the propagation of
 * state and covariance through the model. A line-by-line port of controller/estimators.py. Layer: model. */
#include "controller/estimators_internal.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

/* ------------------------------------------------------------------ our EKF (est.method 1) */

static void ekf_est(CtrlEstimator *e, const FbParams *p, int status, CtrlEstimate *o, CtrlEstLogFn log, void *ctx)
{
    const double x[2] = {e->X[0], e->X[1]};
    const double v[2] = {e->X[2], e->X[3]};
    int mode;
    if (status == CTRL_STATUS_OK) {
        double qa[2], Ji[4];
        FbTrig t;
        const int st = ctrl_est_kinematics(e, p, x, qa, Ji, &t, NULL);
        if (st != FB_OK && st != FB_ERR_SINGULAR) {
            status = CTRL_STATUS_DIVERGED;
            snprintf(o->message, sizeof o->message, "estimate left the workspace: (%g, %g) out of reach", x[0], x[1]);
        } else {
            e->kappa = fb_kappa_trig(p, &t, x); /* estimators.pose_kappa */
        }
    }
    mode = status == CTRL_STATUS_OK ? ctrl_est_decide_mode(e, e->t, e->kappa, log, ctx) : e->mode;
    ctrl_est_set(o, x, v, e->kappa, mode, status);
}

/* (r^T S^-1 r, S^-1, P Hm^T) with S = Hm P Hm^T + R I (estimators.innovation_nis). */
/* n: the state size; P n x n, Hm 2 x n, PHt n x 2, all row-major. */
static double nis_and_s(int n, const double *P, const double r[2], const double *Hm, double R, double S[4],
                        double Sinv[4], double *PHt);

double ctrl_ekf_nis(int n, const double *P, const double r[2], const double *Hm, double R, double Sinv[4],
                      double *PHt)
{
    double S[4];
    return nis_and_s(n, P, r, Hm, R, S, Sinv, PHt);
}

/* ctrl_ekf_nis, and S itself */
static double nis_and_s(int n, const double *P, const double r[2], const double *Hm, double R, double S[4],
                        double Sinv[4], double *PHt)
{
    double det;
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

/* The EKF correction of (X, P) by r = z - h(X), Hm = dh/dX, noise R I, Joseph form, symmetric
 * (estimators.correct); returns r^T S^-1 r before the correction. The Joseph form expanded,
 * (I - K Hm) P (I - K Hm)^T + R K K^T = P - K (P Hm^T)^T - (P Hm^T) K^T + K S K^T with S = Hm P Hm^T + R I
 * (the same matrix for any gain K, so as robust), costs O(n^2) instead of two n x n x n products; each entry
 * is computed once for i <= j and mirrored. Called with n a constant (ctrl_ekf_correct): its loops unrolled. */
static double correct_n(const int n, double *X, double *P, const double r[2], const double *Hm, double R,
                        double *K_out)
{
    enum { N = CTRL_EKF_NMAX };
    double PHt[2 * N], Sinv[4], K[2 * N], KS[2 * N], S[4];
    const double nis = nis_and_s(n, P, r, Hm, R, S, Sinv, PHt);
    int i, j;
    /* K = PHt Sinv (n x 2); X += K r */
    for (i = 0; i < n; i++) {
        K[i * 2 + 0] = PHt[i * 2 + 0] * Sinv[0] + PHt[i * 2 + 1] * Sinv[2];
        K[i * 2 + 1] = PHt[i * 2 + 0] * Sinv[1] + PHt[i * 2 + 1] * Sinv[3];
        KS[i * 2 + 0] = K[i * 2 + 0] * S[0] + K[i * 2 + 1] * S[2];
        KS[i * 2 + 1] = K[i * 2 + 0] * S[1] + K[i * 2 + 1] * S[3];
    }
    for (i = 0; i < n; i++) X[i] = X[i] + (K[i * 2 + 0] * r[0] + K[i * 2 + 1] * r[1]);
    for (i = 0; i < n; i++)
        for (j = i; j < n; j++) {
            const double *ki = K + 2 * i, *kj = K + 2 * j, *hi = PHt + 2 * i, *hj = PHt + 2 * j, *si = KS + 2 * i;
            const double v = P[i * n + j] - (ki[0] * hj[0] + ki[1] * hj[1]) - (hi[0] * kj[0] + hi[1] * kj[1]) +
                             (si[0] * kj[0] + si[1] * kj[1]);
            P[i * n + j] = P[j * n + i] = v;
        }
    if (K_out) memcpy(K_out, K, sizeof(double) * 2 * n);
    return nis;
}

double ctrl_ekf_correct(int n, double *X, double *P, const double r[2], const double *Hm, double R, double *K)
{
    return n == 4 ? correct_n(4, X, P, r, Hm, R, K)
                  : n == 6 ? correct_n(6, X, P, r, Hm, R, K) : correct_n(n, X, P, r, Hm, R, K);
}

/* (r, Hm) of the sample at X (EKFEstimator._innovation): the external pose, or q = IGM(x), Hm = [J_inv, 0];
 * reading i aged a_i = q_age[i]: h_i = IGM_i(x) - a_i (J_inv v)_i, Hm_i = [J_inv_i, -a_i J_inv_i] (first order);
 * CTRL_STATUS_DIVERGED with the reason in msg when x is out of reach or on a Type 1 singularity. */
int ctrl_ekf_innovation(const CtrlEstimator *e, const FbParams *p, const double *X, const double q[2],
                          const double q_age[2], const double x_ext[2], double r[2], double *Hm, char *msg,
                          size_t size)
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
        FbTrig t;
        int leg;
        const int wm[2] = {e->wm[0], e->wm[1]};
        if (fb_igm_trig(p, x, wm, qa, &t, &leg) != FB_OK) {
            if (msg) snprintf(msg, size, "estimate left the workspace: (%g, %g) out of reach of leg %d", x[0], x[1], leg);
            return CTRL_STATUS_DIVERGED;
        }
        if (fb_J_inv_trig(p, &t, x, Ji) != FB_OK) { /* B singular: the estimate sits on a Type 1 singularity */
            if (msg) snprintf(msg, size, "estimate (%g, %g) at a Type 1 singularity (B singular)", x[0], x[1]);
            return CTRL_STATUS_DIVERGED;
        }
        Hm[0] = Ji[0]; Hm[1] = Ji[1];
        Hm[n] = Ji[2]; Hm[n + 1] = Ji[3];
        if (q_age[0] != 0.0 || q_age[1] != 0.0) { /* h = IGM(x) - a J_inv v: the reading of t - a */
            qa[0] = qa[0] - q_age[0] * (Ji[0] * X[2] + Ji[1] * X[3]);
            qa[1] = qa[1] - q_age[1] * (Ji[2] * X[2] + Ji[3] * X[3]);
            Hm[2] = -q_age[0] * Ji[0]; Hm[3] = -q_age[0] * Ji[1];
            Hm[n + 2] = -q_age[1] * Ji[2]; Hm[n + 3] = -q_age[1] * Ji[3];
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
    }
    return CTRL_STATUS_OK;
}

/* The correction with the sample at t (EKFEstimator._encoder_step); the status, the reason in o->message. */
static int ekf_encoder_step(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *o)
{
    double Hm[2 * CTRL_EKF_NMAX], r[2], K[2 * CTRL_EKF_NMAX];
    int st;
    if (!e->use_external && ctrl_joints_inconsistent(p, m->q, o->message, sizeof o->message))
        return CTRL_STATUS_NO_ASSEMBLY;
    st = ctrl_ekf_innovation(e, p, e->X, m->q, m->q_age, m->x_ext, r, Hm, o->message, sizeof o->message);
    if (st != CTRL_STATUS_OK) return st;
    e->nis = ctrl_ekf_correct(e->n, e->X, e->P, r, Hm, e->R, e->fused ? K : NULL);
    if (e->fused) ctrl_fused_transition(e, K, Hm); /* the step's transition for the history, with its gain */
    e->nis_run = e->nis > CTRL_NIS_LIMIT ? e->nis_run + 1 : 0;
    e->t = t;
    if (e->nis_run >= CTRL_NIS_COUNT) {
        snprintf(o->message, sizeof o->message, "innovation r^T S^-1 r = %.3g > %g for %d steps", e->nis,
                 CTRL_NIS_LIMIT, CTRL_NIS_COUNT);
        return CTRL_STATUS_DIVERGED;
    }
    return CTRL_STATUS_OK;
}


void ctrl_ekf_update(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *o,
                       CtrlEstLogFn log, void *ctx)
{
    const int st = ekf_encoder_step(e, p, t, m, o);
    o->note[0] = '\0';
    if (st == CTRL_STATUS_OK && e->fused) {
        ctrl_fused_push(e, t);
        ctrl_fused_camera(e, t, m, o);
    }
    ekf_est(e, p, st, o, log, ctx);
}

/* x'' of the model from (x, x') and tau and G = d x''/d tau, at qa = IGM(x) with J_inv there
 * (estimators.accel_and_torque_gain): full coordinates by the passive map, q'' from the index-1 DAE with its
 * torque response (fb_accel_torque_response: x'' is affine in tau, the Python reference's G is the difference
 * x''(tau + e_i) - x''(tau)), x'' = l1p (n(q11) q11'' - u(q11) q11'^2) + l1d (n(p1) p1'' - u(p1) p1'^2),
 * G the same map of the response without the velocity terms. G, Ji row-major 2x2; t the pose (qa, x)'s FbTrig. */
static int accel_and_torque_gain(const FbParams *p, const double x[2], const double v[2], const double tau[2],
                                 const double qa[2], const double Ji[4], const FbTrig *t, double a[2], double G[4])
{
    FbZState s;
    double dq[4], Jz[16], vp[4], dz[4], ddq[4], R[8];
    int i, k;
    s.qa[0] = qa[0]; s.qa[1] = qa[1];
    s.x[0] = x[0]; s.x[1] = x[1];
    s.dx[0] = v[0]; s.dx[1] = v[1];
    s.dqa[0] = Ji[0] * v[0] + Ji[1] * v[1];
    s.dqa[1] = Ji[2] * v[0] + Ji[3] * v[1];
    fb_passive_map_trig(p, &s, t, Jz, vp);
    dz[0] = s.dqa[0]; dz[1] = s.dqa[1]; dz[2] = s.dx[0]; dz[3] = s.dx[1];
    for (i = 0; i < 4; i++) {
        double acc = 0.0;
        for (k = 0; k < 4; k++) acc += Jz[i * 4 + k] * dz[k];
        dq[i] = acc;
    }
    if (fb_accel_torque_response_trig(p, t, dq, tau, ddq, R) != FB_OK) return FB_ERR_SINGULAR;
    {
        const double l1p = p->leg[0].lp, l1d = p->leg[0].ld;
        const double ca = t->c[0], sa = t->s[0], cb = t->c[1], sb = t->s[1];
        const double da2 = dq[0] * dq[0], db2 = dq[1] * dq[1];
        a[0] = l1p * (-sa * ddq[0] - ca * da2) + l1d * (-sb * ddq[1] - cb * db2);
        a[1] = l1p * (ca * ddq[0] - sa * da2) + l1d * (cb * ddq[1] - sb * db2);
        for (k = 0; k < 2; k++) { /* column k: tau_k's response R[2 j + k] of q11'' (j = 0) and p1'' (j = 1) */
            G[k] = l1p * (-sa * R[k]) + l1d * (-sb * R[2 + k]);
            G[2 + k] = l1p * (ca * R[k]) + l1d * (cb * R[2 + k]);
        }
    }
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

/* P <- F P F^T + Q of the prediction (ctrl_ekf_propagate), n a constant at each call: its loops unrolled. */
static void cov_predict(const int n, double *P, const double Sx[4], const double Phi[4], double q, double H,
                        double model_std)
{
    enum { N = CTRL_EKF_NMAX };
    double T1[N * N];
    int i, j;
    /* P <- F P F^T + Q with F = [[I, Sx, 0], [0, Phi, 0], [0, 0, I]] (position, velocity, bias blocks): the
     * products of the dense F, its zeros and ones skipped (the sums keep their order: the same numbers) */
    for (j = 0; j < n; j++) {
        for (i = 0; i < 2; i++) {
            T1[i * n + j] = P[i * n + j] + Sx[i * 2] * P[2 * n + j] + Sx[i * 2 + 1] * P[3 * n + j];
            T1[(i + 2) * n + j] = Phi[i * 2] * P[2 * n + j] + Phi[i * 2 + 1] * P[3 * n + j];
        }
        for (i = 4; i < n; i++) T1[i * n + j] = P[i * n + j];
    }
    {
        const double H2 = H * H, q4 = q * (H2 * H2) / 4.0, q3 = q * (H2 * H) / 2.0, q2 = q * H2;
        const double qb = n == 6 ? model_std * model_std / CTRL_FUSED_BIAS_TIME * H : 0.0;
        for (i = 0; i < n; i++) {
            const double *t = T1 + i * n;
            for (j = 0; j < 2; j++) {
                P[i * n + j] = t[j] + t[2] * Sx[j * 2] + t[3] * Sx[j * 2 + 1];
                P[i * n + j + 2] = t[2] * Phi[j * 2] + t[3] * Phi[j * 2 + 1];
            }
            for (j = 4; j < n; j++) P[i * n + j] = t[j];
        }
        /* Q = sa^2 [[H^4/4 I, H^3/2 I], [H^3/2 I, H^2 I]] (+ the bias's random walk, fused) */
        for (i = 0; i < 2; i++) {
            P[i * n + i] += q4;
            P[i * n + i + 2] += q3;
            P[(i + 2) * n + i] += q3;
            P[(i + 2) * n + i + 2] += q2;
        }
        if (n == 6) { /* the bias drifts: a random walk of est.model_std per sqrt(CTRL_FUSED_BIAS_TIME) */
            P[4 * n + 4] += qb;
            P[5 * n + 5] += qb;
        }
    }
}

/* The prior for t + H from (X, P) at t and the torque tau held over the step, in place
 * (EKFEstimator._propagate): x'' = b + G f(J_inv x'), b = x''(x, v, tau) - G f(J_inv v), b, G, J_inv frozen;
 * the friction f is stiff at rest, so N explicit velocity sub-steps h = H / N, N = ceil(|H A_max| /
 * CTRL_FRICTION_SUBSTEP_BOUND) (at most CTRL_FRICTION_SUBSTEPS_MAX), the position by the trapezoid rule, and F
 * the sub-steps' product: Phi_(j+1) = (I + h A_f(v_j)) Phi_j, dx+/dv = sum h/2 (Phi_j + Phi_(j+1)). */
void ctrl_ekf_propagate(CtrlEstimator *e, const FbParams *p, const double tau[2], double H, double *X,
                          double *P)
{
    const double x[2] = {X[0], X[1]}, v[2] = {X[2], X[3]};
    const int n = e->n;
    double a[2], G[4], Ji[4], q;
    double f[2], d[2], b[2], vj[2], xj[2], Phi[4] = {1.0, 0.0, 0.0, 1.0}, Sx[4] = {0.0, 0.0, 0.0, 0.0};
    double bound = 0.0, h, qa[2];
    FbTrig pose;
    int i, j, k, ns, sub;
    if (ctrl_est_kinematics(e, p, x, qa, Ji, &pose, NULL) != FB_OK ||
        accel_and_torque_gain(p, x, v, tau, qa, Ji, &pose, a, G) != FB_OK) {
        for (i = 0; i < 4; i++) G[i] = Ji[i] = 0.0; /* the next update reports it */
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
        if (sub > 0) fric_at(p, Ji, vj, f, d); /* sub 0: at v, above */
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
    memcpy(e->F_sx, Sx, sizeof Sx); /* F, for the fused history's transitions (ctrl_fused_transition) */
    memcpy(e->F_phi, Phi, sizeof Phi);
    q = e->accel_std * e->accel_std;
    if (n == 4) cov_predict(4, P, Sx, Phi, q, H, e->model_std);
    else if (n == 6) cov_predict(6, P, Sx, Phi, q, H, e->model_std);
    else cov_predict(n, P, Sx, Phi, q, H, e->model_std);
}

void ctrl_ekf_predict(CtrlEstimator *e, const FbParams *p, const double tau[2], double H)
{
    ctrl_ekf_propagate(e, p, tau, H, e->X, e->P);
}

