/* fivebar_kinematics.c - the five-bar's geometry (see fivebar.h): IGM, DGM, Jacobians, kappa, t_s, the modes.
 * Pure functions, no state, no allocation; each mirrors the function of the same name in plant/kinematics.py. */
#include "core/fivebar_inline.h"

#include <stddef.h> /* NULL */

/* Unit eigenvector of the largest eigenvalue of the symmetric 2x2 [[a, b], [b, c]]. */
static void top_eigvec_sym2(double a, double b, double c, double v[2])
{
    const double half = 0.5 * (a - c);
    const double lam = 0.5 * (a + c) + sqrt(half * half + b * b);
    double v1[2], v2[2], n1, n2;
    v1[0] = b; v1[1] = lam - a;
    v2[0] = lam - c; v2[1] = b;
    n1 = hypot(v1[0], v1[1]);
    n2 = hypot(v2[0], v2[1]);
    if (n1 >= n2 && n1 > 0.0) { v[0] = v1[0] / n1; v[1] = v1[1] / n1; }
    else if (n2 > 0.0) { v[0] = v2[0] / n2; v[1] = v2[1] / n2; }
    else { v[0] = 1.0; v[1] = 0.0; } /* A = 0 or a multiple of I: any direction */
}

/* ------------------------------------------------------------------------------------ kinematics */

void fb_base_points(const FbParams *p, double a11[2], double a21[2])
{
    a11[0] = -0.5 * p->d; a11[1] = 0.0;
    a21[0] = 0.5 * p->d; a21[1] = 0.0;
}

void fb_elbows(const FbParams *p, const double qa[2], double e1[2], double e2[2])
{
    const double a = qa[0], b = qa[1]; /* locals: one sincos each (e1 may alias qa for the compiler) */
    e1[0] = -0.5 * p->d + p->leg[0].lp * cos(a);
    e1[1] = p->leg[0].lp * sin(a);
    e2[0] = 0.5 * p->d + p->leg[1].lp * cos(b);
    e2[1] = p->leg[1].lp * sin(b);
}

/* Leg i's IGM triangle for pose x: r = x - A_i1, rho = |r|, cb = cos of the angle at A_i1 (law of cosines). */
static int igm_leg(const FbParams *p, int i, const double x[2], int wm, double r[2], double *rho, double *cb)
{
    const FbLeg *L = &p->leg[i];
    r[0] = x[0] - (i == 0 ? -0.5 * p->d : 0.5 * p->d);
    r[1] = x[1];
    *rho = hypot(r[0], r[1]);
    if (wm != 1 && wm != -1) return FB_ERR_WORKING_MODE;
    if (*rho == 0.0) return FB_ERR_ON_BASE;
    *cb = (*rho * *rho + L->lp * L->lp - L->ld * L->ld) / (2.0 * L->lp * *rho);
    if (!(fabs(*cb) <= 1.0)) return FB_ERR_UNREACHABLE;
    return FB_OK;
}

int fb_igm(const FbParams *p, const double x[2], const int wm[2], double qa[2], int *leg)
{
    int i;
    if (leg) *leg = 0;
    for (i = 0; i < 2; i++) {
        double r[2], rho, cb;
        const int st = igm_leg(p, i, x, wm[i], r, &rho, &cb);
        if (leg) *leg = i + 1;
        if (st != FB_OK) return st;
        /* sin(p_i - q_i1) has the sign of cross(u(q), r): q = phi - mode * beta */
        qa[i] = atan2(r[1], r[0]) - wm[i] * acos(cb);
    }
    if (leg) *leg = 0;
    return FB_OK;
}

