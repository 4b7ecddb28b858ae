/* fivebar.c - the five-bar math core (see fivebar.h). Pure functions, no state, no allocation.
 * Each function mirrors the function of the same name in plant/kinematics.py or plant/dynamics.py. */
#include "core/fivebar.h"

#include <math.h>
#include <string.h>

static void u_vec(double a, double out[2]) { out[0] = cos(a); out[1] = sin(a); }
static void n_vec(double a, double out[2]) { out[0] = -sin(a); out[1] = cos(a); }
static double dot2(const double a[2], const double b[2]) { return a[0] * b[0] + a[1] * b[1]; }
static double sgn(double v) { return (v > 0.0) - (v < 0.0); }

/* Solve the 2x2 system A y = r (row-major); FB_ERR_SINGULAR when det(A) = 0. */
static int solve2(const double A[4], const double r[2], double y[2])
{
    const double det = A[0] * A[3] - A[1] * A[2];
    if (det == 0.0 || !isfinite(det)) return FB_ERR_SINGULAR;
    y[0] = (A[3] * r[0] - A[1] * r[1]) / det;
    y[1] = (A[0] * r[1] - A[2] * r[0]) / det;
    return FB_OK;
}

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
    e1[0] = -0.5 * p->d + p->leg[0].lp * cos(qa[0]);
    e1[1] = p->leg[0].lp * sin(qa[0]);
    e2[0] = 0.5 * p->d + p->leg[1].lp * cos(qa[1]);
    e2[1] = p->leg[1].lp * sin(qa[1]);
}

int fb_igm(const FbParams *p, const double x[2], const int wm[2], double qa[2], int *leg)
{
    double base[2][2];
    int i;
    if (leg) *leg = 0;
    fb_base_points(p, base[0], base[1]);
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        const double r0 = x[0] - base[i][0], r1 = x[1] - base[i][1];
        const double rho = hypot(r0, r1);
        double cb;
        if (leg) *leg = i + 1;
        if (wm[i] != 1 && wm[i] != -1) return FB_ERR_WORKING_MODE;
        if (rho == 0.0) return FB_ERR_ON_BASE;
        cb = (rho * rho + L->lp * L->lp - L->ld * L->ld) / (2.0 * L->lp * rho);
        if (!(fabs(cb) <= 1.0)) return FB_ERR_UNREACHABLE;
        /* sin(p_i - q_i1) has the sign of cross(u(q), r): q = phi - mode * beta */
        qa[i] = atan2(r1, r0) - wm[i] * acos(cb);
    }
    if (leg) *leg = 0;
    return FB_OK;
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

void fb_A_r(const FbParams *p, const double qa[2], const double x[2], double Ar[4])
{
    double e1[2], e2[2];
    fb_elbows(p, qa, e1, e2);
    Ar[0] = x[0] - e1[0]; Ar[1] = x[1] - e1[1];
    Ar[2] = x[0] - e2[0]; Ar[3] = x[1] - e2[1];
}

void fb_B(const FbParams *p, const double qa[2], const double x[2], double B[2])
{
    double e1[2], e2[2], n1[2], n2[2], r1[2], r2[2];
    fb_elbows(p, qa, e1, e2);
    n_vec(qa[0], n1); n_vec(qa[1], n2);
    r1[0] = x[0] - e1[0]; r1[1] = x[1] - e1[1];
    r2[0] = x[0] - e2[0]; r2[1] = x[1] - e2[1];
    B[0] = -p->leg[0].lp * dot2(r1, n1);
    B[1] = -p->leg[1].lp * dot2(r2, n2);
}

int fb_J_inv(const FbParams *p, const double qa[2], const double x[2], double Ji[4])
{
    double Ar[4], B[2];
    fb_A_r(p, qa, x, Ar);
    fb_B(p, qa, x, B);
    if (B[0] == 0.0 || B[1] == 0.0) return FB_ERR_SINGULAR;
    Ji[0] = -Ar[0] / B[0]; Ji[1] = -Ar[1] / B[0];
    Ji[2] = -Ar[2] / B[1]; Ji[3] = -Ar[3] / B[1];
    return FB_OK;
}

