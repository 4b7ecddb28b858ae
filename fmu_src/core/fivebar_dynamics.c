/* fivebar_dynamics.c - the full-coordinate DAE of the five-bar (see fivebar.h): M, gravity, bias, friction, the
 * loop-closure constraint and its derivatives, forward dynamics, energy, projection, and the two integrators
 * (RK4 with projection, error-controlled Dormand-Prince 5(4)). Pure functions, no state, no allocation; each
 * mirrors the function of the same name in plant/dynamics.py. */
#include "core/fivebar_inline.h"

#include <string.h>

/* (M_aa, M_bb, k) of leg i; M_ab = k cos(a - b). The end-effector mass rides on leg 1's tip. */
static void leg_terms(const FbParams *p, int i, double *maa, double *mbb, double *k)
{
    const FbLeg *L = &p->leg[i];
    const double me = i == 0 ? p->m_e : 0.0;
    *maa = L->m_p * L->c_p * L->c_p + L->I_p + L->Ia + (L->m_d + me) * L->lp * L->lp;
    *mbb = L->m_d * L->c_d * L->c_d + L->I_d + me * L->ld * L->ld;
    *k = L->lp * (L->m_d * L->c_d + me * L->ld);
}

void fb_mass_matrix_trig(const FbParams *p, const FbTrig *t, double M[16])
{
    int i;
    memset(M, 0, 16 * sizeof(double));
    for (i = 0; i < 2; i++) {
        double maa, mbb, k;
        const int j = 2 * i;
        leg_terms(p, i, &maa, &mbb, &k);
        M[j * 4 + j] = maa;
        M[(j + 1) * 4 + j + 1] = mbb;
        M[j * 4 + j + 1] = M[(j + 1) * 4 + j] = k * (t->c[j] * t->c[j + 1] + t->s[j] * t->s[j + 1]);
    }
}

void fb_mass_matrix(const FbParams *p, const double q[4], double M[16])
{
    FbTrig t;
    fb_trig_q(q, &t);
    fb_mass_matrix_trig(p, &t, M);
}

static void gravity_trig(const FbParams *p, const FbTrig *t, double g[4])
{
    int i;
    const double gv[2] = {p->gx, p->gy};
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        const double me = i == 0 ? p->m_e : 0.0;
        const double na[2] = {-t->s[2 * i], t->c[2 * i]}, nb[2] = {-t->s[2 * i + 1], t->c[2 * i + 1]};
        g[2 * i] = -(L->m_p * L->c_p + (L->m_d + me) * L->lp) * dot2(gv, na);
        g[2 * i + 1] = -(L->m_d * L->c_d + me * L->ld) * dot2(gv, nb);
    }
}

void fb_gravity_force(const FbParams *p, const double q[4], double g[4])
{
    FbTrig t;
    fb_trig_q(q, &t);
    gravity_trig(p, &t, g);
}

void fb_bias_trig(const FbParams *p, const FbTrig *t, const double dq[4], double c[4])
{
    double g[4];
    int i;
    gravity_trig(p, t, g);
    for (i = 0; i < 2; i++) {
        double maa, mbb, k, s;
        const int a = 2 * i, b = 2 * i + 1;
        const double da = dq[a], db = dq[b];
        leg_terms(p, i, &maa, &mbb, &k);
        s = t->s[a] * t->c[b] - t->c[a] * t->s[b]; /* sin(a - b) */
        c[a] = k * s * db * db + g[a];
        c[b] = -k * s * da * da + g[b];
    }
}

void fb_bias(const FbParams *p, const double q[4], const double dq[4], double c[4])
{
    FbTrig t;
    fb_trig_q(q, &t);
    fb_bias_trig(p, &t, dq, c);
}

void fb_friction(const FbParams *p, const double dqa[2], double f[2])
{
    int i;
    for (i = 0; i < 2; i++)
        f[i] = -p->leg[i].fv * dqa[i] - p->leg[i].fc * tanh(dqa[i] / FB_FRICTION_V_EPS);
}