int fb_igm_trig(const FbParams *p, const double x[2], const int wm[2], double qa[2], FbTrig *t, int *leg)
{
    int i;
    if (leg) *leg = 0;
    for (i = 0; i < 2; i++) {
        double r[2], rho, cb, cphi, sphi, wsb;
        const int st = igm_leg(p, i, x, wm[i], r, &rho, &cb);
        if (leg) *leg = i + 1;
        if (st != FB_OK) return st;
        qa[i] = atan2(r[1], r[0]) - wm[i] * acos(cb);
        /* u(phi - wm beta) with u(phi) = r / rho, cos beta = cb, sin beta = sqrt(1 - cb^2) >= 0 */
        cphi = r[0] / rho;
        sphi = r[1] / rho;
        wsb = wm[i] * sqrt((1.0 - cb) * (1.0 + cb));
        t->c[2 * i] = cphi * cb + sphi * wsb;
        t->s[2 * i] = sphi * cb - cphi * wsb;
    }
    if (leg) *leg = 0;
    return FB_OK;
}

void fb_trig_q(const double q[4], FbTrig *t)
{
    int j;
    for (j = 0; j < 4; j++) trig_set(t, j, q[j]);
}

void fb_trig_passive(const FbParams *p, const double x[2], FbTrig *t)
{
    int i;
    for (i = 0; i < 2; i++) {
        const double lp = p->leg[i].lp, a = i == 0 ? -0.5 * p->d : 0.5 * p->d;
        const double r0 = x[0] - (a + lp * t->c[2 * i]), r1 = x[1] - lp * t->s[2 * i];
        const double n = sqrt(r0 * r0 + r1 * r1);
        t->c[2 * i + 1] = n > 0.0 ? r0 / n : 1.0; /* x on the elbow: atan2(0, 0) = 0, as fb_passive_angles */
        t->s[2 * i + 1] = n > 0.0 ? r1 / n : 0.0;
    }
}

void fb_trig_z(const FbParams *p, const double qa[2], const double x[2], FbTrig *t)
{
    trig_qa(qa, t);
    fb_trig_passive(p, x, t);
}

void fb_passive_angles(const FbParams *p, const double qa[2], const double x[2], double pa[2])
{
    double e1[2], e2[2];
    fb_elbows(p, qa, e1, e2);
    pa[0] = atan2(x[1] - e1[1], x[0] - e1[0]);
    pa[1] = atan2(x[1] - e2[1], x[0] - e2[0]);
}

int fb_dgm(const FbParams *p, const double qa[2], int mode, double x[2], int *clamped)
{
    const double lmin = p->leg[0].ld < p->leg[1].ld ? p->leg[0].ld : p->leg[1].ld;
    return fb_dgm_tol(p, qa, mode, FB_DGM_CLAMP_TOL * lmin, 0.0, x, clamped, NULL);
}

int fb_dgm_tol(const FbParams *p, const double qa[2], int mode, double miss_tol, double h2_shift, double x[2],
               int *clamped, double *h2_raw)
{
    double e1[2], e2[2], de[2], eh[2], e, a, h2r, h2;
    const double l1 = p->leg[0].ld, l2 = p->leg[1].ld;
    const double lmin = l1 < l2 ? l1 : l2;
    if (clamped) *clamped = 0;
    if (mode != 1 && mode != -1) return FB_ERR_WORKING_MODE;
    fb_elbows(p, qa, e1, e2);
    de[0] = e2[0] - e1[0]; de[1] = e2[1] - e1[1];
    e = hypot(de[0], de[1]);
    if (e < FB_DEGENERATE_TOL * lmin) return FB_ERR_DEGENERATE;
    a = (l1 * l1 - l2 * l2 + e * e) / (2.0 * e);
    h2r = l1 * l1 - a * a;
    h2 = h2r - h2_shift;
    if (h2r < 0.0) {
        const double miss1 = e - (l1 + l2), miss2 = fabs(l1 - l2) - e;
        const double miss = miss1 > miss2 ? miss1 : miss2;
        if (miss > miss_tol) return FB_ERR_UNREACHABLE;
        if (clamped) *clamped = 1;
    }
    if (h2 < 0.0) h2 = 0.0;
    if (h2_raw) *h2_raw = h2r;
    eh[0] = de[0] / e; eh[1] = de[1] / e;
    /* kappa has the sign of cross(x - A12, x - A22): x = M + mode h e_perp */
    x[0] = e1[0] + a * eh[0] + mode * sqrt(h2) * (-eh[1]);
    x[1] = e1[1] + a * eh[1] + mode * sqrt(h2) * eh[0];
    return FB_OK;
}

