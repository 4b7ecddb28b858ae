/* laws.c - the control laws of FiveBarController, a line-by-line port of controller/laws.py.
 * Layer: model (FiveBarController). */
#include "controller/laws.h"

#include <math.h>
#include <stddef.h>

#include "controller/estimators.h" /* ctrl_wrap: encoders count turns, the IGM does not */

/* Eigenvalues (lmax, lmin) of [[a, b], [b, c]] and the unit eigenvector of lmin (laws._sym2_eig). */
static void sym2_eig(double a, double b, double c, double *lmax, double *lmin, double v[2])
{
    const double m = 0.5 * (a + c);
    const double r = hypot(0.5 * (a - c), b);
    double v1x, v1y, v2x, v2y, n1, n2;
    *lmax = m + r;
    *lmin = m - r;
    v1x = b; v1y = *lmin - a;
    v2x = *lmin - c; v2y = b;
    n1 = hypot(v1x, v1y);
    n2 = hypot(v2x, v2y);
    if (n1 >= n2 && n1 > 0.0) { v[0] = v1x / n1; v[1] = v1y / n1; }
    else if (n2 > 0.0) { v[0] = v2x / n2; v[1] = v2y / n2; }
    else { v[0] = 0.0; v[1] = 1.0; }
}

void ctrl_t_s_closed_form(const double Ar[4], double ts[2], double *sig1sq)
{
    /* G = A_r^T A_r; A_r row-major [[Ar0, Ar1], [Ar2, Ar3]] */
    const double a = Ar[0] * Ar[0] + Ar[2] * Ar[2];
    const double b = Ar[0] * Ar[1] + Ar[2] * Ar[3];
    const double c = Ar[1] * Ar[1] + Ar[3] * Ar[3];
    double lmax, lmin;
    sym2_eig(a, b, c, &lmax, &lmin, ts);
    if (ts[0] * (-Ar[1]) + ts[1] * Ar[0] < 0.0) { ts[0] = -ts[0]; ts[1] = -ts[1]; }
    if (sig1sq) *sig1sq = lmax;
}

/* |row_i of A_r| = l_id: their product normalises det(A_r) into kappa. */
static double ld_product(const double Ar[4]) { return hypot(Ar[0], Ar[1]) * hypot(Ar[2], Ar[3]); }

/* lambda with A_r^T lambda = w by Cramer's rule, |det| floored at det_min (sign kept, + at 0). */
static void solve_ArT(const double Ar[4], const double w[2], double det_min, double lam[2])
{
    double det = Ar[0] * Ar[3] - Ar[1] * Ar[2];
    if (fabs(det) < det_min) det = det >= 0.0 ? det_min : -det_min;
    lam[0] = (Ar[3] * w[0] - Ar[2] * w[1]) / det;
    lam[1] = (-Ar[1] * w[0] + Ar[0] * w[1]) / det;
}

void ctrl_solve_projected(const double Ar[4], const double B[2], const double w_b[2], const double w_d[2],
                          double kappa, double eps_sing, const double *crit_of, CtrlLawResult *r)
{
    const double *cw = crit_of ? crit_of : w_d;
    double ts[2], sig1sq, s, c_p, wp[2];
    ctrl_t_s_closed_form(Ar, ts, &sig1sq);
    r->criterion = ts[0] * cw[0] + ts[1] * cw[1];
    s = fb_singular_weight(kappa, eps_sing);
    c_p = ts[0] * w_d[0] + ts[1] * w_d[1];
    wp[0] = w_d[0] - s * c_p * ts[0];
    wp[1] = w_d[1] - s * c_p * ts[1];
    if (s < 1.0) {
        solve_ArT(Ar, wp, CTRL_DET_MIN_REL * ld_product(Ar), r->lam); /* guard inert: |kappa| > eps/2 */
    } else {
        /* truncated pseudo-inverse: u1 = t_s rotated +90 deg, sigma1^2 = lmax(A_r^T A_r) */
        const double u1[2] = {-ts[1], ts[0]};
        const double k = (u1[0] * wp[0] + u1[1] * wp[1]) / sig1sq;
        r->lam[0] = k * (Ar[0] * u1[0] + Ar[1] * u1[1]);
        r->lam[1] = k * (Ar[2] * u1[0] + Ar[3] * u1[1]);
    }
    r->tau[0] = w_b[0] - B[0] * r->lam[0];
    r->tau[1] = w_b[1] - B[1] * r->lam[1];
    r->weight = s;
    r->t_s[0] = ts[0];
    r->t_s[1] = ts[1];
    r->kappa = kappa;
}