void fb_b_vec(const FbParams *p, const double qa[2], const double x[2], const double dqa[2],
              const double dx[2], double b[2])
{
    double e[2][2];
    int i;
    fb_elbows(p, qa, e[0], e[1]);
    for (i = 0; i < 2; i++) {
        const double lp = p->leg[i].lp;
        double ua[2], na[2], r[2], dr[2];
        u_vec(qa[i], ua); n_vec(qa[i], na);
        r[0] = x[0] - e[i][0]; r[1] = x[1] - e[i][1];
        dr[0] = dx[0] - lp * na[0] * dqa[i];
        dr[1] = dx[1] - lp * na[1] * dqa[i];
        b[i] = lp * dot2(r, ua) * dqa[i] * dqa[i] + dot2(dr, dr);
    }
}

double fb_kappa(const FbParams *p, const double qa[2], const double x[2])
{
    double Ar[4];
    fb_A_r(p, qa, x, Ar);
    return (Ar[0] * Ar[3] - Ar[1] * Ar[2]) / (p->leg[0].ld * p->leg[1].ld);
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

void fb_end_effector(const FbParams *p, const double q[4], double x[2])
{
    x[0] = -0.5 * p->d + p->leg[0].lp * cos(q[0]) + p->leg[0].ld * cos(q[1]);
    x[1] = p->leg[0].lp * sin(q[0]) + p->leg[0].ld * sin(q[1]);
}

void fb_end_effector_velocity(const FbParams *p, const double q[4], const double dq[4], double dx[2])
{
    dx[0] = -p->leg[0].lp * sin(q[0]) * dq[0] - p->leg[0].ld * sin(q[1]) * dq[1];
    dx[1] = p->leg[0].lp * cos(q[0]) * dq[0] + p->leg[0].ld * cos(q[1]) * dq[1];
}

/* ------------------------------------------------------------------ full-coordinate dynamics */

/* (M_aa, M_bb, k) of leg i; M_ab = k cos(a - b). The end-effector mass rides on leg 1's tip. */
static void leg_terms(const FbParams *p, int i, double *maa, double *mbb, double *k)
{
    const FbLeg *L = &p->leg[i];
    const double me = i == 0 ? p->m_e : 0.0;
    *maa = L->m_p * L->c_p * L->c_p + L->I_p + L->Ia + (L->m_d + me) * L->lp * L->lp;
    *mbb = L->m_d * L->c_d * L->c_d + L->I_d + me * L->ld * L->ld;
    *k = L->lp * (L->m_d * L->c_d + me * L->ld);
}

void fb_mass_matrix(const FbParams *p, const double q[4], double M[16])
{
    int i;
    memset(M, 0, 16 * sizeof(double));
    for (i = 0; i < 2; i++) {
        double maa, mbb, k;
        const int j = 2 * i;
        leg_terms(p, i, &maa, &mbb, &k);
        M[j * 4 + j] = maa;
        M[(j + 1) * 4 + j + 1] = mbb;
        M[j * 4 + j + 1] = M[(j + 1) * 4 + j] = k * cos(q[j] - q[j + 1]);
    }
}

void fb_gravity_force(const FbParams *p, const double q[4], double g[4])
{
    int i;
    const double gv[2] = {p->gx, p->gy};
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        const double me = i == 0 ? p->m_e : 0.0;
        double na[2], nb[2];
        n_vec(q[2 * i], na);
        n_vec(q[2 * i + 1], nb);
        g[2 * i] = -(L->m_p * L->c_p + (L->m_d + me) * L->lp) * dot2(gv, na);
        g[2 * i + 1] = -(L->m_d * L->c_d + me * L->ld) * dot2(gv, nb);
    }
}

void fb_bias(const FbParams *p, const double q[4], const double dq[4], double c[4])
{
    double g[4];
    int i;
    fb_gravity_force(p, q, g);
    for (i = 0; i < 2; i++) {
        double maa, mbb, k, s;
        const double da = dq[2 * i], db = dq[2 * i + 1];
        leg_terms(p, i, &maa, &mbb, &k);
        s = sin(q[2 * i] - q[2 * i + 1]);
        c[2 * i] = k * s * db * db + g[2 * i];
        c[2 * i + 1] = -k * s * da * da + g[2 * i + 1];
    }
}

void fb_friction(const FbParams *p, const double dqa[2], double f[2])
{
    int i;
    for (i = 0; i < 2; i++)
        f[i] = -p->leg[i].fv * dqa[i] - p->leg[i].fc * tanh(dqa[i] / FB_FRICTION_V_EPS);
}