/* leg i's elbow A_i2 = A_i1 + l_ip u(q_i1) of t */
static void elbow_trig(const FbParams *p, const FbTrig *t, int i, double e[2])
{
    e[0] = (i == 0 ? -0.5 * p->d : 0.5 * p->d) + p->leg[i].lp * t->c[2 * i];
    e[1] = p->leg[i].lp * t->s[2 * i];
}

void fb_A_r_trig(const FbParams *p, const FbTrig *t, const double x[2], double Ar[4])
{
    double e1[2], e2[2];
    elbow_trig(p, t, 0, e1);
    elbow_trig(p, t, 1, e2);
    Ar[0] = x[0] - e1[0]; Ar[1] = x[1] - e1[1];
    Ar[2] = x[0] - e2[0]; Ar[3] = x[1] - e2[1];
}

void fb_A_r(const FbParams *p, const double qa[2], const double x[2], double Ar[4])
{
    FbTrig t;
    trig_qa(qa, &t);
    fb_A_r_trig(p, &t, x, Ar);
}

void fb_B_trig(const FbParams *p, const FbTrig *t, const double x[2], double B[2])
{
    int i;
    for (i = 0; i < 2; i++) {
        double e[2], r[2];
        const double n[2] = {-t->s[2 * i], t->c[2 * i]};
        elbow_trig(p, t, i, e);
        r[0] = x[0] - e[0]; r[1] = x[1] - e[1];
        B[i] = -p->leg[i].lp * dot2(r, n);
    }
}

void fb_B(const FbParams *p, const double qa[2], const double x[2], double B[2])
{
    FbTrig t;
    trig_qa(qa, &t);
    fb_B_trig(p, &t, x, B);
}

int fb_J_inv_trig(const FbParams *p, const FbTrig *t, const double x[2], double Ji[4])
{
    double Ar[4], B[2];
    fb_A_r_trig(p, t, x, Ar);
    fb_B_trig(p, t, x, B);
    if (B[0] == 0.0 || B[1] == 0.0) return FB_ERR_SINGULAR;
    Ji[0] = -Ar[0] / B[0]; Ji[1] = -Ar[1] / B[0];
    Ji[2] = -Ar[2] / B[1]; Ji[3] = -Ar[3] / B[1];
    return FB_OK;
}

int fb_J_inv(const FbParams *p, const double qa[2], const double x[2], double Ji[4])
{
    FbTrig t;
    trig_qa(qa, &t);
    return fb_J_inv_trig(p, &t, x, Ji);
}

void fb_b_vec_trig(const FbParams *p, const FbTrig *t, const double x[2], const double dqa[2], const double dx[2],
                   double b[2])
{
    int i;
    for (i = 0; i < 2; i++) {
        const double lp = p->leg[i].lp;
        const double ua[2] = {t->c[2 * i], t->s[2 * i]}, na[2] = {-t->s[2 * i], t->c[2 * i]};
        double e[2], r[2], dr[2];
        elbow_trig(p, t, i, e);
        r[0] = x[0] - e[0]; r[1] = x[1] - e[1];
        dr[0] = dx[0] - lp * na[0] * dqa[i];
        dr[1] = dx[1] - lp * na[1] * dqa[i];
        b[i] = lp * dot2(r, ua) * dqa[i] * dqa[i] + dot2(dr, dr);
    }
}

void fb_b_vec(const FbParams *p, const double qa[2], const double x[2], const double dqa[2],
              const double dx[2], double b[2])
{
    FbTrig t;
    trig_qa(qa, &t);
    fb_b_vec_trig(p, &t, x, dqa, dx, b);
}