static void law_classic(const double Ar[4], const double B[2], const double w_b[2], const double w_d[2],
                        double kappa, CtrlLawResult *r)
{
    double ts[2];
    ctrl_t_s_closed_form(Ar, ts, NULL);
    solve_ArT(Ar, w_d, CTRL_DET_MIN_REL * ld_product(Ar), r->lam);
    r->tau[0] = w_b[0] - B[0] * r->lam[0];
    r->tau[1] = w_b[1] - B[1] * r->lam[1];
    r->criterion = ts[0] * w_d[0] + ts[1] * w_d[1];
    r->weight = 0.0;
    r->t_s[0] = ts[0];
    r->t_s[1] = ts[1];
    r->kappa = kappa;
}

static void law_multimodel(const double Ar[4], const double B[2], const double w_b[2], const double w_d[2],
                           double kappa, double eps_sing, CtrlLawResult *r)
{
    const double s = fb_singular_weight(kappa, eps_sing);
    const double wd[2] = {(1.0 - s) * w_d[0], (1.0 - s) * w_d[1]};
    ctrl_solve_projected(Ar, B, w_b, wd, kappa, eps_sing, w_d, r);
    r->weight = s;
}

void ctrl_pinv_filtered(const double J[4], double kappa, double eps_sing, const double w[2], double dx[2])
{
    /* eigen-pairs of J^T J: sigma_i^2 and the right singular vectors (v2 -> t_s at the locus) */
    const double a = J[0] * J[0] + J[2] * J[2];
    const double b = J[0] * J[1] + J[2] * J[3];
    const double c = J[1] * J[1] + J[3] * J[3];
    const double s = fb_singular_weight(kappa, eps_sing);
    const double det = J[0] * J[3] - J[1] * J[2];
    double lmax, lmin, v2[2];
    sym2_eig(a, b, c, &lmax, &lmin, v2);
    if (s < 1.0 && det != 0.0) {
        const double y[2] = {(J[3] * w[0] - J[1] * w[1]) / det, (-J[2] * w[0] + J[0] * w[1]) / det};
        const double k = s * (v2[0] * y[0] + v2[1] * y[1]);
        dx[0] = y[0] - k * v2[0];
        dx[1] = y[1] - k * v2[1];
    } else {
        /* J^+ truncated = v1 sigma1^-1 u1^T with u1 = J v1 / sigma1: v1 (v1^T J^T w) / sigma1^2 */
        const double v1[2] = {-v2[1], v2[0]};
        const double g[2] = {J[0] * w[0] + J[2] * w[1], J[1] * w[0] + J[3] * w[1]};
        const double k = (v1[0] * g[0] + v1[1] * g[1]) / lmax;
        dx[0] = k * v1[0];
        dx[1] = k * v1[1];
    }
}

int ctrl_joint_errors(const FbParams *p, const FbZState *ref, const double q[2], const double v[2],
                      const FbZState *model, double eps_sing, double e_x[2], double de_x[2])
{
    const double e_q[2] = {ctrl_wrap(ref->qa[0] - q[0]), ctrl_wrap(ref->qa[1] - q[1])};
    const double dv[2] = {ref->dx[0] - v[0], ref->dx[1] - v[1]};
    double J[4], de_q[2], Ar[4], kappa;
    const int st = fb_J_inv(p, model->qa, model->x, J);
    if (st != FB_OK) return st;
    /* both rates through the one J_inv (laws.joint_errors says why) */
    de_q[0] = J[0] * dv[0] + J[1] * dv[1];
    de_q[1] = J[2] * dv[0] + J[3] * dv[1];
    fb_A_r(p, model->qa, model->x, Ar);
    kappa = (Ar[0] * Ar[3] - Ar[1] * Ar[2]) / (p->leg[0].ld * p->leg[1].ld);
    ctrl_pinv_filtered(J, kappa, eps_sing, e_q, e_x);
    ctrl_pinv_filtered(J, kappa, eps_sing, de_q, de_x);
    return FB_OK;
}

