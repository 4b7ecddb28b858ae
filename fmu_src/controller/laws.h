/* laws.h - the Cartesian computed-torque laws of FiveBarController (controller/laws.py, Six et al. 2016
 * section 3), closed-form 2x2 algebra only. Layer: model (FiveBarController), on the core's fb_wbd_affine.
 *
 *   u   = x_d'' + Kd (x_d' - x') + Kp (x_d - x) + Ki xi                       (CTC outer loop, Fig. 2)
 *   w_b = Wb u + wb0,  w_u = Wd u + wd0                                       (eq. 10 with eq. 12)
 *   0 paper      tau = w_b - B^T lambda, A_r^T lambda = w_u - s(kappa) (t_s^T w_u) t_s   (eq. 6, 9, 14)
 *   1 classic    tau = w_b - B^T A_r^-T w_u  (eq. 4; |det A_r| floored at 1e-12 l1d l2d: huge, never NaN)
 *   2 multimodel the paper's with w_u -> (1 - s) w_u  (Pagis et al. 2015: w_d = 0 near the singularity)
 *   3 joint      the paper's torque for u = x_d'' + J_inv^+ (Kd e_q' + Kp e_q) + Ki xi: the actuated-joint errors
 *                mapped through J_inv's filtered pseudo-inverse (ctrl_joint_errors; docs/joint_space_ctc.md)
 *   4 lqr        tau = tau_ff - K(t) (x - x_d, x' - x_d'), tau_ff the paper's eq. (9) at the reference state with
 *                u = x_d'', K(t) the gain schedule (lqr.h; controller/lqr.py, docs/lqr_through_type2.md) */
#ifndef CTRL_LAWS_H
#define CTRL_LAWS_H

#include "core/fivebar.h"

#define CTRL_LAW_PAPER 0
#define CTRL_LAW_CLASSIC 1
#define CTRL_LAW_MULTIMODEL 2
#define CTRL_LAW_JOINT 3
#define CTRL_JOINT_MODEL_REFERENCE 0 /* ctrl.joint_model: law 3's model along the reference */
#define CTRL_JOINT_MODEL_ESTIMATE 1  /* ... at the estimate */
#define CTRL_LAW_LQR 4
#define CTRL_DET_MIN_REL 1e-12 /* = laws.DET_MIN_REL */

typedef struct {
    double tau[2];    /* before saturation [N m] */
    double lam[2];    /* Lagrange multipliers of eq. (1) */
    double criterion; /* t_s^T w_u before projection (eq. 5) [N] */
    double weight;    /* projection weight s(kappa) in [0, 1] */
    double t_s[2];    /* unit near-kernel direction of A_r */
    double kappa;
} CtrlLawResult;

/* t_s from the closed-form eigen-decomposition of G = A_r^T A_r, oriented along +n(p1); *sig1sq = lmax(G). */
void ctrl_t_s_closed_form(const double Ar[4], double ts[2], double *sig1sq);
/* Eq. (9) with w_d projected into Im(A_r^T) over the band; criterion of crit_of (NULL: of w_d). */
void ctrl_solve_projected(const double Ar[4], const double B[2], const double w_b[2], const double w_d[2],
                          double kappa, double eps_sing, const double *crit_of, CtrlLawResult *r);
/* dx with J dx = w, the component along J's weakest right singular vector removed with weight s(kappa): J^-1 w
 * outside the band, the truncated pseudo-inverse inside (laws.pinv_filtered). J row-major. */
void ctrl_pinv_filtered(const double J[4], double kappa, double eps_sing, const double w[2], double dx[2]);
/* Law 3's feedback (laws.joint_errors): e_q = wrap(q_d - q) with q_d = ref->qa, e_q' = J_inv (x_d' - v), both
 * mapped by ctrl_pinv_filtered with J_inv at the model state; returns an FbStatus of fb_J_inv. */
int ctrl_joint_errors(const FbParams *p, const FbZState *ref, const double q[2], const double v[2],
                      const FbZState *model, double eps_sing, double e_x[2], double de_x[2]);
/* u, e, e' of the outer loop. */
void ctrl_auxiliary_control(const double x_d[2], const double v_d[2], const double a_d[2], const double x[2],
                            const double v[2], const double xi[2], double Kp, double Kd, double Ki, double u[2],
                            double e[2]);
/* tau of law `law` for u at the state s, before saturation; t: s's pose (its FbTrig) when the caller has it, else
 * NULL. Returns an FbStatus of fb_wbd_affine. */
int ctrl_computed_torque(const FbParams *p, int law, const FbZState *s, const FbTrig *t, const double u[2],
                         double eps_sing, CtrlLawResult *r);
/* ctrl.law = 4: tau_ff of eq. (9) at the reference state z_ref with u = a_d, minus K (x - x_d, v - v_d), K the
 * schedule's row-major 2 x 4 at t; kappa (of the estimate) is reported. Returns an FbStatus of fb_wbd_affine. */
int ctrl_lqr_torque(const FbParams *p, const FbZState *z_ref, const double a_d[2], const double x[2],
                    const double v[2], const double K[8], double kappa, double eps_sing, CtrlLawResult *r);
/* The |kappa| band of law `law`'s projection (and of law 3's filtered pseudo-inverse): joint_eps_sing
 * (ctrl.joint_eps_sing) for law 3, eps_sing (ctrl.eps_sing) for the others (laws.singular_band). */
double ctrl_singular_band(int law, double eps_sing, double joint_eps_sing);
/* The name of a law code (controller.laws.LAW_NAMES; tests/test_laws.py checks them against the FMU's log), NULL
 * for a code no law has. */
const char *ctrl_law_name(int law);
/* Clip each component to [-tau_max, tau_max]; returns 1 when any was clipped. */
int ctrl_saturate(const double tau[2], double tau_max, double out[2]);
/* Anti-windup: xi += H (e - s (t_s^T e) t_s) unless saturated. */
void ctrl_integrate_error(double xi[2], const double e[2], const CtrlLawResult *r, double H, int saturated);

#endif /* CTRL_LAWS_H */