void fb_constraint(const FbParams *p, const double q[4], double phi[2])
{
    const FbLeg *L1 = &p->leg[0], *L2 = &p->leg[1];
    phi[0] = -0.5 * p->d + L1->lp * cos(q[0]) + L1->ld * cos(q[1]) - 0.5 * p->d - L2->lp * cos(q[2])
             - L2->ld * cos(q[3]);
    phi[1] = L1->lp * sin(q[0]) + L1->ld * sin(q[1]) - L2->lp * sin(q[2]) - L2->ld * sin(q[3]);
}

void fb_constraint_jacobian(const FbParams *p, const double q[4], double Pq[8])
{
    const double len[4] = {p->leg[0].lp, p->leg[0].ld, -p->leg[1].lp, -p->leg[1].ld};
    int j;
    for (j = 0; j < 4; j++) {
        Pq[j] = -len[j] * sin(q[j]);
        Pq[4 + j] = len[j] * cos(q[j]);
    }
}

void fb_gamma(const FbParams *p, const double q[4], const double dq[4], double g[2])
{
    const double len[4] = {p->leg[0].lp, p->leg[0].ld, -p->leg[1].lp, -p->leg[1].ld};
    int j;
    g[0] = 0.0; g[1] = 0.0;
    for (j = 0; j < 4; j++) {
        const double w = len[j] * dq[j] * dq[j];
        g[0] += w * cos(q[j]);
        g[1] += w * sin(q[j]);
    }
}

/* Solve the n x n system K y = r in place (LU with partial pivoting, as LAPACK's gesv). */
static int solve_dense(int n, double *K, double *r)
{
    int i, j, k;
    for (k = 0; k < n; k++) {
        int piv = k;
        double best = fabs(K[k * n + k]);
        for (i = k + 1; i < n; i++) {
            const double v = fabs(K[i * n + k]);
            if (v > best) { best = v; piv = i; }
        }
        if (best == 0.0 || !isfinite(best)) return FB_ERR_SINGULAR;
        if (piv != k) {
            double t;
            for (j = 0; j < n; j++) { t = K[k * n + j]; K[k * n + j] = K[piv * n + j]; K[piv * n + j] = t; }
            t = r[k]; r[k] = r[piv]; r[piv] = t;
        }
        for (i = k + 1; i < n; i++) {
            const double f = K[i * n + k] / K[k * n + k];
            if (f == 0.0) continue;
            for (j = k + 1; j < n; j++) K[i * n + j] -= f * K[k * n + j];
            r[i] -= f * r[k];
        }
    }
    for (i = n - 1; i >= 0; i--) {
        double s = r[i];
        for (j = i + 1; j < n; j++) s -= K[i * n + j] * r[j];
        r[i] = s / K[i * n + i];
    }
    return FB_OK;
}

int fb_forward_dynamics(const FbParams *p, const double q[4], const double dq[4], const double tau[2],
                        int with_friction, double ddq[4], double mu[2])
{
    double K[36], r[6], M[16], Pq[8], c[4], g[2], f[2] = {0.0, 0.0};
    int i, j, st;
    fb_mass_matrix(p, q, M);
    fb_constraint_jacobian(p, q, Pq);
    fb_bias(p, q, dq, c);
    fb_gamma(p, q, dq, g);
    if (with_friction) {
        const double dqa[2] = {dq[0], dq[2]};
        fb_friction(p, dqa, f);
    }
    memset(K, 0, sizeof K);
    for (i = 0; i < 4; i++) {
        for (j = 0; j < 4; j++) K[i * 6 + j] = M[i * 4 + j];
        K[i * 6 + 4] = -Pq[i];
        K[i * 6 + 5] = -Pq[4 + i];
        K[4 * 6 + i] = Pq[i];
        K[5 * 6 + i] = Pq[4 + i];
    }
    r[0] = tau[0] + f[0] - c[0];
    r[1] = -c[1];
    r[2] = tau[1] + f[1] - c[2];
    r[3] = -c[3];
    r[4] = g[0];
    r[5] = g[1];
    st = solve_dense(6, K, r);
    if (st != FB_OK) return st;
    for (i = 0; i < 4; i++) ddq[i] = r[i];
    if (mu) { mu[0] = r[4]; mu[1] = r[5]; }
    return FB_OK;
}

