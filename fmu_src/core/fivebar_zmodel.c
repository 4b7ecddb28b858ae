/* fivebar_zmodel.c - the paper's model in z = (qa, x) (see fivebar.h): the passive map, M_z and c_z, the affine
 * w_b / w_d of eq. (9), the IDM of eq. (4), the singular band's weight. Pure functions, no state, no allocation;
 * each mirrors the function of the same name in plant/dynamics.py. */
#include "core/fivebar_inline.h"

#include <string.h>

void fb_passive_map(const FbParams *p, const FbZState *s, double Jz[16], double vp[4])
{
    FbTrig t;
    fb_trig_z(p, s->qa, s->x, &t);
    fb_passive_map_trig(p, s, &t, Jz, vp);
}

void fb_passive_map_trig(const FbParams *p, const FbZState *s, const FbTrig *t, double Jz[16], double vp[4])
{
    int i;
    memset(Jz, 0, 16 * sizeof(double));
    memset(vp, 0, 4 * sizeof(double));
    Jz[0 * 4 + 0] = 1.0;
    Jz[2 * 4 + 1] = 1.0;
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        const int row = 2 * i + 1, a = 2 * i, b = 2 * i + 1;
        const double na[2] = {-t->s[a], t->c[a]}, ua[2] = {t->c[a], t->s[a]};
        const double nb[2] = {-t->s[b], t->c[b]}, ub[2] = {t->c[b], t->s[b]};
        double dr[2], db;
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
    FbTrig t;
    fb_trig_z(p, s->qa, s->x, &t);
    fb_z_dynamics_trig(p, s, &t, Mz, cz);
}

/* M_z = Jz^T M Jz and c_z = Jz^T (c + M vp) leg by leg: M is block-diagonal (leg i's 2x2 block on (q_i1, p_i)),
 * Jz's row of q_i1 is the unit vector e_i and vp's entry there 0, so each leg adds J_i^T M_i J_i with J_i = Jz's
 * rows (q_i1, p_i) (the zeros and ones of the dense products skipped: the same sums to rounding). */
void fb_z_dynamics_trig(const FbParams *p, const FbZState *s, const FbTrig *t, double Mz[16], double cz[4])
{
    double Jz[16], vp[4], dz[4], dq[4], M[16], c[4], f[2];
    FbParams pl = *p;
    int i, j, k;
    pl.m_e = 0.0; /* in z the end-effector mass sits on x, not on leg 1's tip */
    fb_passive_map_trig(p, s, t, Jz, vp);
    dz[0] = s->dqa[0]; dz[1] = s->dqa[1]; dz[2] = s->dx[0]; dz[3] = s->dx[1];
    dq[0] = dz[0];
    dq[2] = dz[1];
    dq[1] = Jz[4] * dz[0] + Jz[6] * dz[2] + Jz[7] * dz[3];
    dq[3] = Jz[13] * dz[1] + Jz[14] * dz[2] + Jz[15] * dz[3];
    fb_mass_matrix_trig(&pl, t, M);
    fb_bias_trig(&pl, t, dq, c);
    memset(Mz, 0, 16 * sizeof(double));
    for (i = 0; i < 4; i++) cz[i] = 0.0;
    for (k = 0; k < 2; k++) {
        const int a = 2 * k, b = 2 * k + 1;
        const double maa = M[a * 4 + a], mab = M[a * 4 + b], mbb = M[b * 4 + b];
        const double *jb = Jz + b * 4; /* p_k' = jb . z' */
        double ja[4] = {0.0, 0.0, 0.0, 0.0}, ra[4], rb[4];
        const double ha = c[a] + mab * vp[b], hb = c[b] + mbb * vp[b];
        ja[k] = 1.0;
        for (j = 0; j < 4; j++) { /* rows (q_k1, p_k) of M_k J_k */
            ra[j] = maa * ja[j] + mab * jb[j];
            rb[j] = mab * ja[j] + mbb * jb[j];
        }
        for (i = 0; i < 4; i++) {
            cz[i] += ja[i] * ha + jb[i] * hb;
            for (j = i; j < 4; j++) Mz[i * 4 + j] += ja[i] * ra[j] + jb[i] * rb[j];
        }
    }
    for (i = 1; i < 4; i++)
        for (j = 0; j < i; j++) Mz[i * 4 + j] = Mz[j * 4 + i];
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
    FbTrig t;
    fb_trig_z(p, s->qa, s->x, &t);
    return fb_wbd_affine_trig(p, s, &t, Wb, wb0, Wd, wd0, Ar, B);
}

int fb_wbd_affine_trig(const FbParams *p, const FbZState *s, const FbTrig *t, double Wb[4], double wb0[2],
                       double Wd[4], double wd0[2], double Ar[4], double B[2])
{
    double Mz[16], cz[4], b[2], T[4], t0[2], W[8], w0[4];
    int i, j;
    fb_z_dynamics_trig(p, s, t, Mz, cz);
    fb_A_r_trig(p, t, s->x, Ar);
    fb_B_trig(p, t, s->x, B);
    fb_b_vec_trig(p, t, s->x, s->dqa, s->dx, b);
    if (B[0] == 0.0 || B[1] == 0.0) return FB_ERR_SINGULAR;
    /* z'' = T x'' + t0 with qa'' = -B^-1 (A_r x'' + b) (eq. 12): T's rows of qa'', then the identity of x'' */
    for (i = 0; i < 2; i++) {
        T[i * 2 + 0] = -Ar[i * 2 + 0] / B[i];
        T[i * 2 + 1] = -Ar[i * 2 + 1] / B[i];
        t0[i] = -b[i] / B[i];
    }
    for (i = 0; i < 4; i++) {
        const double *m = Mz + i * 4;
        w0[i] = cz[i] + m[0] * t0[0] + m[1] * t0[1];
        for (j = 0; j < 2; j++) W[i * 2 + j] = m[0] * T[j] + m[1] * T[2 + j] + m[2 + j];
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