void ctrl_auxiliary_control(const double x_d[2], const double v_d[2], const double a_d[2], const double x[2],
                            const double v[2], const double xi[2], double Kp, double Kd, double Ki, double u[2],
                            double e[2])
{
    const double de[2] = {v_d[0] - v[0], v_d[1] - v[1]};
    e[0] = x_d[0] - x[0];
    e[1] = x_d[1] - x[1];
    u[0] = a_d[0] + Kd * de[0] + Kp * e[0] + Ki * xi[0];
    u[1] = a_d[1] + Kd * de[1] + Kp * e[1] + Ki * xi[1];
}

int ctrl_computed_torque(const FbParams *p, int law, const FbZState *s, const FbTrig *t, const double u[2],
                         double eps_sing, CtrlLawResult *r)
{
    double Wb[4], wb0[2], Wd[4], wd0[2], Ar[4], B[2], w_b[2], w_u[2], kappa;
    const int st = t ? fb_wbd_affine_trig(p, s, t, Wb, wb0, Wd, wd0, Ar, B)
                     : fb_wbd_affine(p, s, Wb, wb0, Wd, wd0, Ar, B);
    if (st != FB_OK) return st;
    w_b[0] = (Wb[0] * u[0] + Wb[1] * u[1]) + wb0[0];
    w_b[1] = (Wb[2] * u[0] + Wb[3] * u[1]) + wb0[1];
    w_u[0] = (Wd[0] * u[0] + Wd[1] * u[1]) + wd0[0];
    w_u[1] = (Wd[2] * u[0] + Wd[3] * u[1]) + wd0[1];
    kappa = (Ar[0] * Ar[3] - Ar[1] * Ar[2]) / (p->leg[0].ld * p->leg[1].ld);
    /* B is diagonal: B^T lambda = (B0 lam0, B1 lam1) */
    if (law == CTRL_LAW_CLASSIC) law_classic(Ar, B, w_b, w_u, kappa, r);
    else if (law == CTRL_LAW_MULTIMODEL) law_multimodel(Ar, B, w_b, w_u, kappa, eps_sing, r);
    else ctrl_solve_projected(Ar, B, w_b, w_u, kappa, eps_sing, NULL, r); /* paper and joint (law 3) */
    return FB_OK;
}

int ctrl_lqr_torque(const FbParams *p, const FbZState *z_ref, const double a_d[2], const double x[2],
                    const double v[2], const double K[8], double kappa, double eps_sing, CtrlLawResult *r)
{
    const double d[4] = {x[0] - z_ref->x[0], x[1] - z_ref->x[1], v[0] - z_ref->dx[0], v[1] - z_ref->dx[1]};
    double fb0, fb1;
    const int st = ctrl_computed_torque(p, CTRL_LAW_PAPER, z_ref, NULL, a_d, eps_sing, r);
    if (st != FB_OK) return st;
    fb0 = ((K[0] * d[0] + K[1] * d[1]) + K[2] * d[2]) + K[3] * d[3];
    fb1 = ((K[4] * d[0] + K[5] * d[1]) + K[6] * d[2]) + K[7] * d[3];
    r->tau[0] = r->tau[0] - fb0;
    r->tau[1] = r->tau[1] - fb1;
    r->kappa = kappa;
    return FB_OK;
}

double ctrl_singular_band(int law, double eps_sing, double joint_eps_sing)
{
    return law == CTRL_LAW_JOINT ? joint_eps_sing : eps_sing;
}

const char *ctrl_law_name(int law)
{
    static const char *const NAMES[] = {"paper", "classic", "multimodel", "joint", "lqr"};
    return law >= 0 && law < (int)(sizeof NAMES / sizeof NAMES[0]) ? NAMES[law] : NULL;
}

int ctrl_saturate(const double tau[2], double tau_max, double out[2])
{
    int k;
    for (k = 0; k < 2; k++) {
        const double lo = tau[k] > -tau_max ? tau[k] : -tau_max; /* max(tau, -tau_max) */
        out[k] = lo < tau_max ? lo : tau_max;                    /* min(., tau_max) */
    }
    return out[0] != tau[0] || out[1] != tau[1];
}

void ctrl_integrate_error(double xi[2], const double e[2], const CtrlLawResult *r, double H, int saturated)
{
    double ce;
    if (saturated) return;
    ce = r->weight * (r->t_s[0] * e[0] + r->t_s[1] * e[1]);
    xi[0] = xi[0] + H * (e[0] - ce * r->t_s[0]);
    xi[1] = xi[1] + H * (e[1] - ce * r->t_s[1]);
}