double fb_potential_energy(const FbParams *p, const double q[4])
{
    double base[2][2], V = 0.0;
    const double g[2] = {p->gx, p->gy};
    int i;
    if (p->gx == 0.0 && p->gy == 0.0) return 0.0;
    fb_base_points(p, base[0], base[1]);
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        double ua[2], ub[2], elbow[2], r[2];
        u_vec(q[2 * i], ua);
        u_vec(q[2 * i + 1], ub);
        elbow[0] = base[i][0] + L->lp * ua[0];
        elbow[1] = base[i][1] + L->lp * ua[1];
        r[0] = base[i][0] + L->c_p * ua[0]; r[1] = base[i][1] + L->c_p * ua[1];
        V -= L->m_p * dot2(g, r);
        r[0] = elbow[0] + L->c_d * ub[0]; r[1] = elbow[1] + L->c_d * ub[1];
        V -= L->m_d * dot2(g, r);
        if (i == 0) {
            r[0] = elbow[0] + L->ld * ub[0]; r[1] = elbow[1] + L->ld * ub[1];
            V -= p->m_e * dot2(g, r);
        }
    }
    return V;
}

double fb_energy(const FbParams *p, const double q[4], const double dq[4])
{
    double M[16], T = 0.0;
    int i, j;
    fb_mass_matrix(p, q, M);
    for (i = 0; i < 4; i++)
        for (j = 0; j < 4; j++) T += dq[i] * M[i * 4 + j] * dq[j];
    return 0.5 * T + fb_potential_energy(p, q);
}

/* y = A A^T for the 2x4 A (row-major). */
static void aat_2x4(const double A[8], double S[4])
{
    int j;
    S[0] = S[1] = S[3] = 0.0;
    for (j = 0; j < 4; j++) {
        S[0] += A[j] * A[j];
        S[1] += A[j] * A[4 + j];
        S[3] += A[4 + j] * A[4 + j];
    }
    S[2] = S[1];
}

/* Phi(q) and Phi_q(q) from one sin/cos per angle. */
static void constraint_and_jacobian(const FbParams *p, const double q[4], double phi[2], double Pq[8])
{
    const double len[4] = {p->leg[0].lp, p->leg[0].ld, -p->leg[1].lp, -p->leg[1].ld};
    int j;
    phi[0] = -p->d;
    phi[1] = 0.0;
    for (j = 0; j < 4; j++) {
        const double c = cos(q[j]), sn = sin(q[j]);
        phi[0] += len[j] * c;
        phi[1] += len[j] * sn;
        Pq[j] = -len[j] * sn;
        Pq[4 + j] = len[j] * c;
    }
}

int fb_project(const FbParams *p, double q[4], double dq[4])
{
    double phi[2], Pq[8], S[4], y[2], v[2];
    int it, j, st, fresh = 0;
    for (it = 0; it < FB_PROJECTION_ITER; it++) {
        constraint_and_jacobian(p, q, phi, Pq);
        fresh = 1;
        if (hypot(phi[0], phi[1]) < FB_PROJECTION_TOL) break;
        /* q <- q - Phi_q^T (Phi_q Phi_q^T)^-1 Phi(q) */
        aat_2x4(Pq, S);
        st = solve2(S, phi, y);
        if (st != FB_OK) return st;
        for (j = 0; j < 4; j++) q[j] -= Pq[j] * y[0] + Pq[4 + j] * y[1];
        fresh = 0;
    }
    /* dq <- dq - Phi_q^T (Phi_q Phi_q^T)^-1 Phi_q dq, with Phi_q at the final q */
    if (!fresh) constraint_and_jacobian(p, q, phi, Pq);
    aat_2x4(Pq, S);
    v[0] = v[1] = 0.0;
    for (j = 0; j < 4; j++) { v[0] += Pq[j] * dq[j]; v[1] += Pq[4 + j] * dq[j]; }
    st = solve2(S, v, y);
    if (st != FB_OK) return st;
    for (j = 0; j < 4; j++) dq[j] -= Pq[j] * y[0] + Pq[4 + j] * y[1];
    return FB_OK;
}

/* q'' of the index-1 DAE by the Schur complement on the block-diagonal M (each leg's 2x2 block), sharing
 * one sin/cos per angle: the same equations as fb_forward_dynamics (and plant.simulation's inner loop), about
 * four times cheaper. Falls back to the 6x6 solve when a leg block is not positive definite. */