void fb_constraint_trig(const FbParams *p, const FbTrig *t, double phi[2])
{
    const FbLeg *L1 = &p->leg[0], *L2 = &p->leg[1];
    phi[0] = -0.5 * p->d + L1->lp * t->c[0] + L1->ld * t->c[1] - 0.5 * p->d - L2->lp * t->c[2] - L2->ld * t->c[3];
    phi[1] = L1->lp * t->s[0] + L1->ld * t->s[1] - L2->lp * t->s[2] - L2->ld * t->s[3];
}

void fb_constraint(const FbParams *p, const double q[4], double phi[2])
{
    FbTrig t;
    fb_trig_q(q, &t);
    fb_constraint_trig(p, &t, phi);
}

void fb_constraint_jacobian(const FbParams *p, const double q[4], double Pq[8])
{
    const double len[4] = {p->leg[0].lp, p->leg[0].ld, -p->leg[1].lp, -p->leg[1].ld};
    FbTrig t;
    int j;
    fb_trig_q(q, &t);
    for (j = 0; j < 4; j++) {
        Pq[j] = -len[j] * t.s[j];
        Pq[4 + j] = len[j] * t.c[j];
    }
}

void fb_gamma(const FbParams *p, const double q[4], const double dq[4], double g[2])
{
    const double len[4] = {p->leg[0].lp, p->leg[0].ld, -p->leg[1].lp, -p->leg[1].ld};
    FbTrig t;
    int j;
    fb_trig_q(q, &t);
    g[0] = 0.0; g[1] = 0.0;
    for (j = 0; j < 4; j++) {
        const double w = len[j] * dq[j] * dq[j];
        g[0] += w * t.c[j];
        g[1] += w * t.s[j];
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

/* fb_forward_dynamics at a precomputed pose t */
static int forward_dynamics_trig(const FbParams *p, const FbTrig *t, const double dq[4], const double tau[2],
                                 int with_friction, double ddq[4], double mu[2])
{
    const double len[4] = {p->leg[0].lp, p->leg[0].ld, -p->leg[1].lp, -p->leg[1].ld};
    double K[36], r[6], M[16], Pq[8], c[4], g[2] = {0.0, 0.0}, f[2] = {0.0, 0.0};
    int i, j, st;
    fb_mass_matrix_trig(p, t, M);
    fb_bias_trig(p, t, dq, c);
    for (j = 0; j < 4; j++) { /* Phi_q (fb_constraint_jacobian) and gamma (fb_gamma) */
        const double w = len[j] * dq[j] * dq[j];
        Pq[j] = -len[j] * t->s[j];
        Pq[4 + j] = len[j] * t->c[j];
        g[0] += w * t->c[j];
        g[1] += w * t->s[j];
    }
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

int fb_forward_dynamics(const FbParams *p, const double q[4], const double dq[4], const double tau[2],
                        int with_friction, double ddq[4], double mu[2])
{
    FbTrig t;
    fb_trig_q(q, &t);
    return forward_dynamics_trig(p, &t, dq, tau, with_friction, ddq, mu);
}

double fb_potential_energy_trig(const FbParams *p, const FbTrig *t)
{
    double base[2][2], V = 0.0;
    const double g[2] = {p->gx, p->gy};
    int i;
    if (p->gx == 0.0 && p->gy == 0.0) return 0.0;
    fb_base_points(p, base[0], base[1]);
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        const double ua[2] = {t->c[2 * i], t->s[2 * i]}, ub[2] = {t->c[2 * i + 1], t->s[2 * i + 1]};
        double elbow[2], r[2];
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

double fb_potential_energy(const FbParams *p, const double q[4])
{
    FbTrig t;
    if (p->gx == 0.0 && p->gy == 0.0) return 0.0;
    fb_trig_q(q, &t);
    return fb_potential_energy_trig(p, &t);
}

double fb_energy_trig(const FbParams *p, const FbTrig *t, const double dq[4])
{
    double M[16], T = 0.0;
    int i, j;
    fb_mass_matrix_trig(p, t, M);
    for (i = 0; i < 4; i++)
        for (j = 0; j < 4; j++) T += dq[i] * M[i * 4 + j] * dq[j];
    return 0.5 * T + fb_potential_energy_trig(p, t);
}

double fb_energy(const FbParams *p, const double q[4], const double dq[4])
{
    FbTrig t;
    fb_trig_q(q, &t);
    return fb_energy_trig(p, &t, dq);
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
/* Each leg's constants of the DAE (leg_terms, and the gravity force's coefficients of n(q_i1) and n(p_i)): the same
 * for every evaluation of one integration, computed once by the integrators. */
typedef struct {
    double maa, mbb, k, ga, gb;
} LegTerms;

static void legs_terms(const FbParams *p, LegTerms lt[2])
{
    int i;
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        const double me = i == 0 ? p->m_e : 0.0;
        leg_terms(p, i, &lt[i].maa, &lt[i].mbb, &lt[i].k);
        lt[i].ga = L->m_p * L->c_p + (L->m_d + me) * L->lp;
        lt[i].gb = L->m_d * L->c_d + me * L->ld;
    }
}

static int accel_schur(const FbParams *p, const LegTerms lt[2], const FbTrig *t, const double dq[4],
                       const double tau[2], double ddq[4], double dddq[8]);

static int accel_fast(const FbParams *p, const LegTerms lt[2], const double q[4], const double dq[4],
                      const double tau[2], double ddq[4])
{
    FbTrig t;
    fb_trig_q(q, &t);
    return accel_schur(p, lt, &t, dq, tau, ddq, NULL);
}

int fb_accel_torque_response(const FbParams *p, const double q[4], const double dq[4], const double tau[2],
                             double ddq[4], double dddq[8])
{
    FbTrig t;
    LegTerms lt[2];
    fb_trig_q(q, &t);
    legs_terms(p, lt);
    return accel_schur(p, lt, &t, dq, tau, ddq, dddq);
}

int fb_accel_torque_response_trig(const FbParams *p, const FbTrig *t, const double dq[4], const double tau[2],
                                  double ddq[4], double dddq[8])
{
    LegTerms lt[2];
    legs_terms(p, lt);
    return accel_schur(p, lt, t, dq, tau, ddq, dddq);
}

/* accel_fast, and (dddq not NULL) d q''/d tau: q'' is affine in tau (tau_i enters F[2 i] alone), so its response
 * is u0's, M^-1 e_(2i), plus the multipliers' S^-1 (-Phi_q M^-1 e_(2i)) through Y. */
static int accel_schur(const FbParams *p, const LegTerms lt[2], const FbTrig *t, const double dq[4],
                       const double tau[2], double ddq[4], double dddq[8])
{
    const double *cq = t->c, *sq = t->s;
    double F[4], Minv[2][3], G[4][2], Y[4][2], u0[4], S[4], r[2], mu[2];
    int i, j;
    for (i = 0; i < 2; i++) {
        double det, m12, fa, fb;
        const int a = 2 * i, b = 2 * i + 1;
        const double c = cq[a] * cq[b] + sq[a] * sq[b]; /* cos(a - b) */
        const double sn = sq[a] * cq[b] - cq[a] * sq[b]; /* sin(a - b) */
        const FbLeg *L = &p->leg[i];
        const double maa = lt[i].maa, mbb = lt[i].mbb, k = lt[i].k;
        fa = tau[i] - L->fv * dq[a] - L->fc * tanh(dq[a] / FB_FRICTION_V_EPS) - k * sn * dq[b] * dq[b];
        fb = k * sn * dq[a] * dq[a];
        if (p->gx != 0.0 || p->gy != 0.0) {
            fa -= -lt[i].ga * (-p->gx * sq[a] + p->gy * cq[a]);
            fb -= -lt[i].gb * (-p->gx * sq[b] + p->gy * cq[b]);
        }
        F[a] = fa;
        F[b] = fb;
        m12 = k * c;
        det = maa * mbb - m12 * m12;
        if (!(det > 0.0) || !(maa > 0.0) || !isfinite(det)) {
            int st = forward_dynamics_trig(p, t, dq, tau, 1, ddq, NULL), m;
            for (m = 0; st == FB_OK && dddq && m < 2; m++) { /* the response by differences, as the model is affine */
                const double tm[2] = {tau[0] + (m == 0 ? 1.0 : 0.0), tau[1] + (m == 1 ? 1.0 : 0.0)};
                double d1[4];
                st = forward_dynamics_trig(p, t, dq, tm, 1, d1, NULL);
                for (j = 0; j < 4; j++) dddq[j * 2 + m] = d1[j] - ddq[j];
            }
            return st;
        }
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
    if (dddq) {
        for (i = 0; i < 2; i++) { /* tau_i: du0 = M^-1 e_a (leg i's block), S dmu = -Phi_q du0 */
            const int a = 2 * i, b = 2 * i + 1;
            const double du_a = Minv[i][0], du_b = Minv[i][1];
            const double dr[2] = {-(G[a][0] * du_a + G[b][0] * du_b), -(G[a][1] * du_a + G[b][1] * du_b)};
            double dmu[2];
            if (solve2(S, dr, dmu) != FB_OK) return FB_ERR_SINGULAR;
            for (j = 0; j < 4; j++)
                dddq[j * 2 + i] = (j == a ? du_a : j == b ? du_b : 0.0) + Y[j][0] * dmu[0] + Y[j][1] * dmu[1];
        }
    }
    return FB_OK;
}

int fb_integrate(const FbParams *p, double q[4], double dq[4], const double tau[2], double H, double h_max)
{
    const long n = (long)ceil(H / h_max - 1e-12);
    const long nsub = n < 1 ? 1 : n;
    const double h = H / (double)nsub;
    LegTerms lt[2];
    long s;
    int j, st;
    legs_terms(p, lt);
    for (s = 0; s < nsub; s++) {
        double k1v[4], k2v[4], k3v[4], k4v[4], yq[4], yv2[4], yv3[4], yv4[4];
        if ((st = accel_fast(p, lt, q, dq, tau, k1v)) != FB_OK) return st;
        for (j = 0; j < 4; j++) { yq[j] = q[j] + 0.5 * h * dq[j]; yv2[j] = dq[j] + 0.5 * h * k1v[j]; }
        if ((st = accel_fast(p, lt, yq, yv2, tau, k2v)) != FB_OK) return st;
        for (j = 0; j < 4; j++) { yq[j] = q[j] + 0.5 * h * yv2[j]; yv3[j] = dq[j] + 0.5 * h * k2v[j]; }
        if ((st = accel_fast(p, lt, yq, yv3, tau, k3v)) != FB_OK) return st;
        for (j = 0; j < 4; j++) { yq[j] = q[j] + h * yv3[j]; yv4[j] = dq[j] + h * k3v[j]; }
        if ((st = accel_fast(p, lt, yq, yv4, tau, k4v)) != FB_OK) return st;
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
static int deriv8(const FbParams *p, const LegTerms lt[2], const double y[8], const double tau[2], double k[8])
{
    int j;
    for (j = 0; j < 4; j++) k[j] = y[4 + j];
    return accel_fast(p, lt, y, y + 4, tau, k + 4);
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
    LegTerms lt[2];
    (void)c;
    legs_terms(p, lt);
    for (j = 0; j < 4; j++) { y[j] = q[j]; y[4 + j] = dq[j]; }
    h = (h_next && *h_next > 0.0) ? *h_next : h_max;
    if (h > h_max) h = h_max;
    while (t < H) {
        double err = 0.0, rem = H - t, hs = h;
        const int last = hs >= rem * (1.0 - 1e-12);
        if (last) hs = rem;
        if (!fresh && (st = deriv8(p, lt, y, tau, k[0])) != FB_OK) return st;
        for (i = 1; i < 7; i++) {
            for (j = 0; j < 8; j++) {
                double acc = y[j];
                int m;
                for (m = 0; m < i; m++) acc += hs * a[i][m] * k[m][j];
                yt[j] = acc;
            }
            if ((st = deriv8(p, lt, yt, tau, k[i])) != FB_OK) return st;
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