double fb_kappa_trig(const FbParams *p, const FbTrig *t, const double x[2])
{
    double Ar[4];
    fb_A_r_trig(p, t, x, Ar);
    return (Ar[0] * Ar[3] - Ar[1] * Ar[2]) / (p->leg[0].ld * p->leg[1].ld);
}

double fb_kappa(const FbParams *p, const double qa[2], const double x[2])
{
    FbTrig t;
    trig_qa(qa, &t);
    return fb_kappa_trig(p, &t, x);
}

void fb_t_s(const double Ar[4], double ts[2])
{
    /* least right singular vector of A_r = the eigenvector of A_r^T A_r orthogonal to the top one */
    const double a = Ar[0] * Ar[0] + Ar[2] * Ar[2];
    const double b = Ar[0] * Ar[1] + Ar[2] * Ar[3];
    const double c = Ar[1] * Ar[1] + Ar[3] * Ar[3];
    double v[2], ref[2];
    top_eigvec_sym2(a, b, c, v);
    ts[0] = -v[1]; ts[1] = v[0];
    ref[0] = -Ar[1]; ref[1] = Ar[0]; /* l1d n(p1) */
    if (dot2(ts, ref) < 0.0) { ts[0] = -ts[0]; ts[1] = -ts[1]; }
}

int fb_assembly_mode(const FbParams *p, const double qa[2], const double x[2])
{
    return (int)sgn(fb_kappa(p, qa, x));
}

void fb_leg_type1_measures(const FbParams *p, const double qa[2], const double x[2], double s[2])
{
    double pa[2];
    fb_passive_angles(p, qa, x, pa);
    s[0] = sin(pa[0] - qa[0]);
    s[1] = sin(pa[1] - qa[1]);
}

int fb_classify(const FbParams *p, const double qa[2], const double x[2])
{
    double e1[2], e2[2], s[2];
    const double lmin = p->leg[0].ld < p->leg[1].ld ? p->leg[0].ld : p->leg[1].ld;
    fb_elbows(p, qa, e1, e2);
    if (hypot(e2[0] - e1[0], e2[1] - e1[1]) < FB_DEGENERATE_TOL * lmin) return FB_DEGENERATE;
    fb_leg_type1_measures(p, qa, x, s);
    if (fabs(s[0]) < FB_TYPE1_TOL || fabs(s[1]) < FB_TYPE1_TOL) return FB_TYPE1;
    if (fabs(fb_kappa(p, qa, x)) < FB_TYPE2_TOL) return FB_TYPE2;
    return FB_REGULAR;
}

void fb_full_coordinates(const FbParams *p, const double qa[2], const double x[2], double q[4])
{
    double pa[2];
    fb_passive_angles(p, qa, x, pa);
    q[0] = qa[0]; q[1] = pa[0]; q[2] = qa[1]; q[3] = pa[1];
}

void fb_end_effector_trig(const FbParams *p, const FbTrig *t, double x[2])
{
    x[0] = -0.5 * p->d + p->leg[0].lp * t->c[0] + p->leg[0].ld * t->c[1];
    x[1] = p->leg[0].lp * t->s[0] + p->leg[0].ld * t->s[1];
}

void fb_end_effector(const FbParams *p, const double q[4], double x[2])
{
    FbTrig t;
    trig_set(&t, 0, q[0]);
    trig_set(&t, 1, q[1]);
    fb_end_effector_trig(p, &t, x);
}

void fb_end_effector_velocity_trig(const FbParams *p, const FbTrig *t, const double dq[4], double dx[2])
{
    dx[0] = -p->leg[0].lp * t->s[0] * dq[0] - p->leg[0].ld * t->s[1] * dq[1];
    dx[1] = p->leg[0].lp * t->c[0] * dq[0] + p->leg[0].ld * t->c[1] * dq[1];
}

void fb_end_effector_velocity(const FbParams *p, const double q[4], const double dq[4], double dx[2])
{
    FbTrig t;
    trig_set(&t, 0, q[0]);
    trig_set(&t, 1, q[1]);
    fb_end_effector_velocity_trig(p, &t, dq, dx);
}