static int accel_fast(const FbParams *p, const double q[4], const double dq[4], const double tau[2],
                      double ddq[4])
{
    double cq[4], sq[4], F[4], Minv[2][3], G[4][2], Y[4][2], u0[4], S[4], r[2], mu[2];
    int i, j;
    for (j = 0; j < 4; j++) { cq[j] = cos(q[j]); sq[j] = sin(q[j]); }
    for (i = 0; i < 2; i++) {
        double maa, mbb, k, det, m12, fa, fb;
        const int a = 2 * i, b = 2 * i + 1;
        const double c = cq[a] * cq[b] + sq[a] * sq[b]; /* cos(a - b) */
        const double sn = sq[a] * cq[b] - cq[a] * sq[b]; /* sin(a - b) */
        const FbLeg *L = &p->leg[i];
        const double me = i == 0 ? p->m_e : 0.0;
        leg_terms(p, i, &maa, &mbb, &k);
        fa = tau[i] - L->fv * dq[a] - L->fc * tanh(dq[a] / FB_FRICTION_V_EPS) - k * sn * dq[b] * dq[b];
        fb = k * sn * dq[a] * dq[a];
        if (p->gx != 0.0 || p->gy != 0.0) {
            fa -= -(L->m_p * L->c_p + (L->m_d + me) * L->lp) * (-p->gx * sq[a] + p->gy * cq[a]);
            fb -= -(L->m_d * L->c_d + me * L->ld) * (-p->gx * sq[b] + p->gy * cq[b]);
        }
        F[a] = fa;
        F[b] = fb;
        m12 = k * c;
        det = maa * mbb - m12 * m12;
        if (!(det > 0.0) || !(maa > 0.0) || !isfinite(det)) return fb_forward_dynamics(p, q, dq, tau, 1, ddq, NULL);
        Minv[i][0] = mbb / det;
        Minv[i][1] = -m12 / det;
        Minv[i][2] = maa / det;
    }
    /* Phi_q columns: lp1 n(a1), ld1 n(b1), -lp2 n(a2), -ld2 n(b2) */
    {
        const double len[4] = {p->leg[0].lp, p->leg[0].ld, -p->leg[1].lp, -p->leg[1].ld};
        for (j = 0; j < 4; j++) { G[j][0] = -len[j] * sq[j]; G[j][1] = len[j] * cq[j]; }
        /* Y = M^-1 Phi_q^T, u0 = M^-1 F */
        for (i = 0; i < 2; i++) {
            const int a = 2 * i, b = 2 * i + 1;
            const double i11 = Minv[i][0], i12 = Minv[i][1], i22 = Minv[i][2];
            Y[a][0] = i11 * G[a][0] + i12 * G[b][0];
            Y[a][1] = i11 * G[a][1] + i12 * G[b][1];
            Y[b][0] = i12 * G[a][0] + i22 * G[b][0];
            Y[b][1] = i12 * G[a][1] + i22 * G[b][1];
            u0[a] = i11 * F[a] + i12 * F[b];
            u0[b] = i12 * F[a] + i22 * F[b];
        }
        /* gamma, then S mu = gamma - Phi_q u0 with S = Phi_q M^-1 Phi_q^T */
        r[0] = r[1] = 0.0;
        for (j = 0; j < 4; j++) {
            const double w = len[j] * dq[j] * dq[j];
            r[0] += w * cq[j];
            r[1] += w * sq[j];
        }
        S[0] = S[1] = S[2] = S[3] = 0.0;
        for (j = 0; j < 4; j++) {
            S[0] += G[j][0] * Y[j][0];
            S[1] += G[j][0] * Y[j][1];
            S[2] += G[j][1] * Y[j][0];
            S[3] += G[j][1] * Y[j][1];
            r[0] -= G[j][0] * u0[j];
            r[1] -= G[j][1] * u0[j];
        }
    }
    if (solve2(S, r, mu) != FB_OK) return FB_ERR_SINGULAR;
    for (j = 0; j < 4; j++) ddq[j] = u0[j] + Y[j][0] * mu[0] + Y[j][1] * mu[1];
    return FB_OK;
}

int fb_integrate(const FbParams *p, double q[4], double dq[4], const double tau[2], double H, double h_max)
{
    const long n = (long)ceil(H / h_max - 1e-12);
    const long nsub = n < 1 ? 1 : n;
    const double h = H / (double)nsub;
    long s;
    int j, st;
    for (s = 0; s < nsub; s++) {
        double k1v[4], k2v[4], k3v[4], k4v[4], yq[4], yv2[4], yv3[4], yv4[4];
        if ((st = accel_fast(p, q, dq, tau, k1v)) != FB_OK) return st;
        for (j = 0; j < 4; j++) { yq[j] = q[j] + 0.5 * h * dq[j]; yv2[j] = dq[j] + 0.5 * h * k1v[j]; }
        if ((st = accel_fast(p, yq, yv2, tau, k2v)) != FB_OK) return st;
        for (j = 0; j < 4; j++) { yq[j] = q[j] + 0.5 * h * yv2[j]; yv3[j] = dq[j] + 0.5 * h * k2v[j]; }
        if ((st = accel_fast(p, yq, yv3, tau, k3v)) != FB_OK) return st;
        for (j = 0; j < 4; j++) { yq[j] = q[j] + h * yv3[j]; yv4[j] = dq[j] + h * k3v[j]; }
        if ((st = accel_fast(p, yq, yv4, tau, k4v)) != FB_OK) return st;
        for (j = 0; j < 4; j++) {
            q[j] += h / 6.0 * (dq[j] + 2.0 * yv2[j] + 2.0 * yv3[j] + yv4[j]);
            dq[j] += h / 6.0 * (k1v[j] + 2.0 * k2v[j] + 2.0 * k3v[j] + k4v[j]);
        }
        if ((st = fb_project(p, q, dq)) != FB_OK) return st;
        for (j = 0; j < 4; j++)
            if (!isfinite(q[j]) || !isfinite(dq[j])) return FB_ERR_NONFINITE;
    }
    return FB_OK;
}

/* y' = f(y) for y = (q, dq): (dq, q''). */
static int deriv8(const FbParams *p, const double y[8], const double tau[2], double k[8])
{
    int j;
    for (j = 0; j < 4; j++) k[j] = y[4 + j];
    return accel_fast(p, y, y + 4, tau, k + 4);
}

int fb_integrate_dp54(const FbParams *p, double q[4], double dq[4], const double tau[2], double H, double h_max,
                      double tol, double *h_next, long *n_steps)
{
    /* Dormand-Prince 5(4) tableau; the step advances with the 5th-order weights (local extrapolation) */
    static const double c[7] = {0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0};
    static const double a[7][6] = {
        {0, 0, 0, 0, 0, 0},
        {0.2, 0, 0, 0, 0, 0},
        {3.0 / 40.0, 9.0 / 40.0, 0, 0, 0, 0},
        {44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0, 0, 0},
        {19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0, 0},
        {9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0},
        {35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0}};
    static const double e[7] = {71.0 / 57600.0, 0.0, -71.0 / 16695.0, 71.0 / 1920.0, -17253.0 / 339200.0,
                                22.0 / 525.0, -1.0 / 40.0};
    double y[8], k[7][8], yt[8], t = 0.0, h;
    int i, j, st, fresh = 0;
    long steps = 0, rejects = 0;
    double err_old = 1e-4;
    (void)c;
    for (j = 0; j < 4; j++) { y[j] = q[j]; y[4 + j] = dq[j]; }
    h = (h_next && *h_next > 0.0) ? *h_next : h_max;
    if (h > h_max) h = h_max;
    while (t < H) {
        double err = 0.0, rem = H - t, hs = h;
        const int last = hs >= rem * (1.0 - 1e-12);
        if (last) hs = rem;
        if (!fresh && (st = deriv8(p, y, tau, k[0])) != FB_OK) return st;
        for (i = 1; i < 7; i++) {
            for (j = 0; j < 8; j++) {
                double acc = y[j];
                int m;
                for (m = 0; m < i; m++) acc += hs * a[i][m] * k[m][j];
                yt[j] = acc;
            }
            if ((st = deriv8(p, yt, tau, k[i])) != FB_OK) return st;
        }
        /* yt is the 5th-order solution (row 7 = b); the error is h sum e_i k_i, scaled by tol (1 + |y|) */
        for (j = 0; j < 8; j++) {
            double d = 0.0;
            int m;
            for (m = 0; m < 7; m++) d += e[m] * k[m][j];
            d = fabs(hs * d) / (tol * (1.0 + fabs(yt[j])));
            if (!(d <= err)) err = d; /* NaN propagates */
        }
        if (!isfinite(err)) return FB_ERR_NONFINITE;
        if (err <= 1.0) {
            double pq[4], pv[4];
            for (j = 0; j < 4; j++) { pq[j] = yt[j]; pv[j] = yt[4 + j]; }
            if ((st = fb_project(p, pq, pv)) != FB_OK) return st;
            for (j = 0; j < 4; j++) { y[j] = pq[j]; y[4 + j] = pv[j]; }
            /* first same as last: k7 = f(yt) is the next step's k1 (the projection moved y by ~1e-14) */
            for (j = 0; j < 8; j++) k[0][j] = k[6][j];
            fresh = 1;
            t = last ? H : t + hs;
            steps++;
        } else {
            rejects++;
            fresh = 1; /* k[0] still holds f(y) */
        }
        /* next step (Hairer & Wanner's DOPRI5 controller): accepted, h err^-0.17 errold^0.04 / 0.9 (PI: no
         * see-saw where the friction's stiffness bounds the step); rejected, h err^-0.17 / 0.9, never larger;
         * within [0.2, 10] times the step just tried, at most h_max */
        {
            const double fac11 = pow(err, 0.17);
            double r;
            if (err <= 1.0) {
                r = 0.9 / (fac11 / pow(err_old, 0.04));
                err_old = err > 1e-4 ? err : 1e-4;
            } else {
                r = 0.9 / fac11;
                if (r > 1.0) r = 1.0;
            }
            r = r < 0.2 ? 0.2 : (r > 10.0 ? 10.0 : r);
            /* a rejection below the minimum step: the error control cannot meet tol here (a stiff or
             * discontinuous right-hand side); fail rather than creep (each rejection shrinks by >= 0.9) */
            if (err > 1.0 && hs * r < FB_DP54_H_MIN) return FB_ERR_MIN_STEP;
            if (!last || err > 1.0) h = hs * r;
            else if (hs * r < h) h = hs * r; /* a short final piece does not shrink the step carried over */
            if (h > h_max) h = h_max;
        }
    }
    for (j = 0; j < 4; j++) {
        q[j] = y[j];
        dq[j] = y[4 + j];
        if (!isfinite(q[j]) || !isfinite(dq[j])) return FB_ERR_NONFINITE;
    }
    if (h_next) *h_next = h;
    if (n_steps) *n_steps = steps + rejects;
    return FB_OK;
}

/* ------------------------------------------------------------------ the paper's z = (qa, x) */

void fb_passive_map(const FbParams *p, const FbZState *s, double Jz[16], double vp[4])
{
    double q[4];
    int i;
    fb_full_coordinates(p, s->qa, s->x, q);
    memset(Jz, 0, 16 * sizeof(double));
    memset(vp, 0, 4 * sizeof(double));
    Jz[0 * 4 + 0] = 1.0;
    Jz[2 * 4 + 1] = 1.0;
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        const int row = 2 * i + 1;
        double na[2], ua[2], nb[2], ub[2], dr[2], db;
        n_vec(q[2 * i], na); u_vec(q[2 * i], ua);
        n_vec(q[2 * i + 1], nb); u_vec(q[2 * i + 1], ub);
        /* p_i = atan2(x - A_i2): p_i' = n(p_i).(x' - lp n(a) a') / ld */
        Jz[row * 4 + i] = -L->lp * dot2(nb, na) / L->ld;
        Jz[row * 4 + 2] = nb[0] / L->ld;
        Jz[row * 4 + 3] = nb[1] / L->ld;
        dr[0] = s->dx[0] - L->lp * na[0] * s->dqa[i];
        dr[1] = s->dx[1] - L->lp * na[1] * s->dqa[i];
        db = dot2(nb, dr) / L->ld;
        vp[row] = (L->lp * dot2(nb, ua) * s->dqa[i] * s->dqa[i] - db * dot2(ub, dr)) / L->ld;
    }
}

void fb_z_dynamics(const FbParams *p, const FbZState *s, double Mz[16], double cz[4])
{
    double q[4], Jz[16], vp[4], dz[4], dq[4], M[16], c[4], MJ[16], h[4], f[2];
    FbParams pl = *p;
    int i, j, k;
    pl.m_e = 0.0; /* in z the end-effector mass sits on x, not on leg 1's tip */
    fb_full_coordinates(p, s->qa, s->x, q);
    fb_passive_map(p, s, Jz, vp);
    dz[0] = s->dqa[0]; dz[1] = s->dqa[1]; dz[2] = s->dx[0]; dz[3] = s->dx[1];
    for (i = 0; i < 4; i++) {
        dq[i] = 0.0;
        for (j = 0; j < 4; j++) dq[i] += Jz[i * 4 + j] * dz[j];
    }
    fb_mass_matrix(&pl, q, M);
    fb_bias(&pl, q, dq, c);
    for (i = 0; i < 4; i++)
        for (j = 0; j < 4; j++) {
            MJ[i * 4 + j] = 0.0;
            for (k = 0; k < 4; k++) MJ[i * 4 + j] += M[i * 4 + k] * Jz[k * 4 + j];
        }
    for (i = 0; i < 4; i++) {
        h[i] = c[i];
        for (k = 0; k < 4; k++) h[i] += M[i * 4 + k] * vp[k];
    }
    for (i = 0; i < 4; i++) {
        cz[i] = 0.0;
        for (k = 0; k < 4; k++) cz[i] += Jz[k * 4 + i] * h[k];
        for (j = 0; j < 4; j++) {
            Mz[i * 4 + j] = 0.0;
            for (k = 0; k < 4; k++) Mz[i * 4 + j] += Jz[k * 4 + i] * MJ[k * 4 + j];
        }
    }
    Mz[2 * 4 + 2] += p->m_e;
    Mz[3 * 4 + 3] += p->m_e;
    cz[2] -= p->m_e * p->gx;
    cz[3] -= p->m_e * p->gy;
    fb_friction(p, s->dqa, f);
    cz[0] -= f[0];
    cz[1] -= f[1];
}

int fb_wbd_affine(const FbParams *p, const FbZState *s, double Wb[4], double wb0[2], double Wd[4],
                  double wd0[2], double Ar[4], double B[2])
{
    double Mz[16], cz[4], b[2], T[8], t0[4], W[8], w0[4];
    int i, j, k;
    fb_z_dynamics(p, s, Mz, cz);
    fb_A_r(p, s->qa, s->x, Ar);
    fb_B(p, s->qa, s->x, B);
    fb_b_vec(p, s->qa, s->x, s->dqa, s->dx, b);
    if (B[0] == 0.0 || B[1] == 0.0) return FB_ERR_SINGULAR;
    /* z'' = T x'' + t0 with qa'' = -B^-1 (A_r x'' + b) (eq. 12) */
    for (i = 0; i < 2; i++) {
        T[i * 2 + 0] = -Ar[i * 2 + 0] / B[i];
        T[i * 2 + 1] = -Ar[i * 2 + 1] / B[i];
        t0[i] = -b[i] / B[i];
    }
    T[4] = 1.0; T[5] = 0.0; T[6] = 0.0; T[7] = 1.0;
    t0[2] = t0[3] = 0.0;
    for (i = 0; i < 4; i++) {
        w0[i] = cz[i];
        for (k = 0; k < 4; k++) w0[i] += Mz[i * 4 + k] * t0[k];
        for (j = 0; j < 2; j++) {
            W[i * 2 + j] = 0.0;
            for (k = 0; k < 4; k++) W[i * 2 + j] += Mz[i * 4 + k] * T[k * 2 + j];
        }
    }
    for (i = 0; i < 4; i++) { Wb[i] = W[i]; Wd[i] = W[4 + i]; }
    wb0[0] = w0[0]; wb0[1] = w0[1];
    wd0[0] = w0[2]; wd0[1] = w0[3];
    return FB_OK;
}

static void affine_eval(const double W[4], const double w0[2], const double ddx[2], double w[2])
{
    w[0] = W[0] * ddx[0] + W[1] * ddx[1] + w0[0];
    w[1] = W[2] * ddx[0] + W[3] * ddx[1] + w0[1];
}

int fb_idm_eq4(const FbParams *p, const FbZState *s, const double ddx[2], double tau[2])
{
    double Wb[4], wb0[2], Wd[4], wd0[2], Ar[4], B[2], wb[2], wd[2], ArT[4], lam[2];
    int st = fb_wbd_affine(p, s, Wb, wb0, Wd, wd0, Ar, B);
    if (st != FB_OK) return st;
    affine_eval(Wb, wb0, ddx, wb);
    affine_eval(Wd, wd0, ddx, wd);
    ArT[0] = Ar[0]; ArT[1] = Ar[2]; ArT[2] = Ar[1]; ArT[3] = Ar[3];
    if ((st = solve2(ArT, wd, lam)) != FB_OK) return st;
    tau[0] = wb[0] - B[0] * lam[0];
    tau[1] = wb[1] - B[1] * lam[1];
    return FB_OK;
}

double fb_singular_weight(double kappa, double eps_sing)
{
    double r;
    if (eps_sing <= 0.0) return 0.0;
    r = (fabs(kappa) - 0.5 * eps_sing) / (0.5 * eps_sing);
    if (r <= 0.0) return 1.0;
    if (r >= 1.0) return 0.0;
    return 1.0 - r * r * (3.0 - 2.0 * r);
}
